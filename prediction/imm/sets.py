"""Shipped, identified parameter sets of the IMM predictor (``imm_params.json``).

Each set has ``params`` (:meth:`IMMParams.to_dict` form), optional ``turn_priors`` learned on
one map (``{"map": name, "priors": {edge: {successor: p}}}``) and ``provenance`` (data, folds,
criterion, command, date). ``"default"`` is :class:`IMMParams`' defaults and always exists.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

from prediction.errors import ParameterError
from prediction.graph import WalkGraph
from prediction.imm.params import IMMParams

SETS_FILE = "imm_params.json"


def _sets_path() -> Path:
    return Path(str(resources.files("prediction") / "imm" / SETS_FILE))


def _load_sets() -> dict[str, Any]:
    path = _sets_path()
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ParameterError(f"{path} is not valid JSON: {exc}") from None


def imm_set_names() -> list[str]:
    """Names accepted by :func:`imm_params`."""
    return sorted({"default", *_load_sets()})


def imm_set(name: str = "dut") -> dict[str, Any]:
    """The raw entry of a shipped set (``params``, ``turn_priors``, ``provenance``)."""
    if name == "default":
        return {"params": IMMParams().to_dict(), "provenance": {"source": "IMMParams defaults"}}
    sets = _load_sets()
    if name not in sets:
        raise ParameterError(f"unknown IMM parameter set {name!r}; shipped: {imm_set_names()}")
    return sets[name]


def imm_params(name: str = "dut") -> IMMParams:
    """The parameters of a shipped set."""
    return IMMParams.from_dict(imm_set(name)["params"])


def imm_turn_priors(name: str, graph: WalkGraph) -> dict[str, dict[str, float]]:
    """The set's turn probabilities if they were learned on ``graph`` (same map name and
    edges), else ``{}`` (uniform turns)."""
    tp = imm_set(name).get("turn_priors")
    if not tp or tp.get("map") != graph.name:
        return {}
    ids = set(graph.edge_ids)
    priors = tp.get("priors", {})
    if not set(priors) <= ids:
        return {}
    return {a: {b: float(v) for b, v in succ.items() if b in ids} for a, succ in priors.items()}


def save_imm_set(
    name: str,
    params: IMMParams,
    *,
    provenance: dict[str, Any],
    turn_priors: dict[str, Any] | None = None,
    path: str | Path | None = None,
) -> Path:
    """Add or replace a set in the shipped file (or in ``path``)."""
    p = Path(path) if path is not None else _sets_path()
    sets = json.loads(p.read_text()) if p.is_file() else {}
    entry: dict[str, Any] = {"params": params.to_dict(), "provenance": provenance}
    if turn_priors:
        entry["turn_priors"] = turn_priors
    sets[name] = entry
    tmp = p.with_suffix(".tmp")
    tmp.write_text(json.dumps(sets, indent=1, sort_keys=True) + "\n")
    tmp.replace(p)
    return p
