"""The packages are layered: ``prediction`` imports neither ``planner`` nor ``scenarios``, and
``planner`` does not import ``scenarios`` (docs/architecture.md).

Every import statement of every module is read from its source (``ast``), including the lazy
ones inside functions and those under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN = {"prediction": ("planner", "scenarios"), "planner": ("scenarios",)}


def imported_modules(path: Path, root: Path = REPO) -> list[tuple[int, str]]:
    """``(line, module)`` of every import in the file (relative ones resolved from ``root``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            out.append((node.lineno, module))
    return out


def _sources(package: str) -> list[Path]:
    return sorted(p for p in (REPO / package).rglob("*.py") if "__pycache__" not in p.parts)


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_lower_layers_do_not_import_upper_ones(package):
    sources = _sources(package)
    assert len(sources) > 10  # the package's modules were found
    bad = [
        f"{path.relative_to(REPO)}:{line}: imports {module}"
        for path in sources
        for line, module in imported_modules(path)
        if module.split(".")[0] in FORBIDDEN[package]
    ]
    assert bad == []


def test_the_scan_sees_lazy_relative_and_type_checking_imports(tmp_path):
    sample = tmp_path / "prediction" / "evaluation" / "sample.py"
    sample.parent.mkdir(parents=True)
    sample.write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
        "    import scenarios.sweep\ndef f():\n    from planner import mpc\n"
        "    from . import runner\n    from ..graph import WalkGraph\n"
    )
    found = [m for _, m in imported_modules(sample, tmp_path)]
    assert found == ["typing", "scenarios.sweep", "planner", "prediction.evaluation", "prediction.graph"]
