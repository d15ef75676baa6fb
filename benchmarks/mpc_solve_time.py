"""MPC solve-time benchmark: receding-horizon runs past crossing pedestrians.

For every slot count (1/4/8/16), horizon (20/30/50) and solver, the ego drives 100+ steps along
a straight lane across two crosswalks with eight pedestrians (two branches each, 16 ellipse
tracks per step), re-planning every 0.1 s from the planner's own model. Besides the solvers,
``failsafe`` is :class:`planner.FailSafePlanner` (RTI, far level 0.9: its braking check on
every step, a second, safe solve on a rejected one). Prints a markdown table and writes JSON
(``benchmarks/results/mpc_solve_time.json``).

Usage::

    python benchmarks/mpc_solve_time.py            # full sweep (a few minutes on 2 cores)
    python benchmarks/mpc_solve_time.py --quick    # 8 slots, N = 30 only (own JSON file)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import casadi as ca
import numpy as np

from planner import FailSafePlanner, MPCConfig, MPCPlanner, step, straight_path
from planner.vehicle import disc_centers
from prediction.contract import Branch, Prediction

SOLVERS = {
    "ipopt": {"solver": "ipopt"},
    "sqp": {"solver": "sqp", "max_iter": 10},
    "fatrop": {"solver": "fatrop"},
    "rti": {"solver": "rti"},
    "rti+fatrop": {"solver": "rti", "rescue_solver": "fatrop"},
    # the opt-in planner.FailSafePlanner (a second, safe solve on rejected steps)
    "failsafe": {"solver": "rti", "far_confidence": 0.9},
}
# (start x, crosswalk y, velocity x) of the pedestrians: a group walking east over the first
# crosswalk, one walking west over the second, spaced so that the car can slow, let the first
# ones pass and go behind them
PEDESTRIANS = [
    (-5.0, -45.0, 1.3), (-7.0, -44.5, 1.3), (-9.5, -45.5, 1.4), (-12.0, -45.0, 1.3),
    (18.0, -15.0, -1.3), (20.0, -15.5, -1.3), (22.5, -14.5, -1.4), (25.0, -15.0, -1.3),
]


def pedestrian_prediction(pos: np.ndarray, vx: float, horizon: int = 60) -> Prediction:
    """Two branches: keep walking, or slow to half speed; isotropic growing covariance."""
    t = 0.1 * np.arange(horizon + 1)
    branches = []
    for factor in (1.0, 0.5):
        means = np.zeros((horizon + 1, 4))
        means[:, 0] = pos[0] + factor * vx * t
        means[:, 1] = pos[1]
        means[:, 2] = abs(factor * vx)
        means[:, 3] = 0.0 if vx > 0 else math.pi
        covs = np.zeros((horizon + 1, 4, 4))
        covs[:, 0, 0] = covs[:, 1, 1] = (0.1 + 0.15 * t) ** 2
        covs[:, 2, 2] = covs[:, 3, 3] = 0.05
        branches.append(Branch(("cv",), means, covs, weight=0.5))
    return Prediction(0.1, horizon, tuple(branches))


def run_case(solver: str, n_slots: int, horizon: int, steps: int) -> dict:
    """One receding-horizon run; returns timing and safety statistics."""
    cfg = MPCConfig(horizon=horizon, n_slots=n_slots, n_discs=3, **SOLVERS[solver])
    t0 = time.perf_counter()
    planner = FailSafePlanner(cfg) if solver == "failsafe" else MPCPlanner(cfg)
    build_s = time.perf_counter() - t0
    path = straight_path((2.0, -100.0), math.pi / 2, 250.0, speed=8.0)
    x = np.array([2.0, -80.0, math.pi / 2, 8.0])
    peds = np.array([[p[0], p[1]] for p in PEDESTRIANS])
    vel = np.array([[p[2], 0.0] for p in PEDESTRIANS])
    times, cpu_times, solver_times, iters = [], [], [], []
    fallbacks = rescues = 0
    worst = 0.0
    clearance = math.inf
    for k in range(steps):
        pos = peds + vel * 0.1 * k
        preds = [pedestrian_prediction(p, v[0]) for p, v in zip(pos, vel, strict=True)]
        c0 = time.process_time()
        r = planner.solve(x, preds, reference=path)
        cpu_times.append(time.process_time() - c0)
        times.append(r.solve_time_s)
        solver_times.append(r.solver_time_s)
        iters.append(r.iterations)
        fallbacks += r.used_fallback
        rescues += r.status.startswith("rescued")
        worst = max(worst, r.max_violation)
        x = step(x, r.control, cfg.dt)
        d = disc_centers(x[None], planner.disc_offsets)[0][None] - (peds + vel * 0.1 * (k + 1))[:, None]
        clearance = min(clearance, float(np.min(np.hypot(d[..., 0], d[..., 1])) - planner.disc_radius))
    t = np.array(times[1:]) * 1e3  # the first (cold) solve is reported separately
    return {
        "load_avg_1min": os.getloadavg()[0],
        "solver": solver,
        "n_slots": n_slots,
        "horizon": horizon,
        "n_discs": 3,
        "steps": steps,
        "build_s": build_s,
        "first_solve_ms": times[0] * 1e3,
        "median_ms": float(np.median(t)),
        "p95_ms": float(np.percentile(t, 95)),
        "max_ms": float(np.max(t)),
        "solver_median_ms": float(np.median(np.array(solver_times[1:]) * 1e3)),
        "cpu_median_ms": float(np.median(np.array(cpu_times[1:]) * 1e3)),
        "cpu_max_ms": float(np.max(np.array(cpu_times[1:]) * 1e3)),
        "iter_median": float(np.median(iters[1:])),
        "iter_max": int(np.max(iters[1:])),
        "fallbacks": int(fallbacks),
        "rescues": int(rescues),
        "rejected": int(getattr(planner, "n_rejected", 0)),
        "max_violation": float(worst),
        "min_clearance_m": float(clearance),
        "final_y_m": float(x[1]),
    }


def markdown(rows: list[dict]) -> str:
    """A markdown table; ``x ipopt`` is IPOPT's median over the row's (same run, same case)."""
    ipopt = {(r["n_slots"], r["horizon"]): r["median_ms"] for r in rows if r["solver"] == "ipopt"}
    head = (
        "| solver | slots | N | median ms | p95 ms | max ms | CPU median/max ms "
        "| x faster than ipopt (median) | iters med/max | fallbacks | rescues/rejected | max viol. "
        "| min clearance m |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        ref = ipopt.get((r["n_slots"], r["horizon"]))
        ratio = f"{ref / r['median_ms']:.1f}" if ref else "-"
        lines.append(
            f"| {r['solver']} | {r['n_slots']} | {r['horizon']} | {r['median_ms']:.2f} "
            f"| {r['p95_ms']:.2f} | {r['max_ms']:.2f} | {r['cpu_median_ms']:.2f}/"
            f"{r['cpu_max_ms']:.1f} | {ratio} | {r['iter_median']:.0f}/"
            f"{r['iter_max']} | {r['fallbacks']} | {r['rescues']}/{r['rejected']} | {r['max_violation']:.3f} "
            f"| {r['min_clearance_m']:.2f} |"
        )
    return head + "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Run the sweep, print the table, write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only 8 slots and N = 30")
    ap.add_argument("--steps", type=int, default=150, help="receding-horizon steps (>= 100)")
    ap.add_argument("--solvers", default="ipopt,fatrop,rti,rti+fatrop,failsafe",
                    help=f"comma-separated subset of {','.join(SOLVERS)}")
    ap.add_argument("--out", default=None,
                    help="JSON path (default results/mpc_solve_time[_quick].json)")
    args = ap.parse_args(argv)
    if args.out is None:
        name = "mpc_solve_time_quick.json" if args.quick else "mpc_solve_time.json"
        args.out = str(Path(__file__).parent / "results" / name)
    if args.steps < 100:
        ap.error(f"--steps must be >= 100, got {args.steps}")
    slots = [8] if args.quick else [1, 4, 8, 16]
    horizons = [30] if args.quick else [20, 30, 50]
    solvers = [s for s in args.solvers.split(",") if s]
    rows = []
    for n in horizons:
        for m in slots:
            for s in solvers:  # all solvers of a case back to back: ratios are comparable
                row = run_case(s, m, n, args.steps)
                rows.append(row)
                print(f"{s:>11} M={m:<2} N={n:<2} median {row['median_ms']:7.2f} ms  "
                      f"max {row['max_ms']:7.2f} ms  fallbacks {row['fallbacks']}  "
                      f"load {row['load_avg_1min']:.1f}", flush=True)
    table = markdown(rows)
    print()
    print(table)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "casadi": ca.__version__},
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "load_avg_end": os.getloadavg(),
        "quick": args.quick,
        "steps": args.steps,
    }
    out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
