"""The predictors by name: one table of names, descriptions and defaults.

Every command and API that builds a predictor from a name goes through this table
(:data:`PREDICTORS`): ``pedmpc evaluate`` (via :func:`prediction.evaluation.build_predictors`),
``pedmpc predict``, and the closed loop (``pedmpc scenario``, ``pedmpc demo``,
:func:`scenarios.run_episode`), whose table :data:`scenarios.predictors.CLOSED_LOOP_PREDICTORS`
is this one extended (:meth:`PredictorRegistry.extended`) with the closed-loop-only
predictors ``none`` and ``oracle`` and with ``imm`` run as one recursive tracker per
pedestrian. The closed loop extends a copy rather than registering into this table, so the
predictors offered here (and by ``pedmpc evaluate``) never depend on what was imported.

Options (:class:`PredictorOptions`) hold every default in one place. The contexts differ in one
option only, ``off_map``: the default ``"fallback"`` (constant velocity predicts a state the
predictor cannot place, so a jaywalker never breaks the closed loop); the evaluation protocol
sets ``"nearest"`` explicitly (start points off the map are predicted from the nearest strip
and counted, as in the paper); ``pedmpc predict`` sets ``"error"`` (a state off the map is
reported).

Example::

    from prediction import get_map
    from prediction.registry import PredictorOptions, make_predictor, predictor_names
    graph = get_map("paper_intersection")
    predictor_names()                      # ('lqr', 'lqr-relinearised', 'cv', 'imm', 'rl')
    lqr = make_predictor("lqr", graph, options=PredictorOptions(off_map="nearest"))
    lqr.predict([-3.5, -10.0, 1.0, 1.5708], horizon=50)
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from functools import lru_cache
from typing import Any, Literal

import numpy as np

from prediction.errors import ParameterError
from prediction.graph import WalkGraph
from prediction.model import ModelParams
from prediction.validation import check_positive, check_psd, check_shape

OffMapPolicy = Literal["fallback", "nearest", "error"]
OFF_MAP_POLICIES: tuple[str, ...] = ("fallback", "nearest", "error")
"""Values of :attr:`PredictorOptions.off_map`."""


@dataclass(frozen=True, eq=False)
class PredictorOptions:
    """Options of the predictors built by name (every default of every context).

    Attributes
    ----------
    ts : float
        Sampling time of every predictor [s].
    params : ModelParams or None
        LQR model parameters (None: the paper's, ``ModelParams(ts=ts)``); ``params.ts`` must be
        ``ts``.
    lqr_initial_cov : ndarray (4, 4) or None
        Default state covariance of the LQR predictors [m^2, m^2, (m/s)^2, rad^2] (None: one
        step of process noise, ``params.W``).
    cv_accel_noise : float
        White-noise acceleration intensity of the constant-velocity predictor (``cv`` and
        every fallback) [m^2/s^3].
    cv_initial_cov : ndarray (4, 4) or None
        Default state covariance of ``cv`` [m^2, m^2, (m/s)^2, rad^2] (None: 0.05 m, 0.1 m/s,
        5 deg std). The LQR predictors' fallback starts from the LQR's covariance instead.
    imm_set : str
        Shipped parameter set of ``imm`` (:func:`prediction.imm.imm_params`; its turn
        probabilities are used on the map they were learned on).
    off_map : {"fallback", "nearest", "error"}
        What a map-based predictor does with a state it cannot place (LQR: on no strip, or a
        heading more than 90 deg from every strip it is on; RL: state or history off its grid):
        ``"fallback"`` (default): constant velocity predicts it
        (:class:`~prediction.fallback.FallbackPredictor`, counted in ``n_fallback``);
        ``"nearest"``: the LQR predictors start from the nearest strip whose heading agrees,
        ``rl`` (which cannot) falls back to constant velocity; ``"error"``: raise
        :class:`~prediction.errors.MapError`. ``cv`` and ``imm`` predict every state.

    Raises
    ------
    ParameterError
        ``ts`` not positive, ``cv_accel_noise`` negative, ``params.ts`` not ``ts``, an unknown
        ``off_map`` (the message lists the policies), a covariance not positive semi-definite.
    InputError
        A covariance not of shape (4, 4) or not finite.
    """

    ts: float = 0.1
    params: ModelParams | None = None
    lqr_initial_cov: np.ndarray | None = None
    cv_accel_noise: float = 0.3
    cv_initial_cov: np.ndarray | None = None
    imm_set: str = "dut"
    off_map: OffMapPolicy = "fallback"

    def __post_init__(self) -> None:
        ts = check_positive("ts", self.ts)
        check_positive("cv_accel_noise", self.cv_accel_noise, allow_zero=True)
        if self.off_map not in OFF_MAP_POLICIES:
            raise ParameterError(f"off_map must be one of {OFF_MAP_POLICIES}, got {self.off_map!r}")
        if self.params is not None and abs(float(self.params.ts) - ts) > 1e-12:
            raise ParameterError(
                f"params.ts = {self.params.ts:g} s but ts = {ts:g} s: expected the same sampling time"
            )
        for name in ("lqr_initial_cov", "cv_initial_cov"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, check_psd(name, check_shape(name, value, (4, 4))))

    def lqr_params(self) -> ModelParams:
        """:attr:`params`, or the paper's at :attr:`ts`."""
        return self.params if self.params is not None else ModelParams(ts=self.ts)


Factory = Callable[[WalkGraph | None, Any], Any]


@dataclass(frozen=True)
class PredictorSpec:
    """One predictor of a :class:`PredictorRegistry`.

    Attributes
    ----------
    name : str
        Name on the command line, in tables and logs.
    description : str
        One line for help texts and docs.
    needs_map : bool
        True when it predicts on a walk graph (``graph`` must not be None).
    factory : callable
        ``factory(graph, options) -> Predictor``; ``options`` is the registry's options type.
    """

    name: str
    description: str
    needs_map: bool
    factory: Factory


class PredictorRegistry:
    """An ordered table of :class:`PredictorSpec` by name.

    Parameters
    ----------
    specs : iterable of PredictorSpec
        Names and descriptions unique.
    options_type : type
        Options passed to the factories (:class:`PredictorOptions` or a subclass); other
        options given to :meth:`make` are converted to it.
    error : type of Exception
        Raised for an unknown name or a missing map (:class:`ParameterError` here; the closed
        loop's table raises :class:`scenarios.errors.ScenarioError`).

    Raises
    ------
    ParameterError
        A duplicate name or description, or no spec.
    """

    def __init__(
        self,
        specs: Iterable[PredictorSpec],
        *,
        options_type: type[PredictorOptions] = PredictorOptions,
        error: type[Exception] = ParameterError,
    ) -> None:
        self._specs: dict[str, PredictorSpec] = {}
        for spec in specs:
            if spec.name in self._specs:
                raise ParameterError(f"predictor name {spec.name!r} is registered twice")
            self._specs[spec.name] = spec
        if not self._specs:
            raise ParameterError("a predictor registry needs at least one predictor, got none")
        descriptions = [s.description for s in self._specs.values()]
        if len(set(descriptions)) != len(descriptions):
            raise ParameterError(
                "predictor descriptions must be unique, got "
                f"{sorted(d for d in descriptions if descriptions.count(d) > 1)}"
            )
        self.options_type = options_type
        self.error = error

    @property
    def specs(self) -> tuple[PredictorSpec, ...]:
        """Every spec, in table order."""
        return tuple(self._specs.values())

    def names(self) -> tuple[str, ...]:
        """Every name, in table order."""
        return tuple(self._specs)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def spec(self, name: str) -> PredictorSpec:
        """The spec of ``name``; :attr:`error` listing the known names when there is none."""
        try:
            return self._specs[name]
        except (KeyError, TypeError):
            raise self.error(f"unknown predictor {name!r}: choose from {', '.join(self._specs)}") from None

    def help_text(self) -> str:
        """The names for a help text: ``"lqr, ..., imm or rl"``."""
        names = list(self._specs)
        return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]

    def describe(self) -> str:
        """One ``name: description`` line per predictor."""
        return "\n".join(f"{s.name}: {s.description}" for s in self._specs.values())

    def extended(
        self,
        specs: Iterable[PredictorSpec],
        *,
        options_type: type[PredictorOptions] | None = None,
        error: type[Exception] | None = None,
    ) -> PredictorRegistry:
        """A new table: this one with ``specs`` added at the end, a spec whose name is already
        here replacing that entry in place (this table is not changed)."""
        table = dict(self._specs)
        for spec in specs:
            table[spec.name] = spec
        return PredictorRegistry(
            table.values(), options_type=options_type or self.options_type, error=error or self.error
        )

    def make(self, name: str, graph: WalkGraph | None, *, options: PredictorOptions | None = None) -> Any:
        """Build predictor ``name`` on ``graph`` with ``options`` (default: the defaults).

        Raises
        ------
        ParameterError or the table's error type
            Unknown name (the message lists the known ones), or a predictor that needs a map
            given none.
        """
        spec = self.spec(name)
        if spec.needs_map and graph is None:
            free = [s.name for s in self._specs.values() if not s.needs_map]
            raise self.error(
                f"predictor {name!r} needs a map (graph); without one: {', '.join(free) or 'none'}"
            )
        return spec.factory(graph, self._options(options))

    def _options(self, options: PredictorOptions | None) -> PredictorOptions:
        if options is None:
            return self.options_type()
        if isinstance(options, self.options_type):
            return options
        if not isinstance(options, PredictorOptions):
            raise ParameterError(f"options must be PredictorOptions, got {type(options).__name__}")
        return self.options_type(**{f.name: getattr(options, f.name) for f in fields(options)})


