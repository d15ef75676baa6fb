"""lanelet2 import (``prediction.map_import.import_lanelet2``): the Lanelet2 library's example map
(Karlsruhe; skipped when ``$PEDMPC_DATA/maps/lanelet2_example`` is absent) through both paths,
checked against lanelet2's own geometry, and small synthetic lanelet2 files for the road-only
path, the origin and the error messages. The whole module is skipped without lanelet2."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

lanelet2 = pytest.importorskip(
    "lanelet2", reason="lanelet2 is an optional extra (pip install 'pedmpc[maps]'); not installed"
)

from prediction.errors import MapError  # noqa: E402
from prediction.map_import import (  # noqa: E402
    BuildOptions,
    Lanelet2Options,
    MapImportWarning,
    TransverseMercator,
    import_lanelet2,
    import_lanelet2_result,
    lanelet2_available,
)
from prediction.map_import.geometry import points_segments_distance, polygon_area, resample  # noqa: E402
from prediction.map_import.lanelet2_map import load_lanelet2_map  # noqa: E402
from prediction.map_import.projection import utm_projector  # noqa: E402
from tests.conftest import data_root  # noqa: E402

EXAMPLE = data_root() / "maps" / "lanelet2_example" / "mapping_example.osm"
ORIGIN = (49.0, 8.4)  # [deg] origin of the synthetic files
LENGTH_TOL = 0.05  # relative: strip length vs lanelet2's centre-line length
WIDTH_TOL = 0.05  # relative: strip width vs polygon area / centre-line length
AGREE_DIST = 1.0  # [m] explicit centre points to the nearest curbstone-path centre line


@pytest.fixture(scope="module")
def example():
    if not EXAMPLE.is_file():
        pytest.skip(f"the lanelet2 example map is not at {EXAMPLE} (set PEDMPC_DATA to the data dir)")
    return EXAMPLE


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MapImportWarning)
        return fn(*args, **kwargs)


@pytest.fixture(scope="module")
def lmap(example):
    return _quiet(load_lanelet2_map, example)[0]


@pytest.fixture(scope="module")
def explicit_all(example):
    return _quiet(import_lanelet2_result, example, options=Lanelet2Options(build=BuildOptions(keep="all")))


@pytest.fixture(scope="module")
def curbstone_all(example):
    opts = Lanelet2Options(use_explicit=False, build=BuildOptions(keep="all"))
    return _quiet(import_lanelet2_result, example, options=opts)


def _lanelets(lmap, subtype: str) -> list:
    return sorted((ll for ll in lmap.laneletLayer if ll.attributes["subtype"] == subtype), key=lambda x: x.id)


def _strips_of(result, source: str, *, prefix: bool = False) -> list[str]:
    """One edge id per strip (either direction) made from ``source`` (or any source starting
    with it)."""
    graph = result.graph
    ids = [
        e
        for e, src in result.build.sources.items()
        if (any(s.startswith(source) for s in src) if prefix else source in src)
    ]
    return [
        e
        for e in ids
        if graph.edge(e).start < graph.edge(e).end
        or f"{graph.edge(e).end}->{graph.edge(e).start}" not in graph.edges
    ]


def _centre_points(lmap, subtypes: tuple[str, ...], step: float = 1.0) -> np.ndarray:
    pts = [
        resample(np.array([[p.x, p.y] for p in ll.centerline]), step)
        for ll in lmap.laneletLayer
        if ll.attributes["subtype"] in subtypes
    ]
    return np.vstack(pts)


def _centreline_distance(graph, pts: np.ndarray, ids: list[str] | None = None) -> np.ndarray:
    """Distance [m] of each point to the nearest centre line of the edges ``ids`` (all)."""
    ids = graph.edge_ids if ids is None else ids
    a = np.array([graph.geometry(e).p0 for e in ids])
    b = np.array([graph.geometry(e).p1 for e in ids])
    return points_segments_distance(pts, a, b)[0].min(axis=1)


# ---------------------------------------------------------------------------- the example map
def test_default_import_is_connected_and_reports_the_dropped_parts(example):
    with pytest.warns(MapImportWarning, match="kept the largest connected part"):
        graph = import_lanelet2(example)
    assert len(graph.connected_parts()) == 1
    assert len(graph.nodes) >= 40
    kinds = [e.kind for e in graph.edges.values()]
    assert kinds.count("crosswalk") >= 8 and kinds.count("sidewalk") >= 40


def test_all_eight_crosswalks_match_lanelet2_geometry(lmap, explicit_all):
    crosswalks = _lanelets(lmap, "crosswalk")
    assert len(crosswalks) == 8
    graph = explicit_all.graph
    len_err, width_err = [], []
    for ll in crosswalks:
        ids = _strips_of(explicit_all, f"lanelet {ll.id}")
        assert ids, f"crosswalk lanelet {ll.id} has no strip"
        assert {graph.edge(e).kind for e in ids} == {"crosswalk"}
        centre_len = lanelet2.geometry.length2d(ll)
        mean_width = polygon_area(np.array([[p.x, p.y] for p in ll.polygon2d()])) / centre_len
        len_err.append(abs(sum(graph.geometry(e).length for e in ids) / centre_len - 1))
        width_err.append(abs(np.mean([graph.edge(e).width for e in ids]) / mean_width - 1))
    assert max(len_err) < LENGTH_TOL
    # 7 of 8 within 5 %; lanelet 45382 is a 3 m trapezoidal corner piece whose sampled bound
    # distance and area / length differ by 9 %
    assert sorted(width_err)[-2] < WIDTH_TOL
    assert max(width_err) < 2 * WIDTH_TOL


def test_walkway_lanelets_become_sidewalks_on_their_centre_lines(lmap, explicit_all):
    walkways = _lanelets(lmap, "walkway")
    assert len(walkways) == 2
    graph = explicit_all.graph
    for ll in walkways:
        ids = _strips_of(explicit_all, f"lanelet {ll.id}")
        assert {graph.edge(e).kind for e in ids} == {"sidewalk"}
        pts = resample(np.array([[p.x, p.y] for p in ll.centerline]), 1.0)
        assert _centreline_distance(graph, pts, ids).max() < 0.35  # Douglas-Peucker tolerance 0.3 m
        assert sum(graph.geometry(e).length for e in ids) == pytest.approx(
            lanelet2.geometry.length2d(ll), rel=LENGTH_TOL
        )


def test_walkway_areas_give_strips_inside_the_areas(lmap, explicit_all):
    from prediction.map_import.geometry import points_in_polygon

    areas = {
        a.id: np.array([[p.x, p.y] for p in a.outerBoundPolygon()])
        for a in lmap.areaLayer
        if a.attributes["subtype"] == "walkway"
    }
    assert len(areas) == 19
    graph = explicit_all.graph
    inside = []
    for eid, sources in explicit_all.build.sources.items():
        ids = {int(s.split()[1].split("#")[0]) for s in sources if s.startswith("area ") and "link" not in s}
        g = graph.geometry(eid)
        inside += [bool(points_in_polygon(0.5 * (g.p0 + g.p1), areas[i])[0]) for i in ids]
    assert len(inside) >= 2 * 19
    assert np.mean(inside) >= 0.95
    assert {
        graph.edge(e).kind
        for e, s in explicit_all.build.sources.items()
        if any(x.startswith("area ") for x in s)
    } == {"sidewalk"}


def test_curbstone_path_lands_on_the_explicit_elements(lmap, explicit_all, curbstone_all):
    """Ignoring the explicit elements, sidewalks beside the curbstones and crossings from the
    markings still cover the crosswalk and walkway lanelets: every centre point (every 1 m)
    within 1 m of a curbstone-path centre line (measured: median 0.2 m, max 0.6 m)."""
    assert curbstone_all.mode == "curbstone" and explicit_all.mode == "explicit"
    pts = _centre_points(lmap, ("crosswalk", "walkway"))
    assert len(pts) > 150
    dist = _centreline_distance(curbstone_all.graph, pts)
    assert np.mean(dist <= AGREE_DIST) >= 0.95
    assert np.median(dist) < 0.5
    on_strip = np.array([curbstone_all.graph.distance_to_map(p) for p in pts])
    assert np.mean(on_strip == 0.0) >= 0.95
    assert len(curbstone_all.graph.nodes) > 2 * len(explicit_all.graph.nodes)


def test_curbstone_sidewalks_lie_outside_the_road(lmap, curbstone_all):
    """Sidewalk strips beside curbstones (not the joins) have their midpoints off the road
    lanelets (crossings and zebra refuges aside) for at least 90 % of the strips."""
    from prediction.map_import.lanelet2_map import RoadIndex

    roads = RoadIndex(lmap)
    graph = curbstone_all.graph
    ids = _strips_of(curbstone_all, "curbstone ", prefix=True)
    mids = [0.5 * (graph.geometry(e).p0 + graph.geometry(e).p1) for e in ids]
    assert len(mids) > 200
    assert np.mean([not roads.in_road(m) for m in mids]) >= 0.9


def test_example_origin_is_the_first_node(explicit_all):
    assert explicit_all.origin.source == "first node 38992"
    assert (explicit_all.origin.lat, explicit_all.origin.lon) == (49.00345654351, 8.42427590707)


# ---------------------------------------------------------------------------- projection
def test_utm_projector_round_trip_and_agreement_with_our_series():
    proj = utm_projector(ORIGIN)
    utm = TransverseMercator(9.0, k0=0.9996, false_easting=500000.0)  # zone 32
    x0, y0 = utm.forward(*ORIGIN)
    rng = np.random.default_rng(1)
    lat = ORIGIN[0] + rng.uniform(-0.03, 0.03, 50)
    lon = ORIGIN[1] + rng.uniform(-0.05, 0.05, 50)
    for la, lo in zip(lat, lon, strict=True):
        p = proj.forward(lanelet2.core.GPSPoint(float(la), float(lo), 0.0))
        back = proj.reverse(lanelet2.core.BasicPoint3d(p.x, p.y, 0.0))
        assert abs(back.lat - la) < 1e-6 and abs(back.lon - lo) < 1e-6  # [deg]
        again = proj.forward(back)
        assert math.hypot(again.x - p.x, again.y - p.y) < 1e-3  # [m]
        x, y = utm.forward(la, lo)
        assert math.hypot(float(x - x0) - p.x, float(y - y0) - p.y) < 1e-3  # [m]


def test_lanelet2_available():
    assert lanelet2_available()


# ---------------------------------------------------------------------------- synthetic files
def lanelet2_text(
    points: dict[int, tuple[float, float]],
    ways: dict[int, tuple[list[int], dict]],
    relations: dict[int, tuple[list[tuple[int, str]], dict]],
    *,
    extra: str = "",
) -> str:
    """lanelet2 OSM XML of points given in the UTM frame of :data:`ORIGIN` [m]."""
    proj = utm_projector(ORIGIN)
    out = ["<?xml version='1.0' encoding='UTF-8'?>", "<osm version='0.6' generator='test'>"]
    if extra:
        out.append(extra)
    for pid, (x, y) in points.items():
        g = proj.reverse(lanelet2.core.BasicPoint3d(x, y, 0.0))
        out.append(f"  <node id='{pid}' lat='{g.lat:.12f}' lon='{g.lon:.12f}'><tag k='ele' v='0'/></node>")
    for wid, (refs, tags) in ways.items():
        body = "".join(f"<nd ref='{r}'/>" for r in refs)
        body += "".join(f"<tag k='{k}' v='{v}'/>" for k, v in tags.items())
        out.append(f"  <way id='{wid}'>{body}</way>")
    for rid, (members, tags) in relations.items():
        body = "".join(f"<member type='way' ref='{r}' role='{role}'/>" for r, role in members)
        body += "".join(f"<tag k='{k}' v='{v}'/>" for k, v in tags.items())
        out.append(f"  <relation id='{rid}'>{body}</relation>")
    return "\n".join(out + ["</osm>"]) + "\n"


ROAD = {"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes"}


def straight_road(bound_type: str = "curbstone", zebra: bool = True, extra: str = "") -> str:
    """A 60 m road lanelet along +x between bounds at y = +-3.5 m, with a zebra crossing
    (two ``zebra_marking`` lines across the road at x = 28.5 and 31.5 m)."""
    points = {
        1: (0.0, 3.5),
        2: (60.0, 3.5),
        3: (0.0, -3.5),
        4: (60.0, -3.5),
        5: (28.5, -3.5),
        6: (28.5, 3.5),
        7: (31.5, -3.5),
        8: (31.5, 3.5),
    }
    ways = {
        10: ([1, 2], {"type": bound_type, "subtype": "high"}),
        11: ([3, 4], {"type": bound_type, "subtype": "high"}),
    }
    if zebra:
        ways |= {12: ([5, 6], {"type": "zebra_marking"}), 13: ([7, 8], {"type": "zebra_marking"})}
    return lanelet2_text(points, ways, {20: ([(10, "left"), (11, "right")], ROAD)}, extra=extra)


def test_road_only_map_puts_sidewalks_beside_the_kerbs_and_the_zebra_across(tmp_path):
    path = tmp_path / "road.osm"
    path.write_text(straight_road())
    with pytest.warns(MapImportWarning, match="no crosswalk/walkway lanelets"):
        result = import_lanelet2_result(path, origin=ORIGIN)
    graph = result.graph
    assert result.mode == "curbstone"
    assert len(graph.connected_parts()) == 1
    sidewalk_y = {
        round(abs(graph.nodes[e.start].y), 6)
        for e in graph.edges.values()
        if result.build.sources[e.id] != ("join",) and e.kind == "sidewalk"
    }
    assert sidewalk_y == {4.5}  # 1 m (half the 2 m width) beyond the kerbs, away from the road
    cross = [e for e in graph.edges.values() if e.kind == "crosswalk"]
    assert len(cross) == 2  # one strip, both directions
    g = graph.geometry(cross[0].id)
    assert g.length == pytest.approx(7.0, abs=1e-6)
    assert cross[0].width == pytest.approx(3.0, abs=1e-6)
    assert g.p0[0] == pytest.approx(30.0, abs=1e-6) and abs(math.sin(g.heading)) == pytest.approx(1.0)


def test_sidewalk_width_and_offset_options(tmp_path):
    path = tmp_path / "road.osm"
    path.write_text(straight_road())
    opts = Lanelet2Options(sidewalk_width=3.0, sidewalk_offset=2.0)
    result = _quiet(import_lanelet2_result, path, origin=ORIGIN, options=opts)
    graph = result.graph
    sidewalks = [graph.edge(e) for e in _strips_of(result, "curbstone ", prefix=True)]
    assert len(sidewalks) >= 2 and {e.width for e in sidewalks} == {3.0}
    assert {round(abs(graph.nodes[e.start].y), 6) for e in sidewalks} == {5.5}


def test_origin_from_bounds_and_from_geo_reference(tmp_path):
    (s, w), (n, e) = (ORIGIN[0] - 0.001, ORIGIN[1] - 0.002), (ORIGIN[0] + 0.001, ORIGIN[1] + 0.002)
    path = tmp_path / "bounds.osm"
    path.write_text(straight_road(extra=f"  <bounds minlat='{s}' minlon='{w}' maxlat='{n}' maxlon='{e}'/>"))
    result = _quiet(import_lanelet2_result, path)
    assert result.origin.source == "bounds"
    assert (result.origin.lat, result.origin.lon) == pytest.approx(ORIGIN, abs=1e-9)
    geo = "  <geoReference>+proj=utm +zone=32 +lat_0=49 +lon_0=8.4</geoReference>"
    path.write_text(straight_road(extra=geo))
    result = _quiet(import_lanelet2_result, path)
    assert result.origin.source == "geoReference"
    assert min(abs(nd.y) for nd in result.graph.nodes.values()) == pytest.approx(3.5, abs=1e-6)


def test_map_without_pedestrian_elements_or_curbstones_is_refused(tmp_path):
    path = tmp_path / "bare.osm"
    path.write_text(straight_road(bound_type="line_thin", zebra=False))
    with pytest.raises(MapError, match=r"bare\.osm' has no pedestrian elements .* and no curbstone"):
        import_lanelet2(path, origin=ORIGIN)


def test_broken_xml_names_the_file(tmp_path):
    path = tmp_path / "broken.osm"
    path.write_text(straight_road()[:-30])
    with pytest.raises(MapError, match=r"broken\.osm' is not valid XML"):
        import_lanelet2(path, origin=ORIGIN)


def test_unknown_projection_is_refused(tmp_path):
    path = tmp_path / "lcc.osm"
    path.write_text(straight_road(extra="  <geoReference>+proj=lcc +lat_1=49 +lon_0=8</geoReference>"))
    with pytest.raises(MapError, match=r"lcc\.osm': unsupported projection .*proj='lcc'"):
        import_lanelet2(path)
    path.write_text(straight_road(extra="  <geoReference>+proj=utm +zone=33</geoReference>"))
    with pytest.raises(MapError, match="declares UTM zone 33, but the origin .* lies in zone 32"):
        import_lanelet2(path, origin=ORIGIN)


@pytest.mark.parametrize(
    ("origin", "message"),
    [
        ((49.0, 200.0), "origin out of range"),
        ((85.0, 8.4), "outside the UTM grid"),
        ((float("nan"), 8.4), "must be finite"),
        (("north", 8.4), r"must be \(lat, lon\)"),
    ],
)
def test_bad_origins_are_refused(tmp_path, origin, message):
    path = tmp_path / "road.osm"
    path.write_text(straight_road())
    with pytest.raises(MapError, match=message):
        import_lanelet2(path, origin=origin)


def test_the_same_file_gives_the_same_graph(tmp_path):
    path = tmp_path / "road.osm"
    path.write_text(straight_road())
    a = _quiet(import_lanelet2, path, origin=ORIGIN)
    b = _quiet(import_lanelet2, path, origin=ORIGIN)
    assert a.nodes == b.nodes and a.edges == b.edges


def test_example_graph_json_round_trip(example):
    import json

    from prediction.maps import map_from_dict, map_to_dict

    graph = _quiet(import_lanelet2, example)
    back = map_from_dict(json.loads(json.dumps(map_to_dict(graph))))
    assert back.nodes == graph.nodes
    assert back.edges == graph.edges


def test_crosswalk_lanelet_one_way_only_with_respect_one_way(tmp_path):
    points = {5: (28.5, -3.5), 6: (28.5, 3.5), 7: (31.5, -3.5), 8: (31.5, 3.5)}
    ways = {12: ([5, 6], {"type": "zebra_marking"}), 13: ([7, 8], {"type": "zebra_marking"})}
    crosswalk = {"type": "lanelet", "subtype": "crosswalk", "location": "urban", "one_way": "yes"}
    path = tmp_path / "crosswalk.osm"
    path.write_text(lanelet2_text(points, ways, {20: ([(12, "left"), (13, "right")], crosswalk)}))
    both = import_lanelet2(path, origin=ORIGIN)
    assert len(both.edges) == 2 and {e.kind for e in both.edges.values()} == {"crosswalk"}
    one = import_lanelet2(path, origin=ORIGIN, respect_one_way=True)
    assert len(one.edges) == 1
    e = next(iter(one.edges.values()))
    assert one.nodes[e.end].y - one.nodes[e.start].y == pytest.approx(7.0, abs=1e-6)  # along +y
    assert e.width == pytest.approx(3.0, abs=1e-6)
