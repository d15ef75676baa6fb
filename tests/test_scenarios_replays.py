"""Replays of real recorded crossings (DUT) placed on the scenario's zebras."""

from __future__ import annotations

import numpy as np
import pytest

from prediction.evaluation.datasets import data_root
from scenarios.closed_loop import episode_tracks
from scenarios.errors import ScenarioError
from scenarios.geometry import road_layout, walk_graph
from scenarios.pedestrians import DatasetReplaySpec, pedestrian_spec, spawn_pedestrians
from scenarios.replays import place_track, replay_candidates
from scenarios.spec import load_scenario

_ROOT = data_root(required=False)
_NO_DUT = pytest.mark.skipif(
    _ROOT is None or not (_ROOT / "dut").is_dir(), reason="DUT pedestrian data (../shared/data/dut) not found"
)


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def needs_data(test):
    """Mark a test as needing the DUT recordings (marker ``data``; skipped without them)."""
    return pytest.mark.data(_NO_DUT(test))


def test_missing_data_is_a_clear_error(tmp_path):
    with pytest.raises(ScenarioError, match="needs the DUT data"):
        replay_candidates("dut", str(tmp_path))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dataset": "nope"}, "dataset must be one of"),
        ({"dataset": "dut", "crosswalk": "Q"}, "crosswalk must be one of"),
        ({"dataset": "dut", "track_index": -1}, "track_index"),
        ({"dataset": "dut", "cross_time_std": -1.0}, "cross_time"),
        ({"dataset": "dut", "route": ("S_w", "X_S_w")}, "exactly one of"),
        ({"dataset": "dut", "count": 3}, "count must be 1"),
        ({"dataset": "dut", "flip": "yes"}, "flip must be"),
        ({"dataset": "dut", "track_index": True}, "track_index"),
        ({"route": ("S_w", "X_S_w"), "cross_time": 3.0}, "only apply to a dataset replay"),
        ({"route": ("S_w", "X_S_w"), "flip": True}, "only apply to a dataset replay"),
    ],
)
def test_bad_replay_specs_are_rejected(kwargs, match):
    with pytest.raises(ScenarioError, match=match):
        pedestrian_spec(**kwargs)


def test_a_dataset_table_is_a_dataset_replay_built_directly_alike():
    spec = pedestrian_spec(dataset="dut", crosswalk="N", cross_time=3)
    assert spec == DatasetReplaySpec(dataset="dut", crosswalk="N", cross_time=3.0)
    assert spec.dataset == "dut" and spec.cross_time == 3.0 and isinstance(spec.cross_time, float)
    with pytest.raises(ScenarioError, match="dataset must be one of"):
        DatasetReplaySpec(dataset="nope")
    with pytest.raises(TypeError):  # a walker's key is not a field of the replay
        DatasetReplaySpec(dataset="dut", speed=1.0)


@needs_data
def test_candidates_cross_the_whole_carriageway():
    from prediction.evaluation.datasets import dut_road_x

    cands = replay_candidates("dut")
    assert len(cands) >= 50
    half = road_layout().kerb
    for tr in cands:
        u = tr.x - dut_road_x()
        assert u.min() <= -half and u.max() >= half
    assert [tr.id for tr in cands] == sorted(tr.id for tr in cands)


