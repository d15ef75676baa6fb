"""``pedmpc scenario list|run|sweep``: the closed-loop scenario library.

- ``list``: library scenarios with their tags and descriptions;
- ``run NAME``: one episode; prints the metrics and the expectation check; with ``--out`` writes
  the log (``.npz``), and with ``--gif`` the animation and the summary plot;
- ``st NAME``: one seed run with several predictors, drawn as arc length over time against the
  zebras' blocked times and the yield reference (:mod:`scenarios.yield_reference`);
- ``sweep``: seeded episodes of several scenarios x predictors (same seeds for every
  predictor), a progress bar, a comparison table (collision rate, min-clearance percentiles,
  mean time to goal and its ratio to the empty-intersection run and to the yield reference,
  fallback rate) and
  ``episodes.csv``, ``summary.csv``, ``sweep.json`` and ``table.md`` in ``--out``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    """Add the ``scenario`` sub-command."""
    p = subparsers.add_parser(
        "scenario", help="list, run, st or sweep the closed-loop scenario library",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.add_parser("list", help="list the library scenarios").set_defaults(func=run_list)
    r = sub.add_parser("run", help="run one episode")
    r.add_argument("name", help="library scenario name or .toml path")
    r.add_argument("--predictor", default="lqr",
                   help="lqr, lqr-relinearised, cv, rl, none or oracle (default lqr)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", type=Path, default=None,
                   help="folder for the log and pictures (default out/runs with --gif/--mp4)")
    r.add_argument("--gif", action="store_true", help="also write the GIF and summary plot")
    r.add_argument("--mp4", action="store_true",
                   help="also write an MP4 and the summary plot (needs pedmpc[video])")
    r.set_defaults(func=run_one)
    st = sub.add_parser("st", help="arc length over time of one seed's runs against the zebras' "
                        "blocked times and the yield reference (PNG)")
    st.add_argument("name", help="library scenario name or .toml path")
    st.add_argument("--seed", type=int, default=0)
    st.add_argument("--predictor", default="lqr,cv,oracle",
                    help="comma-separated predictors (default lqr,cv,oracle)")
    st.add_argument("--out", type=Path, default=None,
                    help="PNG path (default out/st_<name>_<seed>.png)")
    st.set_defaults(func=run_st)
    s = sub.add_parser("sweep", help="seeded sweep over scenarios x predictors")
    s.add_argument("--scenarios", default="tag:crossing",
                   help="comma-separated names, or tag:TAG (default tag:crossing)")
    s.add_argument("--seeds", type=int, default=200, help="seeds per scenario (default 200)")
    s.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    s.add_argument("--predictor", default="lqr,cv,none,oracle",
                   help="comma-separated predictors (default lqr,cv,none,oracle)")
    s.add_argument("--workers", type=int, default=None, help="processes (default: CPUs, <= 4)")
    s.add_argument("--out", type=Path, default=Path("out/sweep"),
                   help="output folder (default out/sweep)")
    s.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    level = s.add_mutually_exclusive_group()
    level.add_argument("--confidence", type=float, default=None,
                       help="planner's per-step chance-constraint level (default 0.99)")
    level.add_argument("--horizon-risk", type=float, default=None,
                       help="whole-horizon risk bound per obstacle instead of a per-step level")
    s.add_argument("--chance-form", choices=("halfplane", "ellipse"), default=None,
                   help="planner's chance-constraint form (default halfplane)")
    s.add_argument("--far-confidence", type=float, default=None,
                   help="fail-safe planner: the nominal plan's level after --near-horizon, "
                        "accepted only with a full-level braking path (not with "
                        "--horizon-risk)")
    s.add_argument("--near-horizon", type=float, default=None,
                   help="fail-safe planner: seconds at the full level (default 1.5)")
    s.set_defaults(func=run_sweep)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_list(args: argparse.Namespace) -> int:
    """Print the library."""
    from scenarios.spec import load_scenario, scenario_names

    for name in scenario_names():
        sc = load_scenario(name)
        tags = ",".join(sc.tags)
        print(f"{name:24s} [{tags}] {sc.ego.route:8s} {len(sc.pedestrians)} ped spec(s)  "
              f"{sc.description}")
    return 0


def run_one(args: argparse.Namespace) -> int:
    """Run one episode and report."""
    from scenarios.closed_loop import check_expectations, run_episode
    from scenarios.spec import load_scenario

    sc = load_scenario(args.name)
    if args.mp4:
        from scenarios.render import check_animation_path

        check_animation_path(Path("x.mp4"))  # fail before the episode, not after it
    if (args.gif or args.mp4) and args.out is None:
        args.out = Path("out") / "runs"
    ep = run_episode(sc, args.predictor, seed=args.seed, log_predictions=bool(args.gif or args.mp4))
    m = ep.metrics
    for key, val in m.to_dict().items():
        print(f"  {key:30s} {val}")
    fails = check_expectations(m, sc.expect)
    print("expectations: " + ("met" if not fails else "FAILED: " + "; ".join(fails)))
    if args.out is not None:
        stem = Path(args.out) / f"{sc.name}_{ep.predictor}_{args.seed}"
        print(f"wrote {ep.save(stem.with_suffix('.npz'))}")
        if args.gif or args.mp4:
            from scenarios.render import summary_plot, write_animation

            for suffix in [".gif"] * args.gif + [".mp4"] * args.mp4:
                print(f"wrote {write_animation(ep, stem.with_suffix(suffix))}")
            png = stem.parent / (stem.name + "_summary.png")
            summary_plot(ep, png)
            print(f"wrote {png}")
    return 0 if not fails else 1


def run_st(args: argparse.Namespace) -> int:
    """Run one seed with each predictor and draw the s-t diagram."""
    from scenarios.closed_loop import run_episode
    from scenarios.render import st_diagram
    from scenarios.spec import load_scenario
    from scenarios.yield_reference import yield_reference

    sc = load_scenario(args.name)
    names = parse_predictors(args.predictor)
    episodes = [run_episode(sc, p, seed=args.seed, log_predictions=False) for p in names]
    out = args.out or Path("out") / f"st_{sc.name}_{args.seed}.png"
    st_diagram(sc, args.seed, episodes, out)
    ref = yield_reference(sc, args.seed)
    print(f"yield reference: goal at {ref.time_to_goal:.2f} s ({ref.ratio:.3f}x the free "
          f"{ref.free_time:.2f} s); waits " + ", ".join(f"{n} {w:.2f} s" for n, w in ref.waits))
    for ep in episodes:
        m = ep.metrics
        print(f"{ep.predictor:>16s}: goal {m.time_to_goal:.2f} s, min clearance "
              f"{m.min_clearance:.2f} m, collision {m.collision}")
    print(f"wrote {out}")
    return 0


def parse_predictors(spec: str) -> list[str]:
    """Predictor names from a comma-separated list, checked against the known ones."""
    from scenarios.errors import ScenarioError
    from scenarios.predictors import PREDICTOR_NAMES

    predictors = [p.strip() for p in spec.split(",") if p.strip()]
    bad = [p for p in predictors if p not in PREDICTOR_NAMES]
    if bad or not predictors:
        raise ScenarioError(f"unknown predictor(s) {bad or spec!r}: choose from {PREDICTOR_NAMES}")
    return predictors


def select_scenarios(spec: str) -> list[Any]:
    """Scenarios from ``"tag:TAG"`` or comma-separated names/paths."""
    from scenarios.errors import ScenarioError
    from scenarios.spec import load_library, load_scenario

    if spec.startswith("tag:"):
        out = load_library(spec[4:])
        if not out:
            raise ScenarioError(f"no library scenario carries the tag {spec[4:]!r}")
        return out
    return [load_scenario(n.strip()) for n in spec.split(",") if n.strip()]


def run_sweep(args: argparse.Namespace) -> int:
    """Run the sweep, print the tables, write the files."""
    from scenarios.errors import ScenarioError
    from scenarios.sweep import default_workers, format_table, run_sweep, summarize, write_results

    scenarios = select_scenarios(args.scenarios)
    predictors = parse_predictors(args.predictor)
    if args.seeds < 1:
        raise ScenarioError(f"--seeds must be >= 1, got {args.seeds}")
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    workers = args.workers or default_workers()
    options = {k: v for k, v in (("confidence", args.confidence),
                                 ("chance_form", args.chance_form),
                                 ("horizon_risk", args.horizon_risk),
                                 ("far_confidence", args.far_confidence),
                                 ("near_horizon", args.near_horizon)) if v is not None}
    t0 = time.perf_counter()
    rows, empty = run_sweep(scenarios, predictors, seeds, workers=workers,
                            progress=not args.no_progress, planner_options=options)
    wall = time.perf_counter() - t0
    summary = summarize(rows, empty)
    per = summarize(rows, empty, by_scenario=True)
    table = format_table(summary)
    per_table = format_table(per)
    print(table + "\n\nper scenario:\n" + per_table)
    meta = {"scenarios": [s.name for s in scenarios], "predictors": predictors,
            "seeds": [seeds[0], seeds[-1]], "workers": workers, "wall_time_s": wall,
            "planner_options": options}
    paths = write_results(args.out, rows, summary, per, empty, meta)
    md = Path(args.out) / "table.md"
    opt_note = f"; planner options {options}" if options else ""
    md.write_text(f"{len(rows)} episodes ({len(scenarios)} scenarios x {len(predictors)} "
                  f"predictors x {len(seeds)} seeds), {wall:.0f} s on {workers} workers"
                  f"{opt_note}\n\n"
                  f"{table}\n\nPer scenario:\n\n{per_table}\n")
    print("\n".join(f"wrote {p}" for p in [*paths, md]) + f"\n({wall:.0f} s)")
    return 0
