"""The objective decision problem: a decision every N minutes, an observation that holds
what the day's objective depends on, and the start limit as an action mask.

The paper's POMDP (:mod:`simulator.problem`) decides every minute and observes the run
times of the last 24 h. This one (observation version :data:`OBSERVATION_VERSION`)
decides at the minutes :math:`t_j = j N` of the operating day (N = ``decision_minutes``,
15 by default: 96 decisions a day); the action chosen at :math:`t_j` runs for the N
minutes up to :math:`t_{j+1}`. Its observation at :math:`t_j`, each feature min–max
normalised to [0, 1] and clipped as in :func:`simulator.problem.normalise`:

==============================  =========  ===============================================
feature                         unit       value at decision minute t
==============================  =========  ===============================================
``tank_level``                  m          level at the start of minute t
``demand``                      m³/h       demand of minute t
``demand_so_far``               m³         :math:`\\sum_{k<t} q_k \\, Δt / 3600`, today
``expected_remaining_demand``   m³         the demand model's expectation of
                                           :math:`\\sum_{k \\ge t} q_k \\, Δt / 3600`
                                           (:func:`simulator.demand.expected_demand_m3h`)
``running_<pump>``              0/1        the pump ran in minute t − 1 (one-hot)
``started_<pump>``              0/1        the pump started at a minute k < t today: it ran
                                           at k and not at k − 1 (a pump running over
                                           midnight has not started today)
``time_of_day``                 min        t (0–1439)
``minutes_left``                min        1440 − t
``month``                       —          1–12
``quality_flag``                0/1        a start level of minute k ≤ t today was below
                                           the quality level (5 m)
``above_band`` (version 3)      m          :math:`\\max(0, h_t - h_{high})`, clipped at 1 m
``below_band`` (version 3)      m          :math:`\\max(0, h_{low} - h_t)`, clipped at 1 m
==============================  =========  ===============================================

Version 2 (the default) has the first 16 rows; version 3 adds the height above and below
the objective's band :math:`[h_{low}, h_{high}]` (``band_m``, the levels outside which
every minute pays the band penalty, :mod:`simulator.objective`). The level alone carries
the same information, but a network fitted mostly on states inside the band extrapolates
the value there (more water is worth more) beyond it; the two ramps give it the kink of
the penalty as an input.

The policy reads the stack of the last ``stack`` decision observations of the day (the
last hour at 15 min), padded at the day's start with its first one.

**Start mask.** Each pump starts at most once a day (asset protection, and the optimum's
rule, :mod:`policies.optimum`): at a decision, pump i may be chosen only if it is running
(it continues) or has not started today; NOP is always allowed
(:func:`allowed_actions`). Learners apply it in their targets and when acting, and the
shield applies it to what it substitutes.

:func:`day_decisions` computes every decision's observation of whole days at once (data
sets, collected days); :class:`DecisionTracker` gives the same numbers one minute at a
time for a batch of episodes, from the minute observations of the environment (the
evaluation's view), to float32 rounding of the decoded minute observation (tested).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from simulator.choices import OBSERVATION_VERSION, OBSERVATION_VERSIONS
from simulator.constraints import OperatingLimits
from simulator.demand import DemandConfig, expected_demand_m3h
from simulator.errors import InputError, known_fields
from simulator.network import NOP, PlantLayout
from simulator.problem import (
    ProblemConfig,
    _normalise,
    _reference_actions,
    _reference_level_bounds,
)

__all__ = [
    "OBSERVATION_VERSION",
    "OBSERVATION_VERSIONS",
    "DayDecisions",
    "DecisionConfig",
    "DecisionTracker",
    "MinuteView",
    "allowed_actions",
    "day_decisions",
]


_MINUTES_PER_DAY = 1440
#: The band distances version 3 can observe, in their order.
BAND_SIDES: tuple[str, ...] = ("above", "below")


@dataclass(frozen=True)
class DecisionConfig:
    """The decision problem: interval, stack, discount, normalisation bounds.

    Parameters
    ----------
    decision_minutes
        N: minutes between decisions (15); must divide the day. The action chosen at a
        decision runs until the next.
    stack
        Decision observations per policy input, oldest first (4: the last hour at 15 min).
    gamma
        Discount per minute within the day (1: none; the time of day is observed, and the
        day ends at midnight). A decision's reward is :math:`\\sum_{i<N} γ^i r_{t+i}` and
        its successor is discounted by :math:`γ^N` (semi-MDP).
    step_seconds
        Δt of the minute steps (60 s).
    level_bounds_m, demand_bounds_m3h, volume_bounds_m3, month_bounds
        Normalisation bounds of the level (m), the demand (m³/h), the two day volumes (m³)
        and the month.
    actions
        NOP and the pumps, in action order.
    limits
        Operating limits; the quality flag uses ``quality_level_m``.
    demand
        The demand model whose expectation gives ``expected_remaining_demand``.
    version
        The observation version, one of :data:`OBSERVATION_VERSIONS` (default
        :data:`OBSERVATION_VERSION`); artifacts of another are refused.
    band_m
        (low, high) m: the objective's band, whose distances version 3 observes; required
        by version 3, unused by version 2. Set it from the objective
        (:attr:`simulator.objective.ObjectiveConfig.band_m`) that the transitions use.
    band_sides
        Which of version 3's distances are observed: ``above`` (``above_band``),
        ``below`` (``below_band``) or both (the default), in that order.
    """

    decision_minutes: int = 15
    stack: int = 4
    gamma: float = 1.0
    step_seconds: int = 60
    level_bounds_m: tuple[float, float] = field(default_factory=_reference_level_bounds)
    demand_bounds_m3h: tuple[float, float] = (0.0, 2500.0)
    volume_bounds_m3: tuple[float, float] = (0.0, 40_000.0)
    month_bounds: tuple[float, float] = (1.0, 12.0)
    actions: tuple[str, ...] = field(default_factory=_reference_actions)
    limits: OperatingLimits = field(default_factory=OperatingLimits)
    demand: DemandConfig = field(default_factory=DemandConfig)
    version: int = OBSERVATION_VERSION
    band_m: tuple[float, float] | None = None
    band_sides: tuple[str, ...] = BAND_SIDES

    def __post_init__(self) -> None:
        for name in ("decision_minutes", "stack", "step_seconds"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"decision {name} is {value!r}: it must be a positive integer")
        if 86_400 % self.step_seconds:
            raise InputError(f"decision step of {self.step_seconds} s does not divide a day")
        if (self.decision_minutes * 60) % self.step_seconds or (
            _MINUTES_PER_DAY % self.decision_minutes
        ):
            raise InputError(
                f"--decision-minutes {self.decision_minutes}: it must divide the day (1440 "
                f"min) and be a whole number of {self.step_seconds} s steps"
            )
        if not 0.0 < self.gamma <= 1.0:
            raise InputError(f"decision gamma is {self.gamma!r}: it must lie in (0, 1]")
        for name in ("level_bounds_m", "demand_bounds_m3h", "volume_bounds_m3", "month_bounds"):
            bounds = getattr(self, name)
            if len(bounds) != 2 or not float(bounds[1]) > float(bounds[0]):
                raise InputError(f"decision {name} is {bounds!r}: expected (low, high), high > low")
        if len(self.actions) < 2 or self.actions[0] != NOP:
            raise InputError(f"decision actions {self.actions!r}: expected {NOP!r} and pumps")
        _check_version(self.version)
        if self.band_m is not None:
            band = tuple(float(v) for v in self.band_m)
            if len(band) != 2 or not (np.isfinite(band).all() and band[0] < band[1]):
                raise InputError(f"decision band_m is {self.band_m!r}: expected (low, high) m")
            object.__setattr__(self, "band_m", band)
        elif self.version >= 3:
            raise InputError(
                f"decision observation version {self.version} observes the band: give band_m"
            )
        sides = tuple(self.band_sides)
        if not sides or len(set(sides)) != len(sides) or not set(sides) <= set(BAND_SIDES):
            raise InputError(
                f"decision band_sides {self.band_sides!r}: give one or both of "
                f"{', '.join(BAND_SIDES)}"
            )
        object.__setattr__(self, "band_sides", tuple(s for s in BAND_SIDES if s in sides))

    # ------------------------------------------------------------------ derived
    @property
    def n_actions(self) -> int:
        """NOP and the pumps (5)."""
        return len(self.actions)

    @property
    def pump_names(self) -> tuple[str, ...]:
        """The pumps, in action order."""
        return self.actions[1:]

    @property
    def steps_per_decision(self) -> int:
        """Minute steps between decisions (15)."""
        return self.decision_minutes * 60 // self.step_seconds

    @property
    def steps_per_day(self) -> int:
        """Steps of an operating day (1,440)."""
        return 86_400 // self.step_seconds

    @property
    def decisions_per_day(self) -> int:
        """Decisions of an operating day (96)."""
        return self.steps_per_day // self.steps_per_decision

    @property
    def feature_names(self) -> tuple[str, ...]:
        """The observation's features, in order (16 for four pumps)."""
        return (
            "tank_level",
            "demand",
            "demand_so_far",
            "expected_remaining_demand",
            *(f"running_{p}" for p in self.pump_names),
            *(f"started_{p}" for p in self.pump_names),
            "time_of_day",
            "minutes_left",
            "month",
            "quality_flag",
            *(f"{side}_band" for side in self.observed_band_sides),
        )

    @property
    def n_features(self) -> int:
        """Length of one decision observation: 8 + 2 × pumps (16), 2 more in version 3."""
        return 8 + 2 * len(self.pump_names) + len(self.observed_band_sides)

    @property
    def observed_band_sides(self) -> tuple[str, ...]:
        """The band distances in the observation: :attr:`band_sides` in version 3, none
        in version 2."""
        return self.band_sides if self.version >= 3 else ()

    @property
    def feature_bounds(self) -> tuple[tuple[float, float], ...]:
        """(low, high) of every feature, raw units, in :attr:`feature_names` order."""
        pumps = len(self.pump_names)
        return (
            self.level_bounds_m,
            self.demand_bounds_m3h,
            self.volume_bounds_m3,
            self.volume_bounds_m3,
            *((0.0, 1.0),) * (2 * pumps),
            (0.0, float(_MINUTES_PER_DAY - 1)),
            (0.0, float(_MINUTES_PER_DAY)),
            self.month_bounds,
            (0.0, 1.0),
            *((0.0, 1.0) for _ in self.observed_band_sides),
        )

    @property
    def step_discount(self) -> float:
        """:math:`γ^N`: the discount of a decision's successor."""
        return float(self.gamma**self.steps_per_decision)

    def for_layout(self, layout: PlantLayout) -> DecisionConfig:
        """This configuration for another network: its pumps and tank level range."""
        return replace(
            self,
            actions=layout.actions,
            level_bounds_m=(layout.tank_min_level_m, layout.tank_max_level_m),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON) of the configuration."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DecisionConfig:
        """The configuration written by :meth:`to_dict`."""
        values = known_fields(cls, data, "decision configuration")
        _check_version(values.get("version", OBSERVATION_VERSION))
        for name, value in values.items():
            if isinstance(value, list):
                values[name] = tuple(value)
        if "limits" in values:
            values["limits"] = OperatingLimits(**dict(values["limits"]))
        if "demand" in values:
            demand = dict(values["demand"])
            demand["blend"] = tuple(tuple(pair) for pair in demand.get("blend", ()))
            values["demand"] = DemandConfig(**demand)
        return cls(**values)


