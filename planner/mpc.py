"""Chance-constrained MPC for the ego car: CasADi problem built once, solved every step.

Decision variables are in stage order (what FATROP's structure detection needs):
``w = [z_0, u_0, z_1, u_1, ..., z_{N-1}, u_{N-1}, z_N]`` with the augmented state
``z = [px, py, psi, v, a_prev, delta_prev]`` for the NLP solvers (the previous input is part
of the state, so the input-rate cost couples no stages, which FATROP needs) and
``z = [px, py, psi, v]`` for the QP-based ones (the rate terms couple neighbouring inputs: a
smaller QP), and the stage input ``u = [a, delta, s_obs, s_road]``
(exact-penalty slacks: ``s_obs`` shared by all obstacle slots of the step, ``s_road`` by the
corridor and stop constraints). Stage ``k`` holds, in this order: the dynamics
``z_{k+1} = F(z_k, u_k)``, (stage 0) the initial state, the steering-rate limit, and the soft
constraints on the state of step ``k + 1`` (written as ``F(z_k, u_k)`` for FATROP, whose stage
constraints may only depend on ``z_k, u_k``; as ``z_{k+1}`` for the QP-based solvers, which
gives a sparser Jacobian):

- obstacle slots ``j`` and discs ``i``: ``(p_i - c_j)^T E_j (p_i - c_j) - 1 + s_obs >= 0``;
- road corridor: ``-right - s_road <= e_lat <= left + s_road``;
- stop condition ``v^2 <= 2 b (s_stop - s + s_road)``: the car can always stop before
  ``s_stop`` (the path end, a stop line) with deceleration ``b``; at the last step this is
  the terminal condition: the plan ends in a state from which the car can still stop.

The cost is a sum of squares (lateral and heading error to the path tangent at each step's
reference point, speed error, inputs, input rates, slacks) plus the L1 slack penalty, so a
Gauss-Newton Hessian is exact for the least-squares part. Solvers: ``"rti"`` (real-time
iteration: one Gauss-Newton SQP iteration per call on a sparse PIQP QP, a few more while the
plan still violates an ellipse), ``"sqp"`` (iterated to convergence), ``"fatrop"`` and
``"ipopt"`` (CasADi ``nlpsol``). After every QP step the states are replaced by the model's
rollout of the inputs, so the checked plan and the next linearisation are dynamically exact.
"""

from __future__ import annotations

import bisect
import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from numbers import Real

import casadi as ca
import numpy as np

from planner.codegen import compile_functions, env_enabled
from planner.config import MPCConfig
from planner.constraints import (
    ObstacleArrays,
    ObstacleTracks,
    SlotArrays,
    as_obstacle_tracks,
    assign_slots,
    check_levels,
    ellipse_values,
    step_confidences,
)
from planner.fallback import braking_plan
from planner.reference import ReferencePath
from planner.vehicle import _CA, NU, NX, VehicleParams, _rk4, casadi_step, disc_centers
from prediction.contract import Prediction
from prediction.errors import InputError, ParameterError
from prediction.validation import check_positive, check_shape

NZ = NX + NU  # augmented state
N_REF = 5  # per-step reference: x, y, psi, v, s
STALL_SPEED = 0.5  # [m/s]: a plan ending below it from a standing start is retried cold
QP_BOUND = 1e4  # "infinite" bounds of the QP step, finite and moderate (HPIPM stalls at 1e9)
#: HPIPM's options: "speed" mode (no iterative refinement) starting at mu0 = 100 took 9 interior
#: point iterations per QP on the benchmark problem against 11 for "balance" (same steps to
#: 1e-5), see docs/planner.md
HPIPM_OPTIONS = {"mode": "speed", "mu0": 100.0, "iter_max": 50}


@dataclass(frozen=True)
class PlanResult:
    """Outcome of one :meth:`MPCPlanner.solve`.

    Attributes
    ----------
    success : bool
        The solver converged (or the RTI QP was solved), every input was finite, the car faced
        along its path, and the plan satisfies its constraints within the config's tolerances:
        no ellipse entered by more than ``violation_tolerance``, the corridor and the stop
        condition within ``corridor_tolerance`` and ``stop_tolerance`` [m], the speed and
        steering-rate bounds within ``bound_tolerance``. False whenever ``used_fallback``.
    status : str
        Solver status, or ``"fallback: <reason>"``: the solver's status, ``"violation v >
        tolerance t"`` (an ellipse), ``"infeasible: ..."`` (the other constraints exceeded,
        with their values and tolerances, or a car facing against its path) or
        ``"input: ..."`` (the first non-finite input, e.g. ``"input: stop_s is nan"``).
    states : ndarray, shape (N+1, 4)
        Planned states ``[px, py, psi, v]`` (the nonlinear model's rollout of ``controls``).
    controls : ndarray, shape (N, 2)
        Planned inputs ``[a, delta]``; apply ``controls[0]``.
    solve_time_s : float
        Wall time of the whole call [s] (preparation, solver, checks).
    solver_time_s : float
        Wall time of the solver attempts [s] (reference and slot parameters, solver, plan
        check, restarts and rescue; without input checks and obstacle resampling).
    iterations : int
        Solver iterations (SQP iterations or interior-point iterations).
    max_violation : float
        Largest ``1 - (p - c)^T E (p - c)`` over every given ellipse (not only the slotted
        ones), disc and step ``1..N`` of ``states``; 0 when none is entered, NaN when an input
        was not finite (not evaluated).
    used_fallback : bool
        The returned plan is the braking fallback.
    n_obstacles : int
        Number of ellipse tracks given (branches of all predictions).
    n_dropped : int
        Most tracks left out of the slots at one step (nearest first); 0 when all fit.
    corridor_violation : float
        Largest exit of ``states`` from the road corridor [m] (NaN when an input was not
        finite).
    confidences : ndarray, shape (N+1,)
        Chance-constraint level used per step (see ``MPCConfig.chance_form``).
    solver : str
    """

    success: bool
    status: str
    states: np.ndarray
    controls: np.ndarray
    solve_time_s: float
    solver_time_s: float
    iterations: int
    max_violation: float
    used_fallback: bool
    n_obstacles: int
    n_dropped: int
    corridor_violation: float
    confidences: np.ndarray
    solver: str

    @property
    def control(self) -> np.ndarray:
        """The input to apply now, ``controls[0]`` ``[a, delta]``."""
        return self.controls[0]


@dataclass(frozen=True)
class _Attempt:
    """One solver run from a guess and the check of its plan (internal).

    Attributes
    ----------
    w : ndarray
        Decision variables of the solution.
    ok : bool
        The solver reported success.
    status : str
    iterations : int
    states, controls : ndarray
        The checked plan (the model's rollout of the clipped inputs).
    finite : bool
        The plan has no NaN or inf.
    violation : float
        Largest entry into an ellipse (see :attr:`PlanResult.max_violation`).
    faults : tuple of str
        Other constraints exceeded beyond their tolerances (see ``MPCPlanner._plan_faults``).
    refs : ndarray, shape (N+1, 5)
        Reference parameters used.
    slots : SlotArrays
    """

    w: np.ndarray
    ok: bool
    status: str
    iterations: int
    states: np.ndarray
    controls: np.ndarray
    finite: bool
    violation: float
    faults: tuple[str, ...]
    refs: np.ndarray
    slots: SlotArrays

    def accepted(self, tolerance: float) -> bool:
        """The plan may be used: solved, finite and within every tolerance."""
        return self.ok and self.finite and self.violation <= tolerance and not self.faults

    def reason(self, tolerance: float) -> str:
        """Why the plan is not accepted (for the fallback's status)."""
        if not self.ok:
            return self.status
        if not self.finite:
            return "non-finite plan"
        parts = []
        if self.violation > tolerance:
            parts.append(f"violation {self.violation:.3g} > tolerance {tolerance:.3g}")
        if self.faults:
            parts.append("infeasible: " + "; ".join(self.faults))
        return "; ".join(parts)


