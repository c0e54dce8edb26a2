r"""The receding-horizon policy ``mpc``: re-plan the optimum on a demand forecast every hour.

Every ``replan_minutes`` (60 by default) the policy solves the dynamic programme of
:mod:`policies.optimum` over at least the next ``horizon_hours`` (24 h) from the plant's
current state — tank level, running pump, the pumps already started today and whether the
water-quality condition is met today — on a demand forecast, and applies the plan until
the next re-plan. Nothing else is learned: the plan is as good as the forecast.

The forecast and its band
-------------------------
A :class:`ForecastSource` gives, for each re-plan, the demand per engine step at three
quantiles: the plan's (P50), the high one (P90) and the low one (P10). The DP plans on
the P50 and keeps the safety limit against the P90 and the overflow limit against the P10:
if the demand ran at its high quantile from the re-plan on, the tank would hold

.. math::

    r_t = \frac{\Delta t}{A} \sum_{s \le t} \left( d^{90}_s - d^{50}_s \right)

metres less than planned at step t (and :math:`l_t`, the same sum of
:math:`d^{50}_s - d^{10}_s`, more on the low side), so the DP keeps
:math:`h_t - r_t \ge h_{safe} + m_s` and :math:`h_t + l_t \le h_{max} - m_o` — the
:class:`~policies.optimum.Band`. The sums treat the forecast errors of the steps as fully
correlated (a day that runs high runs high all along, as demand does); both are capped at
``max_band_m`` so that a long horizon keeps a feasible band. The pump model's flow depends
on the level only weakly, which this shift of the trajectory neglects; the planner re-plans
every hour from the true level and the shield stands behind it.

The quality condition (below 5 m once per operating day) is planned on the P50 trajectory.

The horizon and its end
-----------------------
A plan made during operating day d runs at least ``horizon_hours`` and on to the next
midnight: to the end of day d + 1 (48 h at 00:00, 25 h at 23:00), and it must end there at
least at the level day d started with. Every plan of a day thus solves the same problem
from a later state, so with a perfect forecast each re-plan continues the plan before it
(the principle of optimality); a plain rolling 24 h window, whose end moves every hour,
re-plans the night's pumping again and again and pumped 2 % more over three test days
(measured while building this). The evaluation's stored-water correction prices any
difference between the day's end level and the record's.

Re-plans
--------
An episode re-plans when it has no plan, when ``replan_minutes`` have passed since its last
plan, and, at most every ``min_replan_minutes``, when the action that ran differs from the
plan's (the shield, or an operator, overrode it: the plan no longer describes the plant).
At each re-plan the forecast is made for all episodes that re-plan at once (one batched
call of the forecaster), then one DP per episode.

Sources
-------
:class:`ModelForecast`
    the learned quantile forecaster (:class:`~policies.forecast.DemandForecaster`), issued
    at the re-plan time from the demand measured before it;
:class:`KnownDemand`
    a given demand series: the true demand (a perfect forecast: every quantile the same),
    a scaled one (``scale=0.8``: a forecast that under-predicts by 20 %), or a schedule
    request's forecast with its own band.
"""

from __future__ import annotations

import math
import time as clock
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from policies.optimum import Band, OptimumConfig, Plan, plan_schedule
from policies.pump_model import CheckedState, PumpModel, pump_model
from simulator.errors import InputError
from simulator.problem import ProblemConfig
from simulator.tariff import Tariff

if TYPE_CHECKING:  # scikit-learn loads only where a learned forecast is used
    from policies.forecast import DemandForecaster

__all__ = [
    "FORECASTER_FILE",
    "MPC",
    "MPC_OPTIONS",
    "PLAN_DEFAULTS",
    "ForecastSource",
    "KnownDemand",
    "MPCConfig",
    "MPCPolicy",
    "ModelForecast",
    "band_of",
    "dataset_mpc",
    "demand_series",
    "is_mpc_spec",
    "mpc_options",
]

#: The policy id of the receding-horizon planner.
MPC = "mpc"
#: The DP settings of a re-plan that differ from the perfect-foresight optimum's: a 5 cm
#: level grid and two polish rounds make a 47 h plan about 0.4 s instead of 0.8 s (the
#: energy differs by 0.03 % on a summer plan); the hourly re-plan corrects the rest.
PLAN_DEFAULTS: dict[str, Any] = {"level_step_m": 0.05, "polish_rounds": 2}