def _check_version(version: object) -> None:
    if version not in OBSERVATION_VERSIONS:
        readable = " and ".join(str(v) for v in OBSERVATION_VERSIONS)
        raise InputError(
            f"decision observation version {version!r}: this pumpsched reads versions "
            f"{readable}; retrain the policy"
        )


def _band_distances(config: DecisionConfig, level_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(..., sides)`` m: :math:`\\max(0, h - h_{high})` (above) and
    :math:`\\max(0, h_{low} - h)` (below), the sides :attr:`DecisionConfig.band_sides`."""
    assert config.band_m is not None
    low, high = config.band_m
    side = {"above": lambda: level_m - high, "below": lambda: low - level_m}
    return np.stack([np.maximum(side[s](), 0.0) for s in config.observed_band_sides], axis=-1)


def _bounds(config: DecisionConfig) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    bounds = np.asarray(config.feature_bounds, dtype=np.float64)
    return bounds[:, 0].copy(), bounds[:, 1] - bounds[:, 0]


def allowed_actions(running: ArrayLike, started: ArrayLike, n_actions: int) -> NDArray[np.bool_]:
    """The start mask ``(..., n_actions)``: NOP, the running pump, and pumps not started today.

    Parameters
    ----------
    running
        ``(...)`` the action of the minute before the decision (0 = NOP).
    started
        ``(..., n_pumps)`` booleans: the pump started today before the decision.
    """
    run = np.asarray(running, dtype=np.int64)
    done = np.asarray(started, dtype=bool)
    mask = np.ones((*run.shape, n_actions), dtype=bool)
    mask[..., 1:] = ~done
    continuing = run[..., None] == np.arange(n_actions)
    result: NDArray[np.bool_] = mask | continuing
    return result


# ---------------------------------------------------------------------- whole days
@dataclass(frozen=True)
class DayDecisions:
    """The decisions of D whole days (J = decisions per day, F features, A actions).

    Attributes
    ----------
    observations
        ``(D, J, F)`` float32 decision observations in [0, 1].
    mask
        ``(D, J, A)`` the start mask at each decision.
    minutes
        ``(J,)`` the step index of each decision within the day.
    """

    observations: NDArray[np.float32]
    mask: NDArray[np.bool_]
    minutes: NDArray[np.int64]

    def stack_index(self, stack: int) -> NDArray[np.int64]:
        """``(J, stack)`` decision indices of each decision's stack, padded at the day's start."""
        j = np.arange(self.observations.shape[1], dtype=np.int64)
        offsets = np.arange(stack - 1, -1, -1, dtype=np.int64)
        result: NDArray[np.int64] = np.maximum(j[:, None] - offsets[None, :], 0)
        return result


def _month_of(dates: pd.DatetimeIndex) -> NDArray[np.float64]:
    """``(D,)`` the month (1–12) of each date, as floats; a few dates without pandas'
    field machinery (a recommendation's one day)."""
    if len(dates) <= 8:
        return np.array([stamp.month for stamp in dates], dtype=np.float64)
    result: NDArray[np.float64] = dates.month.to_numpy(dtype=np.float64)
    return result


#: The dates of no episode (an index is immutable: shared).
_NO_DATES = pd.DatetimeIndex([]).normalize()

#: Days whose expected remaining demand :class:`DecisionTracker` keeps once computed (11.5
#: kB each at 1-min steps): the few days a service is asked about, not evaluation years.
REMAINING_CACHE_DAYS = 512


def _remaining_m3(
    dates: pd.DatetimeIndex, step_seconds: int, demand: DemandConfig
) -> NDArray[np.float64]:
    """``(D, steps)`` the demand model's expected demand (m³) from each step of each of
    ``dates`` to the day's end: ``expected_remaining_demand`` of the module doc."""
    expected = expected_demand_m3h(dates, step_seconds, demand) * (step_seconds / 3600.0)
    result: NDArray[np.float64] = np.cumsum(expected[:, ::-1], axis=1)[:, ::-1]
    return result


@functools.lru_cache(maxsize=REMAINING_CACHE_DAYS)
def _remaining_of_day(
    date: pd.Timestamp, step_seconds: int, demand: DemandConfig
) -> NDArray[np.float64]:
    """``(steps,)`` :func:`_remaining_m3` of the single day ``date`` (00:00), computed once
    per (date, step, demand model) and read-only. A pure function of its arguments, so the
    cache never holds a stale row."""
    row = np.ascontiguousarray(_remaining_m3(pd.DatetimeIndex([date]), step_seconds, demand)[0])
    row.flags.writeable = False
    return row


def _remaining_rows(
    dates: pd.DatetimeIndex, step_seconds: int, demand: DemandConfig
) -> NDArray[np.float64]:
    """``(D, steps)`` :func:`_remaining_m3` of ``dates`` as a new array: one day (a
    recommendation, a schedule) from :func:`_remaining_of_day`, computed as before for that
    day alone; several days (an evaluation's batch) computed together, as before."""
    if len(dates) == 0:
        return np.zeros((0, 86_400 // step_seconds))
    if len(dates) == 1:
        return _remaining_of_day(dates[0], step_seconds, demand)[None, :].copy()
    return _remaining_m3(dates, step_seconds, demand)


def day_decisions(
    dates: Sequence[pd.Timestamp] | pd.DatetimeIndex,
    level_m: ArrayLike,
    demand_m3h: ArrayLike,
    action: ArrayLike,
    previous_action: ArrayLike,
    config: DecisionConfig | None = None,
) -> DayDecisions:
    """Every decision observation and mask of D whole days at once (module doc).

    Parameters
    ----------
    dates
        ``(D,)`` the days (00:00).
    level_m, demand_m3h, action
        ``(D, T)`` start level (m), demand (m³/h) and action index of every step.
    previous_action
        ``(D,)`` the action of the minute before each day's 00:00 (0 if unknown).
    config
        The decision problem (default :class:`DecisionConfig`).
    """
    config = config or DecisionConfig()
    days = pd.DatetimeIndex(list(dates)).normalize()
    level = np.asarray(level_m, dtype=np.float64)
    demand = np.asarray(demand_m3h, dtype=np.float64)
    acts = np.asarray(action, dtype=np.int64)
    previous = np.asarray(previous_action, dtype=np.int64).reshape(-1)
    n_days, steps = len(days), config.steps_per_day
    for name, array in (("level_m", level), ("demand_m3h", demand), ("action", acts)):
        if array.shape != (n_days, steps):
            raise InputError(f"{name} has shape {array.shape}: expected ({n_days}, {steps})")
    if previous.shape != (n_days,):
        raise InputError(f"previous_action has shape {previous.shape}: expected ({n_days},)")
    if acts.size and (acts.min() < 0 or acts.max() >= config.n_actions):
        raise InputError(f"actions must be indices 0..{config.n_actions - 1}")
    pumps = config.n_actions - 1
    hours = config.step_seconds / 3600.0
    before = np.concatenate((previous[:, None], acts[:, :-1]), axis=1)  # a_{t-1}
    pump_ids = np.arange(1, pumps + 1)
    starts = (acts[:, :, None] == pump_ids) & (before[:, :, None] != pump_ids)  # (D, T, P)
    started = np.zeros_like(starts)
    started[:, 1:] = np.logical_or.accumulate(starts, axis=1)[:, :-1]  # started before t
    quality = np.logical_or.accumulate(level < config.limits.quality_level_m, axis=1)
    so_far = np.zeros((n_days, steps))
    so_far[:, 1:] = np.cumsum(demand * hours, axis=1)[:, :-1]
    expected = expected_demand_m3h(days, config.step_seconds, config.demand) * hours
    remaining = np.cumsum(expected[:, ::-1], axis=1)[:, ::-1]

    minutes = np.arange(0, steps, config.steps_per_decision, dtype=np.int64)
    raw = np.empty((n_days, len(minutes), config.n_features), dtype=np.float64)
    raw[..., 0] = level[:, minutes]
    raw[..., 1] = demand[:, minutes]
    raw[..., 2] = so_far[:, minutes]
    raw[..., 3] = remaining[:, minutes]
    running = before[:, minutes]
    raw[..., 4 : 4 + pumps] = running[..., None] == pump_ids
    raw[..., 4 + pumps : 4 + 2 * pumps] = started[:, minutes]
    minute_of_day = minutes * config.step_seconds / 60.0
    raw[..., 4 + 2 * pumps] = minute_of_day
    raw[..., 5 + 2 * pumps] = _MINUTES_PER_DAY - minute_of_day
    raw[..., 6 + 2 * pumps] = _month_of(days)[:, None]
    raw[..., 7 + 2 * pumps] = quality[:, minutes]
    if config.observed_band_sides:
        raw[..., 8 + 2 * pumps :] = _band_distances(config, raw[..., 0])
    low, span = _bounds(config)
    observations = _normalise(raw, low, span)
    mask = allowed_actions(running, started[:, minutes], config.n_actions)
    return DayDecisions(observations, mask, minutes)


# ---------------------------------------------------------------------- step by step
class DecisionTracker:
    """The decision observations of B episodes, one minute at a time.

    Per minute, :meth:`observe` takes each episode's start level (m), demand (m³/h), the
    action of the minute before and the minute of the day, all as the environment's minute
    observation gives them; at a decision minute (:meth:`is_decision`) :meth:`stack`
    and :meth:`mask` give what the policy decides on. :meth:`start_days` begins B new
    episodes at 00:00 of their dates (a day seen at its first minute later than 00:00
    counts what it sees from then on).
    """

    def __init__(self, config: DecisionConfig | None = None) -> None:
        self.config = config or DecisionConfig()
        self._low, self._span = _bounds(self.config)
        self._hours = self.config.step_seconds / 3600.0
        self.start_days([])

    def start_days(self, dates: Sequence[Any]) -> None:
        """Begin ``len(dates)`` episodes at 00:00 of ``dates``."""
        c = self.config
        if len(dates):
            self._dates = pd.DatetimeIndex([pd.Timestamp(d) for d in dates]).normalize()
        else:  # an agent made or emptied: no pandas work
            self._dates = _NO_DATES
        batch = len(self._dates)
        pumps = c.n_actions - 1
        self._remaining = _remaining_rows(self._dates, c.step_seconds, c.demand)
        self._month = _month_of(self._dates)
        self._so_far = np.zeros(batch)
        self._started = np.zeros((batch, pumps), dtype=bool)
        self._quality = np.zeros(batch, dtype=bool)
        self._last_step = np.full(batch, -1, dtype=np.int64)
        self._previous_before = np.zeros(batch, dtype=np.int64)
        self._running = np.zeros(batch, dtype=np.int64)
        self._stack = np.zeros((batch, c.stack, c.n_features), dtype=np.float32)
        self._fresh = np.ones(batch, dtype=bool)
        self._row = np.zeros((batch, c.n_features), dtype=np.float32)

    @property
    def batch(self) -> int:
        """Episodes tracked."""
        return len(self._dates)

    def resume(
        self,
        b: int,
        step_of_day: int,
        previous_action: int,
        started: ArrayLike,
        demand_so_far_m3: float,
        quality_met: bool,
    ) -> None:
        """Put episode ``b`` where a day stands before its step ``step_of_day`` (a plant met
        mid-day: a recommendation, a schedule from now): the action of the step before, the
        pumps started today, the demand delivered since 00:00 (m³) and the quality flag.
        The next :meth:`observe` of ``b`` must be that step."""
        c = self.config
        if not 0 < step_of_day < c.steps_per_day:
            raise InputError(f"resume at step {step_of_day}: give a step of the day after 00:00")
        flags = np.asarray(started, dtype=bool).reshape(-1)
        if flags.shape != (c.n_actions - 1,):
            raise InputError(f"resume: {flags.size} started flags for {c.n_actions - 1} pumps")
        self._last_step[b] = step_of_day - 1
        self._previous_before[b] = int(previous_action)
        self._started[b] = flags
        self._so_far[b] = float(demand_so_far_m3)
        self._quality[b] = bool(quality_met)
        self._fresh[b] = True

    def observe(
        self,
        level_m: ArrayLike,
        demand_m3h: ArrayLike,
        previous_action: ArrayLike,
        step_of_day: ArrayLike,
    ) -> None:
        """Take the current minute of every episode (B values each).

        ``previous_action`` is the action of the minute before; ``step_of_day`` the
        minute's index in the day (0–1439). A step index lower than the last one seen
        starts the next day of that episode (multi-day rollouts).
        """
        c = self.config
        level = np.asarray(level_m, dtype=np.float64).reshape(-1)
        demand = np.asarray(demand_m3h, dtype=np.float64).reshape(-1)
        previous = np.asarray(previous_action, dtype=np.int64).reshape(-1)
        step = np.asarray(step_of_day, dtype=np.int64).reshape(-1)
        if not len(level) == len(demand) == len(previous) == len(step) == self.batch:
            raise InputError(
                f"decision tracker: {self.batch} episodes started, got {len(level)} values: "
                "call start_days first"
            )
        new_day = step <= self._last_step
        if new_day.any():
            self._dates = self._dates.where(~new_day, self._dates + pd.Timedelta(days=1))
            self._remaining[new_day] = _remaining_rows(
                self._dates[new_day], c.step_seconds, c.demand
            )
            self._month = _month_of(self._dates)
        fresh_day = new_day | (self._last_step < 0)
        # a new day: nothing started, quality not yet met, nothing delivered
        self._so_far[fresh_day] = 0.0
        self._started[fresh_day] = False
        self._quality[fresh_day] = False
        self._fresh[fresh_day] = True
        # a day met mid-way: the pump found running counts as started now (as the optimum)
        self._previous_before[fresh_day] = np.where(step[fresh_day] == 0, previous[fresh_day], 0)
        pumps = np.arange(1, c.n_actions)
        start = (previous[:, None] == pumps) & (self._previous_before[:, None] != pumps)
        self._started |= start
        self._quality |= level < c.limits.quality_level_m
        self._running = previous
        self._previous_before = previous
        self._last_step = step
        n = len(pumps)
        raw = np.empty((self.batch, c.n_features), dtype=np.float64)
        raw[:, 0] = level
        raw[:, 1] = demand
        raw[:, 2] = self._so_far
        raw[:, 3] = self._remaining[np.arange(self.batch), np.minimum(step, c.steps_per_day - 1)]
        raw[:, 4 : 4 + n] = previous[:, None] == pumps
        raw[:, 4 + n : 4 + 2 * n] = self._started
        minute = step * c.step_seconds / 60.0
        raw[:, 4 + 2 * n] = minute
        raw[:, 5 + 2 * n] = _MINUTES_PER_DAY - minute
        raw[:, 6 + 2 * n] = self._month
        raw[:, 7 + 2 * n] = self._quality
        if c.observed_band_sides:
            raw[:, 8 + 2 * n :] = _band_distances(c, level)
        self._row = _normalise(raw, self._low, self._span)
        decide = self.is_decision()
        push = decide & ~self._fresh
        if push.any():
            self._stack[push, :-1] = self._stack[push, 1:]
            self._stack[push, -1] = self._row[push]
        first = decide & self._fresh
        if first.any():
            self._stack[first] = self._row[first][:, None, :]
            self._fresh[first] = False
        # this minute's demand is delivered before the next observation
        self._so_far += demand * self._hours

    def is_decision(self) -> NDArray[np.bool_]:
        """``(B,)`` whether the current minute is a decision minute of each episode."""
        result: NDArray[np.bool_] = self._last_step % self.config.steps_per_decision == 0
        return result

    def stack(self) -> NDArray[np.float32]:
        """``(B, stack, F)`` the decision observations of the latest decision (oldest first);
        an episode that has not met a decision minute yet (met mid-interval) gets its
        current observation repeated."""
        result = self._stack.copy()
        if self._fresh.any():
            result[self._fresh] = self._row[self._fresh][:, None, :]
        return result

    def mask(self) -> NDArray[np.bool_]:
        """``(B, A)`` the start mask at the current minute."""
        return allowed_actions(self._running, self._started, self.config.n_actions)

    def row(self) -> NDArray[np.float32]:
        """``(B, F)`` the current minute's observation (whether a decision minute or not)."""
        return self._row.copy()


class MinuteView:
    """What the minute observation of the environment says, decoded (level m, demand m³/h,
    previous action, step of the day) in the layout of ``problem``."""

    def __init__(self, problem: ProblemConfig | None = None) -> None:
        self.problem = problem or ProblemConfig()
        names, bounds = self.problem.feature_names, self.problem.feature_bounds
        self._columns = {
            name: (names.index(name), bounds[names.index(name)])
            for name in ("tank_level", "demand", "previous_action", "time_of_day")
        }

    def decode(self, obs: NDArray[np.float32], name: str) -> NDArray[np.float64]:
        """The raw value of feature ``name`` of the latest observation of each stack."""
        column, (low, high) = self._columns[name]
        result: NDArray[np.float64] = low + obs[:, -1, column].astype(np.float64) * (high - low)
        return result

    def feed(self, tracker: DecisionTracker, obs: NDArray[np.float32]) -> None:
        """Pass the minute observations ``obs`` (B, stack, features) to ``tracker``."""
        minute = np.rint(self.decode(obs, "time_of_day")).astype(np.int64)
        tracker.observe(
            self.decode(obs, "tank_level"),
            np.maximum(self.decode(obs, "demand"), 0.0),
            np.rint(self.decode(obs, "previous_action")).astype(np.int64),
            minute * 60 // self.problem.step_seconds,
        )
