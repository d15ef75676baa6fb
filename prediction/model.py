"""The paper's pedestrian model: unicycle, linearisation along a moving edge reference,
zero-order-hold discretisation and LQR feedback (Batkovic et al., ECC 2018, eqs. 1-5).

State ``x = [x, y, v, theta]`` ([m, m, m/s, rad]), input ``u = [a, omega]`` ([m/s^2, rad/s]).
Along a straight edge of heading ``theta_r`` the reference moves at ``v_r`` with ``r^u = 0``,
so the error ``e = x - r`` obeys ``e' = A_c e + B_c u`` exactly for the linearised model, and the
affine term of ``x_{k+1} = A x_k + B u_k + c_k`` is ``c_k = r_{k+1} - A r_k``. In the edge's
path frame (position rotated by ``-theta_r``, heading relative to ``theta_r``) ``A_c`` no
longer depends on the heading: with isotropic ``Q`` and ``W`` in ``(x, y)`` one gain and one
covariance recursion serve every edge of the same ``v_r``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import scipy.linalg

from prediction.errors import ParameterError
from prediction.validation import check_positive, check_psd

PAPER_W_DIAG = (0.03, 0.03, 0.03, 0.3 * math.pi / 180.0)
"""The paper's process noise ``W = 0.3 * diag(0.1, 0.1, 0.1, pi/180)`` (per step)."""


