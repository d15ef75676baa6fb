"""``pedmpc scenario list|run|st|sweep``: the closed-loop scenario library.

- ``list``: library scenarios with their tags and descriptions;
- ``run NAME``: one episode; prints the metrics and the expectation check; with ``--out`` writes
  the log (``.npz``), and with ``--gif``/``--mp4`` the animation and the summary plot (default
  folder ``out/scenario-run/``);
- ``st NAME``: one seed run with several predictors, drawn as arc length over time against the
  zebras' blocked times and the yield reference (:mod:`scenarios.yield_reference`); default
  ``out/scenario-st/st_<name>_<seed>.png``;
- ``sweep``: seeded episodes of several scenarios x predictors (same seeds for every
  predictor), a progress bar, a comparison table (collision rate, min-clearance percentiles,
  mean time to goal and its ratio to the empty-intersection run and to the yield reference,
  fallback rate, failed episodes). Into ``--out`` (default ``out/sweep/``): ``manifest.json``
  before the first episode, each episode appended to ``episodes.jsonl`` as it finishes, and at
  the end ``episodes.csv``, ``summary.csv``, ``sweep.json`` and ``table.md``, computed from
  ``episodes.jsonl`` read back in streaming fashion (the driver never holds the rows). Ctrl-C
  keeps the finished episodes and prints the command that continues the sweep (``--resume``). With
  ``--study FILE`` the grid comes from a study file (scenarios, predictors, seeds, planner
  option grids, shard size; ``--shards A:B`` runs some shards) and the end writes
  ``summary.csv``, ``study.json`` and ``table.md`` (the episodes stay in ``episodes.jsonl``).
  ``--backend ray`` runs the episodes on a Ray cluster (``--address``, or a local Ray with
  ``--workers`` CPUs; ``pip install 'pedmpc[cluster]'``; docs/cluster.md); a sweep started on
  one backend resumes on the other.

Outputs are checked before any work; an existing explicit ``--out`` is replaced only with
``--overwrite``, a taken default folder moves on to ``out/<command>-2/`` ... (scenarios.outputs).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from scenarios.commands._args import int_in

PICTURE_SUFFIXES = (".png", ".pdf", ".svg")
SWEEP_FILES = (
    "manifest.json",
    "episodes.jsonl",
    "episodes.csv",
    "summary.csv",
    "sweep.json",
    "table.md",
    "study.json",
)
"""Every file a sweep writes into its folder (scenarios.sweep_store, scenarios.sweep); a study
(``--study``) writes ``study.json`` instead of ``episodes.csv`` and ``sweep.json``."""
PLANNER_FLAGS = (
    ("--confidence", "confidence"),
    ("--chance-form", "chance_form"),
    ("--horizon-risk", "horizon_risk"),
    ("--far-confidence", "far_confidence"),
    ("--near-horizon", "near_horizon"),
)
"""Sweep options that override an ``MPCConfig`` field (flag, field)."""
MAX_LISTED_FAILURES = 20
EXIT_INTERRUPTED = 130


def register(subparsers: Any) -> None:
    """Add the ``scenario`` sub-command."""
    p = subparsers.add_parser(
        "scenario",
        help="list, run, st or sweep the closed-loop scenario library",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.add_parser("list", help="list the library scenarios").set_defaults(func=run_list)
    r = sub.add_parser("run", help="run one episode")
    r.add_argument("name", help="library scenario name or .toml path")
    from scenarios.predictors import CLOSED_LOOP_PREDICTORS

    r.add_argument("--predictor", default="lqr", help=f"{CLOSED_LOOP_PREDICTORS.help_text()} (default lqr)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for the log and pictures (default out/scenario-run with "
        "--gif/--mp4; without any of the three nothing is written)",
    )
    r.add_argument("--gif", action="store_true", help="also write the GIF and summary plot")
    r.add_argument(
        "--mp4", action="store_true", help="also write an MP4 and the summary plot (needs pedmpc[video])"
    )
    r.add_argument("--overwrite", action="store_true", help="replace this run's files in an existing --out")
    r.set_defaults(func=run_one)
    st = sub.add_parser(
        "st",
        help="arc length over time of one seed's runs against the zebras' "
        "blocked times and the yield reference (PNG)",
    )
    st.add_argument("name", help="library scenario name or .toml path")
    st.add_argument("--seed", type=int, default=0)
    st.add_argument(
        "--predictor", default="lqr,cv,oracle", help="comma-separated predictors (default lqr,cv,oracle)"
    )
    st.add_argument(
        "--out",
        type=Path,
        default=None,
        help="picture file .png/.pdf/.svg (default out/scenario-st/st_<name>_<seed>.png)",
    )
    st.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    st.set_defaults(func=run_st)
    _register_sweep(sub)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


SWEEP_DEFAULTS = {"scenarios": "tag:crossing", "seeds": 200, "seed0": 0, "predictor": "lqr,cv,none,oracle"}
"""Defaults of the grid options of a sweep (not allowed with --study, which declares its own)."""


def _register_sweep(sub: Any) -> None:
    """Add ``scenario sweep``."""
    s = sub.add_parser(
        "sweep",
        help="seeded sweep over scenarios x predictors, or a declared "
        "study (resumable, local or on a Ray cluster)",
    )
    _sweep_grid_arguments(s)
    _sweep_run_arguments(s)
    _sweep_planner_arguments(s)
    s.set_defaults(func=run_sweep)


def _sweep_grid_arguments(s: argparse.ArgumentParser) -> None:
    """What a sweep runs: the grid options, or a study file and its shards."""
    s.add_argument(
        "--scenarios", default=None, help="comma-separated names, or tag:TAG (default tag:crossing)"
    )
    s.add_argument("--seeds", type=int_in(1), default=None, help="seeds per scenario, >= 1 (default 200)")
    s.add_argument("--seed0", type=int, default=None, help="first seed (default 0)")
    s.add_argument(
        "--predictor", default=None, help="comma-separated predictors (default lqr,cv,none,oracle)"
    )
    s.add_argument(
        "--study",
        type=Path,
        default=None,
        help="a study file (TOML, pedmpc-study/1: grids over scenarios, predictors, "
        "seeds and planner options, and a shard size; docs/cluster.md) instead "
        "of --scenarios/--seeds/--seed0/--predictor and the planner options",
    )
    s.add_argument(
        "--shards",
        default=None,
        metavar="A:B",
        help="with --study: run only shards A to B-1 (also A, A: or :B; default all)",
    )


def _sweep_run_arguments(s: argparse.ArgumentParser) -> None:
    """Where and how a sweep runs: backend, workers, output folder, resume, progress."""
    s.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: this machine's processes (default); ray: a Ray cluster (needs "
        "pip install 'pedmpc[cluster]')",
    )
    s.add_argument(
        "--address",
        default=None,
        help="with --backend ray: the cluster (auto, HOST:6379 or ray://HOST:10001); "
        "default a local Ray with --workers CPUs, shut down after the run",
    )
    s.add_argument(
        "--workers",
        type=int_in(1),
        default=None,
        help="processes, or the local Ray's CPUs with --backend ray (default: CPUs, <= 4)",
    )
    s.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default out/sweep, or a fresh out/sweep-N when it holds a sweep)",
    )
    again = s.add_mutually_exclusive_group()
    again.add_argument(
        "--overwrite",
        action="store_true",
        help="start again in an --out that holds a sweep (its files are replaced)",
    )
    again.add_argument(
        "--resume",
        action="store_true",
        help="continue the sweep in --out: same options, only the episodes not "
        "yet done (and the failed ones) run; any backend",
    )
    s.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _sweep_planner_arguments(s: argparse.ArgumentParser) -> None:
    """The planner options of a sweep's episodes (levels, form, the fail-safe planner)."""
    level = s.add_mutually_exclusive_group()
    level.add_argument(
        "--confidence",
        type=float,
        default=None,
        help="planner's per-step chance-constraint level (default 0.99)",
    )
    level.add_argument(
        "--horizon-risk",
        type=float,
        default=None,
        help="whole-horizon risk bound per obstacle instead of a per-step level",
    )
    s.add_argument(
        "--chance-form",
        choices=("halfplane", "ellipse"),
        default=None,
        help="planner's chance-constraint form (default halfplane)",
    )
    s.add_argument(
        "--far-confidence",
        type=float,
        default=None,
        help="fail-safe planner: the nominal plan's level after --near-horizon, "
        "accepted only with a full-level braking path (not with "
        "--horizon-risk)",
    )
    s.add_argument(
        "--near-horizon",
        type=float,
        default=None,
        help="fail-safe planner: seconds at the full level (default 1.5)",
    )


