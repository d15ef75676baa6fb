"""``pedmpc evaluate``: score predictors on real pedestrian data.

Examples::

    pedmpc evaluate --dataset dut --predictors lqr,lqr-relinearised,cv --horizons 1,2,...,10
    pedmpc evaluate --dataset dut --params identified --figures docs/figures
    pedmpc evaluate --csv my_tracks.csv --map my_map.json --predictors lqr,cv
    pedmpc evaluate --benchmark          # constant velocity on ETH/UCY (published 0.39 / 0.83 m)
    pedmpc evaluate --dataset dut --backend ray --address auto   # predictions on a Ray cluster

The predictions run in this process (default), on ``--workers`` local processes, or on a Ray
cluster (``--backend ray``: ``--address``, or a local Ray with ``--workers`` CPUs;
docs/cluster.md), one task per predictor and chunk of start points: the numbers are the same
wherever they run.

Results go to ``out/evaluate/`` by default (a fresh ``out/evaluate-N/`` when that one already
holds results); an explicit ``--out`` holding results is replaced only with ``--overwrite``.
Every output folder is checked before the evaluation starts.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from prediction.registry import PREDICTORS
from scenarios.commands._args import float_in, int_in

if TYPE_CHECKING:
    from prediction.contract import Predictor
    from prediction.evaluation.datasets import Track
    from prediction.evaluation.runner import EvaluationConfig, EvaluationResult
    from prediction.graph import WalkGraph
    from prediction.parallel import TaskExecutor

DEFAULT_MAPS = {"dut": "dut_intersection"}
RESULT_FILES = ("results.csv", "results.json")


def parse_horizons(text: str) -> tuple[float, ...]:
    """``"1,2,3"`` or ``"1,2,...,10"`` (an arithmetic sequence) -> horizons [s]."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    out: list[float] = []
    for i, p in enumerate(parts):
        if p in ("...", "\u2026"):
            if i < 2 or i + 1 >= len(parts):
                raise ValueError(f"'...' in --horizons needs two values before and one after: {text!r}")
            a, b, end = out[-2], out[-1], float(parts[i + 1])
            step = b - a
            if step <= 0:
                raise ValueError(f"--horizons must increase: {text!r}")
            x = b + step
            while x < end - 1e-9:
                out.append(round(x, 6))
                x += step
            continue
        try:
            out.append(float(p))
        except ValueError:
            raise ValueError(f"--horizons must be numbers in seconds, got {p!r}") from None
    return tuple(out)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``evaluate`` parser."""
    p = subparsers.add_parser(
        "evaluate",
        help="score predictors on real pedestrian data",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _data_arguments(p)
    _scoring_arguments(p)
    _output_arguments(p)
    _backend_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def _data_arguments(p: argparse.ArgumentParser) -> None:
    """The tracks and the map: ``--dataset``/``--csv``, ``--data-root``, ``--map``."""
    src = p.add_mutually_exclusive_group()
    src.add_argument(
        "--dataset",
        choices=("dut", "citr", "eth_ucy", "vru"),
        default=None,
        help="a dataset of ../shared/data (or $PEDMPC_DATA); default dut",
    )
    src.add_argument(
        "--csv",
        type=Path,
        default=None,
        help="generic CSV with a header track_id,t,x,y (s, m); optional clip column",
    )
    p.add_argument("--data-root", type=Path, default=None, help="folder holding the datasets")
    p.add_argument(
        "--map",
        default=None,
        help="built-in map name or .json/.toml map file (default: dut_intersection "
        "for --dataset dut; none otherwise)",
    )


def _scoring_arguments(p: argparse.ArgumentParser) -> None:
    """What is scored and how: predictors, horizons, parameters, start points, clips."""
    p.add_argument(
        "--predictors",
        default=None,
        help=f"comma list of {', '.join(PREDICTORS.names())} (default: all of them; "
        "without a map those that need none: "
        f"{', '.join(s.name for s in PREDICTORS.specs if not s.needs_map)})",
    )
    p.add_argument(
        "--imm-set", default="dut", help="shipped parameter set of the imm predictor (default dut)"
    )
    p.add_argument("--horizons", default="1,2,...,10", help="horizons in seconds")
    p.add_argument(
        "--params",
        choices=("paper", "identified"),
        default="paper",
        help="LQR/CV parameters: the paper's or those identified on DUT",
    )
    p.add_argument(
        "--stride",
        type=float_in(0.0, 3600.0, open_lo=True),
        default=0.5,
        help="start-point spacing [s], > 0 (default 0.5)",
    )
    p.add_argument(
        "--off-map",
        choices=("nearest", "skip"),
        default="nearest",
        help="start points off the map: snap to the nearest strip or drop them",
    )
    p.add_argument(
        "--max-off-map",
        type=float_in(0.0, 1e6, open_lo=True),
        default=10.0,
        help="start points farther than this from every strip [m] are never scored "
        "(counted and reported; default 10)",
    )
    p.add_argument(
        "--max-starts-slow",
        type=int_in(1),
        default=400,
        help="start points for lqr-relinearised (slow; evenly spaced subset)",
    )
    p.add_argument(
        "--max-starts-rl",
        type=int_in(1),
        default=2000,
        help="start points for rl (sampling-based, ~60 ms each)",
    )
    p.add_argument("--clips", default=None, help="comma list of clips (DUT), default all")


def _output_arguments(p: argparse.ArgumentParser) -> None:
    """Where results and figures go, and the benchmark-only modes."""
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for results.csv and results.json (default out/evaluate/)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace results (and figures) already in --out / --figures"
    )
    p.add_argument(
        "--figures",
        type=Path,
        default=None,
        help="folder for the figures (analogues of the paper's Figs. 8-12)",
    )
    p.add_argument(
        "--benchmark", action="store_true", help="only run the ETH/UCY constant-velocity benchmark check"
    )
    p.add_argument(
        "--benchmark-imm",
        action="store_true",
        help="only run the ETH/UCY benchmark of the imm predictor on walk graphs "
        "learned from a disjoint time span of each test scene (about 1 min)",
    )


def _backend_arguments(p: argparse.ArgumentParser) -> None:
    """Where the predictions run: ``--backend``, ``--address``, ``--workers``."""
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="where the predictions run: local (this machine: this process, or "
        "--workers processes; default) or ray (a Ray cluster: pip install "
        "'pedmpc[cluster]'; docs/cluster.md); the same numbers on both",
    )
    p.add_argument(
        "--address",
        default=None,
        help="with --backend ray: the cluster (auto, HOST:6379 or ray://HOST:10001); "
        "default a local Ray with --workers CPUs, shut down after the run",
    )
    p.add_argument(
        "--workers",
        type=int_in(1),
        default=None,
        help="local: worker processes (default 1: this process); ray without "
        "--address: the local Ray's CPUs (default: CPUs, <= 4)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the evaluation; prints markdown tables, writes CSV/JSON (and figures)."""
    from prediction.evaluation import runner
    from scenarios.backends import check_backend
    from scenarios.outputs import atomic_path, prepare_output_dir

    if args.benchmark or args.benchmark_imm:
        return _run_benchmark(args)
    check_backend(args.backend, args.address)  # before any work: Ray installed?
    config = runner.EvaluationConfig(
        horizons_s=parse_horizons(args.horizons),
        stride_s=args.stride,
        off_map=args.off_map,
        max_off_map_m=args.max_off_map,
        max_start_points={"lqr-relinearised": args.max_starts_slow, "rl": args.max_starts_rl},
    )
    out = prepare_output_dir(args.out, "evaluate", RESULT_FILES, overwrite=args.overwrite)
    if args.figures is not None:
        prepare_output_dir(args.figures, "evaluate", [], option="--figures")
    dataset = args.dataset or ("csv" if args.csv else "dut")
    tracks, load_report = _load_tracks(args, dataset, config.ts)
    map_name = args.map or DEFAULT_MAPS.get(dataset)
    graph = None
    if map_name is not None:
        from prediction.maps import get_map

        graph = get_map(map_name)
    predictors = _predictors(args, graph)
    result = runner.evaluate(
        tracks,
        predictors,
        graph=graph,
        config=config,
        progress=not args.no_progress,
        executor=_executor(args),
    )
    result.meta.update({"dataset": dataset, "map": map_name, "params": args.params})
    if load_report is not None:
        result.meta["load_report"] = load_report.as_dict()
    if result.start_report is not None:
        print(result.start_report.summary())
    _print_tables(result, config, dataset, list(predictors), args.off_map)
    with atomic_path(out / "results.csv") as tmp:
        result.write_csv(tmp)
    with atomic_path(out / "results.json") as tmp:
        result.write_json(tmp)
    if result.meta.get("fallback_to_cv"):
        print(
            f"start points predicted by the constant-velocity fallback (off the map or grid): "
            f"{result.meta['fallback_to_cv']}"
        )
    print(f"wrote {out / 'results.csv'} and {out / 'results.json'}")
    if args.figures is not None:
        from prediction.evaluation.report import draw_figures

        paths = draw_figures(
            result,
            tracks,
            predictors,
            graph,
            args.figures,
            prefix=f"{dataset}_{args.params}",
            y_down=dataset in ("dut", "citr"),
        )
        print("figures: " + ", ".join(str(p) for p in paths))
    return 0


