"""Optional compiled kernels (numba) of the fast LQR prediction.

Same maths and branching rules as :meth:`prediction.lqr.LQRPredictor._grow_fast`, written as
scalar loops so that numba compiles them; used automatically when numba is installed
(``pip install 'pedmpc[fast]'``), tested against the numpy implementation. Without numba,
:data:`HAVE_NUMBA` is False and nothing here is compiled.

A prediction is one compiled call, without any per-branch Python object:
:func:`predict_filled` (roots, trees, branch index and the filled output arrays), its
one-state form :func:`predict_state` (the hot path, called through :func:`entry_point`: no
type dispatch), or :func:`index_states` / :func:`index_roots` (everything but the output
arrays, which the caller allocates and fills with :func:`fill_branches`: large, float32 or
workspace outputs; given roots). Scratch arrays of one type share one allocation where they
can (each allocation and release costs about 0.1 us). They are made of:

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
the dense products and equal to the numpy path to rounding.

What depends on the graph, the parameters and the horizon only is four arrays (few arguments:
each costs the dispatcher ~0.1 us a call), prepared once by
:meth:`prediction.lqr.LQRPredictor._kernel_args`:

- ``cfg (6,)`` float64, :data:`CFG_FIELDS`: horizon, switch distance [m], ``ts`` [s], the
  cosine beyond which a successor would reverse the pedestrian, heading-consistent switching
  (0/1) and the branch cap (:func:`config` unpacks it);
- ``geo (E, 11)``: per edge, columns :data:`GEO_COLUMNS`;
- ``tables (speeds, 3, S, 4, 4)``: per reference speed ``A_K^s``, the noise sums ``N_s`` and
  (row 0 of the third) the along-track envelope, ``s = 0..S-1`` (:func:`kernel_tables`);
- ``topo`` int64: the table of each edge, the rank of each edge id (branch order) and the
  successors in CSR form (:func:`topology` unpacks it).
"""

from __future__ import annotations

import math
from typing import Any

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


GEO_COLUMNS = (
    "p0x",
    "p0y",
    "cos",
    "sin",
    "length",
    "heading",
    "v_ref",
    "has_succ",
    "dir_x",
    "dir_y",
    "half_width",
)
"""Columns of the edge array ``geo`` of the kernels (angles [rad], lengths [m], speed [m/s])."""

CFG_FIELDS = ("horizon", "switch_distance", "ts", "cos_reversal", "heading_consistent", "max_branches")
"""Entries of the kernels' ``cfg`` array."""

# columns of the int64 segment table ``segi`` and of the float table ``segf``
PARENT, EDGE, K0, END, PED, STOPPED = range(6)
SEGF_WIDTH = 21  # weight, x0 (4), P0 (16, world frame, row-major)

# result codes of predict_filled, index_states and index_roots
DONE, OFF_MAP, NOT_FINITE, TOO_LARGE = 0, 1, 2, 3

INLINE_FILL_BYTES = 1 << 20
"""Default ``fill_limit``: float64 outputs up to this size [bytes] are allocated and filled
inside :func:`predict_filled`; larger ones are left to the caller (numpy's allocator uses huge
pages, so fewer page faults; or buffers reused across calls; or float32)."""


@njit(cache=True, fastmath=False)
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, fastmath=False, inline="always")
def config(cfg):
    """``cfg`` unpacked (:data:`CFG_FIELDS`, typed)."""
    return int(cfg[0]), cfg[1], cfg[2], cfg[3], cfg[4] != 0.0, int(cfg[5])


@njit(cache=True, fastmath=False, inline="always")
def topology(topo, n_edges):
    """``topo`` unpacked (views): ``table_of_edge (E,)``, ``rank (E,)``, ``succ_ptr (E+1,)``
    and ``succ_idx`` (the successors of edge ``e`` are ``succ_idx[succ_ptr[e]:succ_ptr[e+1]]``)."""
    E = n_edges
    return topo[:E], topo[E : 2 * E], topo[2 * E : 3 * E + 1], topo[3 * E + 1 :]


def pack_topology(
    table_of_edge: np.ndarray, rank: np.ndarray, succ_ptr: np.ndarray, succ_idx: np.ndarray
) -> np.ndarray:
    """The ``topo`` array of :func:`topology` (numpy)."""
    return np.ascontiguousarray(np.concatenate([table_of_edge, rank, succ_ptr, succ_idx]), dtype=np.int64)


