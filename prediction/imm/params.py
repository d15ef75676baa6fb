"""Parameters of the multi-mode (IMM-weighted) pedestrian predictor.

One frozen dataclass, validated on construction, with a plain-dictionary form for the shipped
parameter sets (``prediction/imm/imm_params.json``). Units are in each attribute's description.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from prediction.errors import ParameterError
from prediction.model import ModelParams
from prediction.validation import check_positive, check_probability

DEFAULT_FREE_INITIAL_COV = np.diag([0.055**2, 0.055**2, 0.11**2, math.radians(5.5) ** 2])
"""Initial covariance of the free-walking mode ``[x, y, v, theta]`` [m^2, m^2, (m/s)^2, rad^2]."""


def _default_graph_params() -> ModelParams:
    """Graph-mode LQR defaults: the DUT-identified shaping and noise of the paper's model
    (``q/r = 3e-4``, ``d = 0.5 m``), the reference speed set per pedestrian."""
    W = np.diag([0.00932, 0.00932, 0.0520, 0.00907])
    return ModelParams(q=3e-4, r=1.0, W=W, switch_distance=0.5)


@dataclass(frozen=True, eq=False)
class IMMParams:
    """Parameters of :class:`~prediction.imm.IMMPredictor`.

    Modes
    -----
    ``graph`` follows the walk graph (the paper's LQR, heading-consistent start, reference speed
    per pedestrian); ``free`` walks on at the observed velocity (constant velocity);
    ``stand`` stays put and may *start* walking along a strip after a random delay.

    Attributes
    ----------
    ts : float
        Sampling time of predictions and histories [s].
    graph : ModelParams
        LQR of the graph mode (``q``, ``r``, ``W``, switch distance ``d``). Its ``v_ref`` is
        ignored: the reference speed is set per pedestrian (``speed_shrinkage``).
    prior_stand, prior_free : float
        Prior probabilities of the standing and free-walking modes (graph: the rest).
    switch_prob : float
        Probability per step that a pedestrian changes mode (the IMM's Markov chain).
    edge_mixing : float
        Share of the graph mode's edge distribution moved, per step, to the strips the
        pedestrian is on now (lets a walker enter a new strip).
    walking_speed_spread : float
        Standard deviation of walking speeds about ``map_speed`` in the mode evidence [m/s].
    stand_velocity_noise : float
        Standard deviation of a standing pedestrian's velocity [m/s].
    position_noise : float
        Standard deviation of the position measurements [m].
    heading_concentration : float
        Von Mises concentration of a graph walker's heading about its strip's heading
        (4 is about 30 deg) [-].
    strip_gate : float
        Length scale of the graph mode's penalty for being outside a strip [m].
    evidence_weight : float
        Exponent on every likelihood of the history (velocities from overlapping windows are
        correlated; 0.25 for a 0.4 s window at 0.1 s) [-].
    velocity_window : float
        Backward-difference window of the velocities in the history [s].
    moving_speed : float
        Speed below which a pedestrian counts as standing: no heading evidence, reference
        speed from the map [m/s].
    snap_limit : float
        Largest distance from a strip at which the graph mode may start on it [m]; farther
        pedestrians get the free and standing modes only.
    min_root_weight : float
        Strips of the graph mode with less than this share of the best strip's weight are not
        followed [-].
    max_roots : int
        Most strips the graph mode starts on.
    lateral_keep : float
        Share of the pedestrian's lateral offset from its strip's centre line that the graph
        mode keeps (the whole branch is shifted parallel to the strip): 0 is the paper's model
        (pulled to the centre line), 1 keeps the offset (people walk anywhere across a wide
        strip) [-].
    extend_dead_ends : float
        The graph mode extends strips that end at a node with no onward strip by this length
        [m] (a map's boundary is not where people stop); 0 is the paper's model (the reference
        stops at the end node).
    map_speed : float
        Reference walking speed of the map [m/s] (start-ups; the shrinkage target).
    speed_shrinkage : float
        Weight of the pedestrian's own observed speed in its reference speed,
        ``v_ref = map_speed + speed_shrinkage * (v_obs - map_speed)`` [-].
    speed_bounds : tuple of float
        Range of the per-pedestrian reference speed [m/s].
    speed_quantum : float
        Reference speeds are rounded to this step (LQR tables are cached per speed) [m/s].
    free_accel_noise : float
        White-noise acceleration intensity of the free mode [m^2/s^3].
    noise_speed_exponent : float
        The graph mode's ``W`` and the free mode's acceleration noise grow with the walking
        speed as ``(max(v, map_speed) / map_speed) ** noise_speed_exponent`` (faster walkers
        deviate more in absolute terms) [-]; 0 turns it off.
    free_initial_cov : ndarray (4, 4)
        Initial covariance of the free mode.
    stand_diffusion : float
        Growth rate of a standing pedestrian's position variance [m^2/s].
    stand_initial_std : float
        Initial position standard deviation of the standing mode [m].
    startup_rate : float
        Rate at which a standing pedestrian starts to walk [1/s] (``P(start by t) = 1 -
        exp(-rate t)``).
    startup_bin : float
        Width of the start-time bins [s]; a start-up branch starts in the middle of its bin.
    startup_bins : int
        Number of start-time bins (start-ups within ``startup_bins * startup_bin`` seconds).
    startup_lag : float
        A start-up branch walks at the map speed from its bin's middle plus this lag: the
        acceleration from rest folded into a later start at full speed [s].
    weight_floor : float
        Smallest weight of a branch [-] (lowered to ``0.5 / n`` for ``n`` branches).
    max_branches : int
        Most branches returned (the least likely are dropped first).
    """

    ts: float = 0.1
    graph: ModelParams = field(default_factory=_default_graph_params)
    prior_stand: float = 0.15
    prior_free: float = 0.35
    switch_prob: float = 0.02
    edge_mixing: float = 0.1
    walking_speed_spread: float = 0.45
    stand_velocity_noise: float = 0.12
    position_noise: float = 0.03
    heading_concentration: float = 4.0
    strip_gate: float = 0.5
    evidence_weight: float = 0.25
    velocity_window: float = 0.4
    moving_speed: float = 0.3
    snap_limit: float = 1.5
    min_root_weight: float = 0.05
    max_roots: int = 3
    lateral_keep: float = 1.0
    extend_dead_ends: float = 30.0
    map_speed: float = 1.25
    speed_shrinkage: float = 0.8
    speed_bounds: tuple[float, float] = (0.4, 2.5)
    speed_quantum: float = 0.1
    free_accel_noise: float = 0.093
    noise_speed_exponent: float = 2.0
    free_initial_cov: np.ndarray = field(default_factory=lambda: DEFAULT_FREE_INITIAL_COV.copy())
    stand_diffusion: float = 0.01
    stand_initial_std: float = 0.06
    startup_rate: float = 0.1
    startup_bin: float = 1.0
    startup_bins: int = 6
    startup_lag: float = 0.5
    weight_floor: float = 0.002
    max_branches: int = 24

    def __post_init__(self) -> None:
        if not isinstance(self.graph, ModelParams):
            raise ParameterError(f"graph must be a ModelParams, got {type(self.graph).__name__}")
        if abs(self.graph.ts - self.ts) > 1e-12:
            object.__setattr__(self, "graph", replace_model(self.graph, ts=self.ts))
        for name in (
            "ts",
            "walking_speed_spread",
            "stand_velocity_noise",
            "position_noise",
            "strip_gate",
            "velocity_window",
            "map_speed",
            "speed_quantum",
            "startup_bin",
            "stand_initial_std",
        ):
            check_positive(name, getattr(self, name))
        for name in (
            "heading_concentration",
            "moving_speed",
            "snap_limit",
            "free_accel_noise",
            "stand_diffusion",
            "startup_rate",
            "speed_shrinkage",
            "min_root_weight",
            "startup_lag",
            "noise_speed_exponent",
        ):
            check_positive(name, getattr(self, name), allow_zero=True)
        for name in ("switch_prob", "edge_mixing"):
            check_probability(name, getattr(self, name))
        if not 0.0 < float(self.evidence_weight) <= 1.0:
            raise ParameterError(f"evidence_weight must lie in (0, 1], got {self.evidence_weight!r}")
        check_probability("prior_stand", self.prior_stand)
        check_probability("prior_free", self.prior_free)
        if self.prior_stand + self.prior_free >= 1.0:
            raise ParameterError(
                "prior_stand + prior_free must be < 1 (the graph mode takes the "
                f"rest), got {self.prior_stand} + {self.prior_free}"
            )
        check_positive("extend_dead_ends", self.extend_dead_ends, allow_zero=True)
        if not 0.0 <= float(self.lateral_keep) <= 1.0:
            raise ParameterError(f"lateral_keep must lie in [0, 1], got {self.lateral_keep!r}")
        if self.speed_shrinkage > 1.0:
            raise ParameterError(f"speed_shrinkage must lie in [0, 1], got {self.speed_shrinkage}")
        lo, hi = (float(v) for v in self.speed_bounds)
        if not (0 < lo < hi):
            raise ParameterError(f"speed_bounds must be 0 < low < high [m/s], got {self.speed_bounds}")
        object.__setattr__(self, "speed_bounds", (lo, hi))
        if not 0.0 < self.weight_floor < 0.1:
            raise ParameterError(f"weight_floor must lie in (0, 0.1), got {self.weight_floor}")
        for name in ("max_roots", "startup_bins", "max_branches"):
            if isinstance(getattr(self, name), bool) or int(getattr(self, name)) < (
                0 if name == "startup_bins" else 1
            ):
                raise ParameterError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        cov = np.array(self.free_initial_cov, dtype=float)
        if (
            cov.shape != (4, 4)
            or not np.all(np.isfinite(cov))
            or np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() < 0
        ):
            raise ParameterError("free_initial_cov must be a finite 4x4 positive semi-definite matrix")
        cov.setflags(write=False)
        object.__setattr__(self, "free_initial_cov", cov)

    @property
    def window_steps(self) -> int:
        """Velocity window in steps (>= 1)."""
        return max(1, round(self.velocity_window / self.ts))

    def to_dict(self) -> dict[str, Any]:
        """Plain (JSON-serialisable) dictionary; inverse of :meth:`from_dict`."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "graph":
                v = {"q": v.q, "r": v.r, "W": v.W.tolist(), "switch_distance": v.switch_distance}
            elif isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, tuple):
                v = list(v)
            out[f.name] = v
        return out

    @staticmethod
    def from_dict(data: dict[str, Any]) -> IMMParams:
        """Parameters from :meth:`to_dict`'s form; unknown keys are rejected by name."""
        known = {f.name for f in fields(IMMParams)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ParameterError(f"unknown IMM parameter(s) {unknown}; known: {sorted(known)}")
        d = dict(data)
        if "graph" in d:
            g = dict(d["graph"])
            d["graph"] = ModelParams(
                ts=float(d.get("ts", 0.1)),
                q=float(g["q"]),
                r=float(g["r"]),
                W=np.array(g["W"], float),
                switch_distance=float(g["switch_distance"]),
            )
        if "free_initial_cov" in d:
            d["free_initial_cov"] = np.array(d["free_initial_cov"], float)
        if "speed_bounds" in d:
            d["speed_bounds"] = tuple(d["speed_bounds"])
        return IMMParams(**d)

    def with_(self, **changes: Any) -> IMMParams:
        """A copy with some attributes changed (validated)."""
        return replace(self, **changes)

    def resampled(self, ts: float) -> IMMParams:
        """The same behaviour at another sampling time ``ts`` [s]: per-step probabilities
        compound (``1 - (1 - p)^(ts'/ts)``), per-step noise ``W`` scales with ``ts'/ts``, the
        evidence weight with ``ts'/ts`` (at most 1), the velocity window is at least one
        step; rates, speeds and the LQR weights (only ``q/r`` matters) are unchanged."""
        ts = check_positive("ts", ts)
        f = ts / self.ts

        def compound(p: float) -> float:
            return float(min(0.5, 1.0 - (1.0 - p) ** f))

        graph = replace_model(self.graph, ts=ts, W=self.graph.W * f)
        return replace(
            self,
            ts=ts,
            graph=graph,
            switch_prob=compound(self.switch_prob),
            edge_mixing=compound(self.edge_mixing),
            evidence_weight=min(1.0, self.evidence_weight * f),
            velocity_window=max(self.velocity_window, ts),
        )

    def key(self) -> tuple:
        """Hashable identity (for caches)."""
        return tuple(sorted((k, repr(v)) for k, v in self.to_dict().items()))


def replace_model(params: ModelParams, **changes: Any) -> ModelParams:
    """A copy of LQR model parameters with some fields changed."""
    return replace(params, **changes)
