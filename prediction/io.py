"""JSON export of predictions (schema ``pedmpc-prediction/1``).

Schema::

    {"schema": "pedmpc-prediction/1", "predictor": str, "ts": float [s], "horizon": int,
     "confidence": float, "state": [x, y, v, theta],
     "branches": [{"edges": [str], "switch_steps": [int], "weight": float,
                   "mode": "" | "graph" | "free" | "stand" | "start" (optional on input),
                   "means": [[x, y, v, theta]] * (H+1),
                   "covs": [[[4x4]]] * (H+1),
                   "ellipses": {"centers": [[x, y]], "semi_axes": [[a, b]] [m],
                                "angles": [rad], "shape_matrices": [[[2x2]]]}}]}
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from prediction.contract import Branch, Prediction

SCHEMA = "pedmpc-prediction/1"


def prediction_to_dict(pred: Prediction, *, confidence: float = 0.99, predictor: str = "") -> dict[str, Any]:
    """A JSON-serialisable dictionary of a prediction and its ``confidence`` ellipses."""
    ell = pred.ellipses(confidence)
    return {
        "schema": SCHEMA,
        "predictor": predictor,
        "ts": pred.ts,
        "horizon": pred.horizon,
        "confidence": confidence,
        "state": pred.branches[0].means[0].tolist(),
        "branches": [
            {
                "edges": list(b.edges),
                "switch_steps": [int(k) for k in b.switch_steps],
                "weight": float(b.weight),
                "mode": b.mode,
                "means": b.means.tolist(),
                "covs": b.covs.tolist(),
                "ellipses": {
                    "centers": ell.centers[i].tolist(),
                    "semi_axes": ell.semi_axes[i].tolist(),
                    "angles": ell.angles[i].tolist(),
                    "shape_matrices": ell.shape_matrices[i].tolist(),
                },
            }
            for i, b in enumerate(pred.branches)
        ],
    }


def prediction_from_dict(data: dict[str, Any]) -> Prediction:
    """Inverse of :func:`prediction_to_dict` (ellipses are recomputed on demand)."""
    branches = tuple(
        Branch(
            tuple(b["edges"]),
            np.array(b["means"]),
            np.array(b["covs"]),
            tuple(b["switch_steps"]),
            float(b["weight"]),
            mode=str(b.get("mode", "")),
        )
        for b in data["branches"]
    )
    return Prediction(float(data["ts"]), int(data["horizon"]), branches)


def save_prediction_json(pred: Prediction, path: str | Path, **kwargs: Any) -> Path:
    """Write :func:`prediction_to_dict` to ``path``."""
    p = Path(path)
    p.write_text(json.dumps(prediction_to_dict(pred, **kwargs)))
    return p
