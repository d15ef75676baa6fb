"""Sweep machinery, the command line, and (marked slow) the target sweep."""

from __future__ import annotations

import json
import math

import pytest

from prediction.errors import ParameterError
from scenarios.cli import main
from scenarios.spec import load_library, load_scenario
from scenarios.sweep import format_table, run_sweep, summarize


def _row(pred, seed, collision=False, clearance=1.0, t=10.0, reached=True, fb=0):
    return {
        "scenario": "s",
        "predictor": pred,
        "seed": seed,
        "collision": collision,
        "min_clearance": clearance,
        "goal_reached": reached,
        "time_to_goal": t,
        "fallback_count": fb,
        "n_steps": 100,
        "solve_ms_median": 3.0,
        "solve_ms_p95": 5.0,
        "max_decel": 1.0,
        "real_time_factor": 10.0,
    }


def test_summarize_and_table():
    rows = [
        _row("lqr", 0),
        _row("lqr", 1, clearance=2.0, t=12.0, fb=2),
        _row("none", 0, collision=True, clearance=-0.1, reached=False),
    ]
    summary = summarize(rows, {"s": 10.0})
    lqr, none = summary
    assert lqr["predictor"] == "lqr" and lqr["episodes"] == 2
    assert lqr["collision_rate"] == 0.0 and none["collision_rate"] == 1.0
    assert lqr["time_to_goal_mean"] == pytest.approx(11.0)
    assert lqr["time_ratio_empty"] == pytest.approx(1.1)
    assert lqr["fallback_rate"] == pytest.approx(0.01)
    assert math.isnan(none["time_to_goal_mean"]) and none["goal_rate"] == 0.0
    assert math.isnan(lqr["time_ratio_yield"])  # rows without references
    for r in rows:
        r.update(yield_time=11.0, occupancy_time=10.5)
    lqr = summarize(rows, {"s": 10.0})[0]
    assert lqr["yield_ratio_empty"] == pytest.approx(1.1)
    assert lqr["occupancy_ratio_empty"] == pytest.approx(1.05)
    assert lqr["time_ratio_yield"] == pytest.approx((10 / 11 + 12 / 11) / 2)
    table = format_table(summary)
    assert table.splitlines()[0].startswith("| scenario | predictor |") and "nan" in table


def test_tiny_sweep_in_process():
    rows, empty = run_sweep(
        [load_scenario("crossing_straight")], ["lqr", "oracle"], [0], workers=1, progress=False
    )
    assert {r["predictor"] for r in rows} == {"lqr", "oracle"}
    for r in rows:  # the references bound the closed loop's time from below when it yields
        assert 9.5 < r["occupancy_time"] <= r["yield_time"] < 20.0
    assert empty["crossing_straight"] == pytest.approx(9.7, abs=0.5)


def test_sweep_planner_options_reach_the_planner():
    sc = [load_scenario("crossing_straight")]
    half, _ = run_sweep(sc, ["lqr"], [0], workers=1, progress=False)
    full, _ = run_sweep(
        sc, ["lqr"], [0], workers=1, progress=False, planner_options={"chance_form": "ellipse"}
    )
    # the 2-D 99 % ellipses are 30 % larger than the half-plane ones: the car keeps farther
    assert full[0]["min_clearance"] > half[0]["min_clearance"] + 0.1
    assert full[0]["time_to_goal"] >= half[0]["time_to_goal"]
    with pytest.raises(ParameterError, match="above 0.5"):
        run_sweep(sc, ["lqr"], [0], workers=1, progress=False, planner_options={"confidence": 0.3})
    with pytest.raises(ParameterError, match="bad planner option"):
        run_sweep(sc, ["lqr"], [0], workers=1, progress=False, planner_options={"colour": 1})
    assert main(["scenario", "sweep", "--seeds", "1", "--confidence", "0.2"]) == 2


def test_cli_list_and_bad_input(capsys):
    assert main(["scenario", "list"]) == 0
    assert "crossing_straight" in capsys.readouterr().out
    assert main(["scenario", "run", "no_such_scenario"]) == 2
    assert "library scenarios are" in capsys.readouterr().err
    assert main(["scenario", "sweep", "--predictor", "magic", "--seeds", "1"]) == 2