def run_list(args: argparse.Namespace) -> int:
    """Print the library."""
    from scenarios.spec import load_scenario, scenario_names

    for name in scenario_names():
        sc = load_scenario(name)
        tags = ",".join(sc.tags)
        print(f"{name:24s} [{tags}] {sc.ego.route:8s} {len(sc.pedestrians)} ped spec(s)  {sc.description}")
    return 0


def run_one(args: argparse.Namespace) -> int:
    """Run one episode and report; with ``--out``, ``--gif`` or ``--mp4`` write its files."""
    from scenarios.closed_loop import check_expectations, run_episode
    from scenarios.errors import ScenarioError
    from scenarios.outputs import atomic_path, prepare_output_dir
    from scenarios.spec import load_scenario

    sc = load_scenario(args.name)
    predictors = parse_predictors(args.predictor)
    if len(predictors) != 1:
        raise ScenarioError(f"--predictor: 'scenario run' takes one predictor, got {args.predictor!r}")
    if args.mp4:
        from scenarios.render import check_animation_path

        check_animation_path(Path("x.mp4"))  # fail before the episode, not after it
    stem = f"{sc.name}_{predictors[0]}_{args.seed}"
    pictures = [f"{stem}{suffix}" for suffix in [".gif"] * args.gif + [".mp4"] * args.mp4]
    summary_png = f"{stem}_summary.png"
    folder = None
    if args.out is not None or pictures:  # checked before the episode runs
        names = [f"{stem}.npz", *pictures] + [summary_png] * bool(pictures)
        folder = prepare_output_dir(args.out, "scenario-run", names, overwrite=args.overwrite)
    ep = run_episode(sc, predictors[0], seed=args.seed, log_predictions=bool(pictures))
    m = ep.metrics
    for key, val in m.to_dict().items():
        print(f"  {key:30s} {val}")
    fails = check_expectations(m, sc.expect)
    print("expectations: " + ("met" if not fails else "FAILED: " + "; ".join(fails)))
    if folder is not None:
        with atomic_path(folder / f"{stem}.npz") as tmp:
            ep.save(tmp)
        print(f"wrote {folder / f'{stem}.npz'}")
        if pictures:
            from scenarios.render import summary_plot, write_animation

            for name in [*pictures, summary_png]:
                with atomic_path(folder / name) as tmp:
                    (summary_plot if name == summary_png else write_animation)(ep, tmp)
                print(f"wrote {folder / name}")
    return 0 if not fails else 1


