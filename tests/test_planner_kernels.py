"""The planner's compiled kernels against plain numpy formulations of the same quantities.

Kernels doing only ``+ - * /`` and ``sqrt`` must match to the last bit (the closed loop is
then the same as with numpy); those calling ``cos``, ``sin``, ``atan2`` or ``hypot`` to a few
ulp (the same C library function is used where numpy uses it, a vectorised variant could
differ in the last bits).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import MPCConfig, MPCPlanner, straight_path
from planner import _kernels as K
from planner.constraints import ObstacleTracks, as_obstacle_tracks, fill_slots, min_ellipse_value
from prediction.contract import Branch, Prediction
from prediction.gaussian import eig_sym2, shape_matrix_from_axes
from scenarios.routes import intersection_paths
from tests.synthetic_predictions import constant_velocity_prediction

PATHS = {**intersection_paths(), "short": straight_path((2.0, -50.0), math.pi / 2, 10.0)}
ULP = 4  # for kernels calling the C library's transcendental functions


# ------------------------------------------------------------------ numpy references
def project_reference(path, p, s_hint=None, window=15.0):
    """Arc lengths of the closest path points (every segment, masked by the hint window)."""
    flat = np.asarray(p, float).reshape(-1, 2)
    a, seg = path.points[:-1], np.diff(path.points, axis=0)
    L2 = np.einsum("ij,ij->i", seg, seg)
    rel = flat[:, None, :] - a[None]
    t = np.clip(np.einsum("kij,ij->ki", rel, seg) / L2, 0.0, 1.0)
    d2 = np.sum((rel - t[..., None] * seg[None]) ** 2, axis=-1)
    s_cand = path.s[:-1][None] + t * np.sqrt(L2)[None]
    c0, s0 = math.cos(path.headings[0]), math.sin(path.headings[0])
    c1, s1 = math.cos(path.headings[-1]), math.sin(path.headings[-1])
    first = (flat[:, 0] - path.points[0, 0]) * c0 + (flat[:, 1] - path.points[0, 1]) * s0
    last = path.length + (flat[:, 0] - path.points[-1, 0]) * c1 + (flat[:, 1] - path.points[-1, 1]) * s1
    if s_hint is not None:
        hint = np.broadcast_to(np.asarray(s_hint, float), flat.shape[:1])
        far = (path.s[1:][None] < hint[:, None] - window) | (path.s[:-1][None] > hint[:, None] + window)
        d2 = np.where(far, np.inf, d2)
    s_out = s_cand[np.arange(len(flat)), np.argmin(d2, axis=1)]
    s_out = np.where(first < 0, first, s_out)
    return np.where(last > path.length, last, s_out)


def lateral_reference(path, p):
    s = project_reference(path, p)
    i = np.clip(np.searchsorted(path.s, s, side="right") - 1, 0, len(path.headings) - 1)
    psi = path.headings[i]
    t = s - path.s[i]
    dx = p[:, 0] - (path.points[i, 0] + t * np.cos(psi))
    dy = p[:, 1] - (path.points[i, 1] + t * np.sin(psi))
    return -np.sin(psi) * dx + np.cos(psi) * dy


def points_near(path, rng, n):
    s = rng.uniform(-20.0, path.length + 20.0, n)
    return path.pose_at(s)[:, :2] + rng.normal(0.0, 3.0, (n, 2))


# ------------------------------------------------------------------ path geometry
@pytest.mark.parametrize("name", sorted(PATHS))
def test_projection_and_lateral_offset_are_the_numpy_ones(name) -> None:
    path, rng = PATHS[name], np.random.default_rng(7)
    for trial in range(60):
        p = points_near(path, rng, int(rng.integers(1, 40)))
        hint = None if trial % 3 == 0 else float(rng.uniform(-30.0, path.length + 30.0))
        window = float(rng.uniform(1.0, 60.0))
        np.testing.assert_array_equal(
            path.project(p, s_hint=hint, window=window), project_reference(path, p, hint, window)
        )
        hints = rng.uniform(0.0, path.length, len(p))
        np.testing.assert_array_equal(
            path.project(p, s_hint=hints, window=window), project_reference(path, p, hints, window)
        )
        np.testing.assert_array_equal(path.lateral_error(p), lateral_reference(path, p))
        assert path.project_point(p[0], hint, window) == project_reference(path, p[:1], hint, window)[0]
        if hint is not None:  # searching only the window's segments finds the same points
            i0, i1 = path.window_segments(hint, window)
            near = [K.arc_length(x, y, path.geo, path.ends, i0, i1, 0.0, 0.0, False) for x, y in p]
            np.testing.assert_array_equal(near, project_reference(path, p, hint, window))


def test_window_of_no_segment_falls_back_to_the_first() -> None:
    path = PATHS["left"]
    assert path.window_segments(path.length + 500.0, 10.0) == (0, 1)
    assert path.window_segments(math.nan, 10.0) == (0, len(path.headings))
    s1 = path.s[1:]
    for hint, window in ((50.0, 5.0), (110.0, 3.0), (path.length - 1.0, 20.0)):
        i0, i1 = path.window_segments(hint, window)
        inside = np.flatnonzero(~((s1 < hint - window) | (path.s[:-1] > hint + window)))
        assert (i0, i1) == (inside[0], inside[-1] + 1)
    p = np.array([[3.0, -60.0]])
    np.testing.assert_array_equal(
        path.project(p, s_hint=path.length + 500.0, window=10.0),
        project_reference(path, p, path.length + 500.0, 10.0),
    )


@pytest.mark.parametrize("name", ["left", "right"])
def test_reference_parameters_are_the_numpy_ones(name) -> None:
    path, rng = PATHS[name], np.random.default_rng(3)
    for _ in range(20):
        s0 = float(rng.uniform(50.0, path.length - 60.0))
        guess = np.empty((31, 4))
        guess[:, :2] = path.pose_at(s0 + 0.8 * np.arange(31))[:, :2] + rng.normal(0, 0.5, (31, 2))
        guess[:, 2] = rng.uniform(-7.0, 7.0, 31)
        guess[:, 3] = 8.0
        hint, window = s0 + 0.5 * 475.0, 0.5 * 475.0 + 10.0
        out = np.empty((31, 5))
        K.fill_reference(out, guess, s0, path.geo, path.ends, hint, window, 7.0)
        s = project_reference(path, guess[:, :2], hint, window)
        s[0] = s0
        s = np.maximum.accumulate(s)
        pose = path.pose_at(s)
        psi_r = pose[:, 2] + 2 * math.pi * np.round((guess[:, 2] - pose[:, 2]) / (2 * math.pi))
        np.testing.assert_array_equal(
            out, np.column_stack([pose[:, 0], pose[:, 1], psi_r, np.full(31, 7.0), s])
        )


# ------------------------------------------------------------------ obstacles
def elongated(position, velocity, angle: float) -> Prediction:
    """A constant-velocity prediction whose position ellipses are 3:1, rotated by ``angle``."""
    pred = constant_velocity_prediction(position, velocity, horizon=40, sigma_rate=0.2)
    b = pred.branches[0]
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    covs = b.covs.copy()
    covs[:, :2, :2] = rot @ np.diag([3.0, 1.0 / 3.0]) @ rot.T * b.covs[:, :1, :1]
    return Prediction(pred.ts, pred.horizon, (Branch(b.edges, b.means, covs),))


def crossing_tracks(n_steps=30, radii=None) -> ObstacleTracks:
    preds = [elongated((x, -40.0 + 2 * x), (1.3, -0.4 * x), 0.4 * x) for x in range(-3, 4)]
    conf = np.full(n_steps + 1, 0.99)
    return as_obstacle_tracks(preds, dt=0.1, n_steps=n_steps, confidences=conf, radii=radii, time_offset=0.05)


def test_resampled_ellipses_are_the_numpy_ones() -> None:
    preds = [
        constant_velocity_prediction(
            (x, -40.0), (1.3, 0.2 * x), horizon=25, ts=0.15, sigma_rate=0.1 + 0.05 * x
        )
        for x in range(4)
    ]
    preds.append(elongated((1.0, -45.0), (0.0, 1.3), 0.7))
    conf = np.linspace(0.95, 0.999, 31)
    tracks = as_obstacle_tracks(preds, dt=0.1, n_steps=30, confidences=conf, time_offset=0.07)
    t = 0.07 + 0.1 * np.arange(31)
    j = np.clip(t / 0.15, 0.0, 25.0)
    j0 = np.minimum(np.floor(j).astype(int), 25)
    j1 = np.minimum(j0 + 1, 25)
    w = (j - j0)[None, :, None]
    means = np.stack([p.branches[0].means[:, :2] for p in preds[:4]])
    covs = np.stack([p.branches[0].covs[:, :2, :2] for p in preds[:4]])
    pos = (1.0 - w) * means[:, j0] + w * means[:, j1]
    cov = (1.0 - w[..., None]) * covs[:, j0] + w[..., None] * covs[:, j1]
    lam, ang = eig_sym2(cov)
    from planner import mahalanobis_radius

    np.testing.assert_array_equal(tracks.centers[:4], pos)
    np.testing.assert_array_max_ulp(
        tracks.semi_axes[:4], mahalanobis_radius(conf)[None, :, None] * np.sqrt(lam), ULP
    )
    np.testing.assert_array_max_ulp(tracks.angles[:4], ang, ULP)
    # the other grid (ts = 0.1, 40 steps) is resampled separately
    other = as_obstacle_tracks(preds[4:], dt=0.1, n_steps=30, confidences=conf, time_offset=0.07)
    np.testing.assert_array_equal(tracks.centers[4:], other.centers)
    assert abs(float(np.ptp(other.angles))) < 1e-9 and abs(other.angles[0, 5] - 0.7) < 1e-9


@pytest.mark.parametrize("inflate", [0.0, 1e-14, 1.3])
def test_shape_parameters_are_the_gaussian_helpers(inflate) -> None:
    tracks = crossing_tracks(radii=np.linspace(0.0, 0.4, 7))
    E = shape_matrix_from_axes(tracks.semi_axes, tracks.angles, inflate=tracks.growth(inflate))
    np.testing.assert_array_max_ulp(
        tracks.shape_params(inflate), np.stack([E[..., 0, 0], E[..., 0, 1], E[..., 1, 1]], -1), ULP
    )


@pytest.mark.parametrize("n_slots", [3, 7, 10])
def test_slots_are_the_nearest_ellipses_in_a_stable_order(n_slots) -> None:
    tracks = crossing_tracks()
    rng = np.random.default_rng(5)
    ego = np.column_stack([np.full(31, 2.0), -50.0 + 0.8 * np.arange(31)])
    ego[5] = tracks.centers[0, 5]  # ties between tracks: the lower index first
    ego += rng.normal(0.0, 0.1, ego.shape)
    out = np.empty((30, n_slots, 5))
    assert fill_slots(out, tracks, ego, 1.3) == max(0, tracks.n_tracks - n_slots)
    c = tracks.centers[:, 1:]
    dist = np.hypot(*(c - ego[None, 1:]).transpose(2, 0, 1)) - (
        tracks.semi_axes[:, 1:, 0] + tracks.growth(1.3)
    )
    used = min(tracks.n_tracks, n_slots)
    order = np.argsort(dist, axis=0, kind="stable")[:used]
    steps = np.arange(30)[None]
    np.testing.assert_array_equal(out[:, :used, :2], c[order, steps].transpose(1, 0, 2))
    np.testing.assert_array_equal(
        out[:, :used, 2:], tracks.shape_params(1.3)[:, 1:][order, steps].transpose(1, 0, 2)
    )
    np.testing.assert_array_equal(
        out[:, used:, :2], np.broadcast_to(ego[1:, None] + 1000.0, (30, n_slots - used, 2))
    )
    np.testing.assert_array_equal(
        out[:, used:, 2:], np.broadcast_to([1e-6, 0.0, 1e-6], (30, n_slots - used, 3))
    )


def test_smallest_ellipse_value_is_the_numpy_one() -> None:
    tracks = crossing_tracks()
    rng = np.random.default_rng(2)
    states = np.column_stack(
        [
            2.0 + rng.normal(0, 0.5, 31),
            -48.0 + 0.7 * np.arange(31),
            math.pi / 2 + rng.normal(0, 0.2, 31),
            np.full(31, 7.0),
        ]
    )
    offsets = np.array([-1.67, 0.0, 1.67])
    st = states[1:]
    px = st[:, None, 0] + offsets[None, :] * np.cos(st[:, 2])[:, None]
    py = st[:, None, 1] + offsets[None, :] * np.sin(st[:, 2])[:, None]
    e = tracks.shape_params(1.3)[:, 1:, None]
    dx = px[None] - tracks.centers[:, 1:, None, 0]
    dy = py[None] - tracks.centers[:, 1:, None, 1]
    q = e[..., 0] * dx * dx + 2.0 * e[..., 1] * dx * dy + e[..., 2] * dy * dy
    np.testing.assert_array_max_ulp(min_ellipse_value(states, offsets, tracks, 1.3), np.min(q), ULP)
    states[7, 1] = np.nan
    assert math.isnan(min_ellipse_value(states, offsets, tracks, 1.3))


def test_plan_faults_are_the_numpy_ones() -> None:
    """Corridor, stop, speed and steering-rate excesses of a plan swerving on the left path."""
    planner = MPCPlanner(MPCConfig(horizon=30, n_slots=1, codegen=False))
    checker, path = planner._checker, PATHS["left"]
    rng = np.random.default_rng(11)
    s = 90.0 + 0.9 * np.arange(31)
    states = np.column_stack(
        [
            path.pose_at(s)[:, :2] + rng.normal(0, 1.5, (31, 2)),
            rng.uniform(0, 3, 31),
            rng.uniform(5.0, 16.0, 31),
        ]
    )
    controls = np.column_stack([rng.uniform(-5, 3, 30), rng.uniform(-0.5, 0.5, 30)])
    vmax = np.linspace(15.0, 9.0, 30)
    from planner.checks import Situation

    at = Situation(
        np.array([*states[0], 0.0, 0.1]), crossing_tracks(), path, 90.0, 120.0, vmax, np.zeros(1), np.zeros(1)
    )
    plan = checker.check(states, controls, at)
    corridor, faults = plan.corridor, plan.faults
    c = planner.config
    lat = lateral_reference(path, states[1:, :2])
    assert corridor == max(0.0, np.max(lat - c.corridor_left), np.max(-c.corridor_right - lat))
    s_win = project_reference(path, states[1:, :2], 90.0 + 0.5 * checker.reach, 0.5 * checker.reach + 10.0)
    stop = max(0.0, np.max(s_win + states[1:, 3] ** 2 / (2 * c.terminal_brake) - 120.0))
    speed = max(0.0, np.max(states[1:, 3] - vmax), np.max(-states[1:, 3]))
    steer = np.concatenate([[0.1], controls[:, 1]])
    rate = (np.max(np.abs(np.diff(steer))) - c.vehicle.steer_rate_max * c.dt) / c.dt
    assert faults == (
        f"stop-line violation {stop:.2f} m > tol {c.stop_tolerance:g} m",
        f"speed bound exceeded by {speed:.3g} m/s > tol {c.bound_tolerance:g} m/s",
        f"steering rate bound exceeded by {rate:.3g} rad/s > tol {c.bound_tolerance:g} rad/s",
    )
