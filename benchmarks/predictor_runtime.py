"""Reproduce the paper's Table I: prediction runtime against horizon, measured side by side.

Usage::

    python benchmarks/predictor_runtime.py [--runs 1000] [--quick]

Rows: the LQR model (compiled kernel and numpy fast path), the relinearised variant, a batch of
100 pedestrians, and the RL/planning baseline when ``benchmarks/rl_runtime.py`` is present.
Prints a markdown table and writes ``benchmarks/results/predictor_runtime.json``.
BLAS is pinned to one thread (small matrices; a second thread only adds contention on 2 cores)
unless ``OPENBLAS_NUM_THREADS`` is set.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, markdown_table, time_calls, write_json  # noqa: E402

from prediction import LQRPredictor, paper_intersection  # noqa: E402
from prediction._kernel import HAVE_NUMBA  # noqa: E402

HORIZONS = (50, 100, 150, 200)
PAPER_LQR_MS = {50: 6.6, 100: 9.3, 150: 14.7, 200: 19.5}
PAPER_RL_S = {50: 1.19, 100: 2.14, 150: 3.39, 200: 4.31}
X0 = np.array([-3.5, -10.0, 1.0, np.pi / 2])


def measure_lqr(runs: int, relin_runs: int, batch_runs: int) -> dict:
    """Median times [s] per horizon for every LQR variant, side by side."""
    graph = paper_intersection()
    variants = {}
    if HAVE_NUMBA:
        variants["lqr (compiled kernel)"] = (LQRPredictor(graph, backend="numba"), runs)
    variants["lqr (numpy)"] = (LQRPredictor(graph, backend="numpy"), runs)
    variants["lqr-relinearised"] = (LQRPredictor(graph, model="relinearised"), relin_runs)
    out: dict[str, dict] = {}
    for name, (pred, n) in variants.items():
        out[name] = {}
        for h in HORIZONS:
            stats = time_calls(lambda p=pred, h=h: p.predict(X0, horizon=h), n)
            stats["branches"] = pred.predict(X0, horizon=h).n_branches
            out[name][h] = stats
    rng = np.random.default_rng(0)
    states = np.tile(X0, (100, 1))
    states[:, 1] += rng.uniform(-9.0, 5.0, 100)
    states[:, 2] = rng.uniform(0.6, 1.8, 100)
    for name in [k for k in variants if k.startswith("lqr (")]:
        pred = variants[name][0]
        key = f"{name}, 100 pedestrians (predict_many)"
        out[key] = {h: time_calls(lambda p=pred, h=h: p.predict_many(states, horizon=h), batch_runs, 2)
                    for h in HORIZONS}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="runs per horizon (paper: 1000)")
    ap.add_argument("--quick", action="store_true", help="100 runs, for a smoke test")
    args = ap.parse_args(argv)
    runs = 100 if args.quick else args.runs
    results = {"machine": machine(), "x0": X0.tolist(), "map": "paper_intersection",
               "lqr": measure_lqr(runs, max(10, runs // 20), max(5, runs // 50))}
    try:
        from rl_runtime import measure_rl  # noqa: PLC0415

        results["rl"] = measure_rl(horizons=HORIZONS, n_runs=max(10, runs // 20))
    except ImportError as exc:
        print(f"(RL baseline not measured: {exc})")
    header = ["variant"] + [f"{h} steps" for h in HORIZONS]
    rows = [["paper LQR (MATLAB)"] + [f"{PAPER_LQR_MS[h]} ms" for h in HORIZONS]]
    for name, per_h in results["lqr"].items():
        rows.append([name] + [f"{per_h[h]['median'] * 1e3:.3f} ms" for h in HORIZONS])
    rows.append(["paper RL (MATLAB, 100 samples)"] + [f"{PAPER_RL_S[h]} s" for h in HORIZONS])
    rl = results.get("rl")
    base = next(iter(results["lqr"]))
    if rl:
        for key, label in (("online_single_goal", "rl (ours, goal g, 100 samples)"),
                           ("online_all_goals", "rl (ours, all goals, 100 samples each)")):
            online = rl.get(key, {})
            rows.append([label] + [
                f"{online[h]['median_ms']:.2f} ms" if h in online else "-" for h in HORIZONS])
        online = rl.get("online_single_goal", {})
        rows.append([f"ratio rl (goal g) / {base}"] + [
            f"{online[h]['median_ms'] / 1e3 / results['lqr'][base][h]['median']:.0f}x"
            if h in online else "-" for h in HORIZONS])
    print(f"Prediction runtime, median of {runs} runs, from x0 on paper_intersection "
          f"({results['machine']['cpus']} cores)\n")
    print(markdown_table(header, rows))
    branches = {h: results["lqr"][base][h]["branches"] for h in HORIZONS}
    print(f"\nLQR branches per horizon: {branches}")
    if rl and "value_iteration" in rl:
        vi = rl["value_iteration"]
        print("RL value iteration per goal [s]: "
              + ", ".join(f"{g}: {v['time_s']:.2f}" for g, v in vi.items()))
    path = write_json("predictor_runtime", results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