@needs_data
@pytest.mark.parametrize("crosswalk", ["S", "N", "E", "W"])
@pytest.mark.parametrize("flip", [False, True])
def test_placement_is_rigid_and_crosses_the_zebra_centre_on_time(crosswalk, flip):
    track = replay_candidates("dut")[7]
    t, xy = place_track(track, crosswalk=crosswalk, cross_time=4.0, flip=flip)
    # a rigid motion (or mirror) keeps every distance between samples and the timing
    for a, b in ((0, -1), (3, len(t) // 2), (10, 20)):
        assert np.hypot(*(xy[a] - xy[b])) == pytest.approx(np.hypot(*(track.xy[a] - track.xy[b])))
    np.testing.assert_allclose(np.diff(t), np.diff(track.t))
    c = road_layout().crosswalk_center
    centre = {"S": (0, -c), "N": (0, c), "E": (c, 0), "W": (-c, 0)}[crosswalk]
    p4 = np.array([np.interp(4.0, t, xy[:, 0]), np.interp(4.0, t, xy[:, 1])])
    np.testing.assert_allclose(p4, centre, atol=1e-9)
    # the pedestrian walks across the road (along the zebra), from one kerb past the other
    axis = np.array({"S": (1, 0), "N": (-1, 0), "E": (0, 1), "W": (0, -1)}[crosswalk], float)
    u = (xy - centre) @ axis
    assert (u[-1] - u[0]) * (-1 if flip else 1) > 2 * road_layout().kerb
    # orientation: the recording's image frame (y down) is the mirror of the scene, so the
    # scene is (x, -y); the placement is a rotation of it (a mirror with flip)
    scene = np.column_stack([track.xy[:, 0], -track.xy[:, 1]])
    i, j, k = 0, len(t) // 2, len(t) - 1
    for a, b, c in ((i, j, k), (i, 5, j), (3, 8, 14)):
        area_scene = _cross(scene[b] - scene[a], scene[c] - scene[a])
        area_world = _cross(xy[b] - xy[a], xy[c] - xy[a])
        if abs(area_scene) > 1e-3:
            assert np.sign(area_world) == np.sign(area_scene) * (-1 if flip else 1)


@needs_data
def test_seed_picks_the_track_and_is_reproducible():
    sc = load_scenario("dut_replay_crossing")
    n = len(replay_candidates("dut"))
    ids = [episode_tracks(sc, seed).sources[0] for seed in (0, 1, n)]
    assert ids[0] != ids[1] and ids[0] == ids[2]  # seed % n
    assert ids[0] == replay_candidates("dut")[0].id
    a, b = episode_tracks(sc, 5), episode_tracks(sc, 5)
    np.testing.assert_array_equal(a.states, b.states)
    assert a.behaviours == ("replay",)


@needs_data
def test_fixed_index_and_range_error():
    spec = DatasetReplaySpec(dataset="dut", track_index=3, cross_time=6.0)
    tr = spawn_pedestrians([spec], walk_graph(), np.random.default_rng(0), duration=20.0, dt=0.05)
    assert tr.sources == (replay_candidates("dut")[3].id,)
    # active only while the recording covers the time; speed is a walker's
    assert tr.active[0].any() and np.nanmax(tr.states[0, tr.active[0], 2]) < 4.0
    bad = DatasetReplaySpec(dataset="dut", track_index=10_000)
    with pytest.raises(ScenarioError, match="out of range"):
        spawn_pedestrians([bad], walk_graph(), np.random.default_rng(0), duration=5.0, dt=0.05)


@needs_data
def test_replay_starting_mid_episode_has_its_recorded_speed_at_once():
    track = replay_candidates("dut")[0]
    spec = DatasetReplaySpec(dataset="dut", track_index=0, cross_time=12.0)  # starts after t = 0
    tr = spawn_pedestrians([spec], walk_graph(), np.random.default_rng(0), duration=25.0, dt=0.05)
    k = int(np.flatnonzero(tr.active[0])[0])
    assert tr.t[k] > 1.0
    np.testing.assert_allclose(tr.states[0, k : k + 4, 2], track.speed[1:3].mean(), atol=0.25)


@needs_data
def test_two_replays_of_one_episode_play_different_tracks():
    specs = [DatasetReplaySpec(dataset="dut"), DatasetReplaySpec(dataset="dut", crosswalk="N")]
    for seed in (0, 4, 81):
        tr = spawn_pedestrians(
            specs, walk_graph(), np.random.default_rng(seed), duration=5.0, dt=0.05, seed=seed
        )
        assert tr.sources[0] != tr.sources[1]
