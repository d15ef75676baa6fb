"""pedmpc.scenarios: closed-loop intersection driving with pedestrians on highway-env.

Public API::

    from scenarios import load_scenario, run_episode
    scenario = load_scenario("crossing_straight")       # scenarios/library/*.toml
    episode = run_episode(scenario, "lqr", seed=0)      # observe -> predict -> MPC -> act
    episode.metrics                                     # collision, clearance, time to goal, ...
    episode.timing                                      # wall/CPU time per phase of the loop
    episode_tracks(scenario, seed)                      # the episode's true pedestrian tracks
    WalkerSpec(route=("S_w", "X_S_w", "X_S_e", "S_e"))  # a pedestrian (or TrackReplaySpec, ...)
    CLOSED_LOOP_PREDICTORS.describe()                   # the predictor names run_episode takes
    episode.save("out/ep.npz"); load_episode("out/ep.npz")

    from scenarios.render import write_animation, summary_plot  # GIF/MP4 (matplotlib, headless)
    from scenarios.replays import replay_candidates         # real DUT crossings to replay
    from scenarios.yield_reference import yield_reference   # time bound of a yielding car
    from scenarios.env import make_env                      # the gymnasium env (highway-env)

Importing this package imports neither highway-env/pygame nor matplotlib.
"""

from scenarios.closed_loop import (
    Episode,
    EpisodeMetrics,
    check_expectations,
    default_planner,
    ego_route,
    episode_tracks,
    load_episode,
    run_episode,
)
from scenarios.errors import ScenarioError
from scenarios.geometry import SCENARIO_GEOMETRY, road_layout, walk_graph
from scenarios.pedestrians import (
    DatasetReplaySpec,
    PedestrianSpec,
    PedestrianTracks,
    TrackReplaySpec,
    WalkerSpec,
    pedestrian_spec,
    spawn_pedestrians,
)
from scenarios.predictors import (
    CLOSED_LOOP_PREDICTORS,
    PREDICTOR_NAMES,
    ClosedLoopOptions,
    OraclePredictor,
    StaticPredictor,
    TrackingPredictor,
    make_predictor,
    vehicle_prediction,
)
from scenarios.routes import intersection_paths
from scenarios.spec import (
    EgoSpec,
    Expectations,
    Scenario,
    VehicleSpec,
    load_library,
    load_scenario,
    scenario_from_dict,
    scenario_names,
)

__all__ = [
    "intersection_paths",
    "Episode",
    "EpisodeMetrics",
    "check_expectations",
    "default_planner",
    "ego_route",
    "episode_tracks",
    "load_episode",
    "run_episode",
    "ScenarioError",
    "SCENARIO_GEOMETRY",
    "road_layout",
    "walk_graph",
    "DatasetReplaySpec",
    "PedestrianSpec",
    "PedestrianTracks",
    "TrackReplaySpec",
    "WalkerSpec",
    "pedestrian_spec",
    "spawn_pedestrians",
    "CLOSED_LOOP_PREDICTORS",
    "PREDICTOR_NAMES",
    "ClosedLoopOptions",
    "OraclePredictor",
    "StaticPredictor",
    "TrackingPredictor",
    "make_predictor",
    "vehicle_prediction",
    "EgoSpec",
    "Expectations",
    "Scenario",
    "VehicleSpec",
    "load_library",
    "load_scenario",
    "scenario_from_dict",
    "scenario_names",
]
