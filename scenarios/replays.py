"""Replays of real pedestrian tracks: recorded road crossings placed on a zebra of the scenario.

The DUT dataset (``../shared/data/dut``, see its README) holds drone recordings of students
crossing a campus road on a zebra. :func:`replay_candidates` selects the tracks that walk the
whole 12 m carriageway of the simulated intersection (from 6 m before the recorded road's
centre line to 6 m beyond it); :func:`place_track` moves one of them, unchanged in shape and
timing, onto a zebra crossing of the scenario:

- the recorded road's centre line goes onto the simulated road's centre line, and the track's
  position along the road at that moment onto the zebra's centre line;
- the recording's image frame (x right, y down) is mirrored into the y-up world frame, so the
  motion is a rigid one of the physical scene (``flip`` mirrors the walking direction as
  well, giving a crossing in the other direction);
- time is shifted so that the pedestrian reaches the road's centre line at ``cross_time``.

Nothing is resampled except onto the simulation grid (linear interpolation of the 10 Hz
track); before its first and after its last sample the pedestrian is not in the scene.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from scenarios.errors import ScenarioError
from scenarios.geometry import road_layout

if TYPE_CHECKING:
    from prediction.evaluation.datasets import Track

DATASETS = ("dut",)
"""Datasets whose tracks can be replayed."""
CROSSWALKS = ("S", "N", "E", "W")
"""Zebra crossings of the simulated intersection, by the arm they lie on."""


@lru_cache(maxsize=2)
def replay_candidates(dataset: str = "dut", root: str | None = None) -> tuple[Track, ...]:
    """Recorded tracks that cross the whole simulated carriageway (cached, sorted by id).

    Parameters
    ----------
    dataset : str
        One of :data:`DATASETS`.
    root : str or None
        Folder holding the datasets (default :func:`prediction.evaluation.datasets.data_root`).

    Returns
    -------
    tuple of prediction.evaluation.datasets.Track
        Tracks in the dataset's aligned frame, each spanning at least the carriageway's
        half width on both sides of the recorded road's centre line.

    Raises
    ------
    ScenarioError
        Unknown dataset, or the data is missing (the message says where it was looked for).
    """
    from prediction.errors import DataError
    from prediction.evaluation.datasets import dut_road_x, load_dut

    if dataset not in DATASETS:
        raise ScenarioError(f"replay dataset must be one of {DATASETS}, got {dataset!r}")
    half = road_layout().kerb
    try:
        tracks = load_dut(root)
        x_road = dut_road_x(root)
    except (DataError, FileNotFoundError) as exc:
        raise ScenarioError(f"a '{dataset}' replay needs the {dataset.upper()} data: {exc}") from None
    out = [
        tr
        for tr in tracks
        if "road_crossing" in tr.labels and (tr.x - x_road).min() <= -half and (tr.x - x_road).max() >= half
    ]
    if not out:
        raise ScenarioError(f"no track of '{dataset}' crosses the whole {2 * half:g} m carriageway")
    return tuple(sorted(out, key=lambda tr: tr.id))


def _crosswalk_frame(crosswalk: str) -> tuple[np.ndarray, np.ndarray]:
    """Centre of a zebra and the unit vector of its crossing direction (a quarter turn apart
    from one arm to the next, so placing a track on any zebra is a rotation)."""
    if crosswalk not in CROSSWALKS:
        raise ScenarioError(f"replay crosswalk must be one of {CROSSWALKS}, got {crosswalk!r}")
    c = road_layout().crosswalk_center
    frames = {
        "S": ((0.0, -c), (1.0, 0.0)),
        "E": ((c, 0.0), (0.0, 1.0)),
        "N": ((0.0, c), (-1.0, 0.0)),
        "W": ((-c, 0.0), (0.0, -1.0)),
    }
    centre, axis = (np.array(v) for v in frames[crosswalk])
    return centre, axis


def place_track(
    track: Track,
    *,
    crosswalk: str = "S",
    cross_time: float = 5.0,
    flip: bool = False,
    root: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Move a recorded DUT crossing onto a zebra of the scenario.

    Parameters
    ----------
    track : prediction.evaluation.datasets.Track
        A track from :func:`replay_candidates` (aligned DUT frame, x right, y down).
    crosswalk : str
        Zebra to cross, one of :data:`CROSSWALKS`.
    cross_time : float
        Episode time [s] at which the pedestrian reaches the road's centre line.
    flip : bool
        Mirror the walking direction (cross the other way).
    root : str or None
        Data folder (for the recorded road's centre line).

    Returns
    -------
    t : ndarray (n,)
        Episode times [s] of the samples (may start before 0).
    xy : ndarray (n, 2)
        World positions [m].
    """
    from prediction.evaluation.datasets import dut_road_x

    if not math.isfinite(cross_time):
        raise ScenarioError(f"replay cross_time must be finite, got {cross_time!r}")
    u = np.asarray(track.x, float) - dut_road_x(root)
    y = np.asarray(track.y, float)
    t = np.asarray(track.t, float)
    # first crossing of the recorded road's centre line, interpolated between samples
    change = np.flatnonzero(np.sign(u[:-1]) != np.sign(u[1:]))
    if change.size == 0:
        raise ScenarioError(f"track '{track.id}' never crosses the road's centre line")
    k = int(change[0])
    w = float(-u[k] / (u[k + 1] - u[k])) if u[k + 1] != u[k] else 0.0
    t_c = t[k] + w * (t[k + 1] - t[k])
    y_c = y[k] + w * (y[k + 1] - y[k])
    centre, axis = _crosswalk_frame(crosswalk)
    normal = np.array([-axis[1], axis[0]])
    # the image frame (y down) is the mirror image of the y-up world: v = -(y - y_c) is the
    # along-road offset in a right-handed frame whose x is the crossing direction; placing
    # (u, v) on (axis, normal) is then a rotation plus a translation. flip mirrors u.
    v = -(y - y_c)
    uu = -u if flip else u
    xy = centre + np.outer(uu, axis) + np.outer(v, normal)
    return t - t_c + cross_time, xy
