"""``pedmpc predict``: predict one pedestrian on a map, draw it (like the paper's Fig. 3)."""

from __future__ import annotations

import argparse
import math


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``predict`` sub-command."""
    p = sub.add_parser("predict", help="predict a pedestrian on a map and draw the branches")
    p.add_argument("--map", default="paper_intersection", help="built-in map name or map file")
    p.add_argument("--state", nargs=4, type=float, metavar=("X", "Y", "V", "THETA"),
                   default=[-3.5, -10.0, 1.0, math.pi / 2],
                   help="pedestrian state [m, m, m/s, rad] (default: the paper's x0)")
    p.add_argument("--horizon", type=int, default=200, help="steps of 0.1 s (default 200)")
    p.add_argument("--model", choices=["reference", "relinearised"], default="reference")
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

    from prediction import LQRPredictor, get_map
    from prediction.io import save_prediction_json
    from prediction.plotting import plot_map, plot_prediction

    graph = get_map(args.map)
    predictor = LQRPredictor(graph, model=args.model)
    pred = predictor.predict(args.state, horizon=args.horizon)
    fig, ax = plt.subplots(figsize=(7, 7))
    plot_map(graph, ax, show_switch_distance=predictor.params.switch_distance)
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
