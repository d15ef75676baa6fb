"""Semantic grid of a walk graph: road / sidewalk / crosswalk cells with rewards.

The planning-based RL baseline (Karasev et al., ICRA 2016; the paper's ref. [17]) works on a
regular grid of cells, each labelled with a class of the map and carrying the reward of that
class. :func:`rasterise` builds it from a :class:`~prediction.graph.WalkGraph`: a cell is
*sidewalk* or *crosswalk* when its centre lies on a strip of that kind (strips are extended by
half a width at both ends, as in :meth:`WalkGraph.on_strip_mask`, so corner squares are covered),
and *road* otherwise. Where a sidewalk and a crosswalk overlap (the corner squares) the cell is
sidewalk. Strips of any other kind count as sidewalk.

Grid convention: cell ``(i, j)`` (row ``i`` along ``y``, column ``j`` along ``x``) has its centre
at ``origin + resolution * (j, i)``; arrays have shape ``(ny, nx)``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from prediction.errors import MapError, ParameterError
from prediction.graph import WalkGraph
from prediction.validation import check_finite, check_positive

ROAD, SIDEWALK, CROSSWALK = 0, 1, 2
LABEL_NAMES = {ROAD: "road", SIDEWALK: "sidewalk", CROSSWALK: "crosswalk"}


@dataclass(frozen=True)
class GridParams:
    """Rasterisation and reward parameters (the paper's values by default).

    Attributes
    ----------
    resolution : float
        Cell side [m] (paper: 0.2).
    reward_road, reward_sidewalk, reward_crosswalk : float
        Reward per step spent in a cell of that class [reward units]; must be < 0 (the value
        iteration assumes every step costs something). Paper: -3, -1, -1.
    reward_goal : float
        Terminal reward collected on reaching a goal cell (paper: 0); <= 0.
    margin : float
        Road border added around the bounding box of the strips [m] (>= 0).
    """

    resolution: float = 0.2
    reward_road: float = -3.0
    reward_sidewalk: float = -1.0
    reward_crosswalk: float = -1.0
    reward_goal: float = 0.0
    margin: float = 1.0

    def __post_init__(self) -> None:
        check_positive("resolution", self.resolution)
        check_positive("margin", self.margin, allow_zero=True)
        for name in ("reward_road", "reward_sidewalk", "reward_crosswalk", "reward_goal"):
            value = getattr(self, name)
            try:
                x = float(value)
            except (TypeError, ValueError):
                raise ParameterError(f"{name} must be a number, got {value!r}") from None
            strict = name != "reward_goal"
            if not np.isfinite(x) or x > 0 or (strict and x == 0):
                rel = "< 0 (every step must cost something)" if strict else "<= 0"
                raise ParameterError(f"{name} must be finite and {rel}, got {value!r}")

    def class_rewards(self) -> np.ndarray:
        """Rewards indexed by label ``[ROAD, SIDEWALK, CROSSWALK]``, shape (3,)."""
        return np.array([self.reward_road, self.reward_sidewalk, self.reward_crosswalk])


@dataclass(frozen=True, eq=False)
class SemanticGrid:
    """A labelled grid with per-cell rewards.

    Attributes
    ----------
    origin : ndarray, shape (2,)
        World position of the centre of cell ``(0, 0)`` [m].
    resolution : float
        Cell side [m].
    labels : ndarray of int8, shape (ny, nx)
        ``ROAD`` (0), ``SIDEWALK`` (1) or ``CROSSWALK`` (2).
    rewards : ndarray, shape (ny, nx)
        Reward per step in each cell.
    params : GridParams
    map_name : str
    """

    origin: np.ndarray
    resolution: float
    labels: np.ndarray = field(repr=False)
    rewards: np.ndarray = field(repr=False)
    params: GridParams
    map_name: str = "map"

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``."""
        ny, nx = self.labels.shape
        return ny, nx

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` of the cell borders [m] (for ``imshow``)."""
        h = self.resolution
        ny, nx = self.shape
        return (
            self.origin[0] - h / 2,
            self.origin[0] + (nx - 0.5) * h,
            self.origin[1] - h / 2,
            self.origin[1] + (ny - 0.5) * h,
        )

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates ``X, Y`` of all cell centres, each shape (ny, nx) [m]."""
        ny, nx = self.shape
        xs = self.origin[0] + self.resolution * np.arange(nx)
        ys = self.origin[1] + self.resolution * np.arange(ny)
        return np.meshgrid(xs, ys)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether points ``(..., 2)`` [m] fall inside the grid, shape (...)."""
        p = np.asarray(points, float)
        xmin, xmax, ymin, ymax = self.extent
        return (p[..., 0] >= xmin) & (p[..., 0] < xmax) & (p[..., 1] >= ymin) & (p[..., 1] < ymax)

    def cell_index(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column ``(i, j)`` of the cell containing each point ``(..., 2)`` [m],
        clipped to the grid (check :meth:`contains` first when that matters)."""
        p = np.asarray(points, float)
        ny, nx = self.shape
        j = np.rint((p[..., 0] - self.origin[0]) / self.resolution).astype(np.intp)
        i = np.rint((p[..., 1] - self.origin[1]) / self.resolution).astype(np.intp)
        return np.clip(i, 0, ny - 1), np.clip(j, 0, nx - 1)

    def label_at(self, points: np.ndarray) -> np.ndarray:
        """Label of the cell containing each point (clipped to the grid)."""
        i, j = self.cell_index(points)
        return self.labels[i, j]

    def check_inside(self, name: str, point: np.ndarray | tuple[float, float]) -> np.ndarray:
        """Return ``point`` (2,) as floats, raising :class:`MapError` if it is off the grid."""
        p = check_finite(name, np.asarray(point, float)[:2])
        if not bool(self.contains(p)):
            xmin, xmax, ymin, ymax = self.extent
            raise MapError(
                f"{name} ({p[0]:.2f}, {p[1]:.2f}) is outside the grid of map '{self.map_name}' "
                f"(x in [{xmin:.1f}, {xmax:.1f}), y in [{ymin:.1f}, {ymax:.1f}) m); "
                "move it onto the map or enlarge GridParams.margin"
            )
        return p

    def digest(self) -> str:
        """SHA-256 hex digest of the geometry, labels and rewards (cache key part)."""
        h = hashlib.sha256()
        h.update(np.asarray(self.shape, np.int64).tobytes())
        h.update(np.round(np.asarray(self.origin, float), 9).tobytes())
        h.update(np.float64(self.resolution).tobytes())
        h.update(np.ascontiguousarray(self.labels, np.int8).tobytes())
        h.update(np.ascontiguousarray(self.rewards, np.float64).tobytes())
        h.update(np.float64(self.params.reward_goal).tobytes())
        return h.hexdigest()


def rasterise(graph: WalkGraph, params: GridParams | None = None) -> SemanticGrid:
    """Rasterise a walk graph into a :class:`SemanticGrid`.

    Parameters
    ----------
    graph : WalkGraph
    params : GridParams, optional
        Resolution, rewards and margin (default: the paper's).

    Returns
    -------
    SemanticGrid
        Covering the strips' bounding box plus ``params.margin``, cells aligned so that
        ``x = 0`` and ``y = 0`` are cell centres (symmetric maps give symmetric grids).
    """
    if not isinstance(graph, WalkGraph):
        raise MapError(f"graph must be a WalkGraph, got {type(graph).__name__}")
    params = params or GridParams()
    h = params.resolution
    arr = graph.arrays()
    p0, u, L, hw = arr["p0"], arr["direction"], arr["length"], arr["half_width"]
    p1 = p0 + u * L[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    corners = np.concatenate(
        [p0 - u * hw[:, None] + s * n * hw[:, None] for s in (-1, 1)]
        + [p1 + u * hw[:, None] + s * n * hw[:, None] for s in (-1, 1)]
    )
    lo = corners.min(axis=0) - params.margin
    hi = corners.max(axis=0) + params.margin
    i_lo = np.floor(lo / h).astype(int)
    i_hi = np.ceil(hi / h).astype(int)
    origin = i_lo * h
    nx, ny = i_hi - i_lo + 1
    if nx * ny > 20_000_000:
        raise ParameterError(f"grid of {nx} x {ny} cells at {h} m is too large; use a coarser resolution")
    xs = origin[0] + h * np.arange(nx)
    ys = origin[1] + h * np.arange(ny)
    X, Y = np.meshgrid(xs, ys)
    labels = np.full((ny, nx), ROAD, dtype=np.int8)
    kinds = [graph.edge(eid).kind for eid in graph.edge_ids]
    sidewalk = np.zeros((ny, nx), bool)
    crosswalk = np.zeros((ny, nx), bool)
    eps = 1e-9
    for k, kind in enumerate(kinds):
        dx, dy = X - p0[k, 0], Y - p0[k, 1]
        along = dx * u[k, 0] + dy * u[k, 1]
        lateral = u[k, 0] * dy - u[k, 1] * dx
        on = (np.abs(lateral) <= hw[k] + eps) & (along >= -hw[k] - eps) & (along <= L[k] + hw[k] + eps)
        if kind == "crosswalk":
            crosswalk |= on
        else:
            sidewalk |= on
    labels[crosswalk] = CROSSWALK
    labels[sidewalk] = SIDEWALK
    rewards = params.class_rewards()[labels]
    return SemanticGrid(origin.astype(float), float(h), labels, rewards, params, graph.name)