# ---------------------------------------------------------------------------- factories
@lru_cache(maxsize=2)
def rl_baseline(graph: WalkGraph, ts: float) -> Any:
    """The RL baseline on ``graph`` at ``ts`` [s], built once per process and map (its
    ``predict`` is pure, so it is shared; the first build on a map runs value iteration,
    later ones load the value functions cached on disk)."""
    from prediction.baselines.rl import RLPredictor

    return RLPredictor(graph, ts=ts, name="rl")


def _required_map(graph: WalkGraph | None) -> WalkGraph:
    """``graph`` of a predictor that needs one (:meth:`PredictorRegistry.make` checked it)."""
    if graph is None:
        raise ParameterError("this predictor needs a map (graph), got None")
    return graph


def _lqr_factory(name: str, model: str) -> Factory:
    def build(graph: WalkGraph | None, o: PredictorOptions) -> Any:
        from prediction.fallback import with_cv_fallback
        from prediction.lqr import LQRPredictor

        lqr = LQRPredictor(
            _required_map(graph),
            o.lqr_params(),
            model=model,  # type: ignore[arg-type]
            off_map="nearest" if o.off_map == "nearest" else "error",
            initial_cov=o.lqr_initial_cov,
            name=name,
        )
        if o.off_map != "fallback":
            return lqr
        # the fallback starts from the LQR's own state covariance (the same state estimate)
        return with_cv_fallback(lqr, ts=o.ts, accel_noise=o.cv_accel_noise, initial_cov=lqr.initial_cov)

    return build


