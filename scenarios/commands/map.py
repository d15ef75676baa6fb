"""``pedmpc map list|import|learn|draw|check``: walk graphs from maps and tracks.

- ``list``: the built-in maps;
- ``import FILE --format lanelet2|osm``: a walk graph from a lanelet2 map (needs the ``maps``
  extra: ``pip install 'pedmpc[maps]'``) or an OpenStreetMap ``.osm`` file;
- ``learn --csv TRACKS``: a walk graph learned from tracks alone (dominant desire lines);
- ``draw MAP [--tracks TRACKS]``: the map over the tracks (PNG/PDF/SVG);
- ``check MAP --tracks TRACKS``: how well the map fits the tracks (share of moving samples on a
  strip with heading agreement, distance of the rest, per-strip usage): a table and JSON;
- ``study``: learned maps scored on tracks they were not learned from (DUT clip folds against
  the hand-made map, with LQR error and coverage at 1-5 s; VRU and ETH/UCY time spans), and the
  VRU and ETH/UCY maps written as map files with overlay figures (needs the data; about 1 min).

``TRACKS`` is a tracks CSV (``track_id,t,x,y``, see docs/tracks_csv.md) or a dataset name read
from the data folder: ``dut``, ``vru`` or ``eth_ucy:<file>`` (e.g. ``eth_ucy:biwi_hotel``).
Default outputs go to ``out/map/``; an existing explicit ``--out`` is replaced only with
``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from scenarios.commands._args import finite_float, float_in, int_in

MAP_SUFFIXES = (".json", ".toml")
PICTURE_SUFFIXES = (".png", ".pdf", ".svg")


def register(subparsers: Any) -> None:
    """Add the ``map`` sub-command and its actions."""
    p = subparsers.add_parser(
        "map",
        help="list, import, learn, draw or check walk graphs",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="action", metavar="ACTION")
    sub.add_parser("list", help="list the built-in maps").set_defaults(func=run_list)
    _register_import(sub)
    _register_learn(sub)
    d = sub.add_parser("draw", help="draw a map, optionally over tracks")
    d.add_argument("map", help="built-in map name or map file")
    d.add_argument("--tracks", default=None, help="tracks CSV or dataset name (see above)")
    _out_options(d, "map over tracks picture .png/.pdf/.svg (default out/map/<map>.png)")
    d.set_defaults(func=run_draw)
    c = sub.add_parser("check", help="score a map against tracks (table and JSON)")
    c.add_argument("map", help="built-in map name or map file")
    c.add_argument("--tracks", required=True, help="tracks CSV or dataset name (see above)")
    c.add_argument(
        "--min-speed",
        type=float_in(0.0, 10.0),
        default=0.3,
        help="samples at least this fast are counted [m/s] (default 0.3)",
    )
    _out_options(c, "report JSON file (default out/map/<map>_check.json)")
    c.set_defaults(func=run_check)
    s = sub.add_parser("study", help="learned maps on held-out tracks (DUT, VRU, ETH/UCY)")
    s.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for study.json, study.md, the maps and figures (default out/map-study/)",
    )
    s.add_argument("--overwrite", action="store_true", help="replace existing results in --out")
    s.set_defaults(func=run_study)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _out_options(parser: argparse.ArgumentParser, help_text: str) -> None:
    parser.add_argument("--out", type=Path, default=None, help=help_text)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")


def _register_import(sub: Any) -> None:
    i = sub.add_parser("import", help="walk graph from a lanelet2 or OpenStreetMap file")
    i.add_argument("file", type=Path, help="the .osm map file")
    i.add_argument(
        "--format",
        choices=("lanelet2", "osm"),
        required=True,
        help="lanelet2 (needs pedmpc[maps]) or plain OpenStreetMap footways",
    )
    i.add_argument(
        "--origin",
        nargs=2,
        type=finite_float,
        metavar=("LAT", "LON"),
        default=None,
        help="projection origin [deg] (default: read from the file, see docs/map_import.md)",
    )
    i.add_argument(
        "--no-explicit",
        action="store_true",
        help="lanelet2: ignore crosswalk/walkway elements, build sidewalks from "
        "curbstones and crossings from zebra markings",
    )
    i.add_argument(
        "--sidewalk-width",
        type=float_in(0.1, 50.0),
        default=None,
        help="lanelet2 curbstone path: sidewalk strip width [m]",
    )
    i.add_argument(
        "--sidewalk-offset",
        type=float_in(0.0, 50.0),
        default=None,
        help="lanelet2 curbstone path: curb to sidewalk centre line [m]",
    )
    i.add_argument(
        "--keep",
        choices=("largest", "all"),
        default="largest",
        help="largest: the largest connected part (default; the dropped parts are "
        "listed); all: every part (a disconnected graph)",
    )
    i.add_argument("--name", default=None, help="map name (default: the file stem)")
    _out_options(i, "map file .json/.toml (default out/map/<stem>.json)")
    i.set_defaults(func=run_import)


def _register_learn(sub: Any) -> None:
    le = sub.add_parser("learn", help="walk graph learned from tracks alone")
    le.add_argument("--csv", required=True, help="tracks CSV or dataset name (see above)")
    le.add_argument("--name", default=None, help="map name (default: the CSV stem)")
    le.add_argument(
        "--cell", type=float_in(0.1, 20.0), default=None, help="snap / support distance [m] (default 1.5)"
    )
    le.add_argument(
        "--min-speed",
        type=float_in(0.0, 10.0),
        default=None,
        help="moving-sample speed threshold [m/s] (default 0.3)",
    )
    le.add_argument("--max-lines", type=int_in(1, 200), default=None, help="most desire lines (default 16)")
    _out_options(le, "map file .json/.toml (default out/map/<name>.json)")
    le.set_defaults(func=run_learn)


def run_list(args: argparse.Namespace) -> int:
    """Print the built-in maps."""
    from prediction import builtin_map_names, get_map

    for name in builtin_map_names():
        g = get_map(name)
        print(f"{name:24s} {len(g.nodes):3d} nodes {len(g.edges):3d} edges")
    return 0


def load_tracks(spec: str) -> list[Any]:
    """Tracks from a CSV path or a dataset name (``dut``, ``vru``, ``eth_ucy:<file>``)."""
    from prediction.evaluation import datasets as ds

    if spec == "dut":
        return ds.load_dut()
    if spec == "vru":
        return ds.load_vru()
    if spec.startswith("eth_ucy:"):
        name = spec.split(":", 1)[1]
        if name not in ds.ETH_UCY_FILES:
            raise ds.DataError(f"unknown ETH/UCY file {name!r}: choose from {ds.ETH_UCY_FILES}")
        return ds.load_eth_ucy(files=[name])
    return ds.load_generic_csv(spec)


def _save_graph(graph: Any, out: Path) -> None:
    from prediction.maps import save_map
    from scenarios.outputs import atomic_path

    with atomic_path(out) as tmp:
        save_map(graph, tmp)


def _import_options(args: argparse.Namespace, name: str) -> dict[str, Any]:
    """Keyword options of :func:`prediction.map_import.import_map` from the command line."""
    options: dict[str, Any] = {"name": name, "keep": args.keep}
    if args.origin is not None:
        options["origin"] = tuple(args.origin)
    lanelet2_only = {"sidewalk_width": args.sidewalk_width, "sidewalk_offset": args.sidewalk_offset}
    if args.format == "lanelet2":
        options["use_explicit"] = not args.no_explicit
        options.update({k: v for k, v in lanelet2_only.items() if v is not None})
    elif args.no_explicit or any(v is not None for v in lanelet2_only.values()):
        from prediction import ParameterError

        raise ParameterError(
            "--no-explicit, --sidewalk-width and --sidewalk-offset apply to --format lanelet2 only"
        )
    return options


def run_import(args: argparse.Namespace) -> int:
    """Import a lanelet2/OSM file, write the map file."""
    stem = args.name or args.file.stem
    options = _import_options(args, stem)
    out = _out_file(args, f"{stem}.json", MAP_SUFFIXES)
    import warnings

    from prediction.map_import import import_map

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        graph = import_map(args.file, args.format, **options)
    for w in caught:
        print(f"note: {w.message}")
    _save_graph(graph, out)
    kinds = sorted({e.kind for e in graph.edges.values()})
    print(
        f"imported {args.file} ({args.format}): {len(graph.nodes)} nodes, {len(graph.edges)} "
        f"edges ({', '.join(kinds)})\nwrote {out}"
    )
    return 0


def _out_file(args: argparse.Namespace, default_name: str, suffixes: tuple[str, ...]) -> Path:
    from scenarios.outputs import prepare_output_file

    return prepare_output_file(args.out, "map", default_name, overwrite=args.overwrite, suffixes=suffixes)


def run_learn(args: argparse.Namespace) -> int:
    """Learn a map from tracks, write it, print its fit on those tracks."""
    from prediction.learned_map import learn_walk_graph
    from prediction.map_check import map_check

    name = args.name or Path(args.csv.split(":")[-1]).stem
    out = _out_file(args, f"{name}.json", MAP_SUFFIXES)
    tracks = load_tracks(args.csv)
    options = {
        k: getattr(args, k) for k in ("cell", "min_speed", "max_lines") if getattr(args, k) is not None
    }
    graph = learn_walk_graph(tracks, name=name, **options)
    _save_graph(graph, out)
    report = map_check(graph, tracks)
    print(
        f"learned {name!r} from {len(tracks)} tracks: {len(graph.nodes)} nodes, "
        f"{len(graph.edges)} edges; {report.on_map_share:.1%} of {report.n_moving} moving "
        f"samples on a strip with heading agreement (on its own tracks)\nwrote {out}"
    )
    return 0


def run_draw(args: argparse.Namespace) -> int:
    """Draw the map (over the tracks)."""
    import matplotlib.pyplot as plt

    from prediction import get_map
    from prediction.plotting import plot_map, plot_tracks
    from scenarios.outputs import atomic_path

    graph = get_map(args.map)
    out = _out_file(args, f"{graph.name}.png", PICTURE_SUFFIXES)
    tracks = load_tracks(args.tracks) if args.tracks else []
    fig, ax = plt.subplots(figsize=(8, 8))
    plot_map(graph, ax)
    title = f"{graph.name}: {len(graph.nodes)} nodes, {len(graph.edges)} edges"
    if tracks:
        from prediction.map_check import map_check

        plot_tracks(tracks, ax)
        share = map_check(graph, tracks).on_map_share
        title += f"; {len(tracks)} tracks, {share:.1%} of moving samples on a strip"
    ax.set_title(title, fontsize=9)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format=out.suffix[1:].lower())
    plt.close(fig)
    print(f"wrote {out}")
    return 0


def run_check(args: argparse.Namespace) -> int:
    """Score the map on the tracks: print the table, write the JSON."""
    from prediction import get_map
    from prediction.map_check import map_check
    from scenarios.outputs import atomic_write_text

    graph = get_map(args.map)
    out = _out_file(args, f"{graph.name}_check.json", (".json",))
    report = map_check(graph, load_tracks(args.tracks), min_speed=args.min_speed)
    print(report.format_table())
    atomic_write_text(out, json.dumps(report.to_dict(), indent=2) + "\n")
    print(f"wrote {out}")
    return 0


def run_study(args: argparse.Namespace) -> int:
    """Run the learned-map study, write its JSON, markdown, maps and figures."""
    from prediction.evaluation.learned_map_study import dut_study, format_study, ship_learned_maps
    from scenarios.outputs import atomic_write_text, prepare_output_dir

    out = prepare_output_dir(args.out, "map-study", ["study.json", "study.md"], overwrite=args.overwrite)
    (out / "maps").mkdir(exist_ok=True)
    (out / "figures").mkdir(exist_ok=True)
    result = {"scenes": ship_learned_maps(out / "maps", out / "figures"), "dut": dut_study()}
    text = format_study(result)
    print(text)
    atomic_write_text(out / "study.json", json.dumps(result, indent=2, default=float) + "\n")
    atomic_write_text(out / "study.md", text + "\n")
    print(f"wrote {out / 'study.json'}, {out / 'study.md'}, {out / 'maps'}, {out / 'figures'}")
    return 0
