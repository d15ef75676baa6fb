"""The map file format: strict at every level, a node list accepted, one JSON Schema."""

from __future__ import annotations

import copy
import json
import math

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prediction import get_map
from prediction.errors import MapError
from prediction.maps import load_map, map_from_dict, map_schema, map_to_dict, save_map
from prediction.schema_check import SchemaError, validate

GOOD = {
    "schema": "pedmpc-map/1",
    "name": "t",
    "description": "two strips",
    "defaults": {"width": 3.0, "v_ref": 1.2, "kind": "sidewalk", "bidirectional": True},
    "nodes": {"A": [0.0, 0.0], "B": [10.0, 0.0], "C": [10.0, 8.0]},
    "strips": [
        {"from": "A", "to": "B"},
        {
            "from": "B",
            "to": "C",
            "kind": "crosswalk",
            "width": 4.0,
            "v_ref": 1.5,
            "bidirectional": False,
            "id": "zebra",
        },
    ],
}


def _with(path: tuple, value) -> dict:
    data = copy.deepcopy(GOOD)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


def test_good_map_builds_with_defaults_and_custom_id():
    g = map_from_dict(GOOD)
    assert set(g.edges) == {"A->B", "B->A", "zebra"}
    assert g.edge("A->B").width == 3.0 and g.edge("A->B").v_ref == 1.2
    assert g.edge("zebra").start == "B" and g.edge("zebra").kind == "crosswalk"


def test_schema_file_is_valid_draft_2020_12_and_accepts_every_shipped_map():
    schema = map_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    for name in ("paper_intersection", "highway_intersection", "dut_intersection", "vru_intersection"):
        doc = map_to_dict(get_map(name))
        assert validate(doc, schema) == []
        jsonschema.validate(doc, schema)


@pytest.mark.parametrize(
    "path, value, match",
    [
        (("colour",), "red", r"\(top level\): unknown key 'colour'"),
        (("defaults", "widht"), 2.0, r"defaults: unknown key 'widht'"),
        (("strips", 0, "lenght"), 2.0, r"strips\[0\]: unknown key 'lenght'"),
        (("strips", 1, "bidirectional"), "yes", r"strips\[1\]\.bidirectional: must be a boolean"),
        (("defaults", "bidirectional"), 1, r"defaults\.bidirectional: must be a boolean"),
        (("strips", 0, "width"), 1e9, r"strips\[0\]\.width: 1000000000\.0 is above the maximum 50"),
        (("strips", 0, "width"), 0.0, r"strips\[0\]\.width: 0\.0 is below the minimum 0\.1"),
        (("strips", 0, "v_ref"), True, r"strips\[0\]\.v_ref: must be a number"),
        (("defaults", "v_ref"), math.inf, r"defaults\.v_ref: must be a number \(finite\)"),
        (("nodes", "B"), ["10", 0.0], r"nodes\.B\[0\]: must be a number"),
        (("nodes", "C"), [1.0, math.nan], r"nodes\.C\[1\]: must be a number \(finite\)"),
        (("nodes", "C"), [1.0, 2.0, 3.0], r"nodes\.C: must have 2 items, got 3"),
        (("strips",), [], r"strips: must have at least 1 items, got 0"),
        (("strips", 0, "from"), 3, r"strips\[0\]\.from: must be a string"),
        (("name",), "", r"name: must not be empty"),
        (("schema",), "pedmpc-map/2", r"schema: must be 'pedmpc-map/1'"),
    ],
)
def test_each_bad_value_is_rejected_naming_its_place(path, value, match):
    with pytest.raises(MapError, match=match):
        map_from_dict(_with(path, value))


def test_references_to_missing_nodes_name_the_edge_and_file(tmp_path):
    p = tmp_path / "m.json"
    p.write_text(json.dumps(_with(("strips", 0, "to"), "Z")))
    with pytest.raises(MapError, match=r"map file '.*m\.json'.*edge 'A->Z': unknown end node 'Z'"):
        load_map(p)


def test_node_list_form_equals_table_form():
    as_list = _with(("nodes",), [{"name": k, "x": v[0], "y": v[1]} for k, v in GOOD["nodes"].items()])
    assert map_to_dict(map_from_dict(as_list)) == map_to_dict(map_from_dict(GOOD))


