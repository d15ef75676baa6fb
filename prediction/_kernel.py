"""Optional compiled kernels (numba) of the fast LQR prediction.

Same maths and branching rules as :meth:`prediction.lqr.LQRPredictor._grow_fast`, written as
scalar loops so that numba compiles them; used automatically when numba is installed
(``pip install 'pedmpc[fast]'``), tested against the numpy implementation. Without numba,
:data:`HAVE_NUMBA` is False and nothing here is compiled.

:func:`predict_kernel` makes a whole prediction in one call, without any per-branch Python
object:

- :func:`locate_roots`: the edges each state starts on (strip containment, heading, hand-over
  near an edge's end), the rules of :meth:`prediction.lqr.LQRPredictor._initial_segments`;
- :func:`grow_segments`: the segment tree of every root, breadth first, from the along-track
  component of the mean (the switch steps) and the state at each switch;
- :func:`branch_index`: the leaves (branches) ordered by edge sequence per pedestrian, their
  weights, edges and switch steps;
- :func:`fill_branches`: the per-branch means and covariances, each segment's steps computed
  once (into the first branch that follows it) and copied into the others.

The floating-point operations are those of the dense reference products in the same order
(products with exact zeros and ones of the rotations left out), so results are identical to
the previous dense kernel and equal to the numpy path to rounding.

Edge data ``geo (E, 11)``: columns :data:`GEO_COLUMNS`.
"""

from __future__ import annotations

import math

import numpy as np

try:  # pragma: no cover - exercised when numba is installed
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        def wrap(f):
            return f

        return wrap


GEO_COLUMNS = ("p0x", "p0y", "cos", "sin", "length", "heading", "v_ref", "has_succ", "dir_x",
               "dir_y", "half_width")
"""Columns of the edge array ``geo`` of the kernels (angles [rad], lengths [m], speed [m/s])."""

# columns of the int64 segment table ``segi`` and of the float table ``segf``
PARENT, EDGE, K0, END, PED, STOPPED = range(6)
SEGF_WIDTH = 21  # weight, x0 (4), P0 (16, world frame, row-major)


@njit(cache=True, fastmath=False)
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, fastmath=False)
def locate_roots(states, geo, succ_ptr, succ_idx, d, cos_reversal):
    """Root edges of every state (see :meth:`prediction.lqr.LQRPredictor._initial_segments`).

    Returns ``status (m,)`` (0: located; 1: on no strip with a matching heading, left to the
    caller's off-map policy) and per root: pedestrian, edge, weight and whether the reference is
    stopped (a dead end already passed).
    """
    m = states.shape[0]
    E = geo.shape[0]
    status = np.zeros(m, np.int64)
    cap = m * E  # at most every edge per state
    r_ped = np.empty(cap, np.int64)
    r_edge = np.empty(cap, np.int64)
    r_w = np.empty(cap)
    r_stop = np.zeros(cap, np.bool_)
    along = np.empty(E)
    lat = np.empty(E)
    hits = np.empty(E, np.int64)
    keep = np.empty(E, np.int64)
    handing = np.zeros(E, np.bool_)
    n = 0
    for i in range(m):
        x = states[i]
        nh = 0
        for e in range(E):
            dx = x[0] - geo[e, 0]
            dy = x[1] - geo[e, 1]
            a = dx * geo[e, 8] + dy * geo[e, 9]
            la = geo[e, 8] * dy - geo[e, 9] * dx
            hw = geo[e, 10]
            along[e] = a
            lat[e] = la
            on = abs(la) <= hw + 1e-9 and a >= -hw - 1e-9 and a <= geo[e, 4] + hw + 1e-9
            if on and math.cos(x[3] - geo[e, 5]) >= -1e-9:
                q = nh  # insertion into hits, stable, by |lateral|
                while q > 0 and abs(lat[hits[q - 1]]) > abs(la):
                    hits[q] = hits[q - 1]
                    q -= 1
                hits[q] = e
                nh += 1
        if nh == 0:
            status[i] = 1
            continue
        nk = _keep_roots(x, nh, hits, keep, handing, along, geo, succ_ptr, succ_idx, d, cos_reversal)
        w = 1.0 / nk
        for q in range(nk):
            e = keep[q]
            r_ped[n] = i
            r_edge[n] = e
            r_w[n] = w
            dead = succ_ptr[e + 1] == succ_ptr[e]
            r_stop[n] = dead and (x[0] - geo[e, 0]) * geo[e, 8] + (x[1] - geo[e, 1]) * geo[e, 9] >= geo[e, 4]
            n += 1
    return status, r_ped[:n], r_edge[:n], r_w[:n], r_stop[:n]


