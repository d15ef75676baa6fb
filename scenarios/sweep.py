"""Seeded sweeps of closed-loop episodes over scenarios x predictors, and their comparison table.

:func:`run_sweep` runs every ``(scenario, predictor, seed)`` (optionally on several processes,
each building its planner once), plus one pedestrian-free reference run per scenario (the same
ego task on an empty intersection). :func:`summarize` aggregates per predictor (and per
scenario): collision rate, minimum-clearance percentiles, mean time to goal and its ratio to the
empty run, the analytic yield and occupancy references of the same seeds, goal rate, fallback
rate, solve times. :func:`format_table` prints markdown.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.spec import Scenario, load_scenario

_WORKER_PLANNERS: dict[tuple, Any] = {}


def _planner(options: tuple[tuple[str, Any], ...] = ()) -> Any:
    """This process's planner for ``options`` (``MPCConfig`` overrides), built once."""
    try:
        hash(options)
    except TypeError:
        from prediction.errors import ParameterError

        raise ParameterError(
            f"planner options must have hashable values, got {dict(options)}") from None
    if options not in _WORKER_PLANNERS:
        from scenarios.closed_loop import default_planner

        _WORKER_PLANNERS[options] = default_planner(**dict(options))
    return _WORKER_PLANNERS[options]


def run_one(scenario: Scenario | str, predictor: str, seed: int,
            planner_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """One episode's result row: scenario, predictor, seed and every metric.

    ``planner_options`` override ``MPCConfig`` fields of the default planner.
    """
    from scenarios.closed_loop import check_expectations, episode_tracks, run_episode
    from scenarios.yield_reference import yield_reference

    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    planner = _planner(tuple(sorted((planner_options or {}).items())))
    ep = run_episode(sc, predictor, planner, seed=int(seed), log_predictions=False)
    m = ep.metrics
    row = {"scenario": sc.name, "predictor": predictor, "seed": int(seed)}
    row.update({k: v for k, v in m.to_dict().items() if k != "min_clearance_per_pedestrian"})
    row["fallback_rate"] = m.fallback_count / max(1, m.n_steps)
    row["expectations_failed"] = "; ".join(check_expectations(m, sc.expect))
    # analytic references of the same seed (no acceleration limits): yielding at every zebra,
    # and only keeping clear of pedestrians near the ego's corridor (scenarios.yield_reference)
    tracks = episode_tracks(sc, int(seed))
    row["yield_time"] = yield_reference(sc, int(seed), tracks=tracks).time_to_goal
    row["occupancy_time"] = yield_reference(sc, int(seed), tracks=tracks,
                                            still_speed=math.inf).time_to_goal
    return row


def _run_packed(args: tuple[Scenario, str, int, dict[str, Any] | None]) -> dict[str, Any]:
    return run_one(*args)


def empty_reference(scenario: Scenario) -> float:
    """Time to goal [s] of the scenario's ego task without pedestrians (seed 0)."""
    row = run_one(replace(scenario, name=f"{scenario.name}[empty]", pedestrians=()), "none", 0)
    return float(row["time_to_goal"])


def run_sweep(
    scenarios: Sequence[Scenario],
    predictors: Sequence[str],
    seeds: Sequence[int],
    *,
    workers: int = 1,
    progress: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    planner_options: dict[str, Any] | None = None,
) -> tuple[list[dict[str, Any]], dict[str, float]]:
    """Run the sweep; returns the result rows and the empty-run time to goal per scenario [s].

    Parameters
    ----------
    scenarios : sequence of Scenario
    predictors : sequence of str
        Names from :data:`scenarios.predictors.PREDICTOR_NAMES`.
    seeds : sequence of int
        Every scenario and predictor runs on the same seeds (paired comparison).
    workers : int
        Processes (1: run in this process).
    progress : bool
        Show a tqdm progress bar (on stderr).
    on_row : callable, optional
        Called with each result row as it arrives.
    planner_options : dict, optional
        ``MPCConfig`` overrides for every episode (e.g. ``{"confidence": 0.95}``), checked
        here before any episode runs.
    """
    from tqdm import tqdm

    opts = dict(planner_options or {})
    _planner(tuple(sorted(opts.items())))  # fail now on a bad option, not in a worker
    jobs = [(sc, p, int(s), opts) for sc in scenarios for p in predictors for s in seeds]
    jobs += [(replace(sc, name=f"{sc.name}[empty]", pedestrians=()), "none", 0, opts)
             for sc in scenarios]
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), desc="episodes", disable=not progress, unit="ep")
    if workers <= 1:
        for job in jobs:
            rows.append(_run_packed(job))
            if on_row:
                on_row(rows[-1])
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for row in pool.map(_run_packed, jobs, chunksize=4):
                rows.append(row)
                if on_row:
                    on_row(row)
                bar.update()
    bar.close()
    empty = {r["scenario"][: -len("[empty]")]: float(r["time_to_goal"])
             for r in rows if r["scenario"].endswith("[empty]")}
    return [r for r in rows if not r["scenario"].endswith("[empty]")], empty