@dataclass(frozen=True)
class _Model:
    """CasADi functions of one stage (internal).

    Attributes
    ----------
    f_next : casadi.Function
        ``(z, u) -> z_next``: one RK4 step, the applied input becoming the previous input.
    path_g : casadi.Function
        ``(xn, z, u, pref, pobs, pglob) -> g``, see ``MPCPlanner._path_constraints``.
    r_stage, r_term : casadi.Function
        Least-squares residuals ``(z, u, pref)`` and ``(z, pref)`` (terminal).
    """

    f_next: ca.Function
    path_g: ca.Function
    r_stage: ca.Function
    r_term: ca.Function


def _lat_lon(x: ca.SX, r: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Lateral offset [m] of the position ``x[:2]`` from the tangent of reference ``r`` and
    its arc length [m] along it."""
    dx, dy = x[0] - r[0], x[1] - r[1]
    cs, sn = ca.cos(r[2]), ca.sin(r[2])
    return -sn * dx + cs * dy, cs * dx + sn * dy + r[4]


def _all_finite(a: np.ndarray) -> bool:
    """No NaN or inf in ``a`` (a sum first: one pass, no temporary array)."""
    return math.isfinite(float(np.sum(a))) or bool(np.all(np.isfinite(a)))


def _nonfinite(value: object) -> bool:
    """``value`` is a number that is NaN or infinite (False for anything else)."""
    return isinstance(value, Real) and not isinstance(value, bool) and not math.isfinite(value)


def _obstacle_fault(obstacles: object) -> str | None:
    """The first obstacle holding a non-finite value (None: all finite, or not obstacles at
    all, which :func:`planner.constraints.as_obstacle_tracks` reports)."""
    if isinstance(obstacles, ObstacleArrays):
        arrays = (obstacles.centers, obstacles.shape_matrices)
        return None if all(np.all(np.isfinite(a)) for a in arrays) else \
            "obstacles (ObstacleArrays) hold non-finite values"
    preds = [obstacles] if isinstance(obstacles, Prediction) else obstacles
    if not isinstance(preds, Sequence) or isinstance(preds, str | bytes):
        return None
    for i, pred in enumerate(preds):
        if not isinstance(pred, Prediction):
            continue
        if _nonfinite(pred.ts):
            return f"obstacles[{i}].ts is {pred.ts}"
        for b, branch in enumerate(pred.branches):
            means, covs = np.asarray(branch.means), np.asarray(branch.covs)
            if not (np.all(np.isfinite(means[:, :2])) and np.all(np.isfinite(covs[:, :2, :2]))):
                return f"obstacles[{i}] branch {b} has non-finite means or covariances"
    return None


def _input_fault(
    x0: np.ndarray,
    u_last: np.ndarray,
    obstacles: object,
    stop_s: float | None,
    time_offset: float,
    speed_limit: float | None,
    radii: object,
) -> str | None:
    """The first non-finite input of :meth:`MPCPlanner.solve`, described for the fallback's
    status (None: every input is finite). Predictions are only checked when their resampling
    fails (see ``MPCPlanner._obstacle_tracks``): a walk over every branch costs a fifth of a
    millisecond per call."""
    for name, arr in (("x0", x0), ("u_prev", u_last)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            return f"{name}[{bad[0]}] is {arr[bad[0]]}"
    for name, value in (("stop_s", stop_s), ("time_offset", time_offset),
                        ("speed_limit", speed_limit)):
        if _nonfinite(value):
            return f"{name} is {value}"
    if radii is not None and not isinstance(radii, str):
        try:
            r = np.asarray(radii, dtype=float)
        except (TypeError, ValueError):
            r = np.zeros(0)  # not numbers: as_obstacle_tracks raises for it
        if not np.all(np.isfinite(r)):
            return f"obstacle_radii hold non-finite values: {r.tolist()}"
    return _obstacle_fault(obstacles) if isinstance(obstacles, ObstacleArrays) else None


class MPCPlanner:
    """Receding-horizon planner; build once, call :meth:`solve` every step.

    Parameters
    ----------
    config : MPCConfig
    """

    def __init__(self, config: MPCConfig | None = None) -> None:
        self.config = config or MPCConfig()
        c = self.config
        self._vp: VehicleParams = c.vehicle
        self._offsets = c.vehicle.disc_offsets(c.n_discs)
        self._radius = c.vehicle.disc_radius(c.n_discs)
        self._confidences = c.step_levels()
        self._nu = NU + 2  # inputs, obstacle slack, road slack
        vp = c.vehicle
        self._u_lo = np.array([-vp.brake_max, -vp.steer_max])
        self._u_hi = np.array([vp.accel_max, vp.steer_max])
        self._build()
        self._rescue = (
            MPCPlanner(replace(c, solver=c.rescue_solver, rescue_solver=None))
            if c.rescue_solver is not None and c.solver in ("rti", "sqp")
            else None
        )
        self.reset()

    @property
    def disc_offsets(self) -> np.ndarray:
        """Longitudinal offsets [m] of the ego discs from the body centre."""
        return self._offsets.copy()

    @property
    def disc_radius(self) -> float:
        """Radius [m] of each ego disc."""
        return self._radius

    # ------------------------------------------------------------------ build
    def _build(self) -> None:
        """The stage functions, the variable and parameter layout, then the NLP solver or the
        RTI/SQP QP (its data function, the QP solver and the rollout projection)."""
        c = self.config
        N, nu = c.horizon, self._nu
        self._stride = NZ + nu
        self._nw = N * self._stride + NZ
        self._z_idx = np.array([k * self._stride + np.arange(NZ) for k in range(N + 1)])
        self._u_idx = np.array([k * self._stride + NZ + np.arange(nu) for k in range(N)])
        self._x_idx, self._u_ctrl = self._z_idx[:, :NX], self._u_idx[:, :NU]  # [px..v], [a, delta]
        self._off_ref = NZ
        self._off_obs = NZ + (N + 1) * N_REF
        self._np = self._off_obs + N * 5 * c.n_slots + 3
        self._n_path = 1 + c.n_slots * c.n_discs + 3  # rate, ellipses, corridor (2), stop
        model = self._model()
        rollout = casadi_step(c.dt, self._vp).mapaccum("rollout", N)
        if c.solver in ("ipopt", "fatrop"):
            self._build_nlp(model)
            self.backend = "casadi nlpsol"
            self._rollout_fn = rollout
        else:
            self._build_qp(model, rollout)

    def _model(self) -> _Model:
        """Dynamics, path constraints and least-squares residuals of one stage."""
        c, wts = self.config, self.config.weights
        z = ca.SX.sym("z", NZ)
        u = ca.SX.sym("u", self._nu)
        pref = ca.SX.sym("pref", N_REF)  # reference at the step of the state considered
        z_next = ca.vertcat(_rk4(z[:NX], u[:NU], c.dt, self._vp, _CA), u[:NU])
        lat, _ = _lat_lon(z, pref)
        sq = math.sqrt
        r_state = ca.vertcat(
            sq(wts.lateral) * lat, sq(wts.heading) * (z[2] - pref[2]),
            # speed *along the path* (progress rate): driving fast across the path earns nothing
            sq(wts.speed) * (z[3] * ca.cos(z[2] - pref[2]) - pref[3]),
        )
        r_input = ca.vertcat(
            sq(wts.accel) * u[0], sq(wts.steer) * u[1],
            sq(wts.accel_rate) * (u[0] - z[4]) / c.dt, sq(wts.steer_rate) * (u[1] - z[5]) / c.dt,
            u[NU:],  # quadratic slack regulariser (weight 1)
        )
        return _Model(
            f_next=ca.Function("z_next", [z, u], [z_next]),
            path_g=self._path_constraints(z, u),
            r_stage=ca.Function("r_stage", [z, u, pref], [ca.vertcat(r_state, r_input)]),
            r_term=ca.Function("r_term", [z, pref], [sq(wts.terminal) * r_state]),
        )

    def _path_constraints(self, z: ca.SX, u: ca.SX) -> ca.Function:
        """``(xn, z, u, pref, pobs, pglob) -> [rate, ellipses, corridor, stop]``: the
        steering-rate change of stage ``z, u`` and the soft constraints on the next state
        ``xn`` (``pref``: reference of that step; ``pobs``: its slots ``cx, cy, E11, E12,
        E22``; ``pglob``: corridor left, right [m], ``s_stop`` [m])."""
        c = self.config
        M = c.n_slots
        xn = ca.SX.sym("xn", NX)
        pref = ca.SX.sym("pref", N_REF)
        pobs = ca.SX.sym("pobs", 5 * M)
        pglob = ca.SX.sym("pglob", 3)
        lat, lon = _lat_lon(xn, pref)
        s_obs, s_road = u[NU], u[NU + 1]
        g_obs = []
        for j in range(M):
            cx, cy, e11, e12, e22 = (pobs[5 * j + i] for i in range(5))
            for off in self._offsets:
                px = xn[0] + off * ca.cos(xn[2]) - cx
                py = xn[1] + off * ca.sin(xn[2]) - cy
                g_obs.append(e11 * px * px + 2 * e12 * px * py + e22 * py * py - 1 + s_obs)
        g = ca.vertcat(
            u[1] - z[5],
            *g_obs,
            pglob[0] + s_road - lat,
            lat + pglob[1] + s_road,
            pglob[2] - lon + s_road - xn[3] ** 2 / (2 * c.terminal_brake),  # [m]
        )
        return ca.Function("path_g", [xn, z, u, pref, pobs, pglob], [g])

    def _path_bounds(self) -> tuple[list[float], list[float]]:
        """Lower and upper bounds of one stage's ``path_g`` rows."""
        rate = self._vp.steer_rate_max * self.config.dt
        n_soft = self._n_path - 1
        return [-rate] + [0.0] * n_soft, [rate] + [math.inf] * n_soft

    def _build_nlp(self, model: _Model) -> None:
        """IPOPT or FATROP on the full transcription (stage order, FATROP's constraint form:
        stage ``k``'s constraints depend on ``z_k, u_k`` only, the initial state as a row)."""
        c = self.config
        N, fatrop = c.horizon, c.solver == "fatrop"
        P = ca.SX.sym("P", self._np)
        Z = [ca.SX.sym(f"z{k}", NZ) for k in range(N + 1)]
        U = [ca.SX.sym(f"u{k}", self._nu) for k in range(N)]
        lo, hi = self._path_bounds()
        w, g, lbg, ubg, eq, res = [], [], [], [], [], []
        slack_sum = 0
        for k in range(N):
            w += [Z[k], U[k]]
            nxt = model.f_next(Z[k], U[k])
            gap = Z[k + 1] - nxt
            g.append(gap if fatrop else -gap)
            rows = NZ
            if k == 0:
                g.append(Z[0] - P[:NZ])
                rows += NZ
            lbg += [0.0] * rows
            ubg += [0.0] * rows
            eq += [True] * rows
            xnext = nxt[:NX] if fatrop else Z[k + 1][:NX]
            g.append(model.path_g(xnext, Z[k], U[k], self._p_ref(P, k + 1), self._p_obs(P, k),
                                  P[-3:]))
            lbg += lo
            ubg += hi
            eq += [False] * len(lo)
            res.append(model.r_stage(Z[k], U[k], self._p_ref(P, k)))
            slack_sum += ca.sum1(U[k][NU:])
        w.append(Z[N])
        res.append(model.r_term(Z[N], self._p_ref(P, N)))
        F = 0.5 * ca.sumsqr(ca.vertcat(*res)) + c.slack_penalty * slack_sum
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        nlp = {"x": ca.vertcat(*w), "p": P, "f": F, "g": ca.vertcat(*g)}
        opts: dict = {"print_time": False, "expand": True}
        if c.solver == "ipopt":
            opts.update({"ipopt.print_level": 5 if c.verbose else 0, "ipopt.sb": "yes",
                         "ipopt.max_iter": c.max_iter})
        else:
            opts.update({"structure_detection": "auto", "equality": eq,
                         "fatrop.print_level": 10 if c.verbose else 0,
                         "fatrop.max_iter": c.max_iter})
        self._nlp = ca.nlpsol("mpc", c.solver, nlp, opts)

    def _p_ref(self, P: ca.SX | ca.MX, k: int) -> ca.SX | ca.MX:
        """Reference parameters ``[x, y, psi, v, s]`` of step ``k``."""
        return P[self._off_ref + k * N_REF: self._off_ref + (k + 1) * N_REF]

    def _p_obs(self, P: ca.SX | ca.MX, k: int) -> ca.SX | ca.MX:
        """Slot parameters of stage ``k`` (the ellipses of step ``k + 1``)."""
        n = 5 * self.config.n_slots
        return P[self._off_obs + k * n: self._off_obs + (k + 1) * n]

    def _qp_stage_functions(self, model: _Model) -> tuple[ca.Function, ca.Function]:
        """Per-stage QP data, ``(z, u, z_next, pref, pref_next, pobs, pglob) -> (c, J, H,
        grad)``: the stage's rows (dynamics gap ``F(z, u) - z_next``, then the path
        constraints of step ``k + 1``) and their Jacobian in ``(z, u)`` only, as HPIPM's stage
        structure needs; the Gauss-Newton Hessian block (with a 1e-4 regulariser) and the
        cost gradient; and the terminal ``(z_N, pref_N) -> (H_N, grad_N)``.

        The path constraints are linearised at ``z_next`` and the linearised dynamics are
        substituted for ``dz_next``, which is the QP of constraining ``z_next`` directly (the
        same step also where the guess has dynamics gaps, e.g. the shifted last stage)."""
        c = self.config
        z = ca.SX.sym("z", NZ)
        u = ca.SX.sym("u", self._nu)
        zn = ca.SX.sym("zn", NZ)
        pr, prn = ca.SX.sym("pr", N_REF), ca.SX.sym("prn", N_REF)
        po, pg = ca.SX.sym("po", 5 * c.n_slots), ca.SX.sym("pg", 3)
        xu = ca.vertcat(z, u)
        nxt = model.f_next(z, u)
        gap = nxt - zn
        Jf = ca.jacobian(nxt, xu)
        # path constraints h(z_{k+1}, z_k, u_k) linearised at z_{k+1}, with the linearised
        # dynamics dz_{k+1} = Jf d(z_k, u_k) + gap substituted: stage k's variables only
        h = model.path_g(zn[:NX], z, u, prn, po, pg)
        h_zn = ca.jacobian(h, zn)
        rows = ca.vertcat(gap, h + ca.mtimes(h_zn, gap))
        J = ca.vertcat(Jf, ca.jacobian(h, xu) + ca.mtimes(h_zn, Jf))
        r = model.r_stage(z, u, pr)
        Jr = ca.jacobian(r, xu)
        penalty = ca.vertcat(ca.DM.zeros(NZ + NU), c.slack_penalty * ca.DM.ones(self._nu - NU))
        stage = ca.Function(
            "qp_stage", [z, u, zn, pr, prn, po, pg],
            [rows, J, ca.mtimes(Jr.T, Jr) + 1e-4 * ca.SX.eye(self._stride),
             ca.mtimes(Jr.T, r) + penalty])
        rt = model.r_term(z, pr)
        Jt = ca.jacobian(rt, z)
        term = ca.Function("qp_term", [z, pr],
                           [ca.mtimes(Jt.T, Jt) + 1e-4 * ca.SX.eye(NZ), ca.mtimes(Jt.T, rt)])
        return stage, term

    def _qp_data_function(self, model: _Model) -> ca.Function:
        """``(w, p, vmax) -> (H, grad, A, lba, uba, lbx, ubx)``: the QP in the step ``dw`` at
        ``w`` (the conic solver's inputs; ``vmax`` the speed bounds of steps ``1..N``, see
        :meth:`_bounds_expression`), in HPIPM's stage layout: stage ``k``'s rows are
        its dynamics gap ``F(z_k, u_k) - z_{k+1}`` then its path constraints; ``H`` is block
        diagonal per stage. Built from one stage function mapped over the horizon (small
        generated code); bounds clipped to +-``QP_BOUND``."""
        c = self.config
        N, s, n_rows = c.horizon, self._stride, NZ + self._n_path
        stage, term = self._qp_stage_functions(model)
        W, P = ca.MX.sym("w", self._nw), ca.MX.sym("p", self._np)
        body = ca.reshape(W[: N * s], s, N)
        zN = W[N * s:]
        refs = ca.reshape(P[self._off_ref: self._off_obs], N_REF, N + 1)
        obs = ca.reshape(P[self._off_obs: self._np - 3], 5 * c.n_slots, N)
        stages = stage.map("qp_stages", "serial", N, [6], [])
        rows, J, Hs, grads = stages(body[:NZ, :], body[NZ:, :], ca.horzcat(body[:NZ, 1:], zN),
                                    refs[:, :N], refs[:, 1:], obs, P[self._np - 3:])
        HN, gN = term(zN, refs[:, N])
        H = ca.diagcat(*ca.horzsplit(Hs, s), HN)
        A = ca.horzcat(ca.diagcat(*ca.horzsplit(J, s)), ca.MX(N * n_rows, NZ))
        # the -I of z_{k+1} in the gap rows of stage k (a constant with its own sparsity)
        ri = np.concatenate([k * n_rows + np.arange(NZ) for k in range(N)])
        ci = np.concatenate([(k + 1) * s + np.arange(NZ) for k in range(N)])
        eye = ca.DM(ca.Sparsity.triplet(N * n_rows, self._nw, ri.tolist(), ci.tolist()), -1.0)
        grad = ca.densify(ca.vertcat(ca.vec(grads), gN))
        vmax = ca.MX.sym("vmax", N)
        lbx, ubx = self._bounds_expression(P[:NZ], vmax)
        g = ca.vec(rows)
        # bounds of the step, finite and moderate (HPIPM stalls with 1e9 for infinity)
        bounds = [ca.fmax(ca.DM(self._lbg) - g, -QP_BOUND), ca.fmin(ca.DM(self._ubg) - g, QP_BOUND),
                  ca.fmax(lbx - W, -QP_BOUND), ca.fmin(ubx - W, QP_BOUND)]
        return ca.Function("qp_data", [W, P, vmax], [H, grad, A + eye, *bounds],
                           ["w", "p", "vmax"], ["h", "g", "a", "lba", "uba", "lbx", "ubx"])

    def _bounds_expression(self, z0: ca.MX, vmax: ca.MX) -> tuple[ca.MX, ca.MX]:
        """The variable bounds of :meth:`_bounds` as expressions of the initial state and the
        speed bounds of steps ``1..N`` (what varies between calls; the rest is constant), so
        that only those are passed to the QP data function."""
        lbx, ubx = self._bounds(np.zeros(NZ))
        z_pos, v_pos = self._z_idx[0], self._z_idx[1:, 3]
        lbx[z_pos] = ubx[z_pos] = ubx[v_pos] = 0.0
        n, N = self._nw, self.config.horizon
        pick_z = ca.DM(ca.Sparsity.triplet(n, NZ, z_pos.tolist(), list(range(NZ))), 1.0)
        pick_v = ca.DM(ca.Sparsity.triplet(n, N, v_pos.tolist(), list(range(N))), 1.0)
        at_z0 = ca.mtimes(pick_z, z0)
        return ca.DM(lbx) + at_z0, ca.DM(ubx) + at_z0 + ca.mtimes(pick_v, vmax)

    def _project_function(self, rollout: ca.Function) -> ca.Function:
        """``(w, dw, p) -> (w_new, max |dw|, |dw|^2)``: the inputs of ``w + dw`` clipped to
        their bounds, the states replaced by the model's rollout of them from the initial state
        ``z0 = p[:6]`` (the previous-input states by the inputs), the slacks kept."""
        N, s = self.config.horizon, self._stride
        W, dW, P = ca.MX.sym("w", self._nw), ca.MX.sym("dw", self._nw), ca.MX.sym("p", self._np)
        z0 = P[:NZ]
        body = ca.reshape(W[: N * s] + dW[: N * s], s, N)
        lo = ca.repmat(ca.DM(self._u_lo), 1, N)
        hi = ca.repmat(ca.DM(self._u_hi), 1, N)
        controls = ca.fmin(ca.fmax(body[NZ: NZ + NU, :], lo), hi)
        states = ca.vertcat(rollout(z0[:NX], controls), controls)  # z_1 .. z_N
        new = ca.vertcat(ca.horzcat(z0, states[:, : N - 1]), controls, body[NZ + NU:, :])
        return ca.Function("rti_project", [W, dW, P],
                           [ca.vertcat(ca.vec(new), states[:, N - 1]), ca.norm_inf(dW),
                            ca.sumsqr(dW)])

    def _build_qp(self, model: _Model, rollout: ca.Function) -> None:
        """The RTI/SQP QP: data function, rollout projection (compiled when enabled, see
        :mod:`planner.codegen`) and the CasADi conic solver."""
        c = self.config
        lo, hi = self._path_bounds()
        self._lbg = np.tile([0.0] * NZ + lo, c.horizon)
        self._ubg = np.tile([0.0] * NZ + hi, c.horizon)
        fns = [self._qp_data_function(model), self._project_function(rollout), rollout]
        # the QP solver first: a plugin that cannot be loaded fails before any compiling
        self._qp = self._conic(fns[0].sparsity_out(0), fns[0].sparsity_out(2))
        self._qp_pad = [ca.DM()] * (self._qp.n_in() - fns[0].n_out())  # default inputs
        if self._codegen_enabled():
            built = compile_functions("pedmpc_qp", fns)
            fns = [built.functions[f.name()] for f in fns]
            self.backend = built.note
            if not built.compiled and c.codegen:
                warnings.warn(f"MPCConfig(codegen=True): {built.note}", RuntimeWarning,
                              stacklevel=3)
        else:
            self.backend = "casadi vm: code generation disabled"
        self._qp_data, self._project_fn, self._rollout_fn = fns

    def _codegen_enabled(self) -> bool:
        """``MPCConfig.codegen``, or ``$PEDMPC_CODEGEN`` when it is None."""
        flag = self.config.codegen
        return env_enabled() if flag is None else flag

    def _conic(self, h: ca.Sparsity, a: ca.Sparsity) -> ca.Function:
        """The CasADi conic solver of ``MPCConfig.qp_solver`` with this problem's options."""
        c = self.config
        N = c.horizon
        opts: dict = {"error_on_fail": True}  # a failed QP raises: no stats() per call
        if c.qp_solver == "hpipm":
            opts.update({"N": N, "nx": [NZ] * (N + 1), "nu": [self._nu] * N + [0],
                         "ng": [self._n_path] * N + [0], "inf": QP_BOUND,
                         "hpipm": dict(HPIPM_OPTIONS)})
        elif c.qp_solver == "osqp":  # tighter than its defaults (1e-3): RTI steps need ~1e-5
            opts["osqp"] = {"verbose": c.verbose, "eps_abs": 1e-5, "eps_rel": 1e-5,
                            "max_iter": 20000, "polish": True}
        elif c.qp_solver == "qpoases":
            opts.update({"printLevel": "high" if c.verbose else "none", "sparse": True})
        for key, value in (c.qp_options or {}).items():
            if isinstance(value, dict) and isinstance(opts.get(key), dict):
                opts[key] = {**opts[key], **value}
            else:
                opts[key] = value
        try:
            return ca.conic("qp", c.qp_solver, {"h": h, "a": a}, opts)
        except RuntimeError as exc:
            detail = [line for line in str(exc).splitlines() if line.strip()][-1]
            raise ParameterError(
                f"MPCConfig.qp_solver {c.qp_solver!r} cannot be loaded by this CasADi build "
                f"with options {opts} (try 'hpipm' or 'piqp'): {detail}"
            ) from None

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the warm start and the last feasible plan."""
        self._w: np.ndarray | None = None
        self._last_states: np.ndarray | None = None
        self._last_controls: np.ndarray | None = None
        self._last_u: np.ndarray = np.zeros(NU)
        self._s_hint: float | None = None
        self._warm_states: np.ndarray | None = None  # a braking plan to restart from
        self._warm_controls: np.ndarray | None = None
        self._s_memo: tuple | None = None  # (reference, (x, y, s_hint), s)
        self._corridor_memo: tuple | None = None  # (states, reference, violation)

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        x0: np.ndarray,
        obstacles: object = None,
        *,
        reference: ReferencePath,
        u_prev: np.ndarray | None = None,
        stop_s: float | None = None,
        time_offset: float = 0.0,
        confidence: float | None = None,
        horizon_risk: float | None = None,
        speed_limit: float | None = None,
        obstacle_radii: Sequence[float] | np.ndarray | None = None,
    ) -> PlanResult:
        """Plan from ``x0`` around ``obstacles`` along ``reference``.

        Parameters
        ----------
        x0 : ndarray, shape (4,)
            Current state ``[px, py, psi, v]`` [m, m, rad, m/s].
        obstacles : None, list of Prediction, Prediction or ObstacleArrays
            See :mod:`planner.constraints`.
        reference : ReferencePath
            Path to follow; its ``speed`` is the reference speed [m/s].
        u_prev : ndarray, shape (2,), optional
            Input applied at the previous step (for the rate limits); defaults to the first
            input of the previous plan.
        stop_s : float, optional
            Arc length [m] before which the car must always be able to stop (a stop line);
            defaults to the path end.
        time_offset : float
            Age of the predictions [s] (their step 0 is ``time_offset`` before now).
        confidence, horizon_risk : float, optional
            Override the config's per-step ellipse confidence or whole-horizon risk bound for
            this call (the ellipses are solver parameters: no rebuild). At most one of them.
        speed_limit : float, optional
            Hard upper bound on the planned speed [m/s] (a legal limit; the reference speed
            is only a cost target); defaults to the vehicle's ``v_max``. A car faster than it
            is planned down to it at 0.9 of the maximal braking.
        obstacle_radii : sequence of float, optional
            Body radius [m] of each obstacle (a pedestrian's disc), one per prediction: it is
            added to the ego disc radius in one Minkowski step, so the constrained set contains
            every ellipse grown by both bodies. Default 0.

        Returns
        -------
        PlanResult
            ``success`` only for a plan that satisfies its constraints within the config's
            tolerances (ellipses, corridor, stop condition, speed and steering-rate bounds)
            from a state facing along the reference. Never raises for solver trouble, an
            infeasible plan or a non-finite value in ``x0``, ``u_prev``, ``stop_s``,
            ``time_offset``, ``speed_limit``, ``obstacle_radii`` or the obstacles: the braking
            fallback is returned, flagged (``used_fallback``), with a ``status`` saying why
            (``"fallback: input: stop_s is nan"``, ``"fallback: infeasible: corridor violation
            691.7 m > tol 4 m"``, ...).

        Raises
        ------
        InputError
            If ``x0`` or ``u_prev`` has the wrong shape, ``stop_s`` is not a number or an
            obstacle array has the wrong shape (programming errors, not data faults).
        ParameterError
            Both ``confidence`` and ``horizon_risk``, or a negative ``speed_limit``.
        """
        t_start = time.perf_counter()
        c = self.config
        x0, u_last, confidences = self._check_call(x0, reference, u_prev, stop_s, confidence,
                                                   horizon_risk, speed_limit)
        fault = _input_fault(x0, u_last, obstacles, stop_s, time_offset, speed_limit,
                             obstacle_radii)
        tracks = None if fault is not None else self._obstacle_tracks(
            obstacles, confidences, time_offset, obstacle_radii)
        if isinstance(tracks, str):
            fault = tracks
        if fault is not None or not isinstance(tracks, ObstacleTracks):
            return self._input_fallback(x0, u_last, str(fault), confidences, t_start)
        z0 = np.concatenate([x0, u_last])
        s_stop = reference.length if stop_s is None else float(stop_s)
        lbx, ubx = self._bounds(z0, speed_limit)
        t_solver = time.perf_counter()
        best, reason, iters, s_now = self._plan(z0, tracks, reference, s_stop, lbx, ubx, obstacles, {
            "stop_s": stop_s, "time_offset": time_offset, "confidence": confidence,
            "horizon_risk": horizon_risk, "speed_limit": speed_limit,
            "obstacle_radii": obstacle_radii})
        n_dropped = 0 if best is None else best.slots.n_dropped
        solver_time = time.perf_counter() - t_solver
        used_fallback = best is None or not best.accepted(c.violation_tolerance)
        if used_fallback:
            states, controls = self._fallback(x0, float(u_last[1]))
            viol, status = self._violation(states, tracks), f"fallback: {reason}"
        else:
            states, controls, viol, status = best.states, best.controls, best.violation, best.status
            self._w = best.w
            self._last_states, self._last_controls = states, controls
            self._last_u = controls[0].copy()
        self._s_hint = s_now
        return PlanResult(
            success=not used_fallback, status=status, states=states, controls=controls,
            solve_time_s=time.perf_counter() - t_start, solver_time_s=solver_time,
            iterations=int(iters), max_violation=float(viol), used_fallback=used_fallback,
            n_obstacles=tracks.n_tracks, n_dropped=n_dropped,
            corridor_violation=self._corridor_violation(states, reference),
            confidences=confidences.copy(), solver=c.solver,
        )

    # ------------------------------------------------------------------ solve steps
    def _plan(self, z0: np.ndarray, tracks: ObstacleTracks, reference: ReferencePath,
              s_stop: float, lbx: np.ndarray, ubx: np.ndarray, obstacles: object, kw: dict
              ) -> tuple[_Attempt | None, str, int, float]:
        """The heading check, the solver attempts and the rescue solver: the plan to use (None
        for a car facing against its path), why it is not accepted, the iterations of all runs
        and the current arc length [m]; ``kw`` are the remaining :meth:`solve` arguments."""
        c = self.config
        heading, s_now = self._heading_error(z0[:NX], reference)
        if heading > c.max_heading_error:
            return None, (f"infeasible: x0 faces against the reference (heading error "
                          f"{heading:.2f} rad > max_heading_error {c.max_heading_error:.2f} rad)"
                          ), 0, s_now
        best, iters = self._solve_attempts(z0, tracks, reference, s_stop, lbx, ubx)
        if not best.accepted(c.violation_tolerance) and self._rescue is not None:
            best, n = self._rescued(best, z0[:NX], obstacles, reference, z0[NX:], kw)
            iters += n
        return best, best.reason(c.violation_tolerance), iters, float(best.refs[0, 4])

    def _obstacle_tracks(self, obstacles: object, confidences: np.ndarray, time_offset: float,
                         radii: object) -> ObstacleTracks | str:
        """The obstacles resampled onto the grid, or the first non-finite value among them
        (for the fallback's status) when the resampling rejects them for that.

        Raises
        ------
        InputError, ParameterError
            For obstacles that are wrong without holding a non-finite value (shapes, types).
        """
        c = self.config
        try:
            return as_obstacle_tracks(
                obstacles, dt=c.dt, n_steps=c.horizon, confidences=confidences,
                time_offset=time_offset, radii=radii, chance_form=c.chance_form)
        except (InputError, ParameterError):
            fault = _obstacle_fault(obstacles)
            if fault is None:
                raise
            return fault

    def _check_call(
        self,
        x0: object,
        reference: object,
        u_prev: object,
        stop_s: object,
        confidence: float | None,
        horizon_risk: float | None,
        speed_limit: float | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Shapes and types of the arguments (programming errors raise; non-finite values are
        left to :func:`_input_fault`). Returns ``x0``, the previous input and the levels."""
        c = self.config
        x0 = check_shape("x0", x0, (NX,))
        if not isinstance(reference, ReferencePath):
            raise InputError(f"reference must be a ReferencePath, got {type(reference).__name__}")
        u_last = self._last_u if u_prev is None else check_shape("u_prev", u_prev, (NU,))
        if stop_s is not None and (isinstance(stop_s, bool) or not isinstance(stop_s, Real)):
            raise InputError(f"stop_s must be a number [m] or None, got {stop_s!r}")
        if confidence is not None and horizon_risk is not None:
            raise ParameterError("pass at most one of confidence and horizon_risk")
        if speed_limit is not None and not _nonfinite(speed_limit):
            check_positive("speed_limit", speed_limit)
        if confidence is None and horizon_risk is None:
            return x0, u_last, self._confidences
        confidences = step_confidences(
            c.horizon, confidence=c.confidence if confidence is None else confidence,
            horizon_risk=horizon_risk, scheme=c.risk_scheme,
        )
        check_levels(confidences, c.chance_form, "solve(confidence=/horizon_risk=)")
        return x0, u_last, confidences

    def _input_fallback(self, x0: np.ndarray, u_last: np.ndarray, fault: str,
                        confidences: np.ndarray, t_start: float) -> PlanResult:
        """The flagged braking fallback for a non-finite input (nothing is solved or checked:
        ``max_violation`` and ``corridor_violation`` are NaN). Non-finite entries of ``x0`` are
        taken from the last plan's prediction of the current state; without one, the speed is
        taken as ``v_max`` (so the fallback brakes as hard as allowed)."""
        c, vp = self.config, self._vp
        last = self._last_states
        guess = last[1] if last is not None else np.array([0.0, 0.0, 0.0, vp.v_max])
        start = np.where(np.isfinite(x0), x0, guess)
        steer = float(u_last[1]) if np.isfinite(u_last[1]) else float(self._last_u[1])
        states, controls = self._fallback(start, steer)
        return PlanResult(
            success=False, status=f"fallback: input: {fault}", states=states, controls=controls,
            solve_time_s=time.perf_counter() - t_start, solver_time_s=0.0, iterations=0,
            max_violation=math.nan, used_fallback=True, n_obstacles=0, n_dropped=0,
            corridor_violation=math.nan, confidences=confidences.copy(), solver=c.solver,
        )

    def _fallback(self, x0: np.ndarray, steer_prev: float) -> tuple[np.ndarray, np.ndarray]:
        """The braking plan (:func:`planner.fallback.braking_plan` along the last plan) from
        ``x0``; the next call warm-starts from it."""
        c = self.config
        states, controls = braking_plan(
            x0, c.horizon, c.dt, self._vp, last_states=self._last_states_shifted(),
            last_controls=self._last_controls_shifted(), steer_prev=steer_prev,
        )
        self._w = None  # restart the warm start from the braking plan next time
        self._warm_states, self._warm_controls = states, controls
        self._last_states, self._last_controls = states, controls
        self._last_u = controls[0].copy()
        return states, controls

    def _solve_attempts(
        self,
        z0: np.ndarray,
        tracks: ObstacleTracks,
        reference: ReferencePath,
        s_stop: float,
        lbx: np.ndarray,
        ubx: np.ndarray,
    ) -> tuple[_Attempt, int]:
        """The solver from the warm start and, for RTI, a cold restart when that plan is not
        accepted or stands still; returns the plan to use and the iterations of all runs."""
        c = self.config
        tol = c.violation_tolerance
        warm = self._w is not None or self._warm_states is not None
        args = (z0, tracks, reference, s_stop, lbx, ubx)
        best = self._attempt(self._initial_guess(z0, reference), *args)
        iters = best.iterations
        if c.solver != "rti" or not warm:
            return best, iters
        if not best.accepted(tol):
            # the warm start may hold the iterate in a bad local minimum: restart cold
            cold = self._attempt(self._cold_guess(z0, reference), *args)
            iters += cold.iterations
            if cold.accepted(tol):
                best = replace(cold, status=f"cold restart: {cold.status}")
        elif self._stalled(z0[:NX], best.states, reference):
            # a warm-started RTI iterate that stands still can stay at that KKT point after the
            # way has cleared: restart cold and keep the plan that moves on, if it is safe
            cold = self._attempt(self._cold_guess(z0, reference), *args)
            iters += cold.iterations
            if cold.accepted(tol) and cold.states[-1, 3] > best.states[-1, 3] + STALL_SPEED:
                best = replace(cold, status=f"standstill restart: {cold.status}")
        return best, iters

    def _rescued(self, best: _Attempt, x0: np.ndarray, obstacles: object,
                 reference: ReferencePath, u_last: np.ndarray, kw: dict) -> tuple[_Attempt, int]:
        """The rescue solver's plan from a cold start (``best`` if it falls back too) and its
        iterations; ``kw`` are the remaining :meth:`solve` arguments."""
        rescue = self._rescue
        if rescue is None:
            return best, 0
        rescue.reset()  # cold start: a fresh guess along the path, not the stuck iterate
        rescue._s_hint = self._s_hint
        r = rescue.solve(x0, obstacles, reference=reference, u_prev=u_last, **kw)
        if r.used_fallback:
            return best, r.iterations
        return replace(best, w=self._adopt(rescue), states=r.states, controls=r.controls,
                       violation=r.max_violation, ok=True, finite=True, faults=(),
                       status=f"rescued by {rescue.config.solver}: {r.status}"), r.iterations

    # ------------------------------------------------------------------ helpers
    def _stalled(self, x0: np.ndarray, states: np.ndarray, reference: ReferencePath) -> bool:
        """The car stands and its plan keeps it (nearly) standing though the reference moves."""
        return bool(x0[3] < STALL_SPEED and states[-1, 3] < STALL_SPEED
                    and reference.speed > 2 * STALL_SPEED)

    def _attempt(
        self,
        w0: np.ndarray,
        z0: np.ndarray,
        tracks: ObstacleTracks,
        reference: ReferencePath,
        s_stop: float,
        lbx: np.ndarray,
        ubx: np.ndarray,
    ) -> _Attempt:
        """Parameters from the guess ``w0``, one solver run, and the check of its plan."""
        c = self.config
        x0 = z0[:NX]
        guess_states = w0[self._x_idx]
        refs = self._reference_params(guess_states, reference)
        slots = assign_slots(tracks, guess_states[:, :2], c.n_slots, self._radius)
        p = np.concatenate([
            z0, refs.ravel(),
            np.concatenate([slots.centers, slots.shape_params], axis=-1).ravel(),
            [c.corridor_left, c.corridor_right, s_stop],
        ])
        w0 = np.minimum(np.maximum(w0, lbx), ubx)
        memo: list = [None, None]  # the last evaluated iterate and its result

        def evaluate(w: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, float, tuple[str, ...]]:
            if memo[0] is w:
                return memo[1]
            controls = np.minimum(np.maximum(w[self._u_ctrl], self._u_lo), self._u_hi)
            if c.solver in ("rti", "sqp") and w is not w0:
                states = w[self._x_idx]  # already the rollout (see _project_function)
                states[1:, 3] = np.maximum(states[1:, 3], 0.0)
            else:
                states = self._rollout(x0, controls)
            finite = _all_finite(states) and _all_finite(controls)
            viol = self._violation(states, tracks) if finite else math.inf
            faults = self._plan_faults(states, controls, z0, reference, s_stop, ubx) if finite else ()
            memo[:] = [w, (states, controls, finite, viol, faults)]
            return memo[1]

        def acceptable(w: np.ndarray) -> bool:
            _, _, _, viol, faults = evaluate(w)
            return viol <= c.violation_tolerance and not faults

        try:
            w, ok, status, iters = self._run_solver(w0, p, lbx, ubx, acceptable)
        except RuntimeError as exc:  # CasADi numerical errors: never break the control loop
            w, ok, status, iters = w0, False, f"solver error: {exc}".splitlines()[0], 0
        states, controls, finite, viol, faults = evaluate(w)
        return _Attempt(w, ok, status, iters, states, controls, finite, viol, faults, refs, slots)

    def _plan_faults(self, states: np.ndarray, controls: np.ndarray, z0: np.ndarray,
                     reference: ReferencePath, s_stop: float, ubx: np.ndarray
                     ) -> tuple[str, ...]:
        """The constraints besides the ellipses that a (finite) plan exceeds by more than their
        tolerances: corridor and stop condition [m], speed bounds [m/s], steering rate
        [rad/s] (the inputs are clipped to their bounds, so they hold by construction)."""
        c = self.config
        faults = []
        corridor = self._corridor_violation(states, reference)
        if corridor > c.corridor_tolerance:
            faults.append(f"corridor violation {corridor:.1f} m > tol {c.corridor_tolerance:g} m")
        stop = self._stop_violation(states, reference, s_stop)
        if stop > c.stop_tolerance:
            faults.append(f"stop-line violation {stop:.2f} m > tol {c.stop_tolerance:g} m")
        v = states[1:, 3]
        speed = float(max(0.0, np.max(v - ubx[self._z_idx[1:, 3]]), np.max(-v)))
        if speed > c.bound_tolerance:
            faults.append(f"speed bound exceeded by {speed:.3g} m/s > tol {c.bound_tolerance:g} m/s")
        steer = np.concatenate([[z0[NX + 1]], controls[:, 1]])
        rate = (np.max(np.abs(np.diff(steer))) - self._vp.steer_rate_max * c.dt) / c.dt
        if rate > c.bound_tolerance:
            faults.append(f"steering rate bound exceeded by {rate:.3g} rad/s > tol "
                          f"{c.bound_tolerance:g} rad/s")
        return tuple(faults)

    def _stop_violation(self, states: np.ndarray, reference: ReferencePath, s_stop: float) -> float:
        """Largest ``s + v^2 / (2 b) - s_stop`` [m] over steps ``1..N`` (0 when the car can
        always stop before ``s_stop`` at ``terminal_brake``)."""
        c = self.config
        s0 = self._start_s(states[0, :2], reference)
        reach = self._vp.v_max * c.horizon * c.dt + 10.0
        s = reference.project(states[1:, :2], s_hint=s0 + 0.5 * reach, window=0.5 * reach + 10.0)
        return float(max(0.0, np.max(s + states[1:, 3] ** 2 / (2 * c.terminal_brake) - s_stop)))

    def _start_s(self, xy: np.ndarray, reference: ReferencePath) -> float:
        """Arc length [m] of the point ``xy`` projected near the last step's (``s_hint``),
        memoised for the last point: the current position is projected for the heading
        check, the reference parameters, the stop check and the cold guess."""
        key = (float(xy[0]), float(xy[1]), self._s_hint)
        memo = self._s_memo
        if memo is None or memo[0] is not reference or memo[1] != key:
            memo = self._s_memo = (reference, key, float(reference.project(xy, s_hint=self._s_hint)))
        return memo[2]

    def _heading_error(self, x0: np.ndarray, reference: ReferencePath) -> tuple[float, float]:
        """Heading difference [rad] in ``[0, pi]`` of ``x0`` to the path direction at its
        projection, and that projection's arc length [m]."""
        s0 = self._start_s(x0[:2], reference)
        # reference.pose_at(s0)[2] without its arrays: the heading of the segment holding s0
        i = min(max(bisect.bisect_right(reference.s, s0) - 1, 0), len(reference.headings) - 1)
        psi = float(reference.headings[i])
        return abs((float(x0[2]) - psi + math.pi) % (2 * math.pi) - math.pi), s0

    def _run_solver(
        self,
        w0: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        acceptable: Callable[[np.ndarray], bool],
    ) -> tuple[np.ndarray, bool, str, int]:
        """Run the solver from ``w0``; RTI stops at the first ``acceptable`` iterate."""
        c = self.config
        if c.solver in ("ipopt", "fatrop"):
            sol = self._nlp(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
            st = self._nlp.stats()
            w = np.asarray(sol["x"]).ravel()
            iters = int(st.get("iter_count", 0))
            status = str(st.get("return_status", "unknown"))
            ok = bool(st.get("success", False)) or status in ("Solved_To_Acceptable_Level",)
            if c.solver == "fatrop":  # FATROP reports an integer code
                status = "Solve_Succeeded" if ok else f"fatrop return code {status}"
            return w, ok, status, iters
        n_iter = c.rti_max_iter if c.solver == "rti" else c.max_iter
        w = w0  # never modified in place
        # DM once per run: numpy -> DM conversion costs ~0.1 us per entry (less from a list)
        w_dm, p_dm = ca.DM(w0.tolist()), ca.DM(p.tolist())
        vmax = ca.DM(ubx[self._z_idx[1:, 3]].tolist())
        for it in range(1, n_iter + 1):
            try:
                dw = self._qp.call(self._qp_data.call([w_dm, p_dm, vmax]) + self._qp_pad)[0]
            except RuntimeError as exc:  # error_on_fail: the QP solver did not succeed
                return w, False, f"QP failed ({c.qp_solver}: {self._qp_status(exc)})", it
            w_dm, step, sq = self._project_fn.call([w_dm, dw, p_dm])
            if not math.isfinite(float(sq)):
                return w, False, f"QP failed ({c.qp_solver}: non-finite step)", it
            w = np.array(w_dm.nonzeros())
            if float(step) < 1e-4:
                return w, True, "converged", it
            if c.solver == "rti" and acceptable(w):
                return w, True, "rti step", it
        return w, True, ("rti step" if c.solver == "rti" else "max_iter (QP steps not converged)"), n_iter

    def _qp_status(self, exc: RuntimeError) -> str:
        """The failed QP solver's return status (or the error's first line)."""
        try:
            return str(self._qp.stats().get("return_status", "unknown"))
        except RuntimeError:
            return str(exc).splitlines()[0]

    def _bounds(self, z0: np.ndarray, speed_limit: float | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds: speed (a limit, or braking down to it at 0.9 of the maximum),
        inputs, non-negative slacks; for the QP-based solvers the initial state too (HPIPM
        takes it as a box, ``lbx = ubx``; the NLPs have an equality row for it). The QP data
        function rebuilds them from ``z0`` and the speed bounds (:meth:`_bounds_expression`):
        only those may vary between calls."""
        c, vp = self.config, self._vp
        x0 = z0[:NX]
        lbx = np.full(self._nw, -np.inf)
        ubx = np.full(self._nw, np.inf)
        if c.solver in ("rti", "sqp"):
            lbx[self._z_idx[0]] = ubx[self._z_idx[0]] = z0
        k = np.arange(1, c.horizon + 1)
        limit = vp.v_max if speed_limit is None else min(vp.v_max, float(speed_limit))
        vmax = np.maximum(limit, x0[3] - 0.9 * vp.brake_max * c.dt * k)
        lbx[self._z_idx[1:, 3]] = 0.0
        ubx[self._z_idx[1:, 3]] = vmax
        ui = self._u_idx
        lbx[ui[:, 0]], ubx[ui[:, 0]] = -vp.brake_max, vp.accel_max
        lbx[ui[:, 1]], ubx[ui[:, 1]] = -vp.steer_max, vp.steer_max
        lbx[ui[:, NU:]] = 0.0
        return lbx, ubx

    def _initial_guess(self, z0: np.ndarray, reference: ReferencePath) -> np.ndarray:
        """Shifted previous solution, or a constant-speed run along the path."""
        N = self.config.horizon
        w = np.zeros(self._nw)
        if self._w is not None:
            prev = self._w
            Zp = prev[self._z_idx]
            Up = prev[self._u_idx]
            Z = np.vstack([Zp[1:], Zp[-1:]])
            U = np.vstack([Up[1:], Up[-1:]])
        elif self._warm_states is not None and self._warm_controls is not None:
            xs, us = self._warm_states, self._warm_controls
            self._warm_states = None
            Z = np.hstack([np.vstack([xs[1:], xs[-1:]]),
                           np.vstack([us, us[-1:], us[-1:]])[: N + 1]])
            U = np.zeros((N, self._nu))
            U[:, :NU] = np.vstack([us[1:], us[-1:]])
        else:
            return self._cold_guess(z0, reference)
        Z[0] = z0
        w[self._z_idx] = Z
        w[self._u_idx] = U
        return w

    def _cold_guess(self, z0: np.ndarray, reference: ReferencePath) -> np.ndarray:
        """A run along the path at the current speed, inputs held (no warm start)."""
        N = self.config.horizon
        s0 = self._start_s(z0[:2], reference)
        s = s0 + max(z0[3], 0.0) * self.config.dt * np.arange(N + 1)
        pose = reference.pose_at(s)
        Z = np.zeros((N + 1, NZ))
        Z[:, :2] = pose[:, :2]
        Z[:, 2] = pose[:, 2] + 2 * math.pi * np.round((z0[2] - pose[0, 2]) / (2 * math.pi))
        Z[:, 3] = max(z0[3], 0.0)
        Z[:, 4:] = z0[4:]
        U = np.zeros((N, self._nu))
        U[:, :NU] = z0[4:]
        Z[0] = z0
        w = np.zeros(self._nw)
        w[self._z_idx] = Z
        w[self._u_idx] = U
        return w

    def _adopt(self, other: MPCPlanner) -> np.ndarray:
        """``other``'s last solution in this planner's variable layout (for the warm start)."""
        w = np.zeros(self._nw)
        w[self._z_idx] = other._w[other._z_idx]  # type: ignore[index]
        w[self._u_idx] = other._w[other._u_idx]  # type: ignore[index]
        return w

    def _reference_params(self, states: np.ndarray, reference: ReferencePath) -> np.ndarray:
        """Per-step ``[x_r, y_r, psi_r, v_r, s_r]`` from projecting the guess on the path."""
        N = self.config.horizon
        s0 = self._start_s(states[0, :2], reference)
        reach = self._vp.v_max * N * self.config.dt + 10.0
        s = reference.project(states[:, :2], s_hint=s0 + 0.5 * reach, window=0.5 * reach + 10.0)
        s[0] = s0
        s = np.maximum.accumulate(s)
        pose = reference.pose_at(s)
        psi_r = pose[:, 2] + 2 * math.pi * np.round((states[:, 2] - pose[:, 2]) / (2 * math.pi))
        v_r = np.full(N + 1, min(reference.speed, self._vp.v_max))
        return np.column_stack([pose[:, 0], pose[:, 1], psi_r, v_r, s])

    def _rollout(self, x0: np.ndarray, controls: np.ndarray) -> np.ndarray:
        xs = np.asarray(self._rollout_fn(x0, controls.T)).T
        xs = np.vstack([x0, xs])
        xs[1:, 3] = np.maximum(xs[1:, 3], 0.0)
        return xs

    def _violation(self, states: np.ndarray, tracks: ObstacleTracks) -> float:
        """Largest ``1 - (p - c)^T E (p - c)`` over all tracks, discs and steps ``1..N``."""
        if tracks.n_tracks == 0:
            return 0.0
        discs = disc_centers(states, self._offsets)
        q = ellipse_values(discs, tracks, self._radius)[:, 1:]
        return float(max(0.0, np.max(1.0 - q)))

    def _corridor_violation(self, states: np.ndarray, reference: ReferencePath) -> float:
        """Largest exit [m] of steps ``1..N`` from the corridor (memoised for the last plan:
        the plan check and the result both need it)."""
        memo = self._corridor_memo
        if memo is not None and memo[0] is states and memo[1] is reference:
            return memo[2]
        lat = reference.lateral_error(states[1:, :2])
        c = self.config
        value = float(max(0.0, np.max(lat - c.corridor_left), np.max(-c.corridor_right - lat)))
        self._corridor_memo = (states, reference, value)
        return value

    def _last_states_shifted(self) -> np.ndarray | None:
        return None if self._last_states is None else self._last_states[1:]

    def _last_controls_shifted(self) -> np.ndarray | None:
        if self._last_controls is None or len(self._last_controls) < 2:
            return None
        return self._last_controls[1:]


