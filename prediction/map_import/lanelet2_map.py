"""Walk graphs from lanelet2 maps (``.osm`` in the lanelet2 tagging), through lanelet2 itself.

Two ways to find the walking strips:

**Explicit** (``use_explicit=True``, the default when the map has pedestrian elements):

* lanelets with ``subtype=crosswalk`` (kind ``"crosswalk"``) and ``subtype=walkway`` (kind
  ``"sidewalk"``): one polyline along lanelet2's centre line, width = mean distance between
  the left and right bounds (sampled every 0.5 m along the centre line);
* areas (multipolygons) with ``subtype=walkway``: the centre lines of the area's skeleton
  (:func:`~prediction.map_import.skeleton.polygon_skeleton`), width from the area;
* crossing markings (``zebra_marking``, ``zebra``, ``pedestrian_marking`` line strings) that
  are not already the bounds of, or inside, a crosswalk lanelet (see the road-only path).

**Road only** (``use_explicit=False``, or automatically when the map has no crosswalk/walkway
lanelets and no walkway areas):

* sidewalks beside every ``type=curbstone`` line string (any subtype), ``sidewalk_offset``
  from it on the side away from the road. The side is decided by probing points 1 m to
  either side every 2 m: the side with fewer points inside road lanelets (any lanelet that is
  not a crosswalk or walkway) gets the sidewalk. A curbstone with road on both sides (between
  two carriageways) is skipped; one with road on neither side gets the sidewalk on the side
  farther from the nearest road lanelet, or is skipped when no road lanelet is within 3 m;
* crossings from crossing markings. In lanelet2 maps a zebra or a signalled crossing is
  mapped as two marking line strings, one along each edge of the crossing, each running
  across the road from kerb to kerb (in the example map the ``pedestrian_marking`` pairs are
  exactly the left/right bounds of the crosswalk lanelets). So two parallel marking lines
  less than ``max_crossing_width`` apart make one crossing: the centre line half way between
  them, *along* the lines, as wide as their distance. A single unpaired line gives a crossing
  along it with ``crosswalk_default_width``. A closed marking (a zebra polygon) gives a
  crossing along the polygon's axis closer to perpendicular to the nearest road lanelet.

The polylines then go through :func:`~prediction.map_import.builder.build_walk_graph`; joins
that would run over a road lanelet (outside every crosswalk lanelet and crossing) are refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from prediction.errors import MapError
from prediction.map_import._optional import require_lanelet2
from prediction.map_import.builder import (
    CROSSWALK,
    SIDEWALK,
    BuildOptions,
    ImportResult,
    Polyline,
    build_walk_graph,
    warn,
)
from prediction.map_import.geometry import (
    axis_box,
    douglas_peucker,
    offset_polyline,
    point_segment_distance,
    points_in_polygon,
    points_segments_distance,
    polyline_length,
    resample,
)
from prediction.map_import.osm_xml import OsmDocument, read_osm_xml
from prediction.map_import.projection import GeoOrigin, check_origin, parse_proj_string, utm_projector
from prediction.map_import.skeleton import polygon_skeleton

CROSSING_MARKINGS = ("zebra_marking", "zebra", "pedestrian_marking")
PEDESTRIAN_SUBTYPES = ("crosswalk", "walkway")
PROBE = 1.0  # [m] distance of the side probes from a curbstone
PROBE_STEP = 2.0  # [m] spacing of the side probes along a curbstone
MAX_ROAD_GAP = 3.0  # [m] a curbstone farther than this from every road lanelet is skipped


@dataclass(frozen=True)
class Lanelet2Options:
    """Options of the lanelet2 import (lengths [m]).

    Attributes
    ----------
    use_explicit : bool
        Use crosswalk/walkway lanelets and walkway areas when the map has them.
    sidewalk_width : float
        Width of the sidewalks beside curbstones (road-only path).
    sidewalk_offset : float or None
        Distance from a curbstone to its sidewalk's centre line; None: ``sidewalk_width / 2``.
    crosswalk_default_width : float
        Width of a crossing made from a single marking line.
    max_crossing_width : float
        Two parallel marking lines farther apart than this are not one crossing.
    crossing_markings : tuple of str
        Line-string ``type`` values that mark a pedestrian crossing.
    respect_one_way : bool
        If True, crosswalk/walkway lanelets are walkable only in the directions lanelet2's
        pedestrian traffic rules (Germany) allow (``one_way=yes`` makes them one-way); by
        default every pedestrian strip is bidirectional.
    area_max_width : float
        Widest strip made from a walkway area (a wide plaza becomes a strip this wide along
        its skeleton).
    build : BuildOptions
        Tolerances of the graph builder.
    """

    use_explicit: bool = True
    sidewalk_width: float = 2.0
    sidewalk_offset: float | None = None
    crosswalk_default_width: float = 3.0
    max_crossing_width: float = 8.0
    crossing_markings: tuple[str, ...] = CROSSING_MARKINGS
    respect_one_way: bool = False
    area_max_width: float = 6.0
    build: BuildOptions = field(default_factory=BuildOptions)

    def check(self) -> Lanelet2Options:
        """Raise :class:`MapError` for a non-positive width or a negative offset."""
        for key in ("sidewalk_width", "crosswalk_default_width", "max_crossing_width", "area_max_width"):
            if not getattr(self, key) > 0:
                raise MapError(f"lanelet2 option {key} must be > 0 m, got {getattr(self, key)!r}")
        if self.sidewalk_offset is not None and not self.sidewalk_offset >= 0:
            raise MapError(f"lanelet2 option sidewalk_offset must be >= 0 m, got {self.sidewalk_offset!r}")
        return self

    @property
    def offset(self) -> float:
        """Curbstone to sidewalk centre line [m]."""
        return self.sidewalk_width / 2 if self.sidewalk_offset is None else self.sidewalk_offset


# ---------------------------------------------------------------------------- loading
def _utm_zone(lon: float) -> int:
    """Standard UTM zone number of a longitude [deg] (no Norway/Svalbard exceptions)."""
    return int(math.floor((lon + 180.0) / 6.0)) % 60 + 1


def _geo_reference_origin(doc: OsmDocument) -> GeoOrigin | None:
    """Origin declared by a ``<geoReference>`` PROJ string, after checking that lanelet2's UTM
    projection can honour it."""
    params = parse_proj_string(doc.geo_reference or "")
    proj = params.get("proj")
    if proj != "utm":
        raise MapError(
            f"'{doc.path}': unsupported projection '{doc.geo_reference}' in <geoReference>: the "
            "lanelet2 import projects with lanelet2's UtmProjector, so only '+proj=utm' (with "
            f"optional +lat_0/+lon_0 origin) is accepted, got proj={proj!r}"
        )
    if "lat_0" in params and "lon_0" in params:
        try:
            origin = (float(params["lat_0"]), float(params["lon_0"]))
        except ValueError:
            raise MapError(
                f"'{doc.path}': <geoReference> +lat_0/+lon_0 must be numbers, got "
                f"{params['lat_0']!r}, {params['lon_0']!r}"
            ) from None
        return check_origin(GeoOrigin(*origin, "geoReference"), where=f"'{doc.path}'", utm=True)
    return None


def _check_zone(doc: OsmDocument, origin: GeoOrigin) -> None:
    """Refuse a ``<geoReference>`` UTM zone that differs from the origin's zone."""
    zone = parse_proj_string(doc.geo_reference or "").get("zone")
    if zone and zone.isdigit() and int(zone) != _utm_zone(origin.lon):
        raise MapError(
            f"'{doc.path}': <geoReference> declares UTM zone {zone}, but the origin "
            f"({origin.lat:.6f}, {origin.lon:.6f}) lies in zone {_utm_zone(origin.lon)}; "
            "lanelet2's UtmProjector uses the origin's zone"
        )


