"""The Ray backend's cost against the local one, and a 100,000-episode study's driver memory.

Usage::

    python benchmarks/ray_overhead.py [--quick] [--episodes 200] [--workers 2]

Measured side by side in one run:

1. a sweep of ``--episodes`` tasks (``crossing_straight`` with the ``lqr`` predictor, its
   reference run included) on the local backend (a pool of ``--workers`` processes) and on Ray
   (a local Ray with ``--workers`` CPUs, its start and shutdown included), in alternating
   blocks of seeds so that other jobs' load weighs on both alike: wall time, the rows compared
   (timing fields left out), the worker processes and planner builds (target: Ray within 10 %
   of local);
2. the scheduling cost per task without episodes (a task that returns a made-up row at once)
   on both backends, and the driver's resident memory while 20,000 such rows stream into an
   ``episodes.jsonl`` (target: flat);
3. a declared study of 100,030 episodes (7 crossing scenarios x 4 predictors x 1,786 seeds x 2
   planner confidences, with the references) parsed, sharded (shard size 100) and its first
   two shards run on Ray with the driver's memory sampled as the rows stream in (target: flat);
4. episodes per second per core, and what a 64-core cluster would need for the study;
5. ``pedmpc evaluate``'s predictions on DUT (``lqr``, ``lqr-relinearised``, ``cv``, ``imm``:
   the reference evaluation) in this process, on a pool of ``--workers`` local processes and
   on a local Ray with ``--workers`` CPUs (its start and shutdown included): wall time, the
   driver's CPU time and whether the result rows are identical.

``--quick`` runs 40 episodes, 5,000 empty tasks and one shard of the study; ``--parts`` picks
some of ``sweep,dry,study,evaluate``. Prints a markdown table and writes
``benchmarks/results/ray_overhead.json`` (``ray_overhead_<parts>.json`` for some parts).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, markdown_table, write_json  # noqa: E402

from scenarios.backends import LocalExecutor, RayExecutor, connect_ray, shared_data  # noqa: E402
from scenarios.spec import load_scenario  # noqa: E402
from scenarios.study import parse_study, stream_study  # noqa: E402
from scenarios.sweep import execute, run_one  # noqa: E402
from scenarios.sweep_store import EpisodeStore, Task, sweep_tasks  # noqa: E402

TIMING = {
    "solve_ms_mean",
    "solve_ms_median",
    "solve_ms_p95",
    "solve_ms_max",
    "wall_time_s",
    "real_time_factor",
    "real_time_factor_median",
}
STUDY = {
    "schema": "pedmpc-study/1",
    "name": "crossing-100k",
    "shard_size": 100,
    "scenarios": ["tag:crossing"],
    "predictors": ["lqr", "cv", "none", "oracle"],
    "seeds": {"start": 0, "count": 1786},
    "planner": {"confidence": [0.95, 0.99]},
}


def rss_mb() -> float:
    """This process's resident memory [MiB] (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Sampler:
    """Samples this process's RSS [MiB] and the lines of a jsonl file every ``period`` s."""

    def __init__(self, jsonl: Path, period: float = 0.5) -> None:
        self.jsonl, self.period = jsonl, period
        self.samples: list[tuple[float, int, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0, offset, rows = time.perf_counter(), 0, 0
        while not self._stop.wait(self.period):
            if self.jsonl.is_file():  # count the new lines only (no big read: RSS stays honest)
                with self.jsonl.open("rb") as fh:
                    fh.seek(offset)
                    chunk = fh.read(1 << 16)
                    while chunk:
                        rows, offset = rows + chunk.count(b"\n"), offset + len(chunk)
                        chunk = fh.read(1 << 16)
            self.samples.append((round(time.perf_counter() - t0, 2), rows, round(rss_mb(), 1)))

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def growth(self, skip_rows: int) -> dict[str, Any]:
        """RSS once ``skip_rows`` rows are in (start-up done), at the end, and the change."""
        later = [s for s in self.samples if s[1] >= skip_rows] or self.samples[-1:]
        first, last = later[0], self.samples[-1]
        return {
            "rows_first": first[1],
            "rss_first_mb": first[2],
            "rows_last": last[1],
            "rss_last_mb": last[2],
            "rss_peak_mb": max(s[2] for s in later),
            "growth_mb": round(last[2] - first[2], 1),
        }


def _no_timing(row: dict[str, Any]) -> str:
    return json.dumps({k: v for k, v in row.items() if k not in TIMING}, sort_keys=True)


def _timed(executor: Any, tasks: list[Task]) -> dict[str, Any]:
    """Run ``tasks`` on ``executor``: the rows in task order and the wall time [s]."""
    rows: dict[str, dict] = {}
    t0 = time.perf_counter()
    execute(executor, tasks, lambda row: rows.__setitem__(row["key"], row), total=len(tasks), progress=False)
    return {"rows": [rows[t.key] for t in tasks], "wall_s": time.perf_counter() - t0}


def sweep_case(n: int, workers: int, rounds: int) -> dict[str, Any]:
    """Part 1: the same ``n`` episodes on the local pool and on a local Ray, alternating in
    ``rounds`` blocks of seeds (so that other jobs' load weighs on both alike). The local pool
    is started in each block; Ray once (its start and shutdown are timed and added)."""
    sc = load_scenario("crossing_straight")
    tasks = sweep_tasks([sc], ["lqr"], range(n - 1))
    blocks = [tasks[i::rounds] for i in range(rounds)]
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    connection = connect_ray(None, workers)
    cluster = connection.__enter__()
    startup = time.perf_counter() - t0
    ray_exec = RayExecutor(shared=shared_data([sc], ["lqr"]))
    walls: dict[str, list[float]] = {"local": [], "ray": []}
    same = True
    try:
        for block in blocks:
            local = _timed(LocalExecutor(workers), block)
            remote = _timed(ray_exec, block)
            walls["local"].append(local["wall_s"])
            walls["ray"].append(remote["wall_s"])
            same &= [_no_timing(r) for r in local["rows"]] == [_no_timing(r) for r in remote["rows"]]
    finally:
        t1 = time.perf_counter()
        connection.__exit__(None, None, None)
        shutdown = time.perf_counter() - t1
    local_s = sum(walls["local"])
    ray_s = sum(walls["ray"]) + startup + shutdown
    return {
        "episodes": len(tasks),
        "workers": workers,
        "rounds": rounds,
        "same_rows": same,
        "load_average": [round(load0, 2), round(os.getloadavg()[0], 2)],
        "local": {"wall_s": round(local_s, 1), "blocks_s": [round(w, 1) for w in walls["local"]]},
        "ray": {
            "wall_s": round(ray_s, 1),
            "startup_s": round(startup, 2),
            "shutdown_s": round(shutdown, 2),
            "cpus": cluster.cpus,
            "blocks_s": [round(w, 1) for w in walls["ray"]],
            "workers": ray_exec.stats.to_dict(),
        },
        "ray_over_local": round(ray_s / local_s, 3),
        "ray_over_local_without_startup": round(sum(walls["ray"]) / local_s, 3),
        "episodes_per_s_per_core": {
            "local": round(len(tasks) / local_s / workers, 3),
            "ray": round(len(tasks) / ray_s / workers, 3),
        },
    }


def made_up_row(task: Task) -> dict[str, Any]:
    """A row like an episode's, at once (the scheduling cost alone)."""
    return {
        "key": task.key,
        "scenario": task.scenario.name,
        "predictor": task.predictor,
        "seed": task.seed,
        "planner_options": dict(task.planner_options),
        "status": "ok",
        "error": "",
        "collision": False,
        "min_clearance": 1.0,
        "goal_reached": True,
        "time_to_goal": 10.0,
        "n_steps": 100,
        "fallback_count": 0,
        "solve_ms_median": 3.0,
        "solve_ms_p95": 4.0,
        "max_decel": 1.0,
        "real_time_factor": 20.0,
        "yield_time": 10.0,
        "occupancy_time": 9.0,
    }


def dry_case(n_tasks: int, workers: int, folder: Path) -> dict[str, Any]:
    """Part 2: ``n_tasks`` empty tasks of a study streamed to a store on both backends."""
    data = {
        **STUDY,
        "scenarios": ["sidewalk_walkers"],
        "predictors": ["none"],
        "seeds": {"start": 0, "count": n_tasks - 1},
        "planner": {},
        "shard_size": n_tasks,
    }
    study = parse_study(data, check_planner=False)
    out: dict[str, Any] = {"tasks": study.n_tasks}
    for name, executor in (
        ("local", LocalExecutor(workers, task_fn=made_up_row)),
        ("ray", RayExecutor(workers=workers, task_fn=made_up_row)),
    ):
        store = EpisodeStore(folder / f"dry-{name}.jsonl")
        t0 = time.perf_counter()
        with Sampler(store.path, 0.25) as sampler:
            stream_study(study, store, executor, progress=False)
        wall = time.perf_counter() - t0
        out[name] = {
            "wall_s": round(wall, 2),
            "ms_per_task": round(1e3 * wall / study.n_tasks, 3),
            "rows": len(store.rows()),
            **sampler.growth(min(1000, study.n_tasks // 5)),
        }
    return out


def study_case(shards: int, shard_size: int, workers: int, folder: Path) -> dict[str, Any]:
    """Part 3: the 100,030-episode study parsed, sharded, its first ``shards`` run on Ray."""
    t0 = time.perf_counter()
    study = parse_study({**STUDY, "shard_size": shard_size}, check_planner=True)
    parse_s = time.perf_counter() - t0
    store = EpisodeStore(folder / "study.jsonl")
    executor = RayExecutor(workers=workers, shared=shared_data(study.scenarios, study.predictors))
    t0 = time.perf_counter()
    with Sampler(store.path, 0.5) as sampler:
        ran = stream_study(study, store, executor, shards=(0, shards), progress=False)
    wall = time.perf_counter() - t0
    return {
        "tasks": study.n_tasks,
        "option_sets": len(study.option_sets),
        "shard_size": study.shard_size,
        "shards": study.n_shards,
        "parse_s": round(parse_s, 2),
        "shards_run": shards,
        "episodes_run": ran,
        "wall_s": round(wall, 1),
        "workers": executor.stats.to_dict(),
        "rss": sampler.growth(10),
        "rss_samples": sampler.samples[:: max(1, len(sampler.samples) // 60)],
    }


def evaluate_case(workers: int) -> dict[str, Any]:
    """Part 5: the reference DUT evaluation's predictions here, on a local pool and on Ray."""
    from prediction.evaluation import EvaluationConfig, build_predictors, evaluate, load_dut
    from prediction.maps import get_map
    from prediction.parallel import ProcessExecutor, SerialExecutor
    from scenarios.backends import RayMapExecutor

    graph, tracks = get_map("dut_intersection"), load_dut()
    predictors = build_predictors(["lqr", "lqr-relinearised", "cv", "imm"], graph, off_map="nearest")
    config = EvaluationConfig(max_start_points={"lqr-relinearised": 400, "rl": 2000})
    out: dict[str, Any] = {"load_average": [round(os.getloadavg()[0], 2)]}
    rows = {}
    for name, executor in (
        ("serial", SerialExecutor()),
        ("pool", ProcessExecutor(workers)),
        ("ray", RayMapExecutor(workers=workers)),
    ):
        t0, c0 = time.perf_counter(), time.process_time()
        result = evaluate(tracks, predictors, graph=graph, config=config, progress=False, executor=executor)
        out[name] = {
            "wall_s": round(time.perf_counter() - t0, 1),
            "driver_cpu_s": round(time.process_time() - c0, 1),
            "prediction_s": round(sum(v for k, v in result.runtime_s.items() if not k.endswith("_ms")), 1),
        }
        rows[name] = json.dumps(result.rows, sort_keys=True, default=float)
    out["load_average"].append(round(os.getloadavg()[0], 2))
    out["same_rows"] = rows["pool"] == rows["serial"] == rows["ray"]
    out["workers"], out["start_points"] = workers, result.n_start_points
    return out


PARTS = ("sweep", "dry", "study", "evaluate")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="40 episodes, 5,000 empty tasks, one study shard of 40"
    )
    ap.add_argument("--episodes", type=int, default=None, help="sweep size (default 200)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--parts", default=",".join(PARTS), help=f"comma list of {', '.join(PARTS)} (default all)"
    )
    ap.add_argument("--note", default="", help="a remark stored with the figures")
    args = ap.parse_args(argv)
    parts = {p.strip() for p in args.parts.split(",") if p.strip()}
    if parts - set(PARTS):
        ap.error(f"--parts: unknown {sorted(parts - set(PARTS))}; choose from {list(PARTS)}")
    n = args.episodes or (40 if args.quick else 200)
    t0 = time.perf_counter()
    run_one(load_scenario("crossing_straight"), "lqr", 0)  # compiles/loads the kernels' cache
    out: dict[str, Any] = {
        "machine": machine(),
        "quick": args.quick,
        "note": args.note,
        "warm_up_s": round(time.perf_counter() - t0, 1),
    }
    if "sweep" in parts:
        out["sweep"] = sweep_case(n, args.workers, 2 if args.quick else 4)
    with tempfile.TemporaryDirectory() as tmp:
        if "dry" in parts:
            out["dry"] = dry_case(5_000 if args.quick else 20_000, args.workers, Path(tmp))
        if "study" in parts:
            size = 40 if args.quick else 100
            out["study"] = study_case(1 if args.quick else 2, size, args.workers, Path(tmp))
    if "evaluate" in parts:
        out["evaluate"] = evaluate_case(args.workers)
    if "sweep" in out and "study" in out:
        per_core = out["sweep"]["episodes_per_s_per_core"]["ray"]
        out["cluster_64_cores_h"] = round(out["study"]["tasks"] / (per_core * 64) / 3600, 2)
    print(_report(out))
    name = (
        "ray_overhead" if parts == set(PARTS) else "ray_overhead_" + "_".join(p for p in PARTS if p in parts)
    )
    print(f"wrote {write_json(name, out)}")
    return 0


def _report(out: dict[str, Any]) -> str:
    text = [_report_sweeps(out)] if {"sweep", "dry", "study"} <= set(out) else []
    if "evaluate" in out:
        e = out["evaluate"]
        rows: list[list[object]] = [
            [
                f"evaluate DUT ({e['start_points']} start points), {name}",
                f"{e[name]['wall_s']:.1f} s",
                f"driver CPU {e[name]['driver_cpu_s']:.1f} s",
                f"predictions {e[name]['prediction_s']:.1f} s (summed over tasks)",
                f"{e[name]['wall_s'] / e['serial']['wall_s']:.2f}x this process",
            ]
            for name in ("serial", "pool", "ray")
        ]
        text.append(
            f"pedmpc evaluate on {e['workers']} workers (load average "
            f"{e['load_average']}; rows identical: {e['same_rows']})\n\n"
            + markdown_table(["case", "wall", "CPU", "notes", "ratio"], rows)
        )
    return "\n\n".join(text)


def _report_sweeps(out: dict[str, Any]) -> str:
    s, d, st = out["sweep"], out["dry"], out["study"]
    rows: list[list[object]] = [
        [
            f"{s['episodes']}-episode sweep, local pool",
            f"{s['local']['wall_s']:.1f} s",
            f"{s['episodes_per_s_per_core']['local']:.3f} ep/s/core",
            "",
            "",
        ],
        [
            f"{s['episodes']}-episode sweep, Ray",
            f"{s['ray']['wall_s']:.1f} s",
            f"{s['episodes_per_s_per_core']['ray']:.3f} ep/s/core",
            f"Ray start {s['ray']['startup_s']:.1f} s + stop {s['ray']['shutdown_s']:.1f} s "
            f"included; {s['rounds']} alternating blocks",
            f"{s['ray_over_local']:.3f}x local ({'met' if s['ray_over_local'] <= 1.10 else 'missed'})",
        ],
        [
            f"{d['tasks']} empty tasks, local pool",
            f"{d['local']['wall_s']:.1f} s",
            f"{d['local']['ms_per_task']:.2f} ms/task",
            f"RSS {d['local']['rss_first_mb']:.0f} -> {d['local']['rss_last_mb']:.0f} MiB",
            "",
        ],
        [
            f"{d['tasks']} empty tasks, Ray",
            f"{d['ray']['wall_s']:.1f} s",
            f"{d['ray']['ms_per_task']:.2f} ms/task",
            f"RSS {d['ray']['rss_first_mb']:.0f} -> {d['ray']['rss_last_mb']:.0f} MiB",
            f"{d['ray']['growth_mb']:+.1f} MiB",
        ],
        [
            f"study: {st['tasks']} episodes, {st['shards']} shards, {st['shards_run']} run on Ray",
            f"{st['wall_s']:.1f} s",
            f"parsed in {st['parse_s']:.2f} s",
            f"RSS {st['rss']['rss_first_mb']:.0f} -> {st['rss']['rss_last_mb']:.0f} MiB",
            f"{st['rss']['growth_mb']:+.1f} MiB over {st['rss']['rows_last']} rows",
        ],
    ]
    table = markdown_table(["case", "wall", "rate", "notes", "target"], rows)
    return (
        f"Ray backend overhead ({out['machine']['cpus']} cores, {s['workers']} workers, "
        f"load average {s['load_average']}; rows identical: {s['same_rows']}; Ray workers "
        f"{s['ray']['workers']})\n\n{table}\n\n64-core cluster for the {st['tasks']}-episode "
        f"study at the Ray rate: {out['cluster_64_cores_h']:.2f} h"
    )


if __name__ == "__main__":
    sys.exit(main())
