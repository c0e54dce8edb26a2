"""The decision problem (docs/engine.md): the POMDP's observation, its stacking, and the
step-by-step bookkeeping an environment or a closed-loop evaluator needs.

A step covers [t, t + Δt) (Δt = 60 s); an episode is one operating day, the calendar day
00:00–24:00 of the naive plant-time timestamps (1,440 steps). The observation of step t is
a vector of :data:`FEATURES`, each min–max normalised to [0, 1] and clipped:

.. math::

    o_t = \\operatorname{clip}\\left(\\frac{x_t - x_{\\min}}{x_{\\max} - x_{\\min}}, 0, 1\\right),
    \\quad x_t = \\left(h_t,\\ q_t,\\ a_{t-1},\\ R^{1}_t, \\dots, R^{n}_t,\\ m_t,\\ \\tau_t,
    \\ w_t\\right)

with :math:`h_t` the tank level at the step start (m), :math:`q_t` the demand of the step
(m³/h), :math:`a_{t-1}` the previous action index, :math:`R^{i}_t = \\sum_{k=t-W}^{t-1}
[a_k = i]` the run time of pump i over the last W = 1,440 steps (24 h), :math:`m_t` the
month (1–12), :math:`\\tau_t` the minute of the day (0–1439) and :math:`w_t` the
water-quality flag, 1 once a step-start level of the day up to and including t was below
the quality level (5 m). The policy sees the stack of the last 4 observations
:math:`(o_{t-3}, o_{t-2}, o_{t-1}, o_t)` of the same day; at the day's start the stack is
padded with the day's first observation (episodes are independent days).

The vectorised :func:`observations` / :func:`stack_index` serve data sets;
:class:`ObservationTracker` gives bit-identical observations one step at a time, in O(1)
per step, for an environment. Both read the action history before the first step from
``history_actions`` (oldest first, the steps immediately before); without one the previous
action is ``NOP`` and the 24 h windows are shorter at the start.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any, TypeAlias

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from simulator.constraints import OperatingLimits
from simulator.errors import InputError, known_fields
from simulator.network import NOP, NetworkConfig, PlantLayout, TankConfig

__all__ = [
    "FEATURES",
    "ActionContext",
    "ObservationTracker",
    "ProblemConfig",
    "StepHistory",
    "Timestamps",
    "as_action_array",
    "as_float_array",
    "normalise",
    "observations",
    "observations_from_history",
    "operating_day",
    "stack_index",
    "step_history",
    "step_starts_ns",
]

#: Step start times: a DatetimeIndex, a Series or array of datetime64, or a list of them.
Timestamps: TypeAlias = "pd.DatetimeIndex | pd.Series[Any] | NDArray[Any] | list[Any]"

_NS_PER_SECOND = 1_000_000_000
_DAY_NS = 86_400 * _NS_PER_SECOND
_MINUTE_NS = 60 * _NS_PER_SECOND


def _reference_actions() -> tuple[str, ...]:
    return (NOP, *(pump.name for pump in NetworkConfig().pumps))


def _reference_level_bounds() -> tuple[float, float]:
    tank = TankConfig()
    return (tank.min_level_m, tank.max_level_m)


@dataclass(frozen=True)
class ProblemConfig:
    """The POMDP of docs/engine.md: steps, episodes, stacking and normalisation bounds.

    Parameters
    ----------
    step_seconds
        Δt (s): one step of the data and of the decisions (60 s, the SCADA resolution).
    episode_steps
        Steps of an episode, one operating day 00:00–24:00 (1,440); must span 24 h.
    stack
        Observations stacked into the policy's input (4, SIMIL paper Table 1).
    runtime_window_steps
        W: the run-time features (and the reward's P) count the steps [t − W, t − 1]
        (1,440 steps = 24 h).
    level_bounds_m
        Normalisation bounds of the tank level (m above the bottom): the tank's
        (min, max) level, (0, 10) m for the reference.
    demand_bounds_m3h
        Normalisation bounds of the demand (m³/h); (0, 2,500) by default, or the largest
        demand of a data set with :meth:`with_demand_bound`.
    month_bounds
        Normalisation bounds of the month (1–12).
    time_of_day_bounds_min
        Normalisation bounds of the minute of the day (0–1,439 min).
    runtime_bounds_steps
        Normalisation bounds of a pump's run time over the window (0–1,440 steps).
    actions
        Action names: index 0 is ``NOP``, index i runs the i-th pump (the reference
        network's NOP, NP1 … NP4).
    limits
        Operating limits; ``quality_level_m`` (5 m) defines the water-quality flag.

    The previous action is normalised with the bounds (0, n_actions − 1).
    """

    step_seconds: int = 60
    episode_steps: int = 1440
    stack: int = 4
    runtime_window_steps: int = 1440
    level_bounds_m: tuple[float, float] = field(default_factory=_reference_level_bounds)
    demand_bounds_m3h: tuple[float, float] = (0.0, 2500.0)
    month_bounds: tuple[float, float] = (1.0, 12.0)
    time_of_day_bounds_min: tuple[float, float] = (0.0, 1439.0)
    runtime_bounds_steps: tuple[float, float] = (0.0, 1440.0)
    actions: tuple[str, ...] = field(default_factory=_reference_actions)
    limits: OperatingLimits = field(default_factory=OperatingLimits)

    def __post_init__(self) -> None:
        for name in ("step_seconds", "episode_steps", "stack", "runtime_window_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"problem {name} is {value!r}: it must be a positive integer")
        if self.episode_steps * self.step_seconds != 86_400:
            raise InputError(
                f"an episode of {self.episode_steps} steps of {self.step_seconds} s does not "
                "span one operating day (86,400 s)"
            )
        for name in (
            "level_bounds_m",
            "demand_bounds_m3h",
            "month_bounds",
            "time_of_day_bounds_min",
            "runtime_bounds_steps",
        ):
            bounds = getattr(self, name)
            if (
                len(bounds) != 2
                or not all(np.isfinite(bounds))
                or not float(bounds[1]) > float(bounds[0])
            ):
                raise InputError(f"problem {name} is {bounds!r}: expected (low, high), high > low")
        if (
            len(self.actions) < 2
            or self.actions[0] != NOP
            or len(set(self.actions)) != len(self.actions)
        ):
            raise InputError(
                f"problem actions are {self.actions!r}: expected {NOP!r} followed by distinct "
                "pump names"
            )

    # ------------------------------------------------------------------ derived
    @property
    def n_actions(self) -> int:
        """Number of actions (NOP and the pumps): 5."""
        return len(self.actions)

    @property
    def pump_names(self) -> tuple[str, ...]:
        """The pumps, in action order."""
        return self.actions[1:]

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Names of the observation features, in order (:data:`FEATURES` for 4 pumps)."""
        return (
            "tank_level",
            "demand",
            "previous_action",
            *(f"runtime_{name}" for name in self.pump_names),
            "month",
            "time_of_day",
            "quality_flag",
        )

    @property
    def n_features(self) -> int:
        """Length of one observation: 6 + number of pumps (10)."""
        return 6 + len(self.pump_names)

    @property
    def previous_action_bounds(self) -> tuple[float, float]:
        """Normalisation bounds of the previous action index: (0, n_actions − 1)."""
        return (0.0, float(self.n_actions - 1))

    @property
    def feature_bounds(self) -> tuple[tuple[float, float], ...]:
        """(low, high) of every feature in :attr:`feature_names` order, raw units."""
        return (
            self.level_bounds_m,
            self.demand_bounds_m3h,
            self.previous_action_bounds,
            *(self.runtime_bounds_steps,) * len(self.pump_names),
            self.month_bounds,
            self.time_of_day_bounds_min,
            (0.0, 1.0),
        )

    @property
    def step_ns(self) -> int:
        """Δt in nanoseconds (the timestamps' resolution)."""
        return self.step_seconds * _NS_PER_SECOND

    # ------------------------------------------------------------------ variants
    def with_demand_bound(self, demand_m3h: ArrayLike) -> ProblemConfig:
        """This configuration with the demand bounds (0, max observed demand) (m³/h).

        docs/engine.md takes the bounds from the historical data: pass the training
        split's demand to avoid looking at evaluation data.
        """
        demand = as_float_array(demand_m3h, "demand_m3h")
        if demand.size == 0 or not float(demand.max()) > 0.0:
            raise InputError("demand bound: the demand has no positive value")
        return replace(self, demand_bounds_m3h=(0.0, float(demand.max())))

    def for_layout(self, layout: PlantLayout) -> ProblemConfig:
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
    def from_dict(cls, data: Mapping[str, Any]) -> ProblemConfig:
        """The configuration written by :meth:`to_dict`."""
        values = known_fields(cls, data, "problem configuration")
        for name, value in values.items():
            if isinstance(value, list):
                values[name] = tuple(value)
        if "limits" in values:
            values["limits"] = OperatingLimits(**dict(values["limits"]))
        return cls(**values)


#: Names of the observation features of the reference plant (4 pumps), in order.
FEATURES: tuple[str, ...] = ProblemConfig().feature_names


# ---------------------------------------------------------------------- input checks
def as_float_array(values: ArrayLike, name: str, length: int | None = None) -> NDArray[np.float64]:
    """``values`` as a 1-D float64 array of finite numbers; :class:`InputError` otherwise."""
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numbers ({exc})") from exc
    if array.ndim != 1:
        raise InputError(f"{name} must be one-dimensional, got shape {array.shape}")
    if length is not None and len(array) != length:
        raise InputError(f"{name} has {len(array)} values for {length} steps")
    finite = np.isfinite(array)
    if not finite.all():
        k = int(np.argmin(finite))
        raise InputError(f"{name} is {float(array[k])} at step {k}: it must be a finite number")
    return array


def as_action_array(
    values: ArrayLike, n_actions: int | None, name: str = "actions", length: int | None = None
) -> NDArray[np.int64]:
    """``values`` as a 1-D int64 array of action indices 0 … n_actions − 1 (≥ 0 for None)."""
    array = np.asarray(values)
    if array.ndim != 1:
        raise InputError(f"{name} must be one-dimensional, got shape {array.shape}")
    if length is not None and len(array) != length:
        raise InputError(f"{name} has {len(array)} values for {length} steps")
    if array.size == 0:
        return np.zeros(0, dtype=np.int64)
    if not np.issubdtype(array.dtype, np.integer) or array.dtype == np.bool_:
        raise InputError(f"{name} must be integer action indices, got dtype {array.dtype}")
    index = array.astype(np.int64)
    outside = index < 0 if n_actions is None else (index < 0) | (index >= n_actions)
    if outside.any():
        k = int(np.argmax(outside))
        expected = "≥ 0" if n_actions is None else f"0..{n_actions - 1}"
        raise InputError(f"{name} is {index[k]} at step {k}: expected {expected}")
    return index


def step_starts_ns(timestamps: Timestamps, step_seconds: int) -> NDArray[np.int64]:
    """Step starts as int64 ns since 1970 (naive plant time), checked to be a regular grid."""
    try:
        times = pd.DatetimeIndex(timestamps)
    except (TypeError, ValueError) as exc:
        raise InputError(f"timestamps cannot be read as date-times ({exc})") from exc
    if times.tz is not None:
        raise InputError("timestamps must be naive (plant standard time)")
    if times.hasnans:
        raise InputError("timestamps contain NaT")
    ns = np.asarray(times.as_unit("ns").asi8, dtype=np.int64)
    bad = np.flatnonzero(np.diff(ns) != step_seconds * _NS_PER_SECOND)
    if len(bad):
        k = int(bad[0])
        raise InputError(
            f"timestamps {k} and {k + 1} ({times[k]} → {times[k + 1]}) are not {step_seconds} s "
            "apart: steps must be consecutive"
        )
    return ns


def operating_day(timestamps: Timestamps) -> NDArray[np.int64]:
    """The operating day of each step: days since 1970-01-01 of its (naive) start.

    ``np.datetime64(day, "D")`` is the date.
    """
    times = pd.DatetimeIndex(timestamps)
    if times.tz is not None:
        raise InputError("timestamps must be naive (plant standard time)")
    ns = np.asarray(times.as_unit("ns").asi8, dtype=np.int64)
    days: NDArray[np.int64] = ns // _DAY_NS
    return days


def _month(ns: NDArray[np.int64]) -> NDArray[np.int64]:
    months = ns.astype("datetime64[ns]").astype("datetime64[M]").astype(np.int64)
    result: NDArray[np.int64] = months % 12 + 1
    return result


def _day_starts(day: NDArray[np.int64]) -> NDArray[np.int64]:
    """For each row the index of the first row of its run of equal ``day``."""
    first = np.ones(len(day), dtype=bool)
    first[1:] = day[1:] != day[:-1]
    starts = np.flatnonzero(first)
    result: NDArray[np.int64] = starts[np.cumsum(first) - 1].astype(np.int64)
    return result


# ---------------------------------------------------------------------- vectorised
@dataclass(frozen=True)
class StepHistory:
    """What the past says about each step t (the non-physical part of the observation).

    Attributes
    ----------
    previous_action
        ``(N,)`` the action of step t − 1 (the history's last, or NOP, for t = 0).
    runtime_steps
        ``(N, n_actions)`` steps in [t − W, t − 1] with each action (column 0: NOP).
    today_steps
        ``(N, n_actions)`` steps of the same operating day before t with each action.
    quality_met
        ``(N,)`` a step-start level of the day up to and including t was below
        ``limits.quality_level_m``.
    day
        ``(N,)`` operating day (days since 1970-01-01).
    minute_of_day
        ``(N,)`` minute of the day of the step start (0–1439).
    month
        ``(N,)`` month of the step start (1–12).
    """

    previous_action: NDArray[np.int64]
    runtime_steps: NDArray[np.int64]
    today_steps: NDArray[np.int64]
    quality_met: NDArray[np.bool_]
    day: NDArray[np.int64]
    minute_of_day: NDArray[np.int64]
    month: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.previous_action)


def step_history(
    timestamps: Timestamps,
    level_m: ArrayLike,
    actions: ArrayLike,
    config: ProblemConfig | None = None,
    history_actions: ArrayLike | None = None,
    history_level_m: ArrayLike | None = None,
) -> StepHistory:
    """Previous action, 24 h run times, same-day counts and quality flag of every step.

    Parameters
    ----------
    timestamps
        ``(N,)`` consecutive step starts, Δt apart (naive plant time).
    level_m
        ``(N,)`` tank level at each step start (m).
    actions
        ``(N,)`` the action index of each step (0 = NOP, i = pump i).
    config
        The problem (default :class:`ProblemConfig`).
    history_actions
        Actions of the steps immediately before ``timestamps[0]``, oldest first; only the
        last ``max(W, episode_steps)`` matter. Without them the past is empty: previous
        action NOP, shorter 24 h windows at the start.
    history_level_m
        Step-start levels (m) of those steps (same length), for the quality flag of a
        day that began before ``timestamps[0]``; without them they count as not below.

    Notes
    -----
    With :math:`C_k` the per-action counts of the (history + actions) sequence before
    index k (one cumulative sum), the run time of step t is :math:`C_{t} - C_{t-W}` and
    its same-day count :math:`C_t - C_{d(t)}` with :math:`d(t)` its day's first index:
    no loop over rows.
    """
    config = config or ProblemConfig()
    ns = step_starts_ns(timestamps, config.step_seconds)
    n = len(ns)
    if n == 0:
        raise InputError("no steps: timestamps is empty")
    level = as_float_array(level_m, "level_m", n)
    action = as_action_array(actions, config.n_actions, "actions", n)
    if history_actions is None:
        past = np.zeros(0, dtype=np.int64)
    else:
        past = as_action_array(history_actions, config.n_actions, "history_actions")
    if history_level_m is None:
        past_level = np.full(len(past), np.inf)
    else:
        past_level = as_float_array(history_level_m, "history_level_m", len(past))
    keep = max(config.runtime_window_steps, config.episode_steps)
    cut = len(past) - min(len(past), keep)
    past, past_level = past[cut:], past_level[cut:]
    h = len(past)

    ext_ns = np.concatenate((ns[0] - config.step_ns * np.arange(h, 0, -1, dtype=np.int64), ns))
    ext_action = np.concatenate((past, action))
    ext_level = np.concatenate((past_level, level))
    ext_day = ext_ns // _DAY_NS
    rows = np.arange(h, h + n)

    counts = np.zeros((h + n + 1, config.n_actions), dtype=np.int64)
    np.cumsum(ext_action[:, None] == np.arange(config.n_actions)[None, :], axis=0, out=counts[1:])
    start = _day_starts(ext_day)[rows]
    runtime = counts[rows] - counts[np.maximum(rows - config.runtime_window_steps, 0)]
    today = counts[rows] - counts[start]

    below = np.zeros(h + n + 1, dtype=np.int64)
    np.cumsum(ext_level < config.limits.quality_level_m, out=below[1:])
    quality = below[rows + 1] - below[start] > 0

    previous = np.concatenate((np.zeros(1, dtype=np.int64), ext_action))[rows]
    return StepHistory(
        previous_action=previous,
        runtime_steps=runtime,
        today_steps=today,
        quality_met=quality,
        day=ext_day[rows],
        minute_of_day=(ns % _DAY_NS) // _MINUTE_NS,
        month=_month(ns),
    )


def _bounds_arrays(config: ProblemConfig) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    bounds = np.asarray(config.feature_bounds, dtype=np.float64)
    low = bounds[:, 0].copy()
    span = bounds[:, 1] - bounds[:, 0]
    return low, span


def normalise(raw: NDArray[np.float64], config: ProblemConfig) -> NDArray[np.float32]:
    """Min–max normalise raw features (``(..., n_features)``, units of :attr:`feature_bounds`).

    :math:`\\operatorname{clip}((x - x_{\\min}) / (x_{\\max} - x_{\\min}), 0, 1)` in float64,
    then float32: the same element-wise operations for one row or many.
    """
    low, span = _bounds_arrays(config)
    return _normalise(raw, low, span)


def _normalise(
    raw: NDArray[np.float64], low: NDArray[np.float64], span: NDArray[np.float64]
) -> NDArray[np.float32]:
    scaled = raw - low
    np.divide(scaled, span, out=scaled)
    np.clip(scaled, 0.0, 1.0, out=scaled)
    return scaled.astype(np.float32, order="C")


def observations_from_history(
    history: StepHistory,
    level_m: ArrayLike,
    demand_m3h: ArrayLike,
    config: ProblemConfig | None = None,
) -> NDArray[np.float32]:
    """``(N, n_features)`` float32 observations from a :class:`StepHistory` (see module doc)."""
    config = config or ProblemConfig()
    n = len(history)
    level = as_float_array(level_m, "level_m", n)
    demand = as_float_array(demand_m3h, "demand_m3h", n)
    pumps = len(config.pump_names)
    if history.runtime_steps.shape != (n, config.n_actions):
        raise InputError(
            f"history has run times of shape {history.runtime_steps.shape}; the problem has "
            f"{config.n_actions} actions"
        )
    raw = np.empty((n, config.n_features), dtype=np.float64, order="F")  # column writes
    raw[:, 0] = level
    raw[:, 1] = demand
    raw[:, 2] = history.previous_action
    raw[:, 3 : 3 + pumps] = history.runtime_steps[:, 1:]
    raw[:, 3 + pumps] = history.month
    raw[:, 4 + pumps] = history.minute_of_day
    raw[:, 5 + pumps] = history.quality_met
    return normalise(raw, config)


def observations(
    timestamps: Timestamps,
    level_m: ArrayLike,
    demand_m3h: ArrayLike,
    actions: ArrayLike,
    config: ProblemConfig | None = None,
    history_actions: ArrayLike | None = None,
    history_level_m: ArrayLike | None = None,
) -> NDArray[np.float32]:
    """The observation of every step, ``(N, n_features)`` float32 in [0, 1].

    Parameters
    ----------
    timestamps
        ``(N,)`` consecutive step starts (naive plant time).
    level_m
        ``(N,)`` tank level at each step start (m).
    demand_m3h
        ``(N,)`` demand (consumption) of each step (m³/h).
    actions
        ``(N,)`` the action index taken at each step; step t's observation uses only
        the actions before t (previous action, run times).
    config, history_actions, history_level_m
        As in :func:`step_history`.
    """
    config = config or ProblemConfig()
    history = step_history(timestamps, level_m, actions, config, history_actions, history_level_m)
    return observations_from_history(history, level_m, demand_m3h, config)


def stack_index(days: ArrayLike, stack: int) -> NDArray[np.int64]:
    """Row indices of the stacked observations ``[t − stack + 1, …, t]`` (oldest first).

    Parameters
    ----------
    days
        ``(N,)`` operating day ids (integers) or step timestamps of consecutive rows.
    stack
        Observations per stack (4).

    Returns
    -------
    numpy.ndarray
        ``(N, stack)`` int64; indices before the first row of t's operating day are
        replaced by that first row (padding by repetition: days are independent episodes).
    """
    if isinstance(stack, bool) or not isinstance(stack, int) or stack < 1:
        raise InputError(f"stack is {stack!r}: it must be a positive integer")
    values = np.asarray(days)
    if values.ndim != 1:
        raise InputError(f"days must be one-dimensional, got shape {values.shape}")
    if np.issubdtype(values.dtype, np.integer):
        day = values.astype(np.int64)
    else:
        day = operating_day(values)
    start = _day_starts(day)
    rows = np.arange(len(day), dtype=np.int64)
    offsets = np.arange(stack - 1, -1, -1, dtype=np.int64)
    result: NDArray[np.int64] = np.maximum(rows[:, None] - offsets[None, :], start[:, None])
    return result


# ---------------------------------------------------------------------- step by step
@dataclass(frozen=True)
class ActionContext:
    """What the reward needs to know of the past when ``action`` is taken at a step.

    Attributes
    ----------
    action
        The action index taken (0 = NOP).
    previous_action
        The action of the step before.
    runtime_steps
        Steps in [t − W, t − 1] with this action (for NOP: NOP steps).
    ran_today
        The action was taken at an earlier step of the same operating day.
    quality_met
        A step-start level of the day up to and including t was below the quality level.
    """

    action: int
    previous_action: int
    runtime_steps: int
    ran_today: bool
    quality_met: bool


class ObservationTracker:
    """Observations one step at a time, bit-identical to :func:`observations` + stacking.

    Per step: :meth:`observe` the start level and the step's demand (returns the stack),
    then :meth:`record` the action taken; the clock advances by Δt. The 24 h run times
    are running counts over a ring buffer of the last W actions: O(1) per step.

    Parameters
    ----------
    config
        The problem (default :class:`ProblemConfig`).

    Examples
    --------
    >>> tracker = ObservationTracker()
    >>> tracker.reset(pd.Timestamp("2024-01-01"))
    >>> stack = tracker.observe(level_m=5.0, demand_m3h=800.0)
    >>> context = tracker.record(2)  # NP2 runs during this step
    """

    def __init__(self, config: ProblemConfig | None = None) -> None:
        self.config = config or ProblemConfig()
        self._low, self._span = _bounds_arrays(self.config)
        self._window = self.config.runtime_window_steps
        self._ring = [0] * self._window
        self._stack = np.zeros((self.config.stack, self.config.n_features), dtype=np.float32)
        self._ns: int | None = None
        self._observed = False
        self._fresh = True
        self._day = 0
        self._month = 1
        self._steps = 0
        self._filled = 0
        self._position = 0
        self._previous = 0
        self._quality = False
        self._counts = [0] * self.config.n_actions
        self._today = [0] * self.config.n_actions

    def reset(
        self,
        timestamp: pd.Timestamp | str,
        history_actions: ArrayLike | None = None,
        history_level_m: ArrayLike | None = None,
    ) -> None:
        """Start at the step beginning at ``timestamp``, with an optional past.

        ``history_actions`` / ``history_level_m`` are the actions and step-start levels
        (m) of the steps immediately before, oldest first, as in :func:`step_history`.
        O(len(history)).
        """
        config = self.config
        stamp = pd.Timestamp(timestamp)
        if stamp.tz is not None or pd.isna(stamp):
            raise InputError(f"reset time {timestamp!r}: it must be a naive plant-time timestamp")
        ns = int(stamp.as_unit("ns").value)
        if history_actions is None:
            past = np.zeros(0, dtype=np.int64)
        else:
            past = as_action_array(history_actions, config.n_actions, "history_actions")
        if history_level_m is None:
            past_level = np.full(len(past), np.inf)
        else:
            past_level = as_float_array(history_level_m, "history_level_m", len(past))
        window = past[len(past) - min(len(past), self._window) :]
        self._ring = [0] * self._window
        self._ring[: len(window)] = window.tolist()
        self._filled = len(window)
        self._position = len(window) % self._window
        self._counts = np.bincount(window, minlength=config.n_actions).tolist()
        self._previous = int(past[-1]) if len(past) else 0
        # The steps of the history that lie in the reset's operating day.
        same_day = min(len(past), (ns % _DAY_NS) // config.step_ns)
        today = past[len(past) - same_day :]
        self._today = np.bincount(today, minlength=config.n_actions).tolist()
        self._quality = bool(
            (past_level[len(past) - same_day :] < config.limits.quality_level_m).any()
        )
        self._ns = ns
        self._day = ns // _DAY_NS
        self._month = int(_month(np.array([ns], dtype=np.int64))[0])
        self._steps = 0
        self._observed = False
        self._fresh = True

    @property
    def timestamp(self) -> pd.Timestamp:
        """Start of the current step."""
        if self._ns is None:
            raise InputError("observation tracker: call reset() first")
        return pd.Timestamp(self._ns, unit="ns")

    @property
    def steps(self) -> int:
        """Steps recorded since the last reset."""
        return self._steps

    @property
    def previous_action(self) -> int:
        """The action of the step before the current one."""
        return self._previous

    @property
    def quality_met(self) -> bool:
        """A step-start level of today up to the current (observed) step was below 5 m."""
        return self._quality

    def runtime_steps(self) -> NDArray[np.int64]:
        """``(n_actions,)`` steps in [t − W, t − 1] with each action (column 0: NOP)."""
        return np.asarray(self._counts, dtype=np.int64)

    def observe(self, level_m: float, demand_m3h: float) -> NDArray[np.float32]:
        """The stack ``(stack, n_features)`` of the current step (oldest first).

        Parameters
        ----------
        level_m
            Tank level at the step start (m).
        demand_m3h
            Demand of the step (m³/h).
        """
        if self._ns is None:
            raise InputError("observation tracker: call reset() before observe()")
        if self._observed:
            raise InputError("observation tracker: observe() twice without record()")
        level, demand = float(level_m), float(demand_m3h)
        if not (np.isfinite(level) and np.isfinite(demand)):
            raise InputError(f"level {level_m!r} m and demand {demand_m3h!r} m³/h must be finite")
        ns = self._ns
        day = ns // _DAY_NS
        if day != self._day:  # a new operating day: its own counts, flag and stack
            self._day = day
            self._month = int(_month(np.array([ns], dtype=np.int64))[0])
            self._today = [0] * self.config.n_actions
            self._quality = False
            self._fresh = True
        if level < self.config.limits.quality_level_m:
            self._quality = True
        raw = np.array(
            [
                level,
                demand,
                self._previous,
                *self._counts[1:],
                self._month,
                (ns % _DAY_NS) // _MINUTE_NS,
                1.0 if self._quality else 0.0,
            ],
            dtype=np.float64,
        )
        row = _normalise(raw, self._low, self._span)
        if self._fresh:
            self._stack[:] = row
            self._fresh = False
        else:
            self._stack[:-1] = self._stack[1:]
            self._stack[-1] = row
        self._observed = True
        return self._stack.copy()

    def _check_action(self, action: int) -> int:
        if isinstance(action, bool) or not 0 <= int(action) < self.config.n_actions:
            raise InputError(f"action {action!r} out of range 0..{self.config.n_actions - 1}")
        return int(action)

    def context(self, action: int) -> ActionContext:
        """The reward's view of taking ``action`` at the current (observed) step."""
        if not self._observed:
            raise InputError("observation tracker: observe() the step before its action")
        a = self._check_action(action)
        return ActionContext(
            action=a,
            previous_action=self._previous,
            runtime_steps=self._counts[a],
            ran_today=self._today[a] > 0,
            quality_met=self._quality,
        )

    def record(self, action: int) -> ActionContext:
        """Record the action of the current step and advance to the next; its context."""
        context = self.context(action)
        a = context.action
        if self._filled == self._window:
            self._counts[self._ring[self._position]] -= 1
        else:
            self._filled += 1
        self._ring[self._position] = a
        self._position = (self._position + 1) % self._window
        self._counts[a] += 1
        self._today[a] += 1
        self._previous = a
        self._ns = (self._ns or 0) + self.config.step_ns  # observe() checked it is set
        self._steps += 1
        self._observed = False
        return context