def run_st(args: argparse.Namespace) -> int:
    """Run one seed with each predictor and draw the s-t diagram."""
    from scenarios.closed_loop import run_episode
    from scenarios.outputs import atomic_path, prepare_output_file
    from scenarios.render import st_diagram
    from scenarios.spec import load_scenario
    from scenarios.yield_reference import yield_reference

    sc = load_scenario(args.name)
    names = parse_predictors(args.predictor)
    out = prepare_output_file(
        args.out,
        "scenario-st",
        f"st_{sc.name}_{args.seed}.png",
        overwrite=args.overwrite,
        suffixes=PICTURE_SUFFIXES,
    )
    episodes = [run_episode(sc, p, seed=args.seed, log_predictions=False) for p in names]
    with atomic_path(out) as tmp:
        st_diagram(sc, args.seed, episodes, tmp)
    ref = yield_reference(sc, args.seed)
    print(
        f"yield reference: goal at {ref.time_to_goal:.2f} s ({ref.ratio:.3f}x the free "
        f"{ref.free_time:.2f} s); waits " + ", ".join(f"{n} {w:.2f} s" for n, w in ref.waits)
    )
    for ep in episodes:
        m = ep.metrics
        print(
            f"{ep.predictor:>16s}: goal {m.time_to_goal:.2f} s, min clearance "
            f"{m.min_clearance:.2f} m, collision {m.collision}"
        )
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


