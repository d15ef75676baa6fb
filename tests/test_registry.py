"""The predictor registry (one table of names, descriptions and defaults), its closed-loop
extension, the one fallback mechanism, and the old constructions reproduced exactly.

The old constructions (``runner.build_predictors`` with ``OffGridFallback`` and
``scenarios.predictors.make_predictor`` with the closed loop's ``cv_fallback``, before the
registry) are frozen below; every registry predictor must predict what they predicted, to
1e-12, on on-map, off-map, heading-reversed and off-grid states of three maps.
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest

import prediction.baselines.rl as rl_module
from prediction import get_map
from prediction.baselines.constant_velocity import ConstantVelocityPredictor
from prediction.baselines.grid import GridParams
from prediction.errors import InputError, MapError, ParameterError
from prediction.evaluation.runner import build_predictors, predict_batch
from prediction.fallback import FallbackPredictor, with_cv_fallback
from prediction.lqr import LQRPredictor
from prediction.model import ModelParams
from prediction.registry import (
    PREDICTORS,
    PredictorOptions,
    PredictorRegistry,
    PredictorSpec,
    make_predictor,
    predictor_names,
    rl_baseline,
)
from scenarios.closed_loop import _predict, closed_loop_predictor, episode_tracks
from scenarios.errors import ScenarioError
from scenarios.geometry import walk_graph
from scenarios.predictors import (
    CLOSED_LOOP_PREDICTORS,
    PREDICTOR_NAMES,
    OraclePredictor,
    StaticPredictor,
    TrackingPredictor,
)
from scenarios.predictors import make_predictor as closed_loop_make
from scenarios.spec import load_scenario

H = 20
X0 = np.array([-3.5, -10.0, 1.0, np.pi / 2])  # the paper's start, on the paper map


# --------------------------------------------------------------------------- fixtures
class _CoarseRL(rl_module.RLPredictor):
    """The RL baseline on a 1 m grid without disk cache (value iteration in a second)."""

    def __init__(self, graph, **kw):
        kw.setdefault("grid_params", GridParams(resolution=1.0))
        kw["cache_dir"] = None
        super().__init__(graph, **kw)


@pytest.fixture
def coarse_rl(monkeypatch):
    monkeypatch.setattr(rl_module, "RLPredictor", _CoarseRL)
    rl_baseline.cache_clear()
    yield
    rl_baseline.cache_clear()


def _states(graph, n_random: int = 8, seed: int = 0) -> np.ndarray:
    """Edge midpoints (on the map), the same reversed, random points of the bounding box
    (mostly off the strips) and two far points (off the RL grid) [x, y, v, theta]."""
    arr = graph.arrays()
    mid = arr["p0"] + arr["direction"] * arr["length"][:, None] / 2
    on = np.column_stack([mid, np.full(len(mid), 1.2), arr["heading"]])[::2]
    rev = on[:3].copy()
    rev[:, 3] += np.pi
    rng = np.random.default_rng(seed)
    lo, hi = arr["p0"].min(axis=0), arr["p0"].max(axis=0)
    rand = np.column_stack(
        [
            rng.uniform(lo, hi, (n_random, 2)),
            rng.uniform(0, 2, n_random),
            rng.uniform(-np.pi, np.pi, n_random),
        ]
    )
    far = np.array([[lo[0] - 400.0, lo[1] - 400.0, 1.0, 0.0], [hi[0] + 300, hi[1], 0.5, 2.0]])
    return np.vstack([on, rev, rand, far])


def _histories(states: np.ndarray, n: int = 11, ts: float = 0.1) -> list[np.ndarray]:
    """Straight pasts at each state's velocity, oldest first, ending at the state [m]."""
    t = ts * np.arange(-(n - 1), 1)[:, None]
    return [s[:2] + s[2] * t * np.array([np.cos(s[3]), np.sin(s[3])]) for s in states]


