"""``pedmpc map list|learn|draw|check``: outputs, tables, JSON, and bad input (exit code 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prediction.maps import load_map
from scenarios.cli import main


def _plus_csv(path):
    """Tracks CSV of a plus-shaped pair of corridors (x and y axes, 40 m long, both ways)."""
    rng = np.random.default_rng(3)
    rows = ["track_id,t,x,y"]
    for i in range(60):
        off = rng.uniform(-1.2, 1.2)
        s = np.arange(-20.0, 20.0, 0.13)
        s = s if i % 2 else s[::-1]
        xy = np.c_[s, np.full_like(s, off)] if i < 30 else np.c_[np.full_like(s, off), s]
        rows += [f"p{i},{k * 0.1:.1f},{x:.3f},{y:.3f}" for k, (x, y) in enumerate(xy)]
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture()
def plus_csv(tmp_path):
    return _plus_csv(tmp_path / "plus.csv")


def test_map_list(capsys):
    assert main(["map", "list"]) == 0
    out = capsys.readouterr().out
    assert "paper_intersection" in out and "highway_intersection" in out


def test_learn_then_check_then_draw(plus_csv, tmp_path, capsys):
    learned = tmp_path / "plus.json"
    assert main(["map", "learn", "--csv", str(plus_csv), "--out", str(learned)]) == 0
    graph = load_map(learned)
    assert len(graph.connected_parts()) == 1 and len(graph.edges) >= 8  # 4 arms, both ways
    report = tmp_path / "check.json"
    assert main(["map", "check", str(learned), "--tracks", str(plus_csv), "--out", str(report)]) == 0
    data = json.loads(report.read_text())
    # strip widths cover the 90th percentile of the spread: about 90 % of the samples are on
    assert data["on_map_share"] > 0.85 and data["n_tracks"] == 60
    assert sum(s["forward"] + s["backward"] for s in data["strips"]) == pytest.approx(
        data["on_map_share"] * data["n_moving"]
    )
    assert "on a strip with heading agreement" in capsys.readouterr().out
    png = tmp_path / "over.png"
    assert main(["map", "draw", str(learned), "--tracks", str(plus_csv), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_paper_map_misses_the_plus_tracks(plus_csv, tmp_path):
    report = tmp_path / "check.json"
    assert main(["map", "check", "paper_intersection", "--tracks", str(plus_csv), "--out", str(report)]) == 0
    data = json.loads(report.read_text())
    assert data["on_map_share"] < 0.5 and data["off_distance_m"]["p50"] > 0.0


def test_default_outputs_go_under_out_map_and_are_never_replaced(plus_csv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["map", "draw", "paper_intersection"]) == 0
    first = tmp_path / "out" / "map" / "paper_intersection.png"
    before = first.read_bytes()
    assert main(["map", "draw", "paper_intersection", "--tracks", str(plus_csv)]) == 0
    assert (tmp_path / "out" / "map-2" / "paper_intersection.png").is_file()
    assert first.read_bytes() == before


def test_explicit_out_is_refused_without_overwrite(plus_csv, tmp_path, capsys):
    out = tmp_path / "m.json"
    out.write_text("keep me")
    assert main(["map", "learn", "--csv", str(plus_csv), "--out", str(out)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err and out.read_text() == "keep me"
    assert main(["map", "learn", "--csv", str(plus_csv), "--out", str(out), "--overwrite"]) == 0
    assert load_map(out).name == "plus"


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["map", "check", "paper_intersection", "--tracks", "absent.csv"], "absent.csv"),
        (["map", "check", "atlantis", "--tracks", "absent.csv"], "unknown map 'atlantis'"),
        (["map", "learn", "--csv", "eth_ucy:nowhere"], "unknown ETH/UCY file 'nowhere'"),
        (["map", "draw", "paper_intersection", "--out", "x.gif"], "must end in one of"),
        (["map", "import", "nothing.osm", "--format", "osm", "--no-explicit"], "lanelet2 only"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(argv, fragment, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_out_through_a_file_fails_before_any_work(plus_csv, tmp_path, capsys):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    assert main(["map", "learn", "--csv", str(plus_csv), "--out", str(blocker / "m.json")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        ["map", "check", "paper_intersection", "--tracks", "a.csv", "--min-speed", "nan"],
        ["map", "learn", "--csv", "a.csv", "--max-lines", "0"],
    ],
)
def test_bad_option_values_exit_2_while_parsing(argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2


def test_import_osm_writes_a_loadable_map_and_notes_dropped_parts(tmp_path, capsys):
    from tests.test_map_import_osm import crossing_fixture, osm_text

    osm = tmp_path / "x.osm"
    osm.write_text(osm_text(*crossing_fixture()))
    out = tmp_path / "x.json"
    assert main(["map", "import", str(osm), "--format", "osm", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    graph = load_map(out)
    assert len(graph.connected_parts()) == 1 and "crosswalk" in {e.kind for e in graph.edges.values()}
    assert "note: " in text and "dropped" in text
    everything = tmp_path / "all.json"
    assert (
        main(["map", "import", str(osm), "--format", "osm", "--keep", "all", "--out", str(everything)]) == 0
    )
    assert len(load_map(everything).connected_parts()) == 2


def test_import_broken_xml_is_exit_2_naming_the_file(tmp_path, capsys):
    osm = tmp_path / "broken.osm"
    osm.write_text("<osm><way")
    assert main(["map", "import", str(osm), "--format", "osm", "--out", str(tmp_path / "b.json")]) == 2
    assert "broken.osm" in capsys.readouterr().err and not (tmp_path / "b.json").exists()
