"""Plain OpenStreetMap import (``prediction.map_import.import_osm``) on small synthetic files
written to ``tmp_path``: a four-way crossing with sidewalks and crossings, width tags, oneway, a
dropped far-away footway, bad files; the local projection; the JSON round trip; and the
missing-lanelet2 message (none of this needs lanelet2)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from xml.sax.saxutils import quoteattr

import numpy as np
import pytest

from prediction.errors import DataError, MapError
from prediction.map_import import (
    LANELET2_HINT,
    LocalProjection,
    MapImportWarning,
    MissingExtraError,
    import_lanelet2,
    import_map,
    import_osm,
    import_osm_result,
    parse_width,
)
from prediction.maps import map_from_dict, map_to_dict

pytestmark = pytest.mark.filterwarnings("ignore:.*unreadable width")  # the fixture's 'bogus' tag

ORIGIN = (49.0, 8.4)  # [deg] origin of the synthetic files
PROJ = LocalProjection(ORIGIN)
C = 4.0  # [m] sidewalk centre lines at x, y = +-C
ARM = 30.0  # [m] arm length


def osm_text(
    nodes: dict[str, tuple[float, float, dict]],
    ways: list[tuple[str, list[str], dict]],
    *,
    bounds: bool = True,
) -> str:
    """OSM XML of nodes given in the local frame [m] (converted with :data:`PROJ`) and ways."""
    lines = ["<?xml version='1.0' encoding='UTF-8'?>", "<osm version='0.6' generator='test'>"]
    if bounds:
        (s, w), (n, e) = (PROJ.inverse(-50.0, -50.0), PROJ.inverse(50.0, 50.0))
        lines.append(
            f"  <bounds minlat='{float(s):.9f}' minlon='{float(w):.9f}' "
            f"maxlat='{float(n):.9f}' maxlon='{float(e):.9f}'/>"
        )
    for nid, (x, y, tags) in nodes.items():
        lat, lon = PROJ.inverse(x, y)
        body = "".join(f"<tag k={quoteattr(k)} v={quoteattr(v)}/>" for k, v in tags.items())
        lines.append(f"  <node id='{nid}' lat='{float(lat):.11f}' lon='{float(lon):.11f}'>{body}</node>")
    for wid, refs, tags in ways:
        body = "".join(f"<nd ref='{r}'/>" for r in refs) + "".join(
            f"<tag k={quoteattr(k)} v={quoteattr(v)}/>" for k, v in tags.items()
        )
        lines.append(f"  <way id='{wid}'>{body}</way>")
    return "\n".join(lines + ["</osm>"]) + "\n"


def crossing_fixture() -> tuple[dict, list]:
    """Four L-shaped corner sidewalks, four crossings between the corners, the two roads, a
    oneway spur, a crossing node on the east road and a footway 200 m away."""
    nodes: dict[str, tuple[float, float, dict]] = {}
    ways: list[tuple[str, list[str], dict]] = []
    corners = {"sw": (-C, -C), "se": (C, -C), "ne": (C, C), "nw": (-C, C)}
    for k, (x, y) in corners.items():
        nodes[k] = (x, y, {})
        nodes[k + "_x"] = (math.copysign(ARM, x), y, {})  # arm end along x
        nodes[k + "_y"] = (x, math.copysign(ARM, y), {})  # arm end along y
        width = {"sw": "2,5", "se": "2.5 m", "ne": "2", "nw": "bogus"}[k]
        ways.append(
            (
                f"side_{k}",
                [k + "_x", k, k + "_y"],
                {"highway": "footway", "footway": "sidewalk", "width": width},
            )
        )
    for a, b, width in (("sw", "se", "3 m"), ("se", "ne", "3.5"), ("ne", "nw", "10'"), ("nw", "sw", "")):
        tags = {"highway": "footway", "footway": "crossing"}
        if width:
            tags["width"] = width
        ways.append((f"cross_{a}_{b}", [a, b], tags))
    nodes.update(
        {
            "rw": (-ARM, 0.0, {}),
            "re": (ARM, 0.0, {}),
            "rs": (0.0, -ARM, {}),
            "rn": (0.0, ARM, {}),
            "xnode": (20.0, 0.0, {"highway": "crossing", "crossing": "uncontrolled"}),
            "spur": (15.0, 15.0, {}),
            "far_a": (200.0, 200.0, {}),
            "far_b": (220.0, 200.0, {}),
        }
    )
    ways += [
        ("road_x", ["rw", "xnode", "re"], {"highway": "residential", "lanes": "2"}),
        ("road_y", ["rs", "rn"], {"highway": "residential"}),
        ("spur", ["ne", "spur"], {"highway": "path", "oneway": "yes"}),
        ("far", ["far_a", "far_b"], {"highway": "footway"}),
    ]
    return nodes, ways


@pytest.fixture()
def crossing_file(tmp_path):
    path = tmp_path / "crossing.osm"
    path.write_text(osm_text(*crossing_fixture()))
    return path


def _node_at(graph, x: float, y: float, tol: float = 1e-3) -> str:
    """Name of the node within ``tol`` [m] of ``(x, y)``."""
    names = [n.name for n in graph.nodes.values() if math.hypot(n.x - x, n.y - y) <= tol]
    assert len(names) == 1, f"expected one node at ({x}, {y}), got {names}"
    return names[0]


# ---------------------------------------------------------------------------- the crossing
def test_four_way_crossing_is_one_connected_graph_with_exact_corners(crossing_file):
    with pytest.warns(MapImportWarning, match="dropped 1 other parts"):
        graph = import_osm(crossing_file, origin=ORIGIN)
    assert len(graph.connected_parts()) == 1
    for x, y in ((-C, -C), (C, -C), (C, C), (-C, C)):
        _node_at(graph, x, y)
    kinds = {e.kind for e in graph.edges.values()}
    assert kinds == {"sidewalk", "crosswalk"}
    assert graph.distance_to_map([210.0, 200.0]) > 100.0  # the far footway was dropped


def test_crossings_have_kind_width_and_both_directions(crossing_file):
    with pytest.warns(MapImportWarning):
        graph = import_osm(crossing_file, origin=ORIGIN)
    sw, se, ne, nw = (_node_at(graph, x, y) for x, y in ((-C, -C), (C, -C), (C, C), (-C, C)))
    widths = {(sw, se): 3.0, (se, ne): 3.5, (ne, nw): 10 * 0.3048, (nw, sw): 3.0}  # last: default
    for (a, b), width in widths.items():
        for eid in (f"{a}->{b}", f"{b}->{a}"):
            e = graph.edge(eid)
            assert e.kind == "crosswalk"
            assert e.width == pytest.approx(width, abs=1e-9)
        assert graph.geometry(f"{a}->{b}").length == pytest.approx(2 * C, abs=1e-3)


def test_sidewalk_width_tags_and_unreadable_width_warns(crossing_file):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = import_osm_result(crossing_file, origin=ORIGIN)
    messages = [str(w.message) for w in caught]
    assert any("way side_nw has an unreadable width 'bogus'" in m for m in messages)
    graph = result.graph
    by_source = {src[0]: graph.edge(eid).width for eid, src in result.build.sources.items()}
    assert by_source["way side_sw"] == pytest.approx(2.5)
    assert by_source["way side_se"] == pytest.approx(2.5)
    assert by_source["way side_ne"] == pytest.approx(2.0)
    assert by_source["way side_nw"] == pytest.approx(2.0)  # the sidewalk default


def test_oneway_path_has_one_direction_only(crossing_file):
    with pytest.warns(MapImportWarning):
        graph = import_osm(crossing_file, origin=ORIGIN)
    ne, spur = _node_at(graph, C, C), _node_at(graph, 15.0, 15.0)
    assert f"{ne}->{spur}" in graph.edges
    assert f"{spur}->{ne}" not in graph.edges
    assert graph.edge(f"{ne}->{spur}").width == pytest.approx(1.5)  # the path default


def test_crossing_node_on_a_road_gives_a_joined_crossing(crossing_file):
    with pytest.warns(MapImportWarning):
        result = import_osm_result(crossing_file, origin=ORIGIN)
    graph = result.graph
    ids = [eid for eid, src in result.build.sources.items() if src == ("crossing node xnode",)]
    assert len(ids) == 2  # one strip, both directions
    g = graph.geometry(ids[0])
    assert g.length == pytest.approx(2 * 3.25, abs=1e-6)  # 2 lanes x 3.25 m, across the road
    assert abs(math.cos(g.heading)) == pytest.approx(0.0, abs=1e-6)
    assert result.counts["crossing_nodes"] == 1


def test_keep_all_keeps_the_far_footway_as_a_second_part(crossing_file):
    graph = import_osm(crossing_file, origin=ORIGIN, keep="all")
    assert len(graph.connected_parts()) == 2
    assert graph.distance_to_map([210.0, 200.0]) == 0.0


def test_default_origin_is_the_bounds_centre(crossing_file):
    with pytest.warns(MapImportWarning):
        result = import_osm_result(crossing_file)
    assert result.origin.source == "bounds"
    assert result.origin.lat == pytest.approx(ORIGIN[0], abs=1e-6)
    assert result.origin.lon == pytest.approx(ORIGIN[1], abs=1e-6)
    _node_at(result.graph, -C, -C, tol=0.15)  # the bounds centre is within 0.1 m of ORIGIN


def test_default_widths_override_and_unknown_class(crossing_file):
    with pytest.warns(MapImportWarning):
        graph = import_osm(crossing_file, origin=ORIGIN, default_widths={"crosswalk": 4.0})
    sw, nw = _node_at(graph, -C, -C), _node_at(graph, -C, C)
    assert graph.edge(f"{nw}->{sw}").width == pytest.approx(4.0)
    with pytest.raises(MapError, match="unknown class 'zebra'"):
        import_osm(crossing_file, default_widths={"zebra": 3.0})


def test_the_same_file_gives_the_same_graph(crossing_file):
    with pytest.warns(MapImportWarning):
        a = import_osm(crossing_file, origin=ORIGIN)
    with pytest.warns(MapImportWarning):
        b = import_osm(crossing_file, origin=ORIGIN)
    assert a.nodes == b.nodes
    assert a.edges == b.edges


def test_json_round_trip_gives_an_equal_graph(crossing_file):
    with pytest.warns(MapImportWarning):
        graph = import_osm(crossing_file, origin=ORIGIN)
    data = json.loads(json.dumps(map_to_dict(graph)))
    back = map_from_dict(data)
    assert back.name == graph.name
    assert back.nodes == graph.nodes
    assert back.edges == graph.edges


def test_import_map_dispatches_and_rejects_unknown_formats(crossing_file):
    with pytest.warns(MapImportWarning):
        graph = import_map(crossing_file, "osm", origin=ORIGIN, name="x")
    assert graph.name == "x"
    with pytest.raises(MapError, match="unknown map format 'geojson'"):
        import_map(crossing_file, "geojson")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- bad files
def test_broken_xml_names_the_file(tmp_path):
    path = tmp_path / "broken.osm"
    path.write_text(osm_text(*crossing_fixture())[:-40])
    with pytest.raises(MapError, match=r"broken\.osm' is not valid XML"):
        import_osm(path)


def test_a_file_without_footways_is_refused(tmp_path):
    nodes = {"a": (0.0, 0.0, {}), "b": (50.0, 0.0, {})}
    path = tmp_path / "roads.osm"
    path.write_text(osm_text(nodes, [("r", ["a", "b"], {"highway": "residential"})]))
    with pytest.raises(MapError, match=r"roads\.osm' has no footways.*highway=\{'residential': 1\}"):
        import_osm(path)


def test_wrong_root_missing_file_and_bad_origin(tmp_path):
    path = tmp_path / "other.xml"
    path.write_text("<gpx></gpx>")
    with pytest.raises(MapError, match="root element <osm>, got <gpx>"):
        import_osm(path)
    with pytest.raises(DataError, match="does not exist"):
        import_osm(tmp_path / "nothing.osm")
    good = tmp_path / "c.osm"
    good.write_text(osm_text(*crossing_fixture()))
    with pytest.raises(MapError, match="origin out of range.*lat=95"):
        import_osm(good, origin=(95.0, 8.4))


def test_way_with_missing_nodes_warns_and_is_skipped(tmp_path):
    nodes = {"a": (0.0, 0.0, {}), "b": (10.0, 0.0, {}), "c": (10.0, 10.0, {})}
    ways = [("w1", ["a", "b", "c"], {"highway": "footway"}), ("w2", ["c", "ghost"], {"highway": "footway"})]
    path = tmp_path / "clipped.osm"
    path.write_text(osm_text(nodes, ways))
    with pytest.warns(MapImportWarning, match="way w2 refers to 1 nodes missing"):
        graph = import_osm(path, origin=ORIGIN)
    assert len(graph.edges) == 4  # w1's two strips, both directions


# ---------------------------------------------------------------------------- widths, projection
@pytest.mark.parametrize(
    ("raw", "metres"),
    [
        ("2", 2.0),
        ("2.5 m", 2.5),
        ("2.5m", 2.5),
        ("2,5", 2.5),
        ("80 cm", 0.8),
        ("3'", 0.9144),
        ("3'6\"", 3 * 0.3048 + 6 * 0.0254),
        ("10 ft", 3.048),
        (" 4 metres", 4.0),
    ],
)
def test_parse_width(raw, metres):
    assert parse_width(raw) == pytest.approx(metres)


@pytest.mark.parametrize("raw", ["wide", "", "2 m 3", "-1"])
def test_parse_width_rejects_unreadable_values(raw):
    assert parse_width(raw) is None


def test_local_projection_round_trip_over_a_few_km():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-3000.0, 3000.0, (2, 500))
    lat, lon = PROJ.inverse(x, y)
    x2, y2 = PROJ.forward(lat, lon)
    assert np.abs(x2 - x).max() < 1e-3 and np.abs(y2 - y).max() < 1e-3  # [m]
    lat2, lon2 = PROJ.inverse(x2, y2)
    assert np.abs(lat2 - lat).max() < 1e-6 and np.abs(lon2 - lon).max() < 1e-6  # [deg]
    assert PROJ.forward(*ORIGIN) == pytest.approx((0.0, 0.0), abs=1e-9)


def test_local_projection_scale_matches_the_ellipsoid_radii():
    """x east and y north in metres: a small step north / east has the length given by the
    meridian and prime-vertical radii of curvature of WGS84 (relative error < 1e-6)."""
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    phi = math.radians(ORIGIN[0])
    w = math.sqrt(1 - e2 * math.sin(phi) ** 2)
    meridian, prime = a * (1 - e2) / w**3, a / w
    d = 1e-4  # [deg]
    x_n, y_n = PROJ.forward(ORIGIN[0] + d, ORIGIN[1])
    x_e, y_e = PROJ.forward(ORIGIN[0], ORIGIN[1] + d)
    assert float(y_n) == pytest.approx(meridian * math.radians(d), rel=1e-6)
    assert float(x_e) == pytest.approx(prime * math.cos(phi) * math.radians(d), rel=1e-6)
    assert abs(float(x_n)) < 1e-6 and abs(float(y_e)) < 1e-3


# ---------------------------------------------------------------------------- without lanelet2
def test_missing_lanelet2_gives_the_install_hint(monkeypatch, crossing_file):
    monkeypatch.setitem(sys.modules, "lanelet2", None)
    from prediction.map_import import lanelet2_available

    assert not lanelet2_available()
    with pytest.raises(MissingExtraError, match=r"pip install 'pedmpc\[maps\]'") as info:
        import_lanelet2(crossing_file)
    assert isinstance(info.value, ImportError) and isinstance(info.value, MapError)
    assert LANELET2_HINT in str(info.value)


def test_osm_import_does_not_load_lanelet2(crossing_file):
    code = (
        "import sys, warnings; warnings.simplefilter('ignore'); import prediction; "
        "from prediction.map_import import import_osm; "
        f"g = import_osm({str(crossing_file)!r}); print('lanelet2' in sys.modules, len(g.edges))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded, n_edges = out.stdout.split()
    assert loaded == "False"
    assert int(n_edges) > 10


# ---------------------------------------------------------------------------- the graph builder
def _builder_lines():
    from prediction.map_import import Polyline

    t = np.linspace(0.0, np.pi / 2, 60)
    arc = np.column_stack([30 + 10 * np.cos(t), 10 * np.sin(t)])  # quarter circle, 60 vertices
    return [
        Polyline(np.array([[-10.0, 0.0], [10.0, 0.0]]), 2.0, source="h"),
        Polyline(np.array([[0.0, -10.0], [0.0, 10.0]]), 2.0, source="v"),
        Polyline(np.array([[5.0, 0.3], [5.0, 8.0]]), 2.0, source="t"),
        Polyline(np.array([[12.0, 0.0], [30.0, 0.0], [40.0, 0.0]]), 2.0, source="line"),
        Polyline(arc, 2.0, source="arc"),
        Polyline(np.array([[100.0, 0.0], [105.0, 0.0]]), 2.0, source="far"),
    ]


def test_builder_splits_crossings_and_t_junctions_and_joins_corners():
    from prediction.map_import import build_walk_graph

    with pytest.warns(MapImportWarning, match="dropped 1 other parts .* from far"):
        result = build_walk_graph(_builder_lines(), name="b")
    graph = result.graph
    centre, tee, gap_a, gap_b = (_node_at(graph, x, y) for x, y in ((0, 0), (5, 0), (10, 0), (12, 0)))
    assert len(graph.successors(f"{_node_at(graph, -10, 0)}->{centre}")) == 3  # the X crossing
    assert f"{tee}->{_node_at(graph, 5, 8)}" in graph.edges  # T end snapped onto the through strip
    assert result.sources[f"{gap_a}->{gap_b}"] == ("join",)  # the 2 m gap joined
    assert result.n_joins == 1
    assert len(result.dropped) == 1 and result.dropped[0].sources == ("far",)
    assert result.dropped[0].length == pytest.approx(5.0)


def test_builder_simplifies_curves_and_names_nodes_by_position():
    from prediction.map_import import build_walk_graph

    with pytest.warns(MapImportWarning):
        result = build_walk_graph(_builder_lines())
    arc = [e for e, s in result.sources.items() if s == ("arc",)]
    assert len(arc) == 2 * 4  # 60 vertices -> 4 strips (0.3 m tolerance), both directions
    names = sorted(result.graph.nodes)
    xy = [(round(result.graph.nodes[n].x, 3), round(result.graph.nodes[n].y, 3)) for n in names]
    assert names[0] == "N0000" and xy == sorted(xy)
    with pytest.warns(MapImportWarning):
        again = build_walk_graph(list(reversed(_builder_lines())))
    assert again.graph.nodes == result.graph.nodes
    assert set(again.graph.edges) == set(result.graph.edges)


def test_builder_rejects_bad_options_and_empty_input():
    from prediction.map_import import BuildOptions, Polyline, build_walk_graph

    with pytest.raises(MapError, match="snap_tol must be > 0"):
        build_walk_graph(_builder_lines(), options=BuildOptions(snap_tol=0.0))
    with pytest.raises(MapError, match="keep must be 'largest' or 'all'"):
        build_walk_graph(_builder_lines(), options=BuildOptions(keep="some"))  # type: ignore[arg-type]
    with pytest.raises(MapError, match="no walking line is long enough"):
        build_walk_graph([Polyline(np.array([[0.0, 0.0], [0.1, 0.0]]), 2.0)])


def test_plaza_area_becomes_a_strip_along_its_long_axis(tmp_path):
    corners = [(0.0, 0.0), (20.0, 0.0), (20.0, 6.0), (0.0, 6.0)]
    nodes = {f"p{i}": (x, y, {}) for i, (x, y) in enumerate(corners)}
    ways = [("plaza", ["p0", "p1", "p2", "p3", "p0"], {"highway": "pedestrian", "area": "yes"})]
    path = tmp_path / "plaza.osm"
    path.write_text(osm_text(nodes, ways))
    graph = import_osm(path, origin=ORIGIN)
    assert len(graph.edges) == 2
    e = next(iter(graph.edges.values()))
    g = graph.geometry(e.id)
    assert g.length == pytest.approx(20.0, abs=0.3)
    assert e.width == pytest.approx(6.0, abs=0.3)
    assert abs(math.sin(g.heading)) < 1e-2
    assert 0.5 * (g.p0[1] + g.p1[1]) == pytest.approx(3.0, abs=0.1)
