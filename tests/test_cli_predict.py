"""The ``pedmpc predict`` command (outputs, bad input) and the prediction JSON schema."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prediction.io import SCHEMA, prediction_from_dict
from scenarios.cli import main


def test_predict_writes_picture_and_json(tmp_path, paper_predictor):
    png, js = tmp_path / "pred.png", tmp_path / "pred.json"
    rc = main(
        [
            "predict",
            "--map",
            "paper_intersection",
            "--state",
            "-3.5",
            "-10",
            "1",
            "1.5708",
            "--horizon",
            "60",
            "--out",
            str(png),
            "--json",
            str(js),
        ]
    )
    assert rc == 0 and png.stat().st_size > 10_000
    data = json.loads(js.read_text())
    assert data["schema"] == SCHEMA and data["horizon"] == 60
    pred = prediction_from_dict(data)
    ref = paper_predictor.predict(np.array([-3.5, -10, 1, 1.5708]), horizon=60)
    assert [b.edges for b in pred.branches] == [b.edges for b in ref.branches]
    np.testing.assert_allclose(pred.means, ref.means)
    b0 = data["branches"][0]["ellipses"]
    np.testing.assert_allclose(b0["semi_axes"], ref.ellipses(0.99).semi_axes[0])
    assert len(b0["shape_matrices"]) == 61


def test_predict_off_map_is_a_clear_error(tmp_path, capsys):
    rc = main(["predict", "--state", "0", "0", "1", "0", "--out", str(tmp_path / "x.png")])
    assert rc == 2
    assert "on no walking strip" in capsys.readouterr().err


def test_no_command_prints_help(capsys):
    assert main([]) == 2


@pytest.mark.parametrize(
    "bad, fragment",
    [
        (["predict", "--horizon", "x"], "expected an integer"),
        (["predict", "--horizon", "0"], "must be in 1..1000"),
        (["predict", "--horizon", "10000"], "must be in 1..1000"),
        (["predict", "--every", "0"], "must be >= 1"),
        (["predict", "--confidence", "1"], "in (0, 1)"),
        (["predict", "--state", "0", "nan", "1", "0"], "must be finite"),
        (["nosuchcommand"], "invalid choice"),
    ],
)
def test_bad_arguments_exit_2_while_parsing(bad, fragment, capsys):
    with pytest.raises(SystemExit) as exc:
        main(bad)
    assert exc.value.code == 2 and fragment in capsys.readouterr().err


@pytest.mark.parametrize("speed", ["-0.5", "100"])
def test_predict_refuses_impossible_walking_speeds(speed, tmp_path, capsys):
    out = tmp_path / "p.png"
    assert main(["predict", "--state", "-3.5", "-10", speed, "1.57", "--out", str(out)]) == 2
    assert "--state V must be in [0, 6] m/s" in capsys.readouterr().err and not out.exists()


def test_predict_default_output_and_no_silent_overwrite(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["predict", "--horizon", "20"]) == 0
    first = tmp_path / "out" / "predict" / "pred.png"
    assert first.is_file() and f"wrote {first.relative_to(tmp_path)}" in capsys.readouterr().out
    assert main(["predict", "--horizon", "20"]) == 0
    assert (tmp_path / "out" / "predict-2" / "pred.png").is_file()
    assert main(["predict", "--horizon", "20", "--out", str(first)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert main(["predict", "--horizon", "20", "--out", str(first), "--overwrite"]) == 0
    assert sorted(p.name for p in first.parent.iterdir()) == ["pred.png"]  # no temporary left


def test_predict_imm_with_a_history_file(tmp_path):
    hist = tmp_path / "past.csv"
    ys = -12.0 + 0.12 * np.arange(21)  # walked north at 1.2 m/s for 2 s
    hist.write_text("x,y\n" + "\n".join(f"-3.5,{y:.3f}" for y in ys) + "\n")
    js = tmp_path / "pred.json"
    rc = main(
        [
            "predict",
            "--predictor",
            "imm",
            "--history",
            str(hist),
            "--state",
            "-3.5",
            f"{ys[-1]:.3f}",
            "1.2",
            "1.5708",
            "--horizon",
            "40",
            "--out",
            str(tmp_path / "p.png"),
            "--json",
            str(js),
        ]
    )
    assert rc == 0
    pred = prediction_from_dict(json.loads(js.read_text()))
    modes = {b.mode for b in pred.branches}
    assert "graph" in modes and "free" in modes
    assert pred.weights.sum() == pytest.approx(1.0)
    graph_w = sum(b.weight for b in pred.branches if b.mode == "graph")
    assert graph_w > 0.5  # a walker along the sidewalk: the graph mode dominates


def test_predict_imm_bad_history_row_is_named(tmp_path, capsys):
    hist = tmp_path / "past.csv"
    hist.write_text("x,y\n1.0,2.0\n1.0,oops\n")
    rc = main(["predict", "--predictor", "imm", "--history", str(hist), "--out", str(tmp_path / "p.png")])
    assert rc == 2
    assert "row 3" in capsys.readouterr().err


def test_demo_refuses_to_replace_an_earlier_demo_before_running(tmp_path, capsys):
    (tmp_path / "demo.gif").write_bytes(b"earlier")
    assert main(["demo", "--out", str(tmp_path)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert (tmp_path / "demo.gif").read_bytes() == b"earlier"


def test_compare_defaults_to_out_compare_not_docs(tmp_path, monkeypatch):
    from scenarios.commands import compare

    args = compare.register.__globals__["argparse"].ArgumentParser()
    sub = args.add_subparsers()
    compare.register(sub)
    assert args.parse_args(["compare"]).out is None
    monkeypatch.chdir(tmp_path)
    from scenarios.outputs import prepare_output_dir

    assert prepare_output_dir(None, "compare", ["fig4_rl_vs_lqr.png"]) == tmp_path.joinpath(
        "out", "compare"
    ).relative_to(tmp_path)


def test_version_prints_the_installed_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"pedmpc {version('pedmpc')}"