def assert_same(a, b, what: str = "") -> None:
    """Two predictions equal to 1e-12 (branches, weights, means, covariances, samples)."""
    assert (a.ts, a.horizon, a.n_branches) == (b.ts, b.horizon, b.n_branches), what
    for x, y in zip(a.branches, b.branches, strict=True):
        assert x.edges == y.edges, what
        assert abs(x.weight - y.weight) <= 1e-12, what
        np.testing.assert_allclose(x.means, y.means, rtol=0, atol=1e-12, err_msg=what)
        np.testing.assert_allclose(x.covs, y.covs, rtol=0, atol=1e-12, err_msg=what)
        assert (x.samples is None) == (y.samples is None), what
        np.testing.assert_allclose(
            np.asarray(x.samples if x.samples is not None else 0.0),
            np.asarray(y.samples if y.samples is not None else 0.0),
            rtol=0,
            atol=1e-12,
            err_msg=what,
        )


# --------------------------------------------------------------------------- frozen old code
def _accepts(obj, method, argument):
    try:
        return argument in inspect.signature(getattr(obj, method)).parameters
    except (TypeError, ValueError, AttributeError):
        return False


class _OldOffGridFallback:
    """Frozen copy of ``runner.OffGridFallback`` (before the registry)."""

    def __init__(self, primary, fallback):
        self.primary, self.fallback = primary, fallback
        self.name, self.ts = primary.name, primary.ts
        self.n_fallback = 0

    def predict(self, state, *, horizon, cov0=None, history=None):
        try:
            if history is not None and _accepts(self.primary, "predict", "history"):
                return self.primary.predict(state, horizon=horizon, cov0=cov0, history=history)
            return self.primary.predict(state, horizon=horizon, cov0=cov0)
        except MapError:
            self.n_fallback += 1
            return self.fallback.predict(state, horizon=horizon, cov0=cov0)


def _old_evaluation(
    name,
    graph,
    *,
    params=None,
    cv_accel_noise=0.3,
    ts=0.1,
    lqr_initial_cov=None,
    cv_initial_cov=None,
    imm_set="dut",
):
    """Frozen copy of ``runner.build_predictors`` (one name, its default off_map="nearest")."""
    from prediction.imm import IMMPredictor, imm_params, imm_turn_priors

    params = params or ModelParams(ts=ts)
    if name in ("lqr", "lqr-relinearised"):
        return LQRPredictor(
            graph,
            params,
            model="reference" if name == "lqr" else "relinearised",
            off_map="nearest",
            initial_cov=lqr_initial_cov,
            name=name,
        )
    if name == "cv":
        return ConstantVelocityPredictor(ts, cv_accel_noise, initial_cov=cv_initial_cov)
    if name == "imm":
        ip = imm_params(imm_set)
        return IMMPredictor(
            graph,
            ip if abs(ip.ts - ts) < 1e-12 else ip.resampled(ts),
            turn_priors=imm_turn_priors(imm_set, graph),
            name="imm",
        )
    assert name == "rl"
    return _OldOffGridFallback(
        rl_module.RLPredictor(graph, params=rl_module.RLParams(ts=ts)),
        ConstantVelocityPredictor(ts, cv_accel_noise, initial_cov=cv_initial_cov),
    )


def _old_predict_batch(predictor, states, horizon, histories):
    """Frozen copy of ``runner.predict_batch``."""
    if hasattr(predictor, "predict_many"):
        if histories is not None and _accepts(predictor, "predict_many", "histories"):
            return predictor.predict_many(states, horizon=horizon, histories=histories)
        return predictor.predict_many(states, horizon=horizon)
    if histories is not None and _accepts(predictor, "predict", "history"):
        return [
            predictor.predict(s, horizon=horizon, history=h) for s, h in zip(states, histories, strict=True)
        ]
    return [predictor.predict(s, horizon=horizon) for s in states]


def _old_closed_loop(name, graph, *, tracks=None, ts=0.1, confidence=0.99, chance_form="halfplane"):
    """Frozen copy of ``scenarios.predictors.make_predictor`` (before the registry)."""
    from prediction.imm import IMMPredictor, imm_params

    if name in ("lqr", "lqr-relinearised"):
        return LQRPredictor(
            graph,
            model="reference" if name == "lqr" else "relinearised",
            off_map=ConstantVelocityPredictor(ts),
            name=name,
        )
    if name == "cv":
        return ConstantVelocityPredictor(ts)
    if name == "imm":
        p = imm_params("dut")
        return TrackingPredictor(
            IMMPredictor(graph, p if abs(p.ts - ts) < 1e-12 else p.resampled(ts), name="imm")
        )
    if name == "rl":
        return rl_module.RLPredictor(graph, ts=ts, name="rl")
    if name == "none":
        return StaticPredictor(ts, confidence=confidence, chance_form=chance_form)
    assert name == "oracle"
    return OraclePredictor(tracks, ts)


