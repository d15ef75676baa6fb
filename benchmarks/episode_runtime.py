"""Closed-loop episode speed: how many times faster than real time a 20 s episode runs.

Usage::

    python benchmarks/episode_runtime.py [--seeds 3]

Runs 20 s episodes without rendering (observe -> predict -> MPC -> act at 10 Hz, highway-env at
20 Hz) for the empty intersection, one crossing pedestrian and four pedestrians, with the LQR
predictor and the default planner. Target: >= 5x real time. Prints a markdown table and writes
``benchmarks/results/episode_runtime.json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, markdown_table, write_json  # noqa: E402

from scenarios import load_scenario, run_episode  # noqa: E402
from scenarios.closed_loop import default_planner  # noqa: E402

CASES = {"empty intersection": "empty", "one crossing pedestrian": "crossing_straight",
         "four pedestrians": "several_pedestrians"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--predictor", default="lqr")
    args = ap.parse_args(argv)
    planner = default_planner()
    out: dict = {"machine": machine(), "predictor": args.predictor, "cases": {}}
    rows = []
    for label, name in CASES.items():
        sc = load_scenario(name)
        sc = replace(sc, duration=20.0, ego=replace(sc.ego, goal_distance=85.0, ref_speed=6.0))
        walls, solves = [], []
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            ep = run_episode(sc, args.predictor, planner, seed=seed, log_predictions=False)
            walls.append(time.perf_counter() - t0)
            solves.append(1e3 * float(statistics.median(ep.solve_time)))
            sim_time = float(ep.t[-1])
        factor = [sim_time / w for w in walls]
        out["cases"][label] = {"scenario": name, "sim_time_s": sim_time, "wall_s": walls,
                               "real_time_factor": factor, "solve_ms_median": solves}
        rows.append([label, f"{sim_time:.1f} s", f"{statistics.median(walls):.2f} s",
                     f"{min(factor):.1f}x - {max(factor):.1f}x",
                     f"{statistics.median(solves):.1f} ms"])
    print(f"Closed-loop episode runtime ({args.predictor}, {args.seeds} seeds, no rendering, "
          f"{out['machine']['cpus']} cores)\n")
    print(markdown_table(["case", "simulated", "wall (median)", "real-time factor",
                                                       "MPC solve (median)"], rows))
    print(f"wrote {write_json('episode_runtime', out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
