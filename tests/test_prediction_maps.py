"""Maps: the parametric intersection, the paper's geometry and the map file format."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prediction import (
    IntersectionGeometry,
    LQRPredictor,
    MapError,
    builtin_map_names,
    four_way_intersection,
    get_map,
    load_map,
    save_map,
)
from tests.conftest import GOAL_PAPER, X0_PAPER


def test_paper_map_geometry(paper_graph):
    (loc,) = paper_graph.locate(X0_PAPER)
    assert loc.edge.id == "S_w->C_sw" and loc.lateral == pytest.approx(0.0, abs=1e-12)
    g = paper_graph.locate(np.array([*GOAL_PAPER, 1.0, 0.0]))
    assert g[0].edge.id == "C_ne->E_n" and abs(g[0].lateral) < 1e-12
    xs = {round(abs(n.x), 6) for n in paper_graph.nodes.values()}
    assert 3.5 in xs
    kinds = {e.kind for e in paper_graph.edges.values()}
    assert kinds == {"sidewalk", "crosswalk"}
    assert len(paper_graph.edges) == 2 * (8 + 4)  # 8 sidewalk strips + 4 crossings, both ways


def test_crosswalk_offset_adds_crossing_nodes():
    g = four_way_intersection(
        IntersectionGeometry(road_width=8, sidewalk_width=2, arm_length=30, crosswalk_offset=5)
    )
    cw = [e for e in g.edges.values() if e.kind == "crosswalk"]
    assert len(cw) == 8
    for e in cw:
        geo = g.geometry(e.id)
        assert geo.length == pytest.approx(10.0)  # road 8 m + two half sidewalks
        assert min(abs(geo.p0[0]), abs(geo.p0[1])) == pytest.approx(5.0)
        assert max(abs(geo.p0[0]), abs(geo.p0[1])) == pytest.approx(10.0)


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_map_file_roundtrip(tmp_path, paper_graph, suffix):
    path = save_map(paper_graph, tmp_path / f"m{suffix}")
    g = load_map(path)
    assert set(g.edges) == set(paper_graph.edges)
    for eid, e in g.edges.items():
        assert e == paper_graph.edge(eid)
    a = LQRPredictor(g).predict(X0_PAPER, horizon=100)
    b = LQRPredictor(paper_graph).predict(X0_PAPER, horizon=100)
    np.testing.assert_allclose(a.means, b.means)


def test_map_file_defaults_and_one_way(tmp_path):
    data = {
        "schema": "pedmpc-map/1",
        "defaults": {"width": 3.0, "v_ref": 1.1},
        "nodes": {"A": [0, 0], "B": [10, 0], "C": [10, 8]},
        "strips": [
            {"from": "A", "to": "B"},
            {"from": "B", "to": "C", "kind": "crosswalk", "bidirectional": False},
        ],
    }
    p = tmp_path / "mine.json"
    p.write_text(json.dumps(data))
    g = get_map(p)
    assert g.name == "mine" and set(g.edges) == {"A->B", "B->A", "B->C"}
    assert g.edge("A->B").width == 3.0 and g.edge("B->C").kind == "crosswalk"


@pytest.mark.parametrize(
    "data, match",
    [
        ({"schema": "other"}, "schema: must be 'pedmpc-map/1'"),
        (
            {"schema": "pedmpc-map/1", "nodes": {}, "strips": [{"from": "A", "to": "B"}]},
            "nodes: must not be empty",
        ),
        (
            {"schema": "pedmpc-map/1", "nodes": {"A": [0]}, "strips": [{"from": "A", "to": "A"}]},
            r"nodes\.A: must have 2 items, got 1",
        ),
        (
            {"schema": "pedmpc-map/1", "nodes": {"A": [0, 0]}, "strips": [{"to": "A"}]},
            r"strips\[0\]: missing required key 'from'",
        ),
        (
            {
                "schema": "pedmpc-map/1",
                "nodes": {"A": [0, 0], "B": [1, 0]},
                "strips": [{"from": "A", "to": "B", "widht": 2}],
            },
            "strips\\[0\\]: unknown key 'widht'",
        ),
    ],
)
def test_malformed_map_files(tmp_path, data, match):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(data))
    with pytest.raises(MapError, match=match):
        load_map(p)


def test_invalid_json_and_unknown_name(tmp_path):
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    with pytest.raises(MapError, match="not valid JSON"):
        load_map(p)
    with pytest.raises(MapError, match="unknown map 'atlantis'"):
        get_map("atlantis")
    assert {"paper_intersection", "highway_intersection"} <= set(builtin_map_names())