def _old_closed_loop_predict(predictor, states, ids, time_s, horizon, fallback):
    """Frozen copy of ``scenarios.closed_loop._predict`` with its ``cv_fallback``."""
    if isinstance(predictor, OraclePredictor):
        return predictor.predict_tracks(ids, time_s, horizon=horizon)
    if hasattr(predictor, "observe"):
        predictor.observe(ids, states, time_s)
        preds = predictor.predict_ids(ids, horizon=horizon)
        return [
            p if p is not None else predictor.predict(s, horizon=horizon)
            for p, s in zip(preds, states, strict=True)
        ]
    if hasattr(predictor, "predict_many"):
        try:
            return list(predictor.predict_many(states, horizon=horizon))
        except MapError:
            pass
    out = []
    for s in states:
        try:
            out.append(predictor.predict(s, horizon=horizon))
        except MapError:
            out.append(fallback.predict(s, horizon=horizon))
    return out


# --------------------------------------------------------------------------- the tables
def test_names_and_descriptions_are_unique_and_complete():
    for table in (PREDICTORS, CLOSED_LOOP_PREDICTORS):
        names = table.names()
        descriptions = [s.description for s in table.specs]
        assert len(set(names)) == len(names) and len(set(descriptions)) == len(descriptions)
        assert all(len(d) > 20 for d in descriptions)
    assert predictor_names() == ("lqr", "lqr-relinearised", "cv", "imm", "rl")
    assert PREDICTOR_NAMES == predictor_names() + ("none", "oracle")
    assert {s.name for s in PREDICTORS.specs if s.needs_map} == {"lqr", "lqr-relinearised", "imm", "rl"}
    # the closed loop shares every spec but imm (run as a tracker) with the prediction table
    shared = [n for n in predictor_names() if n != "imm"]
    assert [CLOSED_LOOP_PREDICTORS.spec(n) for n in shared] == [PREDICTORS.spec(n) for n in shared]
    assert CLOSED_LOOP_PREDICTORS.spec("imm") is not PREDICTORS.spec("imm")
    assert "none" not in PREDICTORS and "oracle" not in PREDICTORS  # extended, not mutated
    lines = CLOSED_LOOP_PREDICTORS.describe().splitlines()
    assert [line.split(": ")[0] for line in lines] == list(PREDICTOR_NAMES)


def test_a_table_refuses_duplicates():
    spec = PREDICTORS.spec("cv")
    with pytest.raises(ParameterError, match="registered twice"):
        PredictorRegistry([spec, spec])
    twin = PredictorSpec("cv2", spec.description, False, spec.factory)
    with pytest.raises(ParameterError, match="descriptions must be unique"):
        PredictorRegistry([spec, twin])
    with pytest.raises(ParameterError, match="at least one"):
        PredictorRegistry([])


def test_unknown_names_list_the_known_ones():
    with pytest.raises(ParameterError, match="unknown predictor 'magic'") as exc:
        make_predictor("magic", get_map("paper_intersection"))
    assert all(n in str(exc.value) for n in predictor_names())
    with pytest.raises(ScenarioError, match="unknown predictor 'magic'") as exc:
        closed_loop_make("magic", walk_graph())
    assert all(n in str(exc.value) for n in PREDICTOR_NAMES)
    with pytest.raises(ParameterError, match="unknown predictor 'oracle'"):
        build_predictors(["oracle"], get_map("paper_intersection"))  # closed loop only


def test_help_texts_come_from_the_table():
    from scenarios.cli import build_parser

    text = " ".join(
        a.help or ""
        for p in build_parser()._subparsers._group_actions[0].choices.values()
        for a in p._actions
    )
    assert PREDICTORS.help_text() == "lqr, lqr-relinearised, cv, imm or rl"
    assert CLOSED_LOOP_PREDICTORS.help_text() in text  # pedmpc demo --predictor
    assert ", ".join(predictor_names()) in text  # pedmpc evaluate --predictors
    assert PREDICTORS.spec("rl").description in text  # pedmpc predict --predictor


