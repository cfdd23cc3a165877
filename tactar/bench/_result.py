"""The one result type of every benchmark, and the one printer of it."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tactar.bench._util import Figure


@dataclass
class BenchResult:
    """What a benchmark measured.

    ``title``: one line saying what ran (the load, the machine's cores);
    ``figures``: each figure against its target;
    ``notes``: extra lines for people;
    ``data``: all the raw numbers (JSON-serialisable);
    ``reference_us``: :func:`tactar.bench._util.machine_reference_us`, measured before the load.
    """

    title: str
    figures: list[Figure]
    notes: list[str]
    data: dict[str, Any]
    reference_us: float

    @property
    def all_ok(self) -> bool:
        return all(f.ok for f in self.figures)

    def to_json(self) -> dict[str, Any]:
        """``data`` plus the machine reference and the figures (non-finite numbers: null)."""
        out = {
            **self.data,
            "reference_cvtcolor_us": self.reference_us,
            "figures": [
                {"name": f.name, "value": f.value, "target": f.target, "unit": f.unit,
                 "ok": f.ok, "ratio": f.ratio}
                for f in self.figures
            ],
            "all_ok": self.all_ok,
        }
        return _plain(out)


def _plain(value: Any) -> Any:
    """``value`` as plain JSON types: numpy scalars and arrays, tuples, paths, dataclasses;
    NaN and infinities become ``None`` (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    if is_dataclass(value) and not isinstance(value, type):
        return _plain(value.__dict__)
    return str(value)


def print_result(result: BenchResult, *, as_json: bool) -> None:
    """Print the title, the machine reference, every figure, the notes and, with ``as_json``,
    one final line: the JSON of :meth:`BenchResult.to_json`."""
    print(result.title)
    print(
        f"  machine speed reference: cv2.cvtColor BGR->grey 320x240 = "
        f"{result.reference_us:.1f} us (compare figures across machines with this)"
    )
    for f in result.figures:
        print("  " + f.line())
    for note in result.notes:
        print("  " + note)
    if as_json:
        print(json.dumps(result.to_json(), allow_nan=False))