@dataclass(frozen=True)
class MPCConfig:
    """How the receding-horizon planner plans.

    Parameters
    ----------
    replan_minutes
        Time between re-plans (min).
    min_replan_minutes
        Shortest time between re-plans when the plant deviates from the plan (min).
    horizon_hours
        The shortest look-ahead of a plan (h); each plan runs on from there to the next
        midnight, so ``horizon_hours`` + 24 must not exceed the optimum's
        ``max_horizon_hours``.
    plan_quantile, safety_quantile, overflow_quantile
        The forecast quantiles the DP plans on, keeps the safety limit against and keeps
        the overflow limit against.
    max_band_m
        Cap of the band's raise and lowering of the limits (m).
    optimum
        The DP's settings.
    """

    replan_minutes: int = 60
    min_replan_minutes: int = 15
    horizon_hours: float = 24.0
    plan_quantile: float = 0.5
    safety_quantile: float = 0.9
    overflow_quantile: float = 0.1
    max_band_m: float = 1.5
    optimum: OptimumConfig = field(default_factory=lambda: OptimumConfig(**PLAN_DEFAULTS))

    def __post_init__(self) -> None:
        for name in ("replan_minutes", "min_replan_minutes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"mpc {name} {value!r}: it must be a whole number of minutes >= 1")
        hours = self.horizon_hours
        longest = self.optimum.max_horizon_hours - 24.0
        if not (math.isfinite(hours) and 0 < hours <= longest):
            raise InputError(
                f"mpc horizon_hours {hours!r}: it must lie in (0, {longest:g}] h (plans run "
                "on to the next midnight, at most the optimum's max_horizon_hours)"
            )
        for name in ("plan_quantile", "safety_quantile", "overflow_quantile"):
            q = getattr(self, name)
            if not (math.isfinite(q) and 0.0 < q < 1.0):
                raise InputError(f"mpc {name} {q!r}: a quantile strictly between 0 and 1")
        if not self.overflow_quantile <= self.plan_quantile <= self.safety_quantile:
            raise InputError(
                "mpc quantiles: give overflow_quantile <= plan_quantile <= safety_quantile "
                f"(got {self.overflow_quantile}, {self.plan_quantile}, {self.safety_quantile})"
            )
        if not (math.isfinite(self.max_band_m) and self.max_band_m >= 0):
            raise InputError(f"mpc max_band_m {self.max_band_m!r}: a finite number >= 0 (m)")

    @property
    def quantiles(self) -> tuple[float, float, float]:
        """(plan, safety, overflow) quantiles."""
        return (self.plan_quantile, self.safety_quantile, self.overflow_quantile)


class ForecastSource(Protocol):
    """Demand forecasts for re-plans."""

    def forecast(
        self, origins: Sequence[pd.Timestamp], steps: int, step_seconds: int
    ) -> NDArray[np.float64]:
        """``(B, 3, S)`` demand (m³/h) per engine step from each origin: the plan's, the
        safety and the overflow quantile (:attr:`MPCConfig.quantiles`); S ≤ ``steps`` where
        the source ends earlier (at least one step)."""
        ...


@dataclass(frozen=True, eq=False)
class KnownDemand:
    """A given demand series as the forecast: ``demand_m3h`` (regular, naive times) × ``scale``.

    Without ``low_m3h``/``high_m3h`` every quantile is the same series (a perfect forecast
    when it is the true demand). Near the series' end the forecast is cut short.
    """

    demand_m3h: pd.Series
    scale: float = 1.0
    low_m3h: pd.Series | None = None
    high_m3h: pd.Series | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale >= 0):
            raise InputError(f"known demand scale {self.scale!r}: a finite number >= 0")
        for name in ("demand_m3h", "low_m3h", "high_m3h"):
            series = getattr(self, name)
            if series is None:
                continue
            if not isinstance(series.index, pd.DatetimeIndex) or len(series) == 0:
                raise InputError(f"known demand {name}: a non-empty series on a DatetimeIndex")
            values = series.to_numpy(dtype=float)
            if not np.isfinite(values).all() or (values < 0).any():
                raise InputError(f"known demand {name}: finite values >= 0 (m³/h)")
            if name != "demand_m3h" and not series.index.equals(self.demand_m3h.index):
                raise InputError(f"known demand {name}: it must have the demand's index")

    def forecast(
        self, origins: Sequence[pd.Timestamp], steps: int, step_seconds: int
    ) -> NDArray[np.float64]:
        index = pd.DatetimeIndex(self.demand_m3h.index)
        positions = index.get_indexer(pd.DatetimeIndex(list(origins)))
        if (positions < 0).any():
            missing = pd.DatetimeIndex(list(origins))[positions < 0][0]
            raise InputError(
                f"known demand: no value at {missing} (the series covers {index[0]} to "
                f"{index[-1]} at its own step)"
            )
        length = min(steps, len(index) - int(positions.max()))
        series = [self.demand_m3h, self.high_m3h, self.low_m3h]
        values = [s.to_numpy(dtype=float) if s is not None else None for s in series]
        plan = values[0]
        assert plan is not None
        rows = positions[:, None] + np.arange(length)[None, :]
        out = np.empty((len(positions), 3, length))
        for j, v in enumerate(values):
            out[:, j] = (plan if v is None else v)[rows]
        result: NDArray[np.float64] = out * self.scale
        return result


