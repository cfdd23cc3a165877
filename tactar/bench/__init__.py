"""Benchmarks: the figures each issue names, printed as numbers and ratios to targets."""
