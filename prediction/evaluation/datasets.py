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
``csv``    the generic format (:func:`load_generic_csv`): header ``track_id,t,x,y`` (s, m);
           :func:`load_generic_csv_with_report` also says which rows and tracks it dropped
           and why (``docs/tracks_csv.md``).
=========  ==============================================================================
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Literal, overload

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
ETH_UCY_FILES = (
    "biwi_eth",
    "biwi_hotel",
    "crowds_zara01",
    "crowds_zara02",
    "crowds_zara03",
    "students001",
    "students003",
    "uni_examples",
)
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


def estimate_velocity(
    xy: np.ndarray, ts: float, *, window: float = 0.4, min_speed: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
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


def split_tracks(
    ids: np.ndarray,
    t: np.ndarray,
    xy: np.ndarray,
    *,
    prefix: str,
    ts: float,
    velocity_window: float,
    dataset: str,
    clip: str,
    max_gap: float = 1.0,
    labels_of: dict | None = None,
    min_duration: float = 0.0,
    lines: np.ndarray | None = None,
    dropped: list[tuple[str, str, int]] | None = None,
) -> list[Track]:
    """Group raw samples by id into tracks; a time gap above ``max_gap`` [s] splits a track
    (the pieces get ids ``<id>#1``, ``<id>#2``).

    ``lines`` (optional, shape (m,)): the file line of every sample; with a ``dropped`` list,
    every piece that yields no track is appended to it as ``(track id, reason, first line)``
    with reason :data:`TRACK_SINGLE_SAMPLE`, :data:`TRACK_TOO_SHORT` or ``"shorter than
    min_duration"`` (the first line is -1 without ``lines``).
    """
    out: list[Track] = []
    order = np.lexsort((t, ids))
    ids, t, xy = ids[order], t[order], xy[order]
    lines = np.full(len(t), -1) if lines is None else np.asarray(lines)[order]
    bounds = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    for seg_ids, seg_t, seg_xy, seg_ln in zip(
        np.split(ids, bounds), np.split(t, bounds), np.split(xy, bounds), np.split(lines, bounds), strict=True
    ):
        if len(seg_t) == 0:
            continue
        pid = seg_ids[0]
        name = _fmt_id(pid)
        gaps = np.flatnonzero(np.diff(seg_t) > max_gap) + 1
        pieces = list(zip(np.split(seg_t, gaps), np.split(seg_xy, gaps), np.split(seg_ln, gaps), strict=True))
        for j, (pt, pxy, pln) in enumerate(pieces):
            tid = f"{prefix}/{name}" + (f"#{j + 1}" if len(pieces) > 1 else "")
            labels = tuple(labels_of.get(pid, ())) if labels_of else ()
            tr = make_track(
                tid,
                pt,
                pxy,
                ts=ts,
                velocity_window=velocity_window,
                dataset=dataset,
                clip=clip,
                labels=labels,
            )
            if tr is not None and tr.duration >= min_duration:
                out.append(tr)
            elif dropped is not None:
                reason = (
                    TRACK_SINGLE_SAMPLE
                    if len(np.unique(pt)) < 2
                    else TRACK_TOO_SHORT
                    if tr is None
                    else "shorter than min_duration"
                )
                dropped.append((tid, reason, int(pln.min())))
    return out


def _fmt_id(pid: object) -> str:
    if isinstance(pid, float | np.floating) and float(pid).is_integer():
        return str(int(pid))
    return str(pid)


# ---------------------------------------------------------------------------- data location
@overload
def data_root(required: Literal[True] = ...) -> Path: ...


@overload
def data_root(required: bool) -> Path | None: ...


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
    return Path(root) if root is not None else data_root()


def _need(path: Path) -> Path:
    if not path.exists():
        raise DataError(
            f"data file '{path}' does not exist (see {path.parent}/README.md or "
            "the dataset's README for the expected layout)"
        )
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
        raise DataError(
            f"data file '{path}' must have the columns {list(columns)} in its header, got {header}"
        ) from None
    try:
        data = np.loadtxt(path, delimiter=delimiter, skiprows=1, usecols=cols, ndmin=2)
    except ValueError as exc:
        raise DataError(f"data file '{path}' is malformed: {exc}") from None
    return data


# ---------------------------------------------------------------------------- DUT
def dut_offsets() -> dict[str, tuple[float, float]]:
    """Per-clip translation [m] from each clip's frame to the frame of clip 01 (the map's),
    shipped in ``dut_alignment.json``: ``p_map = p_clip + offset``."""
    data = json.loads((resources.files("prediction.evaluation") / "dut_alignment.json").read_text())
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
        out += split_tracks(
            a[:, 0],
            a[:, 1] / DUT_FPS,
            xy,
            prefix=f"dut/{clip}",
            ts=ts,
            velocity_window=velocity_window,
            dataset="dut",
            clip=clip,
            labels_of=labels,
            min_duration=min_duration,
        )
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


def estimate_dut_offsets(
    root: str | Path | None = None, *, reference: str = "intersection_01", pixels_per_metre: float = 20.0
) -> dict[str, tuple[float, float]]:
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
        im = im.resize(
            (round(w / ratio * pixels_per_metre), round(h / ratio * pixels_per_metre)),
            Image.Resampling.BILINEAR,
        )
        a = np.asarray(im, float)
        gy, gx = np.gradient(a - a.mean())
        g = np.hypot(gx, gy) * np.outer(np.hanning(a.shape[0]), np.hanning(a.shape[1]))
        out = np.zeros((size, size))
        out[: a.shape[0], : a.shape[1]] = g[:size, :size]
        return np.fft.fft2(out)

    F_ref = prep(reference)
    offsets: dict[str, tuple[float, float]] = {}
    for clip in DUT_CLIPS:
        R = F_ref * np.conj(prep(clip))
        r = np.fft.ifft2(R / (np.abs(R) + 1e-9)).real
        iy, ix = np.unravel_index(int(np.argmax(r)), r.shape)
        iy = iy - size if iy > size // 2 else iy
        ix = ix - size if ix > size // 2 else ix
        offsets[clip] = (float(ix) / pixels_per_metre, float(iy) / pixels_per_metre)
    return offsets


def dut_background(
    clip: str, root: str | Path | None = None, *, align: bool = True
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
def load_citr(
    root: str | Path | None = None,
    *,
    scenarios: Iterable[str] | None = None,
    ts: float = 0.1,
    velocity_window: float = 0.4,
) -> list[Track]:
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
            out += split_tracks(
                a[:, 0],
                a[:, 1] / CITR_FPS,
                a[:, 2:4],
                prefix=f"citr/{clip}",
                ts=ts,
                velocity_window=velocity_window,
                dataset="citr",
                clip=clip,
                labels_of={p: (folder.name,) for p in np.unique(a[:, 0])},
            )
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
        raise DataError(f"data file '{path}' must have 4 columns (frame, id, x, y), got {a.shape[1]}")
    return a


def eth_ucy_path(name: str, split: str = "all_data", root: str | Path | None = None) -> Path:
    """Path of a benchmark file: ``split`` is ``"all_data"``, ``"train"`` or ``"val"``."""
    base = _root(root) / "eth_ucy" / "benchmark" / split
    suffix = "" if split == "all_data" else f"_{split}"
    return base / f"{name}{suffix}.txt"


def load_eth_ucy(
    root: str | Path | None = None,
    *,
    files: Iterable[str] | None = None,
    split: str = "all_data",
    ts: float = 0.1,
    velocity_window: float = 0.4,
    physical_time: bool = True,
) -> list[Track]:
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
        out += split_tracks(
            a[:, 1],
            a[:, 0] / 10.0 * dt,
            a[:, 2:4],
            prefix=f"eth_ucy/{name}",
            ts=ts,
            velocity_window=velocity_window,
            dataset="eth_ucy",
            clip=name,
            max_gap=1.5 * dt + 1e-6,
        )
    return out


def eth_ucy_windows(
    name: str,
    split: str = "all_data",
    root: str | Path | None = None,
    *,
    protocol: str = "schoeller",
    obs_len: int = 8,
    pred_len: int = 12,
    min_len: int = 10,
    min_ped: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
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
                chunk = p[s : s + seq_len]
                w[: len(chunk)] = chunk
                wins.append(w)
    elif protocol == "sgan":
        frames = np.unique(a[:, 0])
        by_frame = [a[a[:, 0] == f] for f in frames]
        for i in range(len(frames) - seq_len + 1):
            chunk = np.concatenate(by_frame[i : i + seq_len])
            win_frames = frames[i : i + seq_len]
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
def load_vru(
    root: str | Path | None = None,
    *,
    categories: Iterable[str] | None = None,
    ts: float = 0.1,
    velocity_window: float = 0.4,
) -> list[Track]:
    """VRU pedestrians (50 Hz, one file per pedestrian, one metric frame; not synchronised).
    The category (``moving``, ``starting``, ``stopping``, ``waiting``) is the track's label."""
    base = _need(_root(root) / "vru" / "pedestrians")
    out: list[Track] = []
    for cat in categories if categories is not None else VRU_CATEGORIES:
        folder = _need(base / cat)
        for path in sorted(folder.glob("*.csv")):
            a = _read_numeric_csv(path, ["timestamp", "x", "y"])
            tr = make_track(
                f"vru/{cat}/{path.stem}",
                a[:, 0],
                a[:, 1:3],
                ts=ts,
                velocity_window=velocity_window,
                dataset="vru",
                clip=f"{cat}/{path.stem}",
                labels=(cat,),
            )
            if tr is not None:
                out.append(tr)
    return out


# ---------------------------------------------------------------------------- generic CSV
GENERIC_COLUMNS = ("track_id", "t", "x", "y")
"""Required columns of the generic CSV format.

A header row names at least these columns (any order; other columns are ignored except
``clip``), then one row per sample: ``track_id`` any string or number, ``t`` time [s] (any,
possibly irregular, sampling), ``x, y`` position [m] in the frame of the map file used with it.
Rows need not be sorted. An optional ``clip`` column groups tracks into recordings (default:
the file name's stem); track ids are ``csv/<clip>/<track_id>`` (``#1``, ``#2``... for pieces
split at time gaps above ``max_gap``). See ``docs/tracks_csv.md``."""
ROW_EMPTY_ID = "empty track_id"
ROW_BAD_TIME = "NaN, inf or empty time"
ROW_TIME_RANGE = "time out of range"
ROW_BAD_POSITION = "NaN, inf or empty position"
ROW_POSITION_RANGE = "position out of range"
ROW_CONFLICT = "duplicate timestamp with a different position"
ROW_DUPLICATE = "duplicate identical row"
ROW_REASONS = (
    ROW_EMPTY_ID,
    ROW_BAD_TIME,
    ROW_TIME_RANGE,
    ROW_BAD_POSITION,
    ROW_POSITION_RANGE,
    ROW_CONFLICT,
    ROW_DUPLICATE,
)
"""Why :func:`load_generic_csv` drops a row (in the order they are tested; a row gets the first
that applies): empty ``track_id``; NaN, inf or empty ``t``; ``|t| >`` :data:`MAX_ABS_TIME`;
NaN, inf or empty ``x`` or ``y``; ``|x|`` or ``|y| >`` :data:`MAX_ABS_POSITION`; samples of one
track sharing a timestamp: *all* of them when their positions differ (which one is right is
unknown), all but the first when they are identical. A dropped row is reported, never an
error."""
TRACK_SINGLE_SAMPLE = "single sample"
TRACK_TOO_SHORT = "too short"
TRACK_REASONS = (TRACK_SINGLE_SAMPLE, TRACK_TOO_SHORT)
"""Why a track (or a piece of a track split at a gap above ``max_gap``) is dropped: one
distinct time only, or samples spanning less than one step of the ``ts`` grid."""
MAX_LISTED = 10
"""Line numbers (and track ids) listed per drop reason in a :class:`LoadReport`."""
MAX_ABS_TIME = 1e10
"""Largest accepted ``|t|`` [s] (about 317 years: Unix times in seconds pass, in ms do not)."""
MAX_ABS_POSITION = 1e9
"""Largest accepted ``|x|``, ``|y|`` [m] (beyond any metric map frame on Earth)."""
SAME_TIME = 1e-9
"""Samples of one track closer in time than this [s] share a timestamp."""
SAME_POSITION = 1e-6
"""Samples sharing a timestamp are identical when their positions agree within this [m]."""
MS_STEP_FACTOR = 20.0
"""Whole-number times whose median step exceeds this many ``ts`` look like milliseconds."""


@dataclass(frozen=True)
class DroppedRows:
    """Rows of a tracks file dropped for one reason.

    Attributes
    ----------
    reason : str
        One of :data:`ROW_REASONS`.
    count : int
        Rows dropped for it.
    lines : tuple of int
        The first :data:`MAX_LISTED` of their line numbers (1-based; the header is line 1).
    """

    reason: str
    count: int
    lines: tuple[int, ...]


@dataclass(frozen=True)
class DroppedTracks:
    """Tracks (or pieces of tracks) dropped for one reason.

    Attributes
    ----------
    reason : str
        One of :data:`TRACK_REASONS`.
    count : int
        Tracks dropped for it.
    track_ids : tuple of str
        The first :data:`MAX_LISTED` of their ids (``csv/<clip>/<track_id>[#piece]``).
    lines : tuple of int
        The first line of each listed track in the file.
    """

    reason: str
    count: int
    track_ids: tuple[str, ...]
    lines: tuple[int, ...]


@dataclass(frozen=True)
class LoadReport:
    """What :func:`load_generic_csv_with_report` read, kept and dropped.

    Attributes
    ----------
    path : str
        The file.
    rows_read : int
        Data rows (non-blank lines after the header).
    rows_kept : int
        Rows that entered a track (``rows_read`` minus the dropped rows).
    row_drops : tuple of DroppedRows
        Dropped rows per reason (only reasons that occurred, in :data:`ROW_REASONS` order).
    tracks_kept : int
        Tracks returned.
    track_drops : tuple of DroppedTracks
        Dropped tracks per reason (only reasons that occurred).
    blank_lines : int
        Blank lines skipped (not rows).
    gaps_split : int
        Time gaps above ``max_gap`` that split a track into pieces.
    ts, max_gap : float
        The loader's sampling time and gap limit [s].
    """

    path: str
    rows_read: int
    rows_kept: int
    row_drops: tuple[DroppedRows, ...]
    tracks_kept: int
    track_drops: tuple[DroppedTracks, ...]
    blank_lines: int = 0
    gaps_split: int = 0
    ts: float = 0.1
    max_gap: float = 1.0

    @property
    def n_rows_dropped(self) -> int:
        """Rows dropped for any reason."""
        return sum(d.count for d in self.row_drops)

    @property
    def n_tracks_dropped(self) -> int:
        """Tracks dropped for any reason."""
        return sum(d.count for d in self.track_drops)

    def rows_dropped(self, reason: str) -> DroppedRows:
        """The rows dropped for ``reason`` (count 0 when none)."""
        return next((d for d in self.row_drops if d.reason == reason), DroppedRows(reason, 0, ()))

    def tracks_dropped(self, reason: str) -> DroppedTracks:
        """The tracks dropped for ``reason`` (count 0 when none)."""
        return next((d for d in self.track_drops if d.reason == reason), DroppedTracks(reason, 0, (), ()))

    def summary(self) -> str:
        """A few lines of text: counts, then one line per drop reason with line numbers."""
        head = (
            f"{Path(self.path).name}: {self.rows_read} data rows read, {self.rows_kept} kept, "
            f"{self.n_rows_dropped} dropped; {self.tracks_kept} tracks kept, "
            f"{self.n_tracks_dropped} dropped"
        )
        if self.blank_lines:
            head += f"; {self.blank_lines} blank lines skipped"
        if self.gaps_split:
            head += f"; {self.gaps_split} time gaps above max_gap = {self.max_gap:g} s split tracks"
        out = [head]
        for d in self.row_drops:
            out.append(f"  rows dropped ({d.reason}): {d.count}, {_listed('line', d.lines, d.count)}")
        for t in self.track_drops:
            shown = [f"{i} (line {ln})" for i, ln in zip(t.track_ids, t.lines, strict=True)]
            more = f" and {t.count - len(shown)} more" if t.count > len(shown) else ""
            out.append(f"  tracks dropped ({t.reason}): {t.count}, {', '.join(shown)}{more}")
        return "\n".join(out)

    def as_dict(self) -> dict:
        """JSON-ready fields (for a results file's metadata)."""
        return asdict(self)


def _listed(word: str, items: Sequence[int], count: int) -> str:
    text = f"{word}{'s' if count > 1 else ''} " + ", ".join(str(i) for i in items)
    return text + (f" and {count - len(items)} more" if count > len(items) else "")


def _error_with_report(message: str, report: LoadReport | None) -> DataError:
    """A :class:`DataError` carrying the load report as attribute ``report``."""
    exc = DataError(message)
    exc.report = report
    return exc


@dataclass
class _GenericRows:
    """Parsed cells of a generic CSV (one entry per non-blank data row)."""

    ids: np.ndarray
    clips: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    lines: np.ndarray
    blank_lines: int


def _read_text(path: Path) -> str:
    """The file as text (UTF-8, an optional byte-order mark removed)."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"data file '{path}' cannot be read: {exc.strerror or exc}") from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise DataError(
            f"data file '{path}' line {line}: expected UTF-8 text, got the byte "
            f"{raw[exc.start : exc.start + 1]!r} (a binary or spreadsheet file?)"
        ) from None


def _generic_header(path: Path, header: list[str]) -> dict[str, int]:
    """Column index of ``track_id, t, x, y`` (and ``clip`` if present) in the header row."""
    header = [h.strip() for h in header]
    missing = [c for c in GENERIC_COLUMNS if c not in header]
    if missing:
        raise DataError(
            f"data file '{path}' line 1 (header) lacks the columns {missing}: the "
            f"generic format needs a header with {','.join(GENERIC_COLUMNS)}, got "
            f"{header}"
        )
    wanted = (*GENERIC_COLUMNS, "clip")
    twice = [c for c in wanted if header.count(c) > 1]
    if twice:
        raise DataError(
            f"data file '{path}' line 1 (header) names the columns {twice} more than "
            f"once: expected each of {','.join(wanted)} at most once, got {header}"
        )
    return {c: header.index(c) for c in wanted if c in header}


def _number(cell: str) -> float | None:
    """A cell as a float: empty -> NaN (a missing value), not a number -> None."""
    s = cell.strip()
    if not s:
        return math.nan
    if "_" in s:  # float() accepts "1_000"; a tracks file does not
        return None
    try:
        return float(s)
    except ValueError:
        return None


def _read_generic_rows(path: Path) -> _GenericRows:
    """Header and data rows of a generic CSV; DataError (file, line, column) on cells that are
    not numbers, rows shorter than the header's columns, or invalid CSV."""
    import csv
    import io

    reader = csv.reader(io.StringIO(_read_text(path), newline=""))
    try:
        cols = _generic_header(path, next(reader))
    except StopIteration:
        raise DataError(
            f"data file '{path}' is empty (line 1): expected a header {','.join(GENERIC_COLUMNS)}"
        ) from None
    except csv.Error as exc:
        raise DataError(f"data file '{path}' line 1 (header) is not valid CSV: {exc}") from None
    need = max(cols.values()) + 1
    ids, clips, vals, lines, bad = [], [], [], [], []
    blank = 0
    while True:
        line = reader.line_num + 1
        try:
            row = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:
            raise DataError(f"data file '{path}' line {line} is not valid CSV: {exc}") from None
        if not any(c.strip() for c in row):
            blank += 1
            continue
        if len(row) < need:
            raise DataError(
                f"data file '{path}' line {line}: expected at least {need} cells "
                f"(columns {sorted(cols, key=cols.__getitem__)}), got {len(row)}: "
                f"{','.join(row)[:80]!r}"
            )
        v = [_number(row[cols[c]]) for c in ("t", "x", "y")]
        bad += [(line, c, row[cols[c]]) for c, x in zip("txy", v, strict=True) if x is None]
        ids.append(row[cols["track_id"]].strip())
        clips.append(row[cols["clip"]].strip() if "clip" in cols else path.stem)
        vals.append([math.nan if x is None else x for x in v])
        lines.append(line)
    if bad:
        line, col, cell = bad[0]
        unit = "time [s]" if col == "t" else "position [m]"
        more = f"; {len(bad) - 1} more cells are not numbers" if len(bad) > 1 else ""
        raise DataError(
            f"data file '{path}' line {line} column '{col}': expected a number "
            f"({unit}), got {cell[:40]!r}{more}"
        )
    a = np.array(vals, float).reshape(-1, 3)
    return _GenericRows(
        np.array(ids, dtype=str),
        np.array(clips, dtype=str),
        a[:, 0],
        a[:, 1],
        a[:, 2],
        np.array(lines, dtype=int),
        blank,
    )


def _drop_reasons(r: _GenericRows) -> np.ndarray:
    """Per row the first of :data:`ROW_REASONS` that applies ("" = kept), shape (n,)."""
    reason = np.full(len(r.t), "", dtype=object)

    def mark(mask: np.ndarray, why: str) -> None:
        reason[(reason == "") & mask] = why

    with np.errstate(invalid="ignore"):
        mark(r.ids == "", ROW_EMPTY_ID)
        mark(~np.isfinite(r.t), ROW_BAD_TIME)
        mark(np.abs(r.t) > MAX_ABS_TIME, ROW_TIME_RANGE)
        mark(~(np.isfinite(r.x) & np.isfinite(r.y)), ROW_BAD_POSITION)
        mark(np.maximum(np.abs(r.x), np.abs(r.y)) > MAX_ABS_POSITION, ROW_POSITION_RANGE)
    _mark_duplicates(r, reason)
    return reason


def _mark_duplicates(r: _GenericRows, reason: np.ndarray) -> None:
    """Among kept rows, samples of one track sharing a timestamp (within :data:`SAME_TIME`):
    all of them are dropped when their positions differ (which is right is unknown), all but
    the first (in time, then line order) when they are identical (within
    :data:`SAME_POSITION`)."""
    keep = np.flatnonzero(reason == "")
    if len(keep) < 2:
        return
    order = keep[np.lexsort((r.lines[keep], r.t[keep], r.ids[keep], r.clips[keep]))]
    c, i, t = r.clips[order], r.ids[order], r.t[order]
    same = np.zeros(len(order), bool)
    same[1:] = (c[1:] == c[:-1]) & (i[1:] == i[:-1]) & (np.diff(t) <= SAME_TIME)
    if not same.any():
        return
    starts = np.flatnonzero(~same)
    gid = np.cumsum(~same) - 1
    first = order[starts][gid]
    dev = np.maximum(np.abs(r.x[order] - r.x[first]), np.abs(r.y[order] - r.y[first]))
    conflict = (np.maximum.reduceat(dev, starts) > SAME_POSITION)[gid]
    size = np.diff(np.append(starts, len(order)))[gid]
    reason[order[(size > 1) & conflict]] = ROW_CONFLICT
    reason[order[same & ~conflict]] = ROW_DUPLICATE


def _time_steps(r: _GenericRows, kept: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steps [s] between consecutive kept samples of each track, and the file rows (indices)
    where each step starts and ends, shape (s,) and (s, 2)."""
    idx = np.flatnonzero(kept)
    order = idx[np.lexsort((r.t[idx], r.ids[idx], r.clips[idx]))]
    same = (r.clips[order][1:] == r.clips[order][:-1]) & (r.ids[order][1:] == r.ids[order][:-1])
    pairs = np.column_stack([order[:-1], order[1:]])[same]
    return r.t[pairs[:, 1]] - r.t[pairs[:, 0]], pairs


def _check_time_units(path: Path, r: _GenericRows, kept: np.ndarray, ts: float, report: LoadReport) -> None:
    """DataError when the kept times look like milliseconds: whole numbers whose median step
    is above ``MS_STEP_FACTOR * ts`` (2 s at ts = 0.1 s; real tracks are sampled at 1-50 Hz)."""
    steps, pairs = _time_steps(r, kept)
    if not steps.size:
        return
    med = float(np.median(steps))
    t = r.t[kept]
    if med <= MS_STEP_FACTOR * ts or not np.all(t == np.round(t)):
        return
    a, b = pairs[int(np.argmax(steps > MS_STEP_FACTOR * ts))]
    raise _error_with_report(
        f"data file '{path}' lines {r.lines[a]} and {r.lines[b]} (t = {r.t[a]:g} then "
        f"{r.t[b]:g}): times look like milliseconds (median step {med:.1f}); the t column must "
        f"be in seconds (divide it by 1000; expected steps of about ts = {ts:g} s)",
        report,
    )


def _generic_tracks(
    r: _GenericRows, kept: np.ndarray, *, ts: float, velocity_window: float, max_gap: float
) -> tuple[list[Track], list[tuple[str, str, int]]]:
    """Tracks of the kept rows (clip by clip, sorted) and the pieces that yield none."""
    out: list[Track] = []
    dropped: list[tuple[str, str, int]] = []
    for clip in sorted(set(r.clips[kept].tolist())):
        m = kept & (r.clips == clip)
        out += split_tracks(
            r.ids[m],
            r.t[m],
            np.column_stack([r.x[m], r.y[m]]),
            prefix=f"csv/{clip}",
            ts=ts,
            velocity_window=velocity_window,
            dataset="csv",
            clip=str(clip),
            max_gap=max_gap,
            lines=r.lines[m],
            dropped=dropped,
        )
    return out, dropped


def _make_report(
    path: Path,
    r: _GenericRows,
    reason: np.ndarray,
    n_tracks: int,
    dropped: list[tuple[str, str, int]],
    gaps: int,
    ts: float,
    max_gap: float,
) -> LoadReport:
    rows = []
    for why in ROW_REASONS:
        ln = np.sort(r.lines[reason == why])
        if ln.size:
            rows.append(DroppedRows(why, int(ln.size), tuple(int(v) for v in ln[:MAX_LISTED])))
    tracks = []
    for why in sorted({d[1] for d in dropped}, key=lambda w: (w not in TRACK_REASONS, w)):
        ds = sorted((d for d in dropped if d[1] == why), key=lambda d: d[2])
        tracks.append(
            DroppedTracks(
                why, len(ds), tuple(d[0] for d in ds[:MAX_LISTED]), tuple(d[2] for d in ds[:MAX_LISTED])
            )
        )
    return LoadReport(
        str(path),
        len(r.t),
        int((reason == "").sum()),
        tuple(rows),
        n_tracks,
        tuple(tracks),
        r.blank_lines,
        gaps,
        ts,
        max_gap,
    )


def load_generic_csv_with_report(
    path: str | Path, *, ts: float = 0.1, velocity_window: float = 0.4, max_gap: float = 1.0
) -> tuple[list[Track], LoadReport]:
    """User tracks in the generic CSV format, and a :class:`LoadReport` of what was dropped.

    Format (:data:`GENERIC_COLUMNS`, ``docs/tracks_csv.md``): a header naming at least the
    columns ``track_id,t,x,y`` (any order, optional ``clip``), one row per sample, ``t`` [s],
    ``x, y`` [m]; track ids ``csv/<clip>/<track_id>`` (``#1``, ``#2``... after gaps).

    Parameters
    ----------
    path : path
        The CSV file (read only, never written).
    ts : float
        Sampling time of the returned tracks [s].
    velocity_window : float
        Backward-difference window of the speed/heading estimate [s].
    max_gap : float
        A time gap above this [s] splits a track.

    Returns
    -------
    tracks : list of Track
        Every array finite.
    report : LoadReport
        Rows read, kept and dropped per reason (with line numbers), tracks kept and dropped.

    Raises
    ------
    DataError
        Missing or unreadable file, missing columns, a cell of ``t, x, y`` that is not a number
        (empty cells are missing values, not errors), a row with fewer cells than the header's
        columns, times that look like milliseconds, or no track left; the message names the
        file and the line (and column). Errors after the rows were read carry the report as
        attribute ``report``.
    ParameterError
        ``ts``, ``velocity_window`` or ``max_gap`` not finite and positive.

    Notes
    -----
    Dropped rows and tracks are reported, never an error: :data:`ROW_REASONS` and
    :data:`TRACK_REASONS` list why (a single distinct time, or samples spanning less than one
    ``ts`` step, drop a track).
    """
    ts = check_positive("ts", ts)
    velocity_window = check_positive("velocity_window", velocity_window)
    max_gap = check_positive("max_gap", max_gap)
    path = _need(Path(path))
    r = _read_generic_rows(path)
    reason = _drop_reasons(r)
    kept = reason == ""
    steps, _ = _time_steps(r, kept)
    gaps = int((steps > max_gap).sum())
    _check_rows(path, r, kept, _make_report(path, r, reason, 0, [], gaps, ts, max_gap))
    tracks, dropped = _generic_tracks(r, kept, ts=ts, velocity_window=velocity_window, max_gap=max_gap)
    report = _make_report(path, r, reason, len(tracks), dropped, gaps, ts, max_gap)
    if not tracks:
        raise _nothing_left(path, report, steps)
    return tracks, report


def _check_rows(path: Path, r: _GenericRows, kept: np.ndarray, report: LoadReport) -> None:
    """DataError carrying ``report`` for a file without data rows or with times in ms."""
    if not len(r.t):
        raise _error_with_report(
            f"data file '{path}' has no data rows after its header (line 1): nothing is left to load", report
        )
    _check_time_units(path, r, kept, report.ts, report)


def _nothing_left(path: Path, report: LoadReport, steps: np.ndarray) -> DataError:
    """The DataError of a file that yields no track (with the report's summary)."""
    hint = ""
    if steps.size and float(np.median(steps)) > report.max_gap:
        hint = (
            f"; the median step between samples, {float(np.median(steps)):g} s, is above "
            f"max_gap = {report.max_gap:g} s (is t in seconds?)"
        )
    return _error_with_report(
        f"data file '{path}': nothing is left to load: {report.rows_kept} of {report.rows_read} "
        f"data rows kept and no track has samples spanning one ts = {report.ts:g} s step "
        f"without a gap above max_gap = {report.max_gap:g} s{hint}\n{report.summary()}",
        report,
    )


def load_generic_csv(
    path: str | Path, *, ts: float = 0.1, velocity_window: float = 0.4, max_gap: float = 1.0
) -> list[Track]:
    """User tracks in the generic CSV format: :func:`load_generic_csv_with_report` without the
    report (same parameters, format and errors)."""
    return load_generic_csv_with_report(path, ts=ts, velocity_window=velocity_window, max_gap=max_gap)[0]


def load_dataset(name: str, root: str | Path | None = None, **kwargs) -> list[Track]:
    """Dispatch by name: ``"dut"``, ``"citr"``, ``"eth_ucy"``, ``"vru"``."""
    loaders: dict[str, Callable[..., list[Track]]] = {
        "dut": load_dut,
        "citr": load_citr,
        "eth_ucy": load_eth_ucy,
        "vru": load_vru,
    }
    if name not in loaders:
        raise DataError(
            f"unknown dataset '{name}': expected one of {sorted(loaders)} (or a "
            "generic CSV file via load_generic_csv)"
        )
    return loaders[name](root, **kwargs)
