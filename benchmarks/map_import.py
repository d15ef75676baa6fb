"""Import time and quality of the lanelet2 map import on the Lanelet2 example map, both paths.

Usage::

    python benchmarks/map_import.py [--repeats 3] [--map PATH] [--no-figure]

Imports ``maps/lanelet2_example/mapping_example.osm`` of the shared data folder (``$PEDMPC_DATA``
or ``../shared/data``) with the explicit pedestrian elements and with the curbstones only,
``--repeats`` times each (wall time of the whole import: XML check, lanelet2 load, polylines,
graph build). Then, with every connected part kept, it compares each crosswalk lanelet's
strips with lanelet2's geometry (centre-line length; mean width = polygon area / centre-line
length) and measures how far the explicit crosswalk/walkway centre points (every 1 m) lie from
the curbstone path's centre lines. Prints markdown tables, writes
``benchmarks/results/map_import.json`` and the figure ``docs/figures/lanelet2_example_import.png``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Literal

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, markdown_table, write_json  # noqa: E402

from prediction.map_import import BuildOptions, Lanelet2Options, MapImportWarning  # noqa: E402
from prediction.map_import._optional import require_lanelet2  # noqa: E402
from prediction.map_import.builder import ImportResult  # noqa: E402
from prediction.map_import.geometry import points_segments_distance, polygon_area, resample  # noqa: E402
from prediction.map_import.lanelet2_map import import_lanelet2_result, load_lanelet2_map  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
FIGURE = REPO / "docs" / "figures" / "lanelet2_example_import.png"
EXAMPLE = Path("maps") / "lanelet2_example" / "mapping_example.osm"
ZOOM = (-95.0, 5.0, 612.0, 742.0)  # [m] the roundabout in the example map's frame


def default_map() -> Path:
    """The example map in ``$PEDMPC_DATA`` or ``../shared/data``."""
    env = os.environ.get("PEDMPC_DATA")
    root = Path(env) if env else REPO.parent / "shared" / "data"
    return root / EXAMPLE


def run(path: Path, use_explicit: bool, keep: Literal["largest", "all"]) -> ImportResult:
    """One import, warnings silenced."""
    opts = Lanelet2Options(use_explicit=use_explicit, build=BuildOptions(keep=keep))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MapImportWarning)
        return import_lanelet2_result(path, options=opts)


def summary(res: ImportResult) -> dict[str, Any]:
    """Sizes of an imported graph."""
    g = res.graph
    strips = {frozenset((e.start, e.end)): e for e in g.edges.values()}
    length = sum(g.geometry(e.id).length for e in strips.values())
    return {
        "mode": res.mode,
        "nodes": len(g.nodes),
        "edges": len(g.edges),
        "strips": len(strips),
        "crosswalk_strips": sum(e.kind == "crosswalk" for e in strips.values()),
        "strip_length_m": round(length, 1),
        "joins": res.build.n_joins,
        "parts": len(g.connected_parts()),
        "dropped_parts": len(res.build.dropped),
        "dropped_length_m": round(sum(p.length for p in res.build.dropped), 1),
        "counts": res.counts,
    }


def timed(path: Path, repeats: int) -> dict[str, Any]:
    """Wall times [s] of ``repeats`` default imports per path, and the graph sizes."""
    require_lanelet2()
    out = {}
    for label, explicit in (("explicit", True), ("curbstone", False)):
        times, results = [], []
        for _ in range(repeats):
            t = time.perf_counter()
            results.append(run(path, explicit, "largest"))
            times.append(time.perf_counter() - t)
        out[label] = {
            "times_s": times,
            "median_s": statistics.median(times),
            "min_s": min(times),
            **summary(results[-1]),
        }
    return out


def _strips(res: ImportResult, source: str) -> list[str]:
    g = res.graph
    ids = [e for e, s in res.build.sources.items() if source in s]
    return [
        e
        for e in ids
        if g.edge(e).start < g.edge(e).end or f"{g.edge(e).end}->{g.edge(e).start}" not in g.edges
    ]


def crosswalk_errors(lmap: Any, res: ImportResult) -> list[dict[str, Any]]:
    """Per crosswalk lanelet: strip length and width vs lanelet2's geometry."""
    l2 = require_lanelet2()
    rows = []
    for ll in sorted(lmap.laneletLayer, key=lambda x: x.id):
        if ll.attributes["subtype"] != "crosswalk":
            continue
        ids = _strips(res, f"lanelet {ll.id}")
        length = sum(res.graph.geometry(e).length for e in ids)
        width = float(np.mean([res.graph.edge(e).width for e in ids]))
        ref_len = l2.geometry.length2d(ll)
        ref_w = polygon_area(np.array([[p.x, p.y] for p in ll.polygon2d()])) / ref_len
        rows.append(
            {
                "lanelet": ll.id,
                "strips": len(ids),
                "length_m": length,
                "ref_length_m": ref_len,
                "length_err": length / ref_len - 1,
                "width_m": width,
                "ref_width_m": ref_w,
                "width_err": width / ref_w - 1,
            }
        )
    return rows


