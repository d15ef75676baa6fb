"""Wrong values in scenario files and specs are rejected at load time, naming file, table, key.

Every case a user found accepted or crashing has a regression test; a property test feeds
random malformed values (wrong types, NaN/inf, negative, huge, strings for lists) into every
key of a valid scenario, as a dictionary and as TOML text: the loader either raises a
``ScenarioError`` naming the key or returns a scenario whose pedestrians can be spawned.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scenarios import Scenario, ScenarioError, spawn_pedestrians, walk_graph
from scenarios.errors import ScenarioFieldError
from scenarios.pedestrians import PEDESTRIAN_KEYS, WalkerSpec, pedestrian_spec
from scenarios.spec import (
    EgoSpec,
    Expectations,
    VehicleSpec,
    load_scenario,
    min_sensor_range,
    scenario_from_dict,
    scenario_names,
)

CROSSING = ["S_w", "X_S_w", "X_S_e", "S_e"]  # 79 m long
BASE: dict[str, Any] = {
    "schema": "pedmpc-scenario/1",
    "description": "validation base",
    "tags": ["crossing"],
    "duration": 20.0,
    "measurement_noise": 0.05,
    "ego": {
        "route": "straight",
        "start_distance": 35.0,
        "speed": 8.0,
        "ref_speed": 8.0,
        "goal_distance": 20.0,
    },
    "pedestrians": [
        {"route": ["S_e", "X_S_e", "C_se", "X_E_s", "E_s"], "start_s": 10.0},
        {
            "route": CROSSING,
            "start_s": 34.0,
            "start_s_std": 0.5,
            "speed": 1.3,
            "speed_std": 0.15,
            "delay": 0.5,
            "delay_std": 0.5,
        },
    ],
    "vehicles": [{"origin": "west", "destination": "east", "longitudinal": 62.0, "speed": 8.0}],
    "expect": {"collision": False, "min_clearance": 0.3, "goal_within": 17.5},
}


# --------------------------------------------------------------------------- helpers
def _toml_value(v: Any) -> str:
    """``v`` as a TOML value (inline form)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML form for {v!r}")


def to_toml(data: dict[str, Any]) -> str:
    """A scenario dictionary as TOML text: tables and arrays of tables as sections."""
    top, sections = [], []
    for key, value in data.items():
        if isinstance(value, dict):
            sections.append(f"[{key}]")
            sections += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()]
        elif isinstance(value, list) and value and all(isinstance(x, dict) for x in value):
            for item in value:
                sections.append(f"[[{key}]]")
                sections += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in item.items()]
        else:
            top.append(f"{json.dumps(key)} = {_toml_value(value)}")
    return "\n".join(top + sections) + "\n"


