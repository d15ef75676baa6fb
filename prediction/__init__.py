"""pedmpc.prediction: branching LQR pedestrian prediction on a walk graph (Batkovic et al., 2018).

Public API::

    from prediction import BatchPredictor, LQRPredictor, ModelParams, get_map
    graph = get_map("paper_intersection")
    lqr = LQRPredictor(graph)
    pred = lqr.predict([-3.5, -10, 1, 1.5708], horizon=50)
    ell = pred.ellipses(0.99)          # centers, semi_axes, angles, shape_matrices per branch/step
    arr = lqr.predict_arrays([-3.5, -10, 1, 1.5708], horizon=50)  # packed, no Branch objects
    isinstance(lqr, BatchPredictor)    # True; the protocols: Predictor, BatchPredictor,
                                       # ArrayPredictor (prediction.contract)
    make_predictor("imm", graph)       # any predictor by name: predictor_names(), PREDICTORS
"""

from prediction.arrays import ArrayWorkspace, PredictionArrays
from prediction.contract import (
    ArrayPredictor,
    BatchPredictor,
    Branch,
    EllipseArrays,
    Prediction,
    Predictor,
    as_batch_predictor,
)
from prediction.errors import DataError, InputError, MapError, ParameterError, PedmpcError
from prediction.fallback import FallbackPredictor, with_cv_fallback
from prediction.gaussian import (
    chi2_quantile,
    ellipse_axes,
    gaussian_nll,
    inside_ellipse,
    mahalanobis_sq,
    shape_matrix_from_axes,
)
from prediction.graph import Edge, Location, Node, WalkGraph
from prediction.lqr import LQRPredictor, set_blas_threads
from prediction.maps import (
    HIGHWAY_GEOMETRY,
    PAPER_GEOMETRY,
    IntersectionGeometry,
    builtin_map_names,
    four_way_intersection,
    get_map,
    highway_intersection,
    load_map,
    paper_intersection,
    save_map,
)
from prediction.model import ModelParams, discretize_zoh, dlqr_gain
from prediction.registry import (
    PREDICTORS,
    PredictorOptions,
    PredictorRegistry,
    PredictorSpec,
    make_predictor,
    predictor_names,
)

__all__ = [
    "ArrayWorkspace",
    "PredictionArrays",
    "ArrayPredictor",
    "BatchPredictor",
    "Branch",
    "EllipseArrays",
    "Prediction",
    "Predictor",
    "as_batch_predictor",
    "DataError",
    "InputError",
    "MapError",
    "ParameterError",
    "PedmpcError",
    "chi2_quantile",
    "ellipse_axes",
    "gaussian_nll",
    "inside_ellipse",
    "mahalanobis_sq",
    "shape_matrix_from_axes",
    "Edge",
    "Location",
    "Node",
    "WalkGraph",
    "LQRPredictor",
    "set_blas_threads",
    "HIGHWAY_GEOMETRY",
    "PAPER_GEOMETRY",
    "IntersectionGeometry",
    "builtin_map_names",
    "four_way_intersection",
    "get_map",
    "highway_intersection",
    "load_map",
    "paper_intersection",
    "save_map",
    "ModelParams",
    "discretize_zoh",
    "dlqr_gain",
    "FallbackPredictor",
    "with_cv_fallback",
    "PREDICTORS",
    "PredictorOptions",
    "PredictorRegistry",
    "PredictorSpec",
    "make_predictor",
    "predictor_names",
]
