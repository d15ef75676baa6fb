"""Compiled (numba) kernels of the planner's per-step geometry.

Each kernel replaces a few dozen small numpy calls (whose overhead, not their arithmetic, was
most of a step's Python time) by one call. The floating-point operations are those of the
numpy formulations, in the same order (elementwise ``+ - * /``, ``sqrt`` and the C library's
``cos``, ``sin``, ``atan2`` and ``hypot``, as numpy uses them on x86-64 without AVX-512), so
the results are the same to the last bit there; ``tests/test_planner_kernels.py`` checks
them against numpy references. Reductions keep numpy's semantics: the first minimum wins,
a NaN propagates through ``min``/``argmin``, ``maximum`` keeps its first operand on ties.

Path data ``geo (S, 11)``: columns :data:`GEO_COLUMNS`; ``ends (9,)``: :data:`END_FIELDS`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

GEO_COLUMNS = ("ax", "ay", "dx", "dy", "l2", "length", "s0", "s1", "cos", "sin", "heading")
"""Per segment: start point [m], vector [m], squared length [m^2], length [m], arc length at
start and end [m], direction cosines, heading [rad] (unwrapped)."""
AX, AY, DX, DY, L2, LEN, S0, S1, COS, SIN, HEAD = range(11)
END_FIELDS = ("cos0", "sin0", "cos1", "sin1", "length", "x0", "y0", "x1", "y1")
"""Direction of the first and of the last segment, path length [m], first and last vertex [m]
(the extensions of the path beyond its ends)."""
TWO_PI = 2 * math.pi
#: Offset [m] of parked (unused) slots from the ego's predicted position, and their radius [m].
PARK_OFFSET = 1000.0
PARK_RADIUS = 1000.0


@njit(cache=True)
def _max(a: float, b: float) -> float:
    """``numpy.maximum`` of two floats (NaN propagates; ``a`` on ties)."""
    return a if (a >= b or a != a) else b


@njit(cache=True)
def _min(a: float, b: float) -> float:
    """``numpy.minimum`` of two floats (NaN propagates; ``a`` on ties)."""
    return a if (a <= b or a != a) else b


@njit(cache=True)
def arc_length(
    px: float,
    py: float,
    geo: np.ndarray,
    ends: np.ndarray,
    i0: int,
    i1: int,
    lo: float,
    hi: float,
    masked: bool,
) -> float:
    """Arc length [m] of the closest point of segments ``i0 .. i1 - 1`` to ``(px, py)``; with
    ``masked`` only segments overlapping ``[lo, hi]`` [m] count (none: the first segment's
    point, as ``argmin`` over an all-``inf`` row). Beyond the ends, the projection on the end
    tangent."""
    best, s_best, found = np.inf, 0.0, False
    s_first = 0.0
    for i in range(i0, i1):
        rx = px - geo[i, AX]
        ry = py - geo[i, AY]
        t = (rx * geo[i, DX] + ry * geo[i, DY]) / geo[i, L2]
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
        ex = rx - t * geo[i, DX]
        ey = ry - t * geo[i, DY]
        d2 = ex * ex + ey * ey
        s = geo[i, S0] + t * geo[i, LEN]
        if i == i0:
            s_first = s
        if masked and (geo[i, S1] < lo or geo[i, S0] > hi):
            continue
        if d2 != d2:  # argmin returns the first NaN
            s_best, found = s, True
            break
        if d2 < best:
            best, s_best, found = d2, s, True
    if not found:
        s_best = s_first
    before = (px - ends[5]) * ends[0] + (py - ends[6]) * ends[1]
    beyond = ends[4] + (px - ends[7]) * ends[2] + (py - ends[8]) * ends[3]
    if before < 0:
        s_best = before
    if beyond > ends[4]:
        s_best = beyond
    return s_best


@njit(cache=True)
def segment_of(s: float, geo: np.ndarray) -> int:
    """Index of the segment holding arc length ``s`` [m] (the end ones beyond the ends; the
    last for NaN), ``searchsorted(side="right") - 1`` clipped."""
    n = geo.shape[0]
    if s != s:
        return n - 1
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        if geo[mid, S0] <= s:
            lo = mid + 1
        else:
            hi = mid
    return max(lo - 1, 0)


@njit(cache=True)
def project_points(
    p: np.ndarray,
    geo: np.ndarray,
    ends: np.ndarray,
    hints: np.ndarray,
    window: float,
    masked: bool,
    out: np.ndarray,
) -> None:
    """Arc lengths ``out (K,)`` of points ``p (K, 2)``; with ``masked`` only segments within
    ``window`` [m] of ``hints (K,)`` [m] (one entry: the same hint for all)."""
    n = geo.shape[0]
    for k in range(p.shape[0]):
        h = hints[0] if hints.shape[0] == 1 else hints[k]
        out[k] = arc_length(p[k, 0], p[k, 1], geo, ends, 0, n, h - window, h + window, masked)


@njit(cache=True)
def lateral_offsets(p: np.ndarray, geo: np.ndarray, ends: np.ndarray, out: np.ndarray) -> None:
    """Signed lateral offsets ``out (K,)`` [m] (left positive) of points ``p (K, 2)`` from
    their closest path points."""
    n = geo.shape[0]
    for k in range(p.shape[0]):
        px, py = p[k, 0], p[k, 1]
        s = arc_length(px, py, geo, ends, 0, n, 0.0, 0.0, False)
        i = segment_of(s, geo)
        t = s - geo[i, S0]
        x = geo[i, AX] + t * geo[i, COS]
        y = geo[i, AY] + t * geo[i, SIN]
        out[k] = -geo[i, SIN] * (px - x) + geo[i, COS] * (py - y)


@njit(cache=True)
def window_segments(geo: np.ndarray, lo: float, hi: float) -> tuple[int, int]:
    """Segments ``i0 .. i1 - 1`` overlapping ``[lo, hi]`` [m]: all for NaN bounds, the first
    alone for none (a search over them finds the masked search's point)."""
    n = geo.shape[0]
    if lo != lo or hi != hi:
        return 0, n
    i0 = 0  # first segment ending at or after lo (s1 increasing)
    while i0 < n and geo[i0, S1] < lo:
        i0 += 1
    i1 = n  # one past the last segment starting at or before hi (s0 increasing)
    while i1 > 0 and geo[i1 - 1, S0] > hi:
        i1 -= 1
    return (i0, i1) if i0 < i1 else (0, 1)


@njit(cache=True)
def fill_reference(
    out: np.ndarray,
    guess: np.ndarray,
    s0: float,
    geo: np.ndarray,
    ends: np.ndarray,
    hint: float,
    window: float,
    v_ref: float,
) -> None:
    """Per-step references ``out (N+1, 5)`` ``[x, y, psi, v, s]`` of guess states
    ``(N+1, >=3)``: step 0 at ``s0`` [m], the others projected on the segments within
    ``window`` [m] of ``hint`` [m], arc lengths made monotone, headings unwrapped to the
    guess's, speed ``v_ref`` [m/s]."""
    i0, i1 = window_segments(geo, hint - window, hint + window)
    acc = s0
    out[0, 4] = s0
    for k in range(1, out.shape[0]):
        acc = _max(acc, arc_length(guess[k, 0], guess[k, 1], geo, ends, i0, i1, 0.0, 0.0, False))
        out[k, 4] = acc
    for k in range(out.shape[0]):
        s = out[k, 4]
        i = segment_of(s, geo)
        t = s - geo[i, S0]
        psi = geo[i, HEAD]
        out[k, 0] = geo[i, AX] + t * geo[i, COS]
        out[k, 1] = geo[i, AY] + t * geo[i, SIN]
        out[k, 2] = psi + TWO_PI * np.rint((guess[k, 2] - psi) / TWO_PI)
        out[k, 3] = v_ref


@njit(cache=True)
def fill_slots(
    out: np.ndarray,
    centers: np.ndarray,
    semi_axes: np.ndarray,
    growth: np.ndarray,
    params: np.ndarray,
    ego: np.ndarray,
) -> None:
    """Slot parameters ``out (N, n_slots, 5)`` ``[cx, cy, E11, E12, E22]`` of steps ``1..N``:
    per step the tracks nearest to ``ego (N+1, >=2)`` (centre distance minus the grown major
    semi-axis; a stable order), the remaining slots parked.

    ``centers (T, N+1, 2)``, ``semi_axes (T, N+1, 2)``, ``growth (T,)`` [m] and the shape
    parameters ``params (T, N+1, 3)`` of the tracks.
    """
    n_steps, n_slots = out.shape[0], out.shape[1]
    n_tracks = centers.shape[0]
    used = min(n_tracks, n_slots)
    dist = np.empty(n_tracks)
    taken = np.empty(n_tracks, dtype=np.bool_)
    park = 1.0 / PARK_RADIUS**2
    for k in range(n_steps):
        ex, ey = ego[k + 1, 0], ego[k + 1, 1]
        for r in range(used, n_slots):
            out[k, r, 0] = ex + PARK_OFFSET
            out[k, r, 1] = ey + PARK_OFFSET
            out[k, r, 2] = park
            out[k, r, 3] = 0.0
            out[k, r, 4] = park
        for j in range(n_tracks):
            dist[j] = math.hypot(centers[j, k + 1, 0] - ex, centers[j, k + 1, 1] - ey) - (
                semi_axes[j, k + 1, 0] + growth[j]
            )
            taken[j] = False
        for r in range(used):
            best = -1
            for j in range(n_tracks):
                if taken[j]:
                    continue
                if best < 0 or dist[j] < dist[best] or (dist[best] != dist[best] and dist[j] == dist[j]):
                    best = j
            taken[best] = True
            out[k, r, 0] = centers[best, k + 1, 0]
            out[k, r, 1] = centers[best, k + 1, 1]
            for m in range(3):
                out[k, r, 2 + m] = params[best, k + 1, m]


@njit(cache=True)
def fill_params(
    p: np.ndarray,
    n_ref: int,
    guess: np.ndarray,
    z0: np.ndarray,
    s0: float,
    geo: np.ndarray,
    ends: np.ndarray,
    consts: np.ndarray,
    centers: np.ndarray,
    semi_axes: np.ndarray,
    growth: np.ndarray,
    params: np.ndarray,
) -> None:
    """The solver parameters ``p = [z0, reference (N+1, 5), slots (N, n_slots, 5), left,
    right, s_stop]`` for guess states ``(N+1, >=3)``: see :func:`fill_reference` and
    :func:`fill_slots`; ``consts = [hint, window, v_ref, left, right, s_stop]``."""
    nz = z0.shape[0]
    n1 = guess.shape[0]
    for i in range(nz):
        p[i] = z0[i]
    ref = p[nz : nz + n1 * n_ref].reshape((n1, n_ref))
    fill_reference(ref, guess, s0, geo, ends, consts[0], consts[1], consts[2])
    n_slots = (p.shape[0] - nz - n1 * n_ref - 3) // (5 * (n1 - 1))
    slots = p[nz + n1 * n_ref : p.shape[0] - 3].reshape((n1 - 1, n_slots, 5))
    fill_slots(slots, centers, semi_axes, growth, params, guess)
    for i in range(3):
        p[p.shape[0] - 3 + i] = consts[3 + i]


@njit(cache=True)
def min_ellipse_value(
    states: np.ndarray, offsets: np.ndarray, centers: np.ndarray, params: np.ndarray
) -> float:
    """Smallest ``(p - c)^T E (p - c)`` over tracks ``centers (T, N+1, 2)``, ``params
    (T, N+1, 3)``, the discs at ``offsets`` [m] along the heading and steps ``1..N`` of
    ``states (N+1, 4)`` (``inf`` without tracks, NaN if any value is NaN)."""
    q_min = np.inf
    for k in range(1, states.shape[0]):
        c, s = math.cos(states[k, 2]), math.sin(states[k, 2])
        for d in range(offsets.shape[0]):
            px = states[k, 0] + offsets[d] * c
            py = states[k, 1] + offsets[d] * s
            for j in range(centers.shape[0]):
                dx = px - centers[j, k, 0]
                dy = py - centers[j, k, 1]
                q = params[j, k, 0] * dx * dx + 2.0 * params[j, k, 1] * dx * dy + params[j, k, 2] * dy * dy
                if q != q:
                    return q
                if q < q_min:
                    q_min = q
    return q_min


@njit(cache=True)
def plan_faults(
    states: np.ndarray,
    controls: np.ndarray,
    steer_prev: float,
    vmax: np.ndarray,
    geo: np.ndarray,
    ends: np.ndarray,
    hint: float,
    window: float,
    left: float,
    right: float,
    two_b: float,
    s_stop: float,
    rate_step: float,
    dt: float,
    out: np.ndarray,
) -> None:
    """Constraint excesses of a finite plan ``states (N+1, 4)``, ``controls (N, 2)`` into
    ``out (4,)``: corridor exit [m], stop-condition excess ``s + v^2 / (2 b) - s_stop`` [m]
    (arc lengths within ``window`` of ``hint``), speed-bound excess [m/s] over ``vmax (N,)``
    and steering-rate excess [rad/s] over ``rate_step / dt`` (each 0 when met)."""
    n = geo.shape[0]
    lat_hi, lat_lo, stop, speed = -np.inf, -np.inf, -np.inf, -np.inf
    for k in range(1, states.shape[0]):
        px, py, v = states[k, 0], states[k, 1], states[k, 3]
        s = arc_length(px, py, geo, ends, 0, n, 0.0, 0.0, False)
        i = segment_of(s, geo)
        t = s - geo[i, S0]
        lat = -geo[i, SIN] * (px - (geo[i, AX] + t * geo[i, COS])) + geo[i, COS] * (
            py - (geo[i, AY] + t * geo[i, SIN])
        )
        lat_hi = max(lat_hi, lat - left)
        lat_lo = max(lat_lo, -right - lat)
        s_win = arc_length(px, py, geo, ends, 0, n, hint - window, hint + window, True)
        stop = max(stop, s_win + v * v / two_b - s_stop)
        speed = max(speed, v - vmax[k - 1], -v)
    rate = 0.0
    prev = steer_prev
    for k in range(controls.shape[0]):
        rate = max(rate, abs(controls[k, 1] - prev))
        prev = controls[k, 1]
    out[0] = max(0.0, lat_hi, lat_lo)
    out[1] = max(0.0, stop)
    out[2] = max(0.0, speed)
    out[3] = (rate - rate_step) / dt


@njit(cache=True)
def all_finite(a: np.ndarray) -> bool:
    """No NaN or inf in the 2-D array ``a``."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if not math.isfinite(a[i, j]):
                return False
    return True


@njit(cache=True)
def unpack_plan(
    w: np.ndarray,
    stride: int,
    nz: int,
    u_lo: np.ndarray,
    u_hi: np.ndarray,
    with_states: bool,
    states: np.ndarray,
    controls: np.ndarray,
) -> None:
    """The plan of the stage-ordered variables ``w`` (stage ``k`` at ``k * stride``, its
    input at ``nz`` after its state): ``controls (N, 2)`` clipped to ``[u_lo, u_hi]`` and, if
    ``with_states``, ``states (N+1, 4)`` with the speeds of steps ``1..N`` raised to 0."""
    n = controls.shape[0]
    for k in range(n):
        for i in range(2):
            controls[k, i] = _min(_max(w[k * stride + nz + i], u_lo[i]), u_hi[i])
    if not with_states:
        return
    for k in range(n + 1):
        for i in range(4):
            states[k, i] = w[k * stride + i]
        if k > 0:
            states[k, 3] = _max(states[k, 3], 0.0)


@njit(cache=True)
def check_plan(
    states: np.ndarray,
    controls: np.ndarray,
    offsets: np.ndarray,
    centers: np.ndarray,
    params: np.ndarray,
    steer_prev: float,
    vmax: np.ndarray,
    geo: np.ndarray,
    ends: np.ndarray,
    consts: np.ndarray,
    out: np.ndarray,
) -> None:
    """Check a plan: ``out = [finite, min ellipse value, corridor, stop, speed, rate]`` (the
    rest left unset when not finite); see :func:`min_ellipse_value` and :func:`plan_faults`
    (``consts = [hint, window, left, right, 2 b, s_stop, rate_step, dt]``)."""
    if not (all_finite(states) and all_finite(controls)):
        out[0] = 0.0
        return
    out[0] = 1.0
    out[1] = min_ellipse_value(states, offsets, centers, params) if centers.shape[0] else np.inf
    plan_faults(
        states,
        controls,
        steer_prev,
        vmax,
        geo,
        ends,
        consts[0],
        consts[1],
        consts[2],
        consts[3],
        consts[4],
        consts[5],
        consts[6],
        consts[7],
        out[2:],
    )


@njit(cache=True)
def positions_finite(means: np.ndarray, covs: np.ndarray) -> bool:
    """The positions ``means[..., :2]`` and their covariances ``covs[..., :2, :2]`` of every
    branch and step are finite."""
    for b in range(means.shape[0]):
        for k in range(means.shape[1]):
            for i in range(2):
                if not math.isfinite(means[b, k, i]):
                    return False
                for j in range(2):
                    if not math.isfinite(covs[b, k, i, j]):
                        return False
    return True


@njit(cache=True)
def resample(
    means: np.ndarray,
    covs: np.ndarray,
    j0: np.ndarray,
    j1: np.ndarray,
    w: np.ndarray,
    scale: np.ndarray,
    centers: np.ndarray,
    semi_axes: np.ndarray,
    angles: np.ndarray,
) -> None:
    """Branch positions and position covariances ``means (B, H+1, >=2)``, ``covs
    (B, H+1, >=2, >=2)`` interpolated between their steps ``j0`` and ``j1`` with weight ``w``
    of ``j1`` for each grid step, as ellipses: ``centers (B, N+1, 2)``, semi-axes ``scale *
    sqrt(eigenvalues)`` ``(B, N+1, 2)`` (major first) and major-axis ``angles (B, N+1)``
    (the closed-form 2x2 eigen-decomposition of :func:`prediction.gaussian.eig_sym2`)."""
    for b in range(means.shape[0]):
        for k in range(j0.shape[0]):
            i0, i1 = j0[k], j1[k]
            w1 = w[k]
            w0 = 1.0 - w1
            centers[b, k, 0] = w0 * means[b, i0, 0] + w1 * means[b, i1, 0]
            centers[b, k, 1] = w0 * means[b, i0, 1] + w1 * means[b, i1, 1]
            a = w0 * covs[b, i0, 0, 0] + w1 * covs[b, i1, 0, 0]
            c01 = w0 * covs[b, i0, 0, 1] + w1 * covs[b, i1, 0, 1]
            c10 = w0 * covs[b, i0, 1, 0] + w1 * covs[b, i1, 1, 0]
            c = w0 * covs[b, i0, 1, 1] + w1 * covs[b, i1, 1, 1]
            bb = 0.5 * (c01 + c10)
            mid = 0.5 * (a + c)
            rad = math.hypot(0.5 * (a - c), bb)
            semi_axes[b, k, 0] = scale[k] * math.sqrt(mid + rad)
            semi_axes[b, k, 1] = scale[k] * math.sqrt(_max(mid - rad, 0.0))
            angles[b, k] = 0.5 * math.atan2(2.0 * bb, a - c)


@njit(cache=True)
def resample_tracks(
    means: np.ndarray,
    covs: np.ndarray,
    j0: np.ndarray,
    j1: np.ndarray,
    w: np.ndarray,
    scale: np.ndarray,
    growth: np.ndarray,
    centers: np.ndarray,
    semi_axes: np.ndarray,
    angles: np.ndarray,
    params: np.ndarray,
) -> bool:
    """:func:`resample` then :func:`shape_params` grown by ``growth (B,)`` [m], after
    :func:`positions_finite` (False, nothing written: a non-finite position or covariance)."""
    if not positions_finite(means, covs):
        return False
    resample(means, covs, j0, j1, w, scale, centers, semi_axes, angles)
    shape_params(semi_axes, angles, growth, params)
    return True


@njit(cache=True)
def shape_params(semi_axes: np.ndarray, angles: np.ndarray, growth: np.ndarray, out: np.ndarray) -> None:
    """``(E11, E12, E22)`` ``out (T, K, 3)`` of ellipses ``semi_axes (T, K, 2)``, ``angles
    (T, K)`` grown by a disc of radius ``growth (T,)`` [m] (the trace-optimal outer
    Minkowski bound of :func:`prediction.gaussian.inflate_axes`, then
    :func:`prediction.gaussian.shape_matrix_from_axes`)."""
    for j in range(semi_axes.shape[0]):
        r2 = growth[j] * growth[j]
        tiny = r2 < 1e-24  # no disc
        for k in range(semi_axes.shape[1]):
            a0, a1 = semi_axes[j, k, 0], semi_axes[j, k, 1]
            if not tiny:
                q0, q1 = a0 * a0, a1 * a1
                p = _max(math.sqrt((q0 + q1) / (2.0 * r2)), 1e-12)
                a0 = math.sqrt((1.0 + 1.0 / p) * q0 + (1.0 + p) * r2)
                a1 = math.sqrt((1.0 + 1.0 / p) * q1 + (1.0 + p) * r2)
            a0, a1 = _max(a0, 1e-9), _max(a1, 1e-9)
            c, s = math.cos(angles[j, k]), math.sin(angles[j, k])
            i1 = 1.0 / (a0 * a0)
            i2 = 1.0 / (a1 * a1)
            out[j, k, 0] = i1 * c * c + i2 * s * s
            out[j, k, 1] = (i1 - i2) * c * s
            out[j, k, 2] = i1 * s * s + i2 * c * c
