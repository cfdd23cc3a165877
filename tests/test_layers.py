"""The package layers point only down, and no package reaches into another's private
modules (docs/architecture.md, "Layers"). Read from the source with ``ast``: every import,
at the top of a module or inside a function, counts."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.conftest import REPO

LAYERS: list[set[str]] = [
    {"errors"},
    {"geometry"},
    {"camera", "robot"},
    {"tactile"},
    {"sim", "teleop"},
    {"schema"},
    {"record"},
    {"export"},
    {"policy"},
    {"server"},
    {"preview"},
    {"bench"},
    {"cli"},
    {"__main__", "__init__"},
]
TIER = {pkg: i for i, tier in enumerate(LAYERS) for pkg in tier}


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, dotted name) of every ``tactar.*`` module or name imported by ``path``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("tactar.")]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and (
                node.module == "tactar" or node.module.startswith("tactar.")):
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return out


def _package(path: Path) -> str:
    rel = path.relative_to(REPO / "tactar")
    return rel.parts[0].removesuffix(".py")


def _violations() -> tuple[list[str], list[str]]:
    upward, private = [], []
    for path in sorted((REPO / "tactar").rglob("*.py")):
        pkg = _package(path)
        for line, name in _imports(path):
            parts = name.split(".")
            target = parts[1]
            if target == pkg or target not in TIER:
                continue
            where = f"{path.relative_to(REPO)}:{line} imports {name}"
            if TIER[target] >= TIER[pkg]:
                upward.append(where)
            if any(p.startswith("_") and not p.startswith("__") for p in parts[2:]):
                private.append(where)
    return upward, private


def test_every_package_has_a_layer() -> None:
    packages = {p.name for p in (REPO / "tactar").iterdir()
                if p.is_dir() and (p / "__init__.py").exists()}
    assert packages <= set(TIER), f"put {sorted(packages - set(TIER))} in a layer"


def test_layers_point_only_down() -> None:
    upward, _ = _violations()
    assert upward == [], "imports of a package in the same or a higher layer:\n" + "\n".join(
        upward)


def test_no_package_reaches_into_another_packages_private_modules() -> None:
    _, private = _violations()
    assert private == [], "use the package's public names instead:\n" + "\n".join(private)
