"""``pedmpc maps``: list the built-in maps (and optionally draw one)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``maps`` sub-command."""
    p = sub.add_parser("maps", help="list built-in maps")
    p.add_argument("--draw", metavar="NAME", help="draw this map to --out")
    p.add_argument("--out", default="map.png")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``pedmpc maps``."""
    from prediction import builtin_map_names, get_map

    for name in builtin_map_names():
        g = get_map(name)
        print(f"{name:24s} {len(g.nodes):3d} nodes {len(g.edges):3d} edges")
    if args.draw:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from prediction.plotting import plot_map

        fig, ax = plt.subplots(figsize=(7, 7))
        plot_map(get_map(args.draw), ax)
        fig.savefig(args.out, dpi=120)
        plt.close(fig)
        print(f"wrote {args.out}")
    return 0
