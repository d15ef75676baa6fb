"""Chance-constrained MPC for the ego car: CasADi problem built once, solved every step.

The problem (:mod:`planner.problem`, variables and parameters laid out by
:mod:`planner.layout`) keeps the ego discs out of the predicted ellipses of every obstacle
slot, on its road corridor and able to stop before ``s_stop``, tracking a reference path.
Solvers: ``"rti"`` (real-time iteration: one Gauss-Newton SQP iteration per call on a
stage-structured QP solved by HPIPM, a few more while the plan still violates an ellipse,
:mod:`planner.qp`), ``"sqp"`` (iterated to convergence), ``"fatrop"`` and ``"ipopt"``
(CasADi ``nlpsol``, :mod:`planner.nlp`). Every plan is checked (:mod:`planner.checks`)
before it is used; :class:`~planner.policy.RetryPolicy` says what happens to a plan that
fails, and the braking fallback (:mod:`planner.fallback`) takes every step without one.
"""

from __future__ import annotations

import bisect
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from planner import _kernels
from planner.attempt import Attempt
from planner.checks import PlanCheck, PlanChecker, Situation
from planner.config import MPCConfig
from planner.constraints import ObstacleTracks, as_obstacle_tracks, mahalanobis_radius
from planner.fallback import braking_plan
from planner.guess import WarmStart, cold_guess
from planner.inputs import check_call, input_fault, obstacle_fault
from planner.layout import N_REF, NZ, BoundsTemplate, Layout
from planner.nlp import NLPSolver
from planner.policy import Decision, RetryPolicy
from planner.problem import stage_model
from planner.qp import QPIterations, SolverRun
from planner.reference import ReferencePath
from planner.vehicle import NU, NX, casadi_step
from prediction.errors import InputError, ParameterError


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


class _LastCheck:
    """The check of the last iterate of a solver run (the RTI loop checks an iterate, and
    the run's result is that same iterate)."""

    def __init__(self, check: Callable[[np.ndarray], PlanCheck]) -> None:
        self._check = check
        self._w: np.ndarray | None = None
        self._plan: PlanCheck | None = None

    def __call__(self, w: np.ndarray) -> PlanCheck:
        if self._w is not w or self._plan is None:
            self._w, self._plan = w, self._check(w)
        return self._plan