def _check_sweep_args(args: argparse.Namespace) -> None:
    """The backend (Ray installed?) and the options that go together, before any work.

    Raises
    ------
    BackendError
        ``--address`` without ``--backend ray``, or Ray not installed (the extra is named).
    ScenarioError
        Grid options with ``--study``, or ``--shards`` without it.
    """
    from scenarios.backends import check_backend
    from scenarios.errors import ScenarioError

    check_backend(args.backend, args.address)
    grid = [f"--{k}" for k in SWEEP_DEFAULTS if getattr(args, k) is not None] + [
        flag for flag, attr in PLANNER_FLAGS if getattr(args, attr) is not None
    ]
    if args.study is not None and grid:
        raise ScenarioError(f"--study {args.study}: the study file declares the grid; drop {', '.join(grid)}")
    if args.study is None and args.shards is not None:
        raise ScenarioError("--shards needs --study (a plain sweep is not sharded)")
    if args.study is None:
        for key, value in SWEEP_DEFAULTS.items():
            if getattr(args, key) is None:
                setattr(args, key, value)


def _sweep_request(args: argparse.Namespace) -> tuple[list[Any], list[str], list[int], dict[str, Any]]:
    """The scenarios, predictors, seeds and planner options the options ask for, all checked."""
    from scenarios.errors import ScenarioError
    from scenarios.sweep import check_planner_options

    scenarios = select_scenarios(args.scenarios)
    predictors = parse_predictors(args.predictor)
    for flag, names in (("--scenarios", [sc.name for sc in scenarios]), ("--predictor", predictors)):
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ScenarioError(f"{flag}: {twice} listed twice (each runs once per seed)")
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    options = {attr: getattr(args, attr) for _, attr in PLANNER_FLAGS if getattr(args, attr) is not None}
    check_planner_options(options)
    return scenarios, predictors, seeds, options


def sweep_command(args: argparse.Namespace, folder: Path, *, resume: bool) -> str:
    """The ``pedmpc scenario sweep`` command line of ``args`` writing into ``folder``."""
    parts = ["pedmpc", "scenario", "sweep"]
    if args.study is not None:
        parts += ["--study", str(args.study)] + ["--shards", args.shards] * (args.shards is not None)
    else:
        parts += [
            "--scenarios",
            args.scenarios,
            "--seeds",
            str(args.seeds),
            "--seed0",
            str(args.seed0),
            "--predictor",
            args.predictor,
        ]
    if args.backend != "local":
        parts += ["--backend", args.backend] + ["--address", args.address] * bool(args.address)
    if args.workers:
        parts += ["--workers", str(args.workers)]
    for flag, attr in PLANNER_FLAGS:
        if getattr(args, attr) is not None:
            parts += [flag, str(getattr(args, attr))]
    if args.no_progress:
        parts.append("--no-progress")
    parts += ["--out", str(folder)] + ["--resume"] * resume
    return shlex.join(parts)


