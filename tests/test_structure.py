"""The package's structure reads one way: every import points down the layers.

models -> estimators -> planners -> running -> reporting -> cli, with ``sim/`` below running and
the foundations (geometry, errors, belief, scenario, metrics, models, formats) at the bottom.
The check reads every ``import`` statement, including those inside functions (lazy imports),
so a cycle hidden behind a function call is caught too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Rank of each part; a module may import parts of its own rank or below, never above.
RANKS = {
    "fg_motioncomm.errors": 0,
    "fg_motioncomm._jit": 0,
    "fg_motioncomm.geometry": 0,
    "fg_motioncomm.randomness": 0,
    "fg_motioncomm.version": 0,
    "fg_motioncomm.scenario": 1,
    "fg_motioncomm.belief": 1,
    "fg_motioncomm.metrics": 1,
    "fg_motioncomm.models": 1,
    "fg_motioncomm.formats": 2,
    "fg_motioncomm.estimators": 3,
    "fg_motioncomm.codebooks": 4,
    "fg_motioncomm.planners": 4,
    "sim": 5,
    "fg_motioncomm.running": 6,
    "fg_motioncomm.reporting": 7,
    "fg_motioncomm.cli": 8,
}


def part_of(module: str) -> str | None:
    """The entry of :data:`RANKS` a dotted module name belongs to (the longest prefix)."""
    best = None
    for part in RANKS:
        if (module == part or module.startswith(part + ".")) and (best is None or len(part) > len(best)):
            best = part
    return best


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_modules(path: Path, package: str | None = None) -> list[tuple[int, str]]:
    """``(line, module)`` of every import in a file, absolute names (relative ones resolved in ``package``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    if package is None:
        package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{a.name}") for a in node.names if part_of(f"{base}.{a.name}")]
    return out


SOURCES = sorted(
    p
    for d in ("fg_motioncomm", "sim")
    for p in (ROOT / d).rglob("*.py")
    if p.name != "__init__.py" or p.parent.name != "fg_motioncomm"
)


def test_every_source_file_has_a_layer() -> None:
    assert SOURCES, "no source files found"
    missing = [str(p.relative_to(ROOT)) for p in SOURCES if part_of(module_name(p)) is None]
    assert not missing, f"files outside every layer of RANKS: {missing}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_point_down(path: Path) -> None:
    here = part_of(module_name(path))
    upward = []
    for line, mod in imported_modules(path):
        there = part_of(mod)
        if there is not None and RANKS[there] > RANKS[here]:
            upward.append(f"line {line}: {mod} ({there}, above {here})")
    assert not upward, f"{path.relative_to(ROOT)} imports upwards: {upward}"


def test_the_check_sees_a_lazy_upward_import(tmp_path: Path) -> None:
    """The scan is not vacuous: an import inside a function is found and ranked above models."""
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from fg_motioncomm.running.replay import replay\n    return replay\n")
    mods = [m for _, m in imported_modules(probe, package="fg_motioncomm.models")]
    assert "fg_motioncomm.running.replay" in mods
    assert RANKS[part_of("fg_motioncomm.running.replay")] > RANKS[part_of("fg_motioncomm.models.probe")]


def test_the_package_version_is_the_projects() -> None:
    """``fgmc --version`` and experiment folders record the version pyproject.toml installs."""
    import re

    from fg_motioncomm.version import __version__

    text = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'^version = "([^"]+)"', text, re.M).group(1) == __version__
