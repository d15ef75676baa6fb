"""Evaluation metrics, loaders' generic paths, runner and identification on synthetic data
(no dataset needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prediction import LQRPredictor, paper_intersection
from prediction.baselines.constant_velocity import ConstantVelocityPredictor
from prediction.contract import Branch, Prediction
from prediction.errors import DataError, ParameterError
from prediction.evaluation import metrics as M
from prediction.evaluation.datasets import (
    estimate_velocity,
    load_dut,
    load_generic_csv,
    make_track,
)
from prediction.evaluation.runner import Collected, EvaluationConfig, evaluate, start_points
from prediction.gaussian import gaussian_nll


# ---------------------------------------------------------------------------- paper's metrics
def test_errors_mean_and_l2_by_hand():
    meas = np.array([[1.0, 2.0], [3.0, -1.0], [0.0, 0.0]])
    pred = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0]])
    e = M.prediction_errors(meas, pred)  # eq. 6
    np.testing.assert_allclose(e, [[1, 2], [2, -2], [-1, -1]])
    np.testing.assert_allclose(M.mean_error(e), [2 / 3, -1 / 3])  # eq. 7
    assert M.l2_error(e) == pytest.approx(math.sqrt(4 / 9 + 1 / 9))  # eq. 8
    # the l2 of eq. 8 is a bias: opposite errors cancel, the Euclidean mean does not
    sym = np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert M.l2_error(sym) == 0.0
    assert M.mean_euclidean_error(sym) == 1.0


def test_delta_f_and_delta_lambda_by_hand():
    e = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 2.0], [0.0, -2.0]])
    P_meas = M.measured_covariance(e)
    np.testing.assert_allclose(P_meas, [[2 / 3, 0], [0, 8 / 3]])
    covs = np.array([np.eye(2), 2 * np.eye(2), np.eye(2), 2 * np.eye(2)])
    # ||P - I||_F = sqrt((1/3)^2 + (5/3)^2); ||P - 2I||_F = sqrt((4/3)^2 + (2/3)^2)
    f1, f2 = math.sqrt(1 / 9 + 25 / 9), math.sqrt(16 / 9 + 4 / 9)
    assert M.delta_frobenius(e, covs) == pytest.approx((f1 + f2) / 2)  # eq. 9
    # det P_meas = 16/9; det I = 1, det 2I = 4
    assert M.delta_lambda(e, covs) == pytest.approx(16 / 9 - 2.5)  # eq. 10


def test_ade_fde_with_missing_future():
    meas = np.array([[[1.0, 0], [2, 0], [3, 0]], [[0, 1.0], [np.nan, np.nan], [np.nan, np.nan]]])
    pred = np.zeros_like(meas)
    ade, fde = M.ade_fde(meas, np.nan_to_num(pred))
    assert ade == pytest.approx((2.0 + 1.0) / 2)
    assert fde == pytest.approx((3.0 + 1.0) / 2)


def test_coverage_of_calibrated_gaussian_is_099():
    rng = np.random.default_rng(0)
    n = 200_000
    L = np.array([[0.8, 0.0], [0.5, 0.3]])
    cov = L @ L.T
    pts = rng.standard_normal((n, 2)) @ L.T + [1.0, -2.0]
    means = np.tile([1.0, -2.0], (n, 1))
    covs = np.tile(cov, (n, 1, 1))
    assert M.coverage(pts, means, covs, 0.99) == pytest.approx(0.99, abs=0.002)
    assert M.coverage(pts, means, covs * 0.25, 0.99) < 0.9  # overconfident -> low coverage


def test_union_coverage_and_mixture_nll():
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 0.0]])
    means = np.array([[[0.0, 0], [10, 0]]] * 3)
    covs = np.tile(np.eye(2) * 0.1, (3, 2, 1, 1))
    w = np.array([[0.5, 0.5]] * 3)
    assert M.coverage(pts, means, covs, 0.99, weights=w) == pytest.approx(2 / 3)
    w0 = np.array([[1.0, 0.0]] * 3)  # padding branch ignored
    assert M.coverage(pts, means, covs, 0.99, weights=w0) == pytest.approx(1 / 3)
    one = M.gaussian_mixture_nll(pts, means[:, :1], covs[:, :1], np.ones((3, 1)))
    np.testing.assert_allclose(one, gaussian_nll(pts, means[:, 0], covs[:, 0]))


def test_score_horizon_single_branch():
    rng = np.random.default_rng(1)
    n = 5000
    meas = rng.standard_normal((n, 2)) * 0.5 + [0.2, 0.0]
    s = M.score_horizon(
        meas, np.zeros((n, 1, 2)), np.tile(0.25 * np.eye(2), (n, 1, 1, 1)), np.ones((n, 1)), horizon_s=1.0
    )
    assert s.n == n
    assert s.mean_error_x == pytest.approx(0.2, abs=0.03)
    assert s.l2 == pytest.approx(0.2, abs=0.03)
    assert s.coverage == pytest.approx(0.99, abs=0.01)
    assert abs(s.delta_f) < 0.05 and abs(s.delta_lambda) < 0.01


# ---------------------------------------------------------------------------- pruning
def test_prune_keeps_the_branch_the_track_follows():
    g = paper_intersection()
    pred = LQRPredictor(g).predict([-3.5, -10.0, 1.3, math.pi / 2], horizon=150)
    assert pred.n_branches > 1
    target = max(pred.branches, key=lambda b: len(b.edges))
    pruned = M.prune_to_track(pred, target.means[1:, :2], g)
    # kept: the target and the branches that leave it only at its last corner (the measured
    # track ends there, so their later turns cannot be told apart yet)
    assert all(b.edges[:-1] == target.edges[:-1] for b in pruned.branches)
    assert target.edges in [b.edges for b in pruned.branches]
    assert pruned.n_branches < pred.n_branches
    assert pruned.weights.sum() == pytest.approx(1.0)


def test_prune_without_graph_uses_mean_distance():
    H = 5
    means = np.zeros((H + 1, 4))
    a = means.copy()
    a[:, 0] = np.arange(H + 1)
    b = means.copy()
    b[:, 1] = np.arange(H + 1)
    covs = np.tile(np.eye(4), (H + 1, 1, 1))
    pred = Prediction(0.1, H, (Branch(("g1",), a, covs, (), 0.7), Branch(("g2",), b, covs, (), 0.3)))
    pruned = M.prune_to_track(pred, b[1:, :2])
    assert [br.edges for br in pruned.branches] == [("g2",)]
    assert pruned.branches[0].weight == 1.0


# ---------------------------------------------------------------------------- tracks & loaders
def test_make_track_resamples_and_estimates_causally():
    t = np.arange(0, 5.0, 1 / 23.976)
    xy = np.column_stack([1.2 * t * math.cos(0.3), 1.2 * t * math.sin(0.3)])
    tr = make_track("a", t, xy, ts=0.1)
    np.testing.assert_allclose(np.diff(tr.t), 0.1, atol=1e-9)
    np.testing.assert_allclose(tr.speed, 1.2, atol=1e-6)
    np.testing.assert_allclose(tr.heading, 0.3, atol=1e-6)
    assert tr.states.shape == (len(tr), 4)
    # causal: changing the future leaves the estimate at k unchanged
    xy2 = tr.xy.copy()
    xy2[30:] += 5.0
    s1, _ = estimate_velocity(tr.xy, 0.1)
    s2, _ = estimate_velocity(xy2, 0.1)
    np.testing.assert_allclose(s1[:30], s2[:30])


def test_generic_csv_roundtrip(tmp_path):
    p = tmp_path / "mine.csv"
    rows = ["track_id,t,x,y"]
    for k in range(30):
        rows.append(f"p1,{0.05 * k:.3f},{0.05 * k:.4f},1.0")
        rows.append(f"p2,{0.2 * k:.3f},0.0,{-0.2 * k:.4f}")
    p.write_text("\n".join(rows) + "\n")
    tracks = {t.id.split("/")[-1]: t for t in load_generic_csv(p)}
    assert set(tracks) == {"p1", "p2"}
    assert tracks["p1"].speed[5] == pytest.approx(1.0)
    assert tracks["p2"].heading[5] == pytest.approx(-math.pi / 2)
    assert tracks["p2"].ts == pytest.approx(0.1)


def test_generic_csv_errors_name_the_path(tmp_path):
    missing = tmp_path / "nope.csv"
    with pytest.raises(DataError, match="nope.csv"):
        load_generic_csv(missing)
    bad = tmp_path / "bad.csv"
    bad.write_text("id,time,x,y\n1,0,0,0\n")
    with pytest.raises(DataError, match=r"bad\.csv.*track_id"):
        load_generic_csv(bad)
    worse = tmp_path / "worse.csv"
    worse.write_text("track_id,t,x,y\n1,zero,0,0\n")
    with pytest.raises(DataError, match="worse.csv"):
        load_generic_csv(worse)


def test_missing_dataset_file_raises_data_error(tmp_path):
    with pytest.raises(DataError, match=str(tmp_path / "dut")):
        load_dut(tmp_path, clips=["intersection_01"], align=False)


# ---------------------------------------------------------------------------- runner
def _straight_tracks(n: int = 6):
    out = []
    for i in range(n):
        t = np.arange(0, 8.0, 0.1)
        th = 0.4 * i
        xy = np.column_stack([1.3 * t * math.cos(th), 1.3 * t * math.sin(th) + i])
        out.append(make_track(f"s/{i}", t, xy, ts=0.1, clip=f"c{i % 2}"))
    return out


def test_runner_constant_velocity_is_exact_on_straight_tracks():
    tracks = _straight_tracks()
    cfg = EvaluationConfig(horizons_s=(1.0, 3.0), stride_s=1.0)
    res = evaluate(tracks, {"cv": ConstantVelocityPredictor(0.1, 0.3)}, config=cfg, progress=False)
    rows = res.select(mode="pruned")
    assert [r["horizon_s"] for r in rows] == [1.0, 3.0]
    for r in rows:
        assert r["mean_euclidean"] < 1e-9 and r["coverage"] == 1.0
    sp = start_points(tracks, cfg)
    assert rows[0]["n"] == int((sp.future_steps >= 10).sum())
    md = res.to_markdown()
    assert "| cv | 1 |" in md


def test_runner_rejects_mismatched_sampling():
    tracks = _straight_tracks()
    with pytest.raises(ParameterError, match="ts"):
        evaluate(tracks, {"cv": ConstantVelocityPredictor(0.2)}, progress=False)
    with pytest.raises(ParameterError, match="multiple of ts"):
        EvaluationConfig(horizons_s=(0.25,))


def test_runner_counts_off_map_start_points():
    g = paper_intersection()
    t = np.arange(0, 6.0, 0.1)
    on = make_track("on", t, np.column_stack([np.full_like(t, -3.5), -15 + 1.2 * t]))
    off = make_track("off", t, np.column_stack([np.full_like(t, -12.0), -15 + 1.2 * t]))
    cfg = EvaluationConfig(horizons_s=(1.0,), stride_s=1.0)
    lqr = LQRPredictor(g, off_map="nearest")
    res = evaluate([on, off], {"lqr": lqr}, graph=g, config=cfg, progress=False)
    assert res.n_off_map == res.n_start_points // 2
    skipped = evaluate(
        [on, off],
        {"lqr": lqr},
        graph=g,
        config=EvaluationConfig(horizons_s=(1.0,), stride_s=1.0, off_map="skip"),
        progress=False,
    )
    assert skipped.select()[0]["n"] == res.select()[0]["n"] - res.n_off_map


def test_parse_horizons():
    from scenarios.commands.evaluate import parse_horizons

    assert parse_horizons("1,2,...,10") == tuple(float(x) for x in range(1, 11))
    assert parse_horizons("0.5,1") == (0.5, 1.0)
    with pytest.raises(ValueError, match="horizons"):
        parse_horizons("1,...")


# ---------------------------------------------------------------------------- identification
def test_fit_scales_recovers_calibrated_scale():
    from prediction.evaluation.identification import fit_scales

    rng = np.random.default_rng(2)
    n, s_true = 4000, 0.3
    z = rng.standard_normal((n, 2)) * math.sqrt(s_true)
    means = np.zeros((n, 1, 1, 2))
    unit = np.tile(np.eye(2), (n, 1, 1, 1, 1))
    pa = Collected(means, unit, np.ones((n, 1)), np.zeros((n, 1)))
    pb = Collected(means, unit * 1e-6, np.ones((n, 1)), np.zeros((n, 1)))
    fit = fit_scales(
        pa, pb, [z], [np.ones(n, bool)], np.geomspace(0.01, 10, 16), target_coverage=0.98, refine=2
    )
    assert fit.feasible and fit.coverage[0] >= 0.98
    assert s_true * 0.8 < fit.a < s_true * 1.6


def test_identified_sets():
    from prediction.evaluation.identification import identified_params, identified_set
    from prediction.model import ModelParams

    p = identified_params("dut")
    assert isinstance(p, ModelParams) and p.noise_isotropic
    s = identified_set("dut")
    assert s.cv_accel_noise >= 0 and s.cv_initial_cov.shape == (4, 4)
    with pytest.raises(ParameterError, match="known sets"):
        identified_set("nowhere")


def test_off_grid_fallback_and_history_passing():
    from prediction.errors import MapError
    from prediction.evaluation.runner import predict_batch
    from prediction.fallback import FallbackPredictor

    cv = ConstantVelocityPredictor(0.1)

    class Picky:
        name, ts = "picky", 0.1
        seen: list = []

        def predict(self, state, *, horizon, cov0=None, history=None):
            if state[0] < 0:
                raise MapError("off the grid")
            self.seen.append(None if history is None else len(history))
            return cv.predict(state, horizon=horizon)

    p = FallbackPredictor(Picky(), cv)
    states = np.array([[1.0, 0, 1, 0], [-1.0, 0, 1, 0]])
    out = predict_batch(p, states, 5, [np.zeros((3, 2)), np.zeros((4, 2))])
    assert len(out) == 2 and p.n_fallback == 1
    assert Picky.seen == [3]


def test_capped_predictor_gets_paired_rows():
    tracks = _straight_tracks()
    cfg = EvaluationConfig(horizons_s=(1.0,), stride_s=0.5, max_start_points={"slow": 5})
    preds = {"cv": ConstantVelocityPredictor(0.1), "slow": ConstantVelocityPredictor(0.1, 1.0)}
    res = evaluate(tracks, preds, config=cfg, progress=False)
    slow = res.select(predictor="slow")[0]
    paired = res.select(predictor="cv", subset="all [slow starts]")[0]
    assert slow["n"] == paired["n"] == 5
    assert res.select(predictor="cv")[0]["n"] > 5
