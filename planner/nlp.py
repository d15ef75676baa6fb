"""The ``"ipopt"`` and ``"fatrop"`` solvers: the full transcription for CasADi's ``nlpsol``.

Variables in stage order, FATROP's constraint form: stage ``k``'s constraints depend on
``z_k, u_k`` only (the soft constraints of step ``k + 1`` are written on ``F(z_k, u_k)``), the
initial state is an equality row. IPOPT gets the same problem with the constraints on
``z_{k+1}`` (a sparser Jacobian).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from planner.config import MPCConfig
from planner.layout import N_INPUT, N_REF, N_SLOT, NZ, Layout, path_bounds
from planner.problem import StageModel
from planner.qp import SolverRun
from planner.vehicle import NU, NX


@dataclass
class _Rows:
    """Constraint rows of the transcription, with their bounds and equality flags."""

    g: list = field(default_factory=list)
    lbg: list[float] = field(default_factory=list)
    ubg: list[float] = field(default_factory=list)
    eq: list[bool] = field(default_factory=list)

    def add(self, row: ca.SX, lo: list[float], hi: list[float], equality: bool) -> None:
        """Append ``row`` with bounds ``lo <= row <= hi``."""
        self.g.append(row)
        self.lbg += lo
        self.ubg += hi
        self.eq += [equality] * len(lo)


def _reference(layout: Layout, P: ca.SX, k: int) -> ca.SX:
    """Reference parameters ``[x, y, psi, v, s]`` of step ``k``."""
    return P[layout.off_ref + k * N_REF : layout.off_ref + (k + 1) * N_REF]


def _slots(layout: Layout, P: ca.SX, k: int) -> ca.SX:
    """Slot parameters of stage ``k`` (the ellipses of step ``k + 1``)."""
    n = N_SLOT * layout.n_slots
    return P[layout.off_obs + k * n : layout.off_obs + (k + 1) * n]


def transcription(config: MPCConfig, layout: Layout, model: StageModel) -> tuple[dict, _Rows]:
    """The NLP ``{"x", "p", "f", "g"}`` and its rows (bounds, equality flags)."""
    N, fatrop = layout.horizon, config.solver == "fatrop"
    P = ca.SX.sym("P", layout.n_params)
    Z = [ca.SX.sym(f"z{k}", NZ) for k in range(N + 1)]
    U = [ca.SX.sym(f"u{k}", N_INPUT) for k in range(N)]
    lo, hi = path_bounds(layout.n_path, config.vehicle.steer_rate_max, config.dt)
    rows = _Rows()
    w, res = [], []
    slack_sum: ca.SX | int = 0
    for k in range(N):
        w += [Z[k], U[k]]
        nxt = model.f_next(Z[k], U[k])
        gap = Z[k + 1] - nxt
        rows.add(gap if fatrop else -gap, [0.0] * NZ, [0.0] * NZ, True)
        if k == 0:
            rows.add(Z[0] - P[:NZ], [0.0] * NZ, [0.0] * NZ, True)
        xnext = nxt[:NX] if fatrop else Z[k + 1][:NX]
        rows.add(
            model.path_g(xnext, Z[k], U[k], _reference(layout, P, k + 1), _slots(layout, P, k), P[-3:]),
            lo,
            hi,
            False,
        )
        res.append(model.r_stage(Z[k], U[k], _reference(layout, P, k)))
        slack_sum += ca.sum1(U[k][NU:])
    w.append(Z[N])
    res.append(model.r_term(Z[N], _reference(layout, P, N)))
    F = 0.5 * ca.sumsqr(ca.vertcat(*res)) + config.slack_penalty * slack_sum
    return {"x": ca.vertcat(*w), "p": P, "f": F, "g": ca.vertcat(*rows.g)}, rows


class NLPSolver:
    """IPOPT or FATROP on the full transcription.

    Parameters
    ----------
    config : MPCConfig
    layout : Layout
    model : StageModel
    rollout : casadi.Function
        ``(x0, controls (2, N)) -> states (4, N)`` (the checked plan is its rollout).
    """

    backend = "casadi nlpsol"

    def __init__(self, config: MPCConfig, layout: Layout, model: StageModel, rollout: ca.Function) -> None:
        self.config = config
        self.rollout_fn = rollout
        nlp, rows = transcription(config, layout, model)
        self.lbg, self.ubg = np.array(rows.lbg), np.array(rows.ubg)
        opts: dict = {"print_time": False, "expand": True}
        if config.solver == "ipopt":
            opts.update(
                {
                    "ipopt.print_level": 5 if config.verbose else 0,
                    "ipopt.sb": "yes",
                    "ipopt.max_iter": config.max_iter,
                }
            )
        else:
            opts.update(
                {
                    "structure_detection": "auto",
                    "equality": rows.eq,
                    "fatrop.print_level": 10 if config.verbose else 0,
                    "fatrop.max_iter": config.max_iter,
                }
            )
        self.nlp = ca.nlpsol("mpc", config.solver, nlp, opts)

    def run(self, w0: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> SolverRun:
        """One NLP solve from ``w0``."""
        sol = self.nlp(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
        st = self.nlp.stats()
        w = np.asarray(sol["x"]).ravel()
        iters = int(st.get("iter_count", 0))
        status = str(st.get("return_status", "unknown"))
        ok = bool(st.get("success", False)) or status in ("Solved_To_Acceptable_Level",)
        if self.config.solver == "fatrop":  # FATROP reports an integer code
            status = "Solve_Succeeded" if ok else f"fatrop return code {status}"
        return SolverRun(w, ok, status, iters)