def _open_sweep_folder(args: argparse.Namespace, make_manifest: Any) -> tuple[Path, dict[str, Any]]:
    """The sweep's folder (checked) and its manifest (``make_manifest(command)``, or the
    folder's own one continued with ``--resume``), written.

    Raises
    ------
    OutputError
        ``--out`` unusable or (without ``--resume``/``--overwrite``) already holding a sweep;
        ``--resume`` without ``--out``, without a manifest there, or asking for another sweep.
    """
    from scenarios.outputs import OutputError, prepare_output_dir
    from scenarios.sweep_store import check_resume, read_manifest, resumed_manifest, write_manifest

    if args.resume and args.out is None:
        raise OutputError(
            "--resume needs --out: the folder of the sweep to continue (the "
            "interrupted run printed its resume command)"
        )
    if args.resume and not Path(args.out).exists():
        raise OutputError(
            f"--resume: --out {args.out} does not exist; give the folder of the "
            "sweep to continue, or run without --resume"
        )
    folder = prepare_output_dir(
        args.out, "sweep", () if args.resume else SWEEP_FILES, overwrite=args.overwrite
    )
    command = sweep_command(args, folder, resume=args.resume)
    manifest = make_manifest(command)
    if args.resume:
        old = read_manifest(folder)
        for note in check_resume(old, manifest, folder=folder):
            print(note, file=sys.stderr)
        manifest = resumed_manifest(old, command, backend=args.backend)
    else:
        for name in SWEEP_FILES:  # only with --overwrite can any of them exist here
            (folder / name).unlink(missing_ok=True)
    write_manifest(folder, manifest)
    return folder, manifest


def run_sweep(args: argparse.Namespace) -> int:
    """Run (or resume) the sweep or study, streaming each episode; print the tables, write
    the files.

    A plain sweep runs as the one-option-set study of its grid (:func:`scenarios.study.grid_study`):
    its rows go to ``episodes.jsonl`` as they finish and the tables and files are computed
    from that file read back in streaming fashion, so the driver's memory does not grow with
    the sweep. Returns 0, 1 when an episode failed (after writing everything), or 130 on
    Ctrl-C (the finished episodes kept, the resume command printed).
    """
    from scenarios.study import grid_study, stream_study
    from scenarios.sweep import default_workers
    from scenarios.sweep_store import EPISODES, EpisodeStore, new_manifest

    _check_sweep_args(args)
    if args.study is not None:
        return run_study(args)
    request = _sweep_request(args)
    scenarios, predictors, seeds, options = request
    study = grid_study(scenarios, predictors, seeds[0], len(seeds), options)
    folder, manifest = _open_sweep_folder(
        args, lambda cmd: new_manifest(cmd, *request, n_tasks=study.n_tasks, backend=args.backend)
    )
    store = EpisodeStore(folder / EPISODES)
    done = study.done_flags(store)
    workers, n_done = args.workers or default_workers(), sum(done)
    print(
        f"sweep: {study.n_tasks} episodes ({n_done} already done) on {_where(args, workers)}; "
        f"writing {folder}",
        file=sys.stderr,
    )
    t0 = time.perf_counter()
    try:
        executor = _study_executor(args, study, min(workers, max(1, study.n_tasks - n_done)))
        stream_study(study, store, executor, progress=not args.no_progress, done=done)
    except KeyboardInterrupt:
        return _interrupted(args, study, store, folder, manifest, time.perf_counter() - t0)
    return _finish_sweep(args, study, store, folder, manifest, time.perf_counter() - t0, workers)


def _interrupted(
    args: argparse.Namespace, study: Any, store: Any, folder: Path, manifest: dict[str, Any], wall: float
) -> int:
    """After Ctrl-C: the manifest ``interrupted`` with the counts of the folder's rows, the
    command that continues printed; exit code 130."""
    from scenarios.study import study_counts
    from scenarios.sweep_store import finish_manifest, write_manifest

    counts = study_counts(study, store)
    write_manifest(folder, finish_manifest(manifest, "interrupted", wall, counts=(counts.ok, counts.errors)))
    _print_interrupted(counts.ok, counts.errors, study.n_tasks, sweep_command(args, folder, resume=True))
    return EXIT_INTERRUPTED