@njit(cache=True, fastmath=False)
def _contains(arr, n, v):
    for q in range(n):
        if arr[q] == v:
            return True
    return False


@njit(cache=True, fastmath=False)
def _keep_roots(x, nh, hits, keep, handing, along, geo, succ_ptr, succ_idx, d, cos_reversal):
    """Replace an edge handing over to a located successor by its successors (no U-turns)."""
    nk = 0
    for q in range(nh):
        e = hits[q]
        hand = False
        if geo[e, 4] - along[e] <= d:
            for p in range(succ_ptr[e], succ_ptr[e + 1]):
                if _contains(hits, nh, succ_idx[p]):
                    hand = True
        handing[q] = hand
        if not hand:
            keep[nk] = e
            nk += 1
    for q in range(nh):
        if handing[q]:
            e = hits[q]
            for p in range(succ_ptr[e], succ_ptr[e + 1]):
                j = succ_idx[p]
                if (not _contains(hits, nh, j) and not _contains(keep, nk, j)
                        and math.cos(x[3] - geo[j, 5]) > cos_reversal):
                    keep[nk] = j
                    nk += 1
    if nk == 0:
        keep[0] = hits[0]
        nk = 1
    return nk


@njit(cache=True, fastmath=False)
def _grow2(a, cap):
    out = np.empty((cap, a.shape[1]), a.dtype)
    for i in range(a.shape[0]):  # loops, not slice assignments: much faster to compile
        for k in range(a.shape[1]):
            out[i, k] = a[i, k]
    return out


@njit(cache=True, fastmath=False, inline="always")
def _row(Phi, P0p, a):
    """Row ``a`` of ``Phi @ P0p`` (4 scalars)."""
    return (Phi[a, 0] * P0p[0, 0] + Phi[a, 1] * P0p[1, 0] + Phi[a, 2] * P0p[2, 0] + Phi[a, 3] * P0p[3, 0],
            Phi[a, 0] * P0p[0, 1] + Phi[a, 1] * P0p[1, 1] + Phi[a, 2] * P0p[2, 1] + Phi[a, 3] * P0p[3, 1],
            Phi[a, 0] * P0p[0, 2] + Phi[a, 1] * P0p[1, 2] + Phi[a, 2] * P0p[2, 2] + Phi[a, 3] * P0p[3, 2],
            Phi[a, 0] * P0p[0, 3] + Phi[a, 1] * P0p[1, 3] + Phi[a, 2] * P0p[2, 3] + Phi[a, 3] * P0p[3, 3])


@njit(cache=True, fastmath=False, inline="always")
def _pp(t, Phi, n, b):
    """``n + sum_k t[k] Phi[b, k]``: one entry of ``Phi P0p Phi^T + N`` from row ``t`` of
    ``Phi P0p``, summed in the order of the dense reference product."""
    return n + t[0] * Phi[b, 0] + t[1] * Phi[b, 1] + t[2] * Phi[b, 2] + t[3] * Phi[b, 3]


