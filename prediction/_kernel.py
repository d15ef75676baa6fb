"""Optional compiled kernel (numba) of the fast LQR tree growth.

Same maths and branching rules as :meth:`prediction.lqr.LQRPredictor._grow_fast`, written as
scalar loops so that numba compiles them; used automatically when numba is installed
(``pip install 'pedmpc[fast]'``), tested against the numpy implementation. Without numba,
:data:`HAVE_NUMBA` is False and nothing here is compiled.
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


@njit(cache=True, fastmath=False)
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, fastmath=False)
def grow_tree(root_edge, root_ped, root_x0, root_P0, root_w, root_stopped, horizon, d, ts,
              edata, table_of_edge, powers, noise, succ_ptr, succ_idx, max_seg,
              heading_consistent=False):
    """Grow the segment trees of all roots (breadth-first queue).

    With ``heading_consistent`` a child starts from the state handed over by
    :func:`prediction.lqr.switch_state` (same maths, scalar form).

    Returns ``n_seg`` (or -1 when ``max_seg`` is too small) and per-segment arrays: parent,
    edge, k0, end, weight, ped, stopped, means (max_seg, H+1, 4), covs (max_seg, H+1, 16).
    """
    S = horizon + 1
    parent = np.full(max_seg, -1, np.int64)
    edge = np.zeros(max_seg, np.int64)
    k0 = np.zeros(max_seg, np.int64)
    end = np.zeros(max_seg, np.int64)
    ped = np.zeros(max_seg, np.int64)
    stopped = np.zeros(max_seg, np.bool_)
    weight = np.zeros(max_seg)
    x_start = np.zeros((max_seg, 4))
    P_start = np.zeros((max_seg, 16))
    means = np.empty((max_seg, S, 4))
    covs = np.empty((max_seg, S, 16))
    n = root_edge.shape[0]
    if n > max_seg:
        return -1, parent, edge, k0, end, weight, ped, stopped, means, covs
    for i in range(n):
        edge[i] = root_edge[i]
        ped[i] = root_ped[i]
        weight[i] = root_w[i]
        stopped[i] = root_stopped[i]
        x_start[i] = root_x0[i]
        P_start[i] = root_P0[i]
    T = np.zeros((4, 4))
    T[2, 2] = 1.0
    T[3, 3] = 1.0
    P0p = np.zeros((4, 4))
    tmp = np.zeros((4, 4))
    Pp = np.zeros((4, 4))
    e0 = np.zeros(4)
    head = 0
    while head < n:
        j = head
        head += 1
        e = edge[j]
        tv = table_of_edge[e]
        p0x, p0y, c, s, L, hd, vref, has_succ = edata[e]
        x = x_start[j]
        rx = x[0] - p0x
        ry = x[1] - p0y
        along0 = rx * c + ry * s
        if stopped[j]:
            vr = 0.0
            ar0 = L
        else:
            vr = vref
            ar0 = along0
        e0[0] = along0 - ar0
        e0[1] = c * ry - s * rx
        e0[2] = x[2] - vr
        e0[3] = _wrap(x[3] - hd)
        last = horizon - k0[j]
        stop = last
        hit = False
        for st in range(last + 1):
            Phi = powers[tv, st]
            err0 = Phi[0, 0] * e0[0] + Phi[0, 1] * e0[1] + Phi[0, 2] * e0[2] + Phi[0, 3] * e0[3]
            err1 = Phi[1, 0] * e0[0] + Phi[1, 1] * e0[1] + Phi[1, 2] * e0[2] + Phi[1, 3] * e0[3]
            err2 = Phi[2, 0] * e0[0] + Phi[2, 1] * e0[1] + Phi[2, 2] * e0[2] + Phi[2, 3] * e0[3]
            err3 = Phi[3, 0] * e0[0] + Phi[3, 1] * e0[1] + Phi[3, 2] * e0[2] + Phi[3, 3] * e0[3]
            ref = ar0 + vr * (st * ts)
            al = ref + err0
            means[j, st, 0] = p0x + c * al - s * err1
            means[j, st, 1] = p0y + s * al + c * err1
            means[j, st, 2] = vr + err2
            means[j, st, 3] = hd + err3
            if st >= 1 and not stopped[j]:
                if has_succ > 0.5:
                    cond = al >= L - d
                else:
                    cond = ref >= L
                if cond:
                    stop = st
                    hit = True
                    break
        end[j] = stop
        # covariance: path frame P0p = T P0 T^T, then P_s = Phi_s P0p Phi_s^T + N_s, back T^T P T
        T[0, 0] = c
        T[0, 1] = s
        T[1, 0] = -s
        T[1, 1] = c
        P0 = P_start[j].reshape(4, 4)
        for a in range(4):
            for b in range(4):
                acc = 0.0
                for k in range(4):
                    acc += T[a, k] * P0[k, b]
                tmp[a, b] = acc
        for a in range(4):
            for b in range(4):
                acc = 0.0
                for k in range(4):
                    acc += tmp[a, k] * T[b, k]
                P0p[a, b] = acc
        for st in range(stop + 1):
            Phi = powers[tv, st]
            for a in range(4):
                for b in range(4):
                    acc = 0.0
                    for k in range(4):
                        acc += Phi[a, k] * P0p[k, b]
                    tmp[a, b] = acc
            # Pp = tmp Phi^T + N, then world = T^T Pp T
            for a in range(4):
                for b in range(a, 4):
                    acc = noise[tv, st, a * 4 + b]
                    for k in range(4):
                        acc += tmp[a, k] * Phi[b, k]
                    Pp[a, b] = acc
                    Pp[b, a] = acc
            for a in range(4):
                for b in range(4):
                    acc = 0.0
                    for k in range(4):
                        acc += T[k, a] * Pp[k, b]
                    tmp[a, b] = acc
            for a in range(4):
                for b in range(a, 4):
                    acc = 0.0
                    for k in range(4):
                        acc += tmp[a, k] * T[k, b]
                    covs[j, st, a * 4 + b] = acc
                    covs[j, st, b * 4 + a] = acc
        if hit:  # children: every successor, or (dead end) the same edge with a stopped reference
            if has_succ > 0.5:
                lo, hi, child_stopped = succ_ptr[e], succ_ptr[e + 1], False
            else:
                lo, hi, child_stopped = 0, 1, True
            for q in range(lo, hi):
                if n >= max_seg:
                    return -1, parent, edge, k0, end, weight, ped, stopped, means, covs
                parent[n] = j
                edge[n] = e if child_stopped else succ_idx[q]
                k0[n] = k0[j] + stop
                ped[n] = ped[j]
                weight[n] = weight[j] / (hi - lo)
                stopped[n] = child_stopped
                x_start[n] = means[j, stop]
                P_start[n] = covs[j, stop]
                if heading_consistent and not child_stopped:
                    _switch_state(x_start[n], P_start[n], c, s, hd, vr, edata[edge[n]])
                n += 1
    return n, parent, edge, k0, end, weight, ped, stopped, means, covs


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
def branch_rows(n_seg, parent, k0, S):
    """Per leaf (branch): the chain of segment ids root..leaf (padded with -1) and, per step,
    the segment row and relative step holding it (a child's step 0 is its parent's last)."""
    has_child = np.zeros(n_seg, np.bool_)
    depth = np.zeros(n_seg, np.int64)
    for i in range(n_seg):
        if parent[i] >= 0:
            has_child[parent[i]] = True
            depth[i] = depth[parent[i]] + 1
    n_leaf = 0
    max_depth = 0
    for i in range(n_seg):
        if not has_child[i]:
            n_leaf += 1
            if depth[i] > max_depth:
                max_depth = depth[i]
    chains = np.full((n_leaf, max_depth + 1), -1, np.int64)
    rows = np.empty((n_leaf, S), np.int64)
    rel = np.empty((n_leaf, S), np.int64)
    b = 0
    for i in range(n_seg):
        if has_child[i]:
            continue
        j = i
        while j >= 0:
            chains[b, depth[j]] = j
            j = parent[j]
        for q in range(depth[i] + 1):
            seg = chains[b, q]
            start = k0[seg] + (1 if q > 0 else 0)
            for k in range(start, S):
                rows[b, k] = seg
                rel[b, k] = k - k0[seg]
        b += 1
    return chains, rows, rel