def _freeze(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class ModelParams:
    """Parameters of the LQR pedestrian model (defaults: the paper's final tuning).

    Attributes
    ----------
    ts : float
        Sampling time [s] (paper: 0.1).
    q : float
        State weight, ``Q = q * I4``.
    r : float
        Input weight, ``R = r * I2`` (paper: ``q / r = 0.02``).
    W : ndarray (4, 4)
        Process noise covariance added per step, in ``[m^2, m^2, (m/s)^2, rad^2]``.
    switch_distance : float
        ``d`` [m]: the prediction branches onto the successors once the mean is within ``d``
        of the edge's end node, measured along the edge.
    v_ref : float or None
        Reference walking speed [m/s] overriding every edge's own ``v_ref`` (None: use the map).
    allow_u_turn : bool
        Whether the reverse edge counts as a successor (default False).
    max_branches : int
        Cap on the number of branches per pedestrian, a guard against branch explosion on
        dense graphs. The splits of a pedestrian's tree are decided breadth first: all
        segments after ``k`` switches before any after ``k + 1``, within a level in the order
        of their parents (the roots in the order they are located in), successors in the
        graph's order (:meth:`prediction.graph.WalkGraph.successors`). A split that would
        take the pedestrian past the cap continues along its first successor only, which keeps
        its uncapped weight (``1 / n_successors`` of the parent's; the dropped successors'
        share is lost); the weights are renormalised to sum to 1 at the end, and every kept
        branch reaches the horizon. The successors of a split are equally likely, so the cap
        does not choose by probability: it keeps the splits reached with fewer switches
        complete.
    """

    ts: float = 0.1
    q: float = 0.02
    r: float = 1.0
    W: np.ndarray = field(default_factory=lambda: np.diag(PAPER_W_DIAG))
    switch_distance: float = 1.0
    v_ref: float | None = None
    allow_u_turn: bool = False
    max_branches: int = 256

    def __post_init__(self) -> None:
        check_positive("ts", self.ts)
        check_positive("q", self.q)
        check_positive("r", self.r)
        check_positive("switch_distance", self.switch_distance, allow_zero=True)
        if self.v_ref is not None:
            check_positive("v_ref", self.v_ref)
        W = np.asarray(self.W, dtype=float)
        if W.shape != (4, 4):
            raise ParameterError(f"W must have shape (4, 4), got {W.shape}")
        check_psd("W", W)
        object.__setattr__(self, "W", _freeze(W))
        if int(self.max_branches) < 1:
            raise ParameterError(f"max_branches must be >= 1, got {self.max_branches}")

    @property
    def Q(self) -> np.ndarray:
        """State weight ``q * I4``."""
        return self.q * np.eye(4)

    @property
    def R(self) -> np.ndarray:
        """Input weight ``r * I2``."""
        return self.r * np.eye(2)

    @property
    def noise_isotropic(self) -> bool:
        """True when ``W`` is invariant under rotations of the position (fast path valid)."""
        W = self.W
        return bool(abs(W[0, 0] - W[1, 1]) < 1e-15 and abs(W[0, 1]) < 1e-15 and np.allclose(W[:2, 2:], 0.0))

    def key(self) -> tuple:
        """Hashable identity (for caches)."""
        return (
            self.ts,
            self.q,
            self.r,
            self.W.tobytes(),
            self.switch_distance,
            self.v_ref,
            self.allow_u_turn,
            self.max_branches,
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ModelParams) and self.key() == other.key()

    def __hash__(self) -> int:
        return hash(self.key())


# ---------------------------------------------------------------------------- dynamics
def unicycle(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Continuous-time unicycle ``f(x, u) = [v cos(theta), v sin(theta), a, omega]`` (eq. 1),
    vectorised over leading axes."""
    x = np.asarray(x, float)
    u = np.asarray(u, float)
    return np.stack(
        [x[..., 2] * np.cos(x[..., 3]), x[..., 2] * np.sin(x[..., 3]), u[..., 0], u[..., 1]],
        axis=-1,
    )


def unicycle_rk4(x: np.ndarray, u: np.ndarray, ts: float) -> np.ndarray:
    """One RK4 step of the unicycle with the input held constant over ``ts``."""
    k1 = unicycle(x, u)
    k2 = unicycle(x + 0.5 * ts * k1, u)
    k3 = unicycle(x + 0.5 * ts * k2, u)
    k4 = unicycle(x + ts * k3, u)
    return x + ts / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def unicycle_jacobians(v: float, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time Jacobians ``A_c = df/dx``, ``B_c = df/du`` at speed ``v``, heading ``theta``."""
    c, s = math.cos(theta), math.sin(theta)
    A = np.zeros((4, 4))
    A[0, 2], A[0, 3] = c, -v * s
    A[1, 2], A[1, 3] = s, v * c
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = 1.0
    return A, B


def discretize_zoh(A: np.ndarray, B: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation via the matrix exponential of ``[[A, B], [0, 0]] * ts``."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * ts)
    return E[:n, :n], E[:n, n:]


def dlqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete LQR: gain ``K`` (u = -K x) and Riccati solution ``P``.

    Raises
    ------
    ParameterError
        If ``(A, B)`` is not stabilisable or the Riccati equation has no stabilising solution.
    """
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ParameterError(f"discrete Riccati equation has no stabilising solution: {exc}") from None
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


def path_frame_transform(theta_r: float) -> np.ndarray:
    """``T`` mapping a world-frame error to the path frame of an edge with heading ``theta_r``
    (rotates the position by ``-theta_r``; speed and heading errors unchanged)."""
    c, s = math.cos(theta_r), math.sin(theta_r)
    T = np.eye(4)
    T[:2, :2] = [[c, s], [-s, c]]
    return T


@dataclass(frozen=True, eq=False)
class EdgeDynamics:
    """Closed-loop error dynamics in the path frame for one ``(v_ref, params)``.

    Attributes
    ----------
    A, B : ndarray
        ZOH-discretised linearisation about the reference (path frame, heading 0).
    K : ndarray (2, 4)
        LQR gain.
    A_K : ndarray (4, 4)
        ``A - B K``.
    powers : ndarray (H+1, 4, 4)
        ``A_K^k`` for ``k = 0..H``.
    noise_sums : ndarray (H+1, 4, 4)
        ``sum_{j<k} A_K^j W A_K^jT`` (the covariance reached from ``P_0 = 0``).
    """

    v_ref: float
    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    A_K: np.ndarray
    powers: np.ndarray
    noise_sums: np.ndarray

    @property
    def horizon(self) -> int:
        """Largest ``k`` precomputed."""
        return self.powers.shape[0] - 1


def closed_loop(v_ref: float, params: ModelParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``A, B, K, A_K`` of the path-frame error dynamics at reference speed ``v_ref``."""
    Ac, Bc = unicycle_jacobians(v_ref, 0.0)
    A, B = discretize_zoh(Ac, Bc, params.ts)
    K, _ = dlqr_gain(A, B, params.Q, params.R)
    return A, B, K, A - B @ K


@lru_cache(maxsize=64)
def _edge_dynamics_cached(v_ref: float, horizon: int, params: ModelParams) -> EdgeDynamics:
    A, B, K, AK = closed_loop(v_ref, params)
    powers = np.empty((horizon + 1, 4, 4))
    sums = np.empty((horizon + 1, 4, 4))
    powers[0] = np.eye(4)
    sums[0] = 0.0
    W = params.W
    for k in range(horizon):
        powers[k + 1] = AK @ powers[k]
        sums[k + 1] = AK @ sums[k] @ AK.T + W
    for arr in (A, B, K, AK, powers, sums):
        arr.setflags(write=False)
    return EdgeDynamics(v_ref, A, B, K, AK, powers, sums)


def edge_dynamics(v_ref: float, params: ModelParams, horizon: int) -> EdgeDynamics:
    """Precomputed path-frame closed loop for ``v_ref`` up to ``horizon`` steps (cached).

    Horizons are rounded up to a multiple of 50 so nearby horizons share one cache entry.
    """
    h = max(50, int(math.ceil(horizon / 50.0)) * 50)
    return _edge_dynamics_cached(float(v_ref), h, params)
