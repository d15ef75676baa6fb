"""``pedmpc predict``: predict one pedestrian on a map, draw it (like the paper's Fig. 3).

Writes ``out/predict/pred.png`` by default (a fresh ``out/predict-N/`` when that one is taken);
an explicit ``--out``/``--json`` that exists is replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from prediction.contract import Prediction, Predictor
from prediction.graph import WalkGraph
from prediction.registry import PREDICTORS
from scenarios.commands._args import finite_float, float_in, int_in

MAX_HORIZON_STEPS = 1000
"""Longest prediction the command draws: 100 s at 0.1 s (5x the paper's 200 steps)."""
MAX_PEDESTRIAN_SPEED = 6.0
"""Fastest pedestrian state accepted [m/s] (a sprint; walking is about 1.3 m/s)."""
PICTURE_SUFFIXES = (".png", ".pdf", ".svg")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``predict`` sub-command."""
    p = sub.add_parser("predict", help="predict a pedestrian on a map and draw the branches")
    p.add_argument("--map", default="paper_intersection", help="built-in map name or map file")
    p.add_argument(
        "--state",
        nargs=4,
        type=finite_float,
        metavar=("X", "Y", "V", "THETA"),
        default=[-3.5, -10.0, 1.0, math.pi / 2],
        help="pedestrian state [m, m, m/s, rad], 0 <= V <= "
        f"{MAX_PEDESTRIAN_SPEED:g} m/s (default: the paper's x0)",
    )
    p.add_argument(
        "--horizon",
        type=int_in(1, MAX_HORIZON_STEPS),
        default=200,
        help=f"steps of 0.1 s, 1..{MAX_HORIZON_STEPS} (default 200)",
    )
    p.add_argument(
        "--model",
        choices=["reference", "relinearised"],
        default="reference",
        help="LQR variant of --predictor lqr (relinearised: lqr-relinearised)",
    )
    p.add_argument(
        "--predictor",
        choices=PREDICTORS.names(),
        default="lqr",
        help="; ".join(f"{s.name}: {s.description}" for s in PREDICTORS.specs) + " (default lqr)",
    )
    p.add_argument("--imm-set", default="dut", help="parameter set of --predictor imm")
    p.add_argument(
        "--history",
        type=Path,
        default=None,
        help="CSV of past positions x,y [m] at 0.1 s ending at --state, for a "
        "predictor that uses the observed past (see --predictor; without it "
        "the priors)",
    )
    p.add_argument(
        "--confidence",
        type=float_in(0.0, 1.0, open_lo=True, open_hi=True),
        default=0.99,
        help="ellipse confidence level in (0, 1) (default 0.99)",
    )
    p.add_argument(
        "--every", type=int_in(1), default=10, help="draw an ellipse every N >= 1 steps (default 10)"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="picture file .png/.pdf/.svg (default out/predict/pred.png)"
    )
    p.add_argument("--json", type=Path, default=None, help="also write the prediction as JSON")
    p.add_argument("--overwrite", action="store_true", help="replace existing --out/--json files")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``pedmpc predict``."""
    import matplotlib.pyplot as plt

    from prediction import ParameterError, get_map
    from prediction.io import save_prediction_json
    from prediction.plotting import plot_map, plot_prediction
    from scenarios.outputs import atomic_path, prepare_output_file

    v = args.state[2]
    if not 0.0 <= v <= MAX_PEDESTRIAN_SPEED:
        raise ParameterError(f"--state V must be in [0, {MAX_PEDESTRIAN_SPEED:g}] m/s, got {v:g}")
    out = prepare_output_file(
        args.out, "predict", "pred.png", overwrite=args.overwrite, suffixes=PICTURE_SUFFIXES
    )
    if args.json is not None:
        prepare_output_file(
            args.json, "predict", "pred.json", overwrite=args.overwrite, option="--json", suffixes=(".json",)
        )
    graph = get_map(args.map)
    predictor, pred, switch = _predict(args, graph)
    fig, ax = plt.subplots(figsize=(7, 7))
    plot_map(graph, ax, show_switch_distance=switch)
    plot_prediction(pred, ax, confidence=args.confidence, every=args.every)
    ax.set_title(
        f"{graph.name}: {pred.n_branches} branches, {pred.horizon * pred.ts:.0f} s, "
        f"{args.confidence:.0%} ellipses"
    )
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=130, format=out.suffix[1:].lower())
    plt.close(fig)
    print(f"wrote {out} ({pred.n_branches} branches)")
    if args.json:
        with atomic_path(args.json) as tmp:
            save_prediction_json(pred, tmp, confidence=args.confidence, predictor=predictor.name)
        print(f"wrote {args.json}")
    return 0


def _predict(args: argparse.Namespace, graph: WalkGraph) -> tuple[Predictor, Prediction, float | None]:
    """The registry predictor the options name, its prediction and its switch distance [m]
    (None: it has none)."""
    from prediction import InputError, PredictorOptions, make_predictor
    from prediction.fallback import accepts_keyword

    name = "lqr-relinearised" if args.predictor == "lqr" and args.model == "relinearised" else args.predictor
    # a state off the map is reported (exit 2), not snapped nor handed to another model
    predictor = make_predictor(name, graph, options=PredictorOptions(off_map="error", imm_set=args.imm_set))
    kw = {}
    if args.history is not None:
        if not accepts_keyword(predictor, "predict", "history"):
            raise InputError(
                f"--history is used by the predictors that take the observed past, not by --predictor {name}"
            )
        kw["history"] = _read_history(args.history)
    pred = predictor.predict(args.state, horizon=args.horizon, **kw)
    params = getattr(predictor, "params", None)
    switch = getattr(getattr(params, "graph", params), "switch_distance", None)
    return predictor, pred, switch


def _read_history(path: Path) -> np.ndarray:
    """Positions ``(n, 2)`` from a CSV of ``x,y`` rows (an optional header row is skipped)."""
    from prediction import DataError

    if not path.is_file():
        raise DataError(f"history file '{path}' does not exist")
    rows = []
    for i, line in enumerate(path.read_text().splitlines(), start=1):
        parts = [p.strip() for p in line.split(",")]
        if not line.strip() or (i == 1 and not _numeric(parts[0])):
            continue
        if len(parts) < 2 or not (_numeric(parts[0]) and _numeric(parts[1])):
            raise DataError(f"history file '{path}', row {i}: expected 'x,y' numbers, got {line!r}")
        rows.append((float(parts[0]), float(parts[1])))
    if not rows:
        raise DataError(f"history file '{path}' has no x,y rows")
    return np.array(rows)


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
