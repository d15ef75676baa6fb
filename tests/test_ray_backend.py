"""The Ray backend: a sweep gives the local rows, a killed worker loses and duplicates nothing
(sweep rows and map results), a study run in part on Ray and resumed locally gives the
uninterrupted local table, Ctrl-C on a Ray started for the run and ``--resume`` to the
uninterrupted table, fold fits on Ray, and ``pedmpc evaluate`` on Ray with the local numbers.

The episodes are ``sidewalk_walkers`` (no conflict: the cheapest) with the ``none`` and ``cv``
predictors on one seed (three tasks with the reference run); one local Ray with 2 CPUs
serves the in-process tests.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

ray = pytest.importorskip(
    "ray", reason="the Ray backend needs the 'cluster' extra (pip install 'pedmpc[cluster]')"
)

from scenarios.backends import BackendError, RayExecutor  # noqa: E402
from scenarios.cli import main  # noqa: E402
from scenarios.spec import load_scenario  # noqa: E402
from scenarios.study import parse_study, stream_study  # noqa: E402
from scenarios.sweep import run_task, run_tasks  # noqa: E402
from scenarios.sweep_store import EPISODES, MANIFEST, EpisodeStore, sweep_tasks  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TIMING = {
    "solve_ms_mean",
    "solve_ms_median",
    "solve_ms_p95",
    "solve_ms_max",
    "wall_time_s",
    "real_time_factor",
    "real_time_factor_median",
}
STUDY = """schema = "pedmpc-study/1"
name = "tiny"
scenarios = ["sidewalk_walkers"]
predictors = ["none", "cv"]
shard_size = 2

[seeds]
start = 0
count = 1
"""


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One local Ray (2 CPUs) for the in-process tests; the workers unpickle this module's
    functions by value (they need not import the tests)."""
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    yield
    ray.shutdown()


def _no_timing(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in TIMING}


def _tasks() -> list:
    return sweep_tasks([load_scenario("sidewalk_walkers")], ["none", "cv"], [0])


@functools.cache
def _local_rows() -> tuple[str, ...]:
    """The local backend's rows (one process), without timing fields, in task order."""
    rows = run_tasks(_tasks(), workers=1, progress=False)
    return tuple(json.dumps(_no_timing(r), sort_keys=True) for r in rows)


def test_ray_gives_the_local_rows_row_by_row():
    rows = run_tasks(_tasks(), workers=2, progress=False, backend="ray")
    assert [r["key"] for r in rows] == [t.key for t in _tasks()]  # task order
    assert tuple(json.dumps(_no_timing(r), sort_keys=True) for r in rows) == _local_rows()


def _die_once(marker_dir: str, task):
    """Kill this worker process on the first attempt of every task but the reference run (a
    marker file remembers the attempt); Ray runs the task again on a fresh worker."""
    marker = Path(marker_dir) / f"{task.predictor}-{task.seed}.died"
    if not task.is_reference and not marker.exists():
        marker.write_text(str(os.getpid()))
        os._exit(1)
    return run_task(task)


def test_a_killed_worker_loses_and_duplicates_nothing(tmp_path):
    study = parse_study(tomllib.loads(STUDY), check_planner=False)
    store = EpisodeStore(tmp_path / EPISODES)
    executor = RayExecutor(task_fn=functools.partial(_die_once, str(tmp_path)))
    assert stream_study(study, store, executor, progress=False) == 3
    assert len(list(tmp_path.glob("*.died"))) == 2  # both episodes killed their worker once
    keys = [json.loads(line)["key"] for line in (tmp_path / EPISODES).read_text().splitlines()]
    assert sorted(keys) == sorted(t.key for t in _tasks()) and len(keys) == 3  # each once
    rows = store.rows()
    assert all(r["status"] == "ok" for r in rows.values())
    assert tuple(json.dumps(_no_timing(rows[t.key]), sort_keys=True) for t in _tasks()) == _local_rows()
    assert executor.stats.planner_builds <= len(executor.stats.processes)  # reused per process


def _without_data_files(task):
    """Run ``task`` in a worker that cannot read the DUT files (the replayed tracks must come
    from the object store)."""
    import prediction.evaluation.datasets as datasets

    def refuse(*args, **kwargs):
        raise datasets.DataError("this worker reads no data files")

    read = datasets.load_dut
    datasets.load_dut = refuse
    try:
        return run_task(task)
    finally:
        datasets.load_dut = read