def _finish_sweep(
    args: argparse.Namespace,
    study: Any,
    store: Any,
    folder: Path,
    manifest: dict[str, Any],
    wall: float,
    workers: int,
) -> int:
    """Summarize the folder's episodes (streamed), write the files and the manifest; the exit
    code."""
    from scenarios.study import summarize_study
    from scenarios.sweep_store import finish_manifest, write_manifest

    result = summarize_study(study, store)
    c = result["counts"]
    manifest = finish_manifest(manifest, "complete", wall, counts=(c["ok"], c["errors"]))
    _write_sweep_outputs(folder, study, store, result, manifest, workers)
    write_manifest(folder, manifest)
    return _report_failures(
        _failed_rows(study, store),
        folder,
        sweep_command(args, folder, resume=True),
        total=c["ok"] + c["errors"],
    )


def _where(args: argparse.Namespace, workers: int) -> str:
    """Where the episodes run, for the first log line."""
    if args.backend == "ray":
        return f"Ray ({args.address or f'a local Ray with {workers} CPUs'})"
    return f"{workers} worker(s)"


def _print_interrupted(n_ok: int, failed: int, total: int, resume: str) -> None:
    print(
        f"interrupted: {n_ok} of {total} episodes done"
        f"{f' ({failed} failed)' if failed else ''}; resume with: {resume}",
        file=sys.stderr,
    )


def run_study(args: argparse.Namespace) -> int:
    """Run the shards of ``--study`` not yet done; summarize what the folder holds.

    Returns 0 (1 when an episode failed) or 130 on Ctrl-C. A run of some shards leaves the
    manifest ``partial`` and prints the command for the rest.
    """
    from scenarios.study import load_study, parse_shards, stream_study, study_manifest
    from scenarios.sweep import default_workers
    from scenarios.sweep_store import EPISODES, EpisodeStore

    study = load_study(args.study)
    first, stop = parse_shards(args.shards, study)
    folder, manifest = _open_sweep_folder(args, lambda cmd: study_manifest(cmd, study, backend=args.backend))
    manifest["runs"][-1]["shards"] = f"{first}:{stop}"
    store = EpisodeStore(folder / EPISODES)
    workers = args.workers or default_workers()
    span, done = study.shard_range(first, stop), study.done_flags(store)
    print(
        f"study {study.name}: {study.n_tasks} episodes in {study.n_shards} shard(s) of "
        f"{study.shard_size}; shards {first}:{stop} ({len(span)} episodes, "
        f"{sum(done[i] for i in span)} already done) on {_where(args, workers)}; writing "
        f"{folder}",
        file=sys.stderr,
    )
    t0 = time.perf_counter()
    try:
        stream_study(
            study,
            store,
            _study_executor(args, study, workers),
            shards=(first, stop),
            progress=not args.no_progress,
            done=done,
        )
    except KeyboardInterrupt:
        return _interrupted(args, study, store, folder, manifest, time.perf_counter() - t0)
    return _finish_study(args, study, store, folder, manifest, time.perf_counter() - t0, (first, stop))


def _study_executor(args: argparse.Namespace, study: Any, workers: int) -> Any:
    """The executor of ``--backend`` for the study's episodes (shared data read here once)."""
    from scenarios.backends import make_executor, shared_data, stderr_line

    if args.backend == "ray":
        return make_executor(
            "ray",
            workers=workers,
            address=args.address,
            announce=stderr_line,
            shared=shared_data(study.scenarios, study.predictors),
        )
    return make_executor("local", workers=workers)


