"""Declared studies without Ray: the parser's strict keys, the lazy task generator and its shards,
the streamed summary (the same table in any completion order), and the missing-Ray error."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import tracemalloc
from pathlib import Path

import pytest

from scenarios.spec import load_scenario
from scenarios.study import StudyError, load_study, parse_shards, parse_study, summarize_study
from scenarios.sweep import split_references, summarize
from scenarios.sweep_store import EpisodeStore, sweep_tasks, task_key

REPO = Path(__file__).resolve().parents[1]
BIG = {
    "schema": "pedmpc-study/1",
    "name": "big",
    "shard_size": 1000,
    "scenarios": ["sidewalk_walkers", "crossing_straight"],
    "predictors": ["lqr", "cv", "none", "oracle"],
    "seeds": {"start": 0, "count": 6250},
    "planner": {"confidence": [0.95, 0.99]},
}
"""2 option sets x (2 scenarios x 4 predictors x 6250 seeds + 2 references) = 100,004 tasks."""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "study.toml"
    path.write_text(text)
    return path


def test_a_100k_study_is_accepted_sharded_and_generated_lazily():
    study = parse_study(BIG, check_planner=False)
    assert study.n_tasks == 100_004 and study.n_shards == 101
    assert len(study.shard_range(100)) == 4 and study.shard_range(0, 101) == range(100_004)
    span = study.shard_range(0)
    first = [t.key for t in study.tasks(span.start, span.stop)]
    assert len(first) == 1000
    assert first[0] == task_key("sidewalk_walkers", "lqr", 0, {"confidence": 0.95})
    assert first[-1] == task_key("sidewalk_walkers", "lqr", 999, {"confidence": 0.95})
    last = study.task(study.n_tasks - 1)
    assert last.key == task_key("crossing_straight[empty]", "none", 0, {"confidence": 0.99})
    for i in random.Random(0).sample(range(study.n_tasks), 300) + [0, 50_001, 100_003]:
        assert study.index_of(study.task(i).key) == i
    assert study.index_of(task_key("sidewalk_walkers", "lqr", 6250, {"confidence": 0.95})) is None
    assert study.index_of(task_key("sidewalk_walkers", "lqr", 0, {"confidence": 0.9})) is None
    assert study.index_of("not json") is None
    tracemalloc.start()
    n = sum(1 for _ in study.tasks())
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert n == 100_004 and peak < 100_000  # bytes: one task at a time, not 100,004 of them


def test_the_study_order_is_the_sweep_order_per_option_set():
    data = {**BIG, "seeds": {"start": 5, "count": 3}, "planner": {}}
    study = parse_study(data, check_planner=False)
    scenarios = [load_scenario(n) for n in BIG["scenarios"]]
    expected = [t.key for t in sweep_tasks(scenarios, BIG["predictors"], range(5, 8))]
    assert [t.key for t in study.tasks()] == expected and study.option_sets == [()]


def test_shards_option():
    study = parse_study(BIG, check_planner=False)
    assert parse_shards(None, study) == (0, 101)
    assert parse_shards("0:1", study) == (0, 1) and parse_shards("3", study) == (3, 4)
    assert parse_shards("99:", study) == (99, 101) and parse_shards(":2", study) == (0, 2)
    for bad in ("2:1", "0:102", "a:b", "1:2:3", "-1:2"):
        with pytest.raises(StudyError, match="--shards"):
            parse_shards(bad, study)
    with pytest.raises(StudyError, match="101 shard"):
        parse_shards("0:200", study)


HEAD = 'schema = "pedmpc-study/1"\nscenarios = ["sidewalk_walkers"]\npredictors = ["none"]\n'
SEEDS = "[seeds]\ncount = 2\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("colour = 1\n" + SEEDS, r"study file '.*study.toml' \(top level\): unknown key\(s\) \['colour'\]"),
        ("[seeds]\nstart = 0\ncount = 2\nstop = 4\n", r"\[seeds\]: unknown key\(s\) \['stop'\]"),
        ("[seeds]\nstart = 0\n", r"\[seeds\]: 'count' .* is required"),
        ("[seeds]\nstart = 0\ncount = 0\n", r"\[seeds\]: 'count' must be an integer >= 1, got 0"),
        ("shard_size = 'big'\n" + SEEDS, r"\(top level\): 'shard_size' must be an integer >= 1"),
        (SEEDS + "[planner]\nconfidence = []\n", r"\[planner\]: 'confidence' must be a value or a"),
        (SEEDS + "[planner]\nconfidence = [0.9, 0.9]\n", r"'confidence' lists a value twice"),
        (SEEDS + "[planner]\ncolour = ['red']\n", r"\[planner\]: option set \{'colour': 'red'\}: .*colour"),
        ("", r"a \[seeds\] table with 'start' and 'count' is required"),
    ],
)
def test_a_bad_study_file_is_refused_naming_file_table_and_key(tmp_path, text, message):
    with pytest.raises(StudyError, match=message):
        load_study(_write(tmp_path, HEAD + text))


def test_bad_scenarios_and_predictors_are_named(tmp_path):
    base = {"schema": "pedmpc-study/1", "seeds": {"count": 1}}
    with pytest.raises(StudyError, match="'scenarios': 'nowhere'"):
        parse_study({**base, "scenarios": ["nowhere"], "predictors": ["cv"]})
    with pytest.raises(StudyError, match=r"'predictors': unknown \['magic'\]"):
        parse_study({**base, "scenarios": ["sidewalk_walkers"], "predictors": ["magic"]})
    with pytest.raises(StudyError, match="selected twice"):
        parse_study(
            {**base, "scenarios": ["crossing_straight", "tag:crossing"], "predictors": ["cv"]},
            check_planner=False,
        )
    with pytest.raises(StudyError, match="'schema' must be 'pedmpc-study/1'"):
        parse_study(
            {**base, "schema": "pedmpc-study/0", "scenarios": ["sidewalk_walkers"], "predictors": ["cv"]}
        )
    (tmp_path / "mine.toml").write_text(
        (REPO / "scenarios" / "library" / "sidewalk_walkers.toml").read_text()
    )
    study = load_study(
        _write(
            tmp_path,
            'schema = "pedmpc-study/1"\nscenarios = ["mine.toml"]\npredictors = ["cv"]\n[seeds]\ncount = 1\n',
        )
    )
    assert study.name == "study" and study.n_tasks == 2  # found next to the study file


def _fake_row(task, rng: random.Random) -> dict:
    if rng.random() < 0.1 and not task.is_reference:
        return {
            "key": task.key,
            "scenario": task.scenario.name,
            "predictor": task.predictor,
            "seed": task.seed,
            "status": "error",
            "error": "RuntimeError: x",
        }
    return {
        "key": task.key,
        "scenario": task.scenario.name,
        "predictor": task.predictor,
        "seed": task.seed,
        "status": "ok",
        "error": "",
        "collision": rng.random() < 0.2,
        "min_clearance": rng.choice([rng.uniform(-0.5, 3.0), float("inf")]),
        "goal_reached": rng.random() < 0.9,
        "time_to_goal": rng.uniform(9.0, 20.0),
        "n_steps": rng.randint(90, 200),
        "fallback_count": rng.randint(0, 3),
        "solve_ms_median": rng.uniform(2, 9),
        "solve_ms_p95": rng.uniform(5, 20),
        "max_decel": rng.uniform(0, 6),
        "real_time_factor": rng.uniform(5, 30),
        "yield_time": rng.choice([rng.uniform(9, 20), float("inf")]),
        "occupancy_time": rng.uniform(9, 15),
    }


@pytest.mark.parametrize("scenarios", [BIG["scenarios"], ["crossing_straight"]])
def test_the_streamed_summary_is_the_sweep_summary_in_any_completion_order(tmp_path, scenarios):
    data = {
        **BIG,
        "seeds": {"start": 0, "count": 7},
        "predictors": ["lqr", "cv", "none"],
        "scenarios": scenarios,
    }
    study = parse_study(data, check_planner=False)
    rng = random.Random(1)
    rows = [_fake_row(t, rng) for t in study.tasks()]
    for r in rows[::5]:  # rows without the reference fields (older rows)
        r.pop("yield_time", None)
        r.pop("occupancy_time", None)
    results = []
    for order in range(3):
        shuffled = rows[:] if order == 0 else random.Random(order).sample(rows, len(rows))
        store = EpisodeStore(tmp_path / f"e{order}.jsonl")
        with store:
            for r in shuffled:
                store.append(r)
        results.append(summarize_study(study, store))
    assert json.dumps(results[0]) == json.dumps(results[1]) == json.dumps(results[2])
    for o, opts in enumerate(study.option_sets):  # equals the sweep's summary, option set by set
        mine = [r for r in rows if study.index_of(r["key"]) // study.tasks_per_option_set == o]
        episodes, empty = split_references(mine)
        got = [d for d in results[0]["summary"] if d["planner_options"] == dict(opts)]
        want = summarize(episodes, empty)
        assert json.dumps(
            [{k: v for k, v in d.items() if k != "planner_options"} for d in got]
        ) == json.dumps(want)
        got = [d for d in results[0]["per_scenario"] if d["planner_options"] == dict(opts)]
        assert json.dumps(
            [{k: v for k, v in d.items() if k != "planner_options"} for d in got]
        ) == json.dumps(summarize(episodes, empty, by_scenario=True))
    assert results[0]["counts"]["total"] == study.n_tasks


def _cli(args: list[str], tmp_path: Path, *, hide_ray: bool = False) -> subprocess.CompletedProcess:
    code = (
        "import sys\n"
        + ("sys.modules['ray'] = None\n" if hide_ray else "")
        + "from scenarios.cli import main\nrc = main(sys.argv[1:])\n"
        + "print('RAY IMPORTED' if sys.modules.get('ray') else 'no ray', file=sys.stderr)\n"
        + "sys.exit(rc)\n"
    )
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]),
    }
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_missing_ray_is_a_usage_error_naming_the_extra(tmp_path):
    args = [
        "scenario",
        "sweep",
        "--scenarios",
        "sidewalk_walkers",
        "--predictor",
        "none",
        "--seeds",
        "1",
        "--backend",
        "ray",
        "--out",
        "a",
    ]
    proc = _cli(args, tmp_path, hide_ray=True)
    assert proc.returncode == 2, proc.stderr
    assert "--backend ray needs Ray" in proc.stderr and "pedmpc[cluster]" in proc.stderr
    assert "ray>=2.9" in proc.stderr and not (tmp_path / "a").exists()
    proc = _cli(["scenario", "sweep", "--seeds", "1", "--address", "auto"], tmp_path)
    assert proc.returncode == 2 and "only used with --backend ray" in proc.stderr


def test_grid_options_do_not_mix_with_a_study(tmp_path):
    path = _write(
        tmp_path,
        'schema = "pedmpc-study/1"\nscenarios = ["sidewalk_walkers"]\n'
        'predictors = ["none"]\n[seeds]\ncount = 1\n',
    )
    proc = _cli(["scenario", "sweep", "--study", str(path), "--seeds", "3"], tmp_path)
    assert proc.returncode == 2 and "drop --seeds" in proc.stderr
    proc = _cli(["scenario", "sweep", "--shards", "0:1"], tmp_path)
    assert proc.returncode == 2 and "--shards needs --study" in proc.stderr


def test_the_documented_example_study_parses(tmp_path):
    text = (REPO / "docs" / "cluster.md").read_text()
    example = text.split("```toml\n", 1)[1].split("```", 1)[0]
    study = load_study(_write(tmp_path, example))  # the planner accepts every option set
    assert study.name == "confidence-grid" and len(study.option_sets) == 4
    assert study.n_tasks == 25_632 and study.n_shards == 26  # the figures the text gives
