"""Loaders of real pedestrian trajectories into one :class:`Track` type.

Every loader returns a list of :class:`Track` resampled to a uniform ``ts`` (default 0.1 s, the
paper's sampling time) by linear interpolation, with speed and heading estimated *causally*
(backward difference over ``velocity_window`` seconds, so a prediction started at sample ``k``
uses no future data). Data live outside the repository, in place (``../shared/data`` from the
repository root, or the folder named by the environment variable ``PEDMPC_DATA``); see
:func:`data_root`. Each dataset's facts (frame rates, units, frames) come from its README:

=========  ==============================================================================
dataset    frame, units, time base
=========  ==============================================================================
``dut``    metres, origin at the clip background's top-left corner, **x right, y down**;
           t = frame / 23.976 s. Each clip has its own crop: with ``align=True`` (default) the
           tracks are shifted into the frame of clip 01 by the offsets in
           ``dut_alignment.json`` (image registration of the backgrounds, see
           :func:`estimate_dut_offsets`), the frame of the map ``dut_intersection``.
``citr``   metres in a per-clip image frame (x right, y down presumably); t = frame / 29.97 s.
``eth_ucy`` benchmark files ``frame id x y`` in metres; one sample per 10 frame numbers is
           0.4 s by convention, **except biwi_eth, whose true interval is 2/3 s** (used when
           ``physical_time=True``, the default for resampled tracks). UCY metres are
           approximate (scaled video pixels).
``vru``    metres in one fixed intersection frame; 50 Hz; timestamps start at 0 in each file.
``csv``    the generic format (:func:`load_generic_csv`): header ``track_id,t,x,y`` (s, m).
=========  ==============================================================================
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from prediction.errors import DataError
from prediction.validation import check_positive

DUT_FPS = 23.976
"""Frame rate of the DUT videos [1/s] (README: the authors' filter uses 23.976)."""
CITR_FPS = 29.97
"""Frame rate of the CITR videos [1/s]."""
ETH_UCY_BENCHMARK_DT = 0.4
"""Benchmark convention: one sample of the Social-GAN files is 0.4 s."""
BIWI_ETH_TRUE_DT = 2.0 / 3.0
"""True interval of ``biwi_eth.txt`` samples [s] (README: ETH time-base caveat)."""
DUT_CLIPS = tuple(f"intersection_{i:02d}" for i in range(1, 18))
"""The 17 DUT crosswalk clips."""
ETH_UCY_SCENES = {
    "eth": ("biwi_eth",),
    "hotel": ("biwi_hotel",),
    "univ": ("students001", "students003"),
    "zara1": ("crowds_zara01",),
    "zara2": ("crowds_zara02",),
}
"""Leave-one-scene-out test files of the five benchmark scenes (README: protocol)."""
ETH_UCY_FILES = ("biwi_eth", "biwi_hotel", "crowds_zara01", "crowds_zara02", "crowds_zara03",
                 "students001", "students003", "uni_examples")
VRU_CATEGORIES = ("moving", "starting", "stopping", "waiting")


# ---------------------------------------------------------------------------- track type
@dataclass(frozen=True, eq=False)
class Track:
    """One pedestrian trajectory on a uniform time grid.

    Attributes
    ----------
    id : str
        Unique id, ``"<dataset>/<clip>/<pedestrian>"``.
    t : ndarray, shape (n,)
        Time [s], uniform with step ``ts``.
    xy : ndarray, shape (n, 2)
        Position [m] in the dataset's (for DUT: the aligned) frame.
    speed : ndarray, shape (n,)
        Estimated speed [m/s] (causal backward difference).
    heading : ndarray, shape (n,)
        Estimated heading [rad] in the same frame, ``atan2(vy, vx)``; held when the speed is
        below ``0.05`` m/s.
    dataset : str
    clip : str
        Recording the track belongs to (tracks of one clip share a time base and a frame).
    labels : tuple of str
        Tags such as ``"road_crossing"`` (DUT) or the VRU motion category.
    """

    id: str
    t: np.ndarray
    xy: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    dataset: str = ""
    clip: str = ""
    labels: tuple[str, ...] = field(default_factory=tuple)

    @property
    def x(self) -> np.ndarray:
        """x positions [m], shape (n,)."""
        return self.xy[:, 0]

    @property
    def y(self) -> np.ndarray:
        """y positions [m], shape (n,)."""
        return self.xy[:, 1]

    @property
    def ts(self) -> float:
        """Sampling time [s]."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else float("nan")

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` [s]."""
        return float(self.t[-1] - self.t[0])

    def __len__(self) -> int:
        return len(self.t)

    @property
    def states(self) -> np.ndarray:
        """States ``[x, y, v, theta]`` per sample, shape (n, 4) [m, m, m/s, rad]."""
        return np.column_stack([self.xy, self.speed, self.heading])


def make_track(
    track_id: str,
    t: np.ndarray,
    xy: np.ndarray,
    *,
    ts: float = 0.1,
    velocity_window: float = 0.4,
    dataset: str = "",
    clip: str = "",
    labels: tuple[str, ...] = (),
) -> Track | None:
    """Resample raw samples to a uniform grid and estimate speed and heading.

    Parameters
    ----------
    t : ndarray (m,)
        Sample times [s] (sorted internally; duplicates dropped).
    xy : ndarray (m, 2)
        Positions [m].
    ts : float
        Output sampling time [s]; the grid is ``k * ts`` inside ``[t[0], t[-1]]``.
    velocity_window : float
        Backward-difference window [s] of the speed/heading estimate (rounded to steps; the
        first samples use the first available window).

    Returns
    -------
    Track or None
        None when fewer than two grid samples remain.
    """
    ts = check_positive("ts", ts)
    t = np.asarray(t, float)
    xy = np.asarray(xy, float)
    order = np.argsort(t, kind="stable")
    t, xy = t[order], xy[order]
    keep = np.concatenate([[True], np.diff(t) > 1e-9])
    t, xy = t[keep], xy[keep]
    if len(t) < 2:
        return None
    k0 = math.ceil(t[0] / ts - 1e-6)
    k1 = math.floor(t[-1] / ts + 1e-6)
    if k1 - k0 + 1 < 2:
        return None
    grid = np.arange(k0, k1 + 1) * ts
    gxy = np.column_stack([np.interp(grid, t, xy[:, 0]), np.interp(grid, t, xy[:, 1])])
    speed, heading = estimate_velocity(gxy, ts, window=velocity_window)
    return Track(track_id, grid, gxy, speed, heading, dataset, clip, tuple(labels))


def estimate_velocity(xy: np.ndarray, ts: float, *, window: float = 0.4,
                      min_speed: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Causal speed [m/s] and heading [rad] from uniformly sampled positions.

    ``v_k = (p_k - p_{k-w}) / (w ts)`` with ``w = round(window / ts)`` steps; the first ``w``
    samples use ``(p_w' - p_0) / (w' ts)`` with ``w' = min(w, n-1)`` (the only non-causal
    values). The heading is held (forward filled) where the speed is below ``min_speed``.
    """
    n = len(xy)
    w = max(1, min(round(window / ts), n - 1))
    vel = np.empty((n, 2))
    vel[w:] = (xy[w:] - xy[:-w]) / (w * ts)
    vel[:w] = (xy[w] - xy[0]) / (w * ts)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    heading = np.arctan2(vel[:, 1], vel[:, 0])
    slow = speed < min_speed
    if slow.any() and not slow.all():
        idx = np.where(~slow, np.arange(n), -1)
        idx = np.maximum.accumulate(idx)
        first = int(np.argmax(~slow))
        idx[idx < 0] = first
        heading = heading[idx]
    elif slow.all():
        heading = np.zeros(n)
    return speed, heading


def split_tracks(ids: np.ndarray, t: np.ndarray, xy: np.ndarray, *, prefix: str, ts: float,
                 velocity_window: float, dataset: str, clip: str, max_gap: float = 1.0,
                 labels_of: dict | None = None, min_duration: float = 0.0) -> list[Track]:
    """Group raw samples by id into tracks; a time gap above ``max_gap`` [s] splits a track
    (the pieces get ids ``<id>#1``, ``<id>#2``)."""
    out: list[Track] = []
    order = np.lexsort((t, ids))
    ids, t, xy = ids[order], t[order], xy[order]
    bounds = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    for seg_ids, seg_t, seg_xy in zip(np.split(ids, bounds), np.split(t, bounds),
                                      np.split(xy, bounds), strict=True):
        if len(seg_t) == 0:
            continue
        pid = seg_ids[0]
        name = _fmt_id(pid)
        gaps = np.flatnonzero(np.diff(seg_t) > max_gap) + 1
        pieces = list(zip(np.split(seg_t, gaps), np.split(seg_xy, gaps), strict=True))
        for j, (pt, pxy) in enumerate(pieces):
            tid = f"{prefix}/{name}" + (f"#{j + 1}" if len(pieces) > 1 else "")
            labels = tuple(labels_of.get(pid, ())) if labels_of else ()
            tr = make_track(tid, pt, pxy, ts=ts, velocity_window=velocity_window,
                            dataset=dataset, clip=clip, labels=labels)
            if tr is not None and tr.duration >= min_duration:
                out.append(tr)
    return out


def _fmt_id(pid: object) -> str:
    if isinstance(pid, float | np.floating) and float(pid).is_integer():
        return str(int(pid))
    return str(pid)


# ---------------------------------------------------------------------------- data location
def data_root(required: bool = True) -> Path | None:
    """Folder holding the shared datasets.

    Looked up in order: the environment variable ``PEDMPC_DATA``; ``../shared/data`` relative
    to the repository root (the parent of the ``prediction`` package); ``../shared/data``
    relative to the working directory.

    Raises
    ------
    DataError
        If none exists and ``required`` (otherwise returns None).
    """
    candidates = []
    env = os.environ.get("PEDMPC_DATA")
    if env:
        candidates.append(Path(env))
    repo = Path(__file__).resolve().parents[2]
    candidates += [repo.parent / "shared" / "data", Path.cwd().parent / "shared" / "data"]
    for c in candidates:
        if c.is_dir():
            return c
    if required:
        raise DataError(
            "pedestrian data not found: looked in "
            + ", ".join(f"'{c}'" for c in candidates)
            + "; set PEDMPC_DATA to the folder holding dut/, citr/, eth_ucy/ and vru/"
        )
    return None


def _root(root: str | Path | None) -> Path:
    return Path(root) if root is not None else data_root()  # type: ignore[return-value]


def _need(path: Path) -> Path:
    if not path.exists():
        raise DataError(f"data file '{path}' does not exist (see {path.parent}/README.md or "
                        "the dataset's README for the expected layout)")
    return path


def _read_numeric_csv(path: Path, columns: Sequence[str], *, delimiter: str = ",") -> np.ndarray:
    """Read the named columns of a CSV with a header row, as floats (n, len(columns))."""
    _need(path)
    with open(path) as fh:
        header = fh.readline().strip().split(delimiter)
    header = [h.strip() for h in header]
    try:
        cols = [header.index(c) for c in columns]
    except ValueError:
        raise DataError(f"data file '{path}' must have the columns {list(columns)} in its "
                        f"header, got {header}") from None
    try:
        data = np.loadtxt(path, delimiter=delimiter, skiprows=1, usecols=cols, ndmin=2)
    except ValueError as exc:
        raise DataError(f"data file '{path}' is malformed: {exc}") from None
    return data


# ---------------------------------------------------------------------------- DUT
def dut_offsets() -> dict[str, tuple[float, float]]:
    """Per-clip translation [m] from each clip's frame to the frame of clip 01 (the map's),
    shipped in ``dut_alignment.json``: ``p_map = p_clip + offset``."""
    data = json.loads((resources.files("prediction.evaluation") / "dut_alignment.json")
                      .read_text())
    return {k: (float(v[0]), float(v[1])) for k, v in data["offsets_m"].items()}


def load_dut(
    root: str | Path | None = None,
    *,
    clips: Iterable[str] | None = None,
    ts: float = 0.1,
    velocity_window: float = 0.4,
    align: bool = True,
    min_duration: float = 0.0,
) -> list[Track]:
    """DUT crosswalk clips (pedestrians only).

    Parameters
    ----------
    root : path, optional
        Folder holding ``dut/`` (default :func:`data_root`).
    clips : iterable of str, optional
        Clip names such as ``"intersection_03"`` (default all 17).
    align : bool
        Shift every clip into clip 01's frame (the map's); see :func:`dut_offsets`.
    min_duration : float
        Drop tracks shorter than this [s].

    Notes
    -----
    Time is ``frame / 23.976`` s; positions are metres with y pointing down (image
    convention). Tracks that cross the carriageway (README proxy: from ``x_road - 3`` to
    ``x_road + 3`` m, with ``x_road`` from the vehicles of all clips) get the label
    ``"road_crossing"``.
    """
    base = _root(root) / "dut"
    clips = list(clips) if clips is not None else list(DUT_CLIPS)
    offsets = dut_offsets() if align else {}
    x_road = dut_road_x(str(base.parent)) if align else None
    out: list[Track] = []
    for clip in clips:
        path = base / "trajectories_filtered" / f"{clip}_traj_ped_filtered.csv"
        a = _read_numeric_csv(path, ["id", "frame", "x_est", "y_est"])
        xy = a[:, 2:4].copy()
        if align:
            if clip not in offsets:
                raise DataError(f"no alignment offset for DUT clip '{clip}' in dut_alignment.json")
            xy += offsets[clip]
        road = x_road if x_road is not None else _clip_road_x(base, clip)
        labels = _crossing_labels(a[:, 0], xy[:, 0], road)
        out += split_tracks(a[:, 0], a[:, 1] / DUT_FPS, xy, prefix=f"dut/{clip}", ts=ts,
                            velocity_window=velocity_window, dataset="dut", clip=clip,
                            labels_of=labels, min_duration=min_duration)
    return out


def _crossing_labels(ids: np.ndarray, x: np.ndarray, x_road: float) -> dict:
    labels: dict = {}
    for pid in np.unique(ids):
        xs = x[ids == pid]
        if xs.min() <= x_road - 3.0 and xs.max() >= x_road + 3.0:
            labels[pid] = ("road_crossing",)
    return labels


def _vertical_vehicle_x(base: Path, clip: str) -> np.ndarray:
    path = base / "trajectories_filtered" / f"{clip}_traj_veh_filtered.csv"
    v = _read_numeric_csv(path, ["x_est", "psi_est"])
    vertical = np.abs(np.cos(v[:, 1])) < math.cos(math.radians(60.0))  # within 30 deg of y
    return v[vertical, 0]


def _clip_road_x(base: Path, clip: str) -> float:
    xs = _vertical_vehicle_x(base, clip)
    return float(np.median(xs)) if xs.size else float("nan")


@lru_cache(maxsize=4)
def dut_road_x(root: str | None = None) -> float:
    """Median x [m] (map frame) of the vehicle samples heading within 30 deg of the image
    vertical, over all clips: the carriageway's centre line used by the crossing label."""
    base = _root(root) / "dut"
    offsets = dut_offsets()
    xs = [(_vertical_vehicle_x(base, c) + offsets[c][0]) for c in DUT_CLIPS]
    return float(np.median(np.concatenate(xs)))


def estimate_dut_offsets(root: str | Path | None = None, *, reference: str = "intersection_01",
                         pixels_per_metre: float = 20.0) -> dict[str, tuple[float, float]]:
    """Register every clip's background onto the reference clip's (translation only).

    Each background is resampled to a common metric scale (``pixels_per_metre``), its
    gradient magnitude (road markings, kerbs) windowed and phase-correlated with the
    reference's. Returns ``offset`` [m] with ``p_reference = p_clip + offset``. This is how
    ``dut_alignment.json`` was produced (resolution ``1 / pixels_per_metre`` m).
    """
    from PIL import Image

    base = _root(root) / "dut"
    size = 1024

    def prep(clip: str) -> np.ndarray:
        ratio = float(_need(base / "ratios" / f"{clip}_ratio_pixel2meter.txt").read_text())
        im = Image.open(_need(base / "backgrounds" / f"{clip}_background_GSOC.png")).convert("L")
        w, h = im.size
        im = im.resize((round(w / ratio * pixels_per_metre), round(h / ratio * pixels_per_metre)),
                       Image.BILINEAR)
        a = np.asarray(im, float)
        gy, gx = np.gradient(a - a.mean())
        g = np.hypot(gx, gy) * np.outer(np.hanning(a.shape[0]), np.hanning(a.shape[1]))
        out = np.zeros((size, size))
        out[: a.shape[0], : a.shape[1]] = g[:size, :size]
        return np.fft.fft2(out)

    F_ref = prep(reference)
    offsets = {}
    for clip in DUT_CLIPS:
        R = F_ref * np.conj(prep(clip))
        r = np.fft.ifft2(R / (np.abs(R) + 1e-9)).real
        iy, ix = np.unravel_index(int(np.argmax(r)), r.shape)
        iy = iy - size if iy > size // 2 else iy
        ix = ix - size if ix > size // 2 else ix
        offsets[clip] = (ix / pixels_per_metre, iy / pixels_per_metre)
    return offsets


def dut_background(clip: str, root: str | Path | None = None, *, align: bool = True
                   ) -> tuple[np.ndarray, list[float]]:
    """Background image of a DUT clip and its ``imshow`` extent ``[left, right, bottom, top]``
    in metres (map frame if ``align``; y points down)."""
    from PIL import Image

    base = _root(root) / "dut"
    ratio = float(_need(base / "ratios" / f"{clip}_ratio_pixel2meter.txt").read_text())
    im = np.asarray(Image.open(_need(base / "backgrounds" / f"{clip}_background_GSOC.png")))
    h, w = im.shape[:2]
    ox, oy = dut_offsets()[clip] if align else (0.0, 0.0)
    return im, [ox, ox + w / ratio, oy + h / ratio, oy]


# ---------------------------------------------------------------------------- CITR
def load_citr(root: str | Path | None = None, *, scenarios: Iterable[str] | None = None,
              ts: float = 0.1, velocity_window: float = 0.4) -> list[Track]:
    """CITR controlled-experiment clips (pedestrians only; t = frame / 29.97 s; per-clip
    metre frames, not aligned between clips). ``scenarios``: sub-folders such as
    ``"vci_lat_bi"`` (default all)."""
    base = _need(_root(root) / "citr" / "trajectories_filtered")
    folders = sorted(p for p in base.iterdir() if p.is_dir())
    if scenarios is not None:
        wanted = set(scenarios)
        folders = [f for f in folders if f.name in wanted]
    out: list[Track] = []
    for folder in folders:
        for path in sorted(folder.glob("*_traj_ped_filtered.csv")):
            clip = f"{folder.name}/{path.name.removesuffix('_traj_ped_filtered.csv')}"
            a = _read_numeric_csv(path, ["id", "frame", "x_est", "y_est"])
            out += split_tracks(a[:, 0], a[:, 1] / CITR_FPS, a[:, 2:4], prefix=f"citr/{clip}",
                                ts=ts, velocity_window=velocity_window, dataset="citr",
                                clip=clip, labels_of={p: (folder.name,) for p in np.unique(a[:, 0])})
    return out


# ---------------------------------------------------------------------------- ETH/UCY
def read_eth_ucy_file(path: str | Path) -> np.ndarray:
    """A Social-GAN benchmark file as an array ``(n, 4)``: frame, pedestrian id, x [m], y [m]."""
    path = _need(Path(path))
    try:
        a = np.loadtxt(path, ndmin=2)
    except ValueError as exc:
        raise DataError(f"data file '{path}' is malformed: {exc}") from None
    if a.shape[1] != 4:
        raise DataError(f"data file '{path}' must have 4 columns (frame, id, x, y), got "
                        f"{a.shape[1]}")
    return a


def eth_ucy_path(name: str, split: str = "all_data", root: str | Path | None = None) -> Path:
    """Path of a benchmark file: ``split`` is ``"all_data"``, ``"train"`` or ``"val"``."""
    base = _root(root) / "eth_ucy" / "benchmark" / split
    suffix = "" if split == "all_data" else f"_{split}"
    return base / f"{name}{suffix}.txt"


def load_eth_ucy(root: str | Path | None = None, *, files: Iterable[str] | None = None,
                 split: str = "all_data", ts: float = 0.1, velocity_window: float = 0.4,
                 physical_time: bool = True) -> list[Track]:
    """ETH/UCY benchmark files as resampled tracks.

    Parameters
    ----------
    files : iterable of str
        Stems such as ``"biwi_hotel"`` (default all 8).
    physical_time : bool
        True: biwi_eth samples are 2/3 s apart (its true interval), others 0.4 s. False: the
        benchmark convention, 0.4 s for every file (ETH speeds then 1.67x too high).
    """
    out: list[Track] = []
    for name in files if files is not None else ETH_UCY_FILES:
        a = read_eth_ucy_file(eth_ucy_path(name, split, root))
        dt = BIWI_ETH_TRUE_DT if (physical_time and name == "biwi_eth") else ETH_UCY_BENCHMARK_DT
        out += split_tracks(a[:, 1], a[:, 0] / 10.0 * dt, a[:, 2:4], prefix=f"eth_ucy/{name}",
                            ts=ts, velocity_window=velocity_window, dataset="eth_ucy", clip=name,
                            max_gap=1.5 * dt + 1e-6)
    return out


def eth_ucy_windows(name: str, split: str = "all_data", root: str | Path | None = None, *,
                    protocol: str = "schoeller", obs_len: int = 8, pred_len: int = 12,
                    min_len: int = 10, min_ped: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Benchmark windows (observed 8 + predicted 12 samples of 0.4 s) of one benchmark file.

    Parameters
    ----------
    protocol : {"schoeller", "sgan"}
        ``"schoeller"``: the constant-velocity paper's loader (Schoeller et al., after their
        data-loading fix): each pedestrian's samples in time order, a sliding window of
        ``obs_len + pred_len`` samples with step 1, windows shorter than ``min_len`` dropped
        (so the tail windows have shorter futures, masked). ``"sgan"``: Social-GAN's
        ``TrajectoryDataset``: per start frame, the pedestrians present in all
        ``obs_len + pred_len`` consecutive frames, if more than ``min_ped`` of them.

    Returns
    -------
    observed : ndarray, shape (n, obs_len, 2)
        Positions [m].
    future : ndarray, shape (n, pred_len, 2)
        Positions [m]; NaN where the window ends early (``"schoeller"`` only).
    """
    a = read_eth_ucy_file(eth_ucy_path(name, split, root))
    seq_len = obs_len + pred_len
    wins: list[np.ndarray] = []
    if protocol == "schoeller":
        a = a[np.lexsort((a[:, 0], a[:, 1]))]
        ids = a[:, 1]
        bounds = np.flatnonzero(ids[1:] != ids[:-1]) + 1
        for p in np.split(a[:, 2:4], bounds):
            for s in range(max(0, len(p) - min_len + 1)):
                w = np.full((seq_len, 2), np.nan)
                chunk = p[s: s + seq_len]
                w[: len(chunk)] = chunk
                wins.append(w)
    elif protocol == "sgan":
        frames = np.unique(a[:, 0])
        by_frame = [a[a[:, 0] == f] for f in frames]
        for i in range(len(frames) - seq_len + 1):
            chunk = np.concatenate(by_frame[i: i + seq_len])
            win_frames = frames[i: i + seq_len]
            kept = []
            for pid in np.unique(chunk[:, 1]):
                rows = chunk[chunk[:, 1] == pid]
                if len(rows) == seq_len and np.array_equal(rows[:, 0], win_frames):
                    kept.append(rows[:, 2:4])
            if len(kept) > min_ped:
                wins.extend(kept)
    else:
        raise DataError(f"protocol must be 'schoeller' or 'sgan', got {protocol!r}")
    arr = np.array(wins).reshape(-1, seq_len, 2)
    return arr[:, :obs_len], arr[:, obs_len:]


# ---------------------------------------------------------------------------- VRU
def load_vru(root: str | Path | None = None, *, categories: Iterable[str] | None = None,
             ts: float = 0.1, velocity_window: float = 0.4) -> list[Track]:
    """VRU pedestrians (50 Hz, one file per pedestrian, one metric frame; not synchronised).
    The category (``moving``, ``starting``, ``stopping``, ``waiting``) is the track's label."""
    base = _need(_root(root) / "vru" / "pedestrians")
    out: list[Track] = []
    for cat in categories if categories is not None else VRU_CATEGORIES:
        folder = _need(base / cat)
        for path in sorted(folder.glob("*.csv")):
            a = _read_numeric_csv(path, ["timestamp", "x", "y"])
            tr = make_track(f"vru/{cat}/{path.stem}", a[:, 0], a[:, 1:3], ts=ts,
                            velocity_window=velocity_window, dataset="vru", clip=f"{cat}/{path.stem}",
                            labels=(cat,))
            if tr is not None:
                out.append(tr)
    return out


# ---------------------------------------------------------------------------- generic CSV
GENERIC_COLUMNS = ("track_id", "t", "x", "y")


def load_generic_csv(path: str | Path, *, ts: float = 0.1, velocity_window: float = 0.4,
                     max_gap: float = 1.0) -> list[Track]:
    """User data in the generic CSV format.

    Format: a header row naming at least the columns ``track_id,t,x,y`` (any order; other
    columns, e.g. ``clip``, are ignored except ``clip``), then one row per sample: ``track_id``
    any string or number, ``t`` time [s] (any, possibly irregular, sampling), ``x, y``
    position [m] in the frame of the map file used with it. Rows need not be sorted. An
    optional ``clip`` column groups tracks into recordings (for clip-wise cross-validation).

    Raises
    ------
    DataError
        Missing file, missing columns, or non-numeric ``t, x, y``.
    """
    path = _need(Path(path))
    import csv

    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DataError(f"data file '{path}' is empty; expected a header "
                            f"{','.join(GENERIC_COLUMNS)}") from None
        missing = [c for c in GENERIC_COLUMNS if c not in header]
        if missing:
            raise DataError(f"data file '{path}' lacks the columns {missing}: the generic format "
                            f"needs a header with {','.join(GENERIC_COLUMNS)}, got {header}")
        ci = {c: header.index(c) for c in header}
        rows = list(reader)
    rows = [r for r in rows if r and any(x.strip() for x in r)]
    try:
        ids = np.array([r[ci["track_id"]].strip() for r in rows], dtype=object)
        txy = np.array([[float(r[ci["t"]]), float(r[ci["x"]]), float(r[ci["y"]])] for r in rows])
    except (ValueError, IndexError) as exc:
        raise DataError(f"data file '{path}' is malformed: {exc}") from None
    clips = (np.array([r[ci["clip"]].strip() for r in rows], dtype=object)
             if "clip" in ci else np.full(len(rows), path.stem, dtype=object))
    out: list[Track] = []
    for clip in sorted(set(clips)):
        m = clips == clip
        out += split_tracks(ids[m].astype(str), txy[m, 0], txy[m, 1:3], prefix=f"csv/{clip}",
                            ts=ts, velocity_window=velocity_window, dataset="csv", clip=str(clip),
                            max_gap=max_gap)
    return out


def load_dataset(name: str, root: str | Path | None = None, **kwargs) -> list[Track]:
    """Dispatch by name: ``"dut"``, ``"citr"``, ``"eth_ucy"``, ``"vru"``."""
    loaders = {"dut": load_dut, "citr": load_citr, "eth_ucy": load_eth_ucy, "vru": load_vru}
    if name not in loaders:
        raise DataError(f"unknown dataset '{name}': expected one of {sorted(loaders)} (or a "
                        "generic CSV file via load_generic_csv)")
    return loaders[name](root, **kwargs)