def file_origin(doc: OsmDocument) -> GeoOrigin:
    """The origin a lanelet2 file implies: the ``+lat_0/+lon_0`` of a ``<geoReference>``
    element, else the centre of ``<bounds>``, else the first node of the file.

    Raises
    ------
    MapError
        An unsupported projection, an origin out of range, or a file without nodes.
    """
    where = f"'{doc.path}'"
    geo = _geo_reference_origin(doc) if doc.geo_reference else None
    if geo is not None:
        return geo
    if doc.bounds is not None:
        s, w, n, e = doc.bounds
        return check_origin(GeoOrigin((s + n) / 2, (w + e) / 2, "bounds"), where=where, utm=True)
    if not doc.nodes:
        raise MapError(f"{where} has no <node> elements: expected a lanelet2 map")
    first = next(iter(doc.nodes.values()))
    return check_origin(GeoOrigin(first.lat, first.lon, f"first node {first.id}"), where=where, utm=True)


def load_lanelet2_map(path: str | Path, origin: Any = None) -> tuple[Any, GeoOrigin]:
    """Load a lanelet2 map with lanelet2's ``UtmProjector``.

    Parameters
    ----------
    path : str or Path
    origin : (lat, lon) or GeoOrigin, optional
        Projection origin [deg]; default :func:`file_origin`.

    Returns
    -------
    lanelet_map : lanelet2.core.LaneletMap
    origin : GeoOrigin
    """
    doc = read_osm_xml(path)
    if doc.geo_reference:
        _geo_reference_origin(doc)  # reject an unsupported projection even with an origin given
    o = (
        check_origin(origin, where=f"'{doc.path}' (origin option)", utm=True)
        if origin is not None
        else file_origin(doc)
    )
    if doc.geo_reference:
        _check_zone(doc, o)
    lanelet2 = require_lanelet2()
    projector = utm_projector(o)
    try:
        lmap, errors = lanelet2.io.loadRobust(str(doc.path), projector)
    except RuntimeError as exc:
        raise MapError(f"lanelet2 could not load '{doc.path}': {exc}") from None
    if errors:
        shown = "; ".join(str(e) for e in errors[:3])
        warn(f"lanelet2 reported {len(errors)} problems loading '{doc.path}': {shown}")
    return lmap, o


