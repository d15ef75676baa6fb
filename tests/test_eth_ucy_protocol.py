"""ETH/UCY map-span / test-span protocol (``prediction.evaluation.eth_ucy_protocol``): synthetic
checks of the span split and the windows (no data), and one real scene (skipped without data)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prediction.errors import ParameterError
from prediction.evaluation.eth_ucy_protocol import (
    METRICS,
    branch_errors,
    file_spans,
    format_markdown,
    imm_benchmark,
    schoeller_windows,
    split_frame,
)
from prediction.evaluation.metrics import ade_fde
from tests.conftest import data_root

DATA = data_root()
no_data = pytest.mark.skipif(
    not (DATA / "eth_ucy").is_dir(),
    reason=f"ETH/UCY data not found at {DATA / 'eth_ucy'} (set PEDMPC_DATA or "
    "put the shared data at ../shared/data)",
)


def _rows() -> np.ndarray:
    """Pedestrian 1 on frames 0..290, pedestrian 2 on frames 100..250 (step 10), walking in x."""
    out = []
    for pid, frames in ((1, range(0, 300, 10)), (2, range(100, 260, 10))):
        for f in frames:
            out.append([f, pid, 0.04 * f, float(pid)])
    return np.array(out[::-1], float)  # reversed: the functions must sort


def test_split_frame_and_test_span_windows():
    rows = _rows()
    split = split_frame(rows[:, 0], 0.5)
    assert split == 150.0  # 30 distinct frames 0..290: the first 15 (0..140) form the map span
    test = rows[rows[:, 0] >= split]
    obs, fut, first = schoeller_windows(test)
    # ped 1: 15 samples in the test span -> 6 windows; ped 2: 11 samples (150..250) -> 2 windows
    assert len(obs) == len(fut) == len(first) == 8
    assert first.min() >= split
    assert obs.shape[1:] == (8, 2) and fut.shape[1:] == (12, 2)
    assert np.isfinite(obs).all()
    # the last window of ped 2 has 10 samples: 2 future steps, the other 10 masked
    n_future = np.isfinite(fut[..., 0]).sum(axis=1)
    assert n_future.min() == 2 and n_future.max() == 7
    np.testing.assert_allclose(obs[:, 0, 0], 0.04 * first)


def test_split_frame_rejects_bad_fractions():
    frames = np.arange(10.0)
    assert split_frame(frames, 0.01) == 1.0  # both spans keep at least one frame
    assert split_frame(frames, 0.99) == 9.0
    for bad in (0.0, 1.0, -0.2, math.nan):
        with pytest.raises(ParameterError):
            split_frame(frames, bad)
    with pytest.raises(ParameterError):
        split_frame(np.array([5.0, 5.0]), 0.5)


def test_branch_errors_match_ade_fde():
    rng = np.random.default_rng(0)
    fut = rng.normal(size=(12, 2))
    fut[9:] = np.nan
    means = rng.normal(size=(3, 12, 2))
    ade, fde = branch_errors(fut, means)
    for b in range(3):
        assert (ade[b], fde[b]) == pytest.approx(ade_fde(fut[None], means[b][None]))


@pytest.fixture(scope="module")
def zara1():
    return imm_benchmark(DATA, scenes=["zara1"])


@pytest.mark.data
@no_data
def test_windows_same_rules_as_eth_ucy_windows():
    from prediction.evaluation.datasets import eth_ucy_path, eth_ucy_windows, read_eth_ucy_file

    obs, fut, _ = schoeller_windows(read_eth_ucy_file(eth_ucy_path("crowds_zara01", root=DATA)))
    ref_obs, ref_fut = eth_ucy_windows("crowds_zara01", root=DATA, protocol="schoeller")
    np.testing.assert_array_equal(obs, ref_obs)
    np.testing.assert_array_equal(fut, ref_fut)


@pytest.mark.data
@no_data
def test_test_windows_disjoint_from_map_span():
    sp = file_spans("crowds_zara01", DATA, map_fraction=0.5)
    assert len(sp.observed) > 500
    assert sp.first_frame.min() >= sp.split_frame
    last_map = max(tr.t[-1] for tr in sp.map_tracks) / 0.4 * 10.0  # back to frame numbers
    assert last_map < sp.split_frame


@pytest.mark.data
@no_data
def test_one_scene_benchmark(zara1):
    r = zara1["scenes"]["zara1"]
    assert r["failed"] is None, r["failed"]
    f = r["files"]["crowds_zara01"]
    assert f["first_window_frame"] >= f["split_frame"]
    assert r["windows"] == f["windows"] > 500 and r["edges"] == f["edges"] > 0
    assert 0.3 <= f["map_speed"] <= 2.5
    for key in (*METRICS, "cv_full_file"):
        assert len(r[key]) > 0 and all(math.isfinite(v) and 0.0 < v < 5.0 for v in r[key]), key
    cv, full = np.array(r["cv"]), np.array(r["cv_full_file"])
    assert not np.array_equal(cv, full)  # other windows
    assert np.abs(cv - full).max() < 0.15 * full.max()  # but the same predictor and data
    assert r["imm_min"][0] <= r["imm_most_likely"][0] and r["imm_min"][1] <= r["imm_most_likely"][1]
    assert r["imm_min"][0] <= r["imm_mixture"][0]
    assert zara1["mean"]["n_scenes"] == 1 and zara1["mean"]["cv"] == r["cv"]
    assert zara1["cv_full_file"]["mean"] == pytest.approx((0.39, 0.83), abs=0.02)
    table = format_markdown(zara1)
    assert "| zara1 |" in table and table.count("\n|") >= 3