def _finish_study(
    args: argparse.Namespace,
    study: Any,
    store: Any,
    folder: Path,
    manifest: dict[str, Any],
    wall: float,
    shards: tuple[int, int],
) -> int:
    """Summarize the folder's episodes, write the files and the manifest; the exit code."""
    from scenarios.study import summarize_study
    from scenarios.sweep_store import finish_manifest, write_manifest

    result = summarize_study(study, store)
    c = result["counts"]
    missing = c["total"] - c["ok"] - c["errors"]
    manifest = finish_manifest(
        manifest, "partial" if missing else "complete", wall, counts=(c["ok"], c["errors"])
    )
    _write_study_outputs(folder, study, result, manifest)
    write_manifest(folder, manifest)
    if missing:
        rest = argparse.Namespace(**{**vars(args), "shards": None})
        print(
            f"study {study.name}: shards {shards[0]}:{shards[1]} done; {missing} of "
            f"{c['total']} episodes in other shards not run yet; run them with: "
            f"{sweep_command(rest, folder, resume=True)} (or --shards A:B --resume)",
            file=sys.stderr,
        )
    failed = _failed_rows(study, store)
    return _report_failures(
        failed, folder, sweep_command(args, folder, resume=True), total=c["ok"] + c["errors"]
    )


def _failed_rows(study: Any, store: Any) -> list[dict[str, Any]]:
    """The study's tasks whose last row failed, in task order (streamed from the store)."""
    failed: dict[int, dict[str, Any]] = {}
    for row in store.iter_rows():
        i = study.index_of(row["key"])
        if i is not None and row.get("status") == "error":
            failed[i] = {k: row.get(k) for k in ("scenario", "predictor", "seed", "status", "error")}
        elif i is not None:
            failed.pop(i, None)
    return [failed[i] for i in sorted(failed)]


def _write_study_outputs(folder: Path, study: Any, result: dict[str, Any], manifest: dict[str, Any]) -> None:
    """Print the tables; write ``summary.csv``, ``study.json`` and ``table.md``."""
    from scenarios.outputs import atomic_write_text
    from scenarios.sweep import format_table, json_safe, write_csv

    c, wall = result["counts"], manifest["wall_time_s"]
    versions = sorted({r.get("version", "unknown") for r in manifest["runs"]})
    backends = sorted({r.get("backend", "local") for r in manifest["runs"]})
    sections = []
    for entry in result["empty_time_to_goal"]:
        opts = entry["planner_options"]
        mine = [d for d in result["summary"] if d["planner_options"] == opts]
        per = [d for d in result["per_scenario"] if d["planner_options"] == opts]
        head = f"Planner options {json.dumps(opts)}:\n\n" if study.planner_grid else ""
        sections.append(f"{head}{format_table(mine)}\n\nPer scenario:\n\n{format_table(per)}")
    partial = "" if c["ok"] + c["errors"] == c["total"] else " (partial: other shards not run)"
    header = (
        f"Study {study.name}: {c['ok'] + c['errors']} of {c['total']} episodes{partial} "
        f"({len(study.scenarios)} scenarios x {len(study.predictors)} predictors x "
        f"{study.seed_count} seeds x {len(study.option_sets)} planner option set(s), "
        f"references included), {wall:.0f} s over {len(manifest['runs'])} run(s) on "
        f"{', '.join(backends)}, pedmpc {', '.join(versions)}"
        + (f"; {c['errors']} failed" if c["errors"] else "")
    )
    text = header + "\n\n" + "\n\n".join(sections) + "\n"
    print(text)
    meta = {
        "study": manifest.get("study"),
        "seeds": manifest["seeds"],
        "planner_options": manifest["planner_options"],
        "predictors": list(study.predictors),
        "scenarios": [sc.name for sc in study.scenarios],
        "counts": c,
        "wall_time_s": wall,
        "versions": versions,
        "backends": backends,
        "runs": len(manifest["runs"]),
    }
    paths = [
        write_csv(folder / "summary.csv", result["summary"] + result["per_scenario"]),
        atomic_write_text(
            folder / "study.json",
            json.dumps(
                json_safe(
                    {
                        "meta": meta,
                        **{k: result[k] for k in ("empty_time_to_goal", "summary", "per_scenario")},
                    }
                ),
                indent=1,
                allow_nan=False,
            )
            + "\n",
        ),
        atomic_write_text(folder / "table.md", text),
    ]
    print("\n".join(f"wrote {p}" for p in paths) + f"\n({wall:.0f} s)")


