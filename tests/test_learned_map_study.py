"""Learned maps on tracks they were not learned from: the splits, the shipped learned maps
(reproducible from the data, fitting their test spans), and the DUT targets (slow)."""

from __future__ import annotations

import numpy as np
import pytest

from prediction import builtin_map_names, get_map
from prediction.evaluation.datasets import data_root
from prediction.maps import map_schema, map_to_dict
from prediction.schema_check import validate

LEARNED = [n for n in builtin_map_names() if n.startswith("learned_")]
_ROOT = data_root(required=False)


def _need(*parts: str):
    missing = _ROOT is None or not (_ROOT.joinpath(*parts)).exists()
    return pytest.mark.skipif(
        missing, reason=f"data folder {'/'.join(parts)} not found under ../shared/data (or $PEDMPC_DATA)"
    )


def test_learned_maps_are_shipped_for_vru_and_every_eth_ucy_scene():
    from prediction.evaluation.datasets import ETH_UCY_FILES

    assert sorted(LEARNED) == sorted(["learned_vru"] + [f"learned_{f}" for f in ETH_UCY_FILES])


@pytest.mark.parametrize("name", sorted(builtin_map_names()))
def test_every_shipped_map_is_valid_and_connected(name):
    graph = get_map(name)
    assert validate(map_to_dict(graph), map_schema()) == []
    assert len(graph.connected_parts()) == 1


@pytest.mark.data
@_need("vru")
def test_vru_split_is_disjoint_and_halves_the_recordings():
    from prediction.evaluation.learned_map_study import vru_split

    split = vru_split()
    learn, test = {t.id for t in split.learn}, {t.id for t in split.test}
    assert not learn & test and abs(len(learn) - len(test)) < 0.1 * (len(learn) + len(test))


@pytest.mark.data
@_need("eth_ucy")
def test_eth_ucy_split_is_disjoint_in_time():
    from prediction.evaluation.learned_map_study import eth_ucy_split

    split = eth_ucy_split("biwi_hotel")
    assert max(t.t[-1] for t in split.learn) < min(t.t[0] for t in split.test)


@pytest.mark.data
@_need("vru")
@_need("eth_ucy")
@pytest.mark.parametrize("scene", ["vru", "biwi_hotel", "crowds_zara01"])
def test_shipped_learned_map_is_reproduced_from_its_learn_span_and_fits_its_test_span(scene):
    from prediction.evaluation.learned_map_study import eth_ucy_split, held_out_fit, vru_split

    split = vru_split() if scene == "vru" else eth_ucy_split(scene)
    graph, row = held_out_fit(split)
    shipped = get_map(f"learned_{scene}")
    assert map_to_dict(graph) == map_to_dict(shipped)
    assert row["on_map_share_test"] >= 0.85


@pytest.mark.slow
@pytest.mark.data
@_need("dut")
def test_dut_learned_map_meets_its_held_out_targets():
    from prediction.evaluation.learned_map_study import dut_study

    result = dut_study()
    assert result["on_map_share_test"]["learned"] >= 0.90
    hand, learned = result["lqr"]["hand"], result["lqr"]["learned"]
    err = np.array([lr["mean_euclidean"] / h["mean_euclidean"] for h, lr in zip(hand, learned, strict=True)])
    cov = np.array([lr["coverage"] / h["coverage"] for h, lr in zip(hand, learned, strict=True)])
    assert len(err) == 5 and (err <= 1.05).all() and (cov >= 0.95).all()
