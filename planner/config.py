"""Frozen, validated parameters of the MPC planner (units in each field's description)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from numbers import Integral, Real
from typing import Literal, get_args

import numpy as np

from planner.constraints import (
    CHANCE_FORMS,
    RISK_SCHEMES,
    ChanceForm,
    RiskScheme,
    check_levels,
    step_confidences,
)
from planner.vehicle import VehicleParams
from prediction.errors import ParameterError
from prediction.validation import check_probability

Solver = Literal["rti", "sqp", "fatrop", "ipopt"]
#: ``MPCConfig.solver`` values.
SOLVERS: tuple[Solver, ...] = get_args(Solver)
RescueSolver = Literal["fatrop", "ipopt"]
#: ``MPCConfig.rescue_solver`` values (besides None).
RESCUE_SOLVERS: tuple[RescueSolver, ...] = get_args(RescueSolver)
QPSolver = Literal["hpipm", "piqp", "osqp", "daqp", "qpoases"]
#: The conic plugins whose options the planner sets (``MPCConfig.qp_solver`` may also name any
#: other plugin of the CasADi build).
QP_SOLVERS: tuple[QPSolver, ...] = get_args(QPSolver)


def check_real(
    name: str, value: object, *, lo: float = 0.0, hi: float = math.inf, allow_lo: bool = False
) -> float:
    """A finite real configuration value (not a bool, not a string) in ``lo < value <= hi``
    (``lo <= value`` with ``allow_lo``).

    Raises
    ------
    ParameterError
        Naming the field, the admissible range and the value got.
    """
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ParameterError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    x = float(value)
    if not (math.isfinite(x) and (x >= lo if allow_lo else x > lo) and x <= hi):
        rng = f"{'[' if allow_lo else '('}{lo:g}, {hi:g}]"
        raise ParameterError(f"{name} must be finite and in {rng}, got {value!r}")
    return x


def check_int(name: str, value: object, lo: int, hi: int) -> int:
    """An integer configuration value (not a bool, not a float) in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, Integral) or not lo <= int(value) <= hi:
        raise ParameterError(f"{name} must be an integer >= {lo} (at most {hi}), got {value!r}")
    return int(value)


@dataclass(frozen=True)
class CostWeights:
    """Weights of the quadratic tracking cost (per step).

    Attributes
    ----------
    lateral : float
        On the squared lateral error to the reference path [1/m^2].
    heading : float
        On the squared heading error [1/rad^2].
    speed : float
        On the squared error of the speed along the path, ``v cos(psi - psi_ref) - v_ref``
        [s^2/m^2].
    accel, steer : float
        On the squared inputs [s^4/m^2], [1/rad^2].
    accel_rate, steer_rate : float
        On the squared input rates ``(u_k - u_{k-1}) / dt`` [s^6/m^2], [s^2/rad^2].
    terminal : float
        Multiplier of the state terms at the last step.
    """

    lateral: float = 1.0
    heading: float = 2.0
    speed: float = 0.5
    accel: float = 0.05
    steer: float = 1.0
    accel_rate: float = 0.02
    steer_rate: float = 2.0
    terminal: float = 2.0

    def __post_init__(self) -> None:
        for name in (
            "lateral",
            "heading",
            "speed",
            "accel",
            "steer",
            "accel_rate",
            "steer_rate",
            "terminal",
        ):
            check_real(f"CostWeights.{name}", getattr(self, name), allow_lo=True)