class MPCPlanner:
    """Receding-horizon planner; build once, call :meth:`solve` every step.

    Parameters
    ----------
    config : MPCConfig

    Attributes
    ----------
    config : MPCConfig
    layout : Layout
        Positions of the variables and parameters.
    solver : QPIterations or NLPSolver
        The solver of ``config.solver``.
    backend : str
        How the solver's functions are evaluated (``"compiled ..."``, ``"cached ..."``,
        ``"casadi vm: ..."``, ``"casadi nlpsol"``), for RTI/SQP with HPIPM followed by how the
        QP is solved (``"; QP by hpipm driver: ..."`` or ``"; QP by casadi conic: <reason>"``).
    """

    def __init__(self, config: MPCConfig | None = None) -> None:
        self.config = c = config or MPCConfig()
        vp = c.vehicle
        self.layout = Layout(c.horizon, c.n_slots, c.n_discs)
        self._offsets = vp.disc_offsets(c.n_discs)
        self._radius = vp.disc_radius(c.n_discs)
        self._confidences = c.step_levels()
        self._scale = mahalanobis_radius(self._confidences, c.chance_form)
        self._u_lo = np.array([-vp.brake_max, -vp.steer_max])
        self._u_hi = np.array([vp.accel_max, vp.steer_max])
        self._qp_based = c.solver in ("rti", "sqp")
        self._bounds = BoundsTemplate(self.layout, vp, c.dt, fix_initial=self._qp_based)
        self.solver = self._build_solver()
        self.backend = self.solver.backend
        self._checker = PlanChecker(c, self._offsets, self._radius)
        self._policy = RetryPolicy(c.violation_tolerance, cold_restarts=c.solver == "rti")
        self._rescue = (
            MPCPlanner(replace(c, solver=c.rescue_solver, rescue_solver=None))
            if c.rescue_solver is not None and self._qp_based
            else None
        )
        self._params = np.zeros(self.layout.n_params)  # filled per solver run
        self._warm = WarmStart(self.layout, c.dt)
        self.reset()

    def _build_solver(self) -> QPIterations | NLPSolver:
        """The stage model, then the NLP solver or the RTI/SQP QP."""
        c = self.config
        model = stage_model(c, self._offsets)
        rollout = casadi_step(c.dt, c.vehicle).mapaccum("rollout", c.horizon)
        if self._qp_based:
            return QPIterations(c, self.layout, model, rollout, self._bounds, self._u_lo, self._u_hi)
        return NLPSolver(c, self.layout, model, rollout)

    @property
    def disc_offsets(self) -> np.ndarray:
        """Longitudinal offsets [m] of the ego discs from the body centre."""
        return self._offsets.copy()

    @property
    def disc_radius(self) -> float:
        """Radius [m] of each ego disc."""
        return self._radius

    @property
    def confidences(self) -> np.ndarray:
        """Chance-constraint level of each step ``0..N`` (``MPCConfig.step_levels``)."""
        return self._confidences.copy()

    def reset(self) -> None:
        """Forget the warm start and the last feasible plan."""
        self._warm.reset()
        self._last_states: np.ndarray | None = None
        self._last_controls: np.ndarray | None = None
        self._last_u: np.ndarray = np.zeros(NU)
        self._s_hint: float | None = None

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
        obstacles : None, Prediction, list of Prediction / PredictionArrays, or ObstacleArrays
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
        x0, u_prev, levels = check_call(
            self.config, x0, reference, u_prev, stop_s, confidence, horizon_risk, speed_limit
        )
        u_last = self._last_u if u_prev is None else u_prev
        confidences = self._confidences if levels is None else levels
        fault = input_fault(x0, u_last, obstacles, stop_s, time_offset, speed_limit, obstacle_radii)
        tracks = (
            None
            if fault is not None
            else self._obstacle_tracks(obstacles, confidences, time_offset, obstacle_radii)
        )
        if isinstance(tracks, str):
            fault = tracks
        if fault is not None or not isinstance(tracks, ObstacleTracks):
            return self._input_fallback(x0, u_last, str(fault), confidences, t_start)
        z0 = np.concatenate([x0, u_last])
        t_solver = time.perf_counter()
        at = self._situation(z0, tracks, reference, stop_s, speed_limit)
        decision = self._decide(
            at,
            obstacles,
            {
                "stop_s": stop_s,
                "time_offset": time_offset,
                "confidence": confidence,
                "horizon_risk": horizon_risk,
                "speed_limit": speed_limit,
                "obstacle_radii": obstacle_radii,
            },
        )
        solver_time = time.perf_counter() - t_solver
        return self._result(decision, at, confidences, t_start, solver_time)

    def obstacle_tracks(
        self,
        obstacles: object,
        *,
        time_offset: float = 0.0,
        obstacle_radii: Sequence[float] | np.ndarray | None = None,
    ) -> ObstacleTracks:
        """The obstacles of :meth:`solve` on the MPC grid at the config's levels."""
        return as_obstacle_tracks(
            obstacles,
            dt=self.config.dt,
            n_steps=self.config.horizon,
            confidences=self._confidences,
            time_offset=time_offset,
            radii=obstacle_radii,
            chance_form=self.config.chance_form,
            scale=self._scale,
            inflate=self._radius,
        )

    def max_violation(self, states: np.ndarray, tracks: ObstacleTracks) -> float:
        """Largest ``1 - (p - c)^T E (p - c)`` of ``states`` ``(N+1, 4)`` over all tracks,
        discs and steps ``1..N`` (see :attr:`PlanResult.max_violation`)."""
        return self._checker.violation(states, tracks)

    # ------------------------------------------------------------------ solve steps
    def _obstacle_tracks(
        self,
        obstacles: object,
        confidences: np.ndarray,
        time_offset: float,
        radii: Sequence[float] | np.ndarray | None,
    ) -> ObstacleTracks | str:
        """The obstacles resampled onto the grid, or the first non-finite value among them
        (for the fallback's status) when the resampling rejects them for that.

        Raises
        ------
        InputError, ParameterError
            For obstacles that are wrong without holding a non-finite value (shapes, types).
        """
        c = self.config
        scale = self._scale if confidences is self._confidences else None
        try:
            return as_obstacle_tracks(
                obstacles,
                dt=c.dt,
                n_steps=c.horizon,
                confidences=confidences,
                time_offset=time_offset,
                radii=radii,
                chance_form=c.chance_form,
                scale=scale,
                inflate=self._radius,
            )
        except (InputError, ParameterError):
            fault = obstacle_fault(obstacles)
            if fault is None:
                raise
            return fault

    def _situation(
        self,
        z0: np.ndarray,
        tracks: ObstacleTracks,
        reference: ReferencePath,
        stop_s: float | None,
        speed_limit: float | None,
    ) -> Situation:
        """The call's data shared by its solver runs: bounds, the current arc length."""
        vmax = self._bounds.speed_bounds(float(z0[3]), speed_limit)
        lbx, ubx = self._bounds.bounds(z0, vmax)
        s0 = reference.project_point(z0[:2], s_hint=self._s_hint)
        s_stop = reference.length if stop_s is None else float(stop_s)
        return Situation(z0, tracks, reference, s0, s_stop, vmax, lbx, ubx)

    def _decide(self, at: Situation, obstacles: object, kw: dict[str, Any]) -> Decision:
        """The heading check, then the solver runs of :class:`RetryPolicy` (``kw``: the
        remaining :meth:`solve` arguments, for the rescue solver)."""
        c = self.config
        heading = self._heading_error(at)
        if heading > c.max_heading_error:
            return Decision.refused(
                f"infeasible: x0 faces against the reference (heading error {heading:.2f} rad "
                f"> max_heading_error {c.max_heading_error:.2f} rad)"
            )
        warm = self._warm.available
        rescue = None if self._rescue is None else (lambda best: self._rescued(best, at, obstacles, kw))
        return self._policy.decide(
            lambda: self._attempt(self._warm.guess(at.z0, at.reference, at.s0), at),
            lambda: self._attempt(cold_guess(self.layout, c.dt, at.z0, at.reference, at.s0), at),
            warm=warm,
            start_speed=float(at.z0[3]),
            reference_speed=at.reference.speed,
            rescue=rescue,
        )

    def _heading_error(self, at: Situation) -> float:
        """Heading difference [rad] in ``[0, pi]`` of the current state to the path direction
        at its projection."""
        ref = at.reference
        i = min(max(bisect.bisect_right(ref.s, at.s0) - 1, 0), len(ref.headings) - 1)
        psi = float(ref.headings[i])
        return abs((float(at.z0[2]) - psi + math.pi) % (2 * math.pi) - math.pi)

    def _attempt(self, w0: np.ndarray, at: Situation) -> Attempt:
        """Parameters from the guess ``w0``, one solver run, and the check of its plan."""
        guess = self.layout.states(w0)
        n_dropped = self._fill_params(guess, at)
        w0 = np.minimum(np.maximum(w0, at.lbx), at.ubx)
        check = _LastCheck(lambda w: self._check_plan(w, w0, at))
        tol = self.config.violation_tolerance
        try:
            run = self._run(w0, at, lambda w: check(w).within(tol))
        except RuntimeError as exc:  # CasADi numerical errors: never break the control loop
            run = SolverRun(w0, False, f"solver error: {exc}".splitlines()[0], 0)
        return Attempt(run.w, run.ok, run.status, run.iterations, check(run.w), n_dropped)

    def _run(self, w0: np.ndarray, at: Situation, acceptable: Callable[[np.ndarray], bool]) -> SolverRun:
        """One run of the solver from ``w0`` with the filled parameters."""
        if isinstance(self.solver, QPIterations):
            return self.solver.run(w0, self._params, at.vmax, acceptable)
        return self.solver.run(w0, self._params, at.lbx, at.ubx)

    def _fill_params(self, guess: np.ndarray, at: Situation) -> int:
        """Write the solver parameters for the guess states ``(N+1, 4)``: the initial state,
        the reference (the guess projected on the path near the current arc length, monotone,
        headings unwrapped to the guess's), the obstacle slots (nearest to the guess first),
        corridor and stop line; returns the most tracks left out at one step."""
        c, ref, reach, tracks = self.config, at.reference, self._checker.reach, at.tracks
        consts = np.array(
            [
                at.s0 + 0.5 * reach,
                0.5 * reach + 10.0,
                min(ref.speed, c.vehicle.v_max),
                c.corridor_left,
                c.corridor_right,
                at.s_stop,
            ]
        )
        _kernels.fill_params(
            self._params,
            N_REF,
            guess,
            at.z0,
            at.s0,
            ref.geo,
            ref.ends,
            consts,
            tracks.centers,
            tracks.semi_axes,
            tracks.growth(self._radius)[:, 0],
            tracks.shape_params(self._radius),
        )
        return max(0, tracks.n_tracks - c.n_slots)

    def _check_plan(self, w: np.ndarray, w0: np.ndarray, at: Situation) -> PlanCheck:
        """The plan of ``w``: inputs clipped to their bounds, states from the QP step's
        rollout (or the model's rollout of the inputs: NLP solutions, the start ``w0``), then
        checked."""
        lay = self.layout
        from_w = self._qp_based and w is not w0  # the QP step's states are the rollout
        states, controls = np.empty((lay.horizon + 1, NX)), np.empty((lay.horizon, NU))
        _kernels.unpack_plan(w, lay.stride, NZ, self._u_lo, self._u_hi, from_w, states, controls)
        if not from_w:
            states = self._rollout(at.z0[:NX], controls)
        return self._checker.check(states, controls, at)

    def _rollout(self, x0: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """States ``(N+1, 4)`` of the model from ``x0`` under ``controls`` (speeds >= 0)."""
        xs = np.asarray(self.solver.rollout_fn(x0, controls.T)).T
        xs = np.vstack([x0, xs])
        xs[1:, 3] = np.maximum(xs[1:, 3], 0.0)
        return xs

    def _rescued(
        self, best: Attempt, at: Situation, obstacles: object, kw: dict[str, Any]
    ) -> tuple[Attempt, int]:
        """The rescue solver's plan from a cold start (``best`` if it falls back too) and its
        iterations; ``kw`` are the remaining :meth:`solve` arguments."""
        rescue = self._rescue
        if rescue is None:
            return best, 0
        rescue.reset()  # cold start: a fresh guess along the path, not the stuck iterate
        rescue._s_hint = self._s_hint
        r = rescue.solve(at.z0[:NX], obstacles, reference=at.reference, u_prev=at.z0[NX:], **kw)
        if r.used_fallback or rescue._warm.solution is None:
            return best, r.iterations
        w = self.layout.assemble(*rescue.layout.stage_variables(rescue._warm.solution))
        plan = PlanCheck(r.states, r.controls, True, r.max_violation, r.corridor_violation, ())
        return replace(
            best, w=w, ok=True, plan=plan, status=f"rescued by {rescue.config.solver}: {r.status}"
        ), r.iterations

    def _result(
        self, decision: Decision, at: Situation, confidences: np.ndarray, t_start: float, solver_time: float
    ) -> PlanResult:
        """Adopt the accepted plan (the next warm start) or brake; the result."""
        best = decision.attempt
        if best is None or not decision.accepted:
            states, controls = self._fallback(at.z0[:NX], float(at.z0[NX + 1]))
            viol, status = self._checker.violation(states, at.tracks), f"fallback: {decision.reason}"
            corridor = self._checker.corridor(states, at.reference)
        else:
            states, controls = best.plan.states, best.plan.controls
            viol, status, corridor = best.plan.violation, best.status, best.plan.corridor
            self._warm.keep(best.w)
            self._last_states, self._last_controls = states, controls
            self._last_u = controls[0].copy()
        self._s_hint = at.s0
        return PlanResult(
            success=decision.accepted,
            status=status,
            states=states,
            controls=controls,
            solve_time_s=time.perf_counter() - t_start,
            solver_time_s=solver_time,
            iterations=int(decision.iterations),
            max_violation=float(viol),
            used_fallback=not decision.accepted,
            n_obstacles=at.tracks.n_tracks,
            n_dropped=0 if best is None else best.n_dropped,
            corridor_violation=corridor,
            confidences=confidences.copy(),
            solver=self.config.solver,
        )

    def _input_fallback(
        self, x0: np.ndarray, u_last: np.ndarray, fault: str, confidences: np.ndarray, t_start: float
    ) -> PlanResult:
        """The flagged braking fallback for a non-finite input (nothing is solved or checked:
        ``max_violation`` and ``corridor_violation`` are NaN). Non-finite entries of ``x0`` are
        taken from the last plan's prediction of the current state; without one, the speed is
        taken as ``v_max`` (so the fallback brakes as hard as allowed)."""
        last = self._last_states
        guess = last[1] if last is not None else np.array([0.0, 0.0, 0.0, self.config.vehicle.v_max])
        start = np.where(np.isfinite(x0), x0, guess)
        steer = float(u_last[1]) if np.isfinite(u_last[1]) else float(self._last_u[1])
        states, controls = self._fallback(start, steer)
        return PlanResult(
            success=False,
            status=f"fallback: input: {fault}",
            states=states,
            controls=controls,
            solve_time_s=time.perf_counter() - t_start,
            solver_time_s=0.0,
            iterations=0,
            max_violation=math.nan,
            used_fallback=True,
            n_obstacles=0,
            n_dropped=0,
            corridor_violation=math.nan,
            confidences=confidences.copy(),
            solver=self.config.solver,
        )

    def _fallback(self, x0: np.ndarray, steer_prev: float) -> tuple[np.ndarray, np.ndarray]:
        """The braking plan (:func:`planner.fallback.braking_plan` along the last plan) from
        ``x0``; the next call warm-starts from it."""
        c, last_s, last_u = self.config, self._last_states, self._last_controls
        states, controls = braking_plan(
            x0,
            c.horizon,
            c.dt,
            c.vehicle,
            last_states=None if last_s is None else last_s[1:],
            last_controls=None if last_u is None or len(last_u) < 2 else last_u[1:],
            steer_prev=steer_prev,
        )
        self._warm.restart_from(states, controls)
        self._last_states, self._last_controls = states, controls
        self._last_u = controls[0].copy()
        return states, controls