def _cv(graph: WalkGraph | None, o: PredictorOptions) -> Any:
    from prediction.baselines.constant_velocity import ConstantVelocityPredictor

    return ConstantVelocityPredictor(o.ts, o.cv_accel_noise, initial_cov=o.cv_initial_cov)


def _imm(graph: WalkGraph | None, o: PredictorOptions) -> Any:
    from prediction.imm import IMMPredictor, imm_params, imm_turn_priors

    ip = imm_params(o.imm_set)
    g = _required_map(graph)
    return IMMPredictor(
        g,
        ip if abs(ip.ts - o.ts) < 1e-12 else ip.resampled(o.ts),
        turn_priors=imm_turn_priors(o.imm_set, g),
        name="imm",
    )


def _rl(graph: WalkGraph | None, o: PredictorOptions) -> Any:
    from prediction.fallback import with_cv_fallback

    rl = rl_baseline(_required_map(graph), float(o.ts))
    if o.off_map == "error":
        return rl
    return with_cv_fallback(
        rl, ts=o.ts, accel_noise=o.cv_accel_noise, initial_cov=o.cv_initial_cov, name="rl"
    )


PREDICTORS = PredictorRegistry(
    (
        PredictorSpec(
            "lqr",
            "branching LQR on the walk graph (the paper's reference model)",
            True,
            _lqr_factory("lqr", "reference"),
        ),
        PredictorSpec(
            "lqr-relinearised",
            "branching LQR relinearised about the predicted mean "
            "at every step (the paper's comparison variant; slow)",
            True,
            _lqr_factory("lqr-relinearised", "relinearised"),
        ),
        PredictorSpec("cv", "constant velocity with white-noise acceleration (no map)", False, _cv),
        PredictorSpec(
            "imm",
            "multi-mode predictor (graph, free, standing, starting) with mode "
            "weights from the observed past (shipped parameter set imm_set)",
            True,
            _imm,
        ),
        PredictorSpec(
            "rl",
            "the paper's planning-based RL baseline (value iteration on the "
            "rasterised map, goal weights from the observed past; first build on a map "
            "takes minutes)",
            True,
            _rl,
        ),
    )
)
"""The predictors of every context (the closed loop extends it)."""


def predictor_names() -> tuple[str, ...]:
    """The names of :data:`PREDICTORS`, in table order."""
    return PREDICTORS.names()


def make_predictor(name: str, graph: WalkGraph | None, *, options: PredictorOptions | None = None) -> Any:
    """Predictor ``name`` of :data:`PREDICTORS` on ``graph`` (see :meth:`PredictorRegistry.make`).

    Raises
    ------
    ParameterError
        Unknown name (the message lists the known ones), or a predictor that needs a map given
        none.
    """
    return PREDICTORS.make(name, graph, options=options)
