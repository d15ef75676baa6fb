"""Closed-loop fingerprint: do two source trees drive the same episodes?

Runs every library scenario (except the dataset replays that need ``../shared/data``, which run
when it is there) with the LQR and constant-velocity predictors on two seeds (72 episodes with
the data), and writes each episode's outcome metrics (timings dropped) and a hash of its ego
trajectory (rounded to 1e-6) to JSON. ``--compare A B`` lists the episodes that differ and exits
1 when any does.

Usage::

    python benchmarks/closed_loop_fingerprint.py before.json        # in the old tree
    python benchmarks/closed_loop_fingerprint.py after.json         # in the new tree
    python benchmarks/closed_loop_fingerprint.py --compare before.json after.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

PREDICTORS = ("lqr", "cv")
SEEDS = (0, 1)
TIMING_WORDS = ("time_ms", "solve", "wall", "real_time")


def fingerprint_one(task: tuple[str, str, int]) -> tuple[str, dict[str, Any]]:
    """The metrics (without timings) and the ego-trajectory hash of one episode."""
    import numpy as np

    from scenarios.closed_loop import default_planner, run_episode
    from scenarios.spec import load_scenario

    name, predictor, seed = task
    episode = run_episode(load_scenario(name), predictor, default_planner(), seed=seed, log_predictions=False)
    metrics = {
        k: v for k, v in episode.metrics.to_dict().items() if not any(word in k for word in TIMING_WORDS)
    }
    digest = hashlib.sha1(np.round(np.asarray(episode.ego), 6).tobytes()).hexdigest()[:16]
    return f"{name}|{predictor}|{seed}", {
        "metrics": json.loads(json.dumps(metrics, default=str)),
        "traj": digest,
    }


def library_names() -> list[str]:
    """Library scenarios this machine can run (dataset replays need the data)."""
    from scenarios.spec import load_scenario, scenario_names

    names = []
    for name in scenario_names():
        try:
            load_scenario(name)
        except (OSError, ValueError) as exc:
            print(f"skipping {name}: {exc}", file=sys.stderr)
            continue
        names.append(name)
    return names


def compare(path_a: str, path_b: str) -> int:
    """Print the episodes whose fingerprints differ; 0 when none does, 1 otherwise."""
    with open(path_a) as fa, open(path_b) as fb:
        a, b = json.load(fa), json.load(fb)
    differ = 0
    for key in sorted(set(a) | set(b)):
        if a.get(key) != b.get(key):
            differ += 1
            ma, mb = a.get(key, {}).get("metrics", {}), b.get(key, {}).get("metrics", {})
            fields = [f for f in sorted(set(ma) | set(mb)) if ma.get(f) != mb.get(f)]
            print("differs:", key, "fields:", ", ".join(fields[:6]) or "trajectory only")
    print(f"{differ} of {len(set(a) | set(b))} differ")
    return 1 if differ else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", help="JSON file to write")
    parser.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two fingerprints")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    if not args.out:
        parser.error("give an output file or --compare A B")
    tasks = [(n, p, s) for n in library_names() for p in PREDICTORS for s in SEEDS]
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        results = dict(pool.map(fingerprint_one, tasks))
    with open(args.out, "w") as f:
        json.dump(results, f, indent=1, sort_keys=True)
    print(f"wrote {len(results)} episodes to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
