"""Built-in maps and the plain-text map file format.

Map file format (``pedmpc-map/1``), JSON or TOML with the same keys; the JSON Schema
``prediction/schemas/pedmpc-map-1.schema.json`` (:func:`map_schema`) is the exact definition and
every file is checked against it (unknown keys at any level are rejected, with the key named)::

    schema = "pedmpc-map/1"          # required
    name = "my_crossing"             # optional, defaults to the file stem
    description = "source, frame"    # optional free text
    allow_disconnected = false       # optional: accept several unconnected parts
    [defaults]                       # optional, applied to strips that omit a key
    width = 2.0                      # strip width [m], 0.1 to 50
    v_ref = 1.3                      # reference walking speed [m/s], 0.05 to 5
    kind = "sidewalk"                # "sidewalk" | "crosswalk" | any label
    bidirectional = true             # default of the strips' key
    [nodes]                          # node name -> [x, y] in metres, world frame
    A = [0.0, 0.0]
    B = [10.0, 0.0]
    [[strips]]                       # one walking strip between two nodes
    from = "A"
    to = "B"
    id = "A->B"                      # optional: id of the from->to edge (default "from->to")
    kind = "crosswalk"               # optional, as in [defaults]
    width = 3.0                      # optional
    v_ref = 1.4                      # optional
    bidirectional = true             # optional (default true): both "A->B" and "B->A"

``nodes`` may also be a list of objects, ``nodes = [{name = "A", x = 0.0, y = 0.0}, ...]``
(JSON: ``"nodes": [{"name": "A", "x": 0, "y": 0}]``). Every strip becomes the directed edge
``id`` (default ``"from->to"``), and the edge ``"to->from"`` when bidirectional.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from prediction.errors import DataError, MapError
from prediction.graph import DEFAULT_V_REF, Edge, Node, WalkGraph
from prediction.schema_check import check, load_schema
from prediction.validation import check_positive

SCHEMA = "pedmpc-map/1"


@dataclass(frozen=True)
class IntersectionGeometry:
    """A symmetric four-way intersection, origin at its centre, arms along the axes.

    Attributes
    ----------
    road_width : float
        Carriageway width of each arm, kerb to kerb [m].
    sidewalk_width : float
        Width of the sidewalks on both sides of each arm [m].
    arm_length : float
        Distance from the centre to the outer end of each arm's sidewalks [m].
    crosswalk_offset : float
        Distance [m] from the corner node, along the arm, to the zebra crossing's centre line;
        0 puts the crossings at the mouths of the arms (the paper's Fig. 3).
    crosswalk_width : float
        Width of the zebra crossings [m].
    v_ref : float
        Reference walking speed of every strip [m/s].
    """

    road_width: float = 5.0
    sidewalk_width: float = 2.0
    arm_length: float = 20.0
    crosswalk_offset: float = 0.0
    crosswalk_width: float = 2.0
    v_ref: float = DEFAULT_V_REF

    def __post_init__(self) -> None:
        for name in ("road_width", "sidewalk_width", "arm_length", "crosswalk_width", "v_ref"):
            check_positive(name, getattr(self, name))
        check_positive("crosswalk_offset", self.crosswalk_offset, allow_zero=True)
        if self.arm_length <= self.corner + self.crosswalk_offset + 1e-6:
            raise MapError(
                f"arm_length {self.arm_length} m must exceed the corner distance "
                f"{self.corner + self.crosswalk_offset:.2f} m (road/2 + sidewalk/2 + offset)"
            )

    @property
    def corner(self) -> float:
        """Coordinate of the sidewalk centre lines, ``road_width/2 + sidewalk_width/2`` [m]."""
        return 0.5 * (self.road_width + self.sidewalk_width)

    @property
    def kerb(self) -> float:
        """Coordinate of the kerbs, ``road_width/2`` [m]."""
        return 0.5 * self.road_width


# arm name -> (unit vector along the arm, unit vector to its "first" side)
_ARMS = {"S": ((0, -1), (-1, 0)), "E": ((1, 0), (0, -1)), "N": ((0, 1), (1, 0)), "W": ((-1, 0), (0, 1))}
_SIDE_NAMES = {"S": ("w", "e"), "E": ("s", "n"), "N": ("e", "w"), "W": ("n", "s")}
_CORNER_OF = {"sw", "se", "ne", "nw"}


def _corner_name(a: str, b: str) -> str:
    key = "".join(sorted((a.lower(), b.lower()), key=lambda c: "ns".find(c) if c in "ns" else 9))
    if key not in _CORNER_OF:
        raise AssertionError(key)  # internal: only called with one of n/s and one of e/w
    return "C_" + key


def four_way_intersection(
    geometry: IntersectionGeometry | None = None, *, name: str = "intersection"
) -> WalkGraph:
    """Build the walk graph of a four-way intersection.

    Nodes: corners ``C_sw, C_se, C_ne, C_nw`` at ``(+-c, +-c)`` with ``c = road/2 + sidewalk/2``;
    arm ends ``S_w, S_e, E_s, E_n, N_e, N_w, W_n, W_s`` (arm letter, side letter) at
    ``arm_length``; with a non-zero ``crosswalk_offset`` also the crossing ends ``X_S_w`` etc.
    Edges: both directions of every sidewalk strip and zebra crossing, ids ``"A->B"``.
    """
    g = geometry or IntersectionGeometry()
    c, L, o = g.corner, g.arm_length, g.crosswalk_offset
    nodes: dict[str, tuple[float, float]] = {}
    strips: list[tuple[str, str, str, float]] = []  # (a, b, kind, width)
    for arm, (along, side) in _ARMS.items():
        for sign, side_name in zip((1, -1), _SIDE_NAMES[arm], strict=True):
            arm_letter = {"S": "s", "N": "n", "E": "e", "W": "w"}[arm]
            corner = _corner_name(arm_letter, side_name)
            sx, sy = sign * side[0] * c, sign * side[1] * c
            end = f"{arm}_{side_name}"
            nodes[end] = (sx + along[0] * L, sy + along[1] * L)
            cx, cy = sx + along[0] * c, sy + along[1] * c
            nodes[corner] = (cx, cy)
            if o > 0:
                xn = f"X_{arm}_{side_name}"
                nodes[xn] = (cx + along[0] * o, cy + along[1] * o)
                strips += [
                    (corner, xn, "sidewalk", g.sidewalk_width),
                    (xn, end, "sidewalk", g.sidewalk_width),
                ]
            else:
                strips.append((corner, end, "sidewalk", g.sidewalk_width))
        a, b = _SIDE_NAMES[arm]
        if o > 0:
            strips.append((f"X_{arm}_{a}", f"X_{arm}_{b}", "crosswalk", g.crosswalk_width))
        else:
            al = {"S": "s", "N": "n", "E": "e", "W": "w"}[arm]
            strips.append((_corner_name(al, a), _corner_name(al, b), "crosswalk", g.crosswalk_width))
    node_objs = [Node(k, float(round(x, 9)), float(round(y, 9))) for k, (x, y) in nodes.items()]
    edges = []
    for a, b, kind, width in strips:
        edges.append(Edge(f"{a}->{b}", a, b, width, g.v_ref, kind))
        edges.append(Edge(f"{b}->{a}", b, a, width, g.v_ref, kind))
    return WalkGraph(node_objs, edges, name=name)


PAPER_GEOMETRY = IntersectionGeometry()
"""The paper's Fig. 3 intersection: sidewalk centre lines at x, y = +-3.5 m, 20 m arms."""

HIGHWAY_GEOMETRY = IntersectionGeometry(
    road_width=12.0, sidewalk_width=2.5, arm_length=45.0, crosswalk_offset=5.5, crosswalk_width=3.0
)
"""The highway-env scenarios' intersection (``intersection-v0``: two 4 m lanes per arm, plus a
2 m shoulder on each side so the corner sidewalks clear the right-turn lane): kerbs at +-6 m,
sidewalk centre lines at +-7.25 m, zebra crossings centred 12.75 m out, outside the turning box.
The single geometry definition of ``scenarios`` (see ``scenarios/geometry.py``)."""


def paper_intersection() -> WalkGraph:
    """The paper's scenario (Fig. 3/4): ``x0 = [-3.5, -10, 1, pi/2]`` walks north on the south
    arm's west sidewalk; the goal ``g = [10, 3.5]`` lies on the east arm's north sidewalk."""
    return four_way_intersection(PAPER_GEOMETRY, name="paper_intersection")


def highway_intersection() -> WalkGraph:
    """Walk graph of the intersection used by the highway-env scenarios."""
    return four_way_intersection(HIGHWAY_GEOMETRY, name="highway_intersection")


def _packaged(filename: str) -> Callable[[], WalkGraph]:
    def build() -> WalkGraph:
        return load_map(resources.files("prediction") / "map_files" / filename)

    return build


BUILTIN_MAPS: dict[str, Callable[[], WalkGraph]] = {
    "paper_intersection": paper_intersection,
    "highway_intersection": highway_intersection,
}


def register_packaged_maps() -> None:
    """Add every map file shipped in ``prediction/map_files`` to :data:`BUILTIN_MAPS`."""
    folder = resources.files("prediction") / "map_files"
    if not folder.is_dir():
        return
    for item in folder.iterdir():
        stem, dot, ext = item.name.rpartition(".")
        if dot and ext in ("json", "toml") and stem not in BUILTIN_MAPS:
            BUILTIN_MAPS[stem] = _packaged(item.name)


def builtin_map_names() -> list[str]:
    """Names accepted by :func:`get_map`."""
    register_packaged_maps()
    return sorted(BUILTIN_MAPS)


def get_map(name_or_path: str | Path) -> WalkGraph:
    """A built-in map by name, or a map file (``.json`` / ``.toml``) by path."""
    register_packaged_maps()
    key = str(name_or_path)
    if key in BUILTIN_MAPS:
        return BUILTIN_MAPS[key]()
    path = Path(key)
    if path.suffix in (".json", ".toml"):
        return load_map(path)
    raise MapError(
        f"unknown map '{key}': built-in maps are {builtin_map_names()}, or give a .json/.toml map file path"
    )


# ---------------------------------------------------------------------------- file format
def map_to_dict(graph: WalkGraph) -> dict[str, Any]:
    """The map-file dictionary of a graph (pairs of opposite edges become one bidirectional
    strip)."""
    edges = graph.edges
    done: set[str] = set()
    strips = []
    for eid, e in edges.items():
        if eid in done:
            continue
        rev = next(
            (
                r
                for r in edges.values()
                if r.start == e.end
                and r.end == e.start
                and r.width == e.width
                and r.v_ref == e.v_ref
                and r.kind == e.kind
                and r.id == f"{e.end}->{e.start}"
                and r.id not in done
            ),
            None,
        )
        done.add(eid)
        if rev is not None:
            done.add(rev.id)
        strip = {
            "from": e.start,
            "to": e.end,
            "kind": e.kind,
            "width": e.width,
            "v_ref": e.v_ref,
            "bidirectional": rev is not None,
        }
        if e.id != f"{e.start}->{e.end}":
            strip["id"] = e.id
        strips.append(strip)
    out: dict[str, Any] = {"schema": SCHEMA, "name": graph.name}
    if len(graph.connected_parts()) > 1:
        out["allow_disconnected"] = True
    out["nodes"] = {n.name: [n.x, n.y] for n in graph.nodes.values()}
    out["strips"] = strips
    return out


MAP_SCHEMA_FILE = "pedmpc-map-1.schema.json"
"""The JSON Schema of the map format, shipped in ``prediction/schemas``."""


def map_schema() -> dict[str, Any]:
    """The map format's JSON Schema (draft 2020-12) as a dictionary."""
    return load_schema(MAP_SCHEMA_FILE)


def _node_list(data: dict[str, Any]) -> list[Node]:
    raw = data["nodes"]
    if isinstance(raw, dict):
        return [Node(str(k), float(v[0]), float(v[1])) for k, v in raw.items()]
    return [Node(n["name"], float(n["x"]), float(n["y"])) for n in raw]


def map_from_dict(data: dict[str, Any], *, default_name: str = "map", source: str | None = None) -> WalkGraph:
    """Build a graph from a map-file dictionary (see the module docstring for the format).

    The dictionary is first checked against the shipped JSON Schema (:func:`map_schema`):
    unknown keys at any level, wrong types, non-finite numbers and out-of-range widths and
    speeds are rejected with the key named; then the graph itself is checked (nodes that
    exist, no duplicate edges, connected).

    Parameters
    ----------
    data : dict
        Parsed JSON/TOML.
    default_name : str
        Map name when ``data`` has none.
    source : str, optional
        The file it came from, for messages.

    Raises
    ------
    MapError
        Naming the file, the place (``strips[3].width``), what was expected and what was got.
    """
    if source:
        what = f"map file '{source}'"
    else:
        what = f"map '{data.get('name', default_name)}'" if isinstance(data, dict) else "map"
    check(data, map_schema(), what=what, error=MapError)
    name = str(data.get("name", default_name))
    defaults = {
        "width": 2.0,
        "v_ref": DEFAULT_V_REF,
        "kind": "sidewalk",
        "bidirectional": True,
        **data.get("defaults", {}),
    }
    nodes = _node_list(data)
    edges = []
    for s in data["strips"]:
        a, b = s["from"], s["to"]
        kw = {k: s.get(k, defaults[k]) for k in ("width", "v_ref", "kind", "bidirectional")}
        width, v_ref, kind = float(kw["width"]), float(kw["v_ref"]), str(kw["kind"])
        edges.append(Edge(s.get("id", f"{a}->{b}"), a, b, width, v_ref, kind))
        if kw["bidirectional"]:
            edges.append(Edge(f"{b}->{a}", b, a, width, v_ref, kind))
    try:
        return WalkGraph(
            nodes, edges, name=name, allow_disconnected=bool(data.get("allow_disconnected", False))
        )
    except MapError as exc:
        if source is None:
            raise
        raise MapError(f"{what}: {exc}") from None


def load_map(path: str | Path | Any) -> WalkGraph:
    """Read a map file (``.json`` or ``.toml``)."""
    p = Path(str(path))
    try:
        text = path.read_text() if hasattr(path, "read_text") else p.read_text()
    except FileNotFoundError:
        raise DataError(f"map file '{p}' does not exist") from None
    try:
        data = tomllib.loads(text) if p.suffix == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise MapError(f"map file '{p}' is not valid {p.suffix[1:].upper()}: {exc}") from None
    return map_from_dict(data, default_name=p.stem, source=str(p))


def save_map(graph: WalkGraph, path: str | Path) -> Path:
    """Write a graph as a map file; the format follows the suffix (``.json`` or ``.toml``)."""
    p = Path(path)
    data = map_to_dict(graph)
    if p.suffix == ".json":
        p.write_text(json.dumps(data, indent=2) + "\n")
    elif p.suffix == ".toml":
        p.write_text(_to_toml(data))
    else:
        raise MapError(f"map files end in .json or .toml, got '{p.name}'")
    return p


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if math.isfinite(v) else "nan"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v))


def _to_toml(data: dict[str, Any]) -> str:
    lines = [
        f"{k} = {_toml_value(data[k])}"
        for k in ("schema", "name", "description", "allow_disconnected")
        if k in data
    ]
    lines += ["", "[nodes]"]
    lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in data["nodes"].items()]
    for s in data["strips"]:
        lines += ["", "[[strips]]"] + [f"{k} = {_toml_value(v)}" for k, v in s.items()]
    return "\n".join(lines) + "\n"
