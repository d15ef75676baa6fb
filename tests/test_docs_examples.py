"""The code shown in the README and in docs/ is valid Python, and the README's API example runs."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCUMENTS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")])
PYTHON_BLOCK = re.compile(r"```python\n(.*?)```", re.S)


def python_blocks(path: Path) -> list[str]:
    """The fenced ``python`` code blocks of a markdown file, in order."""
    return PYTHON_BLOCK.findall(path.read_text(encoding="utf-8"))


def test_the_documents_show_python_examples():
    counts = {p.name: len(python_blocks(p)) for p in DOCUMENTS}
    assert counts["README.md"] >= 2
    assert sum(counts.values()) >= 10, counts


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda p: p.name)
def test_every_python_example_compiles(path):
    for i, block in enumerate(python_blocks(path)):
        compile(block, f"{path.name}[python block {i}]", "exec")  # a SyntaxError names the block


def test_the_readme_api_example_runs_and_plans():
    namespace: dict = {"print": lambda *args, **kwargs: None}
    exec(python_blocks(ROOT / "README.md")[0], namespace)
    plan, pred, ell = namespace["plan"], namespace["pred"], namespace["ell"]
    assert plan.status == "converged" and not plan.used_fallback
    assert np.all(np.isfinite(plan.control)) and plan.control.shape == (2,)
    assert pred.horizon == 40 and all(b.means.shape == (41, 4) for b in pred.branches)
    assert ell.centers.shape[-1] == 2 and np.all(ell.semi_axes > 0)