def write(tmp_path: Path, data: dict[str, Any], name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(to_toml(data))
    return path


def mutated(table: str, key: str, value: Any, index: int = 0) -> dict[str, Any]:
    """``BASE`` with ``key`` of ``table`` (``"top"``, ``"ego"``, ``"pedestrians"``, ...) set."""
    data = copy.deepcopy(BASE)
    if table == "top":
        data[key] = value
    elif table in ("pedestrians", "vehicles"):
        data[table][index][key] = value
    else:
        data[table][key] = value
    return data


def assert_valid(sc: Scenario) -> None:
    """Every number of a loaded scenario is finite, lists are tuples of the right type, and
    its pedestrians can be spawned (finite tracks)."""

    def walk(obj: Any) -> None:
        if is_dataclass(obj):
            for f in fields(obj):
                walk(getattr(obj, f.name))
        elif isinstance(obj, tuple):
            for x in obj:
                walk(x)
        elif isinstance(obj, float):
            assert math.isfinite(obj)
        else:
            assert obj is None or isinstance(obj, bool | int | str)

    walk(sc)
    assert isinstance(sc.tags, tuple) and all(isinstance(t, str) for t in sc.tags)
    assert sc.sensor_range >= min_sensor_range(max(sc.ego.speed, sc.ego.ref_speed))
    tracks = spawn_pedestrians(
        sc.pedestrians, walk_graph(), np.random.default_rng(0), duration=sc.duration, dt=sc.sim_dt
    )
    assert np.all(np.isfinite(tracks.states))


def test_base_and_library_load() -> None:
    assert_valid(scenario_from_dict(copy.deepcopy(BASE), default_name="base"))
    names = scenario_names()
    assert len(names) >= 12
    for name in names:
        sc = load_scenario(name)
        assert sc.name == name
        walkers = [p for p in sc.pedestrians if isinstance(p, WalkerSpec)]
        spawn_pedestrians(walkers, walk_graph(), np.random.default_rng(0), duration=sc.duration, dt=sc.sim_dt)


# --------------------------------------------------------------------------- regressions
CASES = [
    # table, key, value, table label in the message, expected-text fragment
    ("top", "sensor_range", -5, "(top level)", "a finite number in (0, 1000] m"),
    ("top", "sensor_range", 2.0, "(top level)", "at least 13.0 m"),
    ("pedestrians", "speed", math.inf, "[[pedestrians]] #1", "in [0.4, 2.5] m/s"),
    ("pedestrians", "start_s", -50.0, "[[pedestrians]] #1", "in [0, 1000] m"),
    ("pedestrians", "start_s", 5000.0, "[[pedestrians]] #1", "in [0, 1000] m"),
    ("pedestrians", "start_s", 500.0, "[[pedestrians]] #1", "(along its path)"),
    ("pedestrians", "start_s", math.nan, "[[pedestrians]] #1", "a finite number"),
    ("pedestrians", "delay", math.nan, "[[pedestrians]] #1", "in [0, 120] s"),
    ("pedestrians", "delay", 25.0, "[[pedestrians]] #1", "below the duration"),
    ("pedestrians", "route", "S_w", "[[pedestrians]] #1", "a list of strings"),
    ("pedestrians", "count", 2.0, "[[pedestrians]] #1", "an integer in [1, 16]"),
    ("top", "measurement_noise", math.nan, "(top level)", "in [0, 2] m"),
    ("vehicles", "speed", -50.0, "[[vehicles]] #1", "in [0, 15] m/s"),
    ("top", "tags", "crossing", "(top level)", "a list of strings"),
    ("top", "simulation_frequency", 0, "(top level)", "an integer in [10, 200] Hz"),
    ("top", "duration", True, "(top level)", "a finite number in [1, 120] s"),
    ("top", "duration", 0.01, "(top level)", "a finite number in [1, 120] s"),
    ("expect", "min_clearance", "big", "[expect]", "a finite number in [0, 10] m"),
    ("expect", "collision", 0, "[expect]", "true or false"),
    ("ego", "speed", -1.0, "[ego]", "in [0, 15] m/s"),
]


@pytest.mark.parametrize(
    "table, key, value, label, expected", CASES, ids=[f"{c[0]}.{c[1]}={c[2]!r}" for c in CASES]
)
def test_bad_value_is_rejected_at_load_naming_file_table_key(
    tmp_path, table, key, value, label, expected
) -> None:
    path = write(tmp_path, mutated(table, key, value))
    with pytest.raises(ScenarioFieldError) as info:
        load_scenario(path)
    exc = info.value
    msg = str(exc)
    assert isinstance(exc, ScenarioError) and isinstance(exc, ValueError)
    assert exc.key == key
    assert f"scenario file '{path}'" in msg and label in msg
    assert f"{key} must be" in msg and expected in msg
    assert f"got {value!r}" in msg  # what was got, as read from the file


@pytest.mark.parametrize(
    "table, key, value, label, expected", CASES, ids=[f"{c[0]}.{c[1]}={c[2]!r}" for c in CASES]
)
def test_bad_value_is_rejected_from_a_dict(table, key, value, label, expected) -> None:
    with pytest.raises(ScenarioFieldError, match=rf"{key} must be .*got") as info:
        scenario_from_dict(mutated(table, key, value), default_name="dict_case")
    assert "scenario 'dict_case'" in str(info.value) and label in str(info.value)
    assert expected in str(info.value)


def test_second_pedestrian_table_is_named(tmp_path) -> None:
    path = write(tmp_path, mutated("pedestrians", "speed", -1.0, index=1))
    with pytest.raises(ScenarioFieldError, match=r"\[\[pedestrians\]\] #2: pedestrian speed"):
        load_scenario(path)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"route": tuple(CROSSING), "start_s": math.nan},
        {"route": tuple(CROSSING), "speed": math.inf},
        {"route": tuple(CROSSING), "delay": math.nan},
        {"route": "S_w X_S_w"},
        {"route": tuple(CROSSING), "radius": True},
        {"route": tuple(CROSSING), "pause_duration": (2.0, 1.0)},
        {"waypoints": ((0.0, 0.0), (0.0, 0.0))},
        {"track_t": (0.0, 1.0), "track_xy": ((0.0, 0.0), (1.0, 0.0)), "speed": 2.0},
    ],
)
def test_direct_pedestrian_construction_is_validated_too(kwargs) -> None:
    with pytest.raises(ScenarioError):
        pedestrian_spec(**kwargs)


