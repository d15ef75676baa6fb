"""Reading OpenStreetMap XML (``.osm``) with :mod:`xml.etree.ElementTree` (no network).

Both importers use it: the plain OSM import for everything, the lanelet2 import to check the
file and to find the origin (``<bounds>``, ``<geoReference>``, first node) before lanelet2
loads it.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from prediction.errors import DataError, MapError


@dataclass(frozen=True)
class OsmNode:
    """An OSM node: ``lat``, ``lon`` [deg] and its tags."""

    id: str
    lat: float
    lon: float
    tags: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class OsmWay:
    """An OSM way: the ids of its nodes in order and its tags."""

    id: str
    refs: tuple[str, ...]
    tags: dict[str, str] = field(default_factory=dict)


@dataclass
class OsmDocument:
    """The parts of an OSM XML file the importers use.

    Attributes
    ----------
    path : Path
    nodes : dict
        Node id -> :class:`OsmNode`, in file order.
    ways : dict
        Way id -> :class:`OsmWay`, in file order.
    bounds : tuple of float or None
        ``(minlat, minlon, maxlat, maxlon)`` [deg] of the ``<bounds>`` element.
    geo_reference : str or None
        Text of a ``<geoReference>`` element (a PROJ string), if any.
    n_relations : int
    """

    path: Path
    nodes: dict[str, OsmNode]
    ways: dict[str, OsmWay]
    bounds: tuple[float, float, float, float] | None = None
    geo_reference: str | None = None
    n_relations: int = 0


def _tags(elem: ET.Element) -> dict[str, str]:
    """The ``k -> v`` tags of an element."""
    return {t.get("k", ""): t.get("v", "") for t in elem.iter("tag")}


def _float(elem: ET.Element, key: str, path: Path, what: str) -> float:
    """A finite float attribute of an element, or a MapError naming the element."""
    raw = elem.get(key)
    try:
        if raw is None:
            raise ValueError(f"no '{key}' attribute")
        value = float(raw)
    except ValueError:
        raise MapError(f"'{path}': {what} needs a numeric '{key}' attribute, got {raw!r}") from None
    if not math.isfinite(value):
        raise MapError(f"'{path}': {what} has a non-finite '{key}' ({raw!r})")
    return value


def _parse_root(path: Path) -> ET.Element:
    """The ``<osm>`` root element of the file (DataError when missing, MapError when broken)."""
    if not path.is_file():
        raise DataError(f"map file '{path}' does not exist (expected an OpenStreetMap XML file)")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise MapError(f"'{path}' is not valid XML ({exc}); expected OpenStreetMap XML") from None
    if root.tag != "osm":
        raise MapError(
            f"'{path}': expected an OpenStreetMap XML file with root element <osm>, got <{root.tag}>"
        )
    return root


def _bounds(root: ET.Element, path: Path) -> tuple[float, float, float, float] | None:
    """``(minlat, minlon, maxlat, maxlon)`` [deg] of ``<bounds>``, or None."""
    b = root.find("bounds")
    if b is None:
        return None
    minlat, minlon, maxlat, maxlon = (
        _float(b, k, path, "<bounds>") for k in ("minlat", "minlon", "maxlat", "maxlon")
    )
    return minlat, minlon, maxlat, maxlon


def read_osm_xml(path: str | Path) -> OsmDocument:
    """Parse an OSM XML file.

    Raises
    ------
    DataError
        The file does not exist.
    MapError
        Broken XML (with line and column), a root other than ``<osm>``, a node without a
        numeric ``lat``/``lon`` or a way without an id (the element id is named).
    """
    path = Path(path)
    root = _parse_root(path)
    nodes: dict[str, OsmNode] = {}
    for n in root.iter("node"):
        nid = n.get("id")
        if nid is None:
            raise MapError(f"'{path}': a <node> has no 'id' attribute")
        what = f"node {nid}"
        nodes[nid] = OsmNode(nid, _float(n, "lat", path, what), _float(n, "lon", path, what), _tags(n))
    ways: dict[str, OsmWay] = {}
    for w in root.iter("way"):
        wid = w.get("id")
        if wid is None:
            raise MapError(f"'{path}': a <way> has no 'id' attribute")
        refs = tuple(nd.get("ref", "") for nd in w.iter("nd"))
        ways[wid] = OsmWay(wid, refs, _tags(w))
    geo = root.find("geoReference")
    geo_text = (geo.text or "").strip() if geo is not None else None
    return OsmDocument(
        path, nodes, ways, _bounds(root, path), geo_text or None, sum(1 for _ in root.iter("relation"))
    )