def kernel_tables(powers: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """``tables (speeds, 3, S, 4, 4)`` from ``A_K^s`` ``powers (speeds, S, 4, 4)`` and the
    noise sums ``noise (speeds, S, 4, 4)``: ``tables[t, 0] = powers[t]``,
    ``tables[t, 1] = noise[t]`` and ``tables[t, 2, s, 0, k] = max_{j <= s} |powers[t, j, 0, k]|``,
    the along-track envelope (bounds the along-track error term of the mean up to step ``s``;
    :func:`_first_candidate`). Every ``(4, 4)`` block is C-contiguous. Numpy, once per table."""
    env = np.zeros_like(powers)
    env[:, :, 0, :] = np.maximum.accumulate(np.abs(powers[:, :, 0, :]), axis=1)
    return np.ascontiguousarray(np.stack([powers, noise, env], axis=1))


# ---------------------------------------------------------------------------- locating
@njit(cache=True, fastmath=False)
def locate_roots(states, geo, succ_ptr, succ_idx, d, cos_reversal):
    """Root edges of every state (see :meth:`prediction.lqr.LQRPredictor._initial_segments`).

    Returns ``status (m,)`` (0: located; 1: on no strip with a matching heading, left to the
    caller's off-map policy) and per root: pedestrian, edge, weight and whether the reference is
    stopped (a dead end already passed).
    """
    m = states.shape[0]
    E = geo.shape[0]
    cap = m * E  # at most every edge per state
    # three allocations (one per type) carved into the arrays: each allocation costs ~0.1 us
    iw = np.empty(m + 2 * cap + 2 * E, np.int64)
    status, r_ped, r_edge = iw[:m], iw[m : m + cap], iw[m + cap : m + 2 * cap]
    hits, keep = iw[m + 2 * cap : m + 2 * cap + E], iw[m + 2 * cap + E :]
    fw = np.empty(cap + 2 * E)
    r_w, along, lat = fw[:cap], fw[cap : cap + E], fw[cap + E :]
    bw = np.zeros(cap + E, np.bool_)
    r_stop, handing = bw[:cap], bw[cap:]
    for i in range(m):
        status[i] = 0
    n = 0
    for i in range(m):
        x = states[i]
        nh = _strip_hits(x, geo, along, lat, hits)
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
def _strip_hits(x, geo, along, lat, hits):
    """Edges whose strip contains ``x`` and whose heading is within 90 deg of its heading, into
    ``hits`` sorted (stably) by absolute lateral offset; ``along``/``lat`` [m] of every edge."""
    nh = 0
    for e in range(geo.shape[0]):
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
    return nh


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
                if (
                    not _contains(hits, nh, j)
                    and not _contains(keep, nk, j)
                    and math.cos(x[3] - geo[j, 5]) > cos_reversal
                ):
                    keep[nk] = j
                    nk += 1
    if nk == 0:
        keep[0] = hits[0]
        nk = 1
    return nk


@njit(cache=True, fastmath=False)
def _state_roots(states, P0s, geo, succ_ptr, succ_idx, d, cos_reversal):
    """``code`` (:data:`DONE`, :data:`OFF_MAP`: a state on no strip, :data:`NOT_FINITE`) and
    the roots of ``states``, each with its state and start covariance."""
    code = DONE
    for i in range(states.shape[0]):
        for k in range(4):
            if not math.isfinite(states[i, k]):
                code = NOT_FINITE
    status, r_ped, r_edge, r_w, r_stop = locate_roots(states, geo, succ_ptr, succ_idx, d, cos_reversal)
    for i in range(status.shape[0]):
        if code == DONE and status[i] != 0:
            code = OFF_MAP
    r = r_ped.shape[0]
    buf = np.empty(20 * r)
    r_x0, r_P0 = buf[: 4 * r].reshape((r, 4)), buf[4 * r :].reshape((r, 16))
    for j in range(r_ped.shape[0]):
        for k in range(4):
            r_x0[j, k] = states[r_ped[j], k]
        for k in range(16):
            r_P0[j, k] = P0s[r_ped[j], k]
    return code, r_ped, r_edge, r_w, r_stop, r_x0, r_P0


# ---------------------------------------------------------------------------- step functions
@njit(cache=True, fastmath=False, inline="always")
def _row(Phi, P0p, a):
    """Row ``a`` of ``Phi @ P0p`` (4 scalars)."""
    return (
        Phi[a, 0] * P0p[0, 0] + Phi[a, 1] * P0p[1, 0] + Phi[a, 2] * P0p[2, 0] + Phi[a, 3] * P0p[3, 0],
        Phi[a, 0] * P0p[0, 1] + Phi[a, 1] * P0p[1, 1] + Phi[a, 2] * P0p[2, 1] + Phi[a, 3] * P0p[3, 1],
        Phi[a, 0] * P0p[0, 2] + Phi[a, 1] * P0p[1, 2] + Phi[a, 2] * P0p[2, 2] + Phi[a, 3] * P0p[3, 2],
        Phi[a, 0] * P0p[0, 3] + Phi[a, 1] * P0p[1, 3] + Phi[a, 2] * P0p[2, 3] + Phi[a, 3] * P0p[3, 3],
    )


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
            acc = _pp(t, Phi, N[a, b], b)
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
    p00 = _pp(t, Phi, N[0, 0], 0)
    p01 = _pp(t, Phi, N[0, 1], 1)
    p11 = _pp(_row(Phi, P0p, 1), Phi, N[1, 1], 1)
    t00 = c * p00 - s * p01
    t01 = c * p01 - s * p11
    t10 = s * p00 + c * p01
    t11 = s * p01 + c * p11
    return t00 * c - t01 * s, t00 * s + t01 * c, t10 * s + t11 * c


@njit(cache=True, fastmath=False, inline="always")
def _path_frame(P16, c, s, P0p):
    """``P0p = T P T^T``: a world covariance ``P16 (16,)`` in the path frame of an edge of
    heading ``(cos, sin) = (c, s)`` (``T`` rotates the position by minus the heading).

    The dense products' terms with the zero and unit entries of ``T`` are left out; the others
    are summed in the dense order (the same values)."""
    for a in range(4):  # row a of T P, then of (T P) T^T
        if a == 0:
            t0, t1 = c * P16[0] + s * P16[4], c * P16[1] + s * P16[5]
            t2, t3 = c * P16[2] + s * P16[6], c * P16[3] + s * P16[7]
        elif a == 1:
            t0, t1 = -s * P16[0] + c * P16[4], -s * P16[1] + c * P16[5]
            t2, t3 = -s * P16[2] + c * P16[6], -s * P16[3] + c * P16[7]
        else:
            t0, t1, t2, t3 = P16[4 * a], P16[4 * a + 1], P16[4 * a + 2], P16[4 * a + 3]
        P0p[a, 0] = t0 * c + t1 * s
        P0p[a, 1] = t0 * -s + t1 * c
        P0p[a, 2] = t2
        P0p[a, 3] = t3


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


# ---------------------------------------------------------------------------- growing
@njit(cache=True, fastmath=False)
def _switch_step(x, stopped, g, tab, ts, d, last):
    """``(stop, hit)``: the first step ``1..last`` at which the segment's mean is within ``d``
    [m] of its edge's end (or, on a dead end, its reference reaches the end node), from the
    along-track component of the mean alone; ``(last, False)`` if none (or stopped).

    ``tab (3, S, 4, 4)``: the tables of the edge's speed (:func:`kernel_tables`). The steps before
    :func:`_first_candidate` cannot switch and are not looked at."""
    if stopped:
        return last, False
    e0, e1, e2, e3, ar0, vr = _segment_start(x, stopped, g)
    L = g[4]
    succ = g[7] > 0.5
    if succ:
        first = _first_candidate(abs(e0), abs(e1), abs(e2), abs(e3), ar0, vr, ts, L - d, tab, last)
    else:
        first = _first_candidate(0.0, 0.0, 0.0, 0.0, ar0, vr, ts, L, tab, last)
    for st in range(first, last + 1):
        Phi = tab[0, st]
        err0 = Phi[0, 0] * e0 + Phi[0, 1] * e1 + Phi[0, 2] * e2 + Phi[0, 3] * e3
        ref = ar0 + vr * (st * ts)
        cond = ref + err0 >= L - d if succ else ref >= L
        if cond:
            return st, True
    return last, False


@njit(cache=True, fastmath=False, inline="always")
def _first_candidate(a0, a1, a2, a3, ar0, vr, ts, thr, tab, last):
    """The first step ``1..last`` (``last + 1``: none) at which the reference's along-track
    position ``ar0 + vr * st * ts`` [m] plus the bound ``sum_k env[st, k] a_k`` of the error
    term (``a_k = |e_k|``, ``env = tab[2, :, 0]``) reaches ``thr - 1e-6`` [m]: before it, the mean
    (or the reference) cannot reach ``thr``. The bound only grows with the step (``env`` is a
    running maximum), so a bisection finds it; the micrometre margin covers rounding (relative
    1e-15)."""
    lo, hi = 1, last + 1
    while lo < hi:
        mid = (lo + hi) // 2
        env = tab[2, mid, 0]
        bound = env[0] * a0 + env[1] * a1 + env[2] * a2 + env[3] * a3
        if ar0 + vr * (mid * ts) + bound >= thr - 1e-6:
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit(cache=True, fastmath=False)
def grow_segments(
    r_ped,
    r_edge,
    r_w,
    r_stop,
    r_x0,
    r_P0,
    n_ped,
    horizon,
    d,
    ts,
    geo,
    table_of_edge,
    tables,
    succ_ptr,
    succ_idx,
    heading_consistent,
    max_branches,
):
    """Grow the segment trees of all roots (breadth-first queue; children after parents).

    A segment whose mean comes within ``d`` [m] of its edge's end hands over to every successor
    (weight split uniformly); on a dead end the reference stops at the end node. A split that
    would give its pedestrian more than ``max_branches`` branches continues along the first
    successor only, with the weight of one of its successors (see
    :attr:`prediction.model.ModelParams.max_branches`); splits are decided in queue order.
    With ``heading_consistent`` a child starts from :func:`prediction.lqr.switch_state`. Only
    what decides the tree is computed here (the along-track mean, and the state at each switch
    step); :func:`fill_branches` computes the means and covariances.

    Returns
    -------
    n_seg : int
        Number of segments.
    segi : ndarray (cap, 6) int64
        Per segment: parent, edge, k0, end, pedestrian, stopped (see :data:`PARENT` ...).
    segf : ndarray (cap, 21)
        Per segment: weight, start mean (world frame), start covariance in the path frame of
        its edge (row-major).
    """
    n = r_ped.shape[0]
    cap = max(4 * n, 32)
    segi, segf, n_branch = _root_table(r_ped, r_edge, r_w, r_stop, r_x0, r_P0, n_ped, cap)
    scratch = np.empty((3, 4, 4))
    P0p, Pp, P_stop = scratch[0], scratch[1], scratch[2]
    head = 0
    while head < n:
        j = head
        head += 1
        e = segi[j, EDGE]
        tv = table_of_edge[e]
        g = geo[e]
        stop, hit = _switch_step(
            segf[j, 1:5], segi[j, STOPPED] != 0, g, tables[tv], ts, d, horizon - segi[j, K0]
        )
        _path_frame(segf[j, 5:21], g[2], g[3], P0p)
        segi[j, END] = stop
        if hit:
            lo, hi, n_split, child_stopped = _split(segi[j, PED], e, g, succ_ptr, n_branch, max_branches)
            if n + hi - lo > cap:
                cap = 2 * (n + hi - lo)
                segi = _grow2(segi, cap)
                segf = _grow2(segf, cap)
            _add_children(
                segi,
                segf,
                j,
                n,
                stop,
                P0p,
                geo,
                tables[tv, 0, stop],
                tables[tv, 1, stop],
                ts,
                succ_idx,
                lo,
                hi,
                n_split,
                child_stopped,
                heading_consistent,
                Pp,
                P_stop,
            )
            n += hi - lo
        for k in range(16):
            segf[j, 5 + k] = P0p[k // 4, k % 4]
    return n, segi, segf


@njit(cache=True, fastmath=False)
def _split(ped, e, g, succ_ptr, n_branch, max_branches):
    """The children of a segment on edge ``e`` (row ``g`` of ``geo``) of pedestrian ``ped``
    at its switch step: ``(lo, hi, n_split, stopped)``, successors ``succ_idx[lo:hi]`` each
    with ``1 / n_split`` of its weight, or (dead end: ``lo, hi = 0, 1``) the same edge with a
    stopped reference. Counts the new branches in ``n_branch``; past ``max_branches`` only the
    first successor is followed."""
    if g[7] <= 0.5:
        return 0, 1, 1, True
    lo, hi = succ_ptr[e], succ_ptr[e + 1]
    n_split = hi - lo
    if n_branch[ped] + n_split - 1 > max_branches:
        hi = lo + 1
    n_branch[ped] += hi - lo - 1
    return lo, hi, n_split, False


@njit(cache=True, fastmath=False)
def _grow2(a, cap):
    out = np.empty((cap, a.shape[1]), a.dtype)
    for i in range(a.shape[0]):  # loops, not slice assignments: much faster to compile
        for k in range(a.shape[1]):
            out[i, k] = a[i, k]
    return out


@njit(cache=True, fastmath=False)
def _root_table(r_ped, r_edge, r_w, r_stop, r_x0, r_P0, n_ped, cap):
    """Segment tables (capacity ``cap``; rows past the roots unset) holding the roots, and the
    branches per pedestrian."""
    segi = np.empty((cap, 6), np.int64)
    segf = np.empty((cap, SEGF_WIDTH))
    n_branch = np.zeros(n_ped, np.int64)
    for i in range(r_ped.shape[0]):
        segi[i, PARENT] = -1
        segi[i, EDGE] = r_edge[i]
        segi[i, PED] = r_ped[i]
        segi[i, K0] = 0
        segi[i, STOPPED] = r_stop[i]
        segf[i, 0] = r_w[i]
        for k in range(4):
            segf[i, 1 + k] = r_x0[i, k]
        for k in range(16):
            segf[i, 5 + k] = r_P0[i, k]
        n_branch[r_ped[i]] += 1
    return segi, segf, n_branch


@njit(cache=True, fastmath=False)
def _add_children(
    segi,
    segf,
    j,
    n,
    stop,
    P0p,
    geo,
    Phi,
    N,
    ts,
    succ_idx,
    lo,
    hi,
    n_split,
    child_stopped,
    heading_consistent,
    Pp,
    P_stop,
):
    """Rows ``n .. n + hi - lo`` of the tables: the children of segment ``j`` from its step
    ``stop`` (``Phi = A_K^stop``, ``N`` the noise sum; ``P0p`` its start covariance in the
    path frame): successors ``succ_idx[lo:hi]`` (each ``1 / n_split`` of its weight), or the
    stopped reference on a dead end."""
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
        segf[n, 0] = segf[j, 0] / n_split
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


# ---------------------------------------------------------------------------- branch index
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
    flags = np.zeros(2 * n_seg, np.int64)  # one allocation: has_child (0/1), depth
    has_child, depth = flags[:n_seg], flags[n_seg:]
    for i in range(n_seg):
        p = segi[i, PARENT]
        if p >= 0:  # a parent has a lower id than its children (breadth-first)
            has_child[p] = 1
            depth[i] = depth[p] + 1
    n_leaf = 0
    max_depth = 0
    for i in range(n_seg):
        if has_child[i] == 0:
            n_leaf += 1
            max_depth = max(max_depth, depth[i])
    chains = _minus_ones(n_leaf, max_depth + 1)
    b = 0
    for i in range(n_seg):
        if has_child[i] == 0:
            j = i
            while j >= 0:
                chains[b, depth[j]] = j
                j = segi[j, PARENT]
            b += 1
    return chains


@njit(cache=True, fastmath=False)
def _edge_sequences(chains, segi):
    """Per leaf: edges followed ``(B, depth)`` (consecutive repeats of a stopped dead end
    merged, -1 padded), the step each became the reference, and the sequence lengths."""
    n_leaf, depth = chains.shape
    both = _minus_ones(2 * n_leaf, depth)  # one allocation
    seq, sw = both[:n_leaf], both[n_leaf:]
    seqlen = np.zeros(n_leaf, np.int64)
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
    return seq, sw, seqlen


@njit(cache=True, fastmath=False)
def _branch_order(chains, segi, seq, seqlen, n_ped, rank):
    """``offsets (n_ped+1,)`` and the leaves in output order: by pedestrian, then by edge
    sequence (stable insertion sort)."""
    n_leaf = chains.shape[0]
    work = np.zeros(2 * n_ped + 1 + n_leaf, np.int64)  # one allocation: offsets, next slots, order
    offsets, fill, order = work[: n_ped + 1], work[n_ped + 1 : 2 * n_ped + 1], work[2 * n_ped + 1 :]
    for b in range(n_leaf):
        offsets[segi[chains[b, 0], PED] + 1] += 1
    for p in range(n_ped):
        offsets[p + 1] += offsets[p]
    for p in range(n_ped):
        fill[p] = offsets[p]
    for b in range(n_leaf):
        ped = segi[chains[b, 0], PED]
        q = fill[ped]
        while q > offsets[ped] and _seq_less(
            seq[b], seqlen[b], seq[order[q - 1]], seqlen[order[q - 1]], rank
        ):
            order[q] = order[q - 1]
            q -= 1
        order[q] = b
        fill[ped] += 1
    return offsets, order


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
    seq, sw, seqlen = _edge_sequences(chains, segi)
    wt = np.zeros(n_leaf + n_ped)  # one allocation: the weights, their totals per pedestrian
    weights, total = wt[:n_leaf], wt[n_leaf:]
    for b in range(n_leaf):  # leaf weights, summed in leaf order
        total[segi[chains[b, 0], PED]] += segf[chains[b, _last(chains[b])], 0]
    offsets, order = _branch_order(chains, segi, seq, seqlen, n_ped, rank)
    for q in range(n_leaf):
        b = order[q]
        weights[q] = segf[chains[b, _last(chains[b])], 0] / total[segi[chains[b, 0], PED]]
    dmax = 1
    for b in range(n_leaf):
        dmax = max(dmax, seqlen[b])
    es = np.empty((2, n_leaf, dmax), np.int64)  # one allocation: edges, switch steps
    _rows_into(seq, order, es[0])
    _rows_into(sw, order, es[1])
    return offsets, weights, es[0], es[1], _rows(chains, order, depth)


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
    _rows_into(a, order, out)
    return out


@njit(cache=True, fastmath=False)
def _rows_into(a, order, out):
    """``out[:] = a[order, :out.shape[1]]``."""
    for i in range(order.shape[0]):
        for k in range(out.shape[1]):
            out[i, k] = a[order[i], k]


@njit(cache=True, fastmath=False)
def _last(chain):
    q = chain.shape[0] - 1
    while chain[q] < 0:
        q -= 1
    return q


# ---------------------------------------------------------------------------- filling
@njit(cache=True, fastmath=False)
def fill_branches(chains, segi, segf, cfg, geo, tables, topo, means, cov, full_cov):
    """Per-branch arrays: ``means (B, H+1, 4)`` and ``cov``, the full covariances
    ``(B, H+1, 4, 4)`` (``full_cov``) or the position blocks ``(B, H+1, 2, 2)``, C-contiguous,
    in any float dtype (values rounded to it).

    A segment's steps are computed once, into the first branch that follows it, and copied
    into the others; a child's step 0 is its parent's last (kept from the parent).
    """
    ts = config(cfg)[2]
    table_of_edge = topology(topo, geo.shape[0])[0]
    owner = _minus_ones(1, segi.shape[0])[0]
    scratch = np.empty((2, 4, 4))
    Pp, P0p = scratch[0], scratch[1]
    S = means.shape[1]
    for b in range(chains.shape[0]):
        for q in range(chains.shape[1]):
            sid = chains[b, q]
            if sid < 0:
                break
            k0 = segi[sid, K0]
            first = k0 + (1 if q > 0 else 0)
            end = k0 + segi[sid, END] + 1
            if owner[sid] >= 0:  # rows of w elements per step, contiguous from `first`
                src, dst, n = owner[sid] * S + first, b * S + first, end - first
                _copy_flat(means.reshape(means.size), src, dst, n, 4)
                _copy_flat(cov.reshape(cov.size), src, dst, n, 16 if full_cov else 4)
            else:
                owner[sid] = b
                _fill_segment(
                    sid,
                    b,
                    first,
                    end,
                    segi,
                    segf,
                    geo,
                    table_of_edge,
                    tables,
                    ts,
                    means,
                    cov,
                    full_cov,
                    Pp,
                    P0p,
                )


@njit(cache=True, fastmath=False, inline="always")
def _fill_segment(
    sid, b, first, end, segi, segf, geo, table_of_edge, tables, ts, means, cov, full_cov, Pp, P0p
):
    """Steps ``first..end-1`` of segment ``sid`` into branch ``b`` of :func:`fill_branches`'
    outputs (``Pp``, ``P0p``: scratch)."""
    k0 = segi[sid, K0]
    e = segi[sid, EDGE]
    g = geo[e]
    tab = tables[table_of_edge[e]]
    e0, e1, e2, e3, ar0, vr = _segment_start(segf[sid, 1:5], segi[sid, STOPPED] != 0, g)
    for i in range(16):
        P0p[i // 4, i % 4] = segf[sid, 5 + i]
    c, s = g[2], g[3]
    for k in range(first, end):
        st = k - k0
        Phi, N = tab[0, st], tab[1, st]
        mx, my, mv, mth = _mean_step(Phi, e0, e1, e2, e3, ar0, vr, st, ts, g)
        means[b, k, 0] = mx
        means[b, k, 1] = my
        means[b, k, 2] = mv
        means[b, k, 3] = mth
        if full_cov:
            _cov_full(Phi, P0p, N, c, s, Pp, cov[b, k])
        else:
            xx, xy, yy = _cov_pos(Phi, P0p, N, c, s)
            cov[b, k, 0, 0] = xx
            cov[b, k, 0, 1] = xy
            cov[b, k, 1, 0] = xy
            cov[b, k, 1, 1] = yy


@njit(cache=True, fastmath=False, inline="always")
def _copy_flat(a, src, dst, n, w):
    """``a[dst*w : (dst+n)*w] = a[src*w : (src+n)*w]`` (``n`` rows of ``w`` elements; unsigned
    indices, so no wrap-around test per element and a vectorised copy)."""
    s0, d0 = np.uint64(src * w), np.uint64(dst * w)
    for i in range(np.uint64(n * w)):
        a[d0 + i] = a[s0 + i]


# ---------------------------------------------------------------------------- entry points
@njit(cache=True, fastmath=False)
def _tree_index(r_ped, r_edge, r_w, r_stop, r_x0, r_P0, n_ped, cfg, geo, tables, topo):
    """Trees of the roots and their branch index: ``offsets, weights, edges, switch_steps``
    (:func:`branch_index`) and ``chains, segi, segf`` (:func:`fill_branches`)."""
    horizon, d, ts, _, heading_consistent, max_branches = config(cfg)
    table_of_edge, rank, succ_ptr, succ_idx = topology(topo, geo.shape[0])
    n_seg, segi, segf = grow_segments(
        r_ped,
        r_edge,
        r_w,
        r_stop,
        r_x0,
        r_P0,
        n_ped,
        horizon,
        d,
        ts,
        geo,
        table_of_edge,
        tables,
        succ_ptr,
        succ_idx,
        heading_consistent,
        max_branches,
    )
    offsets, weights, edges, switches, chains = branch_index(n_seg, segi, segf, n_ped, rank)
    return offsets, weights, edges, switches, chains, segi, segf


@njit(cache=True, fastmath=False)
def _roots_of(states, P0s, cfg, geo, topo):
    """:func:`_state_roots` with the packed arguments."""
    _, d, _, cos_reversal, _, _ = config(cfg)
    _, _, succ_ptr, succ_idx = topology(topo, geo.shape[0])
    return _state_roots(states, P0s, geo, succ_ptr, succ_idx, d, cos_reversal)


@njit(cache=True, fastmath=False)
def index_states(states, P0s, cfg, geo, tables, topo):
    """Roots of ``states (m, 4)`` (start covariances ``P0s (m, 16)``, :func:`locate_roots`),
    their trees and branch index; the caller fills the outputs (:func:`fill_branches`).

    Returns
    -------
    tuple
        ``code`` (:data:`DONE`; :data:`OFF_MAP`: a state is on no strip, the caller's
        off-map policy; :data:`NOT_FINITE`: a state is not finite, the caller raises; then the
        arrays are empty), ``offsets``, ``weights``, ``edges``, ``switch_steps`` (see
        :func:`branch_index`), and ``chains``, ``segi``, ``segf`` for :func:`fill_branches`.
    """
    code, r_ped, r_edge, r_w, r_stop, r_x0, r_P0 = _roots_of(states, P0s, cfg, geo, topo)
    if code != DONE:
        return (
            code,
            np.zeros(1, np.int64),
            np.empty(0),
            np.empty((0, 1), np.int64),
            np.empty((0, 1), np.int64),
            np.empty((0, 1), np.int64),
            np.empty((0, 6), np.int64),
            np.empty((0, SEGF_WIDTH)),
        )
    offsets, weights, edges, switches, chains, segi, segf = _tree_index(
        r_ped, r_edge, r_w, r_stop, r_x0, r_P0, states.shape[0], cfg, geo, tables, topo
    )
    return code, offsets, weights, edges, switches, chains, segi, segf


@njit(cache=True, fastmath=False)
def index_roots(r_ped, r_edge, r_w, r_stop, r_x0, r_P0, n_ped, cfg, geo, tables, topo):
    """:func:`index_states` from given roots of ``n_ped`` pedestrians: per root the
    pedestrian, edge, weight, whether the reference is stopped, start mean ``r_x0 (r, 4)`` and
    covariance ``r_P0 (r, 16)``; ``code`` is :data:`DONE`."""
    offsets, weights, edges, switches, chains, segi, segf = _tree_index(
        r_ped, r_edge, r_w, r_stop, r_x0, r_P0, n_ped, cfg, geo, tables, topo
    )
    return DONE, offsets, weights, edges, switches, chains, segi, segf


@njit(cache=True, fastmath=False)
def predict_filled(states, P0s, cfg, geo, tables, topo, full_cov, fill_limit):
    """The whole prediction of ``states (m, 4)`` (start covariances ``P0s (m, 16)``) with
    float64 outputs of at most ``fill_limit`` bytes.

    Returns
    -------
    tuple
        ``code``, ``offsets``, ``weights``, ``edges``, ``switch_steps`` (see
        :func:`branch_index`), ``means (B, H+1, 4)`` and ``cov``: ``(B, H+1, 4, 4)`` with
        ``full_cov``, else ``(B, H+1, 2, 2)``. ``code`` as in :func:`index_states`, or
        :data:`TOO_LARGE`: the outputs would exceed ``fill_limit`` (use :func:`index_states`);
        all arrays are empty unless the code is :data:`DONE`.
    """
    S = config(cfg)[0] + 1
    code, r_ped, r_edge, r_w, r_stop, r_x0, r_P0 = _roots_of(states, P0s, cfg, geo, topo)
    if code == DONE:
        offsets, weights, edges, switches, chains, segi, segf = _tree_index(
            r_ped, r_edge, r_w, r_stop, r_x0, r_P0, states.shape[0], cfg, geo, tables, topo
        )
        B = weights.shape[0]
        if B * S * (20 if full_cov else 8) * 8 <= fill_limit:
            means = np.empty((B, S, 4))
            cov = np.empty((B, S, 4, 4)) if full_cov else np.empty((B, S, 2, 2))
            fill_branches(chains, segi, segf, cfg, geo, tables, topo, means, cov, full_cov)
            return code, offsets, weights, edges, switches, means, cov
        code = TOO_LARGE
    return (
        code,
        np.zeros(1, np.int64),
        np.empty(0),
        np.empty((0, 1), np.int64),
        np.empty((0, 1), np.int64),
        np.empty((0, S, 4)),
        np.empty((0, S, 2, 2)),
    )


@njit(cache=True, fastmath=False)
def predict_state(x, P0s, cfg, geo, tables, topo, full_cov, fill_limit):
    """:func:`predict_filled` of one state ``x (4,)`` (float64, C order): the entry of the
    single-pedestrian hot path (called through :func:`entry_point`)."""
    return predict_filled(x.reshape((1, 4)), P0s, cfg, geo, tables, topo, full_cov, fill_limit)


def entry_point(kernel: Any, args: tuple) -> Any:
    """The compiled function of a kernel for the types of some arguments, called without
    numba's type dispatch (about 0.1 us per argument saved).

    Parameters
    ----------
    kernel : numba dispatcher
        A function of this module (e.g. :func:`predict_state`).
    args : tuple
        Arguments whose types select the compiled function (compiled, or loaded from the cache,
        now).

    Returns
    -------
    callable
        The compiled function: its arguments are not checked, so the caller must pass
        arguments of exactly these types (arrays of the same dtype, dimensions, layout and
        writeability). Without numba, or with a numba that has no such entry, ``kernel``.
    """
    if not HAVE_NUMBA:
        return kernel
    from numba import typeof  # noqa: PLC0415

    try:
        return kernel.compile(tuple(typeof(a) for a in args))
    except AttributeError:  # pragma: no cover - a numba without Dispatcher.compile
        return kernel
