"""Runtime of the RL baseline (paper's Table I, RL row) and of its offline value iteration.

``python benchmarks/rl_runtime.py`` prints a markdown table and writes
``benchmarks/results/rl_runtime.json``. :func:`measure_rl` returns the same numbers as a dict so
that the LQR benchmark can put them side by side.

Online: :meth:`RLPredictor.predict` from the paper's ``x0 = [-3.5, -10, 1, pi/2]`` with 100
samples per goal, (a) for the single goal ``g = [10, 3.5]`` (the paper's Fig. 4 setting) and (b)
for all 8 arm-end goals (800 trajectories). Offline: :func:`value_iteration` per goal on the
paper map at 0.2 m (no cache). Times are wall-clock; the median and the minimum over ``n_runs``
are reported (the minimum is the least disturbed by other processes on the machine).
"""

from __future__ import annotations

import json
import math
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

if TYPE_CHECKING:
    from prediction.baselines.grid import SemanticGrid
    from prediction.baselines.value_iteration import ValueIterationParams
    from prediction.graph import WalkGraph

X0 = np.array([-3.5, -10.0, 1.0, math.pi / 2])
GOAL = (10.0, 3.5)
RESULTS = Path(__file__).resolve().parent / "results" / "rl_runtime.json"


def _time(fn: Callable[[], object], n_runs: int) -> dict[str, float]:
    """Median, minimum and mean wall time [ms] of ``n_runs`` calls of ``fn`` after one."""
    fn()  # warm up
    ts = []
    for _ in range(n_runs):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return {
        "median_ms": 1e3 * statistics.median(ts),
        "min_ms": 1e3 * min(ts),
        "mean_ms": 1e3 * statistics.fmean(ts),
        "n_runs": n_runs,
    }


def measure_rl(
    horizons: tuple[int, ...] = (50, 100, 150, 200),
    n_runs: int = 50,
    n_samples: int = 100,
    alpha: float = 100.0,
) -> dict[str, Any]:
    """Measure the RL baseline's online and offline runtimes on the paper map.

    Parameters
    ----------
    horizons : tuple of int
        Prediction horizons [steps of 0.1 s].
    n_runs : int
        Timed repetitions per horizon (after one warm-up run).
    n_samples : int
        Samples per goal.
    alpha : float
        Boltzmann inverse temperature.

    Returns
    -------
    dict
        ``online_single_goal`` and ``online_all_goals``: horizon -> timing dict (``median_ms``,
        ``min_ms``, ``mean_ms``, ``n_runs``); ``value_iteration``: goal -> ``time_s``,
        ``n_iter``, ``residual``; ``goal_filter_ms`` (history of 50 points, 8 goals);
        ``targets`` and machine info.
    """
    from prediction.baselines.grid import rasterise
    from prediction.baselines.rl import RLParams, RLPredictor
    from prediction.baselines.value_iteration import ValueIterationParams
    from prediction.maps import paper_intersection

    graph = paper_intersection()
    grid = rasterise(graph)
    vi_params = ValueIterationParams()
    params = RLParams(alpha=alpha, n_samples=n_samples)
    with tempfile.TemporaryDirectory() as cache:
        out: dict[str, Any] = {
            "value_iteration": _offline(graph, grid, vi_params, cache),
            "online_single_goal": {},
            "online_all_goals": {},
        }
        single = RLPredictor(graph, goals={"g": GOAL}, params=params, cache_dir=cache)
        every = RLPredictor(graph, params=params, cache_dir=cache)
        t0 = time.perf_counter()
        RLPredictor(graph, params=params, cache_dir=cache)
        out["setup_all_goals_cached_s"] = time.perf_counter() - t0
    for H in horizons:
        out["online_single_goal"][H] = _time(partial(single.predict, X0, horizon=H), n_runs)
        out["online_all_goals"][H] = _time(partial(every.predict, X0, horizon=H), max(5, n_runs // 5))
    history = np.stack([np.full(50, -3.5), np.linspace(-16.5, -10.1, 50)], axis=1)
    out["goal_filter_ms"] = _time(partial(every.goal_posterior, X0, history), n_runs)["median_ms"]
    vi_times = [v["time_s"] for v in out["value_iteration"].values()]
    out["value_iteration_summary"] = {
        "median_s": statistics.median(vi_times),
        "max_s": max(vi_times),
        "grid_shape": list(grid.shape),
    }
    out["targets"] = {"online_ms_at_200_steps_100_samples": 30.0, "value_iteration_s_per_goal": 1.0}
    out["config"] = {
        "n_samples_per_goal": n_samples,
        "alpha": alpha,
        "ts": params.ts,
        "resolution_m": grid.resolution,
        "n_actions": vi_params.n_actions,
        "discount": vi_params.discount,
        "tol": vi_params.tol,
        "n_goals_all": len(every.goal_names),
    }
    out["machine"] = _machine()
    return out


def _offline(
    graph: WalkGraph, grid: SemanticGrid, vi_params: ValueIterationParams, cache: str
) -> dict[str, dict[str, Any]]:
    """Value iteration of the goal ``g`` and of every arm-end goal into the (empty) ``cache``
    folder: goal -> ``time_s``, ``n_iter``, ``residual``."""
    from prediction.baselines.rl import arm_end_goals
    from prediction.baselines.value_iteration import value_iteration

    out = {}
    for name, pos in {"g": GOAL, **arm_end_goals(graph)}.items():
        vf = value_iteration(grid, pos, vi_params, cache_dir=cache)
        out[name] = {"time_s": vf.solve_time_s, "n_iter": vf.n_iter, "residual": vf.residual}
    return out


def _machine() -> dict[str, str]:
    """Python and numpy versions, platform and processor."""
    return {
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "platform": platform.platform(),
        "processor": platform.processor(),
    }


def markdown(res: dict[str, Any]) -> str:
    """The results as a markdown table (online) and a summary line (offline)."""
    hs = list(res["online_single_goal"])
    lines = ["| horizon [steps] | " + " | ".join(str(h) for h in hs) + " |", "|---|" + "---|" * len(hs)]
    for key, label in (
        ("online_single_goal", "RL, 1 goal x 100 samples"),
        ("online_all_goals", "RL, 8 goals x 100 samples"),
    ):
        cells = [f"{res[key][h]['median_ms']:.1f} ms (min {res[key][h]['min_ms']:.1f})" for h in hs]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    vi = res["value_iteration_summary"]
    lines += [
        "",
        f"Value iteration per goal ({vi['grid_shape'][0]} x {vi['grid_shape'][1]} "
        f"cells, 24 actions): median {vi['median_s']:.2f} s, max {vi['max_s']:.2f} s "
        f"(target <= 1 s); goal filter, 50 observations x 8 goals: "
        f"{res['goal_filter_ms']:.2f} ms.",
    ]
    return "\n".join(lines)


def main() -> int:
    """Run :func:`measure_rl`, print the table and write the JSON."""
    res = measure_rl()
    print(markdown(res))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(res, indent=2, default=str) + "\n")
    print(f"\nwrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