@dataclass(frozen=True)
class MPCConfig:
    """Parameters of :class:`planner.MPCPlanner`, fixed when the solver is built.

    Attributes
    ----------
    horizon : int
        Number of steps ``N``.
    dt : float
        Step [s].
    n_slots : int
        Obstacle ellipses constrained per step (nearest first; unused slots parked far away).
    n_discs : int
        Discs covering the ego body (2 or 3 recommended).
    solver : {"rti", "sqp", "fatrop", "ipopt"}
        ``"rti"`` (one Gauss-Newton SQP iteration per call on a stage-structured QP: the
        default, fastest), ``"sqp"`` (the same SQP iterated to convergence), ``"fatrop"`` or
        ``"ipopt"``.
    qp_solver : {"hpipm", "piqp", "osqp", "daqp", "qpoases"} or str
        CasADi conic plugin for ``"rti"``/``"sqp"``: ``"hpipm"`` (default: Riccati-based
        interior point on the multiple-shooting stage structure), ``"piqp"``, ``"osqp"``,
        ``"daqp"``, ``"qpoases"`` or any other plugin of the CasADi build (see
        ``docs/planner.md`` for their measured speed).
    qp_options : dict or None
        Options merged into the conic plugin's (e.g. ``{"hpipm": {"mode": "speed"}}``); None:
        the planner's defaults.
    codegen : bool or None
        For ``"rti"``/``"sqp"``: compile the QP data and rollout functions to C (gcc, cached
        on disk, see :mod:`planner.codegen`); False: CasADi's virtual machine; None (default):
        as ``$PEDMPC_CODEGEN`` says (unset: compile). Falls back to the virtual machine, with
        a note in ``MPCPlanner.backend``, when no compiler is available.
    direct_qp : bool or None
        For ``"rti"``/``"sqp"`` with ``qp_solver="hpipm"`` and compiled functions: run each
        iteration (QP data, HPIPM, projection) in one call of a compiled C driver linked
        against the CasADi wheel's HPIPM (:mod:`planner.hpipm_driver`; the same iterates as
        CasADi's conic, without its per-call conversions); False: CasADi's ``conic``; None
        (default): as ``$PEDMPC_DIRECT_QP`` says (unset: the driver). Falls back to the conic,
        with a note in ``MPCPlanner.backend``, when the driver cannot be built or the
        options are not supported (a warning when ``True``).
    max_iter : int
        Iteration cap of the NLP solvers (SQP iterations for ``"sqp"``).
    rti_max_iter : int
        ``"rti"`` does one SQP iteration per call, and up to this many while the plan still
        enters an ellipse by more than ``violation_tolerance``; then as many again from a cold
        guess before the rescue solver or the fallback.
    rescue_solver : {"fatrop", "ipopt"} or None
        For ``"rti"``/``"sqp"``: an NLP solver (``"fatrop"`` or ``"ipopt"``) run from the same
        warm start when the QP-based plan fails or violates an ellipse, before falling back to
        braking (escapes the local minima an RTI iterate can be stuck in; costs a full NLP
        solve in those steps). None: fall back directly.
    confidence : float
        Per-step level of the chance constraints (used when ``horizon_risk`` is None): with the
        default ``chance_form`` the collision probability with each predicted branch at each
        step is at most ``1 - confidence``.
    chance_form : {"halfplane", "ellipse"}
        ``"halfplane"`` (default): ellipses scaled by the normal quantile ``Phi^-1(confidence)``,
        the separating-line bound; ``"ellipse"``: by ``sqrt(chi2_2(confidence))``, the
        ellipse holding ``confidence`` of the mass (about 30 % larger, more conservative).
        See :func:`planner.constraints.mahalanobis_radius`.
    horizon_risk : float or None
        If set, bound on the whole-horizon collision risk per obstacle: per-step levels are
        allocated with Boole's inequality (see :func:`planner.constraints.risk_allocation`).
    risk_scheme : {"uniform", "linear"}
        ``"uniform"`` or ``"linear"`` (risk grows linearly with the step).
    far_confidence : float or None
        If set, the steps after ``near_horizon`` [s] use this lower level (at most
        ``confidence``; not with ``horizon_risk``). Meant for :class:`planner.FailSafePlanner`,
        which accepts such a plan only when braking after its first step keeps the full
        ``confidence`` at every step; a plain :class:`MPCPlanner` with it has no such check.
    near_horizon : float
        Duration [s] at the start of the horizon that keeps ``confidence`` when
        ``far_confidence`` is set.
    slack_penalty : float
        L1 (exact) penalty on each constraint slack; a small quadratic term is added.
    violation_tolerance : float
        Largest accepted entry ``1 - (p - c)^T E (p - c)`` (dimensionless) of the checked
        plan into an obstacle ellipse before the fallback is used.
    corridor_tolerance : float
        Largest accepted exit [m] of the checked plan from the road corridor. The corridor is
        a soft constraint traded against the ellipses, and the RTI plans of valid closed-loop
        runs do leave it while swerving (library scenarios, MPC and fail-safe planners, seeds
        0-9: in about 0.5 % of the solves by more than 0.05 m, at most 6.2 m); the default
        (two 4 m lanes: the centre would be beyond the sidewalks) keeps those runs as they
        were and rejects the plan of a car that is off its road. Lower it for a stricter
        check.
    stop_tolerance : float
        Largest accepted violation [m] of the stop condition ``v^2 / (2 b) <= s_stop - s`` by
        the checked plan (soft, like the corridor; valid stop-line approaches reach 0.3 m).
    bound_tolerance : float
        Largest accepted excess of the checked plan over a hard bound: speed [m/s], steering
        rate [rad/s].
    max_heading_error : float
        Largest heading difference [rad] between the current state and the reference path's
        direction; beyond it (a car facing against its path) the tracking problem is not
        meaningful and the fallback is used.
    corridor_left, corridor_right : float
        Allowed lateral offset of the ego centre to the left / right of the path [m].
    terminal_brake : float
        Deceleration [m/s^2] assumed by the stop-line condition ``v^2 <= 2 b (s_stop - s)``.
    vehicle : VehicleParams
    weights : CostWeights
    verbose : bool
        Print the solver's output.
    """

    horizon: int = 30
    dt: float = 0.1
    n_slots: int = 8
    n_discs: int = 3
    solver: Solver = "rti"
    qp_solver: QPSolver | str = "hpipm"
    qp_options: dict | None = field(default=None, hash=False)
    codegen: bool | None = None
    direct_qp: bool | None = None
    max_iter: int = 100
    rti_max_iter: int = 3
    rescue_solver: RescueSolver | None = None
    confidence: float = 0.99
    chance_form: ChanceForm = "halfplane"
    horizon_risk: float | None = None
    risk_scheme: RiskScheme = "uniform"
    far_confidence: float | None = None
    near_horizon: float = 1.5
    slack_penalty: float = 1000.0
    violation_tolerance: float = 0.05
    corridor_tolerance: float = 8.0
    stop_tolerance: float = 0.5
    bound_tolerance: float = 1e-3
    max_heading_error: float = math.pi / 2
    corridor_left: float = 5.0
    corridor_right: float = 1.0
    terminal_brake: float = 4.0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    weights: CostWeights = field(default_factory=CostWeights)
    verbose: bool = False

    @property
    def near_steps(self) -> int:
        """Steps ``1..near_steps`` keep ``confidence`` when ``far_confidence`` is set."""
        return int(round(self.near_horizon / self.dt))

    def step_levels(self) -> np.ndarray:
        """Chance-constraint level of each step ``0..N`` (shape ``(N+1,)``), see
        :func:`planner.constraints.step_confidences`."""
        return step_confidences(
            self.horizon,
            confidence=self.confidence,
            horizon_risk=self.horizon_risk,
            scheme=self.risk_scheme,
            far_confidence=self.far_confidence,
            near_steps=self.near_steps,
        )

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("horizon", 2, 1000),
            ("n_slots", 1, 256),
            ("n_discs", 1, 16),
            ("max_iter", 1, 100_000),
            ("rti_max_iter", 1, 1000),
        ):
            check_int(f"MPCConfig.{name}", getattr(self, name), lo, hi)
        check_real("MPCConfig.dt", self.dt, hi=10.0)
        self._check_choices()
        self._check_levels()
        for name, upper in (
            ("slack_penalty", 1e9),
            ("violation_tolerance", 1.0),
            ("corridor_tolerance", 1e3),
            ("stop_tolerance", 1e3),
            ("bound_tolerance", 1.0),
            ("max_heading_error", math.pi),
        ):
            check_real(f"MPCConfig.{name}", getattr(self, name), hi=upper)
        for name in ("corridor_left", "corridor_right"):
            check_real(f"MPCConfig.{name}", getattr(self, name), hi=1e3, allow_lo=True)
        if not isinstance(self.vehicle, VehicleParams):
            raise ParameterError(f"MPCConfig.vehicle must be VehicleParams, got {self.vehicle!r}")
        if not isinstance(self.weights, CostWeights):
            raise ParameterError(f"MPCConfig.weights must be CostWeights, got {self.weights!r}")
        check_real("MPCConfig.terminal_brake", self.terminal_brake, hi=1e3)
        if self.terminal_brake > self.vehicle.brake_max:
            raise ParameterError(
                f"MPCConfig.terminal_brake ({self.terminal_brake} m/s^2) must not exceed "
                f"vehicle.brake_max ({self.vehicle.brake_max} m/s^2)"
            )

    def _check_choices(self) -> None:
        """The string and flag fields."""
        if self.solver not in SOLVERS:
            raise ParameterError(f"MPCConfig.solver must be one of {SOLVERS}, got {self.solver!r}")
        if not isinstance(self.qp_solver, str) or not self.qp_solver:
            raise ParameterError(
                f"MPCConfig.qp_solver must be a CasADi conic plugin name, got {self.qp_solver!r}"
            )
        if self.rescue_solver is not None and self.rescue_solver not in RESCUE_SOLVERS:
            raise ParameterError(
                f"MPCConfig.rescue_solver must be None, 'fatrop' or 'ipopt', got {self.rescue_solver!r}"
            )
        if self.risk_scheme not in RISK_SCHEMES:
            raise ParameterError(
                f"MPCConfig.risk_scheme must be one of {RISK_SCHEMES}, got {self.risk_scheme!r}"
            )
        if self.chance_form not in CHANCE_FORMS:
            raise ParameterError(
                f"MPCConfig.chance_form must be one of {CHANCE_FORMS}, got {self.chance_form!r}"
            )
        if not isinstance(self.verbose, bool):
            raise ParameterError(f"MPCConfig.verbose must be True or False, got {self.verbose!r}")
        if self.codegen is not None and not isinstance(self.codegen, bool):
            raise ParameterError(f"MPCConfig.codegen must be True, False or None, got {self.codegen!r}")
        if self.direct_qp is not None and not isinstance(self.direct_qp, bool):
            raise ParameterError(f"MPCConfig.direct_qp must be True, False or None, got {self.direct_qp!r}")
        if self.qp_options is not None and not (
            isinstance(self.qp_options, dict) and all(isinstance(k, str) for k in self.qp_options)
        ):
            raise ParameterError(
                f"MPCConfig.qp_options must be None or a dict with str keys, got {self.qp_options!r}"
            )

    def _check_levels(self) -> None:
        """The chance-constraint levels, checked against the chance form."""
        for name in ("confidence", "horizon_risk", "far_confidence"):
            value = getattr(self, name)
            if value is not None or name == "confidence":
                check_real(f"MPCConfig.{name}", value, hi=1.0)
                check_probability(f"MPCConfig.{name}", value)
        check_real("MPCConfig.near_horizon", self.near_horizon, hi=1e3, allow_lo=True)
        if self.far_confidence is not None:
            if self.horizon_risk is not None:
                raise ParameterError("MPCConfig.far_confidence cannot be combined with horizon_risk")
            if self.far_confidence > self.confidence:
                raise ParameterError(
                    f"MPCConfig.far_confidence ({self.far_confidence}) must not exceed "
                    f"confidence ({self.confidence})"
                )
        # fail at construction, not at the first solve, on a level the form cannot use
        check_levels(
            self.step_levels(),
            self.chance_form,
            "MPCConfig.confidence / far_confidence / horizon_risk with chance_form " + repr(self.chance_form),
        )
