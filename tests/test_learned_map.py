"""Walk graphs learned from tracks alone (``prediction.learned_map``): synthetic corridors with a
known answer, determinism, directions, bad input, and the VRU data (skipped without it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prediction.errors import DataError, ParameterError
from prediction.evaluation.datasets import Track, data_root, make_track
from prediction.graph import Edge, Node, WalkGraph
from prediction.learned_map import MIN_MOVING_SAMPLES, learn_walk_graph, map_fit_report
from prediction.maps import load_map, map_to_dict, save_map

SPEED = 1.3  # [m/s] walking speed of the synthetic tracks
WIDTH = 3.0  # [m] true width of the synthetic corridors (offsets uniform across it)


def corridor(start, end, n, *, width=WIDTH, reverse_share=0.5, seed=0, prefix="c") -> list[Track]:
    """``n`` straight tracks from ``start`` to ``end`` [m] at :data:`SPEED`, lateral offsets
    spread evenly (stratified, seeded) across ``width``, the share ``reverse_share`` of them
    walking back, with 3 cm position noise."""
    rng = np.random.default_rng(seed)
    a0, b0 = np.asarray(start, float), np.asarray(end, float)
    u = (b0 - a0) / np.linalg.norm(b0 - a0)
    normal = np.array([-u[1], u[0]])
    offsets = rng.permutation((np.arange(n) + rng.uniform(size=n)) / n * width - width / 2)
    n_back = round(reverse_share * n)
    tracks = []
    for i, off in enumerate(offsets):
        a, b = a0 + off * normal, b0 + off * normal
        if i < n_back:
            a, b = b, a
        duration = np.linalg.norm(b - a) / SPEED
        t = np.arange(0.0, duration, 0.1)
        xy = a + np.outer(t / duration, b - a) + rng.normal(0.0, 0.03, (len(t), 2))
        tracks.append(make_track(f"{prefix}{i:03d}", t, xy))
    return tracks


@pytest.fixture(scope="module")
def plus_tracks() -> list[Track]:
    """Two 30 m corridors crossing at the origin (along x and along y), walked both ways."""
    return corridor((-15, 0), (15, 0), 60, seed=1, prefix="x") + corridor(
        (0, -15), (0, 15), 60, seed=2, prefix="y"
    )


@pytest.fixture(scope="module")
def plus_graph(plus_tracks) -> WalkGraph:
    return learn_walk_graph(plus_tracks, name="plus")


def _axis_error(graph: WalkGraph, edge_id: str) -> tuple[float, float]:
    """Angle [deg] between an edge and the nearer coordinate axis, and the larger distance [m]
    of its end points from that axis (the true centre lines of ``plus_tracks``)."""
    g = graph.geometry(edge_id)
    ang = math.degrees(abs(math.atan2(g.direction[1], g.direction[0]))) % 180
    to_x = min(ang, 180 - ang)
    if to_x <= 45:
        return to_x, float(max(abs(g.p0[1]), abs(g.p1[1])))
    return abs(90 - ang), float(max(abs(g.p0[0]), abs(g.p1[0])))


def assert_no_dead_end_inside(graph: WalkGraph) -> None:
    """Every edge arriving at a junction node (two or more strips) can continue without a U-turn."""
    strips_at: dict[str, set[frozenset[str]]] = {n: set() for n in graph.nodes}
    for e in graph.edges.values():
        strips_at[e.start].add(frozenset((e.start, e.end)))
        strips_at[e.end].add(frozenset((e.start, e.end)))
    into_junctions = [eid for eid, e in graph.edges.items() if len(strips_at[e.end]) >= 2]
    assert into_junctions, f"map '{graph.name}' has no junction"
    for eid in into_junctions:
        assert graph.successors(eid), f"edge {eid} dead-ends at junction {graph.edge(eid).end}"


# ---------------------------------------------------------------------------- geometry
def test_plus_intersection_recovers_the_two_corridors(plus_graph, plus_tracks):
    assert len(plus_graph.connected_parts()) == 1
    for eid in plus_graph.edge_ids:
        angle, dist = _axis_error(plus_graph, eid)
        assert angle < 3.0 and dist < 0.4, f"{eid}: {angle:.1f} deg, {dist:.2f} m off the centre line"
        assert abs(plus_graph.edge(eid).width - WIDTH) < 0.5, plus_graph.edge(eid)
        assert plus_graph.edge(eid).v_ref == pytest.approx(SPEED, abs=0.05)
    centre = min(plus_graph.nodes.values(), key=lambda n: math.hypot(n.x, n.y))
    assert math.hypot(centre.x, centre.y) < 0.5
    arms = [e for e in plus_graph.edges.values() if e.start == centre.name]
    assert len(arms) == 4  # one junction, four arms
    for e in plus_graph.edges.values():  # walked both ways: both directions present
        assert f"{e.end}->{e.start}" in plus_graph.edges
    assert len(plus_graph.edges) == 8
    ends = [n for n in plus_graph.nodes.values() if n is not centre]
    assert all(13.0 < math.hypot(n.x, n.y) < 15.5 for n in ends)  # arms span the corridors
    assert map_fit_report(plus_graph, plus_tracks)["on_map_share"] >= 0.85


def test_t_junction_is_joined_where_the_side_corridor_ends():
    tracks = corridor((-15, 0), (15, 0), 60, seed=3, prefix="main") + corridor(
        (0, 2.5), (0, 18), 40, seed=4, prefix="side"
    )
    g = learn_walk_graph(tracks)
    assert len(g.connected_parts()) == 1
    degree = {n: sum(n in (e.start, e.end) for e in g.edges.values()) for n in g.nodes}
    hub = max(g.nodes.values(), key=lambda n: (degree[n.name], -abs(n.x)))
    assert degree[hub.name] == 6 and abs(hub.x) < 0.6 and abs(hub.y) < 0.6
    assert_no_dead_end_inside(g)


def test_far_away_corridor_is_dropped_and_result_connected():
    tracks = corridor((-15, 0), (15, 0), 60, seed=5, prefix="a") + corridor(
        (-15, 40), (15, 40), 20, seed=6, prefix="b"
    )
    g = learn_walk_graph(tracks, max_link=8.0)
    assert len(g.connected_parts()) == 1
    assert all(abs(n.y) < 1.0 for n in g.nodes.values())  # only the busier corridor is kept


def test_parallel_corridors_within_max_link_are_linked():
    tracks = corridor((-15, 0), (15, 0), 60, seed=7, prefix="a") + corridor(
        (-15, 7), (15, 7), 40, seed=8, prefix="b"
    )
    g = learn_walk_graph(tracks, max_link=8.0)
    ys = sorted({round(n.y) for n in g.nodes.values()})
    assert ys == [0, 7] and len(g.connected_parts()) == 1


# ---------------------------------------------------------------------------- directions
def test_one_way_corridor_gives_one_direction_only():
    tracks = corridor((0, 0), (20, 5), 50, reverse_share=0.0, width=2.0, seed=9)
    g = learn_walk_graph(tracks)
    (e,) = g.edges.values()
    geo = g.geometry(e.id)
    assert math.degrees(geo.heading) == pytest.approx(math.degrees(math.atan2(5, 20)), abs=2.0)
    assert e.v_ref == pytest.approx(SPEED, abs=0.05)
    assert e.width == pytest.approx(2.0, abs=0.4)


@pytest.mark.parametrize(("reverse_share", "n_edges"), [(0.04, 1), (0.3, 2)])
def test_reverse_edge_needs_min_direction_share(reverse_share, n_edges):
    tracks = corridor((0, 0), (20, 0), 50, reverse_share=reverse_share, seed=10)
    assert len(learn_walk_graph(tracks, min_direction_share=0.1).edges) == n_edges


def test_sink_junction_gets_a_way_out():
    # two one-way corridors that both end at the same corner: nobody is seen leaving it
    tracks = corridor((-15, 0), (0, 0), 40, reverse_share=0.0, seed=11, prefix="w") + corridor(
        (0, 15), (0, 0), 40, reverse_share=0.0, seed=12, prefix="n"
    )
    g = learn_walk_graph(tracks)
    assert len(g.connected_parts()) == 1
    assert_no_dead_end_inside(g)


# ---------------------------------------------------------------------------- determinism, I/O
def test_deterministic_and_independent_of_track_order(plus_tracks, plus_graph):
    again = learn_walk_graph(plus_tracks, name="plus")
    shuffled = learn_walk_graph(list(reversed(plus_tracks)), name="plus")
    assert map_to_dict(again) == map_to_dict(plus_graph) == map_to_dict(shuffled)


def test_learned_graph_roundtrips_through_a_map_file(plus_graph, tmp_path):
    g = load_map(save_map(plus_graph, tmp_path / "plus.json"))
    assert map_to_dict(g) == map_to_dict(plus_graph)


# ---------------------------------------------------------------------------- bad input
def test_no_tracks_is_a_clear_error():
    with pytest.raises(DataError, match="no tracks"):
        learn_walk_graph([])


def test_standing_people_are_too_few_moving_samples():
    rng = np.random.default_rng(13)
    t = np.arange(0.0, 5.0, 0.1)
    still = [make_track(f"s{i}", t, rng.normal(0, 0.005, (len(t), 2)) + [i, 0]) for i in range(5)]
    with pytest.raises(DataError, match=rf"found \d+ moving samples .*at least {MIN_MOVING_SAMPLES}"):
        learn_walk_graph(still)


def test_erratic_tracks_have_no_straight_piece():
    t = np.arange(0.0, 20.0, 0.1)
    xy = np.column_stack([np.cos(t * 3), np.sin(t * 3)]) * 0.6  # 0.6 m circles at 1.8 m/s
    with pytest.raises(DataError, match="no straight walking piece"):
        learn_walk_graph([make_track("circle", t, xy)])


@pytest.mark.parametrize(
    "kw",
    [{"cell": 0.0}, {"angle_tol": 95.0}, {"min_support": 1.5}, {"width_range": (3.0, 1.0)}, {"max_lines": 0}],
)
def test_bad_parameters_are_rejected(plus_tracks, kw):
    with pytest.raises(ParameterError):
        learn_walk_graph(plus_tracks, **kw)


# ---------------------------------------------------------------------------- fit report
def test_map_fit_report_counts_heading_and_distance():
    g = WalkGraph([Node("A", 0.0, 0.0), Node("B", 10.0, 0.0)], [Edge("A->B", "A", "B", width=2.0)])
    t = np.arange(0.0, 6.0, 0.1)
    on = make_track("on", t, np.column_stack([1 + 1.3 * t, np.zeros_like(t)]))
    back = make_track("back", t, np.column_stack([9 - 1.3 * t, np.zeros_like(t)]))
    off = make_track("off", t, np.column_stack([1 + 1.3 * t, np.full_like(t, 3.0)]))
    r = map_fit_report(g, [on, back, off])
    assert r["n_moving"] == 3 * len(t) and r["n_edges"] == 1
    assert r["on_map_share"] == pytest.approx(1 / 3)
    assert r["off_distance_median"] == pytest.approx(1.0)  # half at 0 m (wrong way), half at 2 m
    assert r["off_distance_p90"] == pytest.approx(2.0)


# ---------------------------------------------------------------------------- real data
_ROOT = data_root(required=False)
_NO_VRU = pytest.mark.skipif(
    _ROOT is None or not (_ROOT / "vru").is_dir(),
    reason="VRU pedestrian data (../shared/data/vru) not found; set "
    "PEDMPC_DATA or put the shared data at ../shared/data",
)


@pytest.fixture(scope="module")
def vru_tracks() -> list[Track]:
    from prediction.evaluation.datasets import load_vru

    return load_vru(_ROOT)


@pytest.mark.data
@_NO_VRU
def test_vru_learned_graph_fits_the_tracks(vru_tracks):
    g = learn_walk_graph(vru_tracks, name="vru")
    r = map_fit_report(g, vru_tracks)
    assert r["on_map_share"] >= 0.85, r
    assert r["n_edges"] <= 60, r
    assert_no_dead_end_inside(g)


@pytest.mark.data
@_NO_VRU
def test_shipped_vru_map_fits_the_tracks(vru_tracks):
    from prediction.maps import get_map

    g = get_map("vru_intersection")
    r = map_fit_report(g, vru_tracks)
    assert r["on_map_share"] >= 0.85, r
    assert_no_dead_end_inside(g)
