"""The policy tests' fixtures (real demonstrations, export and a tiny training) are in
tests/conftest.py: the live server's policy tests use the same trained policy."""
