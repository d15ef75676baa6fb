"""Helpers shared by the benchmark scripts: timing, machine description, table output."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    return {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }


def time_calls(fn: Callable[[], object], runs: int, warmup: int = 5) -> dict[str, float]:
    """Median, p95, min and mean wall time [s] of ``runs`` calls of ``fn``."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    ts.sort()
    return {
        "median": statistics.median(ts),
        "p95": ts[min(len(ts) - 1, int(0.95 * len(ts)))],
        "min": ts[0],
        "mean": statistics.fmean(ts),
        "runs": runs,
    }


def markdown_table(header: list[str], rows: list[list[object]]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def write_json(name: str, data: dict[str, Any]) -> Path:
    """Write ``benchmarks/results/<name>.json``."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(data, indent=2))
    return path
