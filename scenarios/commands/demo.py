"""``pedmpc demo``: run the default scenario and write its animation and summary plot.

Runs the library scenario ``crossing_straight`` (a pedestrian crosses the zebra in front of the
ego car) with the LQR predictor and the MPC planner in highway-env, headless, and writes
(``<out>`` defaults to ``out/demo/``; a fresh ``out/demo-N/`` when that one already holds a demo;
an explicit ``--out`` holding one is replaced only with ``--overwrite``)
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

from scenarios.commands._args import int_in
from scenarios.predictors import CLOSED_LOOP_PREDICTORS

DEFAULT_SCENARIO = "crossing_straight"


def register(subparsers: Any) -> None:
    """Add the ``demo`` sub-command."""
    p = subparsers.add_parser(
        "demo",
        help="run the default scenario, write out/demo/demo.gif and demo_summary.png",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=None, help="output folder (default out/demo/)")
    p.add_argument("--overwrite", action="store_true", help="replace a demo already in --out")
    p.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO,
        help=f"library scenario name or .toml path (default {DEFAULT_SCENARIO})",
    )
    p.add_argument("--predictor", default="lqr", help=f"{CLOSED_LOOP_PREDICTORS.help_text()} (default lqr)")
    p.add_argument("--seed", type=int_in(0), default=0, help="episode seed >= 0 (default 0)")
    p.add_argument(
        "--every", type=int_in(1), default=2, help="GIF frame stride in 0.1 s policy steps, >= 1 (default 2)"
    )
    p.add_argument(
        "--mp4",
        action="store_true",
        help="also write <out>/demo.mp4 (needs imageio-ffmpeg: pip install 'pedmpc[video]')",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the episode and write the pictures; prints the outcome and the files written."""
    from scenarios.closed_loop import check_expectations, run_episode
    from scenarios.outputs import atomic_path, prepare_output_dir
    from scenarios.render import check_animation_path, summary_plot, write_animation
    from scenarios.spec import load_scenario

    t0 = time.perf_counter()
    names = ["demo.gif", "demo_summary.png", "demo_episode.npz"] + ["demo.mp4"] * args.mp4
    scenario = load_scenario(args.scenario)
    out = prepare_output_dir(args.out, "demo", names, overwrite=args.overwrite)
    if args.mp4:
        check_animation_path(out / "demo.mp4")  # before the episode, not after it
    episode = run_episode(scenario, args.predictor, seed=args.seed)
    m = episode.metrics
    with atomic_path(out / "demo_episode.npz") as tmp:
        episode.save(tmp)
    log = out / "demo_episode.npz"
    videos = []
    for name in names[:1] + names[3:]:
        with atomic_path(out / name) as tmp:
            write_animation(episode, tmp, every=args.every)
        videos.append(out / name)
    png = out / "demo_summary.png"
    with atomic_path(png) as tmp:
        summary_plot(episode, tmp)
    fails = check_expectations(m, scenario.expect)
    goal = f"reached at {m.time_to_goal:.1f} s" if m.goal_reached else "not reached"
    print(
        f"scenario {scenario.name!r}, predictor {episode.predictor!r}, seed {args.seed}: "
        f"{'COLLISION' if m.collision else 'no collision'}, min clearance "
        f"{m.min_clearance:.2f} m, goal {goal}, "
        f"fallbacks {m.fallback_count}, solve {m.solve_ms_median:.1f} ms median, "
        f"episode {m.real_time_factor:.0f}x real time"
    )
    print("expectations: " + ("met" if not fails else "FAILED: " + "; ".join(fails)))
    for v in videos:
        print(f"wrote {v}")
    print(f"wrote {png}\nwrote {log}\n({time.perf_counter() - t0:.1f} s)")
    return 0