@pytest.mark.parametrize("name", predictor_names())
def test_every_name_builds_and_predicts_on_the_paper_map(name, coarse_rl):
    p = make_predictor(name, get_map("paper_intersection"))
    pred = p.predict(X0, horizon=H)
    assert p.name == name and p.ts == 0.1 and pred.horizon == H and pred.n_branches >= 1
    np.testing.assert_allclose(pred.means[:, 0, :2], np.tile(X0[:2], (pred.n_branches, 1)), atol=0.5)


@pytest.mark.parametrize("name", [n for n in PREDICTOR_NAMES if n != "oracle"])
def test_every_closed_loop_name_builds_on_the_scenario_map(name, coarse_rl):
    p = closed_loop_make(name, walk_graph())
    assert p.name == name and p.predict(np.array([0.0, -30.0, 1.3, 0.0]), horizon=H).n_branches


def test_oracle_says_it_needs_the_tracks():
    with pytest.raises(ScenarioError, match="needs the episode's pedestrian tracks"):
        closed_loop_make("oracle", walk_graph())
    tracks = episode_tracks(load_scenario("crossing_straight"), 0)
    assert isinstance(closed_loop_make("oracle", walk_graph(), tracks=tracks), OraclePredictor)


@pytest.mark.parametrize("name", ["lqr", "lqr-relinearised", "imm", "rl"])
def test_map_predictors_say_they_need_a_map(name):
    with pytest.raises(ParameterError, match=f"'{name}' needs a map.*without one: cv"):
        make_predictor(name, None)
    with pytest.raises(ScenarioError, match="needs a map"):
        CLOSED_LOOP_PREDICTORS.make(name, None)
    assert isinstance(make_predictor("cv", None), ConstantVelocityPredictor)


def test_closed_loop_table_takes_plain_options():
    none = CLOSED_LOOP_PREDICTORS.make("none", None, options=PredictorOptions(ts=0.2))
    assert isinstance(none, StaticPredictor) and none.ts == 0.2
    with pytest.raises(ParameterError, match="options must be PredictorOptions, got dict"):
        make_predictor("cv", None, options={"ts": 0.2})


# --------------------------------------------------------------------------- options
@pytest.mark.parametrize(
    "kw, fragment",
    [
        ({"off_map": "skip"}, "off_map must be one of"),
        ({"ts": 0.0}, "ts"),
        ({"cv_accel_noise": -1.0}, "cv_accel_noise"),
        ({"params": ModelParams(ts=0.2)}, "params.ts = 0.2 s but ts = 0.1 s"),
        ({"lqr_initial_cov": -np.eye(4)}, "lqr_initial_cov must be positive semi-definite"),
    ],
)
def test_bad_options_are_named(kw, fragment):
    with pytest.raises(ParameterError, match=fragment):
        PredictorOptions(**kw)


def test_a_covariance_of_the_wrong_shape_is_named():
    with pytest.raises(InputError, match="cv_initial_cov must have shape \\(4, 4\\)"):
        PredictorOptions(cv_initial_cov=np.eye(3))


def test_build_predictors_refuses_unknown_options():
    with pytest.raises(ParameterError, match="unknown predictor options \\['noise'\\]"):
        build_predictors(["cv"], None, noise=1.0)


def test_off_map_policy_is_one_option():
    graph = get_map("paper_intersection")
    off = np.array([30.0, 30.0, 1.0, 0.0])  # on no strip
    default = make_predictor("lqr", graph)
    assert PredictorOptions().off_map == "fallback" and isinstance(default, FallbackPredictor)
    fell = default.predict(off, horizon=H)
    assert default.n_fallback == 1 and fell.branches[0].edges == ()
    nearest = make_predictor("lqr", graph, options=PredictorOptions(off_map="nearest"))
    assert isinstance(nearest, LQRPredictor) and nearest.predict(off, horizon=H).branches[0].edges
    strict = make_predictor("lqr", graph, options=PredictorOptions(off_map="error"))
    with pytest.raises(MapError, match="on no walking strip"):
        strict.predict(off, horizon=H)
    # the evaluation sets the protocol's policy explicitly
    assert isinstance(build_predictors(["lqr"], graph)["lqr"], LQRPredictor)


