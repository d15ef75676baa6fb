"""Walk graphs from plain OpenStreetMap XML (no lanelet2, no network).

What becomes a strip:

* ways with ``highway=footway`` (``footway=sidewalk``, ``footway=crossing`` or any other),
  ``highway=pedestrian`` and, with ``include_paths`` (default), ``highway=path`` and
  ``highway=steps``; a closed ``highway=pedestrian|footway`` way with ``area=yes`` (a plaza)
  gives the centre lines of its skeleton;
* kind ``"crosswalk"`` for ``footway=crossing`` or any ``crossing=*`` tag on the way,
  ``"sidewalk"`` otherwise;
* nodes tagged ``highway=crossing`` or ``crossing=*`` that lie on a road way but on no
  footway: a crossing strip across the road at the node, as long as the road is wide (its
  ``width`` tag, else ``lanes`` x 3.25 m, else 6.5 m), as wide as the ``"crosswalk"`` default;
* width from the ``width`` tag (``"2"``, ``"2.5 m"``, ``"2,5"``, ``"80 cm"``, ``"3'"``,
  ``"3'6\\""``, ``"10 ft"``), else the default of the way's class (:data:`DEFAULT_WIDTHS`);
  an unreadable tag is reported in a warning and the default used;
* ``oneway=yes|true|1`` walkable only along the way, ``oneway=-1|reverse`` only against it.

Ways are cut at nodes they share with other selected ways, so junctions are exact.
Coordinates: :class:`~prediction.map_import.projection.LocalProjection` around the origin
(given, else the centre of ``<bounds>``, else the centre of the nodes' bounding box).
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from prediction.errors import MapError
from prediction.map_import.builder import (
    CROSSWALK,
    SIDEWALK,
    BuildOptions,
    ImportResult,
    Polyline,
    build_walk_graph,
    warn,
)
from prediction.map_import.osm_xml import OsmDocument, OsmWay, read_osm_xml
from prediction.map_import.projection import GeoOrigin, LocalProjection, check_origin
from prediction.map_import.skeleton import polygon_skeleton

DEFAULT_WIDTHS: dict[str, float] = {
    "sidewalk": 2.0,  # footway=sidewalk
    "footway": 2.0,  # other highway=footway
    "crosswalk": 3.0,  # footway=crossing, crossing=* ways and crossing nodes
    "pedestrian": 4.0,  # highway=pedestrian
    "path": 1.5,
    "steps": 1.5,
}
"""Default strip width [m] per way class, used when a way has no readable ``width`` tag."""

ROADS = {
    "motorway",
    "trunk",
    "primary",
    "secondary",
    "tertiary",
    "unclassified",
    "residential",
    "service",
    "living_street",
    "motorway_link",
    "trunk_link",
    "primary_link",
    "secondary_link",
    "tertiary_link",
    "road",
    "busway",
}
LANE_WIDTH = 3.25  # [m] per lane, for the length of crossings at crossing nodes
DEFAULT_ROAD_WIDTH = 6.5  # [m]
_FEET = re.compile(r"(\d+(?:\.\d+)?)\s*(?:'|ft|feet|foot)\s*(?:(\d+(?:\.\d+)?)\s*(?:\"|in|inch|inches))?")
_METRIC = re.compile(r"(\d+(?:\.\d+)?)\s*(m|meters?|metres?|cm)?")


def parse_width(raw: str) -> float | None:
    """Metres [m] of an OSM ``width`` value, or None when it cannot be read.

    ``"2"`` and ``"2.5 m"`` are metres, ``"2,5"`` uses a decimal comma, ``"80 cm"``
    centimetres, ``"3'"``/``"10 ft"`` feet and ``"3'6\\""`` feet and inches.
    """
    s = raw.strip().lower().replace(",", ".")
    m = _FEET.fullmatch(s)
    if m:
        return float(m.group(1)) * 0.3048 + float(m.group(2) or 0.0) * 0.0254
    m = _METRIC.fullmatch(s)
    if m:
        value = float(m.group(1))
        return value / 100.0 if m.group(2) == "cm" else value
    return None


def way_class(tags: Mapping[str, str], include_paths: bool = True) -> str | None:
    """The class (a key of :data:`DEFAULT_WIDTHS`, or ``"area"``) of a walkable way, or None."""
    hw = tags.get("highway", "")
    if hw in ("pedestrian", "footway") and tags.get("area") == "yes":
        return "area"
    crossing = tags.get("footway") == "crossing" or "crossing" in tags
    if hw == "footway":
        return "crosswalk" if crossing else ("sidewalk" if tags.get("footway") == "sidewalk" else "footway")
    if hw == "pedestrian":
        return "crosswalk" if crossing else "pedestrian"
    if hw in ("path", "steps") and include_paths:
        return "crosswalk" if crossing else hw
    return None


def _direction(tags: Mapping[str, str]) -> int:
    """+1 oneway along the way, -1 against it, 0 both ways."""
    v = tags.get("oneway", "no").strip().lower()
    return 1 if v in ("yes", "true", "1") else (-1 if v in ("-1", "reverse") else 0)


def _width(way: OsmWay, cls: str, widths: Mapping[str, float], path: Path) -> float:
    """Width [m] of a way: its ``width``/``est_width`` tag, else the class default."""
    raw = way.tags.get("width") or way.tags.get("est_width")
    if raw is None:
        return float(widths[cls])
    value = parse_width(raw)
    if value is None or not value > 0:
        warn(
            f"'{path}': way {way.id} has an unreadable width {raw!r} (expected e.g. '2', "
            f"'2.5 m', \"3'\"); using the {cls} default {widths[cls]} m"
        )
        return float(widths[cls])
    return value


def _origin(doc: OsmDocument, origin: Any) -> GeoOrigin:
    """The given origin, else the centre of ``<bounds>``, else of the nodes' bounding box."""
    where = f"'{doc.path}'"
    if origin is not None:
        return check_origin(origin, where=f"{where} (origin option)")
    if doc.bounds is not None:
        s, w, n, e = doc.bounds
        return check_origin(GeoOrigin((s + n) / 2, (w + e) / 2, "bounds"), where=where)
    if not doc.nodes:
        raise MapError(f"{where} has no <node> elements: expected OpenStreetMap XML with nodes")
    lat = np.array([n.lat for n in doc.nodes.values()])
    lon = np.array([n.lon for n in doc.nodes.values()])
    return check_origin(
        GeoOrigin(float(lat.min() + lat.max()) / 2, float(lon.min() + lon.max()) / 2, "node bounding box"),
        where=where,
    )


