"""Identification of the IMM predictor: closed forms against known synthetic truths, and a
reproducible likelihood fit."""

from __future__ import annotations

import numpy as np
import pytest

from prediction.evaluation.datasets import make_track
from prediction.evaluation.imm_identification import (
    IMMFitConfig,
    fit_imm,
    map_speed,
    speed_shrinkage,
    startup_rate,
    turn_frequencies,
)
from prediction.imm import IMMParams, imm_params, imm_set_names
from tests.test_imm_predictor import plus_graph


def _walker(i: int, start, velocity, seconds: float, wait_s: float = 0.0, seed: int = 0):
    """A track that stands ``wait_s`` seconds, then walks at ``velocity`` (noise 5 mm)."""
    rng = np.random.default_rng(seed + i)
    t = np.arange(0.0, wait_s + seconds, 0.1)
    moving = np.clip(t - wait_s, 0.0, None)
    xy = np.asarray(start, float) + moving[:, None] * np.asarray(velocity, float)
    return make_track(f"syn/{i}", t, xy + rng.normal(0, 0.005, xy.shape), dataset="syn", clip=f"c{i % 4}")


def _tracks():
    out = []
    for i in range(12):  # north through the junction, some turning east
        v = 1.0 + 0.05 * i
        if i % 3:
            out.append(_walker(i, [0.2, -12.0], [0.0, v], 12.0 / v + 8.0))
        else:
            north = _walker(i, [0.2, -12.0], [0.0, v], 12.0 / v)
            east = _walker(i, north.xy[-1], [v, 0.0], 8.0)
            xy = np.vstack([north.xy, east.xy[1:]])
            out.append(make_track(f"syn/{i}", 0.1 * np.arange(len(xy)), xy, dataset="syn", clip=f"c{i % 4}"))
    for i in range(12, 16):  # wait at the kerb 3 s, then walk west
        out.append(_walker(i, [-3.0, 0.2], [-1.2, 0.0], 8.0, wait_s=3.0))
    return out


def test_closed_forms_recover_known_values():
    tracks = _tracks()
    v_map = map_speed(tracks)
    assert 1.15 < v_map < 1.45
    # constant-speed walkers keep their speed: the shrinkage slope is 1
    assert speed_shrinkage(tracks, v_map) == pytest.approx(1.0, abs=0.05)
    st = startup_rate(tracks)
    assert st["starts"] == 4
    # four spells of about 3 s (the velocity window blurs the ends by a few samples)
    assert st["standing_s"] == pytest.approx(12.0, abs=2.0)
    assert st["rate"] == pytest.approx(4 / st["standing_s"])
    tf = turn_frequencies(tracks, plus_graph())
    assert tf["counts"]["S->C"]["C->E"] == 4 and tf["counts"]["S->C"]["C->N"] == 8
    assert sum(tf["priors"]["S->C"].values()) == pytest.approx(1.0)


def test_fit_is_reproducible_and_ships_its_provenance():
    tracks = _tracks()
    cfg = IMMFitConfig(
        horizons_s=(1.0, 2.0),
        stride_s=1.0,
        passes=1,
        candidates={"graph_noise": (0.5, 1.0), "prior_free": (0.1, 0.35)},
    )
    a = fit_imm(tracks, plus_graph(), config=cfg, progress=False)
    b = fit_imm(tracks, plus_graph(), config=cfg, progress=False)
    assert a.params.to_dict() == b.params.to_dict()
    assert [r["objective"] for r in a.trace] == [r["objective"] for r in b.trace]
    # the fit only moves when the objective improves, and records why
    objs = [r["objective"] for r in a.trace]
    assert a.provenance["objective"] == pytest.approx(min(objs))
    assert a.provenance["n_tracks"] == len(tracks) and "criterion" in a.provenance
    assert a.params.startup_rate == pytest.approx(a.provenance["closed_form"]["startup"]["rate"], rel=1e-3)


def test_shipped_sets_load_with_their_provenance():
    assert {"default", "dut"} <= set(imm_set_names())
    p = imm_params("dut")
    assert isinstance(p, IMMParams) and 0 < p.startup_rate < 2
