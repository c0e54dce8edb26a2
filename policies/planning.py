r"""Decision support from the plant's current state: the next action, and a plan for hours.

This is the logic behind ``POST /v1/recommendations`` and ``POST /v1/schedules``; it calls
the policies (:mod:`policies.catalog`), the shield (:mod:`policies.shield`), the optimum
(:mod:`policies.optimum`) and the simulator, and reimplements none of them. Units are SI as
everywhere: levels in m above the tank bottom, demand in m³/h, energy in kWh, times naive
plant standard time; one engine step Δt is 60 s.

The plant now (:class:`PlantNow`)
---------------------------------
``time``, ``tank_level_m``, the current ``demand_m3h`` and the ``running_pump`` (the action
running until now: ``NOP`` or a pump), and an optional :class:`History`: the actions of the
steps immediately before ``time`` (oldest first, one per minute, at most 24 h = 1,440), with
their start levels and demands if known. ``time`` is floored to the minute.

*Without a history* the running pump is assumed to have run since 00:00 of the day (so
the 24 h run-time feature of that pump counts the minutes since midnight and it counts as
used today), at the current level and the current demand. A history's missing levels and
demands are likewise the current ones. The running pump defaults to the history's last
action (``NOP`` without a history); given both, they must agree.

The observation stack (:class:`~simulator.problem.ObservationTracker`, the same numbers the
policy was trained on, with the normalisation bounds of the policy's own problem
configuration) is built by resetting the tracker ``stack − 1`` steps before ``time`` with
the older history (run times, today's counts, the quality flag) and replaying the last
``stack − 1`` history steps through it, then observing now. The shield's
:class:`~policies.pump_model.PlantState` takes the pumps used today (the history's steps of
today and the running pump) and whether a level of today was below 5 m.

A recommendation (:func:`recommend`)
-------------------------------------
The policy's proposal and each action's *score*:

=================== ================ ========================================================
policy              ``score_kind``   scores
=================== ================ ========================================================
learner (policy.pt) ``q_value``      :meth:`Learner.q_values` (REM: head mean); the proposal
                                     is :meth:`Learner.act`, the argmax (BCQ: the argmax
                                     over the actions its imitation mask allows)
SIMIL (simil.npz)   ``vote_share``   share of the k nearest demonstrations voting for each
                                     action (sums to 1); the proposal is the majority vote
                                     (ties: the tied action with the nearest voter)
operator            ``choice``       1 for the emulated operators' action, 0 for the others
optimum             ``choice``       1 for the first action of the perfect-foresight optimum
                                     of the next 24 h (forecast, else the demand model's
                                     expectation), 0 for the others
mpc                 ``choice``       1 for the first action of the receding-horizon plan
                                     from now to the end of tomorrow (same demand, every
                                     quantile the same; it must end at least at the
                                     current level), 0 for the others
a callable          ``choice``       1 for its action, 0 for the others
=================== ================ ========================================================

The shield's verdict on the proposal (:func:`~policies.shield.shield_verdict`, stateless)
looks ahead on the demand forecast, else the current demand held; with ``apply_shield``
(default) the recommended ``action`` is the verdict's (the proposal, or the shield's
substitute when it is unsafe). ``predicted_level_m`` is the level after
:data:`PREDICTION_MINUTES` (60 min) of the recommended action held, integrated on the
tabulated pump model (:meth:`~policies.pump_model.PumpModel.integrate`) against the
same demand ahead; ``predicted_levels_m`` gives it for every action. A SIMIL policy also
lists the ``nearest`` historical situations (:meth:`SimilPolicy.nearest`).

The operator emulation is a stateful day plan: it is started at 00:00 of the day with the
day's expected volume and stepped through the minutes before ``time`` (at the history's
levels where known, else the current level) so that its clock and plan stand at ``time``;
its running pump is then set to the real one. This is an approximation of what the
emulation would have done that day.

A schedule (:func:`policy_schedule`)
------------------------------------
From ``start`` and ``initial_level_m`` over ``horizon_hours`` (≤ 48 h, whole minutes) the
policy is rolled out step by step in one step-wise EPANET engine
(:class:`~simulator.hydraulics.HydraulicEngine`), its observations made by an
:class:`~simulator.problem.ObservationTracker` set up as above; ``optimum`` calls
:func:`~policies.optimum.optimum_schedule` instead (it ends at least at the start level
unless ``terminal_level_m`` is given). The demand is the forecast (per
``step_minutes``, from ``start``, at least the horizon long) or else the demand model's
expectation for those dates (:func:`~simulator.demand.default_demand_m3h`); given a
learned ``forecaster``, a request without a forecast plans on its P50 instead
(:func:`learned_demand`), and ``mpc`` keeps its safety band from the P90 and P10. ``mpc``
re-plans every hour inside the rollout (:class:`~policies.mpc.MPCPolicy`). With
``shield`` (or a ``shield:`` spec) the policy runs behind a
:class:`~policies.shield.SafetyShield` that looks ahead on the same demand (the shield's
count of pumps used today starts empty at ``start``). The result: blocks (start, end,
pump) that tile the horizon, the level every :data:`TRAJECTORY_MINUTES` (15 min), the
engine's energy (kWh) and, with a 24-hour tariff, its cost, and the daily constraint check
(:func:`~simulator.constraints.daily_constraints`) with what it breaks in sentences.
"""

from __future__ import annotations

import functools
import math
import time as clock
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from policies.catalog import OPERATOR, OPTIMUM, SHIELD_PREFIX, PolicyInfo, load_policy
from policies.decision_policy import DecisionAgent
from policies.evaluation import RECORDED
from policies.learners import Learner
from policies.mpc import (
    ForecastSource,
    KnownDemand,
    MPCConfig,
    MPCPolicy,
    is_mpc_spec,
    mpc_options,
)
from policies.optimum import (
    OptimumConfig,
    OptimumSchedule,
    ScheduleBlock,
    TariffLike,
    check_tariff,
    optimum_schedule,
    step_prices,
)
from policies.pump_model import PlantState, PumpModel, pump_model
from policies.shield import SafetyShield, ShieldConfig, ShieldVerdict, shield_verdict
from policies.simil import SimilPolicy, Situation
from simulator.constraints import (
    OperatingLimits,
    daily_constraints,
    day_problems,
    pumps_on_from_actions,
)
from simulator.demand import DemandConfig, default_demand_m3h
from simulator.errors import InputError
from simulator.generate import operator_for
from simulator.hydraulics import HydraulicEngine, StepResult, Trace
from simulator.network import NOP, build_network
from simulator.operator import OperatorConfig, OperatorEmulation
from simulator.problem import ObservationTracker, ProblemConfig
from simulator.tariff import Tariff

if TYPE_CHECKING:  # scikit-learn loads only where a learned forecast is used
    from policies.forecast import DemandForecaster

__all__ = [
    "MAX_DEMAND_M3H",
    "MAX_HISTORY_STEPS",
    "MAX_HORIZON_HOURS",
    "PREDICTION_MINUTES",
    "TRAJECTORY_MINUTES",
    "DemandForecast",
    "History",
    "PlannedPolicy",
    "PlanningInputError",
    "PlantNow",
    "Recommendation",
    "Schedule",
    "expected_demand_m3h",
    "load_planning_policy",
    "policy_schedule",
    "recommend",
]