# ---------------------------------------------------------------------------- helpers
def _xy(points: Any) -> np.ndarray:
    """``(N, 2)`` positions [m] of lanelet2 points."""
    return np.array([[p.x, p.y] for p in points], float).reshape(-1, 2)


def _attr(prim: Any, key: str) -> str:
    """A primitive's attribute as a string (empty when absent)."""
    return str(prim.attributes[key]) if key in prim.attributes else ""


class RoadIndex:
    """Which points lie on a road: every lanelet that is not a crosswalk or walkway.

    Parameters
    ----------
    lmap : lanelet2.core.LaneletMap
    """

    def __init__(self, lmap: Any) -> None:
        self._l2 = require_lanelet2()
        self._map = lmap
        self._ped = {ll.id for ll in lmap.laneletLayer if _attr(ll, "subtype") in PEDESTRIAN_SUBTYPES}
        self.crossing_rects: list[tuple[np.ndarray, np.ndarray, float]] = []

    def _point(self, p: np.ndarray) -> Any:
        """A lanelet2 ``BasicPoint2d`` of ``p`` [m]."""
        return self._l2.core.BasicPoint2d(float(p[0]), float(p[1]))

    def in_road(self, p: np.ndarray) -> bool:
        """True if ``p`` [m] lies in a road lanelet."""
        hits = self._l2.geometry.findWithin2d(self._map.laneletLayer, self._point(p), 0.0)
        return any(ll.id not in self._ped for _, ll in hits)

    def in_pedestrian(self, p: np.ndarray) -> bool:
        """True if ``p`` [m] lies in a crosswalk/walkway lanelet or a marked crossing."""
        hits = self._l2.geometry.findWithin2d(self._map.laneletLayer, self._point(p), 0.0)
        if any(ll.id in self._ped for _, ll in hits):
            return True
        return any(point_segment_distance(p, a, b)[0] <= w / 2 for a, b, w in self.crossing_rects)

    def road_distance(self, p: np.ndarray) -> float:
        """Distance [m] from ``p`` to the nearest road lanelet (inf when there is none near)."""
        near = self._l2.geometry.findNearest(self._map.laneletLayer, self._point(p), 8)
        dists = [d for d, ll in near if ll.id not in self._ped]
        return float(min(dists)) if dists else math.inf

    def blocked(self, p: np.ndarray, q: np.ndarray) -> bool:
        """A connector from ``p`` to ``q`` [m] is refused when a point of it (at 1/4, 1/2,
        3/4) lies on a road and not on a crosswalk or crossing."""
        for f in (0.25, 0.5, 0.75):
            m = p + f * (q - p)
            if self.in_road(m) and not self.in_pedestrian(m):
                return True
        return False