def _run_benchmark(args: argparse.Namespace) -> int:
    """``--benchmark`` or ``--benchmark-imm``: the ETH/UCY checks."""
    if args.benchmark:
        from prediction.evaluation.runner import constant_velocity_benchmark

        res = constant_velocity_benchmark(args.data_root)
        print("| scene | ADE [m] | FDE [m] |\n|---|---|---|")
        for k, (a, f) in res.items():
            print(f"| {k} | {a:.3f} | {f:.3f} |")
        print("\npublished (Schoeller et al., after the data-loading fix): mean 0.39 / 0.83 m")
        return 0
    from prediction.evaluation.eth_ucy_protocol import format_markdown, imm_benchmark

    print(format_markdown(imm_benchmark(args.data_root, imm_set=args.imm_set, progress=not args.no_progress)))
    return 0


def _executor(args: argparse.Namespace) -> TaskExecutor:
    """Where the predictions run (``--backend``, ``--address``, ``--workers``), announced on
    stderr."""
    from scenarios.backends import map_executor, stderr_line

    if args.backend == "ray":
        workers = args.workers or _default_workers()
        where = args.address or f"a local Ray with {workers} CPUs"
        stderr_line(
            f"evaluate: predictions on Ray ({where}), one task per predictor and chunk of start points"
        )
        return map_executor("ray", workers=workers, address=args.address, announce=stderr_line)
    workers = args.workers or 1
    if workers > 1:
        stderr_line(f"evaluate: predictions on {workers} worker processes")
    return map_executor("local", workers=workers)