@njit(cache=True, fastmath=False, inline="always")
def _cov_full(Phi, P0p, N, c, s, Pp, out):
    """World covariance ``T^T (Phi P0p Phi^T + N) T`` into ``out (4, 4)``.

    ``T`` rotates the position by the edge heading (``cos = c``, ``sin = s``) and keeps the
    speed and heading, so the products with its zero and unit entries are left out: the
    remaining terms are summed in the order of the dense product (same floating-point result).
    """
    for a in range(4):
        t = _row(Phi, P0p, a)
        for b in range(a, 4):
            acc = _pp(t, Phi, N[a * 4 + b], b)
            Pp[a, b] = acc
            Pp[b, a] = acc
    t00 = c * Pp[0, 0] - s * Pp[1, 0]
    t01 = c * Pp[0, 1] - s * Pp[1, 1]
    t10 = s * Pp[0, 0] + c * Pp[1, 0]
    t11 = s * Pp[0, 1] + c * Pp[1, 1]
    out[0, 0] = t00 * c - t01 * s
    out[0, 1] = out[1, 0] = t00 * s + t01 * c
    out[1, 1] = t10 * s + t11 * c
    for b in range(2, 4):
        out[0, b] = out[b, 0] = c * Pp[0, b] - s * Pp[1, b]
        out[1, b] = out[b, 1] = s * Pp[0, b] + c * Pp[1, b]
    out[2, 2] = Pp[2, 2]
    out[2, 3] = out[3, 2] = Pp[2, 3]
    out[3, 3] = Pp[3, 3]


@njit(cache=True, fastmath=False, inline="always")
def _cov_pos(Phi, P0p, N, c, s):
    """Position block ``(xx, xy, yy)`` [m^2] of :func:`_cov_full` (the same values)."""
    t = _row(Phi, P0p, 0)
    p00 = _pp(t, Phi, N[0], 0)
    p01 = _pp(t, Phi, N[1], 1)
    p11 = _pp(_row(Phi, P0p, 1), Phi, N[5], 1)
    t00 = c * p00 - s * p01
    t01 = c * p01 - s * p11
    t10 = s * p00 + c * p01
    t11 = s * p01 + c * p11
    return t00 * c - t01 * s, t00 * s + t01 * c, t10 * s + t11 * c


@njit(cache=True, fastmath=False, inline="always")
def _path_frame(P16, c, s, T, tmp, P0p):
    """``P0p = T P T^T``: a world covariance ``P16 (16,)`` in the path frame of an edge of
    heading ``(cos, sin) = (c, s)`` (``T`` is scratch, its speed and heading rows preset)."""
    T[0, 0] = c
    T[0, 1] = s
    T[1, 0] = -s
    T[1, 1] = c
    for a in range(4):
        for b in range(4):
            acc = 0.0
            for k in range(4):
                acc += T[a, k] * P16[k * 4 + b]
            tmp[a, b] = acc
    for a in range(4):
        for b in range(4):
            acc = 0.0
            for k in range(4):
                acc += tmp[a, k] * T[b, k]
            P0p[a, b] = acc


@njit(cache=True, fastmath=False, inline="always")
def _segment_start(x, stopped, g):
    """Path-frame error ``e0..e3`` of a segment's start state ``x`` to its reference (a point
    moving along the centre line of edge row ``g`` of ``geo`` from the projection of ``x``,
    or the end node once stopped), the reference's start ``ar0`` [m] and speed ``vr`` [m/s]."""
    c, s = g[2], g[3]
    rx = x[0] - g[0]
    ry = x[1] - g[1]
    along0 = rx * c + ry * s
    if stopped:
        vr = 0.0
        ar0 = g[4]
    else:
        vr = g[6]
        ar0 = along0
    return along0 - ar0, c * ry - s * rx, x[2] - vr, _wrap(x[3] - g[5]), ar0, vr


@njit(cache=True, fastmath=False, inline="always")
def _mean_step(Phi, e0, e1, e2, e3, ar0, vr, st, ts, g):
    """World mean ``(x, y, v, theta)`` at relative step ``st`` (``Phi = A_K^st``)."""
    c, s = g[2], g[3]
    err0 = Phi[0, 0] * e0 + Phi[0, 1] * e1 + Phi[0, 2] * e2 + Phi[0, 3] * e3
    err1 = Phi[1, 0] * e0 + Phi[1, 1] * e1 + Phi[1, 2] * e2 + Phi[1, 3] * e3
    err2 = Phi[2, 0] * e0 + Phi[2, 1] * e1 + Phi[2, 2] * e2 + Phi[2, 3] * e3
    err3 = Phi[3, 0] * e0 + Phi[3, 1] * e1 + Phi[3, 2] * e2 + Phi[3, 3] * e3
    al = ar0 + vr * (st * ts) + err0
    return g[0] + c * al - s * err1, g[1] + s * al + c * err1, vr + err2, g[5] + err3


