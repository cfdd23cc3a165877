"""Benchmarks: the figures each issue names, printed as numbers and ratios to targets.

Every benchmark is a module here (``tactile``, ``sim``, ``server``, ``web``, ``record``,
``policy``, ``live``) with one ``run(...) -> BenchResult``; none prints by itself:
:func:`print_result` prints every result (``tactar bench ...``).
"""

from tactar.bench._result import BenchResult, print_result
from tactar.bench._util import Figure

__all__ = ["BenchResult", "Figure", "print_result"]
