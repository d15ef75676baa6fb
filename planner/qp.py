"""The RTI / SQP step: a stage-structured QP, its conic solver and the rollout projection.

The QP in the step ``dw`` at ``w`` is laid out the way a Riccati-based interior-point solver
(HPIPM) needs it: stage ``k``'s rows are its dynamics gap ``F(z_k, u_k) - z_{k+1}`` then its
path constraints, linearised at ``z_{k+1}`` with the linearised dynamics substituted (so they
depend on stage ``k``'s variables only); the Gauss-Newton Hessian is block diagonal per stage.
After every QP step the states are replaced by the model's rollout of the (clipped) inputs, so
the checked plan and the next linearisation are dynamically exact. By default each iteration
(QP data, HPIPM, projection) runs in one call of a compiled C driver
(:mod:`planner.hpipm_driver`); CasADi's ``conic`` is the fallback with the same iterates.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from planner.codegen import compile_functions, env_enabled
from planner.config import MPCConfig
from planner.hpipm_driver import HpipmDriver, StageDims, direct_driver
from planner.hpipm_driver import env_enabled as driver_env_enabled
from planner.layout import N_INPUT, N_REF, N_SLOT, NZ, BoundsTemplate, Layout, path_bounds
from planner.problem import StageModel
from planner.vehicle import NU, NX
from prediction.errors import ParameterError

QP_BOUND = 1e4  # "infinite" bounds of the QP step, finite and moderate (HPIPM stalls at 1e9)
#: HPIPM's options: "speed" mode (no iterative refinement) starting at mu0 = 100 took 9 interior
#: point iterations per QP on the benchmark problem against 11 for "balance" (same steps to
#: 1e-5), see docs/planner.md
HPIPM_OPTIONS = {"mode": "speed", "mu0": 100.0, "iter_max": 50}
#: A step whose largest entry is below this has converged.
STEP_TOLERANCE = 1e-4


@dataclass(frozen=True)
class SolverRun:
    """What one solver run returned.

    Attributes
    ----------
    w : ndarray
        Decision variables (the start ``w0`` when nothing better was found).
    ok : bool
        The solver reported success.
    status : str
    iterations : int
        SQP iterations (QP solves) or interior-point iterations.
    """

    w: np.ndarray
    ok: bool
    status: str
    iterations: int


def _stage_functions(config: MPCConfig, layout: Layout, model: StageModel) -> tuple[ca.Function, ca.Function]:
    """Per-stage QP data, ``(z, u, z_next, pref, pref_next, pobs, pglob) -> (c, J, H,
    grad)``: the stage's rows (dynamics gap ``F(z, u) - z_next``, then the path constraints of
    step ``k + 1``) and their Jacobian in ``(z, u)`` only; the Gauss-Newton Hessian block
    (with a 1e-4 regulariser) and the cost gradient; and the terminal ``(z_N, pref_N) -> (H_N,
    grad_N)``. The path constraints are linearised at ``z_next`` with the linearised dynamics
    substituted for ``dz_next``: the QP of constraining ``z_next`` directly."""
    z = ca.SX.sym("z", NZ)
    u = ca.SX.sym("u", N_INPUT)
    zn = ca.SX.sym("zn", NZ)
    pr, prn = ca.SX.sym("pr", N_REF), ca.SX.sym("prn", N_REF)
    po, pg = ca.SX.sym("po", N_SLOT * config.n_slots), ca.SX.sym("pg", 3)
    xu = ca.vertcat(z, u)
    nxt = model.f_next(z, u)
    gap = nxt - zn
    Jf = ca.jacobian(nxt, xu)
    h = model.path_g(zn[:NX], z, u, prn, po, pg)
    h_zn = ca.jacobian(h, zn)
    rows = ca.vertcat(gap, h + ca.mtimes(h_zn, gap))
    J = ca.vertcat(Jf, ca.jacobian(h, xu) + ca.mtimes(h_zn, Jf))
    r = model.r_stage(z, u, pr)
    Jr = ca.jacobian(r, xu)
    penalty = ca.vertcat(ca.DM.zeros(NZ + NU), config.slack_penalty * ca.DM.ones(N_INPUT - NU))
    stage = ca.Function(
        "qp_stage",
        [z, u, zn, pr, prn, po, pg],
        [rows, J, ca.mtimes(Jr.T, Jr) + 1e-4 * ca.SX.eye(layout.stride), ca.mtimes(Jr.T, r) + penalty],
    )
    rt = model.r_term(z, pr)
    Jt = ca.jacobian(rt, z)
    term = ca.Function("qp_term", [z, pr], [ca.mtimes(Jt.T, Jt) + 1e-4 * ca.SX.eye(NZ), ca.mtimes(Jt.T, rt)])
    return stage, term


def _bounds_expression(
    layout: Layout, template: BoundsTemplate, z0: ca.MX, vmax: ca.MX
) -> tuple[ca.MX, ca.MX]:
    """The variable bounds of :meth:`BoundsTemplate.bounds` as expressions of the initial
    state and the speed bounds of steps ``1..N`` (what varies between calls)."""
    lbx, ubx = template.lower.copy(), template.upper.copy()
    z_pos, v_pos = layout.z_idx[0], layout.speed_idx
    lbx[z_pos] = ubx[z_pos] = ubx[v_pos] = 0.0
    n, N = layout.n_w, layout.horizon
    pick_z = ca.DM(ca.Sparsity.triplet(n, NZ, z_pos.tolist(), list(range(NZ))), 1.0)
    pick_v = ca.DM(ca.Sparsity.triplet(n, N, v_pos.tolist(), list(range(N))), 1.0)
    at_z0 = ca.mtimes(pick_z, z0)
    return ca.DM(lbx) + at_z0, ca.DM(ubx) + at_z0 + ca.mtimes(pick_v, vmax)


def _gap_identity(layout: Layout) -> ca.DM:
    """The ``-I`` of ``z_{k+1}`` in the gap rows of stage ``k`` (a constant with its own
    sparsity)."""
    N, s, n_rows = layout.horizon, layout.stride, NZ + layout.n_path
    ri = np.concatenate([k * n_rows + np.arange(NZ) for k in range(N)])
    ci = np.concatenate([(k + 1) * s + np.arange(NZ) for k in range(N)])
    return ca.DM(ca.Sparsity.triplet(N * n_rows, layout.n_w, ri.tolist(), ci.tolist()), -1.0)


def qp_data_function(
    config: MPCConfig,
    layout: Layout,
    model: StageModel,
    template: BoundsTemplate,
    lbg: np.ndarray,
    ubg: np.ndarray,
) -> ca.Function:
    """``(w, p, vmax) -> (H, grad, A, lba, uba, lbx, ubx)``: the QP in the step ``dw`` at
    ``w`` (the conic solver's inputs; ``vmax`` the speed bounds of steps ``1..N``), in HPIPM's
    stage layout. Built from one stage function mapped over the horizon (small generated
    code); bounds clipped to +-``QP_BOUND``."""
    N, s, n_rows = layout.horizon, layout.stride, NZ + layout.n_path
    stage, term = _stage_functions(config, layout, model)
    W, P = ca.MX.sym("w", layout.n_w), ca.MX.sym("p", layout.n_params)
    body = ca.reshape(W[: N * s], s, N)
    zN = W[N * s :]
    refs = ca.reshape(P[layout.off_ref : layout.off_obs], N_REF, N + 1)
    obs = ca.reshape(P[layout.off_obs : layout.n_params - 3], N_SLOT * config.n_slots, N)
    stages = stage.map("qp_stages", "serial", N, [6], [])
    rows, J, Hs, grads = stages(
        body[:NZ, :],
        body[NZ:, :],
        ca.horzcat(body[:NZ, 1:], zN),
        refs[:, :N],
        refs[:, 1:],
        obs,
        P[layout.n_params - 3 :],
    )
    HN, gN = term(zN, refs[:, N])
    H = ca.diagcat(*ca.horzsplit(Hs, s), HN)
    A = ca.horzcat(ca.diagcat(*ca.horzsplit(J, s)), ca.MX(N * n_rows, NZ))
    eye = _gap_identity(layout)
    grad = ca.densify(ca.vertcat(ca.vec(grads), gN))
    vmax = ca.MX.sym("vmax", N)
    lbx, ubx = _bounds_expression(layout, template, P[:NZ], vmax)
    g = ca.vec(rows)
    # bounds of the step, finite and moderate (HPIPM stalls with 1e9 for infinity)
    bounds = [
        ca.fmax(ca.DM(lbg) - g, -QP_BOUND),
        ca.fmin(ca.DM(ubg) - g, QP_BOUND),
        ca.fmax(lbx - W, -QP_BOUND),
        ca.fmin(ubx - W, QP_BOUND),
    ]
    return ca.Function(
        "qp_data",
        [W, P, vmax],
        [H, grad, A + eye, *bounds],
        ["w", "p", "vmax"],
        ["h", "g", "a", "lba", "uba", "lbx", "ubx"],
    )


def project_function(layout: Layout, rollout: ca.Function, u_lo: np.ndarray, u_hi: np.ndarray) -> ca.Function:
    """``(w, dw, p) -> (w_new, max |dw|, |dw|^2)``: the inputs of ``w + dw`` clipped to their
    bounds, the states replaced by the model's rollout of them from the initial state ``z0 =
    p[:6]`` (the previous-input states by the inputs), the slacks kept."""
    N, s = layout.horizon, layout.stride
    W, dW = ca.MX.sym("w", layout.n_w), ca.MX.sym("dw", layout.n_w)
    P = ca.MX.sym("p", layout.n_params)
    z0 = P[:NZ]
    body = ca.reshape(W[: N * s] + dW[: N * s], s, N)
    lo = ca.repmat(ca.DM(u_lo), 1, N)
    hi = ca.repmat(ca.DM(u_hi), 1, N)
    controls = ca.fmin(ca.fmax(body[NZ : NZ + NU, :], lo), hi)
    states = ca.vertcat(rollout(z0[:NX], controls), controls)  # z_1 .. z_N
    new = ca.vertcat(ca.horzcat(z0, states[:, : N - 1]), controls, body[NZ + NU :, :])
    return ca.Function(
        "rti_project", [W, dW, P], [ca.vertcat(ca.vec(new), states[:, N - 1]), ca.norm_inf(dW), ca.sumsqr(dW)]
    )


def conic_options(config: MPCConfig, layout: Layout) -> dict:
    """The options of CasADi's conic plugin ``MPCConfig.qp_solver``: the planner's defaults
    merged with ``MPCConfig.qp_options``."""
    c, N = config, layout.horizon
    opts: dict = {"error_on_fail": True}  # a failed QP raises: no stats() per call
    if c.qp_solver == "hpipm":
        opts.update(
            {
                "N": N,
                "nx": [NZ] * (N + 1),
                "nu": [N_INPUT] * N + [0],
                "ng": [layout.n_path] * N + [0],
                "inf": QP_BOUND,
                "hpipm": dict(HPIPM_OPTIONS),
            }
        )
    elif c.qp_solver == "osqp":  # tighter than its defaults (1e-3): RTI steps need ~1e-5
        opts["osqp"] = {
            "verbose": c.verbose,
            "eps_abs": 1e-5,
            "eps_rel": 1e-5,
            "max_iter": 20000,
            "polish": True,
        }
    elif c.qp_solver == "qpoases":
        opts.update({"printLevel": "high" if c.verbose else "none", "sparse": True})
    for key, value in (c.qp_options or {}).items():
        if isinstance(value, dict) and isinstance(opts.get(key), dict):
            opts[key] = {**opts[key], **value}
        else:
            opts[key] = value
    return opts


def conic(config: MPCConfig, layout: Layout, h: ca.Sparsity, a: ca.Sparsity) -> ca.Function:
    """The CasADi conic solver of ``MPCConfig.qp_solver`` for this problem.

    Raises
    ------
    ParameterError
        When the plugin cannot be loaded with these options.
    """
    opts = conic_options(config, layout)
    try:
        return ca.conic("qp", config.qp_solver, {"h": h, "a": a}, opts)
    except RuntimeError as exc:
        detail = [line for line in str(exc).splitlines() if line.strip()][-1]
        raise ParameterError(
            f"MPCConfig.qp_solver {config.qp_solver!r} cannot be loaded by this CasADi build "
            f"with options {opts} (try 'hpipm' or 'piqp'): {detail}"
        ) from None


class QPIterations:
    """The ``"rti"`` / ``"sqp"`` solver: Gauss-Newton SQP steps on the stage-structured QP.

    Parameters
    ----------
    config : MPCConfig
    layout : Layout
    model : StageModel
    rollout : casadi.Function
        ``(x0, controls (2, N)) -> states (4, N)``, the model's ``mapaccum``.
    template : BoundsTemplate
    u_lo, u_hi : ndarray, shape (2,)
        Input bounds ``[a, delta]``.

    Attributes
    ----------
    data_fn, project_fn, rollout_fn : casadi.Function
        QP data, rollout projection and rollout (compiled when enabled, see
        :mod:`planner.codegen`).
    qp : casadi.Function
        The conic solver (also built when the driver is used: the fallback and reference).
    driver : HpipmDriver or None
        The direct HPIPM driver (:mod:`planner.hpipm_driver`) that runs each iteration when
        ``qp_solver="hpipm"``, the functions are compiled and ``MPCConfig.direct_qp`` (or
        ``$PEDMPC_DIRECT_QP``) allows it; None: CasADi's conic path.
    lbg, ubg : ndarray
        Bounds of the constraint rows (dynamics gaps, path constraints), stage by stage.
    backend : str
        How the functions are evaluated (``"compiled ..."``, ``"cached ..."``, ``"casadi vm:
        ..."``), then how the QP is solved when the driver was considered (``"; QP by hpipm
        driver: cached <path>"``, ``"; QP by casadi conic: <why not the driver>"``).
    """

    def __init__(
        self,
        config: MPCConfig,
        layout: Layout,
        model: StageModel,
        rollout: ca.Function,
        template: BoundsTemplate,
        u_lo: np.ndarray,
        u_hi: np.ndarray,
    ) -> None:
        self.config = config
        lo, hi = path_bounds(layout.n_path, config.vehicle.steer_rate_max, config.dt)
        self.lbg = np.tile([0.0] * NZ + lo, layout.horizon)
        self.ubg = np.tile([0.0] * NZ + hi, layout.horizon)
        fns = [
            qp_data_function(config, layout, model, template, self.lbg, self.ubg),
            project_function(layout, rollout, u_lo, u_hi),
            rollout,
        ]
        # the QP solver first: a plugin that cannot be loaded fails before any compiling
        self.qp = conic(config, layout, fns[0].sparsity_out(0), fns[0].sparsity_out(2))
        self.pad = [ca.DM()] * (self.qp.n_in() - fns[0].n_out())  # default inputs
        self.backend = "casadi vm: code generation disabled"
        self.driver: HpipmDriver | None = None
        if env_enabled() if config.codegen is None else config.codegen:
            built = compile_functions("pedmpc_qp", fns)
            self.backend = built.note
            if not built.compiled and config.codegen:
                warnings.warn(f"MPCConfig(codegen=True): {built.note}", RuntimeWarning, stacklevel=4)
            if built.compiled:
                self._build_driver(layout, fns)
            fns = [built.functions[f.name()] for f in fns]
        self.data_fn, self.project_fn, self.rollout_fn = fns
        self.max_steps = config.rti_max_iter if config.solver == "rti" else config.max_iter

    def _build_driver(self, layout: Layout, fns: list[ca.Function]) -> None:
        """The direct HPIPM driver (:mod:`planner.hpipm_driver`) when ``MPCConfig.direct_qp``
        (or ``$PEDMPC_DIRECT_QP``) asks for it; the reason in :attr:`backend` otherwise."""
        c = self.config
        wanted = driver_env_enabled() if c.direct_qp is None else c.direct_qp
        if not wanted or c.qp_solver != "hpipm":
            return
        N = layout.horizon
        dims = StageDims([NZ] * (N + 1), [N_INPUT] * N + [0], [layout.n_path] * N + [0])
        self.driver, note = direct_driver(dims, fns[0], fns[1], conic_options(c, layout))
        if self.driver is None:
            self.backend += f"; QP by casadi conic: {note}"
            if c.direct_qp:
                warnings.warn(f"MPCConfig(direct_qp=True): {note}", RuntimeWarning, stacklevel=5)
        else:
            self.backend += f"; QP by hpipm driver: {note}"

    def run(
        self, w0: np.ndarray, p: np.ndarray, vmax: np.ndarray, acceptable: Callable[[np.ndarray], bool]
    ) -> SolverRun:
        """SQP steps from ``w0`` with parameters ``p`` and speed bounds ``vmax`` [m/s]; RTI
        stops at the first ``acceptable`` iterate, both at a step below
        :data:`STEP_TOLERANCE`."""
        if self.driver is not None:
            return self._run_driver(self.driver, w0, p, vmax, acceptable)
        rti = self.config.solver == "rti"
        w = w0  # never modified in place
        # DM once per run: numpy -> DM conversion costs ~0.1 us per entry (less from a list)
        w_dm, p_dm, v_dm = ca.DM(w0.tolist()), ca.DM(p.tolist()), ca.DM(vmax.tolist())
        for it in range(1, self.max_steps + 1):
            try:
                dw = self.qp.call(self.data_fn.call([w_dm, p_dm, v_dm]) + self.pad)[0]
            except RuntimeError as exc:  # error_on_fail: the QP solver did not succeed
                return SolverRun(w, False, f"QP failed ({self.config.qp_solver}: {self._status(exc)})", it)
            w_dm, step, sq = self.project_fn.call([w_dm, dw, p_dm])
            if not math.isfinite(float(sq)):
                return SolverRun(w, False, f"QP failed ({self.config.qp_solver}: non-finite step)", it)
            w = np.array(w_dm.nonzeros())
            if float(step) < STEP_TOLERANCE:
                return SolverRun(w, True, "converged", it)
            if rti and acceptable(w):
                return SolverRun(w, True, "rti step", it)
        return SolverRun(w, True, "rti step" if rti else "max_iter (QP steps not converged)", self.max_steps)

    def _run_driver(
        self,
        driver: HpipmDriver,
        w0: np.ndarray,
        p: np.ndarray,
        vmax: np.ndarray,
        acceptable: Callable[[np.ndarray], bool],
    ) -> SolverRun:
        """:meth:`run` with every iteration in one call of the direct driver (the same
        iterates and statuses as the conic path)."""
        rti = self.config.solver == "rti"
        w = w0  # never modified in place
        driver.set_parameters(p, vmax)
        for it in range(1, self.max_steps + 1):
            w_new, step, sq, status, _ = driver.iterate(w)
            if status != 0:
                return SolverRun(w, False, f"QP failed (hpipm: {status})", it)
            if not math.isfinite(sq):
                return SolverRun(w, False, "QP failed (hpipm: non-finite step)", it)
            w = w_new
            if step < STEP_TOLERANCE:
                return SolverRun(w, True, "converged", it)
            if rti and acceptable(w):
                return SolverRun(w, True, "rti step", it)
        return SolverRun(w, True, "rti step" if rti else "max_iter (QP steps not converged)", self.max_steps)

    def _status(self, exc: RuntimeError) -> str:
        """The failed QP solver's return status (or the error's first line)."""
        try:
            return str(self.qp.stats().get("return_status", "unknown"))
        except RuntimeError:
            return str(exc).splitlines()[0]