@njit(cache=True, fastmath=False, inline="always")
def _switch_step(x, stopped, g, Phis, ts, d, last):
    """``(stop, hit)``: the first step ``1..last`` at which the segment's mean is within ``d``
    [m] of its edge's end (or, on a dead end, its reference reaches the end node), from the
    along-track component of the mean alone; ``(last, False)`` if none (or stopped)."""
    if stopped:
        return last, False
    e0, e1, e2, e3, ar0, vr = _segment_start(x, stopped, g)
    L = g[4]
    for st in range(1, last + 1):
        Phi = Phis[st]
        err0 = Phi[0, 0] * e0 + Phi[0, 1] * e1 + Phi[0, 2] * e2 + Phi[0, 3] * e3
        ref = ar0 + vr * (st * ts)
        cond = ref + err0 >= L - d if g[7] > 0.5 else ref >= L
        if cond:
            return st, True
    return last, False


@njit(cache=True, fastmath=False)
def grow_segments(r_ped, r_edge, r_w, r_stop, r_x0, r_P0, n_ped, horizon, d, ts, geo, table_of_edge,
                  powers, noise, succ_ptr, succ_idx, heading_consistent, max_branches):
    """Grow the segment trees of all roots (breadth-first queue; children after parents).

    A segment whose mean comes within ``d`` [m] of its edge's end hands over to every successor
    (weight split uniformly); on a dead end the reference stops at the end node. With
    ``heading_consistent`` a child starts from :func:`prediction.lqr.switch_state`. Only what
    decides the tree is computed here (the along-track mean, and the state at each switch
    step); :func:`fill_branches` computes the means and covariances.

    Returns
    -------
    n_seg : int
        Number of segments, or -1 when a pedestrian would get more than ``max_branches``.
    segi : ndarray (cap, 6) int64
        Per segment: parent, edge, k0, end, pedestrian, stopped (see :data:`PARENT` ...).
    segf : ndarray (cap, 21)
        Per segment: weight, start mean (world frame), start covariance in the path frame of
        its edge (row-major).
    """
    n = r_ped.shape[0]
    cap = max(4 * n, 16)
    segi, segf, n_branch = _root_table(r_ped, r_edge, r_w, r_stop, r_x0, r_P0, n_ped, cap)
    T = np.zeros((4, 4))
    T[2, 2] = 1.0
    T[3, 3] = 1.0
    tmp = np.empty((4, 4))
    Pp = np.empty((4, 4))
    P0p = np.empty((4, 4))
    P_stop = np.empty((4, 4))
    head = 0
    while head < n:
        j = head
        head += 1
        e = segi[j, EDGE]
        tv = table_of_edge[e]
        g = geo[e]
        stopped = segi[j, STOPPED] != 0
        stop, hit = _switch_step(segf[j, 1:5], stopped, g, powers[tv], ts, d, horizon - segi[j, K0])
        c, s = g[2], g[3]
        _path_frame(segf[j, 5:21], c, s, T, tmp, P0p)
        segi[j, END] = stop
        if hit:  # children: every successor, or (dead end) the same edge with a stopped reference
            if g[7] > 0.5:
                lo, hi, child_stopped = succ_ptr[e], succ_ptr[e + 1], False
            else:
                lo, hi, child_stopped = 0, 1, True
            ped = segi[j, PED]
            n_branch[ped] += hi - lo - 1
            if n_branch[ped] > max_branches:
                return -1, segi, segf
            if n + hi - lo > cap:
                cap = 2 * (n + hi - lo)
                segi = _grow2(segi, cap)
                segf = _grow2(segf, cap)
            _add_children(segi, segf, j, n, stop, P0p, geo, powers[tv, stop], noise[tv, stop], ts,
                          succ_idx, lo, hi, child_stopped, heading_consistent, Pp, P_stop)
            n += hi - lo
        for k in range(16):
            segf[j, 5 + k] = P0p[k // 4, k % 4]
    return n, segi, segf


@njit(cache=True, fastmath=False)
def _root_table(r_ped, r_edge, r_w, r_stop, r_x0, r_P0, n_ped, cap):
    """Segment tables (capacity ``cap``) holding the roots, and the branches per pedestrian."""
    segi = np.zeros((cap, 6), np.int64)
    segf = np.zeros((cap, SEGF_WIDTH))
    n_branch = np.zeros(n_ped, np.int64)
    for i in range(r_ped.shape[0]):
        segi[i, PARENT] = -1
        segi[i, EDGE] = r_edge[i]
        segi[i, PED] = r_ped[i]
        segi[i, STOPPED] = r_stop[i]
        segf[i, 0] = r_w[i]
        for k in range(4):
            segf[i, 1 + k] = r_x0[i, k]
        for k in range(16):
            segf[i, 5 + k] = r_P0[i, k]
        n_branch[r_ped[i]] += 1
    return segi, segf, n_branch


@njit(cache=True, fastmath=False)
def _add_children(segi, segf, j, n, stop, P0p, geo, Phi, N, ts, succ_idx, lo, hi, child_stopped,
                  heading_consistent, Pp, P_stop):
    """Rows ``n .. n + hi - lo`` of the tables: the children of segment ``j`` from its step
    ``stop`` (``Phi = A_K^stop``, ``N`` the noise sum; ``P0p`` its start covariance in the
    path frame): successors ``succ_idx[lo:hi]``, or the stopped reference on a dead end."""
    e = segi[j, EDGE]
    g = geo[e]
    e0, e1, e2, e3, ar0, vr = _segment_start(segf[j, 1:5], segi[j, STOPPED] != 0, g)
    mx, my, mv, mth = _mean_step(Phi, e0, e1, e2, e3, ar0, vr, stop, ts, g)
    _cov_full(Phi, P0p, N, g[2], g[3], Pp, P_stop)
    for q in range(lo, hi):
        segi[n, PARENT] = j
        segi[n, EDGE] = e if child_stopped else succ_idx[q]
        segi[n, K0] = segi[j, K0] + stop
        segi[n, PED] = segi[j, PED]
        segi[n, STOPPED] = child_stopped
        segf[n, 0] = segf[j, 0] / (hi - lo)
        segf[n, 1] = mx
        segf[n, 2] = my
        segf[n, 3] = mv
        segf[n, 4] = mth
        for k in range(16):
            segf[n, 5 + k] = P_stop[k // 4, k % 4]
        if heading_consistent and not child_stopped:
            _switch_state(segf[n, 1:5], segf[n, 5:21], g[2], g[3], g[5], g[6], geo[segi[n, EDGE]])
        n += 1


@njit(cache=True, fastmath=False)
def _switch_state(x, P16, c1, s1, hd1, v1, edata_to):
    """In place: :func:`prediction.lqr.switch_state` of ``x (4,)`` and ``P16 (16,)``."""
    c2, s2, hd2, v2 = edata_to[2], edata_to[3], edata_to[5], edata_to[6]
    eth = _wrap(x[3] - hd1)
    vx = x[2] * c1 - v1 * eth * s1
    vy = x[2] * s1 + v1 * eth * c1
    x[2] = vx * c2 + vy * s2
    lat = (-vx * s2 + vy * c2) / v2
    free = 1.0 if abs(lat) <= 0.5 * math.pi else 0.0  # prediction.lqr.MAX_HEADING_ERROR
    x[3] = hd2 + min(max(lat, -0.5 * math.pi), 0.5 * math.pi)
    J = np.eye(4)
    J[2, 2] = c1 * c2 + s1 * s2
    J[2, 3] = v1 * (-s1 * c2 + c1 * s2)
    J[3, 2] = free * (-c1 * s2 + s1 * c2) / v2
    J[3, 3] = free * v1 * (s1 * s2 + c1 * c2) / v2
    P = P16.reshape(4, 4)
    Q = J @ P @ J.T
    for a in range(4):
        for b in range(4):
            P16[a * 4 + b] = 0.5 * (Q[a, b] + Q[b, a])


@njit(cache=True, fastmath=False)
def _seq_less(a, la, b, lb, rank):
    """Edge sequence ``a[:la]`` before ``b[:lb]`` (lexicographic on edge-id ranks, a prefix
    first: the order of Python tuples of the ids)."""
    for q in range(min(la, lb)):
        if a[q] != b[q]:
            return rank[a[q]] < rank[b[q]]
    return la < lb


@njit(cache=True, fastmath=False)
def _leaf_chains(n_seg, segi):
    """Leaves (ascending segment id) and their chains root..leaf, padded with -1."""
    has_child = np.zeros(n_seg, np.bool_)
    depth = np.zeros(n_seg, np.int64)
    for i in range(n_seg):
        p = segi[i, PARENT]
        if p >= 0:  # a parent has a lower id than its children (breadth-first)
            has_child[p] = True
            depth[i] = depth[p] + 1
    n_leaf = 0
    max_depth = 0
    for i in range(n_seg):
        if not has_child[i]:
            n_leaf += 1
            max_depth = max(max_depth, depth[i])
    chains = _minus_ones(n_leaf, max_depth + 1)
    b = 0
    for i in range(n_seg):
        if not has_child[i]:
            j = i
            while j >= 0:
                chains[b, depth[j]] = j
                j = segi[j, PARENT]
            b += 1
    return chains


@njit(cache=True, fastmath=False)
def branch_index(n_seg, segi, segf, n_ped, rank):
    """The branches (leaves) of every pedestrian, ordered by edge sequence.

    Returns ``offsets (n_ped+1,)`` (branches of pedestrian ``i``: ``offsets[i]:offsets[i+1]``),
    ``weights (B,)`` (normalised per pedestrian), ``edges (B, D)`` (edge indices, consecutive
    repeats of a stopped dead end merged, -1 padded), ``switch_steps (B, D)`` (step at which
    each edge became the reference, 0 for the first, -1 padded) and ``chains (B, depth)``.
    """
    chains = _leaf_chains(n_seg, segi)
    n_leaf, depth = chains.shape
    seq = _minus_ones(n_leaf, depth)
    sw = _minus_ones(n_leaf, depth)
    seqlen = np.zeros(n_leaf, np.int64)
    counts = np.zeros(n_ped + 1, np.int64)
    total = np.zeros(n_ped)
    for b in range(n_leaf):
        L = 0
        for q in range(depth):
            sid = chains[b, q]
            if sid < 0:
                break
            if L > 0 and seq[b, L - 1] == segi[sid, EDGE]:
                continue  # the reference stopping on a dead end is not a new edge
            seq[b, L] = segi[sid, EDGE]
            sw[b, L] = segi[sid, K0]
            L += 1
        seqlen[b] = L
        ped = segi[chains[b, 0], PED]
        counts[ped + 1] += 1
        total[ped] += segf[chains[b, _last(chains[b])], 0]  # leaf weight, in leaf order
    offsets = counts.copy()
    for p in range(n_ped):
        offsets[p + 1] += offsets[p]
    order = np.empty(n_leaf, np.int64)
    fill = offsets[:-1].copy()
    for b in range(n_leaf):
        ped = segi[chains[b, 0], PED]
        q = fill[ped]
        while q > offsets[ped] and _seq_less(seq[b], seqlen[b], seq[order[q - 1]],
                                             seqlen[order[q - 1]], rank):
            order[q] = order[q - 1]
            q -= 1
        order[q] = b
        fill[ped] += 1
    weights = np.empty(n_leaf)
    for q in range(n_leaf):
        b = order[q]
        weights[q] = segf[chains[b, _last(chains[b])], 0] / total[segi[chains[b, 0], PED]]
    dmax = 1
    for b in range(n_leaf):
        dmax = max(dmax, seqlen[b])
    return offsets, weights, _rows(seq, order, dmax), _rows(sw, order, dmax), _rows(chains, order,
                                                                                   depth)


@njit(cache=True, fastmath=False)
def _minus_ones(n, m):
    """An ``(n, m)`` int64 array of -1."""
    out = np.empty((n, m), np.int64)
    for i in range(n):
        for k in range(m):
            out[i, k] = -1
    return out


@njit(cache=True, fastmath=False)
def _rows(a, order, m):
    """``a[order, :m]``."""
    out = np.empty((order.shape[0], m), np.int64)
    for i in range(order.shape[0]):
        for k in range(m):
            out[i, k] = a[order[i], k]
    return out


@njit(cache=True, fastmath=False)
def _last(chain):
    q = chain.shape[0] - 1
    while chain[q] < 0:
        q -= 1
    return q


@njit(cache=True, fastmath=False)
def fill_branches(chains, segi, segf, geo, table_of_edge, powers, noise, ts, means, pos_covs, covs,
                  full_cov):
    """Per-branch arrays: ``means (B, H+1, 4)`` and either ``covs (B, H+1, 4, 4)``
    (``full_cov``) or ``pos_covs (B, H+1, 2, 2)``, in any float dtype (values rounded to it).

    A segment's steps are computed once, into the first branch that follows it, and copied
    into the others; a child's step 0 is its parent's last.
    """
    owner = _minus_ones(1, segi.shape[0])[0]
    Pp = np.empty((4, 4))
    P0p = np.empty((4, 4))
    for b in range(chains.shape[0]):
        for q in range(chains.shape[1]):
            sid = chains[b, q]
            if sid < 0:
                break
            k0 = segi[sid, K0]
            first = k0 + (1 if q > 0 else 0)
            end = k0 + segi[sid, END] + 1
            own = owner[sid]
            if own >= 0:
                _copy_rows(own, b, first, end, means, pos_covs, covs, full_cov)
                continue
            owner[sid] = b
            e = segi[sid, EDGE]
            g = geo[e]
            Phis = powers[table_of_edge[e]]
            Ns = noise[table_of_edge[e]]
            e0, e1, e2, e3, ar0, vr = _segment_start(segf[sid, 1:5], segi[sid, STOPPED] != 0, g)
            for i in range(16):
                P0p[i // 4, i % 4] = segf[sid, 5 + i]
            c, s = g[2], g[3]
            for k in range(first, end):
                st = k - k0
                mx, my, mv, mth = _mean_step(Phis[st], e0, e1, e2, e3, ar0, vr, st, ts, g)
                means[b, k, 0] = mx
                means[b, k, 1] = my
                means[b, k, 2] = mv
                means[b, k, 3] = mth
                if full_cov:
                    _cov_full(Phis[st], P0p, Ns[st], c, s, Pp, covs[b, k])
                else:
                    xx, xy, yy = _cov_pos(Phis[st], P0p, Ns[st], c, s)
                    pos_covs[b, k, 0, 0] = xx
                    pos_covs[b, k, 0, 1] = xy
                    pos_covs[b, k, 1, 0] = xy
                    pos_covs[b, k, 1, 1] = yy


@njit(cache=True, fastmath=False, inline="always")
def _copy_rows(src, dst, first, end, means, pos_covs, covs, full_cov):
    """Steps ``first..end-1`` of branch ``src`` into branch ``dst``."""
    for k in range(first, end):
        for i in range(4):
            means[dst, k, i] = means[src, k, i]
        if full_cov:
            for i in range(4):
                for m in range(4):
                    covs[dst, k, i, m] = covs[src, k, i, m]
        else:
            for i in range(2):
                for m in range(2):
                    pos_covs[dst, k, i, m] = pos_covs[src, k, i, m]


INLINE_FILL_BYTES = 1 << 20
"""Default ``fill_limit``: float64 outputs up to this size [bytes] are allocated and filled
inside :func:`predict_kernel`; larger ones are left to the caller (numpy's allocator uses huge
pages, so fewer page faults; or buffers reused across calls; or float32)."""


@njit(cache=True, fastmath=False)
def _state_roots(states, P0s, geo, succ_ptr, succ_idx, d, cos_reversal):
    """``code`` (0; 1: a state on no strip; 2: a state not finite) and the roots of
    ``states``, each with its state and start covariance."""
    code = 0
    for i in range(states.shape[0]):
        for k in range(4):
            if not math.isfinite(states[i, k]):
                code = 2
    status, r_ped, r_edge, r_w, r_stop = locate_roots(states, geo, succ_ptr, succ_idx, d,
                                                      cos_reversal)
    for i in range(status.shape[0]):
        if code == 0 and status[i] != 0:
            code = 1
    r_x0 = np.empty((r_ped.shape[0], 4))
    r_P0 = np.empty((r_ped.shape[0], 16))
    for j in range(r_ped.shape[0]):
        for k in range(4):
            r_x0[j, k] = states[r_ped[j], k]
        for k in range(16):
            r_P0[j, k] = P0s[r_ped[j], k]
    return code, r_ped, r_edge, r_w, r_stop, r_x0, r_P0


@njit(cache=True, fastmath=False)
def predict_kernel(locate, states, P0s, r_ped, r_edge, r_w, r_stop, r_x0, r_P0, n_ped, horizon, d,
                   ts, geo, table_of_edge, powers, noise, succ_ptr, succ_idx, rank,
                   heading_consistent, max_branches, cos_reversal, full_cov, fill_limit):
    """The whole compiled prediction: roots, trees, branch index and (small outputs) arrays.

    Parameters
    ----------
    locate : bool
        True: the roots of ``states (m, 4)`` with start covariances ``P0s (m, 16)``
        (:func:`locate_roots`; the ``r_*`` arrays are ignored). False: the given roots
        ``r_ped, r_edge, r_w, r_stop, r_x0 (r, 4), r_P0 (r, 16)`` of ``n_ped`` pedestrians.
    fill_limit : int
        Largest output [bytes] allocated and filled here (-1: none).

    Returns
    -------
    tuple
        ``code``, ``offsets``, ``weights``, ``edges``, ``switch_steps``, ``means (B, H+1, 4)``,
        ``pos_covs (B, H+1, 2, 2)`` (empty with ``full_cov``), ``covs (B, H+1, 4, 4)`` (empty
        without), float64, then ``chains``, ``segi``, ``segf`` for :func:`fill_branches`.
        ``code`` 0: done; 3: the caller allocates the outputs and runs :func:`fill_branches`
        (outputs empty); -1: the branch cap applies; 1: a state is on no strip (the caller's
        off-map policy); 2: a state is not finite (the caller raises); for -1, 1 and 2 all
        outputs are empty.
    """
    S = horizon + 1
    code = 0
    if locate:
        code, r_ped, r_edge, r_w, r_stop, r_x0, r_P0 = _state_roots(states, P0s, geo, succ_ptr,
                                                                    succ_idx, d, cos_reversal)
        n_ped = states.shape[0]
    n_seg = 0
    if code == 0:
        n_seg, segi, segf = grow_segments(r_ped, r_edge, r_w, r_stop, r_x0, r_P0, n_ped, horizon,
                                          d, ts, geo, table_of_edge, powers, noise, succ_ptr,
                                          succ_idx, heading_consistent, max_branches)
        if n_seg < 0:
            code = -1
    if code != 0:
        return (code, np.zeros(1, np.int64), np.empty(0), np.empty((0, 1), np.int64),
                np.empty((0, 1), np.int64), np.empty((0, S, 4)), np.empty((0, S, 2, 2)),
                np.empty((0, S, 4, 4)), np.empty((0, 1), np.int64), np.empty((0, 6), np.int64),
                np.empty((0, SEGF_WIDTH)))
    offsets, weights, edges, switches, chains = branch_index(n_seg, segi, segf, n_ped, rank)
    B = weights.shape[0]
    if B * S * (20 if full_cov else 8) * 8 > fill_limit:
        code = 3 if B > 0 else 0
        B = 0
    means = np.empty((B, S, 4))
    pos = np.empty((0 if full_cov else B, S, 2, 2))
    covs = np.empty((B if full_cov else 0, S, 4, 4))
    if code == 0:
        fill_branches(chains, segi, segf, geo, table_of_edge, powers, noise, ts, means, pos, covs,
                      full_cov)
    return code, offsets, weights, edges, switches, means, pos, covs, chains, segi, segf
