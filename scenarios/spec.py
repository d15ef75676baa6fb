"""Scenario definitions: frozen dataclasses and the TOML scenario file format.

Scenario file schema (``pedmpc-scenario/1``)::

    schema = "pedmpc-scenario/1"     # required
    name = "crossing_straight"       # optional, defaults to the file stem
    description = "..."
    tags = ["crossing"]              # used to select scenarios for sweeps
    duration = 20.0                  # episode length [1, 120] [s]
    measurement_noise = 0.05         # std of the observed pedestrian position [0, 2] [m]
    random_traffic = 0.0             # optional: highway-env's random IDM cars, spawn prob./step
    sensor_range = 40.0              # optional: pedestrians seen within it [m] (see below)
    simulation_frequency = 20        # optional: highway-env rate [Hz], a multiple of 10

    [ego]
    route = "straight"               # "straight" | "left" | "right"
    start_distance = 35.0            # start this far before the turning box [m]
    speed = 8.0                      # initial speed [m/s]
    ref_speed = 8.0                  # reference speed of the planner [m/s]
    goal_distance = 20.0             # goal this far beyond the turning box on the exit [m]

    [[pedestrians]]                  # zero or more; a walker (scenarios.pedestrian_specs.WalkerSpec)
    route = ["S_w", "X_S_w", "X_S_e", "S_e"]
    start_s = 30.0
    delay = 1.0

    [[pedestrians]]                  # a given track (TrackReplaySpec)
    track_t = [0.0, 8.0]             # sample times [s]
    track_xy = [[-7.0, -12.5], [7.0, -12.5]]

    [[pedestrians]]                  # a real recorded crossing (DatasetReplaySpec, needs the data)
    dataset = "dut"                  # scenarios.replays.DATASETS
    crosswalk = "S"                  # zebra crossed: "S" | "N" | "E" | "W"
    cross_time = 5.0                 # reaches the road's centre line at this time [s]
    cross_time_std = 1.0             # its spread [s]
    # track_index = 3                # optional; default: the episode seed's track
    # flip = true                    # optional: cross in the other direction

    [[vehicles]]                     # optional cross traffic (highway-env IDM cars)
    origin = "west"                  # "west" | "east" | "north"
    destination = "east"
    longitudinal = 60.0              # start [m] along its 100 m approach
    speed = 8.0                      # [m/s]

    [expect]                         # regression expectations
    collision = false
    min_clearance = 0.3              # [m], smallest pedestrian clearance allowed
    goal_within = 12.0               # [s], goal must be reached by then
    min_speed = 6.0                  # [m/s], optional: never slower (no needless stop)
    max_decel = 5.0                  # [m/s^2], optional

Unknown keys are errors (a typo must not pass silently), and so is every value of the wrong
type (a bool is not a number, a string is not a list), not finite or out of range: each
dataclass declares its fields' checkers (:mod:`scenarios.errors`) and checks them on
construction, so a spec built in Python is held to the file's rules. The message names the
file, the table (``[ego]``, ``[[pedestrians]] #2`` counting from 1, ``[expect]``, ``(top
level)``) and the key, with what was expected and what was got. Cross-field rules: a
pedestrian's ``start_s``, ``stop_at`` and ``turn_back_at`` lie on its path and (in a file) its
delay ends within the episode, and ``sensor_range`` is at least :func:`min_sensor_range` of
the ego's top speed (a blind ego would make a met expectation meaningless).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from scenarios.errors import (
    Checker,
    Choice,
    Flag,
    Integer,
    Number,
    ScenarioError,
    Text,
    TextList,
    check_fields,
    describe,
    field_error,
)
from scenarios.geometry import ACCESS_LENGTH, walk_graph
from scenarios.pedestrians import (
    PEDESTRIAN_KEYS,
    PedestrianSpec,
    WalkerSpec,
    check_path_positions,
    pedestrian_spec,
)

SCHEMA = "pedmpc-scenario/1"
ROUTES = ("straight", "left", "right")
ARMS = ("south", "west", "north", "east")
MAX_SPEED = 15.0
"""Largest speed [m/s] of the ego and of cross-traffic cars (highway-env's ego ``v_max``)."""
SENSING_DECEL = 4.0
"""Deceleration [m/s^2] the sensing range must leave room for: a pedestrian seen at the range's
edge can be stopped for with it (the planner's default stop-line deceleration)."""
SENSING_MARGIN = 5.0
"""Range [m] beyond that stopping distance (one car length)."""


def min_sensor_range(top_speed: float) -> float:
    """Smallest meaningful sensor range [m] for an ego driving at up to ``top_speed`` [m/s]:
    its stopping distance at :data:`SENSING_DECEL` plus :data:`SENSING_MARGIN`."""
    return top_speed**2 / (2 * SENSING_DECEL) + SENSING_MARGIN


@dataclass(frozen=True)
class EgoSpec:
    """The ego car's task.

    Every field's type, finiteness and range are checked on construction (``_EGO_FIELDS``).

    Attributes
    ----------
    route : str
        ``"straight"``, ``"left"`` or ``"right"`` (approaching from the south).
    start_distance : float
        Initial distance to the turning box edge (``y = -11 m``) [m].
    speed : float
        Initial speed [m/s].
    ref_speed : float
        Planner reference speed [m/s].
    goal_distance : float
        Goal distance beyond the turning box along the exit lane [m].
    """

    route: str = "straight"
    start_distance: float = 35.0
    speed: float = 8.0
    ref_speed: float = 8.0
    goal_distance: float = 20.0

    def __post_init__(self) -> None:
        check_fields(self, "ego", _EGO_FIELDS)


_EGO_FIELDS: dict[str, Checker] = {
    "route": Choice(*ROUTES),
    "start_distance": Number(0.0, ACCESS_LENGTH, lo_open=True, hi_open=True, unit="m"),
    "speed": Number(0.0, MAX_SPEED, unit="m/s"),
    "ref_speed": Number(0.0, MAX_SPEED, lo_open=True, unit="m/s"),
    "goal_distance": Number(0.0, ACCESS_LENGTH - 10, lo_open=True, hi_open=True, unit="m"),
}
"""Type, finiteness and range of every :class:`EgoSpec` field."""


@dataclass(frozen=True)
class VehicleSpec:
    """A highway-env IDM car of the cross traffic.

    Every field's type, finiteness and range are checked on construction (``_VEHICLE_FIELDS``).

    Attributes
    ----------
    origin, destination : str
        Arms ``"south"``, ``"west"``, ``"north"``, ``"east"``.
    longitudinal : float
        Start position along the 100 m approach lane, from its outer end [m].
    speed : float
        Initial speed [m/s].
    """

    origin: str = "west"
    destination: str = "east"
    longitudinal: float = 60.0
    speed: float = 8.0

    def __post_init__(self) -> None:
        check_fields(self, "vehicle", _VEHICLE_FIELDS)
        if self.origin == self.destination:
            raise ScenarioError(f"vehicle origin and destination are both {self.origin!r}")
        if self.origin == "south":
            raise ScenarioError(
                "vehicle origin 'south' would share the ego's lane; use 'west', 'east' or 'north'"
            )


_VEHICLE_FIELDS: dict[str, Checker] = {
    "origin": Choice(*ARMS),
    "destination": Choice(*ARMS),
    "longitudinal": Number(0.0, ACCESS_LENGTH, unit="m"),
    "speed": Number(0.0, MAX_SPEED, unit="m/s"),
}
"""Type, finiteness and range of every :class:`VehicleSpec` field."""


@dataclass(frozen=True)
class Expectations:
    """Regression expectations of a scenario's closed-loop outcome.

    Every field's type, finiteness and range are checked on construction (``_EXPECT_FIELDS``).

    Attributes
    ----------
    collision : bool
        Whether a collision is expected (almost always False).
    min_clearance : float
        Smallest allowed clearance between the ego body and any pedestrian body [m].
    goal_within : float or None
        The goal must be reached within this time [s].
    min_speed : float or None
        The speed must never drop below this [m/s] (no needless stop).
    max_decel : float or None
        Largest allowed deceleration [m/s^2].
    """

    collision: bool = False
    min_clearance: float = 0.3
    goal_within: float | None = None
    min_speed: float | None = None
    max_decel: float | None = None

    def __post_init__(self) -> None:
        check_fields(self, "expect", _EXPECT_FIELDS)


_EXPECT_FIELDS: dict[str, Checker] = {
    "collision": Flag(),
    "min_clearance": Number(0.0, 10.0, unit="m"),
    "goal_within": Number(0.0, 120.0, lo_open=True, unit="s", optional=True),
    "min_speed": Number(0.0, MAX_SPEED, unit="m/s", optional=True),
    "max_decel": Number(0.0, 20.0, lo_open=True, unit="m/s^2", optional=True),
}
"""Type, finiteness and range of every :class:`Expectations` field."""


@dataclass(frozen=True)
class Scenario:
    """A closed-loop scenario (see the module docstring for the file format).

    Every field's type, finiteness and range are checked on construction
    (``_SCENARIO_FIELDS``; the nested specs check their own).

    Attributes
    ----------
    name, description : str
    tags : tuple of str
    duration : float
        Episode length [s].
    measurement_noise : float
        Std of the observed pedestrian position [m] (speed and heading noise scale with it).
    ego : EgoSpec
    pedestrians : tuple of PedestrianSpec
    vehicles : tuple of VehicleSpec
    expect : Expectations
    sensor_range : float
        Pedestrians farther than this from the ego are not observed [m]; at least
        :func:`min_sensor_range` of the ego's top speed (``speed`` or ``ref_speed``).
    simulation_frequency : int
        highway-env frames per second [Hz]; a multiple of the 10 Hz policy.
    random_traffic : float
        Probability per policy step that highway-env spawns a random IDM car at the end of an
        approach (its own traffic model; 0: only the listed ``vehicles``).
    """

    name: str = "scenario"
    description: str = ""
    tags: tuple[str, ...] = ()
    duration: float = 20.0
    measurement_noise: float = 0.0
    ego: EgoSpec = field(default_factory=EgoSpec)
    pedestrians: tuple[PedestrianSpec, ...] = ()
    vehicles: tuple[VehicleSpec, ...] = ()
    expect: Expectations = field(default_factory=Expectations)
    sensor_range: float = 40.0
    simulation_frequency: int = 20
    random_traffic: float = 0.0

    POLICY_FREQUENCY = 10  # [Hz], the MPC rate (class constant, not a field)

    def __post_init__(self) -> None:
        check_fields(self, "scenario", _SCENARIO_FIELDS)
        tables: tuple[tuple[str, type], ...] = (("ego", EgoSpec), ("expect", Expectations))
        for key, table in tables:
            if not isinstance(getattr(self, key), table):
                raise field_error("scenario", key, f"an {table.__name__}", getattr(self, key))
        arrays: tuple[tuple[str, type], ...] = (("pedestrians", PedestrianSpec), ("vehicles", VehicleSpec))
        for key, item in arrays:
            items = getattr(self, key)
            if not (isinstance(items, tuple | list) and all(isinstance(x, item) for x in items)):
                raise field_error("scenario", key, f"a tuple of {item.__name__}", items)
            object.__setattr__(self, key, tuple(items))
        if self.simulation_frequency % self.POLICY_FREQUENCY:
            raise ScenarioError(
                f"scenario '{self.name}': simulation_frequency {self.simulation_frequency} Hz must "
                f"be a multiple of the {self.POLICY_FREQUENCY} Hz policy (e.g. 10, 20, 30)"
            )
        self._check_sensing()

    def _check_sensing(self) -> None:
        """The sensor range must let the ego stop for a pedestrian it has just seen (else a
        met expectation would say nothing about the planner)."""
        top = max(self.ego.speed, self.ego.ref_speed)
        need = min_sensor_range(top)
        if self.sensor_range < need:
            raise field_error(
                "scenario",
                "sensor_range",
                f"at least {need:.1f} m (stopping distance from the ego's {top:g} m/s at "
                f"{SENSING_DECEL:g} m/s^2 plus {SENSING_MARGIN:g} m)",
                self.sensor_range,
            )

    @property
    def dt(self) -> float:
        """Policy (MPC) step [s]."""
        return 1.0 / self.POLICY_FREQUENCY

    @property
    def sim_dt(self) -> float:
        """Simulation step [s]."""
        return 1.0 / self.simulation_frequency

    def to_env_config(self) -> dict[str, Any]:
        """The highway-env configuration dictionary of this scenario (the only dict boundary)."""
        return {
            "simulation_frequency": self.simulation_frequency,
            "policy_frequency": self.POLICY_FREQUENCY,
            "duration": self.duration,
            "action": {
                "type": "ContinuousAction",
                "acceleration_range": [-5.0, 5.0],
                "steering_range": [-math.pi / 4, math.pi / 4],
                "clip": True,
            },
            "initial_vehicle_count": 0,
            "spawn_probability": float(self.random_traffic),
            "controlled_vehicles": 1,
            "destination": {"straight": "o2", "left": "o1", "right": "o3"}[self.ego.route],
            "screen_width": 600,
            "screen_height": 600,
            "scaling": 5.5,
            "centering_position": [0.5, 0.5],
            "offscreen_rendering": True,
            "pedmpc": {
                "ego_start_distance": self.ego.start_distance,
                "ego_speed": self.ego.speed,
                "vehicles": [[v.origin, v.destination, v.longitudinal, v.speed] for v in self.vehicles],
                "max_pedestrians": 16,
            },
        }


_SCENARIO_FIELDS: dict[str, Checker] = {
    "name": Text(non_empty=True),
    "description": Text(),
    "tags": TextList(),
    "duration": Number(1.0, 120.0, unit="s"),
    "measurement_noise": Number(0.0, 2.0, unit="m"),
    "sensor_range": Number(0.0, 1000.0, lo_open=True, unit="m"),
    "simulation_frequency": Integer(Scenario.POLICY_FREQUENCY, 200, unit="Hz"),
    "random_traffic": Number(0.0, 1.0, what="a probability"),
}
"""Type, finiteness and range of every top-level :class:`Scenario` field (the nested tables
are checked by their own dataclasses)."""


# --------------------------------------------------------------------------- file format
_TOP_KEYS = {
    "schema",
    "name",
    "description",
    "tags",
    "duration",
    "measurement_noise",
    "ego",
    "pedestrians",
    "vehicles",
    "expect",
    "sensor_range",
    "simulation_frequency",
    "random_traffic",
}


def _check_keys(where: str, data: dict[str, Any], allowed: set[str]) -> None:
    unknown = set(data) - allowed
    if unknown:
        raise ScenarioError(f"{where}: unknown keys {sorted(map(str, unknown))}; allowed: {sorted(allowed)}")


def _build(cls: Any, where: str, data: Any, keys: frozenset[str] | None = None) -> Any:
    """``cls(**data)`` for the table ``data`` at ``where``, whose keys must be ``keys`` (default:
    the fields of ``cls``); its errors carry ``where``."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{where} must be a table, got {describe(data)}")
    _check_keys(where, data, set(keys if keys is not None else (f.name for f in fields(cls))))
    try:
        return cls(**data)
    except ScenarioError as exc:
        raise exc.located(where) from None


def _tables(where: str, data: dict[str, Any], key: str) -> list[Any]:
    """The array of tables ``[[key]]`` (empty when absent)."""
    items = data.get(key, [])
    if not isinstance(items, list):
        raise ScenarioError(f"{where}: '{key}' must be an array of tables [[{key}]], got {describe(items)}")
    return items


def _pedestrian(where: str, data: Any, graph: Any) -> PedestrianSpec:
    """One ``[[pedestrians]]`` table (:func:`~scenarios.pedestrian_specs.pedestrian_spec`), a
    walker's route and its distances along it checked."""
    spec = _build(pedestrian_spec, where, data, PEDESTRIAN_KEYS)
    if isinstance(spec, WalkerSpec):
        try:
            check_path_positions(spec, graph)
        except ScenarioError as exc:
            raise exc.located(where) from None
    return spec


def scenario_from_dict(
    data: dict[str, Any], *, default_name: str = "scenario", source: str | None = None
) -> Scenario:
    """Build a :class:`Scenario` from a scenario-file dictionary (schema in the module doc).

    Parameters
    ----------
    data : dict
        The parsed file.
    default_name : str
        Name when the file sets none (the file stem).
    source : str, optional
        The file, named in error messages.

    Raises
    ------
    ScenarioError
        Naming the file (or scenario), the table (``[ego]``, ``[[pedestrians]] #2`` counting
        from 1, ``[expect]``, top level) and the key, with what was expected and what was got
        (:class:`scenarios.errors.ScenarioFieldError` for a field's type or value).
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"a scenario file must hold a table, got {describe(data)}")
    name = data.get("name", default_name)
    where = f"scenario file '{source}'" if source else f"scenario '{name}'"
    if data.get("schema") != SCHEMA:
        raise ScenarioError(f"{where}: 'schema' must be '{SCHEMA}', got {data.get('schema')!r}")
    _check_keys(where, data, _TOP_KEYS)
    ego = _build(EgoSpec, f"{where} [ego]", data.get("ego", {}))
    graph = walk_graph()
    peds = tuple(
        _pedestrian(f"{where} [[pedestrians]] #{i + 1}", p, graph)
        for i, p in enumerate(_tables(where, data, "pedestrians"))
    )
    vehicles = tuple(
        _build(VehicleSpec, f"{where} [[vehicles]] #{i + 1}", v)
        for i, v in enumerate(_tables(where, data, "vehicles"))
    )
    expect = _build(Expectations, f"{where} [expect]", data.get("expect", {}))
    top = {
        k: v
        for k, v in data.items()
        if k in _TOP_KEYS - {"schema", "ego", "pedestrians", "vehicles", "expect"}
    }
    top.setdefault("name", default_name)
    try:
        scenario = Scenario(ego=ego, pedestrians=peds, vehicles=vehicles, expect=expect, **top)
    except ScenarioError as exc:
        raise exc.located(f"{where} (top level)") from None
    _check_delays(where, scenario)
    return scenario


def _check_delays(where: str, scenario: Scenario) -> None:
    """Every walker of a scenario file starts within the episode (a pedestrian that never
    walks would let the expectations pass without testing anything). Checked on files only:
    a shortened copy (``dataclasses.replace(sc, duration=...)``) may cut pedestrians off."""
    for i, p in enumerate(scenario.pedestrians):
        if not isinstance(p, WalkerSpec):
            continue
        key, latest = p.latest_start
        if latest >= scenario.duration:
            raise field_error(
                "pedestrian",
                key,
                f"below the duration ({scenario.duration:g} s; the pedestrian would never start)",
                latest,
            ).located(f"{where} [[pedestrians]] #{i + 1}")


def scenario_content(scenario: Scenario) -> dict[str, Any]:
    """The scenario as plain data: every field (``dataclasses.asdict``), each pedestrian as its
    complete table (:meth:`~scenarios.pedestrian_specs.PedestrianSpec.table`, the same keys
    whatever its kind): what a content hash of the scenario should cover."""
    content = asdict(scenario)
    content["pedestrians"] = [p.table() for p in scenario.pedestrians]
    return content


def library_dir() -> Path:
    """Folder of the packaged scenario library."""
    return Path(str(resources.files("scenarios") / "library"))


def scenario_names() -> list[str]:
    """Names of the scenarios in the library (file stems), sorted."""
    return sorted(p.stem for p in library_dir().glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A library scenario by name, or a scenario file by path.

    Raises
    ------
    ScenarioError
        Unknown name, invalid TOML or an invalid scenario (with the key at fault).
    """
    key = str(name_or_path)
    path = library_dir() / f"{key}.toml"
    if not path.is_file():
        path = Path(key)
        if path.suffix != ".toml" or not path.is_file():
            raise ScenarioError(
                f"unknown scenario '{key}': library scenarios are {scenario_names()}, or give a "
                "path to a .toml scenario file"
            )
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario file '{path}' is not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"scenario file '{path}' cannot be read: {exc}") from None
    return scenario_from_dict(data, default_name=path.stem, source=str(path))


def load_library(tag: str | None = None) -> list[Scenario]:
    """Every library scenario (optionally only those carrying ``tag``)."""
    out = [load_scenario(n) for n in scenario_names()]
    return [s for s in out if tag is None or tag in s.tags]