@pytest.mark.parametrize(
    "build",
    [
        lambda: Scenario(sensor_range=0.0),
        lambda: Scenario(sensor_range=-5.0),
        lambda: Scenario(measurement_noise=math.nan),
        lambda: Scenario(simulation_frequency=0),
        lambda: Scenario(tags="crossing"),  # type: ignore[arg-type]
        lambda: EgoSpec(speed=True),
        lambda: VehicleSpec(speed=-50.0),
        lambda: Expectations(min_clearance="big"),  # type: ignore[arg-type]
    ],
)
def test_direct_construction_of_the_other_specs_is_validated(build) -> None:
    with pytest.raises(ScenarioFieldError):
        build()


def test_start_beyond_the_path_is_reported_at_spawn_naming_the_pedestrian() -> None:
    ok = WalkerSpec(route=tuple(CROSSING), start_s=30.0)
    beyond = WalkerSpec(route=tuple(CROSSING), start_s=500.0)  # within the 1000 m bound
    with pytest.raises(
        ScenarioFieldError,
        match=r"pedestrian #2 \(route .*start_s must be .*"
        r"along its path.*got 500\.0",
    ):
        spawn_pedestrians([ok, beyond], walk_graph(), np.random.default_rng(0), duration=2.0, dt=0.1)


def test_blind_sensing_cannot_be_configured() -> None:
    # the user's case: a blind ego drove through the zebra and still "met" its expectations
    for rng in (-5.0, 0.0, 1.0, min_sensor_range(8.0) - 0.1):
        with pytest.raises(ScenarioFieldError, match="sensor_range"):
            scenario_from_dict(mutated("top", "sensor_range", rng), default_name="blind")
    sc = scenario_from_dict(mutated("top", "sensor_range", min_sensor_range(8.0)), default_name="ok")
    assert sc.sensor_range == pytest.approx(13.0)


# --------------------------------------------------------------------------- properties
KEYS = {
    "top": [
        "name",
        "description",
        "tags",
        "duration",
        "measurement_noise",
        "sensor_range",
        "simulation_frequency",
        "random_traffic",
        "schema",
        "ego",
        "pedestrians",
        "vehicles",
        "expect",
        "typo",
    ],
    "ego": ["route", "start_distance", "speed", "ref_speed", "goal_distance", "typo"],
    "pedestrians": sorted(PEDESTRIAN_KEYS) + ["typo"],
    "vehicles": [f.name for f in fields(VehicleSpec)] + ["typo"],
    "expect": [f.name for f in fields(Expectations)] + ["typo"],
}
ALPHABET = st.characters(min_codepoint=32, max_codepoint=126, exclude_characters='"\\')
SPECIAL = [
    math.nan,
    math.inf,
    -math.inf,
    -1.0,
    -50,
    0,
    0.0,
    1e300,
    -1e300,
    5000.0,
    1e-300,
    True,
    False,
    "big",
    "",
    "crossing",
    [],
    ["crossing"],
    [1.0, 2.0],
    [[0.0, 0.0]],
    [[0.0, 0.0], [1.0, 1.0]],
    [math.nan, 1.0],
    {},
    {"x": 1},
    2**40,
]
VALUES = st.one_of(
    st.sampled_from(SPECIAL),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**40), 2**40),
    st.text(ALPHABET, max_size=6),
    st.lists(st.text(ALPHABET, max_size=4), max_size=3),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=3),
    st.lists(st.lists(st.floats(-100, 100), min_size=2, max_size=2), min_size=2, max_size=3),
)


def _mutations(values: st.SearchStrategy) -> st.SearchStrategy:
    """(table, key, value, pedestrian index) of one malformed field."""
    return st.sampled_from(sorted(KEYS)).flatmap(
        lambda t: st.tuples(st.just(t), st.sampled_from(KEYS[t]), values, st.integers(0, 1))
    )


def _mutate(table: str, key: str, value: Any, index: int) -> dict[str, Any]:
    return mutated(table, key, value, index=index if table == "pedestrians" else 0)


def _check_outcome(load: Any, key: str) -> None:
    """``load()`` raises a ScenarioError naming ``key`` or returns a valid scenario."""
    try:
        sc = load()
    except ScenarioError as exc:
        assert key in str(exc), f"the message does not name {key!r}: {exc}"
        return
    assert_valid(sc)


@settings(max_examples=100, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(_mutations(st.one_of(VALUES, st.none())))  # None only in a dict: TOML has no null
def test_random_malformed_dicts_raise_named_errors_or_load_valid(mutation) -> None:
    table, key, value, index = mutation
    data = _mutate(table, key, value, index)
    _check_outcome(lambda: scenario_from_dict(data, default_name="prop"), key)


@settings(
    max_examples=100,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(_mutations(VALUES))
def test_random_malformed_toml_files_raise_named_errors_or_load_valid(tmp_path, mutation) -> None:
    table, key, value, index = mutation
    path = write(tmp_path, _mutate(table, key, value, index), "prop.toml")
    _check_outcome(lambda: load_scenario(path), key)