def _write_sweep_outputs(
    folder: Path, study: Any, store: Any, result: dict[str, Any], manifest: dict[str, Any], workers: int
) -> None:
    """Print the tables; write ``episodes.csv``, ``summary.csv``, ``sweep.json``, ``table.md``
    (the episodes streamed from ``store`` in task order, the references left out)."""
    from scenarios.outputs import atomic_write_text
    from scenarios.study import StoredRows
    from scenarios.sweep import format_table, write_results

    summary, per = _plain(result["summary"]), _plain(result["per_scenario"])
    empty = result["empty_time_to_goal"][0]["empty"]
    table, per_table = format_table(summary), format_table(per)
    print(table + "\n\nper scenario:\n" + per_table)
    seeds, options, wall = manifest["seeds"], manifest["planner_options"], manifest["wall_time_s"]
    versions = sorted({r.get("version", "unknown") for r in manifest["runs"]})
    meta = {
        "scenarios": [s["name"] for s in manifest["scenarios"]],
        "predictors": manifest["predictors"],
        "seeds": [seeds[0], seeds[-1]],
        "workers": workers,
        "wall_time_s": wall,
        "planner_options": options,
        "backends": sorted({r.get("backend", "local") for r in manifest["runs"]}),
        "versions": versions,
        "runs": len(manifest["runs"]),
        "errors": manifest["errors"],
    }
    rows = StoredRows(study, store)
    paths = write_results(folder, lambda: rows(study.episode_indices()), summary, per, empty, meta)
    notes = (
        (f"; planner options {options}" if options else "")
        + (f"; {manifest['errors']} failed" if manifest["errors"] else "")
        + (f"; {len(manifest['runs'])} runs (resumed)" if len(manifest["runs"]) > 1 else "")
    )
    n_episodes = sum(d["episodes"] + d["errors"] for d in summary)
    md = atomic_write_text(
        folder / "table.md",
        f"{n_episodes} episodes ({len(manifest['scenarios'])} scenarios x "
        f"{len(manifest['predictors'])} predictors x {len(seeds)} seeds), {wall:.0f} s, last run "
        f"on {workers} workers, pedmpc {', '.join(versions)}{notes}\n\n"
        f"{table}\n\nPer scenario:\n\n{per_table}\n",
    )
    print("\n".join(f"wrote {p}" for p in [*paths, md]) + f"\n({wall:.0f} s)")


def _plain(summary: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A study's summary dicts without their ``planner_options`` (a plain sweep's have none)."""
    return [{k: v for k, v in d.items() if k != "planner_options"} for d in summary]


def _report_failures(
    rows: list[dict[str, Any]], folder: Path, resume: str, *, total: int | None = None
) -> int:
    """Print the failed episodes (if any) on stderr; the exit code (1 when some failed).

    ``total`` is the number of episodes done (default ``len(rows)``).
    """
    from scenarios.sweep_store import EPISODES

    failed = [r for r in rows if r["status"] == "error"]
    if not failed:
        return 0
    done = total if total is not None else len(rows)
    print(
        f"{len(failed)} of {done} episodes failed (status 'error' in {folder / EPISODES}):", file=sys.stderr
    )
    for r in failed[:MAX_LISTED_FAILURES]:
        print(f"  {r['scenario']} {r['predictor']} seed {r['seed']}: {r['error']}", file=sys.stderr)
    if len(failed) > MAX_LISTED_FAILURES:
        print(f"  ... and {len(failed) - MAX_LISTED_FAILURES} more", file=sys.stderr)
    print(f"rerun the failed ones with: {resume}", file=sys.stderr)
    return 1