Selected = list[tuple[OsmWay, str, list[str]]]
"""``(way, class, resolved node ids)`` of the walkable ways."""


def _resolve(doc: OsmDocument, way: OsmWay) -> list[str]:
    """The way's node ids that exist in the file (missing ones are reported once per way)."""
    refs = [r for r in way.refs if r in doc.nodes]
    if len(refs) < len(way.refs):
        missing = [r for r in way.refs if r not in doc.nodes]
        warn(
            f"'{doc.path}': way {way.id} refers to {len(missing)} nodes missing from the "
            f"file ({', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''}); they are "
            "skipped"
        )
    return refs


def _selected(doc: OsmDocument, include_paths: bool) -> Selected:
    """``(way, class, node ids)`` of every walkable way with at least two known nodes."""
    out = []
    for way in doc.ways.values():
        cls = way_class(way.tags, include_paths)
        if cls is None:
            continue
        refs = _resolve(doc, way)
        if len(refs) >= 2:
            out.append((way, cls, refs))
    return out


def _pieces(refs: list[str], shared: set[str]) -> list[list[str]]:
    """A way's node ids cut at the nodes it shares with other ways."""
    pieces, cur = [], [refs[0]]
    for r in refs[1:]:
        cur.append(r)
        if r in shared:
            pieces.append(cur)
            cur = [r]
    if len(cur) >= 2:
        pieces.append(cur)
    return pieces


def _xy(doc: OsmDocument, proj: LocalProjection, refs: list[str]) -> np.ndarray:
    """Local ``(N, 2)`` positions [m] of node ids."""
    lat = np.array([doc.nodes[r].lat for r in refs])
    lon = np.array([doc.nodes[r].lon for r in refs])
    x, y = proj.forward(lat, lon)
    return np.column_stack([x, y])