@dataclass(frozen=True, eq=False)
class ModelForecast:
    """The learned forecaster's quantiles, issued at each origin from ``history_m3h`` (the
    demand measured: only what lies before an origin is used)."""

    forecaster: DemandForecaster
    history_m3h: pd.Series
    quantiles: tuple[float, float, float] = field(default_factory=lambda: MPCConfig().quantiles)

    def forecast(
        self, origins: Sequence[pd.Timestamp], steps: int, step_seconds: int
    ) -> NDArray[np.float64]:
        """Each forecast is issued at its origin floored to the forecaster's step (a re-plan
        after a deviation falls between steps) and read from the origin on; it is cut
        short where the forecaster's horizon ends."""
        config = self.forecaster.config
        times = pd.DatetimeIndex(list(origins))
        issued_at = times.floor(pd.Timedelta(minutes=config.step_minutes))
        lead = np.asarray((times - issued_at).total_seconds(), dtype=np.int64) // step_seconds
        length = min(steps, round(config.horizon_hours * 3600 / step_seconds) - int(lead.max()))
        hours = min(config.horizon_hours, (steps + int(lead.max())) * step_seconds / 3600.0)
        issued = self.forecaster.predict(self.history_m3h, issued_at, hours)
        out = np.empty((len(times), 3, length))
        for j, q in enumerate(self.quantiles):
            values = issued.per_step(q, step_seconds)
            for b in range(len(times)):
                out[b, j] = values[b, lead[b] : lead[b] + length]
        return out


def band_of(
    forecast: NDArray[np.float64], step_seconds: int, tank_area_m2: float, cap_m: float
) -> Band:
    """The :class:`~policies.optimum.Band` of one ``(3, S)`` forecast (see module doc), m."""
    scale = step_seconds / 3600.0 / tank_area_m2
    raise_m = np.minimum(np.cumsum(np.maximum(forecast[1] - forecast[0], 0.0)) * scale, cap_m)
    lower_m = np.minimum(np.cumsum(np.maximum(forecast[0] - forecast[2], 0.0)) * scale, cap_m)
    return Band(raise_m, lower_m)