def test_replayed_tracks_reach_the_workers_through_the_object_store(tmp_path):
    from scenarios.backends import shared_data
    from scenarios.errors import ScenarioError
    from scenarios.replays import replay_candidates

    try:
        replay_candidates("dut")
    except ScenarioError as exc:
        pytest.skip(f"no DUT data here: {exc}")
    study = parse_study(
        tomllib.loads(
            STUDY.replace('"sidewalk_walkers"', '"dut_replay_crossing"').replace('["none", "cv"]', '["none"]')
        ),
        check_planner=False,
    )
    shared = shared_data(study.scenarios, study.predictors)
    assert len(shared["replays"]["dut"]["candidates"]) > 10
    store = EpisodeStore(tmp_path / EPISODES)
    executor = RayExecutor(task_fn=_without_data_files, shared=shared)
    assert stream_study(study, store, executor, progress=False) == 2
    rows = store.rows()
    assert [rows[t.key]["status"] for t in study.tasks()] == ["ok", "ok"], rows
    assert [json.dumps(_no_timing(rows[t.key]), sort_keys=True) for t in study.tasks()] == [
        json.dumps(_no_timing(run_task(t)), sort_keys=True) for t in study.tasks()
    ]


def _summary(folder: Path) -> list[dict[str, str]]:
    with (folder / "summary.csv").open() as fh:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(fh)]


def _rows(folder: Path) -> list[str]:
    lines = (folder / EPISODES).read_text().splitlines()
    return sorted(json.dumps(_no_timing(json.loads(line)), sort_keys=True) for line in lines)


def test_a_study_run_in_part_resumes_across_backends_to_the_local_table(tmp_path, monkeypatch, capsys):
    (tmp_path / "s.toml").write_text(STUDY.replace("shard_size = 2", "shard_size = 1"))
    monkeypatch.chdir(tmp_path)
    base = ["scenario", "sweep", "--study", "s.toml", "--no-progress"]
    assert main([*base, "--shards", "0:1", "--backend", "ray", "--out", "a"]) == 0
    assert len((tmp_path / "a" / EPISODES).read_text().splitlines()) == 1  # shard 0: 1 task
    manifest = json.loads((tmp_path / "a" / MANIFEST).read_text())
    assert manifest["status"] == "partial" and manifest["runs"][0]["backend"] == "ray"
    assert "--study s.toml --backend ray --no-progress --out a --resume" in capsys.readouterr().err
    assert main([*base, "--shards", "1:2", "--out", "a", "--resume", "--workers", "1"]) == 0
    assert main([*base, "--out", "a", "--resume", "--backend", "ray"]) == 0  # the rest on Ray
    assert "shards 0:3 (3 episodes, 2 already done)" in capsys.readouterr().err
    assert main([*base, "--out", "b", "--workers", "1"]) == 0  # uninterrupted, locally
    manifest = json.loads((tmp_path / "a" / MANIFEST).read_text())
    assert manifest["status"] == "complete" and manifest["episodes_done"] == 3
    assert [(r["backend"], r["shards"]) for r in manifest["runs"]] == [
        ("ray", "0:1"),
        ("local", "1:2"),
        ("ray", "0:3"),
    ]
    assert len((tmp_path / "a" / EPISODES).read_text().splitlines()) == 3  # nothing twice
    assert _rows(tmp_path / "a") == _rows(tmp_path / "b")
    assert _summary(tmp_path / "a") == _summary(tmp_path / "b")
    assert _no_solve_columns(tmp_path / "a") == _no_solve_columns(tmp_path / "b")


def _no_solve_columns(folder: Path) -> list[list[str]]:
    """table.md's table rows without the solve-time columns (timing)."""
    rows = [
        [c.strip() for c in line.strip("|").split("|")]
        for line in (folder / "table.md").read_text().splitlines()
        if line.startswith("|")
    ]
    keep = [i for i, name in enumerate(rows[0]) if not name.startswith("solve ms")]
    return [[r[i] for i in keep] for r in rows]


def test_a_study_with_an_unknown_key_is_refused_before_ray_starts(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(STUDY.replace("shard_size = 2", "shard_sise = 2"))
    args = [
        "scenario",
        "sweep",
        "--study",
        str(tmp_path / "s.toml"),
        "--backend",
        "ray",
        "--out",
        str(tmp_path / "a"),
    ]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"study file '{tmp_path / 's.toml'}' (top level): unknown key(s) ['shard_sise']" in err
    assert not (tmp_path / "a").exists()


def _env() -> dict[str, str]:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]),
    }