def _default_workers() -> int:
    """The local Ray's CPUs without ``--workers``: this machine's CPUs, at most 4."""
    import os

    return max(1, min(4, os.cpu_count() or 1))


def _load_tracks(args: argparse.Namespace, dataset: str, ts: float) -> tuple[list[Track], Any]:
    """The tracks to score and, for ``--csv``, the load report (printed)."""
    from prediction.evaluation.datasets import load_dataset, load_generic_csv_with_report

    if args.csv is not None:
        tracks, report = load_generic_csv_with_report(args.csv, ts=ts)
        print(report.summary())
        return tracks, report
    kw: dict[str, Any] = {}
    if dataset == "dut" and args.clips:
        kw["clips"] = [c.strip() for c in args.clips.split(",")]
    return load_dataset(dataset, args.data_root, **kw), None


def _predictors(args: argparse.Namespace, graph: WalkGraph | None) -> dict[str, Predictor]:
    """The predictors ``--predictors`` and ``--params`` name (all available by default)."""
    from prediction.evaluation import runner

    if args.predictors is None:
        names = [s.name for s in PREDICTORS.specs if graph is not None or not s.needs_map]
    else:
        names = [n.strip() for n in args.predictors.split(",") if n.strip()]
    options: dict[str, Any] = {"imm_set": args.imm_set}
    if args.params == "identified":
        from prediction.evaluation.identification import identified_set

        ident = identified_set("dut")
        options.update(
            params=ident.params,
            cv_accel_noise=ident.cv_accel_noise,
            lqr_initial_cov=ident.lqr_initial_cov,
            cv_initial_cov=ident.cv_initial_cov,
        )
    # the protocol's off-map policy (nearest strip, counted), not the registry's default
    return runner.build_predictors(names, graph, off_map=runner.PROTOCOL_OFF_MAP, **options)


def _print_tables(
    result: EvaluationResult, config: EvaluationConfig, dataset: str, names: list[str], off_map: str
) -> None:
    """The bookkeeping line and the markdown tables of every subset and mode."""
    print(
        f"{dataset}: {result.n_tracks} tracks, {result.n_start_points} start points, "
        f"{result.n_off_map} off the map ({off_map}); prediction time per start point: "
        + ", ".join(f"{n} {result.runtime_s[n + '_ms']:.2f} ms" for n in names)
        + "; capped start points: "
        + str({k: v for k, v in config.max_start_points.items() if k in names})
        + "\n"
    )
    subsets = sorted({r["subset"] for r in result.rows}, key=lambda s: (s != "all", s))
    for subset in subsets:
        modes = config.modes if "[" not in subset else ("pruned",)
        for mode in modes:
            print(result.to_markdown(mode=mode, subset=subset) + "\n")
