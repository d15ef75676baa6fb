"""Loaders, DUT map and the published ETH/UCY check on the real data in ``../shared/data``.

Skipped (with the reason) when the data folder is absent; ``$PEDMPC_DATA`` overrides it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import data_root

DATA = data_root()
pytestmark = [
    pytest.mark.data,
    pytest.mark.skipif(
        not DATA.is_dir(),
        reason=f"real pedestrian data not found at {DATA} "
        "(set PEDMPC_DATA or put the shared data at ../shared/data)",
    ),
]


def _mean_speed(tracks) -> float:
    # README: average of each trajectory's mean speed over ~0.4 s displacements
    return float(np.mean([t.speed[4:].mean() for t in tracks if len(t) > 5]))


@pytest.fixture(scope="module")
def dut():
    from prediction.evaluation.datasets import load_dut

    return load_dut(DATA)


@pytest.fixture(scope="module")
def dut_graph():
    from prediction.maps import get_map

    return get_map("dut_intersection")


# ---------------------------------------------------------------------------- the required check
def test_eth_ucy_constant_velocity_reproduces_published_ade_fde():
    """Schoeller et al. (CVM, after their data-loading fix): mean over eth, hotel, univ,
    zara1, zara2 of ADE / FDE = 0.39 / 0.83 m (8 observed, 12 predicted at 0.4 s)."""
    from prediction.evaluation.runner import constant_velocity_benchmark

    res = constant_velocity_benchmark(DATA)
    ade, fde = res["mean"]
    assert abs(ade - 0.39) <= 0.03, res
    assert abs(fde - 0.83) <= 0.03, res
    assert set(res) == {"eth", "hotel", "univ", "zara1", "zara2", "mean"}


# ---------------------------------------------------------------------------- DUT
def test_dut_units_frames_and_counts(dut):
    from prediction.evaluation.datasets import DUT_CLIPS, DUT_FPS

    assert len(DUT_CLIPS) == 17 and {t.clip for t in dut} == set(DUT_CLIPS)
    # README: 774 trajectories; 5 of them are 4 frames (0.17 s) long, shorter than one 0.1 s
    # step of the resampled grid, and are dropped
    assert len(dut) == 769
    for t in dut[:50]:
        np.testing.assert_allclose(np.diff(t.t), 0.1, atol=1e-9)
    assert _mean_speed(dut) == pytest.approx(1.25, abs=0.03)  # README: 1.25 m/s
    share = np.mean(["road_crossing" in t.labels for t in dut])
    assert share == pytest.approx(0.24, abs=0.02)  # README: 24 % cross the centre band
    # time base: clip 01 lasts (last frame - first frame) / 23.976 s
    raw = np.loadtxt(
        DATA / "dut/trajectories_filtered/intersection_01_traj_ped_filtered.csv",
        delimiter=",",
        skiprows=1,
        usecols=(1,),
    )
    span = (raw.max() - raw.min()) / DUT_FPS
    c1 = [t for t in dut if t.clip == "intersection_01"]
    assert max(t.t[-1] for t in c1) - min(t.t[0] for t in c1) == pytest.approx(span, abs=0.11)


def test_dut_alignment_is_reproducible_and_applied():
    from prediction.evaluation.datasets import DUT_CLIPS, dut_offsets, estimate_dut_offsets, load_dut

    shipped = dut_offsets()
    est = estimate_dut_offsets(DATA)
    assert set(shipped) == set(est) == set(DUT_CLIPS)
    for clip, (ox, oy) in shipped.items():
        assert est[clip] == pytest.approx((ox, oy), abs=0.06), clip
    raw = load_dut(DATA, clips=["intersection_10"], align=False)
    ali = load_dut(DATA, clips=["intersection_10"])
    np.testing.assert_allclose(
        ali[0].xy - raw[0].xy, np.broadcast_to(shipped["intersection_10"], raw[0].xy.shape), atol=1e-9
    )


def test_dut_map_fits_the_tracks(dut, dut_graph):
    from prediction.evaluation.runner import off_map_mask

    states = np.concatenate([t.states for t in dut])
    on = 1.0 - off_map_mask(dut_graph, states).mean()
    assert on > 0.85  # measured 0.89: the rest are diagonal jaywalkers
    # the zebra crossing strip lies across the road, at the crowd's main band (y down)
    geo = dut_graph.geometry("WK->EK")
    assert abs(math.degrees(geo.heading)) < 10
    ys = states[(states[:, 0] > 12) & (states[:, 0] < 19), 1]
    assert abs(np.median(ys) - 0.5 * (geo.p0[1] + geo.p1[1])) < 2.0


@pytest.fixture(scope="module")
def clip03_result(dut, dut_graph):
    """LQR and constant velocity on clip 03 at 1 s and 3 s (every mode and subset)."""
    from prediction.evaluation.runner import EvaluationConfig, build_predictors, evaluate

    tracks = [t for t in dut if t.clip == "intersection_03"]
    cfg = EvaluationConfig(horizons_s=(1.0, 3.0), stride_s=1.0)
    return evaluate(
        tracks, build_predictors(["lqr", "cv"], dut_graph), graph=dut_graph, config=cfg, progress=False
    )


def test_dut_runner_smoke(clip03_result):
    res, cfg = clip03_result, clip03_result.config
    subsets = {r["subset"] for r in res.rows}
    assert {"all", "road_crossing"} <= subsets <= {"all", "road_crossing", "standing", "fast", "off_map"}
    lqr_rows = res.select(predictor="lqr")
    assert {r["horizon_s"] for r in lqr_rows} == set(cfg.horizons_s)
    for r in lqr_rows:
        assert 0.0 < r["mean_euclidean"] < 3.0 and 0.5 < r["coverage"] <= 1.0
    assert res.n_off_map == sum(r["n_off_map"] for r in res.select(predictor="cv")[:1])


def test_documentation_figures_are_drawn(dut, dut_graph, clip03_result, tmp_path):
    """The functions that draw docs/figures/dut_map_overlay.png, dut_cv_before_after.png and the
    IMM curves and waiting pedestrian (on a small run here)."""
    from prediction.evaluation.figures import plot_dut_overlay
    from prediction.evaluation.imm_figures import draw_imm_figures, waiting_example
    from prediction.evaluation.report import draw_cv_figures
    from prediction.imm import IMMPredictor, imm_params

    overlay = tmp_path / "overlay.png"
    plot_dut_overlay(dut_graph, [t for t in dut if t.clip == "intersection_01"], overlay, root=DATA)
    cv = draw_cv_figures(clip03_result.rows, tmp_path, prefix="cv")
    example = waiting_example(dut)
    assert example is not None
    track, step = example
    imm = draw_imm_figures(
        clip03_result.rows,
        tmp_path,
        prefix="imm",
        subsets=["all", "road_crossing"],
        predictors=("lqr", "cv"),
        example=(IMMPredictor(dut_graph, imm_params("dut")), track, step, dut_graph),
    )
    assert [p.name for p in cv + imm] == [
        "cv_before_after.png",
        "imm_curves_mixture.png",
        "imm_curves_pruned.png",
        "imm_waiting_pedestrian.png",
    ]
    for p in (overlay, *cv, *imm):
        assert p.stat().st_size > 10_000, p


# ---------------------------------------------------------------------------- other datasets
def test_citr_units_and_counts():
    from prediction.evaluation.datasets import CITR_FPS, load_citr

    tracks = load_citr(DATA)
    assert len(tracks) == 318  # README: 318 pedestrian trajectories
    assert _mean_speed(tracks) == pytest.approx(1.24, abs=0.03)
    raw = np.loadtxt(
        DATA / "citr/trajectories_filtered/p2p_uni/unidirection_no_vehicle_01_traj_ped_filtered.csv",
        delimiter=",",
        skiprows=1,
        usecols=(0, 1),
    )
    first = raw[raw[:, 0] == raw[0, 0], 1]
    t = next(t for t in tracks if t.clip == "p2p_uni/unidirection_no_vehicle_01")
    assert t.t[0] == pytest.approx(first.min() / CITR_FPS, abs=0.1)


def test_eth_ucy_time_base():
    from prediction.evaluation.datasets import load_eth_ucy

    eth = load_eth_ucy(DATA, files=["biwi_eth"])
    eth_conv = load_eth_ucy(DATA, files=["biwi_eth"], physical_time=False)
    hotel = load_eth_ucy(DATA, files=["biwi_hotel"])
    assert len(eth) == 360 and len(hotel) == 389
    assert _mean_speed(eth) == pytest.approx(1.43, abs=0.05)  # true time base (2/3 s)
    assert _mean_speed(eth_conv) == pytest.approx(2.38, abs=0.05)  # 0.4 s convention
    assert _mean_speed(hotel) == pytest.approx(1.16, abs=0.03)


def test_vru_units_and_counts():
    from prediction.evaluation.datasets import load_vru

    moving = load_vru(DATA, categories=["moving"])
    assert len(moving) == 288
    assert _mean_speed(moving) == pytest.approx(1.39, abs=0.03)
    xy = np.concatenate([t.xy for t in moving])
    assert -4.95 <= xy[:, 0].min() and xy[:, 0].max() <= 5.35
    assert -7.75 <= xy[:, 1].min() and xy[:, 1].max() <= 9.45


def test_missing_clip_names_the_path():
    from prediction.errors import DataError
    from prediction.evaluation.datasets import load_dut

    with pytest.raises(DataError, match="intersection_99"):
        load_dut(DATA, clips=["intersection_99"])


def test_shipped_parameter_set_provenance():
    from prediction.evaluation.identification import identified_set

    meta = identified_set("dut").meta
    assert len(meta["clips"]) == 17
    path = Path(__file__).resolve().parents[1] / "prediction/evaluation/identified_params.json"
    assert "dut" in json.loads(path.read_text())


def test_imm_beats_constant_velocity_on_a_dut_clip(dut, dut_graph):
    """Regression guard of the shipped ``dut`` set (in-sample on this clip): the mixture is
    at least as accurate as constant velocity and its 99 % coverage stays in [0.97, 1]."""
    from prediction.evaluation.identification import identified_set
    from prediction.evaluation.runner import EvaluationConfig, build_predictors, evaluate

    tracks = [t for t in dut if t.clip in ("intersection_03", "intersection_07")]
    ident = identified_set("dut")
    preds = build_predictors(
        ["imm", "cv"], dut_graph, cv_accel_noise=ident.cv_accel_noise, cv_initial_cov=ident.cv_initial_cov
    )
    cfg = EvaluationConfig(horizons_s=(1.0, 3.0, 5.0), stride_s=1.0, modes=("mixture",))
    res = evaluate(tracks, preds, graph=dut_graph, config=cfg, progress=False)
    rows = {(r["predictor"], r["horizon_s"]): r for r in res.select(mode="mixture")}
    for h in (1.0, 3.0, 5.0):
        assert rows[("imm", h)]["mean_euclidean"] <= rows[("cv", h)]["mean_euclidean"]
        assert rows[("imm", h)]["nll"] < rows[("cv", h)]["nll"]
        assert 0.97 <= rows[("imm", h)]["coverage"] <= 1.0
