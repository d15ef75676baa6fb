"""The ``pedmpc predict`` and ``pedmpc maps`` commands and the prediction JSON schema."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prediction.io import SCHEMA, prediction_from_dict
from scenarios.cli import main


def test_predict_writes_picture_and_json(tmp_path, paper_predictor):
    png, js = tmp_path / "pred.png", tmp_path / "pred.json"
    rc = main(["predict", "--map", "paper_intersection", "--state", "-3.5", "-10", "1", "1.5708",
               "--horizon", "60", "--out", str(png), "--json", str(js)])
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
    assert rc == 1
    assert "on no walking strip" in capsys.readouterr().err

def test_maps_lists_builtin_maps(capsys):
    assert main(["maps"]) == 0
    out = capsys.readouterr().out
    assert "paper_intersection" in out and "highway_intersection" in out

def test_no_command_prints_help(capsys):
    assert main([]) == 2

@pytest.mark.parametrize("bad", [["predict", "--horizon", "x"], ["nosuchcommand"]])
def test_bad_arguments_exit(bad):
    with pytest.raises(SystemExit):
        main(bad)

