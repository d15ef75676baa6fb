"""``pedmpc evaluate`` on user data: a generic CSV and a map file (no dataset needed)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from prediction import paper_intersection, save_map
from scenarios.cli import main

REPO = Path(__file__).resolve().parents[1]


def _write_csv(path) -> None:
    rows = ["track_id,t,x,y,clip"]
    for i in range(4):
        for k in range(80):  # 8 s at 10 Hz walking north on the south arm's west sidewalk
            t = 0.1 * k
            rows.append(f"p{i},{t:.2f},{-3.5 + 0.05 * math.sin(t + i):.4f},{-18 + 1.2 * t:.4f},c{i % 2}")
    path.write_text("\n".join(rows) + "\n")


def test_evaluate_generic_csv_with_map_file(tmp_path, capsys):
    csv_path = tmp_path / "tracks.csv"
    _write_csv(csv_path)
    map_path = save_map(paper_intersection(), tmp_path / "my_map.json")
    out = tmp_path / "out"
    rc = main(
        [
            "evaluate",
            "--csv",
            str(csv_path),
            "--map",
            str(map_path),
            "--predictors",
            "lqr,cv",
            "--horizons",
            "1,2,...,4",
            "--stride",
            "1.0",
            "--out",
            str(out),
            "--no-progress",
            "--figures",
            str(tmp_path / "fig"),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "| lqr | 1 |" in text and "| cv | 4 |" in text
    data = json.loads((out / "results.json").read_text())
    assert data["n_tracks"] == 4
    rows = [r for r in data["rows"] if r["mode"] == "pruned" and r["predictor"] == "cv"]
    assert [r["horizon_s"] for r in rows] == [1.0, 2.0, 3.0, 4.0]
    assert all(np.isfinite(r["coverage"]) for r in rows)
    assert (out / "results.csv").read_text().startswith("predictor,mode,subset,horizon_s")
    assert len(list((tmp_path / "fig").glob("*.png"))) == 6


def test_evaluate_missing_csv_is_a_clear_error(tmp_path, capsys):
    rc = main(
        [
            "evaluate",
            "--csv",
            str(tmp_path / "absent.csv"),
            "--predictors",
            "cv",
            "--out",
            str(tmp_path / "o"),
            "--no-progress",
        ]
    )
    assert rc == 2
    assert "absent.csv" in capsys.readouterr().err


def test_evaluate_imm_on_a_generic_csv(tmp_path):
    csv_path = tmp_path / "tracks.csv"
    _write_csv(csv_path)
    map_path = save_map(paper_intersection(), tmp_path / "my_map.json")
    out = tmp_path / "out"
    rc = main(
        [
            "evaluate",
            "--csv",
            str(csv_path),
            "--map",
            str(map_path),
            "--predictors",
            "imm,cv",
            "--horizons",
            "1,2,3",
            "--stride",
            "1.0",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    mix = {
        (r["predictor"], r["horizon_s"]): r for r in rows if r["mode"] == "mixture" and r["subset"] == "all"
    }
    assert {("imm", 1.0), ("imm", 3.0), ("cv", 3.0)} <= set(mix)
    # straight walkers along a strip: the multi-mode mixture is no worse than cv
    for h in (1.0, 2.0, 3.0):
        assert mix[("imm", h)]["mean_euclidean"] <= 1.05 * mix[("cv", h)]["mean_euclidean"]
        assert mix[("imm", h)]["coverage"] >= 0.9


def _run(tmp_path, csv_text, *extra):
    csv_path = tmp_path / "t.csv"
    csv_path.write_text(csv_text)
    map_path = save_map(paper_intersection(), tmp_path / "m.json")
    return main(
        [
            "evaluate",
            "--csv",
            str(csv_path),
            "--map",
            str(map_path),
            "--predictors",
            "cv",
            "--horizons",
            "1,2",
            "--out",
            str(tmp_path / "res"),
            "--no-progress",
            *extra,
        ]
    )


def test_earlier_results_are_never_replaced_by_a_failed_or_silent_run(tmp_path, capsys):
    good = tmp_path / "good.csv"
    _write_csv(good)
    assert _run(tmp_path, good.read_text()) == 0
    before = (tmp_path / "res" / "results.json").read_bytes()
    assert _run(tmp_path, "track_id,t,x,y\n") == 2  # results exist: refused before loading
    assert "pass --overwrite" in capsys.readouterr().err
    assert _run(tmp_path, "track_id,t,x,y\n", "--overwrite") == 2  # nothing to score
    assert "nothing is left" in capsys.readouterr().err
    assert (tmp_path / "res" / "results.json").read_bytes() == before


@pytest.mark.parametrize(
    "csv_text, extra, fragment",
    [
        ("track_id,t,x,y\n", (), "no data rows after its header"),
        (
            "track_id,t,x,y\n" + "".join(f"a,{100 * k},-3.5,{-18 + 0.1 * k}\n" for k in range(40)),
            (),
            "times look like milliseconds",
        ),
        ("track_id,t,x,y\na,0,-3.5,-18\na,0.1,-3.5,oops\n", (), "line 3 column 'y'"),
        (
            "track_id,t,x,y\n" + "".join(f"a,{0.1 * k:.1f},1e7,1e7\n" for k in range(80)),
            (),
            "farther than max_off_map_m = 10 m",
        ),
        ("track_id,t,x,y\na,0,-3.5,-18\n", ("--stride", "0"), "--stride: must be a finite number"),
        ("track_id,t,x,y\na,0,-3.5,-18\n", ("--stride", "-1"), "--stride: must be a finite number"),
    ],
)
def test_bad_tracks_and_options_exit_2_naming_the_problem(tmp_path, capsys, csv_text, extra, fragment):
    try:
        rc = _run(tmp_path, csv_text, *extra)
    except SystemExit as exc:  # option values are refused by the parser
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err
    assert not (tmp_path / "res" / "results.json").exists()


def _cli(args: list[str], cwd: Path, *, hide_ray: bool) -> subprocess.CompletedProcess:
    code = (
        "import sys\n"
        + ("sys.modules['ray'] = None\n" if hide_ray else "")
        + "from scenarios.cli import main\nrc = main(sys.argv[1:])\n"
        + "print('RAY IMPORTED' if sys.modules.get('ray') else 'no ray', file=sys.stderr)\n"
        + "sys.exit(rc)\n"
    )
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]),
    }
    return subprocess.run(
        [sys.executable, "-c", code, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def test_the_backend_is_checked_first_and_local_workers_give_the_same_numbers(tmp_path):
    csv_path = tmp_path / "tracks.csv"
    _write_csv(csv_path)
    map_path = save_map(paper_intersection(), tmp_path / "my_map.json")
    base = [
        "evaluate",
        "--csv",
        str(csv_path),
        "--map",
        str(map_path),
        "--predictors",
        "lqr,cv",
        "--horizons",
        "1,2,3",
        "--stride",
        "0.5",
        "--no-progress",
    ]
    proc = _cli([*base, "--backend", "ray", "--out", "r"], tmp_path, hide_ray=True)
    assert proc.returncode == 2, proc.stderr
    assert "--backend ray needs Ray" in proc.stderr and "pedmpc[cluster]" in proc.stderr
    assert not (tmp_path / "r").exists()  # refused before any work
    assert main([*base, "--address", "auto", "--out", str(tmp_path / "a")]) == 2
    proc = _cli([*base, "--out", "one"], tmp_path, hide_ray=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == "no ray"  # the local backend imports no Ray
    assert main([*base, "--workers", "2", "--out", str(tmp_path / "two")]) == 0
    one, two = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("one", "two"))
    one.pop("runtime_s"), two.pop("runtime_s")
    assert one == two and len(one["rows"]) > 10