# ---------------------------------------------------------------------------- explicit path
def lanelet_width(ll: Any, spacing: float = 0.5) -> float:
    """Mean distance [m] between a lanelet's left and right bounds, sampled every ``spacing``
    [m] along lanelet2's centre line (``lanelet2.geometry.distance`` to each 2-d bound)."""
    l2 = require_lanelet2()
    geo = l2.geometry
    centre = geo.to2D(ll.centerline)
    left, right = geo.to2D(ll.leftBound), geo.to2D(ll.rightBound)
    length = geo.length(centre)
    n = max(3, int(math.ceil(length / spacing)) + 1)
    widths = []
    for s in np.linspace(0.0, length, n):
        p = geo.interpolatedPointAtDistance(centre, float(s))
        widths.append(geo.distance(p, left) + geo.distance(p, right))
    return float(np.mean(widths))


def _directions(ll: Any, rules: Any) -> tuple[bool, bool]:
    """(forward, backward) walkability of a lanelet under lanelet2's pedestrian rules."""
    fwd, bwd = bool(rules.canPass(ll)), bool(rules.canPass(ll.invert()))
    return (fwd, bwd) if (fwd or bwd) else (True, True)


def pedestrian_lanelets(lmap: Any, opts: Lanelet2Options) -> list[Polyline]:
    """Polylines of the crosswalk and walkway lanelets (lanelet2 centre lines)."""
    l2 = require_lanelet2()
    rules = None
    if opts.respect_one_way:
        tr = l2.traffic_rules
        rules = tr.create(tr.Locations.Germany, tr.Participants.Pedestrian)
    out = []
    for ll in sorted(lmap.laneletLayer, key=lambda x: x.id):
        subtype = _attr(ll, "subtype")
        if subtype not in PEDESTRIAN_SUBTYPES:
            continue
        pts = _xy(ll.centerline)
        fwd, bwd = _directions(ll, rules) if rules is not None else (True, True)
        if bwd and not fwd:
            pts, fwd, bwd = pts[::-1], True, False
        kind = CROSSWALK if subtype == "crosswalk" else SIDEWALK
        out.append(Polyline(pts, lanelet_width(ll), kind, fwd and bwd, f"lanelet {ll.id}"))
    return out


def walkway_areas(lmap: Any, max_width: float) -> list[tuple[np.ndarray, list[Polyline]]]:
    """Outline (N, 2) [m] and skeleton polylines of every area with ``subtype=walkway``
    (holes ignored), the polylines at most ``max_width`` [m] wide."""
    out = []
    for area in sorted(lmap.areaLayer, key=lambda x: x.id):
        if _attr(area, "subtype") != "walkway":
            continue
        ring = _xy(area.outerBoundPolygon())
        lines = [
            Polyline(line.points, min(line.width, max_width), SIDEWALK, True, f"area {area.id}#{k}")
            for k, line in enumerate(polygon_skeleton(ring))
        ]
        out.append((ring, lines))
    return out


def area_links(
    areas: list[tuple[np.ndarray, list[Polyline]]],
    others: list[Polyline],
    reach: float = 1.0,
    snap: float = 0.5,
) -> list[Polyline]:
    """Links from the ends of crosswalks and walkway lanelets that lie in (or within ``reach``
    [m] of) a walkway area to the nearest point of that area's skeleton, when it is more
    than ``snap`` [m] away: a crossing that ends anywhere on a plaza is connected to it."""
    out = []
    for ring, lines in areas:
        if not lines:
            continue
        a = np.vstack([ln.points[:-1] for ln in lines])
        b = np.vstack([ln.points[1:] for ln in lines])
        widths = np.concatenate([[ln.width] * (len(ln.points) - 1) for ln in lines])
        closed = np.vstack([ring, ring[:1]])
        for pl in others:
            for end in (pl.points[0], pl.points[-1]):
                edge = points_segments_distance(end, closed[:-1], closed[1:])[0].min()
                if not (points_in_polygon(end, ring)[0] or edge <= reach):
                    continue
                dist, t = points_segments_distance(end, a, b)
                k = int(np.argmin(dist[0]))
                if dist[0, k] > snap:
                    foot = a[k] + t[0, k] * (b[k] - a[k])
                    out.append(
                        Polyline(
                            np.array([end, foot]),
                            float(min(widths[k], pl.width)),
                            SIDEWALK,
                            True,
                            f"{lines[0].source.split('#')[0]} link",
                        )
                    )
    return out