def test_the_local_backend_does_not_import_ray(tmp_path):
    code = (
        "import sys\nfrom scenarios.cli import main\n"
        "rc = main(['scenario', 'sweep', '--scenarios', 'sidewalk_walkers', '--predictor', "
        "'none', '--seeds', '1', '--workers', '1', '--no-progress', '--out', 'a'])\n"
        "print('ray' in sys.modules)\nsys.exit(rc)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "False"


def _ray_processes() -> set[int]:
    """Pids of raylet and GCS processes (Linux /proc)."""
    out = set()
    for comm in Path("/proc").glob("[0-9]*/comm"):
        try:
            if comm.read_text().strip() in ("raylet", "gcs_server"):
                out.add(int(comm.parent.name))
        except OSError:
            continue
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs Linux /proc")
def test_ctrl_c_stops_a_ray_started_for_the_run_and_resume_completes_the_table(tmp_path, monkeypatch):
    before = _ray_processes()
    args = [
        "scenario",
        "sweep",
        "--scenarios",
        "sidewalk_walkers",
        "--predictor",
        "none,cv",
        "--seeds",
        "6",
        "--backend",
        "ray",
        "--workers",
        "2",
        "--no-progress",
        "--out",
        "a",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", *args],
        cwd=tmp_path,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        process_group=0,
    )
    jsonl, deadline = tmp_path / "a" / EPISODES, time.monotonic() + 90
    while not (jsonl.is_file() and jsonl.read_text().count("\n") >= 1):
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline, "no episode finished within 90 s"
        time.sleep(0.05)
    started = _ray_processes() - before
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert time.monotonic() - t0 < 15.0
    assert "resume with: pedmpc scenario sweep" in err and "--backend ray" in err
    assert json.loads((tmp_path / "a" / MANIFEST).read_text())["status"] == "interrupted"
    done = EpisodeStore(tmp_path / "a" / EPISODES).rows()
    assert 1 <= len(done) < 13 and all(r["status"] == "ok" for r in done.values())
    time.sleep(1.0)
    assert started and not (started & _ray_processes())  # the run's Ray is shut down

    monkeypatch.chdir(tmp_path)  # the printed command continues the sweep, here on Ray
    resume = err.split("resume with: pedmpc ", 1)[1].split()
    assert main(resume) == 0
    assert main([*args[:-1], "b", "--backend", "local"]) == 0  # uninterrupted, locally
    manifest = json.loads((tmp_path / "a" / MANIFEST).read_text())
    assert manifest["status"] == "complete" and manifest["episodes_done"] == 13
    assert [r["status"] for r in manifest["runs"]] == ["interrupted", "complete"]
    assert len((tmp_path / "a" / EPISODES).read_text().splitlines()) == 13  # nothing twice
    assert _rows(tmp_path / "a") == _rows(tmp_path / "b")
    assert _summary(tmp_path / "a") == _summary(tmp_path / "b")
    assert _no_solve_columns(tmp_path / "a") == _no_solve_columns(tmp_path / "b")


@dataclass(frozen=True)
class _Track:
    id: int
    clip: str


def _count_fit(train, graph, *, config, name, progress):
    """A stand-in fit: what it was given (the training tracks' ids, the graph, the config)."""
    return name, sorted(t.id for t in train), graph, config, progress, os.getpid()


def test_fold_fits_on_ray_match_the_local_fits():
    from prediction.evaluation.identification import fit_folds
    from scenarios.backends import map_executor

    tracks = [_Track(i, f"c{i % 4}") for i in range(12)]
    jobs = [([t for t in tracks if t.clip != f"c{k}"], "graph", {"k": k}, f"fold {k}") for k in range(4)]
    local = fit_folds(_count_fit, jobs, progress=False)
    remote = fit_folds(_count_fit, jobs, executor=map_executor("ray", workers=2))
    assert [r[:4] for r in remote] == [r[:4] for r in local]
    assert all(r[4] is False for r in remote)  # no progress bars in workers
    assert {r[5] for r in remote} != {os.getpid()}  # they ran in Ray's workers
    with pytest.raises(BackendError, match="--backend must be"):
        map_executor("spark")


def _blas_threads(item, shared):
    from threadpoolctl import threadpool_info

    return (
        item,
        shared,
        os.environ.get("OMP_NUM_THREADS"),
        sorted({p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}),
    )


def test_ray_tasks_get_the_shared_data_and_one_blas_thread():
    from prediction.parallel import map_ordered
    from scenarios.backends import RayMapExecutor

    out = map_ordered(RayMapExecutor(), _blas_threads, list(range(5)), shared={"big": [1, 2]})
    assert [o[0] for o in out] == list(range(5))
    assert all(o[1] == {"big": [1, 2]} and o[2] == "1" and o[3] in ([], [1]) for o in out)


def _fails_on(item, shared):
    if item == shared:
        raise ArithmeticError(f"task {item} failed")
    return item


def test_a_failing_ray_task_raises_its_own_error():
    from prediction.parallel import map_ordered
    from scenarios.backends import RayMapExecutor

    with pytest.raises(ArithmeticError, match="task 3 failed"):
        map_ordered(RayMapExecutor(), _fails_on, list(range(6)), shared=3)


def _die_once_then_square(item, marker_dir):
    """Kill this worker process on the first attempt of odd items (a marker file remembers)."""
    marker = Path(marker_dir) / f"{item}.died"
    if item % 2 and not marker.exists():
        marker.write_text(str(os.getpid()))
        os._exit(1)
    return item * item


def test_a_killed_map_worker_loses_and_duplicates_no_result(tmp_path):
    from scenarios.backends import RayMapExecutor

    got = list(RayMapExecutor().map_unordered(_die_once_then_square, list(range(6)), shared=str(tmp_path)))
    assert len(list(tmp_path.glob("*.died"))) == 3  # three workers really died
    assert sorted(got) == [(i, i * i) for i in range(6)]  # every result once


# ---------------------------------------------------------------------------- evaluate
def _eval_tracks(tmp_path: Path) -> Path:
    rows = ["track_id,t,x,y,clip"]
    for i in range(6):
        for k in range(90):  # north on the south arm's west sidewalk, the last one on the road
            t = 0.1 * k
            x = -3.5 + 0.3 * math.sin(0.5 * t + i) if i < 5 else 0.5
            rows.append(f"p{i},{t:.2f},{x:.4f},{-18 + (0.9 + 0.1 * i) * t:.4f},c{i % 3}")
    path = tmp_path / "tracks.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


def test_evaluate_on_ray_gives_the_local_numbers_chunk_by_chunk(tmp_path):
    """Many small tasks (7 start points each) on 2 Ray workers and on 2 local processes: the
    rows, counts and fallbacks of the serial evaluation."""
    from prediction import paper_intersection
    from prediction.evaluation import EvaluationConfig, build_predictors, evaluate
    from prediction.evaluation.datasets import load_generic_csv
    from prediction.parallel import ProcessExecutor
    from scenarios.backends import map_executor

    tracks, graph = load_generic_csv(_eval_tracks(tmp_path)), paper_intersection()
    config = EvaluationConfig(horizons_s=(1.0, 2.0, 3.0), chunk=7, max_start_points={"imm": 30})
    results = []
    for executor in (None, map_executor("ray", workers=2), ProcessExecutor(2)):
        predictors = build_predictors(["lqr", "cv", "imm"], graph, off_map="fallback")
        results.append(
            evaluate(tracks, predictors, graph=graph, config=config, progress=False, executor=executor)
        )
        assert predictors["lqr"].n_fallback == results[-1].meta["fallback_to_cv"]["lqr"]
    serial = results[0]
    assert len(serial.rows) > 30 and serial.n_start_points > 4 * config.chunk
    assert serial.meta["fallback_to_cv"]["lqr"] > 5  # the walker on the road
    for other in results[1:]:
        assert other.rows == serial.rows
        assert other.meta == serial.meta and other.start_report == serial.start_report


def test_evaluate_cli_local_and_ray_write_the_same_results(tmp_path):
    from prediction import paper_intersection, save_map

    csv_path, map_path = _eval_tracks(tmp_path), save_map(paper_intersection(), tmp_path / "m.json")
    base = [
        "evaluate",
        "--csv",
        str(csv_path),
        "--map",
        str(map_path),
        "--predictors",
        "lqr,cv,imm",
        "--horizons",
        "1,2,3",
        "--no-progress",
    ]
    assert main([*base, "--out", str(tmp_path / "local")]) == 0
    assert main([*base, "--out", str(tmp_path / "ray"), "--backend", "ray", "--workers", "2"]) == 0
    local, remote = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("local", "ray"))
    assert local.pop("runtime_s").keys() == remote.pop("runtime_s").keys()
    assert local == remote and len(local["rows"]) > 20
    assert (tmp_path / "local" / "results.csv").read_text() == (tmp_path / "ray" / "results.csv").read_text()
