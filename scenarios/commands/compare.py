"""``pedmpc compare``: the paper's qualitative comparison of the RL baseline and the LQR model.

Draws the paper's Fig. 4 (goal ``g = [10, 3.5]``, start ``x0 = [-3.5, -10, 1, pi/2]``: RL samples,
means and 99 % ellipses beside the LQR prediction pruned to the branches reaching ``g``) and
Fig. 5 (a goal reached by two symmetric shortest paths: the RL's single sample covariance spans
both, the LQR branches) into ``<out>/fig4_rl_vs_lqr.png`` and ``<out>/fig5_symmetric_goal.png``
(``<out>`` defaults to ``out/compare/``; the repository's own copies in ``docs/`` are made with
``--out docs --overwrite``).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from scenarios.commands._args import float_in, int_in


def register(subparsers: Any) -> None:
    """Add the ``compare`` sub-command."""
    p = subparsers.add_parser(
        "compare",
        help="draw the paper's Fig. 4 and Fig. 5 (RL baseline vs LQR)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=None, help="output folder (default out/compare/)")
    p.add_argument("--overwrite", action="store_true", help="replace figures already in --out")
    p.add_argument(
        "--alpha",
        type=float_in(0.0, 1e6, open_lo=True),
        default=100.0,
        help="RL inverse temperature (paper: 20, 50, 100, 1000; default 100)",
    )
    p.add_argument("--samples", type=int_in(1, 100_000), default=100, help="RL samples (default 100)")
    p.add_argument("--seed", type=int_in(0), default=0, help="RL sampling seed (default 0)")
    p.add_argument(
        "--horizon",
        type=int_in(1, 1000),
        default=200,
        help="Fig. 4 horizon in steps of 0.1 s, 1..1000 (default 200)",
    )
    p.add_argument(
        "--horizon-fig5",
        type=int_in(1, 1000),
        default=100,
        help="Fig. 5 horizon in steps of 0.1 s, 1..1000 (default 100)",
    )
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="do not read or write cached value functions (~/.cache/pedmpc/rl)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Draw both figures; prints the files written."""
    from prediction.baselines.figures import fig4_rl_vs_lqr, fig5_symmetric_goal
    from prediction.baselines.rl import RLParams
    from scenarios.outputs import atomic_path, prepare_output_dir

    params = RLParams(alpha=args.alpha, n_samples=args.samples)
    cache: dict[str, Any] = {"cache_dir": None} if args.no_cache else {}  # None: no cache
    names = ("fig4_rl_vs_lqr.png", "fig5_symmetric_goal.png")
    out = prepare_output_dir(args.out, "compare", names, overwrite=args.overwrite)
    with atomic_path(out / names[0]) as tmp:
        fig4_rl_vs_lqr(tmp, params=params, horizon=args.horizon, seed=args.seed, **cache)
    with atomic_path(out / names[1]) as tmp:
        fig5_symmetric_goal(tmp, params=params, horizon=args.horizon_fig5, seed=args.seed, **cache)
    print(f"wrote {out / names[0]}\nwrote {out / names[1]}")
    return 0