# ---------------------------------------------------------------------------- markings
@dataclass(frozen=True)
class _Line:
    id: int
    xy: np.ndarray

    @property
    def chord(self) -> np.ndarray:
        """End point minus start point [m]."""
        return self.xy[-1] - self.xy[0]

    @property
    def mid(self) -> np.ndarray:
        """Midpoint of the chord [m]."""
        return 0.5 * (self.xy[0] + self.xy[-1])


def _marking_lines(lmap: Any, types: tuple[str, ...], skip: set[int]) -> tuple[list[_Line], list[_Line]]:
    """Open and closed marking line strings (closed ones and polygons are zebra outlines)."""
    open_: list[_Line] = []
    closed: list[_Line] = []
    for layer, polygons in ((lmap.lineStringLayer, False), (lmap.polygonLayer, True)):
        for ls in sorted(layer, key=lambda x: x.id):
            if _attr(ls, "type") not in types or ls.id in skip:
                continue
            xy = _xy(ls)
            if len(xy) < 2 or polyline_length(xy) < 0.5:
                continue
            is_ring = polygons or (len(xy) >= 4 and np.allclose(xy[0], xy[-1]))
            (closed if is_ring else open_).append(_Line(int(ls.id), xy))
    return open_, closed


def _pair_score(a: _Line, b: _Line, max_width: float) -> float | None:
    """Distance [m] between two marking lines if they can be the two edges of one crossing
    (parallel within 20 deg, overlapping along their length, 0.5 to ``max_width`` apart)."""
    ua, ub = a.chord / np.hypot(*a.chord), b.chord / np.hypot(*b.chord)
    if abs(float(ua @ ub)) < math.cos(math.radians(20.0)):
        return None
    d = b.mid - a.mid
    perp = abs(float(ua[0] * d[1] - ua[1] * d[0]))
    along = abs(float(ua @ d))
    if not 0.5 <= perp <= max_width or along > 0.5 * max(np.hypot(*a.chord), np.hypot(*b.chord)):
        return None
    return perp


def _pairs(lines: list[_Line], max_width: float) -> tuple[list[tuple[_Line, _Line]], list[_Line]]:
    """Greedy closest-first pairing of marking lines; returns pairs and the unpaired lines."""
    cands = []
    for i in range(len(lines)):
        for j in range(i + 1, len(lines)):
            s = _pair_score(lines[i], lines[j], max_width)
            if s is not None:
                cands.append((s, i, j))
    used: set[int] = set()
    pairs = []
    for _, i, j in sorted(cands):
        if i not in used and j not in used:
            used |= {i, j}
            pairs.append((lines[i], lines[j]))
    return pairs, [ln for k, ln in enumerate(lines) if k not in used]


def _midline(a: _Line, b: _Line, n: int = 12) -> tuple[np.ndarray, float]:
    """Centre line half way between two roughly parallel lines, and their mean distance [m]."""
    bxy = b.xy if float(a.chord @ b.chord) > 0 else b.xy[::-1]

    def at(xy: np.ndarray, f: np.ndarray) -> np.ndarray:
        """Points at the arc-length fractions ``f`` of a polyline."""
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
        return np.column_stack([np.interp(f * s[-1], s, xy[:, 0]), np.interp(f * s[-1], s, xy[:, 1])])

    f = np.linspace(0.0, 1.0, n)
    pa, pb = at(a.xy, f), at(bxy, f)
    da = points_segments_distance(pa, bxy[:-1], bxy[1:])[0].min(axis=1)
    db = points_segments_distance(pb, a.xy[:-1], a.xy[1:])[0].min(axis=1)
    return 0.5 * (pa + pb), float(0.5 * (np.median(da) + np.median(db)))


