"""Multi-mode pedestrian prediction with online (IMM-style) mode weights.

Public API::

    from prediction import get_map
    from prediction.imm import IMMPredictor, imm_params
    pred = IMMPredictor(get_map("dut_intersection"), imm_params("dut"))
    p = pred.predict(state, horizon=50, history=past_xy)      # stateless, a short history
    tracker = pred.tracker()                                  # recursive, one pedestrian
    tracker.update([x, y]); p = tracker.predict(50)
"""

from prediction.imm.evidence import GROUPS, EvidenceState, ModeEvidence
from prediction.imm.modes import free_moments, startup_schedule
from prediction.imm.params import IMMParams
from prediction.imm.predictor import IMMPredictor, TurnPriors
from prediction.imm.sets import imm_params, imm_set, imm_set_names, imm_turn_priors, save_imm_set
from prediction.imm.tracker import PedestrianTracker, TrackerBank

__all__ = [
    "GROUPS",
    "EvidenceState",
    "ModeEvidence",
    "free_moments",
    "startup_schedule",
    "IMMParams",
    "IMMPredictor",
    "TurnPriors",
    "imm_params",
    "imm_set",
    "imm_set_names",
    "imm_turn_priors",
    "save_imm_set",
    "PedestrianTracker",
    "TrackerBank",
]
