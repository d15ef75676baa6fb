"""``pedmpc predict``: predict one pedestrian on a map, draw it (like the paper's Fig. 3)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``predict`` sub-command."""
    p = sub.add_parser("predict", help="predict a pedestrian on a map and draw the branches")
    p.add_argument("--map", default="paper_intersection", help="built-in map name or map file")
    p.add_argument("--state", nargs=4, type=float, metavar=("X", "Y", "V", "THETA"),
                   default=[-3.5, -10.0, 1.0, math.pi / 2],
                   help="pedestrian state [m, m, m/s, rad] (default: the paper's x0)")
    p.add_argument("--horizon", type=int, default=200, help="steps of 0.1 s (default 200)")
    p.add_argument("--model", choices=["reference", "relinearised"], default="reference",
                   help="LQR variant of --predictor lqr")
    p.add_argument("--predictor", choices=["lqr", "imm"], default="lqr",
                   help="lqr: the paper's model (default); imm: the multi-mode predictor with "
                        "online mode weights (shipped set --imm-set)")
    p.add_argument("--imm-set", default="dut", help="parameter set of --predictor imm")
    p.add_argument("--history", type=Path, default=None,
                   help="CSV of past positions x,y [m] at 0.1 s ending at --state (imm only; "
                        "without it the mode weights are the priors)")
    p.add_argument("--confidence", type=float, default=0.99)
    p.add_argument("--every", type=int, default=10, help="draw an ellipse every N steps")
    p.add_argument("--out", default="pred.png", help="picture file (png/pdf/svg)")
    p.add_argument("--json", default=None, help="also write the prediction as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``pedmpc predict``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from prediction import InputError, LQRPredictor, get_map
    from prediction.io import save_prediction_json
    from prediction.plotting import plot_map, plot_prediction

    graph = get_map(args.map)
    if args.predictor == "imm":
        from prediction.imm import IMMPredictor, imm_params, imm_turn_priors

        predictor = IMMPredictor(graph, imm_params(args.imm_set),
                                 turn_priors=imm_turn_priors(args.imm_set, graph))
        pred = predictor.predict(args.state, horizon=args.horizon,
                                 history=None if args.history is None else
                                 _read_history(args.history))
        switch = predictor.params.graph.switch_distance
    else:
        if args.history is not None:
            raise InputError("--history is used by --predictor imm only")
        predictor = LQRPredictor(graph, model=args.model)
        pred = predictor.predict(args.state, horizon=args.horizon)
        switch = predictor.params.switch_distance
    fig, ax = plt.subplots(figsize=(7, 7))
    plot_map(graph, ax, show_switch_distance=switch)
    plot_prediction(pred, ax, confidence=args.confidence, every=args.every)
    ax.set_title(f"{graph.name}: {pred.n_branches} branches, {pred.horizon * pred.ts:.0f} s, "
                 f"{args.confidence:.0%} ellipses")
    fig.tight_layout()
    fig.savefig(args.out, dpi=130)
    plt.close(fig)
    print(f"wrote {args.out} ({pred.n_branches} branches)")
    if args.json:
        save_prediction_json(pred, args.json, confidence=args.confidence, predictor=predictor.name)
        print(f"wrote {args.json}")
    return 0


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