def _road_direction(lmap: Any, p: np.ndarray) -> np.ndarray | None:
    """Unit direction of the nearest road lanelet's centre line near ``p`` [m]."""
    l2 = require_lanelet2()
    near = l2.geometry.findNearest(lmap.laneletLayer, l2.core.BasicPoint2d(*map(float, p)), 4)
    for _, ll in near:
        if _attr(ll, "subtype") in PEDESTRIAN_SUBTYPES:
            continue
        c = _xy(ll.centerline)
        k = int(np.argmin(points_segments_distance(p, c[:-1], c[1:])[0][0]))
        u = c[k + 1] - c[k]
        return u / np.hypot(*u)
    return None


def _polygon_crossing(lmap: Any, line: _Line) -> tuple[np.ndarray, float]:
    """Centre line and width [m] of a closed zebra marking: along the box axis closer to
    perpendicular to the road (the long axis when no road lanelet is near)."""
    box = axis_box(line.xy)
    across = np.array([-box.axis[1], box.axis[0]])
    road = _road_direction(lmap, box.centre)
    if road is not None and abs(float(road @ box.axis)) > abs(float(road @ across)):
        half = 0.5 * box.breadth * across
        return np.array([box.centre - half, box.centre + half]), box.length
    return np.array(box.ends), box.breadth


def marking_crossings(lmap: Any, opts: Lanelet2Options, *, skip_covered: bool) -> list[Polyline]:
    """Crosswalk polylines from crossing markings (see the module docstring).

    Parameters
    ----------
    skip_covered : bool
        Leave out markings that bound a crosswalk lanelet, and crossings whose centre lies in
        one (the explicit path has them already).
    """
    skip: set[int] = set()
    cover: list[Any] = []
    if skip_covered:
        for ll in lmap.laneletLayer:
            if _attr(ll, "subtype") == "crosswalk":
                skip |= {int(ll.leftBound.id), int(ll.rightBound.id)}
                cover.append(ll)
    open_, closed = _marking_lines(lmap, tuple(opts.crossing_markings), skip)
    pairs, single = _pairs(open_, opts.max_crossing_width)
    out = []
    for a, b in pairs:
        centre, width = _midline(a, b)
        out.append(Polyline(centre, width, CROSSWALK, True, f"markings {a.id}+{b.id}"))
    for ln in single:
        out.append(Polyline(ln.xy, opts.crosswalk_default_width, CROSSWALK, True, f"marking {ln.id}"))
    for ln in closed:
        centre, width = _polygon_crossing(lmap, ln)
        out.append(Polyline(centre, width, CROSSWALK, True, f"marking {ln.id}"))
    if cover:
        out = [p for p in out if not _inside_any(lmap, p.points.mean(axis=0), cover)]
    return out


def _inside_any(lmap: Any, p: np.ndarray, lanelets: list[Any]) -> bool:
    """True if ``p`` [m] lies in one of the given lanelets."""
    l2 = require_lanelet2()
    ids = {ll.id for ll in lanelets}
    hits = l2.geometry.findWithin2d(lmap.laneletLayer, l2.core.BasicPoint2d(*map(float, p)), 0.0)
    return any(ll.id in ids for _, ll in hits)


# ---------------------------------------------------------------------------- road-only path
@dataclass(frozen=True)
class _Kerbs:
    """All curbstone segments: start ``a`` (K, 2), end ``b`` (K, 2) [m], owning curbstone."""

    a: np.ndarray
    b: np.ndarray
    owner: np.ndarray


def _ray_hit(p: np.ndarray, d: np.ndarray, kerbs: _Kerbs, own: int) -> float:
    """Distance [m] along the ray ``p + s d`` (s > 0.05) to the nearest other curbstone."""
    s = kerbs.b - kerbs.a
    q = kerbs.a - p
    den = d[0] * s[:, 1] - d[1] * s[:, 0]
    ok = (np.abs(den) > 1e-12) & (kerbs.owner != own)
    den = np.where(ok, den, 1.0)
    t = (q[:, 0] * s[:, 1] - q[:, 1] * s[:, 0]) / den
    u = (q[:, 0] * d[1] - q[:, 1] * d[0]) / den
    hit = ok & (t > 0.05) & (u >= 0) & (u <= 1)
    return float(t[hit].min()) if hit.any() else math.inf


