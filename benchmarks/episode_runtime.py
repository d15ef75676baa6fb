"""Closed-loop episode speed: the time per policy step by phase, and the real-time factor.

Usage::

    python benchmarks/episode_runtime.py [--seeds 3] [--predictor lqr]

Runs 20 s episodes without rendering (observe -> predict -> MPC -> act at 10 Hz, highway-env at
20 Hz) for the empty intersection, one crossing pedestrian and four pedestrians, with the
default planner, after one warm-up episode per case. Each episode's own time log
(``Episode.timing``, :data:`scenarios.closed_loop.PHASES`) splits every step's wall and CPU
time into the planner (``solve``), the prediction (pedestrians and cars), the simulation
(highway-env's step) and the rest (sensing, recording, the episode's setup and log, spread over
its steps). Target: >= 30x real time, i.e. <= 3.3 ms per 0.1 s step in total. The episodes of
a case share one planner and, as in a sweep's worker, one env (``scenarios.env.episode_env``).
Prints markdown tables (with the load average before and after) and writes
``benchmarks/results/episode_runtime.json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, markdown_table, write_json  # noqa: E402

from scenarios import load_scenario, run_episode  # noqa: E402
from scenarios.closed_loop import default_planner  # noqa: E402
from scenarios.episode import Episode  # noqa: E402

CASES = {
    "empty intersection": "empty",
    "one crossing pedestrian": "crossing_straight",
    "four pedestrians": "several_pedestrians",
}
GROUPS = {
    "planner": ("plan",),
    "prediction": ("predict",),
    "simulation": ("simulate",),
    "rest": ("setup", "sense", "record", "render", "finish"),
}
"""The reported parts of a step and the phases of ``Episode.timing`` each sums."""
TARGET = 30.0
"""Real-time factor aimed at."""


def step_split(episodes: list[Episode]) -> dict[str, dict[str, float]]:
    """Wall and CPU time per policy step [ms] of each part (:data:`GROUPS`) and in total,
    over ``episodes``."""
    steps = sum(len(ep.controls) for ep in episodes)
    out: dict[str, dict[str, float]] = {}
    for clock in ("wall_s", "cpu_s"):
        parts = {
            g: sum(ep.timing[clock][p] for ep in episodes for p in phases) for g, phases in GROUPS.items()
        }
        parts["total"] = sum(parts.values())
        parts["non-MPC"] = parts["total"] - parts["planner"]
        out[clock] = {k: 1e3 * v / steps for k, v in parts.items()}
    return out


def run_case(name: str, planner: Any, predictor: str, seeds: int) -> dict[str, Any]:
    """The 20 s episodes of one case (after a warm-up): split, real-time factors, solves."""
    sc = load_scenario(name)
    sc = replace(sc, duration=20.0, ego=replace(sc.ego, goal_distance=85.0, ref_speed=6.0))
    run_episode(sc, predictor, planner, seed=0, log_predictions=False)  # warm-up
    episodes = [run_episode(sc, predictor, planner, seed=s, log_predictions=False) for s in range(seeds)]
    sim = [float(ep.t[-1]) for ep in episodes]
    wall = [sum(ep.timing["wall_s"].values()) for ep in episodes]
    cpu = [sum(ep.timing["cpu_s"].values()) for ep in episodes]
    return {
        "scenario": name,
        "sim_time_s": sim,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps": [len(ep.controls) for ep in episodes],
        "real_time_factor": [s / w for s, w in zip(sim, wall, strict=True)],
        "real_time_factor_cpu": [s / c for s, c in zip(sim, cpu, strict=True)],
        "solve_ms_median": statistics.median(1e3 * float(t) for ep in episodes for t in ep.solve_time),
        "per_step_ms": step_split(episodes),
    }


def tables(cases: dict[str, dict[str, Any]]) -> str:
    """The per-step split (wall and CPU) and the real-time factors as markdown."""
    parts = [*GROUPS, "non-MPC", "total"]
    rows: list[list[object]] = []
    for label, c in cases.items():
        wall, cpu = c["per_step_ms"]["wall_s"], c["per_step_ms"]["cpu_s"]
        rows.append([label, *(f"{wall[p]:.2f} / {cpu[p]:.2f}" for p in parts)])
    split = markdown_table(["case (ms per step, wall / CPU)", *parts], rows)
    rows = [
        [
            label,
            f"{statistics.median(c['sim_time_s']):.1f} s",
            f"{statistics.median(c['wall_s']):.2f} s",
            f"{min(c['real_time_factor']):.1f}x - {max(c['real_time_factor']):.1f}x",
            f"{statistics.median(c['real_time_factor_cpu']):.1f}x",
            f"{c['solve_ms_median']:.2f} ms",
        ]
        for label, c in cases.items()
    ]
    rtf = markdown_table(
        [
            "case",
            "simulated",
            "wall (median)",
            "real-time factor (wall)",
            "real-time factor (CPU, median)",
            "MPC solve (median)",
        ],
        rows,
    )
    return f"{split}\n\n{rtf}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--predictor", default="lqr")
    args = ap.parse_args(argv)
    planner = default_planner()
    load = [os.getloadavg()[0]]
    cases = {label: run_case(name, planner, args.predictor, args.seeds) for label, name in CASES.items()}
    load.append(os.getloadavg()[0])
    out = {
        "machine": machine(),
        "predictor": args.predictor,
        "target": TARGET,
        "load_average": load,
        "cases": cases,
    }
    print(
        f"Closed-loop episode runtime ({args.predictor}, {args.seeds} seeds, no rendering, "
        f"{out['machine']['cpus']} cores; target >= {TARGET:g}x real time, "
        f"<= {100 / TARGET:.1f} ms per step; load average {load[0]:.1f} at the start, "
        f"{load[1]:.1f} at the end)\n"
    )
    print(tables(cases))
    print(f"\nwrote {write_json('episode_runtime', out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
