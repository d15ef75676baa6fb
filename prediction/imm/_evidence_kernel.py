"""Compiled (numba) form of the mode filter of :mod:`prediction.imm.evidence`.

The same maths as :meth:`ModeEvidence.step` / :meth:`ModeEvidence._update`, as scalar loops
over pedestrians and strips; used when numba is installed and tested against the numpy form.
Without numba :data:`HAVE_NUMBA` is False and nothing here is compiled.
"""

from __future__ import annotations

import math

import numpy as np

from prediction._kernel import HAVE_NUMBA, njit

__all__ = ["HAVE_NUMBA", "filter_history", "filter_step"]


@njit(cache=True, fastmath=False)
def _strip_distance(px, py, p0, dirs, length, hw, e):
    dx = px - p0[e, 0]
    dy = py - p0[e, 1]
    along = dx * dirs[e, 0] + dy * dirs[e, 1]
    lat = dirs[e, 0] * dy - dirs[e, 1] * dx
    da = max(0.0, max(-hw[e] - along, along - length[e] - hw[e]))
    dl = max(0.0, abs(lat) - hw[e])
    return math.sqrt(da * da + dl * dl)


@njit(cache=True, fastmath=False)
def _graph_update(q, i, px, py, phi, moving, ll_walk, c, p0, dirs, length, hw, heading, a_buf, d_buf):
    """The graph mode of row ``i`` at position ``(px, py)`` [m] walking at heading ``phi``
    [rad]: updates the strip weights ``q[i]`` in place and returns the graph mode's
    log-likelihood."""
    g, kappa, lvm, gate, mix, gate_cut, q_cut = c[0], c[6], c[7], c[8], c[9], c[11], c[12]
    uni = -math.log(2.0 * math.pi)
    n_e = q.shape[1]
    tot = 0.0
    for e in range(n_e):
        d = _strip_distance(px, py, p0, dirs, length, hw, e)
        z = d / gate
        d_buf[e] = math.exp(-0.5 * z * z) if z < gate_cut else 0.0  # location weight
        tot += d_buf[e]
    near = tot > 1e-9
    amax = -np.inf
    for e in range(n_e):
        qp = q[i, e]
        if near:
            qp = (1.0 - mix) * qp + mix * d_buf[e] / tot
        if qp <= 0.0:
            a_buf[e] = -np.inf
            continue
        d = _strip_distance(px, py, p0, dirs, length, hw, e)
        ll_dir = kappa * math.cos(phi - heading[e]) - lvm if moving else uni
        ll_e = ll_walk + ll_dir - 0.5 * (d / gate) ** 2
        a_buf[e] = math.log(qp) + g * ll_e
        if a_buf[e] > amax:
            amax = a_buf[e]
    s = 0.0
    for e in range(n_e):
        s += math.exp(a_buf[e] - amax)
    ll_graph = math.log(s) + amax
    for e in range(n_e):
        qn = math.exp(a_buf[e] - ll_graph)
        q[i, e] = qn if qn >= q_cut else 0.0
    return ll_graph


@njit(cache=True, fastmath=False)
def _row_step(log_w, q, ms, nobs, i, px, py, vx, vy, trans, c, p0, dirs, length, hw, heading, a_buf, d_buf):
    """One filter step of row ``i`` (in place). ``c``: constants (see :func:`constants`)."""
    w = np.zeros(3)
    for b in range(3):
        acc = 0.0
        for a in range(3):
            acc += math.exp(log_w[i, a]) * trans[a, b]
        w[b] = acc
    lw = np.log(w)
    ok = math.isfinite(px) and math.isfinite(py) and math.isfinite(vx) and math.isfinite(vy)
    if ok:
        g, lhn, var_s, v_map, spread, v_move, alpha = c[0], c[1], c[2], c[3], c[4], c[5], c[10]
        speed = math.sqrt(vx * vx + vy * vy)
        ll_stand = lhn - 0.5 * speed * speed / var_s
        z = (speed - v_map) / spread
        ll_walk = -0.5 * z * z - math.log(math.sqrt(2.0 * math.pi) * spread)
        uni = -math.log(2.0 * math.pi)
        ll_graph = _graph_update(
            q,
            i,
            px,
            py,
            math.atan2(vy, vx),
            speed >= v_move,
            ll_walk,
            c,
            p0,
            dirs,
            length,
            hw,
            heading,
            a_buf,
            d_buf,
        )
        if math.isfinite(ms[i]):
            ms[i] = ms[i] + alpha * (speed - ms[i])
        else:
            ms[i] = speed
        nobs[i] += 1
        lw[0] += g * (ll_stand + uni)
        lw[1] += g * (ll_walk + uni)
        lw[2] += ll_graph
    m = max(lw[0], max(lw[1], lw[2]))
    s = math.exp(lw[0] - m) + math.exp(lw[1] - m) + math.exp(lw[2] - m)
    lse = math.log(s) + m
    for b in range(3):
        log_w[i, b] = lw[b] - lse


@njit(cache=True, fastmath=False)
def filter_step(log_w, q, ms, nobs, rows, pos, vel, trans, c, p0, dirs, length, hw, heading):
    """:meth:`ModeEvidence.step` for ``rows`` with positions and velocities ``(r, 2)``."""
    a_buf = np.empty(q.shape[1])
    d_buf = np.empty(q.shape[1])
    for j in range(rows.shape[0]):
        _row_step(
            log_w,
            q,
            ms,
            nobs,
            rows[j],
            pos[j, 0],
            pos[j, 1],
            vel[j, 0],
            vel[j, 1],
            trans,
            c,
            p0,
            dirs,
            length,
            hw,
            heading,
            a_buf,
            d_buf,
        )


@njit(cache=True, fastmath=False)
def filter_history(log_w, q, ms, nobs, pos, first, window, ts, trans, c, p0, dirs, length, hw, heading):
    """The loop of :meth:`ModeEvidence.run` over right-aligned histories ``pos (m, n, 2)``
    whose row ``i`` starts at sample ``first[i]``."""
    m, n = pos.shape[0], pos.shape[1]
    a_buf = np.empty(q.shape[1])
    d_buf = np.empty(q.shape[1])
    for k in range(1, n):
        for i in range(m):
            if first[i] > k - 1:
                continue
            vx = np.nan
            vy = np.nan
            if k - window >= first[i]:
                vx = (pos[i, k, 0] - pos[i, k - window, 0]) / (window * ts)
                vy = (pos[i, k, 1] - pos[i, k - window, 1]) / (window * ts)
            _row_step(
                log_w,
                q,
                ms,
                nobs,
                i,
                pos[i, k, 0],
                pos[i, k, 1],
                vx,
                vy,
                trans,
                c,
                p0,
                dirs,
                length,
                hw,
                heading,
                a_buf,
                d_buf,
            )