# --------------------------------------------------------------------------- the fallback
class _Picky:
    """Rejects x < 0 with MapError, NaN speed with InputError; records histories."""

    name, ts = "picky", 0.1

    def __init__(self):
        self.cv = ConstantVelocityPredictor(0.1)
        self.seen: list = []

    def predict(self, state, *, horizon, cov0=None, history=None):
        if np.isnan(state[2]):
            raise InputError("state[2] is not finite")
        if state[0] < 0:
            raise MapError("off the grid")
        self.seen.append(None if history is None else len(history))
        return self.cv.predict(state, horizon=horizon, cov0=cov0)


def test_fallback_catches_the_documented_error_only_and_counts():
    p = with_cv_fallback(_Picky(), ts=0.1, accel_noise=1.0)
    states = np.array([[1.0, 0, 1, 0], [-1.0, 0, 1, 0], [-2.0, 1, 1, 0]])
    out = predict_batch(p, states, 5, [np.zeros((3, 2)), np.zeros((4, 2)), np.zeros((5, 2))])
    assert len(out) == 3 and p.n_fallback == 2 and p.primary.seen == [3]
    assert p.name == "picky" and p.ts == 0.1
    assert_same(out[1], ConstantVelocityPredictor(0.1, 1.0).predict(states[1], horizon=5))
    with pytest.raises(InputError, match="not finite"):
        p.predict(np.array([1.0, 0.0, np.nan, 0.0]), horizon=5)
    with pytest.raises(ZeroDivisionError):  # not a "cannot predict here" error: propagates
        FallbackPredictor(
            type("Bad", (), {"ts": 0.1, "predict": lambda self, s, **k: 1 / 0})(),
            ConstantVelocityPredictor(0.1),
        ).predict(states[0], horizon=5)
    assert p.n_fallback == 2


def test_fallback_batches_when_it_can_and_checks_ts():
    graph = get_map("paper_intersection")
    lqr = LQRPredictor(graph)  # off_map="error"
    p = with_cv_fallback(lqr, ts=0.1, initial_cov=lqr.initial_cov)
    on = np.array([X0, [-3.5, -8.0, 1.0, np.pi / 2]])
    batch = p.predict_many(on, horizon=H)
    assert p.n_fallback == 0 and [b.n_branches for b in batch] == [
        q.n_branches for q in lqr.predict_many(on, horizon=H)
    ]
    mixed = p.predict_many(np.vstack([on, [[30.0, 30.0, 1.0, 0.0]]]), horizon=H)
    assert p.n_fallback == 1 and len(mixed) == 3
    for a, b in zip(mixed[:2], batch, strict=True):
        assert_same(a, b)
    with pytest.raises(ParameterError, match="same sampling time"):
        FallbackPredictor(lqr, ConstantVelocityPredictor(0.2))


def test_closed_loop_wraps_objects_once():
    tracks = episode_tracks(load_scenario("crossing_straight"), 0)
    lqr = LQRPredictor(walk_graph())
    wrapped = closed_loop_predictor(lqr, tracks, 0.1, confidence=0.99, chance_form="halfplane")
    assert isinstance(wrapped, FallbackPredictor) and wrapped.primary is lqr
    named = closed_loop_predictor("lqr", tracks, 0.1, confidence=0.99, chance_form="halfplane")
    assert isinstance(named, FallbackPredictor) and isinstance(named.primary, LQRPredictor)
    same = closed_loop_predictor(named, tracks, 0.1, confidence=0.99, chance_form="halfplane")
    assert same is named


# --------------------------------------------------------------------------- old == new
IDENTIFIED = "identified"


def _evaluation_options(variant: str) -> dict:
    if variant != IDENTIFIED:
        return {}
    from prediction.evaluation.identification import identified_set

    ident = identified_set("dut")
    return {
        "params": ident.params,
        "cv_accel_noise": ident.cv_accel_noise,
        "lqr_initial_cov": ident.lqr_initial_cov,
        "cv_initial_cov": ident.cv_initial_cov,
    }


