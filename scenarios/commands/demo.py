"""``pedmpc demo``: run the default scenario and write its animation and summary plot.

Runs the library scenario ``crossing_straight`` (a pedestrian crosses the zebra in front of the
ego car) with the LQR predictor and the MPC planner in highway-env, headless, and writes
``<out>/demo.gif`` (top view: road, walk graph, pedestrian, its 99 % ellipses per branch, the
ego's plan), ``<out>/demo_summary.png`` (speed, clearance, solve time) and
``<out>/demo_episode.npz`` (the full log, reloadable with ``scenarios.load_episode``); with
``--mp4`` also ``<out>/demo.mp4`` (H.264; needs the ``video`` extra, ``imageio-ffmpeg``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

DEFAULT_SCENARIO = "crossing_straight"


def register(subparsers: Any) -> None:
    """Add the ``demo`` sub-command."""
    p = subparsers.add_parser(
        "demo", help="run the default scenario, write out/demo.gif and out/demo_summary.png",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out/)")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help=f"library scenario name or .toml path (default {DEFAULT_SCENARIO})")
    p.add_argument("--predictor", default="lqr",
                   help="lqr, lqr-relinearised, cv, rl, none or oracle (default lqr)")
    p.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    p.add_argument("--every", type=int, default=2,
                   help="GIF frame stride in 0.1 s policy steps (default 2)")
    p.add_argument("--mp4", action="store_true",
                   help="also write <out>/demo.mp4 (needs imageio-ffmpeg: pip install 'pedmpc[video]')")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the episode and write the pictures; prints the outcome and the files written."""
    from scenarios.closed_loop import check_expectations, run_episode
    from scenarios.render import check_animation_path, summary_plot, write_animation
    from scenarios.spec import load_scenario

    t0 = time.perf_counter()
    out = Path(args.out)
    if args.mp4:
        check_animation_path(out / "demo.mp4")  # before the episode, not after it
    scenario = load_scenario(args.scenario)
    episode = run_episode(scenario, args.predictor, seed=args.seed)
    m = episode.metrics
    out.mkdir(parents=True, exist_ok=True)
    log = episode.save(out / "demo_episode.npz")
    videos = [write_animation(episode, out / "demo.gif", every=args.every)]
    if args.mp4:
        videos.append(write_animation(episode, out / "demo.mp4", every=args.every))
    png = out / "demo_summary.png"
    summary_plot(episode, png)
    fails = check_expectations(m, scenario.expect)
    goal = f"reached at {m.time_to_goal:.1f} s" if m.goal_reached else "not reached"
    print(f"scenario {scenario.name!r}, predictor {episode.predictor!r}, seed {args.seed}: "
          f"{'COLLISION' if m.collision else 'no collision'}, min clearance "
          f"{m.min_clearance:.2f} m, goal {goal}, "
          f"fallbacks {m.fallback_count}, solve {m.solve_ms_median:.1f} ms median, "
          f"episode {m.real_time_factor:.0f}x real time")
    print("expectations: " + ("met" if not fails else "FAILED: " + "; ".join(fails)))
    for v in videos:
        print(f"wrote {v}")
    print(f"wrote {png}\nwrote {log}\n({time.perf_counter() - t0:.1f} s)")
    return 0