class MPCPolicy:
    """The receding-horizon planner as a batched policy (see the module docstring).

    :func:`policies.evaluation.evaluate` calls :meth:`start_days` with the episodes' dates
    before the first step (their demand is not used: the forecast comes from ``source``);
    each call then reads level, previous action and time of day from the observation
    (:mod:`simulator.problem`'s layout), keeps per episode the pumps used today and the
    quality flag, and re-plans the episodes that are due.

    Parameters
    ----------
    source
        The forecasts (:class:`ModelForecast`, :class:`KnownDemand`).
    tariff
        The tariff the plans minimise the cost of (``None``: energy).
    config
        Re-plan period, horizon, quantiles, DP settings.
    model
        The tabulated pump model (default: the reference network's).
    problem
        The observation layout and the operating limits.

    Attributes
    ----------
    replans
        ``(B,)`` plans made per episode since :meth:`start_days`.
    plan_seconds
        Wall time of every DP solve (s), for the benchmark.
    """

    name = MPC

    def __init__(
        self,
        source: ForecastSource,
        tariff: Tariff | None = None,
        config: MPCConfig | None = None,
        model: PumpModel | None = None,
        problem: ProblemConfig | None = None,
    ) -> None:
        self.source = source
        self.tariff = tariff
        self.problem = problem or ProblemConfig()
        self.config = config or MPCConfig(
            optimum=OptimumConfig(limits=self.problem.limits, **PLAN_DEFAULTS)
        )
        self.model = model or pump_model()
        if self.problem.actions != self.model.actions:
            raise InputError(
                f"mpc: the problem's actions {self.problem.actions} are not the pump "
                f"model's {self.model.actions}"
            )
        names = self.problem.feature_names
        bounds = self.problem.feature_bounds
        self._columns = {
            name: (names.index(name), bounds[names.index(name)])
            for name in ("tank_level", "previous_action", "time_of_day")
        }
        self.plan_seconds: list[float] = []
        self.start_days([])

    # ------------------------------------------------------------------ state
    def start_days(self, dates: Sequence[Any], demand_m3h: object = None) -> None:
        """New episodes starting at 00:00 of ``dates``; ``demand_m3h`` is ignored."""
        batch = len(dates)
        self._day = [pd.Timestamp(d).normalize() for d in dates]
        self._last_minute = np.full(batch, -1, dtype=np.int64)
        self._used = np.zeros(batch, dtype=np.int64)
        self._running = np.zeros(batch, dtype=np.int64)
        self._quality = np.zeros(batch, dtype=bool)
        self._day_level = np.zeros(batch)
        self._plans: list[Plan | None] = [None] * batch
        self._plan_time = [pd.Timestamp(0)] * batch
        self.replans = np.zeros(batch, dtype=np.int64)

    def _decode(self, obs: NDArray[np.float32], name: str) -> NDArray[np.float64]:
        column, (low, high) = self._columns[name]
        result: NDArray[np.float64] = low + obs[:, -1, column].astype(np.float64) * (high - low)
        return result

    def state_of(self, b: int, time: pd.Timestamp, level: float, previous: int) -> CheckedState:
        """Episode ``b``'s plant state at ``time`` (what a re-plan starts from): the pumps
        *started* today, so a pump that ran on over midnight may still stop and start once
        today (as :func:`simulator.constraints.day_problems` counts)."""
        level = min(max(level, self.model.min_level_m), self.model.max_level_m)
        return CheckedState(time, level, previous, int(self._used[b]), bool(self._quality[b]))

    # ------------------------------------------------------------------ planning
    def horizon_steps(self, time: pd.Timestamp) -> int:
        """Engine steps of a plan made at ``time``: ``horizon_hours`` and on to midnight."""
        end = (time + pd.Timedelta(hours=self.config.horizon_hours)).normalize()
        end += pd.Timedelta(days=1)
        return int((end - time).total_seconds() // self.model.step_seconds)

    def plan(
        self, state: CheckedState, forecast: NDArray[np.float64], terminal_level_m: float
    ) -> Plan:
        """One re-plan from ``state`` on a ``(3, S)`` forecast per engine step, to end at or
        above ``terminal_level_m`` (m)."""
        band = band_of(
            forecast, self.model.step_seconds, self.model.tank_area_m2, self.config.max_band_m
        )
        t0 = clock.perf_counter()
        result = plan_schedule(
            self.model,
            state,
            forecast[0],
            terminal_level_m=terminal_level_m,
            tariff_per_kwh=self.tariff,
            config=self.config.optimum,
            band=band,
        )
        self.plan_seconds.append(clock.perf_counter() - t0)
        return result

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        """The plans' actions (B,) for observation stacks (B, stack, features)."""
        batch = len(obs)
        if batch != len(self._day):
            raise InputError(
                f"mpc: {len(self._day)} episodes started, got {batch} observations: "
                "call start_days first"
            )
        level = np.clip(self._decode(obs, "tank_level"), self.model.min_level_m, None)
        previous = np.rint(self._decode(obs, "previous_action")).astype(np.int64)
        minute = np.rint(self._decode(obs, "time_of_day")).astype(np.int64)
        step_minutes = self.model.step_seconds / 60.0
        quality_m = self.config.optimum.limits.quality_level_m
        due: list[int] = []
        times: list[pd.Timestamp] = []
        for b in range(batch):
            m = int(minute[b])
            if m < self._last_minute[b]:  # a new day of a multi-day rollout
                self._day[b] += pd.Timedelta(days=1)
            first = self._last_minute[b] < 0
            self._last_minute[b] = m
            if m == 0 or first:  # a new operating day: nothing started, quality not yet met
                self._used[b] = 0
                self._quality[b] = False
                self._day_level[b] = float(level[b])
                # a pump running at 00:00 was started the day before; one found running at
                # a rollout's start during the day counts as started today
                self._running[b] = int(previous[b]) if m == 0 else 0
            if previous[b] and previous[b] != self._running[b]:  # a start
                self._used[b] |= 1 << (int(previous[b]) - 1)
            self._running[b] = int(previous[b])
            self._quality[b] |= bool(level[b] < quality_m)
            now = self._day[b] + pd.Timedelta(minutes=m)
            times.append(now)
            plan = self._plans[b]
            if plan is None:
                due.append(b)
                continue
            since = (now - self._plan_time[b]).total_seconds() / 60.0
            k = round(since / step_minutes)
            deviated = (
                k >= 1 and int(plan.actions[min(k - 1, len(plan.actions) - 1)]) != previous[b]
            )
            if (
                since >= self.config.replan_minutes
                or k >= len(plan.actions)
                or (deviated and since >= self.config.min_replan_minutes)
            ):
                due.append(b)
        if due:
            steps = [self.horizon_steps(times[b]) for b in due]
            forecasts = self.source.forecast(
                [times[b] for b in due], max(steps), self.model.step_seconds
            )
            for j, b in enumerate(due):
                state = self.state_of(b, times[b], float(level[b]), int(previous[b]))
                ahead = forecasts[j][:, : steps[j]]
                self._plans[b] = self.plan(state, ahead, float(self._day_level[b]))
                self._plan_time[b] = times[b]
                self.replans[b] += 1
        actions = np.empty(batch, dtype=np.int64)
        for b in range(batch):
            plan = self._plans[b]
            assert plan is not None
            k = round((times[b] - self._plan_time[b]).total_seconds() / 60.0 / step_minutes)
            actions[b] = plan.actions[min(k, len(plan.actions) - 1)]
        return actions


# ---------------------------------------------------------------------- specs
#: Where ``pumpsched forecast train DATA`` keeps a data set's forecaster (in DATA).
FORECASTER_FILE = "forecaster.joblib"
#: The options of an ``mpc`` spec: ``mpc:flat`` plans on energy whatever the tariff the
#: evaluation prices with; ``mpc:perfect`` plans on the true demand (a perfect forecast).
MPC_OPTIONS = ("flat", "perfect")


def is_mpc_spec(spec: str) -> bool:
    """``spec`` names the receding-horizon planner (``mpc`` or ``mpc:OPTION,…``)."""
    return spec == MPC or spec.startswith(MPC + ":")


def mpc_options(spec: str) -> frozenset[str]:
    """The options of an ``mpc`` spec; ``InputError`` naming an unknown one."""
    if not is_mpc_spec(spec):
        raise InputError(f"policy {spec!r} is not an mpc spec")
    text = spec.removeprefix(MPC).removeprefix(":")
    options = frozenset(o.strip() for o in text.split(",") if o.strip())
    unknown = sorted(options - set(MPC_OPTIONS))
    if unknown:
        raise InputError(
            f"policy {spec!r}: unknown mpc option(s) {', '.join(unknown)}; known: "
            f"{', '.join(MPC_OPTIONS)} (e.g. mpc:flat or mpc:perfect,flat)"
        )
    return options


def demand_series(frame: pd.DataFrame) -> pd.Series:
    """A data set's measured demand (m³/h) by step start."""
    return pd.Series(
        frame["demand_m3h"].to_numpy(dtype=float), index=pd.DatetimeIndex(frame["timestamp"])
    )


def dataset_mpc(
    spec: str,
    frame: pd.DataFrame,
    folder: str | Path | None,
    tariff: Tariff | None,
    problem: ProblemConfig | None = None,
    model: PumpModel | None = None,
) -> MPCPolicy:
    """The planner of ``spec`` for evaluating on a data set (its ``frame`` and directory
    ``folder``): it forecasts with the set's forecaster (``folder/forecaster.joblib``) from
    the set's measured demand before each re-plan, or (``perfect``) takes the true demand;
    it minimises ``tariff``'s cost unless ``flat``."""
    options = mpc_options(spec)
    demand = demand_series(frame)
    source: ForecastSource
    if "perfect" in options:
        source = KnownDemand(demand)
    else:
        from policies.forecast import DemandForecaster

        if folder is None:
            raise InputError(f"policy {spec!r}: the data set has no directory to hold a forecaster")
        path = Path(folder) / FORECASTER_FILE
        if not path.is_file():
            raise InputError(
                f"policy {spec!r}: no forecaster at {path}; train one with "
                f"`pumpsched forecast train {folder}` (or use mpc:perfect)"
            )
        source = ModelForecast(DemandForecaster.load(path), demand)
    return MPCPolicy(source, None if "flat" in options else tariff, model=model, problem=problem)