def test_cli_demo_writes_pictures(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--every", "5"]) == 0
    for name in ("demo.gif", "demo_summary.png", "demo_episode.npz"):
        assert (tmp_path / name).stat().st_size > 1000
    assert "expectations: met" in capsys.readouterr().out


@pytest.mark.slow
def test_crossing_sweep_targets(tmp_path):
    """The target on a reduced sweep: no LQR collision on the crossing scenarios."""
    assert (
        main(
            [
                "scenario",
                "sweep",
                "--scenarios",
                "tag:crossing",
                "--seeds",
                "10",
                "--predictor",
                "lqr,cv,none,oracle",
                "--out",
                str(tmp_path),
                "--no-progress",
            ]
        )
        == 0
    )
    data = json.loads((tmp_path / "sweep.json").read_text())
    lqr = next(s for s in data["summary"] if s["predictor"] == "lqr")
    assert lqr["episodes"] == 10 * len(load_library("crossing"))
    assert lqr["collision_rate"] == 0.0
    assert lqr["goal_rate"] == 1.0
    assert lqr["time_ratio_yield"] <= 1.0  # no slower than the ideal yielding car (0.92)


@pytest.mark.slow
@pytest.mark.parametrize(
    "flag, value, option",
    [
        # a 95 % per-step level (docs/results.md: 1.167 x on these seeds, 1.160 x on 200)
        ("--confidence", "0.95", "confidence"),
        # the opt-in fail-safe planner, 99 % on the first 1.5 s (1.161 x here, 1.160 x on 200)
        ("--far-confidence", "0.9", "far_confidence"),
    ],
)
def test_crossing_sweep_meets_the_time_target(tmp_path, flag, value, option):
    """The two planner settings that meet the time target (<= 1.2x the empty run), reduced sweep."""
    assert (
        main(
            [
                "scenario",
                "sweep",
                "--scenarios",
                "tag:crossing",
                "--seeds",
                "10",
                "--predictor",
                "lqr",
                flag,
                value,
                "--out",
                str(tmp_path),
                "--no-progress",
            ]
        )
        == 0
    )
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["meta"]["planner_options"] == {option: float(value)}
    lqr = data["summary"][0]
    assert lqr["collision_rate"] == 0.0 and lqr["goal_rate"] == 1.0
    assert lqr["time_ratio_empty"] <= 1.2


def test_cli_st_diagram(tmp_path, capsys):
    out = tmp_path / "st.png"
    assert main(["scenario", "st", "crossing_straight", "--predictor", "lqr,oracle", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.stat().st_size > 10_000 and "yield reference: goal at" in text
    assert main(["scenario", "st", "crossing_straight", "--predictor", "magic"]) == 2
    before = out.read_bytes()  # outputs are checked before the episodes run
    assert main(["scenario", "st", "crossing_straight", "--out", str(out)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err and out.read_bytes() == before
    assert main(["scenario", "run", "empty", "--out", str(out)]) == 2
    assert "is a file" in capsys.readouterr().err and out.read_bytes() == before


def test_infinite_references_are_counted_and_written_as_null(tmp_path):
    from scenarios.sweep import write_results

    rows = [_row("lqr", 0), _row("lqr", 1)]
    rows[0].update(yield_time=math.inf, occupancy_time=10.5)
    rows[1].update(yield_time=11.0, occupancy_time=10.5)
    summary = summarize(rows, {"s": 10.0})
    assert summary[0]["yield_infeasible"] == 1
    assert summary[0]["yield_ratio_empty"] == pytest.approx(1.1)  # the finite one only
    write_results(tmp_path, rows, summary, summary, {"s": 10.0}, {"note": "test"})
    text = (tmp_path / "sweep.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    data = json.loads(text)
    assert data["episodes"][0]["yield_time"] is None


def test_streamed_rows_are_written_as_in_one_json_document(tmp_path):
    from scenarios.sweep import json_safe, write_results

    rows = [
        {**_row("lqr", 0), "planner_options": {}, "yield_time": math.inf},
        {**_row("cv", 1), "planner_options": {"confidence": 0.95, "nested": [1, {"a": 2}]}},
        {"scenario": "s", "predictor": "cv", "seed": 2, "status": "error", "error": "E: e\nx"},
    ]
    summary = summarize(rows[:2], {"s": 10.0})
    meta = {"note": "test", "seeds": [0, 2]}
    for data, name in ((rows, "list"), (lambda: iter(rows), "stream"), ([], "none")):
        write_results(tmp_path / name, data, summary, summary, {"s": 10.0}, meta)
        doc = {
            "meta": meta,
            "empty_time_to_goal": {"s": 10.0},
            "summary": summary,
            "per_scenario": summary,
            "episodes": list(data() if callable(data) else data),
        }
        expected = json.dumps(json_safe(doc), indent=1, allow_nan=False) + "\n"
        assert (tmp_path / name / "sweep.json").read_text() == expected, name
    assert (tmp_path / "list" / "episodes.csv").read_text() == (
        tmp_path / "stream" / "episodes.csv"
    ).read_text()
    assert (tmp_path / "none" / "episodes.csv").read_text() == ""