def summarize(rows: Sequence[dict[str, Any]], empty: dict[str, float], *,
              by_scenario: bool = False) -> list[dict[str, Any]]:
    """Aggregate rows per predictor (and scenario): one summary dict each.

    Keys: ``predictor``, ``scenario`` (``"all"`` unless ``by_scenario``), ``episodes``,
    ``collision_rate``, ``clearance_p5/p50/min`` [m] (per-episode minimum clearance),
    ``time_to_goal_mean`` [s] (over episodes reaching the goal), ``time_ratio_empty`` (mean of
    each episode's time to goal over its scenario's empty run), ``yield_ratio_empty`` and
    ``occupancy_ratio_empty`` (the same ratio for the analytic references of
    :mod:`scenarios.yield_reference`: a car without acceleration limits that yields at every
    zebra, and one that only keeps clear of pedestrians near its corridor), ``time_ratio_yield``
    (mean of each episode's time over its yield reference; the reference ratios leave out
    episodes whose reference is infinite, counted in ``yield_infeasible``), ``goal_rate``,
    ``fallback_rate`` (fraction of steps), ``episodes_with_fallback``, ``solve_ms_median``,
    ``solve_ms_p95``, ``max_decel_mean`` [m/s^2], ``real_time_factor_median``.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        key = (r["predictor"], r["scenario"] if by_scenario else "all")
        groups.setdefault(key, []).append(r)
    out = []
    for (pred, scen), rs in groups.items():
        clear = np.array([r["min_clearance"] for r in rs], float)
        clear = np.where(np.isfinite(clear), clear, np.nan)
        seen = bool(np.isfinite(clear).any())
        reached = [r for r in rs if r["goal_reached"]]
        ratios = [r["time_to_goal"] / empty[r["scenario"]] for r in reached
                  if r["scenario"] in empty and empty[r["scenario"]] > 0]
        steps = sum(r["n_steps"] for r in rs)

        def bound_ratio(key: str, rs: list[dict[str, Any]] = rs) -> float:
            vals = [r[key] / empty[r["scenario"]] for r in rs
                    if math.isfinite(r.get(key, math.nan)) and empty.get(r["scenario"], 0) > 0]
            return float(np.mean(vals)) if vals else math.nan

        over_yield = [r["time_to_goal"] / r["yield_time"] for r in reached
                      if math.isfinite(r.get("yield_time", math.nan)) and r["yield_time"] > 0]
        out.append({
            "predictor": pred, "scenario": scen, "episodes": len(rs),
            "collision_rate": float(np.mean([r["collision"] for r in rs])),
            "clearance_min": float(np.nanmin(clear)) if seen else math.nan,
            "clearance_p5": float(np.nanpercentile(clear, 5)) if seen else math.nan,
            "clearance_p50": float(np.nanpercentile(clear, 50)) if seen else math.nan,
            "time_to_goal_mean": (float(np.mean([r["time_to_goal"] for r in reached]))
                                  if reached else math.nan),
            "time_ratio_empty": float(np.mean(ratios)) if ratios else math.nan,
            "yield_ratio_empty": bound_ratio("yield_time"),
            "occupancy_ratio_empty": bound_ratio("occupancy_time"),
            "time_ratio_yield": float(np.mean(over_yield)) if over_yield else math.nan,
            "yield_infeasible": sum(not math.isfinite(r.get("yield_time", 0.0)) for r in rs),
            "goal_rate": len(reached) / len(rs),
            "fallback_rate": sum(r["fallback_count"] for r in rs) / max(1, steps),
            "episodes_with_fallback": float(np.mean([r["fallback_count"] > 0 for r in rs])),
            "solve_ms_median": float(np.median([r["solve_ms_median"] for r in rs])),
            "solve_ms_p95": float(np.median([r["solve_ms_p95"] for r in rs])),
            "max_decel_mean": float(np.mean([r["max_decel"] for r in rs])),
            "real_time_factor_median": float(np.median([r["real_time_factor"] for r in rs])),
        })
    order = {p: i for i, p in enumerate(dict.fromkeys(r["predictor"] for r in rows))}
    out.sort(key=lambda d: (d["scenario"], order[d["predictor"]]))
    return out


COLUMNS = (
    ("scenario", "scenario", "{}"), ("predictor", "predictor", "{}"), ("episodes", "n", "{}"),
    ("collision_rate", "collision rate", "{:.3f}"), ("clearance_min", "min clr [m]", "{:.2f}"),
    ("clearance_p5", "clr p5 [m]", "{:.2f}"), ("clearance_p50", "clr p50 [m]", "{:.2f}"),
    ("time_to_goal_mean", "T goal [s]", "{:.2f}"), ("time_ratio_empty", "T / T_empty", "{:.3f}"),
    ("yield_ratio_empty", "T_yield / T_empty", "{:.3f}"),
    ("occupancy_ratio_empty", "T_occ / T_empty", "{:.3f}"),
    ("time_ratio_yield", "T / T_yield", "{:.3f}"), ("yield_infeasible", "no T_yield", "{}"),
    ("goal_rate", "goal rate", "{:.3f}"), ("fallback_rate", "fallback rate", "{:.4f}"),
    ("episodes_with_fallback", "ep. w/ fallback", "{:.2f}"),
    ("solve_ms_median", "solve ms p50", "{:.1f}"), ("solve_ms_p95", "solve ms p95", "{:.1f}"),
)


def format_table(summary: Sequence[dict[str, Any]]) -> str:
    """Markdown table of :func:`summarize` output."""
    head = "| " + " | ".join(c[1] for c in COLUMNS) + " |"
    sep = "|" + "|".join("---" for _ in COLUMNS) + "|"
    lines = [head, sep]
    for s in summary:
        cells = []
        for key, _, fmt in COLUMNS:
            v = s[key]
            cells.append("nan" if isinstance(v, float) and math.isnan(v) else fmt.format(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_results(out: str | Path, rows: Sequence[dict[str, Any]], summary: Sequence[dict[str, Any]],
                  per_scenario: Sequence[dict[str, Any]], empty: dict[str, float],
                  meta: dict[str, Any]) -> list[Path]:
    """Write ``episodes.csv``, ``summary.csv`` and ``sweep.json`` into folder ``out``
    (in the JSON, NaN and infinite values are written as null)."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in (("episodes.csv", rows), ("summary.csv", list(summary) + list(per_scenario))):
        p = folder / name
        with p.open("w", newline="") as fh:
            if data:
                w = csv.DictWriter(fh, fieldnames=list(data[0]))
                w.writeheader()
                w.writerows(data)
        paths.append(p)
    p = folder / "sweep.json"
    doc = _json_safe({"meta": meta, "empty_time_to_goal": empty, "summary": summary,
                      "per_scenario": per_scenario, "episodes": rows})
    p.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    paths.append(p)
    return paths


def _json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars as Python numbers and NaN/inf as None (standard JSON)."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def default_workers() -> int:
    """Worker processes for sweeps: the number of CPUs (at most 4)."""
    return max(1, min(4, os.cpu_count() or 1))
