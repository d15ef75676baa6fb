"""Walk graphs imported from real maps: lanelet2 maps and plain OpenStreetMap XML.

Public API::

    from prediction.map_import import import_lanelet2, import_osm, import_map
    graph = import_lanelet2("mapping_example.osm")              # explicit pedestrian elements
    roads = import_lanelet2("mapping_example.osm", use_explicit=False)  # sidewalks beside kerbs
    osm = import_osm("extract.osm", origin=(49.0, 8.4))
    save_map(graph, "imported.json")                             # prediction.maps, pedmpc-map/1

lanelet2 is optional and imported only inside the lanelet2 functions; :func:`lanelet2_available`
says whether it is installed. Frames: the lanelet2 import uses lanelet2's ``UtmProjector``
(UTM grid shifted to the origin), the OSM import a local transverse Mercator projection (x east,
y north, metres, origin at the given lat/lon); see :mod:`prediction.map_import.projection`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

from prediction.errors import MapError
from prediction.graph import WalkGraph
from prediction.map_import._optional import LANELET2_HINT, MissingExtraError, lanelet2_available
from prediction.map_import.builder import (
    BuildOptions,
    BuildResult,
    DroppedPart,
    ImportResult,
    MapImportWarning,
    Polyline,
    build_walk_graph,
)
from prediction.map_import.lanelet2_map import Lanelet2Options, import_lanelet2_result
from prediction.map_import.osm_map import DEFAULT_WIDTHS, import_osm_result, parse_width
from prediction.map_import.projection import GeoOrigin, LocalProjection, TransverseMercator

__all__ = [
    "import_lanelet2",
    "import_osm",
    "import_map",
    "lanelet2_available",
    "import_lanelet2_result",
    "import_osm_result",
    "Lanelet2Options",
    "BuildOptions",
    "BuildResult",
    "DroppedPart",
    "ImportResult",
    "MapImportWarning",
    "MissingExtraError",
    "Polyline",
    "build_walk_graph",
    "DEFAULT_WIDTHS",
    "parse_width",
    "GeoOrigin",
    "LocalProjection",
    "TransverseMercator",
    "LANELET2_HINT",
]

FORMATS = ("lanelet2", "osm")


def import_lanelet2(
    path: str | Path,
    *,
    origin: Any = None,
    use_explicit: bool = True,
    sidewalk_width: float = 2.0,
    sidewalk_offset: float | None = None,
    crosswalk_default_width: float = 3.0,
    name: str | None = None,
    keep: Literal["largest", "all"] = "largest",
    respect_one_way: bool = False,
    build: BuildOptions | None = None,
) -> WalkGraph:
    """Import a lanelet2 map (``.osm``) as a walk graph.

    Parameters
    ----------
    path : str or Path
        The lanelet2 ``.osm`` file.
    origin : (lat, lon), optional
        Projection origin [deg]. Default: the ``+lat_0/+lon_0`` of a ``<geoReference>``
        element, else the centre of ``<bounds>``, else the file's first node.
    use_explicit : bool
        Build from crosswalk/walkway lanelets, walkway areas and crossing markings (True), or
        from the curbstones and crossing markings alone (False). A map without explicit
        pedestrian elements uses the curbstones either way.
    sidewalk_width : float
        Width of the sidewalks beside curbstones [m].
    sidewalk_offset : float, optional
        Curbstone to sidewalk centre line [m]; default ``sidewalk_width / 2``.
    crosswalk_default_width : float
        Width of a crossing made from a single marking line [m].
    name : str, optional
        Graph name; default the file stem.
    keep : {"largest", "all"}
        Keep only the largest connected part (default; the others are reported in a
        :class:`MapImportWarning`) or all parts (a graph built with ``allow_disconnected``).
    respect_one_way : bool
        Use lanelet2's pedestrian traffic rules for the walking directions.
    build : BuildOptions, optional
        Tolerances of the graph builder [m] (``keep`` overrides its ``keep``).

    Returns
    -------
    WalkGraph
        Nodes ``N0000...`` in the projected frame [m], edges ``"A->B"`` of kind
        ``"crosswalk"`` or ``"sidewalk"``.

    Raises
    ------
    MissingExtraError
        lanelet2 is not installed (also an ``ImportError``).
    MapError
        Broken XML, no pedestrian elements and no curbstones, an unsupported projection or an
        origin out of range.
    """
    opts = Lanelet2Options(
        use_explicit=use_explicit,
        sidewalk_width=sidewalk_width,
        sidewalk_offset=sidewalk_offset,
        crosswalk_default_width=crosswalk_default_width,
        respect_one_way=respect_one_way,
        build=replace(build or BuildOptions(), keep=keep),
    )
    return import_lanelet2_result(path, origin=origin, options=opts, name=name).graph


def import_osm(
    path: str | Path,
    *,
    origin: Any = None,
    default_widths: Mapping[str, float] | None = None,
    name: str | None = None,
    include_paths: bool = True,
    keep: Literal["largest", "all"] = "largest",
    build: BuildOptions | None = None,
) -> WalkGraph:
    """Import the footways of a plain OpenStreetMap XML file as a walk graph (no lanelet2).

    Parameters
    ----------
    path : str or Path
        The ``.osm`` file.
    origin : (lat, lon), optional
        Origin of the local frame [deg] (x east, y north, metres); default the centre of
        ``<bounds>``, else of the nodes' bounding box.
    default_widths : mapping, optional
        Widths [m] by class overriding :data:`DEFAULT_WIDTHS` (``"sidewalk"``,
        ``"footway"``, ``"crosswalk"``, ``"pedestrian"``, ``"path"``, ``"steps"``) for ways
        without a readable ``width`` tag.
    name : str, optional
        Graph name; default the file stem.
    include_paths : bool
        Also ``highway=path`` and ``highway=steps``.
    keep : {"largest", "all"}
        As in :func:`import_lanelet2`.
    build : BuildOptions, optional
        Tolerances of the graph builder [m].

    Raises
    ------
    MapError
        Broken XML, no footways, a bad origin or width.
    """
    opts = replace(build or BuildOptions(), keep=keep)
    return import_osm_result(
        path,
        origin=origin,
        default_widths=default_widths,
        name=name,
        include_paths=include_paths,
        options=opts,
    ).graph


def import_map(path: str | Path, format: Literal["lanelet2", "osm"], **options: Any) -> WalkGraph:
    """Import a map file in the given format: ``"lanelet2"`` (:func:`import_lanelet2`) or
    ``"osm"`` (:func:`import_osm`); ``options`` go to that function.

    Raises
    ------
    MapError
        Unknown format (or the importer's errors).
    """
    if format == "lanelet2":
        return import_lanelet2(path, **options)
    if format == "osm":
        return import_osm(path, **options)
    raise MapError(f"unknown map format {format!r} for '{path}': expected one of {list(FORMATS)}")