def way_polylines(
    doc: OsmDocument, proj: LocalProjection, ways: Selected, widths: Mapping[str, float]
) -> list[Polyline]:
    """Polylines [m] of the selected walkable ways (plazas as skeleton centre lines)."""
    use = Counter(r for _, _, refs in ways for r in set(refs))
    shared = {r for r, c in use.items() if c > 1}
    out = []
    for way, cls, refs in ways:
        if cls == "area":
            for k, line in enumerate(polygon_skeleton(_xy(doc, proj, refs))):
                width = min(line.width, widths["pedestrian"] * 2)
                out.append(Polyline(line.points, width, SIDEWALK, True, f"way {way.id}#{k}"))
            continue
        width = _width(way, cls, widths, doc.path)
        kind = CROSSWALK if cls == "crosswalk" else SIDEWALK
        sense = _direction(way.tags)
        for piece in _pieces(refs, shared):
            xy = _xy(doc, proj, piece)
            if sense < 0:
                xy = xy[::-1]
            out.append(Polyline(xy, width, kind, sense == 0, f"way {way.id}"))
    return out


def _road_width(tags: Mapping[str, str]) -> float:
    """Kerb-to-kerb width [m] of a road way: ``width`` tag, else lanes x 3.25 m, else 6.5 m."""
    w = parse_width(tags["width"]) if "width" in tags else None
    if w:
        return w
    lanes = tags.get("lanes", "")
    return LANE_WIDTH * int(lanes) if lanes.isdigit() and int(lanes) > 0 else DEFAULT_ROAD_WIDTH


def crossing_node_polylines(
    doc: OsmDocument, proj: LocalProjection, ways: Selected, widths: Mapping[str, float]
) -> list[Polyline]:
    """Crossings across the road at crossing nodes that no selected way passes through."""
    on_foot = {r for _, _, refs in ways for r in refs}
    out = []
    for way in doc.ways.values():
        if way.tags.get("highway") not in ROADS:
            continue
        refs = [r for r in way.refs if r in doc.nodes]
        for i, r in enumerate(refs):
            tags = doc.nodes[r].tags
            if r in on_foot or not (tags.get("highway") == "crossing" or "crossing" in tags):
                continue
            xy = _xy(doc, proj, refs[max(0, i - 1) : i + 2])
            u = xy[-1] - xy[0]
            if len(xy) < 2 or np.hypot(*u) < 1e-6:
                continue
            n = np.array([-u[1], u[0]]) / np.hypot(*u)
            p = _xy(doc, proj, [r])[0]
            half = 0.5 * _road_width(way.tags) * n
            out.append(
                Polyline(
                    np.array([p - half, p + half]),
                    float(widths["crosswalk"]),
                    CROSSWALK,
                    True,
                    f"crossing node {r}",
                )
            )
            on_foot.add(r)
    return out


def _widths(default_widths: Mapping[str, float] | None) -> dict[str, float]:
    """The default widths [m] with the user's overrides, checked."""
    widths = dict(DEFAULT_WIDTHS)
    for k, v in (default_widths or {}).items():
        if k not in DEFAULT_WIDTHS:
            raise MapError(f"default_widths: unknown class {k!r}, expected one of {sorted(DEFAULT_WIDTHS)}")
        if not float(v) > 0:
            raise MapError(f"default_widths[{k!r}] must be > 0 m, got {v!r}")
        widths[k] = float(v)
    return widths


def import_osm_result(
    path: str | Path,
    *,
    origin: Any = None,
    default_widths: Mapping[str, float] | None = None,
    name: str | None = None,
    include_paths: bool = True,
    options: BuildOptions | None = None,
) -> ImportResult:
    """Import the footways of an OpenStreetMap XML file as a walk graph, with details (see
    the module docstring and :func:`prediction.map_import.import_osm`).

    Raises
    ------
    DataError
        The file does not exist.
    MapError
        Broken XML, no walkable ways, a bad origin or default width.
    """
    widths = _widths(default_widths)
    doc = read_osm_xml(path)
    o = _origin(doc, origin)
    proj = LocalProjection(o)
    ways = _selected(doc, include_paths)
    lines = way_polylines(doc, proj, ways, widths)
    if not lines:
        found = Counter(w.tags.get("highway", "(none)") for w in doc.ways.values())
        raise MapError(
            f"'{doc.path}' has no footways: expected ways tagged highway=footway, highway=pedestrian"
            f"{', highway=path/steps' if include_paths else ''} or footway=crossing; got {len(doc.ways)} "
            f"ways with highway={dict(found.most_common(5))}"
        )
    crossings = crossing_node_polylines(doc, proj, ways, widths)
    build = build_walk_graph(lines + crossings, name=name or doc.path.stem, options=options)
    counts = {
        "ways": len(doc.ways),
        "nodes": len(doc.nodes),
        "polylines": len(lines),
        "crossing_nodes": len(crossings),
    }
    return ImportResult(build, o, "osm", counts)