@pytest.mark.parametrize(
    "nodes, match",
    [
        ([["A", 0.0, 0.0]], r"nodes\[0\]: must be an object \(a node of the list form: \{name, x, y\}\)"),
        ([{"name": "A", "x": 0.0}], r"nodes\[0\]: missing required key 'y'"),
        ([{"name": "A", "x": 0.0, "y": 0.0, "z": 1.0}], r"nodes\[0\]: unknown key 'z'"),
        ("A,B", r"nodes: got 'A,B'; expected: Either a table name -> \[x, y\], or a list"),
    ],
)
def test_node_list_refused_clearly(nodes, match):
    with pytest.raises(MapError, match=match):
        map_from_dict(_with(("nodes",), nodes))


def test_toml_nan_width_is_rejected_with_the_file_named(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(
        'schema = "pedmpc-map/1"\n[nodes]\nA = [0.0, 0.0]\nB = [5.0, 0.0]\n'
        '[[strips]]\nfrom = "A"\nto = "B"\nwidth = nan\n'
    )
    with pytest.raises(MapError, match=r"map file '.*m\.toml': strips\[0\]\.width: must be a number"):
        load_map(p)


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_custom_ids_round_trip_through_files(tmp_path, suffix):
    g = map_from_dict(GOOD)
    back = load_map(save_map(g, tmp_path / f"m{suffix}"))
    assert set(back.edges) == set(g.edges)
    assert back.edge("zebra").width == 4.0 and back.edge("zebra").end == "C"


def test_unsupported_schema_keyword_is_refused():
    from prediction.schema_check import _check_keywords

    with pytest.raises(SchemaError, match="unsupported keywords"):
        _check_keywords({"type": "object", "patternProperties": {}})


# --- property test: our reader agrees with jsonschema, and never raises anything else -------
_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-5, 100), st.floats(-1e8, 1e8, allow_nan=False), st.text(max_size=4)
)
_PATHS = [
    ("name",),
    ("description",),
    ("defaults", "width"),
    ("defaults", "kind"),
    ("defaults", "bidirectional"),
    ("nodes", "A"),
    ("nodes", "B", 0),
    ("strips", 0, "from"),
    ("strips", 0, "width"),
    ("strips", 1, "v_ref"),
    ("strips", 1, "bidirectional"),
    ("strips", 1, "id"),
    ("strips",),
    ("nodes",),
    ("extra",),
    ("strips", 0, "extra"),
]


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(_PATHS),
            st.one_of(
                _scalars,
                st.lists(_scalars, max_size=3),
                st.dictionaries(st.text(max_size=3), _scalars, max_size=2),
            ),
        ),
        min_size=1,
        max_size=3,
    )
)
def test_random_mutations_match_jsonschema_and_raise_only_map_errors(mutations):
    data = copy.deepcopy(GOOD)
    for path, value in mutations:
        node = data
        try:
            for key in path[:-1]:
                node = node[key]
            node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    ours = validate(data, map_schema())
    theirs = list(jsonschema.Draft202012Validator(map_schema()).iter_errors(data))
    assert (ours == []) == (theirs == [])
    try:
        map_from_dict(data)
    except MapError:
        return
    assert ours == [], f"a map the schema rejects was loaded: {ours[:2]}"


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_a_disconnected_graph_round_trips_only_when_declared(tmp_path, suffix):
    from prediction.graph import Edge, Node, WalkGraph

    g = WalkGraph(
        [Node("A", 0, 0), Node("B", 5, 0), Node("C", 50, 0), Node("D", 55, 0)],
        [Edge("A->B", "A", "B", 2.0, 1.3), Edge("C->D", "C", "D", 2.0, 1.3)],
        name="two",
        allow_disconnected=True,
    )
    path = save_map(g, tmp_path / f"two{suffix}")
    assert len(load_map(path).connected_parts()) == 2
    data = map_to_dict(g)
    del data["allow_disconnected"]
    with pytest.raises(MapError, match="is disconnected"):
        map_from_dict(data)
