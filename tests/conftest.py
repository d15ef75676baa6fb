"""Shared fixtures and data-location helpers for the test-suite."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
X0_PAPER = np.array([-3.5, -10.0, 1.0, np.pi / 2])
GOAL_PAPER = np.array([10.0, 3.5])


def data_root() -> Path:
    """``$PEDMPC_DATA`` or ``../shared/data`` relative to the repository root."""
    env = os.environ.get("PEDMPC_DATA")
    return Path(env) if env else ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def paper_graph():
    from prediction import paper_intersection

    return paper_intersection()


@pytest.fixture(scope="session")
def paper_predictor(paper_graph):
    from prediction import LQRPredictor

    return LQRPredictor(paper_graph)