def _side_by_kerbs(curb: np.ndarray, own: int, kerbs: _Kerbs) -> int:
    """Side of the sidewalk when no road lanelet is mapped near a curbstone: the road is the
    side where the opposite kerb lies 2.5 to 20 m away (median of three rays per side); 0
    (skip) when a kerb is nearer than 2.5 m (an island) or the sides cannot be told apart."""
    pts = resample(curb, max(polyline_length(curb) / 4, 1e-3))
    idx = [len(pts) // 4, len(pts) // 2, (3 * len(pts)) // 4]
    seg = np.diff(curb, axis=0)
    dist: dict[int, float] = {}
    for sign in (1, -1):
        hits = []
        for k in idx:
            p = pts[min(k, len(pts) - 1)]
            j = int(np.argmin(point_segment_distance_many(p, curb)))
            u = seg[j] / max(np.hypot(*seg[j]), 1e-12)
            hits.append(_ray_hit(p, sign * np.array([-u[1], u[0]]), kerbs, own))
        dist[sign] = float(np.median(hits))
    if min(dist.values()) < 2.5:
        return 0
    road = [s for s in (1, -1) if dist[s] <= 20.0]
    return -road[0] if len(road) == 1 else 0


def point_segment_distance_many(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distances [m] of a point to every segment of a polyline ``(N, 2)``."""
    return points_segments_distance(p, line[:-1], line[1:])[0][0]


def _side(curb: np.ndarray, roads: RoadIndex, own: int, kerbs: _Kerbs) -> int:
    """+1 (left of the curbstone's direction), -1 (right) or 0 (skip) for its sidewalk."""
    hits = {}
    probes = {}
    for sign in (1, -1):
        pts = resample(offset_polyline(curb, sign * PROBE), PROBE_STEP)
        pts = 0.5 * (pts[:-1] + pts[1:]) if len(pts) > 1 else pts
        probes[sign] = pts
        hits[sign] = sum(roads.in_road(p) for p in pts) / len(pts)
    if min(hits.values()) >= 0.5:
        return 0  # road on both sides: a kerb between carriageways
    if max(hits.values()) >= 0.2:
        return 1 if hits[1] < hits[-1] else -1
    mid = {s: probes[s][len(probes[s]) // 2] for s in (1, -1)}
    dist = {s: roads.road_distance(mid[s]) for s in (1, -1)}
    if min(dist.values()) > MAX_ROAD_GAP:
        return _side_by_kerbs(curb, own, kerbs)
    return 1 if dist[1] > dist[-1] else -1


def _curbstones(lmap: Any, min_length: float) -> tuple[list[tuple[int, np.ndarray]], _Kerbs]:
    """Simplified curbstone polylines ``(id, (N, 2))`` and all their segments."""
    curbs = []
    for ls in sorted(lmap.lineStringLayer, key=lambda x: x.id):
        if _attr(ls, "type") == "curbstone":
            xy = douglas_peucker(_xy(ls), 0.1)
            if len(xy) >= 2 and polyline_length(xy) >= min_length:
                curbs.append((int(ls.id), xy))
    a = np.vstack([c[:-1] for _, c in curbs]) if curbs else np.zeros((0, 2))
    b = np.vstack([c[1:] for _, c in curbs]) if curbs else np.zeros((0, 2))
    owner = np.concatenate([[i] * (len(c) - 1) for i, c in curbs]) if curbs else np.zeros(0, int)
    return curbs, _Kerbs(a, b, owner)


def curbstone_sidewalks(lmap: Any, opts: Lanelet2Options, roads: RoadIndex) -> tuple[list[Polyline], int]:
    """Sidewalk polylines beside the curbstones, and the number of curbstones skipped."""
    out, skipped = [], 0
    curbs, kerbs = _curbstones(lmap, opts.build.min_length)
    for cid, curb in curbs:
        side = _side(curb, roads, cid, kerbs)
        if side == 0:
            skipped += 1
            continue
        out.append(
            Polyline(
                offset_polyline(curb, side * opts.offset),
                opts.sidewalk_width,
                SIDEWALK,
                True,
                f"curbstone {cid}",
            )
        )
    return out, skipped


# ---------------------------------------------------------------------------- import
def element_counts(lmap: Any, markings: tuple[str, ...] = CROSSING_MARKINGS) -> dict[str, int]:
    """Numbers of the pedestrian-relevant elements of a lanelet2 map."""
    subtypes = [_attr(ll, "subtype") for ll in lmap.laneletLayer]
    types = [_attr(ls, "type") for ls in lmap.lineStringLayer]
    return {
        "lanelets": len(subtypes),
        "crosswalk_lanelets": subtypes.count("crosswalk"),
        "walkway_lanelets": subtypes.count("walkway"),
        "walkway_areas": sum(_attr(a, "subtype") == "walkway" for a in lmap.areaLayer),
        "curbstones": types.count("curbstone"),
        "crossing_markings": sum(t in markings for t in types),
    }


def _explicit(lmap: Any, opts: Lanelet2Options) -> list[Polyline]:
    """Polylines of the explicit path: pedestrian lanelets, markings, walkway areas and links."""
    linear = pedestrian_lanelets(lmap, opts) + marking_crossings(lmap, opts, skip_covered=True)
    areas = walkway_areas(lmap, opts.area_max_width)
    links = area_links(areas, linear, snap=opts.build.snap_tol)
    return linear + [pl for _, lines in areas for pl in lines] + links


def _road_only(lmap: Any, opts: Lanelet2Options, roads: RoadIndex, counts: dict[str, int]) -> list[Polyline]:
    """Polylines of the road-only path: curbstone sidewalks and marking crossings."""
    crossings = marking_crossings(lmap, opts, skip_covered=False)
    sidewalks, skipped = curbstone_sidewalks(lmap, opts, roads)
    counts["curbstones_skipped"] = skipped
    return sidewalks + crossings


def _choose_mode(path: Path, counts: dict[str, int], opts: Lanelet2Options) -> str:
    """``"explicit"`` or ``"curbstone"``; MapError when the map has neither."""
    explicit = counts["crosswalk_lanelets"] + counts["walkway_lanelets"] + counts["walkway_areas"]
    if explicit == 0 and counts["curbstones"] == 0:
        raise MapError(
            f"'{path}' has no pedestrian elements (expected lanelets with subtype crosswalk or "
            "walkway, or areas with subtype walkway) and no curbstone line strings (type=curbstone) "
            f"to put sidewalks beside; got {counts['lanelets']} lanelets, none of them usable"
        )
    if opts.use_explicit and explicit:
        return "explicit"
    if counts["curbstones"] == 0:
        raise MapError(
            f"'{path}': use_explicit=False needs curbstone line strings (type=curbstone), the map has none"
        )
    if opts.use_explicit:
        warn(
            f"'{path}' has no crosswalk/walkway lanelets or walkway areas: sidewalks are "
            "placed beside the curbstones instead"
        )
    return "curbstone"


def import_lanelet2_result(
    path: str | Path, *, origin: Any = None, options: Lanelet2Options | None = None, name: str | None = None
) -> ImportResult:
    """Import a lanelet2 map as a walk graph, with the details of how (see the module
    docstring and :func:`prediction.map_import.import_lanelet2`).

    Returns
    -------
    ImportResult
        Graph, build details (dropped parts, edge sources), origin, mode and element counts.
    """
    opts = (options or Lanelet2Options()).check()
    require_lanelet2()
    path = Path(path)
    lmap, o = load_lanelet2_map(path, origin)
    counts = element_counts(lmap, tuple(opts.crossing_markings))
    mode = _choose_mode(path, counts, opts)
    roads = RoadIndex(lmap)
    polylines = _explicit(lmap, opts) if mode == "explicit" else _road_only(lmap, opts, roads, counts)
    roads.crossing_rects = [
        (a, b, p.width)
        for p in polylines
        if p.kind == CROSSWALK
        for a, b in zip(p.points[:-1], p.points[1:], strict=True)
    ]
    build = build_walk_graph(polylines, name=name or path.stem, options=opts.build, blocked=roads.blocked)
    counts["polylines"] = len(polylines)
    return ImportResult(build, o, mode, counts)