#: The longest schedule (h), the optimum's limit too.
MAX_HORIZON_HOURS = 48.0
#: The longest history (steps of 60 s): the run-time features' 24 h window.
MAX_HISTORY_STEPS = 1440
#: How far ahead a recommendation predicts the level (min).
PREDICTION_MINUTES = 60
#: Spacing of a schedule's predicted tank trajectory (min).
TRAJECTORY_MINUTES = 15
#: Largest demand accepted (m³/h): ten times the reference's largest daily peak; more is
#: a typing error, not a forecast.
MAX_DEMAND_M3H = 20_000.0
#: The optimum that decides a recommendation of ``optimum`` plans this far ahead (h).
OPTIMUM_RECOMMENDATION_HOURS = 24.0

ScoreKind = Literal["q_value", "vote_share", "choice"]
PolicyKind = Literal["learner", "decision", "simil", "operator", "optimum", "mpc", "callable"]
BatchedPolicy = Callable[[NDArray[np.float32]], NDArray[np.int64]]
_SECONDS_PER_DAY = 86_400


class PlanningInputError(InputError):
    """Input a recommendation or schedule cannot use, and the request field to blame."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(message)
        self.field = field_name


# ---------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class History:
    """The steps immediately before now, oldest first, one per engine step (60 s).

    Attributes
    ----------
    actions
        The action of each step (``NOP`` or a pump name); at most 1,440 (24 h).
    tank_level_m
        The level at each step's start (m), or ``None`` (the current level).
    demand_m3h
        The demand of each step (m³/h), or ``None`` (the current demand).
    """

    actions: tuple[str, ...]
    tank_level_m: tuple[float, ...] | None = None
    demand_m3h: tuple[float, ...] | None = None


@dataclass(frozen=True)
class PlantNow:
    """The plant at the decision time (see the module docstring for the defaults).

    Attributes
    ----------
    time
        Decision time, naive plant time (floored to the minute).
    tank_level_m
        Tank level now (m above the bottom).
    demand_m3h
        Demand now (m³/h).
    running_pump
        The action running until now (``NOP`` or a pump); ``None``: the history's last
        action, else ``NOP``.
    history
        The steps before now, or ``None``.
    """

    time: pd.Timestamp | str
    tank_level_m: float
    demand_m3h: float
    running_pump: str | None = None
    history: History | None = None


@dataclass(frozen=True)
class DemandForecast:
    """Demand ahead (m³/h) from the decision or start time, one value per ``step_minutes``.

    Each value holds for its interval: value k covers [time + k·step, time + (k + 1)·step).
    """

    values_m3h: tuple[float, ...]
    step_minutes: int = 60

    def per_step(self, step_seconds: int, field_name: str = "demand_forecast_m3h") -> NDArray[Any]:
        """The forecast per engine step of ``step_seconds`` (m³/h), checked."""
        minutes = self.step_minutes
        if isinstance(minutes, bool) or not isinstance(minutes, int) or minutes < 1:
            raise PlanningInputError(
                "demand_step_minutes", f"demand_step_minutes {minutes!r}: a whole number >= 1"
            )
        if (minutes * 60) % step_seconds:
            raise PlanningInputError(
                "demand_step_minutes",
                f"demand_step_minutes {minutes}: not a whole number of {step_seconds} s steps",
            )
        values = _demand_array(self.values_m3h, field_name)
        if len(values) == 0:
            raise PlanningInputError(field_name, f"{field_name} is empty: give m³/h values")
        repeated: NDArray[Any] = np.repeat(values, minutes * 60 // step_seconds)
        return repeated


def _demand_array(values: ArrayLike, field_name: str) -> NDArray[np.float64]:
    try:
        array = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise PlanningInputError(field_name, f"{field_name}: give numbers (m³/h)") from None
    bad = ~np.isfinite(array) | (array < 0) | (array > MAX_DEMAND_M3H)
    if bad.any():
        k = int(np.argmax(bad))
        raise PlanningInputError(
            field_name,
            f"{field_name} is {float(array[k])!r} at position {k}: it must be a finite number in "
            f"[0, {MAX_DEMAND_M3H:g}] m³/h",
        )
    return array


def _check_demand(value: object, field_name: str) -> float:
    try:
        demand = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise PlanningInputError(field_name, f"{field_name} {value!r} is not a number") from None
    if not (math.isfinite(demand) and 0.0 <= demand <= MAX_DEMAND_M3H):
        raise PlanningInputError(
            field_name,
            f"{field_name} {value!r}: it must be a finite number in [0, {MAX_DEMAND_M3H:g}] m³/h",
        )
    return demand


def _check_level(model: PumpModel, value: object, field_name: str) -> float:
    try:
        level = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise PlanningInputError(field_name, f"{field_name} {value!r} is not a number") from None
    if not (math.isfinite(level) and model.min_level_m <= level <= model.max_level_m):
        raise PlanningInputError(
            field_name,
            f"{field_name} {value!r} m lies outside the tank: it must be within "
            f"[{model.min_level_m:g}, {model.max_level_m:g}] m",
        )
    return level


def _action(model: PumpModel, name: object, field_name: str) -> int:
    if not isinstance(name, str) or name not in model.actions:
        raise PlanningInputError(
            field_name,
            f"{field_name}: unknown pump {name!r}; expected one of {', '.join(model.actions)}",
        )
    return model.actions.index(name)


#: The times a request may give: [1970-01-01, 2200-01-01).
_FIRST_TIME, _END_TIME = pd.Timestamp("1970-01-01"), pd.Timestamp("2200-01-01")


def _check_time(value: pd.Timestamp | str, field_name: str, step_seconds: int) -> pd.Timestamp:
    try:
        stamp = pd.Timestamp(value)
    except (TypeError, ValueError, OverflowError):
        raise PlanningInputError(
            field_name, f"{field_name} {value!r} is not an ISO 8601 timestamp"
        ) from None
    if pd.isna(stamp) or stamp.tz is not None:
        raise PlanningInputError(
            field_name, f"{field_name} {value!r}: give naive plant standard time (no offset)"
        )
    if not _FIRST_TIME <= stamp < _END_TIME:
        raise PlanningInputError(field_name, f"{field_name} {value!r}: give a date in 1970–2199")
    return stamp.floor(pd.Timedelta(seconds=step_seconds))


@dataclass(frozen=True)
class _Now:
    """A :class:`PlantNow` checked against the pump model, its history filled in."""

    time: pd.Timestamp
    level_m: float
    demand_m3h: float
    running: int
    history_actions: NDArray[np.int64]
    history_level_m: NDArray[np.float64]
    history_demand_m3h: NDArray[np.float64]
    pumps_used_today: tuple[str, ...]
    quality_met_today: bool
    step_seconds: int

    def plant_state(self, model: PumpModel) -> PlantState:
        """The state as the shield and the optimum read it."""
        return PlantState(
            self.time,
            self.level_m,
            model.actions[self.running],
            self.pumps_used_today,
            self.quality_met_today,
        )


def _now(state: PlantNow, model: PumpModel, level_field: str, time_field: str) -> _Now:
    step = model.step_seconds
    when = _check_time(state.time, time_field, step)
    level = _check_level(model, state.tank_level_m, level_field)
    demand = _check_demand(state.demand_m3h, "demand_m3h")
    history = state.history
    if history is not None:
        if len(history.actions) > MAX_HISTORY_STEPS:
            raise PlanningInputError(
                "history.pumps",
                f"history.pumps: {len(history.actions)} steps; give at most "
                f"{MAX_HISTORY_STEPS} (24 h of 1-min steps)",
            )
        actions = np.array(
            [_action(model, a, "history.pumps") for a in history.actions], dtype=np.int64
        )
        n = len(actions)
        levels = np.full(n, level)
        demands = np.full(n, demand)
        for name, target, given in (
            ("tank_level_m", levels, history.tank_level_m),
            ("demand_m3h", demands, history.demand_m3h),
        ):
            if given is None:
                continue
            if len(given) != n:
                raise PlanningInputError(
                    f"history.{name}",
                    f"history.{name}: {len(given)} values for {n} steps of history.pumps",
                )
            if name == "tank_level_m":
                target[:] = [_check_level(model, v, f"history.{name}") for v in given]
            else:
                target[:] = _demand_array(given, f"history.{name}")
        last = int(actions[-1]) if n else 0
        if state.running_pump is None:
            running = last
        else:
            running = _action(model, state.running_pump, "running_pump")
            if n and running != last:
                raise PlanningInputError(
                    "running_pump",
                    f"running_pump {state.running_pump}: the history's last step ran "
                    f"{model.actions[last]}; they must agree (or leave running_pump out)",
                )
    else:
        running = _action(model, state.running_pump or NOP, "running_pump")
        since_midnight = int((when - when.normalize()).total_seconds()) // step
        actions = np.full(since_midnight, running, dtype=np.int64)
        levels = np.full(since_midnight, level)
        demands = np.full(since_midnight, demand)
    today = min(len(actions), int((when - when.normalize()).total_seconds()) // step)
    used = {int(a) for a in np.unique(actions[len(actions) - today :]).tolist() if a} | (
        {running} if running else set()
    )
    quality = bool((levels[len(levels) - today :] < OperatingLimits().quality_level_m).any())
    return _Now(
        time=when,
        level_m=level,
        demand_m3h=demand,
        running=running,
        history_actions=actions,
        history_level_m=levels,
        history_demand_m3h=demands,
        pumps_used_today=tuple(model.actions[i] for i in sorted(used)),
        quality_met_today=quality or level < OperatingLimits().quality_level_m,
        step_seconds=step,
    )


def _tracker(problem: ProblemConfig, now: _Now) -> ObservationTracker:
    """A tracker standing at ``now``, the last ``stack − 1`` history steps replayed."""
    n = len(now.history_actions)
    replay = min(problem.stack - 1, n)
    tracker = ObservationTracker(problem)
    tracker.reset(
        now.time - pd.Timedelta(seconds=replay * now.step_seconds),
        now.history_actions[: n - replay],
        now.history_level_m[: n - replay],
    )
    for k in range(n - replay, n):
        tracker.observe(float(now.history_level_m[k]), float(now.history_demand_m3h[k]))
        tracker.record(int(now.history_actions[k]))
    return tracker


# ---------------------------------------------------------------------- policies
@dataclass(frozen=True, eq=False)
class PlannedPolicy:
    """A policy ready to recommend and schedule.

    Attributes
    ----------
    spec
        Its spec (:mod:`policies.catalog`), ``""`` for a callable.
    name
        Its label (``rem-pi1-s0``, ``simil-k5``, ``operator``, ``optimum``; with
        ``shield:`` when shielded).
    kind
        ``learner``, ``decision`` (a learner of the objective decision problem, deciding
        every ``decision_minutes``), ``simil``, ``operator``, ``optimum`` or ``callable``.
    shielded
        The spec asked for the safety shield (``shield:…``).
    problem
        The observation layout and normalisation bounds the policy reads.
    learner, simil, callable, decision
        The policy itself, for the kinds that have one.
    info
        Its provenance.
    """

    spec: str
    name: str
    kind: PolicyKind
    shielded: bool
    problem: ProblemConfig
    info: PolicyInfo
    learner: Learner | None = None
    simil: SimilPolicy | None = None
    callable: BatchedPolicy | None = None
    decision: DecisionAgent | None = None

    @classmethod
    def of_callable(
        cls, policy: BatchedPolicy, name: str = "policy", problem: ProblemConfig | None = None
    ) -> PlannedPolicy:
        """A batched callable ``obs (B, stack, features) -> actions (B,)`` as a policy."""
        info = PolicyInfo("", name, "callable", "callable")
        return cls("", name, "callable", False, problem or ProblemConfig(), info, callable=policy)

    def batched(self) -> BatchedPolicy:
        """The batched callable of a deciding policy (learner, SIMIL, callable)."""
        if self.decision is not None:
            return self.decision
        if self.learner is not None:
            return self.learner.act
        if self.simil is not None:
            return self.simil.act
        if self.callable is not None:
            return self.callable
        raise InputError(f"policy {self.name}: not a batched policy")


def load_planning_policy(spec: str) -> PlannedPolicy:
    """The policy of ``spec`` (:func:`policies.catalog.load_policy`) for planning.

    ``recorded`` replays a log and decides nothing: :class:`PlanningInputError`; so do an
    unknown name and an unreadable artifact (field ``policy``).
    """
    text = spec.strip()
    shielded = text.startswith(SHIELD_PREFIX)
    inner = text.removeprefix(SHIELD_PREFIX).strip() if shielded else text
    if inner == RECORDED:
        raise PlanningInputError(
            "policy", f"policy {spec!r}: 'recorded' replays a log; it cannot plan ahead"
        )
    if shielded and inner == OPTIMUM:
        raise PlanningInputError(
            "policy", f"policy {spec!r}: the shield wraps a deciding policy, not the optimum"
        )
    try:
        policy, info = load_policy(inner)
    except InputError as exc:
        raise PlanningInputError("policy", str(exc)) from exc
    prefix = SHIELD_PREFIX if shielded else ""
    name = prefix + info.name
    default = ProblemConfig()
    if inner == OPTIMUM:
        return PlannedPolicy(text, name, "optimum", False, default, info)
    if is_mpc_spec(inner):
        return PlannedPolicy(text, name, "mpc", shielded, default, info)
    if inner == OPERATOR:
        return PlannedPolicy(text, name, "operator", shielded, default, info)
    if isinstance(policy, DecisionAgent):
        return PlannedPolicy(text, name, "decision", shielded, default, info, decision=policy)
    owner = getattr(policy, "__self__", None)
    if isinstance(owner, Learner):
        raw = owner.meta.get("problem")
        problem = ProblemConfig.from_dict(raw) if isinstance(raw, dict) else default
        network = owner.config.network
        if (network.stack, network.n_features, network.n_actions) != (
            problem.stack,
            problem.n_features,
            problem.n_actions,
        ):
            raise PlanningInputError(
                "policy", f"policy {spec!r}: its network does not read its problem's observations"
            )
        return PlannedPolicy(text, name, "learner", shielded, problem, info, learner=owner)
    if isinstance(owner, SimilPolicy):
        return PlannedPolicy(text, name, "simil", shielded, owner.problem, info, simil=owner)
    raise PlanningInputError("policy", f"policy {spec!r}: not a policy that can plan")


def _planner(
    planned: PlannedPolicy,
    tariff: Tariff | NDArray[np.float64] | None,
    model: PumpModel,
    demand: pd.Series | None = None,
    low: pd.Series | None = None,
    high: pd.Series | None = None,
) -> MPCPolicy:
    """The receding-horizon planner of an ``mpc`` spec: it plans on ``demand`` (the
    schedule's own: the request's forecast, the forecaster's P50 with its ``low`` P10 and
    ``high`` P90, or the demand model's expectation), minimising ``tariff`` unless the spec
    says ``flat``; without ``demand`` it plans only on what :meth:`MPCPolicy.plan` is given.
    ``mpc:perfect`` means nothing more here: the demand is the schedule's."""
    options = mpc_options(planned.spec.removeprefix(SHIELD_PREFIX).strip())
    if isinstance(tariff, np.ndarray):
        tariff = Tariff.time_of_use(tariff)
    source: ForecastSource = (
        _NoSource() if demand is None else KnownDemand(demand, low_m3h=low, high_m3h=high)
    )
    return MPCPolicy(
        source, None if "flat" in options else tariff, model=model, problem=planned.problem
    )


class _NoSource:
    """The source of a planner whose forecast is handed to :meth:`MPCPolicy.plan` directly."""

    def forecast(
        self, origins: Sequence[pd.Timestamp], steps: int, step_seconds: int
    ) -> NDArray[np.float64]:
        raise InputError("this planner plans only on the forecast it is given")


def _planned(policy: str | PlannedPolicy | BatchedPolicy) -> PlannedPolicy:
    if isinstance(policy, PlannedPolicy):
        return policy
    if isinstance(policy, str):
        return load_planning_policy(policy)
    if callable(policy):
        return PlannedPolicy.of_callable(policy)
    raise InputError(f"policy {policy!r}: give a spec, a PlannedPolicy or a batched callable")


def _check_problem(problem: ProblemConfig, model: PumpModel) -> None:
    if problem.actions != model.actions or problem.step_seconds != model.step_seconds:
        raise PlanningInputError(
            "policy",
            f"policy: its actions {problem.actions} and step {problem.step_seconds} s are not "
            f"the plant's {model.actions} and {model.step_seconds} s",
        )


# ---------------------------------------------------------------------- demand
def expected_demand_m3h(start: pd.Timestamp, steps: int, step_seconds: int) -> NDArray[np.float64]:
    """The demand model's expectation (m³/h) for ``steps`` steps of ``step_seconds`` from
    ``start``: what a schedule plans on when it is given no forecast.

    :func:`~simulator.demand.default_demand_m3h` depends on the time of day only: for a
    naive ``start`` on whole seconds and a step that divides the day, the values are taken
    from the day's profile (:func:`_expected_day_m3h`, computed once per step), the same
    numbers at the same indices; otherwise they are computed for the dates.
    """
    stamp = pd.Timestamp(start)
    if (
        stamp.tz is None
        and step_seconds > 0
        and _SECONDS_PER_DAY % step_seconds == 0
        and stamp.microsecond == 0
        and stamp.nanosecond == 0
    ):
        profile = _expected_day_m3h(step_seconds)
        seconds = stamp.hour * 3600 + stamp.minute * 60 + stamp.second
        index = (seconds // step_seconds + np.arange(steps, dtype=np.int64)) % len(profile)
        values: NDArray[np.float64] = profile[index]
        return values
    times = pd.date_range(start, periods=steps, freq=pd.Timedelta(seconds=step_seconds))
    return default_demand_m3h(times, step_seconds, DemandConfig())


@functools.lru_cache(maxsize=8)
def _expected_day_m3h(step_seconds: int) -> NDArray[np.float64]:
    """``(steps,)`` the demand model's expectation (m³/h) of each step of a day from 00:00
    (the same for every date), read-only; ``step_seconds`` divides the day."""
    times = pd.date_range(
        "2000-01-01", periods=_SECONDS_PER_DAY // step_seconds, freq=f"{step_seconds}s"
    )
    profile = default_demand_m3h(times, step_seconds, DemandConfig())
    profile.flags.writeable = False
    return profile


def _ahead(
    now: _Now, forecast: DemandForecast | None, steps: int
) -> tuple[NDArray[np.float64], str]:
    """Demand of the next ``steps`` steps: the forecast (held at its last value), else the
    current demand held; and which it is."""
    if forecast is None:
        return np.full(steps, now.demand_m3h), "current demand held"
    values = forecast.per_step(now.step_seconds)
    if len(values) < steps:
        values = np.concatenate((values, np.full(steps - len(values), values[-1])))
    return values[:steps].astype(np.float64), "forecast"


# ---------------------------------------------------------------------- operator
class _OperatorDecider:
    """The operator emulation as a batched policy of one episode (level decoded from obs)."""

    def __init__(self, emulation: OperatorEmulation, problem: ProblemConfig) -> None:
        self.emulation = emulation
        column = problem.feature_names.index("tank_level")
        self._column = column
        self._low, self._high = problem.feature_bounds[column]

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        level = self._low + float(obs[-1, -1, self._column]) * (self._high - self._low)
        return np.array([self.emulation.act(level)], dtype=np.int64)


def _day_volume_m3(demand_of_day: NDArray[np.float64], step: int) -> float:
    """The volume (m³) of a day's demand per step (m³/h) of ``step`` seconds."""
    return float(demand_of_day.sum() * step / 3600.0)


def _operator_at(
    now: _Now,
    engine: HydraulicEngine,
    day_demand_m3h: NDArray[np.float64],
    config: OperatorConfig | None = None,
    seed: int = 0,
) -> OperatorEmulation:
    """The emulation started at 00:00 of ``now``'s day and stepped to ``now``."""
    step = now.step_seconds
    midnight = now.time.normalize()
    shape = expected_demand_m3h(midnight, _SECONDS_PER_DAY // step, step)
    emulation = operator_for(engine, shape, config, seed=seed)
    emulation.start_day(_day_volume_m3(day_demand_m3h, step))
    before = int((now.time - midnight).total_seconds()) // step
    levels = np.full(before, now.level_m)
    known = min(before, len(now.history_level_m))
    if known:
        levels[before - known :] = now.history_level_m[len(now.history_level_m) - known :]
    for level in levels.tolist():
        emulation.act(level)
    emulation.action = now.running
    return emulation


def _resume_agent(planned: DecisionAgent, now: _Now, model: PumpModel) -> DecisionAgent:
    """A fresh copy of the decision agent standing at ``now``: the pumps used today count as
    started, the demand since 00:00 is the history's where it reaches back, else the demand
    model's."""
    agent = planned.fresh()
    step = now.step_seconds
    midnight = now.time.normalize()
    before = int((now.time - midnight).total_seconds()) // step
    so_far = expected_demand_m3h(midnight, max(before, 1), step)[:before].copy()
    known = min(before, len(now.history_demand_m3h))
    if known:
        so_far[before - known :] = now.history_demand_m3h[len(now.history_demand_m3h) - known :]
    started = [pump in now.pumps_used_today for pump in model.pump_names]
    agent.resume(
        now.time, now.running, started, float(so_far.sum() * step / 3600.0),
        now.quality_met_today,
    )  # fmt: skip
    return agent


def _day_table(
    day: pd.Timestamp, start: pd.Timestamp, demand: NDArray[np.float64], step: int
) -> NDArray[np.float64]:
    """The demand of every step of ``day`` (m³/h): ``demand`` (from ``start``) where it
    covers the day, the demand model's expectation elsewhere."""
    per_day = _SECONDS_PER_DAY // step
    table = expected_demand_m3h(day, per_day, step).copy()
    offset = int((start - day).total_seconds()) // step  # step of the day where demand[0] is
    first, last = max(0, offset), min(per_day, offset + len(demand))
    if last > first:
        table[first:last] = demand[first - offset : last - offset]
    return table


# ---------------------------------------------------------------------- recommendation
@dataclass(frozen=True)
class Recommendation:
    """The next action for the plant now (see the module docstring).

    Attributes
    ----------
    time
        The decision time (floored to the minute).
    policy, kind
        The policy's label and kind.
    action
        The action to run now: the shield's verdict with ``apply_shield``, else the
        proposal.
    policy_action
        What the policy proposed.
    scores, score_kind
        Each action's score (action order, NOP first) and what the scores are.
    shield
        The shield's verdict on the proposal.
    shield_applied
        The verdict decided ``action``.
    predicted_level_m
        Level (m) after :data:`PREDICTION_MINUTES` of ``action``.
    predicted_levels_m
        The same for every action held.
    demand_source
        ``forecast`` or ``current demand held``: the demand the prediction and the
        shield looked ahead on.
    nearest
        SIMIL only: the nearest historical situations, nearest first.
    compute_seconds
        Wall time of the recommendation (s).
    """

    time: pd.Timestamp
    policy: str
    kind: PolicyKind
    action: str
    policy_action: str
    scores: dict[str, float]
    score_kind: ScoreKind
    shield: ShieldVerdict
    shield_applied: bool
    predicted_level_m: float
    predicted_levels_m: dict[str, float]
    demand_source: str
    nearest: tuple[Situation, ...] | None
    compute_seconds: float
    horizon_minutes: int = PREDICTION_MINUTES

    @property
    def intervened(self) -> bool:
        """The shield replaced the proposal in ``action``."""
        return self.shield_applied and self.shield.intervened

    def as_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return {
            "time": self.time.isoformat(),
            "policy": self.policy,
            "kind": self.kind,
            "action": self.action,
            "policy_action": self.policy_action,
            "scores": self.scores,
            "score_kind": self.score_kind,
            "shield": self.shield.as_dict(),
            "shield_applied": self.shield_applied,
            "predicted_level_m": self.predicted_level_m,
            "predicted_levels_m": self.predicted_levels_m,
            "horizon_minutes": self.horizon_minutes,
            "demand_source": self.demand_source,
            "nearest": None if self.nearest is None else [s.as_dict() for s in self.nearest],
            "compute_seconds": self.compute_seconds,
        }


def _one_hot(model: PumpModel, action: int) -> NDArray[np.float64]:
    scores = np.zeros(model.n_actions)
    scores[action] = 1.0
    return scores


def recommend(
    policy: str | PlannedPolicy | BatchedPolicy,
    state: PlantNow,
    demand_forecast: DemandForecast | None = None,
    *,
    nearest: int = 5,
    apply_shield: bool = True,
    model: PumpModel | None = None,
    shield_config: ShieldConfig | None = None,
) -> Recommendation:
    """The action for ``state`` by ``policy`` (a spec, a loaded policy or a batched
    callable), with every action's score, the shield's verdict and the level predicted an
    hour ahead (see the module docstring).

    Parameters
    ----------
    policy
        A policy spec (:mod:`policies.catalog`), a :class:`PlannedPolicy` or a batched
        callable.
    state
        The plant now.
    demand_forecast
        Demand ahead (m³/h); default the current demand held.
    nearest
        SIMIL: how many nearest historical situations to list (0: none).
    apply_shield
        Recommend the shield's verdict rather than the bare proposal.
    model
        The tabulated pump model (default: the reference network's).
    shield_config
        The shield's settings (default :class:`ShieldConfig`).

    Raises
    ------
    PlanningInputError
        Naming the field at fault.
    """
    t0 = clock.perf_counter()
    planned = _planned(policy)
    model = model or pump_model()
    _check_problem(planned.problem, model)
    now = _now(state, model, "tank_level_m", "timestamp")
    step = model.step_seconds
    window = max(1, PREDICTION_MINUTES * 60 // step)
    ahead, source = _ahead(now, demand_forecast, window)
    situations: tuple[Situation, ...] | None = None
    score_kind: ScoreKind = "choice"
    if planned.kind == "optimum":
        steps = round(OPTIMUM_RECOMMENDATION_HOURS * 3600 / step)
        demand = _horizon_demand(now.time, steps, step, demand_forecast, strict=False)
        plan = optimum_schedule(now.plant_state(model), demand, model=model)
        proposed = int(plan.plan.actions[0])
        scores = _one_hot(model, proposed)
    elif planned.kind == "mpc":
        planner = _planner(planned, None, model)
        steps = planner.horizon_steps(now.time)
        demand = _horizon_demand(now.time, steps, step, demand_forecast, strict=False)
        forecast = np.broadcast_to(demand, (3, steps))
        checked = now.plant_state(model).checked(model)
        proposed = int(planner.plan(checked, forecast, now.level_m).actions[0])
        scores = _one_hot(model, proposed)
    elif planned.kind == "operator":
        with HydraulicEngine(build_network()) as engine:
            today = _day_table(now.time.normalize(), now.time, ahead, step)
            proposed = _operator_at(now, engine, today).act(now.level_m)
        scores = _one_hot(model, proposed)
    else:
        obs = _tracker(planned.problem, now).observe(now.level_m, now.demand_m3h)[None]
        if planned.decision is not None:
            agent = _resume_agent(planned.decision, now, model)
            actions, q = agent.scored(obs)
            proposed = int(actions[0])
            scores = q[0].astype(np.float64)
            score_kind = "q_value"
        elif planned.learner is not None:
            learner = planned.learner
            q = learner.q_values(obs)[0]
            scores = q.astype(np.float64)
            if type(learner).action_tensor is Learner.action_tensor:  # act is argmax Q
                proposed = int(np.argmax(q))
            else:  # BCQ: the argmax over the actions its imitation mask allows
                proposed = int(learner.act(obs)[0])
            score_kind = "q_value"
        elif planned.simil is not None:
            simil = planned.simil
            _, index = simil.neighbours(simil.phi(obs), simil.k)
            votes = simil.demonstrations.action[index[0]]
            scores = np.bincount(votes, minlength=model.n_actions) / simil.k
            proposed = int(simil.act(obs)[0])
            score_kind = "vote_share"
            count = max(0, min(int(nearest), len(simil)))
            situations = tuple(simil.nearest(obs, count)[0]) if count else ()
        else:
            proposed = int(planned.batched()(obs)[0])
            if not 0 <= proposed < model.n_actions:
                raise InputError(f"policy {planned.name} gave action {proposed}")
            scores = _one_hot(model, proposed)
    verdict = shield_verdict(
        now.plant_state(model), proposed, ahead, model=model, config=shield_config
    )
    action = model.actions.index(verdict.action) if apply_shield else proposed
    levels, _ = model.integrate(now.level_m, np.arange(model.n_actions), ahead)
    ends = levels[:, -1]
    return Recommendation(
        time=now.time,
        policy=planned.name,
        kind=planned.kind,
        action=model.actions[action],
        policy_action=model.actions[proposed],
        scores={name: float(s) for name, s in zip(model.actions, scores.tolist(), strict=True)},
        score_kind=score_kind,
        shield=verdict,
        shield_applied=apply_shield,
        predicted_level_m=float(ends[action]),
        predicted_levels_m={
            name: float(v) for name, v in zip(model.actions, ends.tolist(), strict=True)
        },
        demand_source=source,
        nearest=situations,
        compute_seconds=clock.perf_counter() - t0,
        horizon_minutes=window * step // 60,
    )


# ---------------------------------------------------------------------- schedule
def learned_demand(
    forecaster: DemandForecaster,
    start: pd.Timestamp,
    steps: int,
    step: int,
    history: History | None,
) -> NDArray[np.float64]:
    """``(3, steps)`` demand per engine step from ``start``: the forecaster's P50, P90 and
    P10 (the receding-horizon planner's plan, safety and overflow quantiles).

    The forecaster reads the week before the forecast's origin (``start`` floored to its
    step): the request's history demands where given, the demand model's expectation
    elsewhere — the service keeps no demand history of its own. Beyond the forecaster's
    horizon the expectation stands in.
    """
    grid = pd.Timedelta(minutes=forecaster.config.step_minutes)
    origin = start.floor(grid)
    lead = int((start - origin).total_seconds() // step)
    before = round(8 * _SECONDS_PER_DAY / step)
    first = origin - pd.Timedelta(seconds=before * step)
    past = expected_demand_m3h(first, before + lead, step)
    known = [] if history is None or history.demand_m3h is None else list(history.demand_m3h)
    if known:
        past[-len(known) :] = np.asarray(known[-len(past) :], dtype=np.float64)
    times = pd.date_range(first, periods=len(past), freq=pd.Timedelta(seconds=step))
    series = pd.Series(past, index=times).loc[: origin - pd.Timedelta(seconds=step)]
    hours = forecaster.config.horizon_hours
    issued = forecaster.predict(series, [origin], hours)
    quantiles = MPCConfig().quantiles  # plan, safety, overflow
    rows = [issued.per_step(q, step)[0, lead : lead + steps] for q in quantiles]
    ahead = np.stack(rows)
    if ahead.shape[1] < steps:
        tail_start = start + pd.Timedelta(seconds=ahead.shape[1] * step)
        tail = expected_demand_m3h(tail_start, steps - ahead.shape[1], step)
        ahead = np.concatenate((ahead, np.broadcast_to(tail, (3, len(tail)))), axis=1)
    return ahead


def _horizon_demand(
    start: pd.Timestamp,
    steps: int,
    step: int,
    forecast: DemandForecast | None,
    strict: bool = True,
) -> NDArray[np.float64]:
    """Demand per step over the horizon: the forecast, else the demand model's expectation.

    A forecast shorter than the horizon is refused (``strict``) or completed by the
    expectation; a longer one is cut.
    """
    if forecast is None:
        return expected_demand_m3h(start, steps, step)
    values = forecast.per_step(step)
    if len(values) < steps:
        if strict:
            raise PlanningInputError(
                "demand_forecast_m3h",
                f"demand_forecast_m3h: {len(forecast.values_m3h)} values of "
                f"{forecast.step_minutes} min cover {len(values) * step / 3600:g} h of the "
                f"{steps * step / 3600:g} h horizon; give at least "
                f"{math.ceil(steps * step / (forecast.step_minutes * 60))}",
            )
        rest = expected_demand_m3h(start + pd.Timedelta(seconds=len(values) * step), steps, step)
        values = np.concatenate((values, rest[: steps - len(values)]))
    return values[:steps].astype(np.float64)


@dataclass(frozen=True, eq=False)
class Schedule:
    """A plan for the next hours, simulated step by step in EPANET.

    Attributes
    ----------
    policy, kind
        The policy's label and kind.
    shielded
        It ran behind the safety shield.
    times
        Step starts.
    trace
        The engine's run (per step: action, levels, flow, power, energy …).
    actions
        Action names (NOP first).
    days
        :func:`~simulator.constraints.daily_constraints` of the run, one row per day.
    energy_kwh
        Energy of the run (kWh): the sum of the engine's step energies.
    cost
        Its cost under the tariff (currency of the tariff), ``None`` without one.
    violations
        What the run breaks, one sentence each (empty: feasible).
    demand_source
        ``forecast`` or ``demand model``.
    shield_interventions
        Steps at which the shield replaced the policy's action (``None`` unshielded).
    compute_seconds
        Wall time to plan and simulate (s).
    extra
        Figures of the optimum (terminal level, solve time, attempts).
    """

    policy: str
    kind: PolicyKind
    shielded: bool
    times: pd.DatetimeIndex
    trace: Trace
    actions: tuple[str, ...]
    days: pd.DataFrame
    energy_kwh: float
    cost: float | None
    violations: tuple[str, ...]
    demand_source: str
    shield_interventions: int | None
    compute_seconds: float
    step_seconds: int = 60
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        """The run keeps every constraint."""
        return not self.violations

    @property
    def levels_m(self) -> NDArray[np.float64]:
        """``(n + 1,)`` levels at the step boundaries (m): the start, then each step's end."""
        return np.concatenate((self.trace.tank_level_m[:1], self.trace.tank_level_end_m))

    def blocks(self) -> list[ScheduleBlock]:
        """Runs of one action ``[start, end)`` that tile the horizon without gap."""
        acts = self.trace.action
        change = np.flatnonzero(np.diff(acts)) + 1
        starts = np.concatenate(([0], change)).tolist()
        stops = np.concatenate((change, [len(acts)])).tolist()
        step = pd.Timedelta(seconds=self.step_seconds)
        return [
            ScheduleBlock(
                start=self.times[a],
                end=self.times[b - 1] + step,
                pump=self.actions[int(acts[a])],
                energy_kwh=float(self.trace.energy_kwh[a:b].sum()),
                start_level_m=float(self.trace.tank_level_m[a]),
                end_level_m=float(self.trace.tank_level_end_m[b - 1]),
            )
            for a, b in zip(starts, stops, strict=True)
        ]

    def trajectory(self, minutes: int = TRAJECTORY_MINUTES) -> list[dict[str, Any]]:
        """The predicted level every ``minutes`` from the start, and at the end (m)."""
        every = max(1, minutes * 60 // self.step_seconds)
        n = len(self.trace)
        points = list(range(0, n + 1, every))
        if points[-1] != n:
            points.append(n)
        levels = self.levels_m
        start = self.times[0]
        step = pd.Timedelta(seconds=self.step_seconds)
        return [
            {"time": (start + k * step).isoformat(), "tank_level_m": round(float(levels[k]), 4)}
            for k in points
        ]

    def day_rows(self) -> list[dict[str, Any]]:
        """The daily constraint check as plain data."""
        pumps = self.actions[1:]
        rows = []
        for date, row in self.days.iterrows():
            rows.append(
                {
                    "date": pd.Timestamp(str(date)).date().isoformat(),
                    "minutes": float(row["steps"]) * self.step_seconds / 60.0,
                    "minutes_below_safety": float(row["minutes_below_safety"]),
                    "minutes_overflow": float(row["minutes_overflow"]),
                    "quality_met": bool(row["quality_met"]),
                    "min_level_m": round(float(row["min_level_m"]), 4),
                    "max_level_m": round(float(row["max_level_m"]), 4),
                    "switches": int(row["switches"]),
                    "pump_starts": {p: int(row[f"starts_{p}"]) for p in pumps},
                    "simultaneous_pump_minutes": float(row["simultaneous_pump_minutes"]),
                    "violating": bool(row["violating"]),
                }
            )
        return rows

    def summary(self, trajectory_minutes: int = TRAJECTORY_MINUTES) -> dict[str, Any]:
        """Everything but the per-step arrays, as plain data for JSON."""
        levels = self.levels_m
        step_hours = self.step_seconds / 3600.0
        return {
            "policy": self.policy,
            "kind": self.kind,
            "shielded": self.shielded,
            "start": self.times[0].isoformat(),
            "end": (self.times[-1] + pd.Timedelta(seconds=self.step_seconds)).isoformat(),
            "horizon_hours": len(self.times) * step_hours,
            "step_seconds": self.step_seconds,
            "demand_source": self.demand_source,
            "initial_level_m": float(levels[0]),
            "end_level_m": float(levels[-1]),
            "min_level_m": float(levels.min()),
            "max_level_m": float(levels.max()),
            "energy_kwh": self.energy_kwh,
            "cost": self.cost,
            "pumped_m3": float(self.trace.flow_m3h.sum() * step_hours),
            "demand_m3": float(self.trace.demand_m3h.sum() * step_hours),
            "blocks": [b.as_dict() for b in self.blocks()],
            "trajectory": self.trajectory(trajectory_minutes),
            "constraints": {
                "feasible": self.feasible,
                "violations": list(self.violations),
                "days": self.day_rows(),
            },
            "shield_interventions": self.shield_interventions,
            "compute_seconds": self.compute_seconds,
            **self.extra,
        }


def _from_optimum(
    result: OptimumSchedule, planned: PlannedPolicy, source: str, seconds: float
) -> Schedule:
    return Schedule(
        policy=planned.name,
        kind="optimum",
        shielded=False,
        times=result.times,
        trace=result.trace,
        actions=result.actions,
        days=result.days,
        energy_kwh=result.energy_kwh,
        cost=result.cost,
        violations=result.violations,
        demand_source=source,
        shield_interventions=None,
        compute_seconds=seconds,
        step_seconds=result.step_seconds,
        extra={
            "terminal_level_m": result.terminal_level_m,
            "model_energy_kwh": result.plan.energy_kwh,
            "solve_seconds": result.solve_seconds,
            "attempts": result.attempts,
        },
    )


def _trace(actions: Sequence[int], rows: Sequence[StepResult]) -> Trace:
    """A :class:`Trace` of ``engine.step`` results."""
    table = np.array(
        [
            (r.tank_level_m, r.tank_level_end_m, r.flow_m3h, r.demand_m3h, r.power_kw,
             r.energy_kwh, r.head_m, r.overflow, r.empty, r.warning)
            for r in rows
        ],
        dtype=np.float64,
    )  # fmt: skip
    return Trace(
        action=np.asarray(actions, dtype=np.int64),
        tank_level_m=table[:, 0].copy(),
        tank_level_end_m=table[:, 1].copy(),
        flow_m3h=table[:, 2].copy(),
        demand_m3h=table[:, 3].copy(),
        power_kw=table[:, 4].copy(),
        energy_kwh=table[:, 5].copy(),
        head_m=table[:, 6].copy(),
        overflow=table[:, 7] != 0,
        empty=table[:, 8] != 0,
        warning=table[:, 9].astype(np.int64),
    )


def _steps_of(horizon_hours: float, step: int) -> int:
    try:
        hours = float(horizon_hours)
    except (TypeError, ValueError):
        raise PlanningInputError("horizon_hours", f"horizon_hours {horizon_hours!r}") from None
    if not (math.isfinite(hours) and 0 < hours <= MAX_HORIZON_HOURS):
        raise PlanningInputError(
            "horizon_hours",
            f"horizon_hours {horizon_hours!r}: it must lie in (0, {MAX_HORIZON_HOURS:g}] h",
        )
    steps = hours * 3600.0 / step
    if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
        raise PlanningInputError(
            "horizon_hours",
            f"horizon_hours {horizon_hours!r}: it must be a whole number of {step} s steps",
        )
    return round(steps)


def policy_schedule(
    policy: str | PlannedPolicy | BatchedPolicy,
    start: pd.Timestamp | str,
    initial_level_m: float,
    horizon_hours: float = 24.0,
    demand_forecast: DemandForecast | None = None,
    history: History | None = None,
    tariff: TariffLike = None,
    shield: bool = False,
    *,
    running_pump: str | None = None,
    terminal_level_m: float | None = None,
    model: PumpModel | None = None,
    engine: HydraulicEngine | None = None,
    shield_config: ShieldConfig | None = None,
    optimum_config: OptimumConfig | None = None,
    forecaster: DemandForecaster | None = None,
) -> Schedule:
    """The plan of ``policy`` from ``start`` over ``horizon_hours`` (see the module docstring).

    Parameters
    ----------
    policy
        A spec (``optimum``, ``operator``, an artifact, ``shield:…``), a
        :class:`PlannedPolicy` or a batched callable.
    start
        Start time, naive plant time (floored to the minute).
    initial_level_m
        Tank level at the start (m).
    horizon_hours
        Length (h), at most 48, a whole number of minutes.
    demand_forecast
        Demand ahead from ``start`` (m³/h), covering the horizon; without one the
        ``forecaster``'s P50 (:func:`learned_demand`), else the demand model's expectation
        for those dates.
    history
        The steps before ``start`` (for the observation stack and today's pumps).
    tariff
        A :class:`~simulator.tariff.Tariff` (or 24 prices per kWh, one per clock hour):
        the schedule's cost, and the objective of ``optimum`` and ``mpc``.
    shield
        Run the policy behind the safety shield (as a ``shield:`` spec does); the optimum
        is never shielded (it keeps the limits by construction).
    running_pump
        The action running until ``start`` (default: the history's last, else ``NOP``).
    terminal_level_m
        Optimum only: end at least at this level (m); default the start level.
    model, engine
        The pump table and an engine to reuse (reset here); defaults: the reference's.
    shield_config, optimum_config
        Settings of the shield and of the optimum's DP.
    forecaster
        The learned demand forecaster the plan uses when no ``demand_forecast`` is given;
        ``mpc`` keeps its band from the P10 and P90.

    Raises
    ------
    PlanningInputError
        Naming the field at fault.
    """
    t0 = clock.perf_counter()
    planned = _planned(policy)
    model = model or pump_model()
    _check_problem(planned.problem, model)
    step = model.step_seconds
    steps = _steps_of(horizon_hours, step)
    start_time = _check_time(start, "start", step)
    demand = _horizon_demand(start_time, steps, step, demand_forecast)
    source = "demand model" if demand_forecast is None else "forecast"
    quantiles: NDArray[np.float64] | None = None
    if demand_forecast is None and forecaster is not None:
        # mpc plans on beyond the horizon: the forecast runs as far as it reaches
        ahead_steps = steps + (planned.kind == "mpc") * round(_SECONDS_PER_DAY * 2 / step)
        try:
            quantiles = learned_demand(forecaster, start_time, ahead_steps, step, history)
        except InputError as exc:
            raise PlanningInputError(
                "start", f"the demand forecaster cannot forecast: {exc}"
            ) from exc
        demand, source = quantiles[0, :steps].copy(), "forecaster"
    try:
        prices = check_tariff(tariff)
    except InputError as exc:
        raise PlanningInputError("tariff_eur_kwh", str(exc)) from exc
    state = PlantNow(start_time, initial_level_m, float(demand[0]), running_pump, history)
    now = _now(state, model, "initial_level_m", "start")
    if terminal_level_m is not None:
        _check_level(model, terminal_level_m, "terminal_level_m")
    own_engine = engine is None
    runner = engine if engine is not None else HydraulicEngine(build_network())
    try:
        if planned.kind == "optimum":
            result = optimum_schedule(
                now.plant_state(model), demand, terminal_level_m=terminal_level_m,
                tariff_per_kwh=prices, config=optimum_config, model=model, engine=runner,
            )  # fmt: skip
            return _from_optimum(result, planned, source, clock.perf_counter() - t0)
        return _rollout(
            planned, now, demand, prices, shield or planned.shielded, model, runner,
            shield_config, source, t0, quantiles,
        )  # fmt: skip
    finally:
        if own_engine:
            runner.close()


def _rollout(
    planned: PlannedPolicy,
    now: _Now,
    demand: NDArray[np.float64],
    prices: Tariff | NDArray[np.float64] | None,
    shielded: bool,
    model: PumpModel,
    engine: HydraulicEngine,
    shield_config: ShieldConfig | None,
    source: str,
    t0: float,
    quantiles: NDArray[np.float64] | None = None,
) -> Schedule:
    """Roll ``planned`` out step by step in ``engine``; ``mpc`` plans on ``quantiles``
    (P50, P90, P10 from the start, at least the horizon long) where given, else on
    ``demand``."""
    step = now.step_seconds
    steps = len(demand)
    times = pd.date_range(now.time, periods=steps, freq=pd.Timedelta(seconds=step))
    days = [pd.Timestamp(d) for d in pd.DatetimeIndex(times.normalize()).unique()]
    tables = {day: _day_table(day, now.time, demand, step) for day in days}
    emulation: OperatorEmulation | None = None
    decide: BatchedPolicy
    if planned.kind == "mpc":
        if quantiles is None:
            planner = _planner(planned, prices, model, pd.Series(demand, index=times))
        else:
            index = pd.date_range(now.time, periods=quantiles.shape[1], freq=f"{step}s")
            median, high, low = (pd.Series(q, index=index) for q in quantiles)
            planner = _planner(planned, prices, model, median, low, high)
        planner.start_days([now.time.normalize()])
        decide = planner
    elif planned.kind == "operator":
        emulation = _operator_at(now, engine, tables[days[0]])
        decide = _OperatorDecider(emulation, planned.problem)
    elif planned.decision is not None:
        decide = _resume_agent(planned.decision, now, model)
    else:
        decide = planned.batched()
    guard: SafetyShield | None = None
    if shielded:
        guard = SafetyShield(decide, model, shield_config, planned.problem)
        guard.set_demand(tables[days[0]][None, :])
        decide = guard
    engine.reset(now.level_m)
    tracker = _tracker(planned.problem, now)
    level = now.level_m
    taken: list[int] = []
    rows: list[StepResult] = []
    n_actions = model.n_actions
    midnight = np.asarray(times.hour == 0) & np.asarray(times.minute == 0)
    demand_list = demand.tolist()
    for t in range(steps):
        if t and midnight[t]:
            day = pd.Timestamp(times[t])
            if guard is not None:
                guard.set_demand(tables[day][None, :])
            if emulation is not None:
                emulation.start_day(_day_volume_m3(tables[day], step))
        obs = tracker.observe(level, demand_list[t])
        action = int(decide(obs[None])[0])
        if not 0 <= action < n_actions:
            raise InputError(f"policy {planned.name} gave action {action} at step {t}")
        result = engine.step(action, demand_list[t])
        tracker.record(action)
        level = result.tank_level_end_m
        taken.append(action)
        rows.append(result)
    trace = _trace(taken, rows)
    pumps = model.pump_names
    before = pumps_on_from_actions(np.array([now.running]), len(pumps))[0]
    limits = planned.problem.limits
    table = daily_constraints(
        times, trace.tank_level_m, pumps_on_from_actions(trace.action, len(pumps)), pumps,
        model.max_level_m, step, limits, level_end_m=trace.tank_level_end_m,
        overflow=trace.overflow, previous_on=before,
    )  # fmt: skip
    end = times[-1] + pd.Timedelta(seconds=step)
    cost = None
    if prices is not None:
        cost = float((trace.energy_kwh * step_prices(times, prices)).sum())
    used_before = set(now.pumps_used_today) - {model.actions[now.running]}
    problems = day_problems(
        table, model.pump_names, end, limits, now.quality_met_today, used_before
    )
    return Schedule(
        policy=planned.name if not shielded or planned.shielded else SHIELD_PREFIX + planned.name,
        kind=planned.kind,
        shielded=shielded,
        times=times,
        trace=trace,
        actions=model.actions,
        days=table,
        energy_kwh=float(trace.energy_kwh.sum()),
        cost=cost,
        violations=tuple(problems),
        demand_source=source,
        shield_interventions=None if guard is None else guard.total_interventions,
        compute_seconds=clock.perf_counter() - t0,
        step_seconds=step,
    )
