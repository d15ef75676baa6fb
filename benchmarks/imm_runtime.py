"""IMM predictor runtime beside the paper's LQR model's fast path, measured in one run.

Usage::

    python benchmarks/imm_runtime.py [--runs 500] [--quick]

Rows, per horizon (50 / 100 / 150 / 200 steps of 0.1 s), from the paper's ``x0`` on
``paper_intersection`` with a 2 s straight history: the LQR model (compiled kernel when numba is
installed), the IMM predictor stateless (filter over the 2 s history + prediction), the IMM
tracker's ``predict`` (the closed loop's usage: the filter is already up to date) and its
per-step ``update``; then 100 pedestrians x 50 steps (``predict_many``) for both. Ratios are
to the LQR row of the same run. Prints a markdown table and writes
``benchmarks/results/imm_runtime.json``. BLAS is pinned to one thread.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, markdown_table, time_calls, write_json  # noqa: E402

from prediction import LQRPredictor, paper_intersection  # noqa: E402
from prediction.imm import IMMPredictor, imm_params  # noqa: E402

HORIZONS = (50, 100, 150, 200)
X0 = np.array([-3.5, -10.0, 1.0, np.pi / 2])


def _history(state: np.ndarray, seconds: float = 2.0, ts: float = 0.1) -> np.ndarray:
    n = round(seconds / ts)
    vel = state[2] * np.array([np.cos(state[3]), np.sin(state[3])])
    return state[:2] - ts * np.arange(n, -1, -1)[:, None] * vel


def measure(runs: int, batch_runs: int) -> dict:
    """Median times [s] of every row, side by side."""
    graph = paper_intersection()
    lqr = LQRPredictor(graph)
    imm = IMMPredictor(graph, imm_params("dut"))
    hist = _history(X0)
    tracker = imm.tracker()
    for xy in hist[:-1]:
        tracker.update(xy)
    tracker.update(X0)
    out: dict[str, dict] = {"lqr": {}, "imm (stateless, 2 s history)": {}, "imm (tracker predict)": {}}
    for h in HORIZONS:
        out["lqr"][h] = time_calls(partial(lqr.predict, X0, horizon=h), runs)
        out["imm (stateless, 2 s history)"][h] = time_calls(
            partial(imm.predict, X0, horizon=h, history=hist), runs
        )
        out["imm (tracker predict)"][h] = time_calls(partial(tracker.predict, h), runs)
        for key in out:
            out[key][h]["branches"] = (
                lqr.predict(X0, horizon=h) if key == "lqr" else imm.predict(X0, horizon=h, history=hist)
            ).n_branches
    out["imm (tracker update, one step)"] = time_calls(lambda: tracker.update(X0), runs)
    rng = np.random.default_rng(0)
    states = np.tile(X0, (100, 1))
    states[:, 1] += rng.uniform(-9.0, 5.0, 100)
    states[:, 2] = rng.uniform(0.6, 1.8, 100)
    hists = [_history(s) for s in states]
    out["lqr, 100 pedestrians x 50 steps"] = time_calls(
        lambda: lqr.predict_many(states, horizon=50), batch_runs, 2
    )
    out["imm, 100 pedestrians x 50 steps"] = time_calls(
        lambda: imm.predict_many(states, horizon=50, histories=hists), batch_runs, 2
    )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=500, help="runs per horizon")
    ap.add_argument("--quick", action="store_true", help="50 runs, for a smoke test")
    args = ap.parse_args(argv)
    runs = 50 if args.quick else args.runs
    res = measure(runs, max(5, runs // 10))
    rows: list[list[object]] = []
    for name in ("lqr", "imm (stateless, 2 s history)", "imm (tracker predict)"):
        rows.append(
            [
                name,
                *(
                    f"{res[name][h]['median'] * 1e3:.3f} ms ({res[name][h]['branches']} br.)"
                    for h in HORIZONS
                ),
            ]
        )
    for name in ("imm (stateless, 2 s history)", "imm (tracker predict)"):
        rows.append(
            [
                f"ratio {name} / lqr",
                *(f"{res[name][h]['median'] / res['lqr'][h]['median']:.2f}x" for h in HORIZONS),
            ]
        )
    print(f"IMM vs LQR prediction runtime, median of {runs} runs ({machine()['cpus']} cores)\n")
    print(markdown_table(["variant"] + [f"{h} steps" for h in HORIZONS], rows))
    upd = res["imm (tracker update, one step)"]["median"] * 1e6
    b_lqr = res["lqr, 100 pedestrians x 50 steps"]["median"] * 1e3
    b_imm = res["imm, 100 pedestrians x 50 steps"]["median"] * 1e3
    print(
        f"\ntracker update (one step): {upd:.1f} us; 100 pedestrians x 50 steps: "
        f"lqr {b_lqr:.2f} ms, imm {b_imm:.2f} ms ({b_imm / b_lqr:.2f}x)"
    )
    path = write_json(
        "imm_runtime", {"machine": machine(), "x0": X0.tolist(), "map": "paper_intersection", "results": res}
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
