"""The check of a plan before it is used: finite, out of every ellipse, on the road, able to
stop, within its bounds (each within the config's tolerance)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner import _kernels
from planner.config import MPCConfig
from planner.constraints import ObstacleTracks, min_ellipse_value
from planner.reference import ReferencePath


@dataclass(frozen=True)
class Situation:
    """What one planning call plans for (the same for every solver run of the call).

    Attributes
    ----------
    z0 : ndarray, shape (6,)
        Current state and previous input ``[px, py, psi, v, a_prev, delta_prev]``.
    tracks : ObstacleTracks
        Every given ellipse on the MPC grid.
    reference : ReferencePath
    s0 : float
        Arc length [m] of the current position.
    s_stop : float
        Arc length [m] before which the car must always be able to stop.
    vmax : ndarray, shape (N,)
        Upper speed bounds [m/s] of steps ``1..N``.
    lbx, ubx : ndarray
        Variable bounds.
    """

    z0: np.ndarray
    tracks: ObstacleTracks
    reference: ReferencePath
    s0: float
    s_stop: float
    vmax: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray


@dataclass(frozen=True)
class PlanCheck:
    """A plan and what its check found.

    Attributes
    ----------
    states : ndarray, shape (N+1, 4)
        ``[px, py, psi, v]`` (the model's rollout of ``controls``).
    controls : ndarray, shape (N, 2)
        ``[a, delta]``, within their bounds.
    finite : bool
        The plan has no NaN or inf (the other fields are only evaluated when it has none).
    violation : float
        Largest entry ``1 - (p - c)^T E (p - c)`` into an ellipse (0: none; inf when not
        finite).
    corridor : float
        Largest exit from the road corridor [m] (NaN when not finite).
    faults : tuple of str
        The constraints besides the ellipses exceeded beyond their tolerances.
    """

    states: np.ndarray
    controls: np.ndarray
    finite: bool
    violation: float
    corridor: float
    faults: tuple[str, ...]

    def within(self, tolerance: float) -> bool:
        """No ellipse entered by more than ``tolerance`` and no other fault."""
        return self.violation <= tolerance and not self.faults


class PlanChecker:
    """Checks plans against the config's tolerances.

    Parameters
    ----------
    config : MPCConfig
    offsets : ndarray
        Longitudinal offsets [m] of the ego discs.
    radius : float
        Ego disc radius [m].
    """

    def __init__(self, config: MPCConfig, offsets: np.ndarray, radius: float) -> None:
        self.config = config
        self.offsets = offsets
        self.radius = radius
        #: longest plan [m] + 10 m: half of it is the projections' hint and window
        self.reach = config.vehicle.v_max * config.horizon * config.dt + 10.0
        #: the check kernel's output: finite, min ellipse value, corridor, stop, speed, rate
        self._out = np.empty(6)

    def violation(self, states: np.ndarray, tracks: ObstacleTracks) -> float:
        """Largest ``1 - (p - c)^T E (p - c)`` over all tracks, discs and steps ``1..N``."""
        return max(0.0, 1.0 - min_ellipse_value(states, self.offsets, tracks, self.radius))

    def corridor(self, states: np.ndarray, reference: ReferencePath) -> float:
        """Largest exit [m] of steps ``1..N`` from the corridor."""
        lat = reference.lateral_error(states[1:, :2])
        c = self.config
        return float(max(0.0, np.max(lat - c.corridor_left), np.max(-c.corridor_right - lat)))

    def check(self, states: np.ndarray, controls: np.ndarray, at: Situation) -> PlanCheck:
        """Check a plan ``states`` ``(N+1, 4)``, ``controls`` ``(N, 2)`` (C-contiguous, the
        inputs within their bounds) made for the situation ``at``: the ellipses of every
        track, then the corridor and the stop condition [m] (one projection of the plan serves
        both), speed bounds [m/s] and steering rate [rad/s]."""
        c, ref, out = self.config, at.reference, self._out
        consts = np.array(
            [
                at.s0 + 0.5 * self.reach,
                0.5 * self.reach + 10.0,
                c.corridor_left,
                c.corridor_right,
                2 * c.terminal_brake,
                at.s_stop,
                c.vehicle.steer_rate_max * c.dt,
                c.dt,
            ]
        )
        tracks = at.tracks
        _kernels.check_plan(
            states,
            controls,
            self.offsets,
            tracks.centers,
            tracks.shape_params(self.radius),
            float(at.z0[5]),
            at.vmax,
            ref.geo,
            ref.ends,
            consts,
            out,
        )
        if out[0] == 0.0:
            return PlanCheck(states, controls, False, math.inf, math.nan, ())
        corridor = float(out[2])
        violation = max(0.0, 1.0 - float(out[1]))
        return PlanCheck(states, controls, True, violation, corridor, self._faults(out))

    def _faults(self, out: np.ndarray) -> tuple[str, ...]:
        """The excesses ``out[2:]`` (corridor, stop, speed, rate) beyond their tolerances."""
        c = self.config
        corridor, stop, speed, rate = (float(x) for x in out[2:])
        faults = []
        if corridor > c.corridor_tolerance:
            faults.append(f"corridor violation {corridor:.1f} m > tol {c.corridor_tolerance:g} m")
        if stop > c.stop_tolerance:
            faults.append(f"stop-line violation {stop:.2f} m > tol {c.stop_tolerance:g} m")
        if speed > c.bound_tolerance:
            faults.append(f"speed bound exceeded by {speed:.3g} m/s > tol {c.bound_tolerance:g} m/s")
        if rate > c.bound_tolerance:
            faults.append(
                f"steering rate bound exceeded by {rate:.3g} rad/s > tol {c.bound_tolerance:g} rad/s"
            )
        return tuple(faults)