def agreement(lmap: Any, curb: ImportResult) -> dict[str, Any]:
    """Distances [m] of the explicit crosswalk/walkway centre points (every 1 m) to the nearest
    curbstone-path centre line, and the share of them on a curbstone-path strip."""
    g = curb.graph
    a = np.array([g.geometry(e).p0 for e in g.edge_ids])
    b = np.array([g.geometry(e).p1 for e in g.edge_ids])
    out = {}
    for subtype in ("crosswalk", "walkway"):
        pts = np.vstack(
            [
                resample(np.array([[p.x, p.y] for p in ll.centerline]), 1.0)
                for ll in lmap.laneletLayer
                if ll.attributes["subtype"] == subtype
            ]
        )
        d = points_segments_distance(pts, a, b)[0].min(axis=1)
        on = np.array([g.distance_to_map(p) == 0.0 for p in pts])
        out[subtype] = {
            "points": len(pts),
            "median_m": float(np.median(d)),
            "p90_m": float(np.percentile(d, 90)),
            "max_m": float(d.max()),
            "share_within_1m": float(np.mean(d <= 1.0)),
            "share_on_strip": float(on.mean()),
        }
    return out


def _context(ax: Any, lmap: Any) -> None:
    """Road lanelets (light blue) and curbstones (thin black) of the lanelet2 map."""
    for ll in lmap.laneletLayer:
        if ll.attributes["subtype"] in ("crosswalk", "walkway"):
            continue
        left = np.array([[p.x, p.y] for p in ll.leftBound])
        right = np.array([[p.x, p.y] for p in ll.rightBound])
        poly = np.vstack([left, right[::-1]])
        ax.fill(poly[:, 0], poly[:, 1], color="#dfe8f7", lw=0, zorder=-3)
    for ls in lmap.lineStringLayer:
        if "type" in ls.attributes and ls.attributes["type"] == "curbstone":
            xy = np.array([[p.x, p.y] for p in ls])
            ax.plot(xy[:, 0], xy[:, 1], color="k", lw=0.4, zorder=-2)


def _outline(ax: Any, graph: Any) -> None:
    """The explicit path's strips as coloured outlines over the filled curbstone path."""
    from matplotlib.patches import Polygon

    from prediction.plotting import strips

    for e, poly in strips(graph):
        colour = "#c0392b" if e.kind == "crosswalk" else "#1a7f37"
        ax.add_patch(Polygon(poly, closed=True, fill=False, ec=colour, lw=0.9, zorder=3))
        g = graph.geometry(e.id)
        ax.plot([g.p0[0], g.p1[0]], [g.p0[1], g.p1[1]], color=colour, lw=0.6, ls="--", zorder=3)


