"""Evaluation of pedestrian predictors on real data.

Public API::

    from prediction.evaluation import load_dut, evaluate, build_predictors, EvaluationConfig
    from prediction.maps import get_map
    graph = get_map("dut_intersection")            # DUT map, frame of clip 01 (y down)
    tracks = load_dut()                            # 769 aligned tracks at ts = 0.1 s
    tracks, report = load_generic_csv_with_report("my_tracks.csv")  # + what was dropped, why
    res = evaluate(tracks, build_predictors(["lqr", "cv"], graph), graph=graph)
    print(res.to_markdown(mode="pruned", subset="road_crossing"))
    constant_velocity_benchmark()                  # ETH/UCY check: mean ADE/FDE 0.40 / 0.83 m
    identified_params("dut")                       # LQR ModelParams identified on DUT

Modules: :mod:`.datasets` (loaders, :class:`Track`), :mod:`.metrics` (the paper's eqs. 6-10,
pruning, ADE/FDE, NLL, coverage), :mod:`.runner` (start points, scoring, predictors),
:mod:`.identification` (fit, cross-validation, shipped parameter sets), :mod:`.figures` and
:mod:`.report` (plots).
"""

from prediction.evaluation.datasets import (
    DroppedRows,
    DroppedTracks,
    LoadReport,
    Track,
    data_root,
    eth_ucy_windows,
    load_citr,
    load_dataset,
    load_dut,
    load_eth_ucy,
    load_generic_csv,
    load_generic_csv_with_report,
    load_vru,
    make_track,
)
from prediction.evaluation.identification import (
    IdentifiedSet,
    cross_validate,
    fit,
    identified_params,
    identified_set,
)
from prediction.evaluation.metrics import (
    MODES,
    HorizonScore,
    ade_fde,
    coverage,
    delta_frobenius,
    delta_lambda,
    gaussian_mixture_nll,
    l2_error,
    mean_error,
    mean_euclidean_error,
    measured_covariance,
    prediction_errors,
    prune_to_track,
    score_horizon,
)
from prediction.evaluation.runner import (
    DEFAULT_MAX_OFF_MAP_M,
    EvaluationConfig,
    EvaluationResult,
    StartPointReport,
    build_predictors,
    constant_velocity_benchmark,
    evaluate,
    map_distance,
    select_start_points,
    start_points,
)

__all__ = [
    "DroppedRows",
    "DroppedTracks",
    "LoadReport",
    "Track",
    "data_root",
    "eth_ucy_windows",
    "load_citr",
    "load_dataset",
    "load_dut",
    "load_eth_ucy",
    "load_generic_csv",
    "load_generic_csv_with_report",
    "load_vru",
    "make_track",
    "IdentifiedSet",
    "cross_validate",
    "fit",
    "identified_params",
    "identified_set",
    "MODES",
    "HorizonScore",
    "ade_fde",
    "coverage",
    "delta_frobenius",
    "delta_lambda",
    "gaussian_mixture_nll",
    "l2_error",
    "mean_error",
    "mean_euclidean_error",
    "measured_covariance",
    "prediction_errors",
    "prune_to_track",
    "score_horizon",
    "DEFAULT_MAX_OFF_MAP_M",
    "EvaluationConfig",
    "EvaluationResult",
    "StartPointReport",
    "build_predictors",
    "constant_velocity_benchmark",
    "evaluate",
    "map_distance",
    "select_start_points",
    "start_points",
]