@pytest.mark.parametrize("map_name", ["paper_intersection", "dut_intersection"])
@pytest.mark.parametrize("variant", ["paper", IDENTIFIED])
@pytest.mark.parametrize("name", predictor_names())
def test_evaluation_predictors_are_unchanged(name, variant, map_name, coarse_rl):
    graph = get_map(map_name)
    states = _states(graph, n_random=4 if name == "lqr-relinearised" else 8)
    hist = _histories(states)
    kw = _evaluation_options(variant)
    old, new = _old_evaluation(name, graph, **kw), build_predictors([name], graph, **kw)[name]
    a = _old_predict_batch(old, states, H, hist)
    b = predict_batch(new, states, H, hist)
    assert len(a) == len(b) == len(states)
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        assert_same(x, y, f"{name} {variant} {map_name} state {i}")
    assert getattr(old, "n_fallback", 0) == getattr(new, "n_fallback", 0)
    assert getattr(old, "history_s", None) == getattr(new, "history_s", None)
    assert new.name == name


def test_evaluation_rl_fallback_is_exercised(coarse_rl):
    graph = get_map("paper_intersection")
    states = _states(graph)
    p = build_predictors(["rl"], graph)["rl"]
    predict_batch(p, states, H, _histories(states))
    assert p.n_fallback >= 2  # the two far states at least


@pytest.mark.parametrize("map_name", ["scenario", "paper_intersection"])
@pytest.mark.parametrize("name", ["lqr", "lqr-relinearised", "cv", "rl", "none"])
def test_closed_loop_predictors_are_unchanged(name, map_name, coarse_rl):
    graph = walk_graph() if map_name == "scenario" else get_map(map_name)
    states = _states(graph, n_random=4 if name == "lqr-relinearised" else 8)
    ids = list(range(len(states)))
    old = _old_closed_loop(name, graph, confidence=0.95, chance_form="ellipse")
    new = closed_loop_make(name, graph, confidence=0.95, chance_form="ellipse")
    a = _old_closed_loop_predict(old, states, ids, 0.0, H, ConstantVelocityPredictor(0.1))
    b = _predict(new, states, ids, 0.0, H)
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        assert_same(x, y, f"{name} {map_name} state {i}")
    assert len(b) == len(states)


def test_closed_loop_lqr_fallback_is_exercised():
    graph = walk_graph()
    states = _states(graph)
    p = closed_loop_make("lqr", graph)
    _predict(p, states, list(range(len(states))), 0.0, H)
    assert p.n_fallback >= 3


def test_closed_loop_imm_tracker_is_unchanged():
    graph = walk_graph()
    old, new = _old_closed_loop("imm", graph), closed_loop_make("imm", graph)
    assert isinstance(new, TrackingPredictor)
    start = _states(graph, n_random=3)[:6]
    v = start[:, 2:3] * np.column_stack([np.cos(start[:, 3]), np.sin(start[:, 3])])
    for k in range(12):
        obs = start.copy()
        obs[:, :2] += 0.1 * k * v
        ids = [0, 1, 2, 3, 4, 5] if k % 4 else [0, 2, 4]
        a = _old_closed_loop_predict(old, obs[ids], ids, 0.1 * k, H, None)
        b = _predict(new, obs[ids], ids, 0.1 * k, H)
        assert len(a) == len(b) == len(ids)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y, f"step {k}")


def test_closed_loop_oracle_is_unchanged():
    tracks = episode_tracks(load_scenario("several_pedestrians"), 1)
    old = _old_closed_loop("oracle", walk_graph(), tracks=tracks)
    new = closed_loop_predictor("oracle", tracks, 0.1, confidence=0.99, chance_form="halfplane")
    states, active = tracks.at(2.0)
    ids = [int(i) for i in np.flatnonzero(active)]
    assert ids
    a = _old_closed_loop_predict(old, states[ids], ids, 2.0, H, None)
    for x, y in zip(a, _predict(new, states[ids], ids, 2.0, H), strict=True):
        assert_same(x, y)


def test_rl_is_built_once_per_process_and_map(coarse_rl):
    graph = get_map("paper_intersection")
    a, b = make_predictor("rl", graph), closed_loop_make("rl", graph)
    assert a is not b and a.primary is b.primary is rl_baseline(graph, 0.1)
    assert a.n_fallback == b.n_fallback == 0