def figure(lmap: Any, explicit: ImportResult, curb: ImportResult, path: Path) -> Path:
    """Both default imports over each other: the whole curbstone graph and a zoom."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from prediction.plotting import plot_map

    fig, axes = plt.subplots(1, 2, figsize=(15, 7.2), gridspec_kw={"width_ratios": [1.35, 1]})
    for ax, zoom in zip(axes, (False, True), strict=True):
        _context(ax, lmap)
        plot_map(curb.graph, ax, show_nodes=zoom)
        _outline(ax, explicit.graph)
        if zoom:
            ax.set_xlim(ZOOM[0], ZOOM[1])
            ax.set_ylim(ZOOM[2], ZOOM[3])
        else:
            xy = np.array([n.xy for n in curb.graph.nodes.values()])
            ax.set_xlim(xy[:, 0].min() - 20, xy[:, 0].max() + 20)
            ax.set_ylim(xy[:, 1].min() - 20, xy[:, 1].max() + 20)
            x0, x1, y0, y1 = ZOOM
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="tab:blue", lw=0.8)
    axes[0].set_title(
        f"curbstone path (filled, {len(curb.graph.nodes)} nodes) and explicit path "
        f"(outlined, {len(explicit.graph.nodes)} nodes)",
        fontsize=10,
    )
    axes[1].set_title("zoom: the roundabout (blue box)", fontsize=10)
    handles = [
        Patch(fc="#c9c9c9", label="curbstone path: sidewalk"),
        Patch(fc="#f2e6a0", label="curbstone path: crossing (markings)"),
        Patch(fill=False, ec="#1a7f37", label="explicit path: walkway lanelet / area"),
        Patch(fill=False, ec="#c0392b", label="explicit path: crosswalk"),
        Line2D([], [], color="k", lw=0.4, label="curbstone"),
        Patch(fc="#dfe8f7", label="road lanelet"),
    ]
    axes[1].legend(handles=handles, loc="lower right", fontsize=8, framealpha=0.9)
    fig.suptitle(
        "Lanelet2 example map (Karlsruhe) imported as walk graphs, largest connected parts; "
        "UTM frame shifted to the first node [m]",
        fontsize=11,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _time_rows(times: dict[str, Any]) -> list[list[Any]]:
    return [
        [
            k,
            f"{v['median_s']:.2f} s",
            " / ".join(f"{t:.2f}" for t in v["times_s"]),
            v["nodes"],
            v["strips"],
            v["crosswalk_strips"],
            f"{v['strip_length_m']:.0f} m",
            v["joins"],
            f"{v['dropped_parts']} ({v['dropped_length_m']:.0f} m)",
        ]
        for k, v in times.items()
    ]


def _error_rows(errors: list[dict[str, Any]]) -> list[list[Any]]:
    return [
        [
            r["lanelet"],
            r["strips"],
            f"{r['length_m']:.2f}",
            f"{r['ref_length_m']:.2f}",
            f"{100 * r['length_err']:+.1f} %",
            f"{r['width_m']:.2f}",
            f"{r['ref_width_m']:.2f}",
            f"{100 * r['width_err']:+.1f} %",
        ]
        for r in errors
    ]


def _agree_rows(agree: dict[str, Any]) -> list[list[Any]]:
    return [
        [
            k,
            v["points"],
            f"{v['median_m']:.2f} m",
            f"{v['p90_m']:.2f} m",
            f"{v['max_m']:.2f} m",
            f"{100 * v['share_within_1m']:.0f} %",
            f"{100 * v['share_on_strip']:.0f} %",
        ]
        for k, v in agree.items()
    ]


def _print(times: dict[str, Any], errors: list[dict[str, Any]], agree: dict[str, Any], repeats: int) -> None:
    print(f"lanelet2 example map import, {repeats} repeats ({machine()['cpus']} cores)\n")
    print(
        markdown_table(
            [
                "path",
                "median",
                "runs [s]",
                "nodes",
                "strips",
                "crosswalk strips",
                "length",
                "joins",
                "dropped parts",
            ],
            _time_rows(times),
        )
    )
    print("\ncrosswalk lanelets (explicit path, all parts kept)\n")
    print(
        markdown_table(
            [
                "lanelet",
                "strips",
                "length [m]",
                "lanelet2 [m]",
                "error",
                "width [m]",
                "area/length [m]",
                "error",
            ],
            _error_rows(errors),
        )
    )
    print("\nexplicit centre points (every 1 m) to the curbstone path (all parts kept)\n")
    print(
        markdown_table(
            ["lanelets", "points", "median", "p90", "max", "within 1 m", "on a strip"], _agree_rows(agree)
        )
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="timed imports per path")
    ap.add_argument("--map", type=Path, default=None, help="lanelet2 map (default: the example map)")
    ap.add_argument("--no-figure", action="store_true", help="skip the figure")
    args = ap.parse_args(argv)
    path = args.map or default_map()
    if not path.is_file():
        print(f"map not found: {path} (set PEDMPC_DATA to the shared data folder)", file=sys.stderr)
        return 2
    times = timed(path, args.repeats)
    lmap = load_lanelet2_map(path)[0]
    explicit_all, curb_all = run(path, True, "all"), run(path, False, "all")
    errors = crosswalk_errors(lmap, explicit_all)
    agree = agreement(lmap, curb_all)
    all_parts = {"explicit": summary(explicit_all), "curbstone": summary(curb_all)}
    _print(times, errors, agree, args.repeats)
    print(
        "\nevery part kept: "
        + "; ".join(
            f"{k}: {v['nodes']} nodes, {v['strips']} strips, {v['parts']} parts" for k, v in all_parts.items()
        )
    )
    if not args.no_figure:
        fig = figure(lmap, run(path, True, "largest"), run(path, False, "largest"), FIGURE)
        print(f"\nwrote {fig.relative_to(REPO)}")
    name = str(EXAMPLE) if args.map is None else str(path)
    out = write_json(
        "map_import",
        {
            "machine": machine(),
            "map": name,
            "repeats": args.repeats,
            "import": times,
            "all_parts": all_parts,
            "crosswalks": errors,
            "explicit_vs_curbstone": agree,
        },
    )
    print(f"wrote {out.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
