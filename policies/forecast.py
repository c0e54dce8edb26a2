"""Probabilistic demand forecasts: P10/P50/P90 of the next 24–48 h, learned from history.

The model
---------
The forecast of origin :math:`o` (a time on the step grid, e.g. every 15 min) is, for
each step :math:`τ = o + s·Δ` (:math:`s = 0 … S − 1`, :math:`Δ` = ``step_minutes``), the
mean demand (m³/h) over :math:`[τ, τ + Δ)` at each quantile :math:`q` of
``ForecastConfig.quantiles``. One scikit-learn
:class:`~sklearn.ensemble.HistGradientBoostingRegressor` per quantile
(``loss="quantile"``) maps the features of a pair (origin, target step) to the target
step's mean demand divided by the level :math:`\\bar y_{7d}(o)`, the mean demand of the
7 days before :math:`o`; the forecast is that ratio times the level. Working in ratios
lets a model trained on one period serve another of a different level (season, growth of
the city). The quantiles of a pair are sorted afterwards, so P10 ≤ P50 ≤ P90 always.

Training pairs are every origin ``origin_every_hours`` apart (from midnight) with at least
7 days of history, times every lead of the horizon whose target step lies in the training
period, of which ``max_rows`` are drawn at random (seeded); a model never sees history at
or after its origin, so serving is the same computation as training.

The features of the pair (:math:`o`, :math:`τ`), lead :math:`ℓ = τ − o`
-------------------------------------------------------------------------------
Calendar of :math:`τ`: minute of day, weekday, day type (working day, Saturday, Sunday or
public holiday), holiday flag, the day before / after a holiday flags (public holidays of
``holiday_region``, :func:`simulator.demand.holidays`), month, day of year. The lead
:math:`ℓ` in hours (the step's start). Known at :math:`o`, as ratios to the level
:math:`\\bar y_{7d}(o)`: the step mean one week earlier, :math:`y(τ − 168\\,h)`; the step
mean :math:`y(τ − k·24\\,h)` with the smallest :math:`k ≥ 1` before :math:`o` and the day
type of that day; the mean of the same step of the day over the 7 days before :math:`o`
and over those of them of :math:`τ`'s day type; the mean demand of the 24 h, of the hour
and of the step before :math:`o`. And the level :math:`\\bar y_{7d}(o)` itself (m³/h).
The per-minute history is first aggregated to step means; a step without any sample
(a gap) is missing, which the trees handle.

Scores (:func:`evaluate_forecaster`)
------------------------------------
With :math:`y` the actual mean demand of a step and :math:`\\hat y` a forecast of it:

* the quantile (pinball) loss of quantile :math:`q`, averaged over the steps,

  .. math::

      L_q(y, \\hat y) = \\max\\big(q (y − \\hat y),\\ (q − 1)(y − \\hat y)\\big)

  (m³/h; at :math:`q = 0.5` it is half the absolute error);
* the MAPE of the P50, :math:`\\frac{100}{n} \\sum |y − \\hat y_{0.5}| / y` (%), over the
  :math:`n` steps with :math:`y > 0` (steps with :math:`y = 0` are excluded);
* the coverage: the share (%) of steps whose :math:`y` lies within [P10, P90] (the lowest
  and the highest quantile), nominally 80 %, and the mean width P90 − P10 (m³/h);
* each beside the seasonal-naive baseline (:func:`seasonal_naive`), computed in the same
  run on the same steps: the forecast of :math:`τ` is the step mean one week earlier,
  :math:`\\hat y(τ) = y(τ − 168\\,h)`, also taken as a median forecast for its pinball loss.

Threads: scikit-learn's boosting runs on OpenMP; :meth:`DemandForecaster.fit` and
:meth:`~DemandForecaster.predict` limit it to ``ForecastConfig.threads`` (all cores of the
process when ``None``) inside the call only, never globally.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from simulator.dataset import Dataset
from simulator.demand import holidays
from simulator.errors import InputError, known_fields
from simulator.files import file_sha256, json_safe, write_atomically

__all__ = [
    "ALL_FEATURES",
    "FEATURES",
    "FORMAT",
    "FORMAT_VERSION",
    "SEASON_FEATURES",
    "DemandForecaster",
    "Forecast",
    "ForecastConfig",
    "ForecastEvaluation",
    "evaluate_dataset",
    "evaluate_forecaster",
    "pinball_loss",
    "seasonal_naive",
]

FORMAT = "pumpsched-demand-forecaster"
FORMAT_VERSION = 1
#: Every column :func:`_features` builds, in order.
ALL_FEATURES = (
    "lead_hours",
    "minute_of_day",
    "weekday",
    "day_type",
    "holiday",
    "day_before_holiday",
    "day_after_holiday",
    "month",
    "day_of_year",
    "week_ago",
    "day_ago",
    "day_ago_type",
    "profile_7d",
    "profile_same_type",
    "mean_24h",
    "mean_1h",
    "last_step",
    "level_7d_m3h",
)
#: The model's input columns by default (``ForecastConfig.season_features`` adds
#: :data:`SEASON_FEATURES`, ``level_feature`` adds ``level_7d_m3h``).
FEATURES = tuple(f for f in ALL_FEATURES if f not in ("month", "day_of_year", "level_7d_m3h"))
SEASON_FEATURES = ("month", "day_of_year")
_CATEGORICAL = ("weekday", "day_type", "day_ago_type")
_WEEK_HOURS = 168
_HISTORY_DAYS = 7
_MINUTE = np.timedelta64(60_000_000_000, "ns")


@dataclass(frozen=True)
class ForecastConfig:
    """What the forecaster learns and serves, and how its models are fitted.

    Parameters
    ----------
    step_minutes
        Forecast resolution (min; divides 60): each value is the mean demand (m³/h) over
        one step.
    horizon_hours
        Longest lead trained and served (h; a whole number of steps, below 168 h so that the
        value one week earlier is always known at the origin).
    quantiles
        The quantiles forecast, strictly increasing within (0, 1); 0.5 (the median, the
        point forecast) must be among them.
    origin_every_hours
        Spacing of the training origins (h, from midnight).
    max_rows
        Training rows drawn (seeded, without replacement) from all (origin, lead) pairs; all
        of them when there are fewer.
    max_iter, learning_rate, max_leaf_nodes, min_samples_leaf, l2_regularization
        Of each quantile's ``HistGradientBoostingRegressor`` (no early stopping); 150
        iterations at 0.1 scored as 300 at 0.05 on the 3-year set at half the time.
    seed
        Seeds the row draw and the models.
    holiday_region
        Public holidays of this German state (:func:`simulator.demand.holidays`).
    season_features
        Also give the models the month and the day of year of the target. Off by default:
        with one year of training they learn that year's weather by date (measured on the
        generated 3-year set, trained on year 1, scored on year 2: MAPE 5.1 % against
        4.7 % without, and a calibrated P10–P90 band 156 m³/h wide against 121 m³/h).
    level_feature
        Also give the models the level :math:`\\bar y_{7d}` in m³/h (not only as the
        scale of the ratios). Off by default: a tree cannot extrapolate it to a level it
        never saw (a summer after a spring).
    calibration_fraction
        Share of the training origins, the latest, first held out to calibrate the band:
        the models fitted on the rest forecast them, and each quantile's distance from the
        median is scaled by the factor that gives it its nominal share of those held-out
        targets (conformalised quantile regression); then the models are refitted on all
        rows and keep the factors. 0 disables it (and halves the fitting time). Without it
        the P10–P90 band covered 66–69 % of 3 held-out weeks after 8 training weeks and
        75 % of the year after a training year (78 % with it, 77–87 % on the weeks).
    threads
        OpenMP threads of fitting and predicting (``None``: every core of the process).
        1 by default: on shared cores two threads were up to 10 times slower.
    """

    step_minutes: int = 15
    horizon_hours: float = 48.0
    quantiles: tuple[float, ...] = (0.1, 0.5, 0.9)
    origin_every_hours: int = 3
    max_rows: int = 300_000
    max_iter: int = 150
    learning_rate: float = 0.1
    max_leaf_nodes: int = 31
    min_samples_leaf: int = 40
    l2_regularization: float = 0.0
    seed: int = 0
    holiday_region: str = "RP"
    season_features: bool = False
    level_feature: bool = False
    calibration_fraction: float = 0.2
    threads: int | None = 1

    def __post_init__(self) -> None:
        def whole(value: object, name: str, low: int) -> None:
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise InputError(f"forecast {name} is {value!r}: give a whole number >= {low}")

        whole(self.step_minutes, "step_minutes", 1)
        if 60 % self.step_minutes:
            raise InputError(
                f"forecast step_minutes is {self.step_minutes}: it must divide 60 "
                "(1, 2, 3, 4, 5, 6, 10, 12, 15, 20, 30 or 60)"
            )
        hours = self.horizon_hours
        if not isinstance(hours, int | float) or not 0.0 < hours < _WEEK_HOURS:
            raise InputError(
                f"forecast horizon_hours is {hours!r}: it must lie in (0, {_WEEK_HOURS}) h"
            )
        steps = hours * 60.0 / self.step_minutes
        if abs(steps - round(steps)) > 1e-9:
            raise InputError(
                f"forecast horizon_hours {hours:g} h is not a whole number of "
                f"{self.step_minutes}-min steps"
            )
        qs = tuple(self.quantiles)
        if not qs or not all(
            isinstance(q, int | float) and not isinstance(q, bool) and 0.0 < q < 1.0 for q in qs
        ):
            raise InputError(f"forecast quantiles {qs!r}: each must lie strictly within (0, 1)")
        if any(b <= a for a, b in itertools.pairwise(qs)):
            raise InputError(f"forecast quantiles {qs!r}: they must be strictly increasing")
        if not any(math.isclose(q, 0.5) for q in qs):
            raise InputError(f"forecast quantiles {qs!r}: 0.5 (the median) must be among them")
        object.__setattr__(self, "quantiles", tuple(float(q) for q in qs))
        whole(self.origin_every_hours, "origin_every_hours", 1)
        whole(self.max_rows, "max_rows", 100)
        whole(self.max_iter, "max_iter", 1)
        whole(self.max_leaf_nodes, "max_leaf_nodes", 2)
        whole(self.min_samples_leaf, "min_samples_leaf", 1)
        whole(self.seed, "seed", 0)
        for name in ("learning_rate", "l2_regularization"):
            value = getattr(self, name)
            low_ok = value > 0.0 if name == "learning_rate" else value >= 0.0
            if not isinstance(value, int | float) or not math.isfinite(value) or not low_ok:
                sign = "> 0" if name == "learning_rate" else ">= 0"
                raise InputError(f"forecast {name} is {value!r}: give a finite number {sign}")
        try:
            holidays([2000], self.holiday_region)
        except ValueError as exc:
            raise InputError(f"forecast holiday_region: {exc}") from exc
        for name in ("season_features", "level_feature"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"forecast {name} is {getattr(self, name)!r}: give true or false")
        fraction = self.calibration_fraction
        if not isinstance(fraction, int | float) or not 0.0 <= fraction <= 0.5:
            raise InputError(
                f"forecast calibration_fraction is {fraction!r}: give a share in [0, 0.5]"
            )
        if self.threads is not None:
            whole(self.threads, "threads", 1)

    @property
    def feature_names(self) -> tuple[str, ...]:
        """The models' input columns (of :data:`ALL_FEATURES`), in order."""
        extra = set(SEASON_FEATURES if self.season_features else ())
        if self.level_feature:
            extra.add("level_7d_m3h")
        return tuple(f for f in ALL_FEATURES if f in FEATURES or f in extra)

    @property
    def horizon_steps(self) -> int:
        """Steps of the horizon."""
        return round(self.horizon_hours * 60.0 / self.step_minutes)

    def to_dict(self) -> dict[str, Any]:
        """The configuration as plain JSON data."""
        data = asdict(self)
        data["quantiles"] = list(self.quantiles)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ForecastConfig:
        """The configuration of :meth:`to_dict` (unknown keys are an :class:`InputError`)."""
        values = known_fields(cls, data, "forecast config")
        if "quantiles" in values:
            values["quantiles"] = tuple(values["quantiles"])
        return cls(**values)


@dataclass(frozen=True, eq=False)
class Forecast:
    """Forecasts of several origins: ``values[b, k, s]`` is quantile ``quantiles[k]`` of the
    mean demand (m³/h) over step ``s`` (``step_minutes`` long) after ``origins[b]``.

    Along ``k`` the values never decrease (the quantiles are sorted).
    """

    origins: pd.DatetimeIndex
    step_minutes: int
    quantiles: tuple[float, ...]
    values: NDArray[np.float64]

    def __post_init__(self) -> None:
        shape = np.shape(self.values)
        if len(shape) != 3 or shape[0] != len(self.origins) or shape[1] != len(self.quantiles):
            raise InputError(
                f"forecast values of shape {shape}: expected (origins {len(self.origins)}, "
                f"quantiles {len(self.quantiles)}, steps)"
            )

    @property
    def steps(self) -> int:
        """Steps per origin."""
        return int(self.values.shape[2])

    def quantile(self, q: float) -> NDArray[np.float64]:
        """The forecasts (m³/h) of quantile ``q``, shape (origins, steps)."""
        for k, known in enumerate(self.quantiles):
            if math.isclose(known, q, abs_tol=1e-9):
                result: NDArray[np.float64] = self.values[:, k, :]
                return result
        raise InputError(
            f"forecast has no quantile {q:g}: it has {', '.join(f'{x:g}' for x in self.quantiles)}"
        )

    def per_step(self, q: float, step_seconds: int) -> NDArray[np.float64]:
        """Quantile ``q`` at a finer step of ``step_seconds`` (e.g. the engine's 60 s), each
        value held over its forecast step: shape (origins, steps × step_minutes·60 /
        step_seconds), m³/h."""
        seconds = self.step_minutes * 60
        if (
            isinstance(step_seconds, bool)
            or not isinstance(step_seconds, int)
            or step_seconds < 1
            or seconds % step_seconds
        ):
            raise InputError(
                f"step of {step_seconds!r} s does not divide the forecast step of {seconds} s"
            )
        result: NDArray[np.float64] = np.repeat(self.quantile(q), seconds // step_seconds, axis=1)
        return result

    def times(self, b: int) -> pd.DatetimeIndex:
        """Start of each step of origin ``b``."""
        return pd.date_range(
            self.origins[b], periods=self.steps, freq=pd.Timedelta(minutes=self.step_minutes)
        )


# ---------------------------------------------------------------------- step grid
@dataclass(frozen=True)
class _Grid:
    """Step means of a demand series on a regular step grid starting at midnight ``t0``.

    ``means[i]`` is the mean demand (m³/h) of step ``i`` (NaN without samples), for
    ``i < len(means)``; the calendar arrays extend to ``size`` steps (beyond the history,
    for the targets), by day (``d = i // per_day``).
    """

    t0: pd.Timestamp
    step_minutes: int
    means: NDArray[np.float64]
    complete: NDArray[np.bool_]
    first: pd.Timestamp
    last_end: pd.Timestamp
    day_type: NDArray[np.int64]
    holiday: NDArray[np.bool_]
    weekday: NDArray[np.int64]
    month: NDArray[np.int64]
    day_of_year: NDArray[np.int64]
    csum: NDArray[np.float64] = field(repr=False)
    ccount: NDArray[np.float64] = field(repr=False)

    @property
    def per_day(self) -> int:
        return 1440 // self.step_minutes

    def index(self, times: pd.DatetimeIndex) -> NDArray[np.int64]:
        """Grid index of each time (which must lie on the grid)."""
        delta = (times - self.t0).to_numpy().astype("timedelta64[ns]")
        result: NDArray[np.int64] = (delta // (self.step_minutes * _MINUTE)).astype(np.int64)
        return result

    def time(self, i: int) -> pd.Timestamp:
        return self.t0 + pd.Timedelta(minutes=self.step_minutes * int(i))

    def window_mean(self, start: NDArray[np.int64], stop: NDArray[np.int64]) -> NDArray[np.float64]:
        """Mean of the step means of ``[start, stop)`` (NaN if all are missing)."""
        count = self.ccount[stop] - self.ccount[start]
        total = self.csum[stop] - self.csum[start]
        with np.errstate(invalid="ignore", divide="ignore"):
            result: NDArray[np.float64] = np.where(count > 0, total / count, np.nan)
        return result


def _series(demand_m3h: pd.Series, what: str) -> tuple[NDArray[np.datetime64], NDArray[np.float64]]:
    """The times (ns) and values of a demand series, checked."""
    if not isinstance(demand_m3h, pd.Series):
        raise InputError(f"{what}: expected a pandas Series of demand (m³/h) by time")
    index = demand_m3h.index
    if not isinstance(index, pd.DatetimeIndex):
        raise InputError(f"{what}: the index must be a DatetimeIndex (step start times)")
    if index.tz is not None:
        raise InputError(f"{what}: timestamps must be naive (plant standard time)")
    if len(index) == 0:
        raise InputError(f"{what}: the series is empty")
    times = index.as_unit("ns").to_numpy()
    if len(times) > 1 and not bool(np.all(times[1:] > times[:-1])):
        k = int(np.argmax(times[1:] <= times[:-1]))
        raise InputError(
            f"{what}: timestamps must be strictly increasing ({index[k]} then {index[k + 1]})"
        )
    values = demand_m3h.to_numpy(dtype=np.float64, na_value=np.nan)
    bad = ~np.isfinite(values) | (values < 0.0)
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(
            f"{what}: demand at {index[k]} is {values[k]!r}; it must be finite and >= 0 m³/h "
            "(leave a gap instead of a missing value)"
        )
    return times, values


def _grid(
    times: NDArray[np.datetime64],
    values: NDArray[np.float64],
    step_minutes: int,
    region: str,
    last_needed: pd.Timestamp | None = None,
) -> _Grid:
    """Step means of ``(times, values)``; the calendar covers up to ``last_needed``."""
    first, last = pd.Timestamp(times[0]), pd.Timestamp(times[-1])
    t0 = first.normalize()
    step = step_minutes * _MINUTE
    bins = ((times - t0.to_datetime64()) // step).astype(np.int64)
    n = int(bins[-1]) + 1
    counts = np.bincount(bins, minlength=n).astype(np.float64)
    sums = np.bincount(bins, weights=values, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(counts > 0, sums / np.maximum(counts, 1.0), np.nan)
    # A step is complete when the samples cover it: inside [first, last + sample step).
    sample = np.median(np.diff(times)) if len(times) > 1 else step
    last_end = last + pd.Timedelta(sample)
    starts = t0 + pd.to_timedelta(np.arange(n) * step_minutes, unit="min")
    complete = (starts >= first) & (starts + pd.Timedelta(minutes=step_minutes) <= last_end)
    complete &= counts > 0
    end = last_end if last_needed is None else max(last_end, last_needed)
    days = pd.date_range(t0, end.normalize() + pd.Timedelta(days=1), freq="D")
    found = holidays(range(days[0].year, days[-1].year + 1), region)
    holiday = np.array([d.date() in found for d in days], dtype=bool)
    weekday = days.day_of_week.to_numpy().astype(np.int64)
    day_type = np.where(holiday | (weekday == 6), 2, np.where(weekday == 5, 1, 0)).astype(np.int64)
    filled = np.nan_to_num(means, nan=0.0)
    return _Grid(
        t0=t0,
        step_minutes=step_minutes,
        means=means,
        complete=np.asarray(complete, dtype=bool),
        first=first,
        last_end=last_end,
        day_type=day_type,
        holiday=holiday,
        weekday=weekday,
        month=days.month.to_numpy().astype(np.int64),
        day_of_year=days.day_of_year.to_numpy().astype(np.int64),
        csum=np.concatenate(([0.0], np.cumsum(filled))),
        ccount=np.concatenate(([0.0], np.cumsum(counts > 0).astype(np.float64))),
    )


def _features(
    grid: _Grid, origin: NDArray[np.int64], lead: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The feature matrix (rows, :data:`ALL_FEATURES`) of the pairs (origin index, lead in
    steps), and each row's level (m³/h), using only step means before the origin."""
    p = grid.per_day
    m = grid.step_minutes
    target = origin + lead
    day = target // p
    means = grid.means
    n = len(means)

    def at(i: NDArray[np.int64]) -> NDArray[np.float64]:
        inside = (i >= 0) & (i < n)
        out = np.full(i.shape, np.nan)
        out[inside] = means[i[inside]]
        return out

    level = grid.window_mean(origin - _HISTORY_DAYS * p, origin)
    k0 = lead // p + 1  # y(τ − k·24 h) with the smallest k ≥ 1 before the origin
    lags = np.stack([at(target - (k0 + j) * p) for j in range(_HISTORY_DAYS)])
    lag_types = np.stack([grid.day_type[day - (k0 + j)] for j in range(_HISTORY_DAYS)])
    same = lag_types == grid.day_type[day][None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        present = np.isfinite(lags)
        profile = np.where(
            present.any(axis=0), np.nansum(lags, axis=0) / present.sum(axis=0), np.nan
        )
        use = same & present
        same_profile = np.where(
            use.any(axis=0), np.where(use, lags, 0.0).sum(axis=0) / use.sum(axis=0), np.nan
        )
        scale = np.where(level > 0, level, np.nan)
        hour_steps = max(1, 60 // m)
        relative = (
            np.stack(
                [
                    at(target - _HISTORY_DAYS * p),
                    lags[0],
                    profile,
                    same_profile,
                    grid.window_mean(origin - p, origin),
                    grid.window_mean(origin - hour_steps, origin),
                    at(origin - 1),
                ]
            )
            / scale[None, :]
        )
    x = np.empty((len(origin), len(ALL_FEATURES)), dtype=np.float64)
    x[:, 0] = lead * (m / 60.0)
    x[:, 1] = (target % p) * m
    x[:, 2] = grid.weekday[day]
    x[:, 3] = grid.day_type[day]
    x[:, 4] = grid.holiday[day]
    x[:, 5] = grid.holiday[day + 1]
    x[:, 6] = grid.holiday[np.maximum(day - 1, 0)]
    x[:, 7] = grid.month[day]
    x[:, 8] = grid.day_of_year[day]
    x[:, 9] = relative[0]
    x[:, 10] = relative[1]
    x[:, 11] = lag_types[0]
    x[:, 12:17] = relative[2:].T
    x[:, 17] = level
    return x, level


@contextmanager
def _threads(count: int | None) -> Iterator[None]:
    """OpenMP (scikit-learn's boosting) limited to ``count`` threads inside the block."""
    from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

    if count is None:
        count = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    with threadpool_limits(limits=count, user_api="openmp"):
        yield


def _calibrated(
    raw: NDArray[np.float64], quantiles: tuple[float, ...], factors: dict[float, float]
) -> NDArray[np.float64]:
    """Model outputs (quantile, row) sorted across quantiles, each quantile's distance from
    the median scaled by its factor, sorted again."""
    ordered = np.sort(raw, axis=0)
    middle = ordered[next(k for k, q in enumerate(quantiles) if math.isclose(q, 0.5))]
    scale = np.array([factors.get(q, 1.0) for q in quantiles])[:, None]
    result: NDArray[np.float64] = np.sort(middle + scale * (ordered - middle), axis=0)
    return result


def _calibrate(
    fit_all: Callable[[NDArray[np.bool_]], list[Any]],
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    origin: NDArray[np.int64],
    lead: NDArray[np.int64],
    config: ForecastConfig,
) -> tuple[dict[float, float], dict[str, Any]]:
    """The factor of each quantile's distance from the median that gives it its nominal
    share of the latest ``calibration_fraction`` of origins, forecast by models fitted on
    the rows whose targets precede those origins."""
    origins = np.unique(origin)
    cut = origins[min(len(origins) - 1, int(len(origins) * (1.0 - config.calibration_fraction)))]
    fit_rows = origin + lead < cut
    held = origin >= cut
    if fit_rows.sum() < 1000 or held.sum() < 1000:
        return {q: 1.0 for q in config.quantiles}, {
            "fraction": config.calibration_fraction,
            "skipped": f"too few rows ({int(fit_rows.sum())} to fit, {int(held.sum())} held out)",
        }
    models = fit_all(fit_rows)
    raw = np.stack([model.predict(x[held]) for model in models])
    ordered = np.sort(raw, axis=0)
    k_mid = next(k for k, q in enumerate(config.quantiles) if math.isclose(q, 0.5))
    middle, actual = ordered[k_mid], y[held]
    factors: dict[float, float] = {}
    covered_before: dict[str, float] = {}
    for k, q in enumerate(config.quantiles):
        covered_before[f"{q:g}"] = float(np.mean(actual <= ordered[k]))
        if k == k_mid:
            factors[q] = 1.0
            continue
        distance = ordered[k] - middle
        usable = np.abs(distance) > 1e-12
        # y <= m + c·d: for d > 0 (upper) that is r <= c, for d < 0 (lower) r >= c,
        # with r = (y − m)/d; the factor puts the nominal share q below the quantile.
        r = (actual[usable] - middle[usable]) / distance[usable]
        level = q if q > 0.5 else 1.0 - q
        factors[q] = float(np.clip(np.quantile(r, level), 0.25, 4.0)) if r.size else 1.0
    return factors, {
        "fraction": config.calibration_fraction,
        "held_out_rows": int(held.sum()),
        "fitted_rows": int(fit_rows.sum()),
        "share_below_before": covered_before,
        "factors": {f"{q:g}": f for q, f in factors.items()},
    }


def _origins(
    origins: Sequence[pd.Timestamp] | pd.DatetimeIndex, step_minutes: int
) -> pd.DatetimeIndex:
    try:
        index = (
            origins if isinstance(origins, pd.DatetimeIndex) else pd.DatetimeIndex(list(origins))
        )
    except (TypeError, ValueError) as exc:
        raise InputError(f"forecast origins are not times ({exc})") from exc
    if len(index) == 0:
        raise InputError("forecast needs at least one origin")
    if index.tz is not None:
        raise InputError("forecast origins must be naive (plant standard time)")
    index = index.as_unit("ns")
    off = index[index != index.floor(f"{step_minutes}min")]
    if len(off):
        raise InputError(
            f"forecast origin {off[0]} is not on the {step_minutes}-min step grid (from midnight)"
        )
    return index


def _steps_of(hours: float, config_hours: float, step_minutes: int) -> int:
    if not isinstance(hours, int | float) or not 0.0 < hours <= config_hours:
        raise InputError(
            f"forecast of {hours!r} h: give 0 < hours <= the horizon of {config_hours:g} h"
        )
    return math.ceil(hours * 60.0 / step_minutes - 1e-9)


def _grid_for(
    history_m3h: pd.Series,
    origins: pd.DatetimeIndex,
    steps: int,
    step_minutes: int,
    region: str,
) -> tuple[_Grid, NDArray[np.int64]]:
    """The step grid of the history needed by ``origins`` (7 days before the first to the
    last), checked to hold 7 days before each origin and the step before it."""
    times, values = _series(history_m3h, "forecast history")
    first = pd.Timestamp(times[0])
    need = origins.min() - pd.Timedelta(days=_HISTORY_DAYS)
    short = origins[origins - pd.Timedelta(days=_HISTORY_DAYS) < first]
    if len(short):
        raise InputError(
            f"forecast origin {short[0]}: needs {_HISTORY_DAYS} days of history before it "
            f"(from {short[0] - pd.Timedelta(days=_HISTORY_DAYS)}); the history starts at {first}"
        )
    lo = int(np.searchsorted(times, need.to_datetime64(), side="left"))
    hi = int(np.searchsorted(times, origins.max().to_datetime64(), side="left"))
    if hi <= lo:
        raise InputError(f"forecast origin {origins.min()}: no history before it")
    last_needed = origins.max() + pd.Timedelta(minutes=step_minutes * (steps + 1))
    grid = _grid(times[lo:hi], values[lo:hi], step_minutes, region, last_needed)
    index = grid.index(origins)
    before = index - 1
    missing = (before >= len(grid.means)) | ~np.isfinite(
        grid.means[np.minimum(before, len(grid.means) - 1)]
    )
    if missing.any():
        b = int(np.argmax(missing))
        raise InputError(
            f"forecast origin {origins[b]}: no demand in the step before it (the history "
            f"ends at {pd.Timestamp(times[hi - 1])})"
        )
    return grid, index


# ---------------------------------------------------------------------- the forecaster
class DemandForecaster:
    """Quantile gradient-boosting forecasts of the demand (see the module's description).

    Make one with :meth:`fit` or :meth:`fit_dataset`, or :meth:`load` a saved one.
    ``meta`` records what it was trained on (data set hash and path when known, period,
    rows, fit seconds …).
    """

    def __init__(
        self,
        config: ForecastConfig,
        models: Sequence[Any],
        meta: dict[str, Any],
        factors: dict[float, float] | None = None,
    ) -> None:
        if len(models) != len(config.quantiles):
            raise InputError(
                f"forecaster: {len(models)} models for {len(config.quantiles)} quantiles"
            )
        self.config = config
        self.meta = meta
        self._models = list(models)
        #: Calibration factor of each quantile's distance from the median (1: none).
        self.factors = {q: float((factors or {}).get(q, 1.0)) for q in config.quantiles}

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(
        cls,
        demand_m3h: pd.Series,
        config: ForecastConfig | None = None,
        *,
        start: pd.Timestamp | str | None = None,
        end: pd.Timestamp | str | None = None,
        check: Callable[[], None] | None = None,
    ) -> DemandForecaster:
        """Fit on the demand (m³/h) by step start time (naive, a regular step such as
        1 min), with targets whose whole step lies in ``[start, end)`` (all by default).

        History before ``start`` serves as features. ``check``, when given, is called
        before each quantile's model (raising from it stops the fit).
        """
        config = config or ForecastConfig()
        times, values = _series(demand_m3h, "forecast training demand")
        grid = _grid(times, values, config.step_minutes, config.holiday_region)
        ok = grid.complete.copy()
        starts = grid.t0 + pd.to_timedelta(np.arange(len(ok)) * config.step_minutes, unit="min")
        if start is not None:
            ok &= starts >= pd.Timestamp(start)
        if end is not None:
            ok &= starts + pd.Timedelta(minutes=config.step_minutes) <= pd.Timestamp(end)
        meta = {
            "period": [
                None if start is None else str(pd.Timestamp(start)),
                None if end is None else str(pd.Timestamp(end)),
            ]
        }
        return cls._fit(grid, ok, config, meta, check)

    @classmethod
    def fit_dataset(
        cls,
        dataset: Dataset,
        splits: Sequence[str] = ("train",),
        config: ForecastConfig | None = None,
        *,
        check: Callable[[], None] | None = None,
    ) -> DemandForecaster:
        """Fit on the ``demand_m3h`` of a data set, with targets in the ``splits`` only
        (earlier rows serve as history)."""
        config = config or ForecastConfig()
        names = list(splits)
        for name in names:
            dataset.split(name)  # InputError for an unknown split
        frame = dataset.frame
        times, values = _series(_demand_of(frame), "forecast training demand")
        grid = _grid(times, values, config.step_minutes, config.holiday_region)
        chosen = frame["split"].isin(names).to_numpy()
        if not chosen.any():
            raise InputError(f"data set has no rows in split(s) {', '.join(names)}")
        step = config.step_minutes * _MINUTE
        bins = ((times - grid.t0.to_datetime64()) // step).astype(np.int64)
        per_step_all = np.bincount(
            bins, weights=chosen.astype(np.float64), minlength=len(grid.means)
        )
        per_step_n = np.bincount(bins, minlength=len(grid.means))
        ok = grid.complete & (per_step_all == per_step_n)
        chosen_times = pd.DatetimeIndex(times[chosen])
        meta = {
            "dataset_sha256": dataset.sha256 or None,
            "dataset_path": None if dataset.path is None else str(dataset.path),
            "splits": names,
            "period": [str(chosen_times[0]), str(chosen_times[-1])],
        }
        return cls._fit(grid, ok, config, meta, check)

    @classmethod
    def _fit(
        cls,
        grid: _Grid,
        ok: NDArray[np.bool_],
        config: ForecastConfig,
        meta: dict[str, Any],
        check: Callable[[], None] | None,
    ) -> DemandForecaster:
        from sklearn import __version__ as sklearn_version  # type: ignore[import-untyped]
        from sklearn.ensemble import HistGradientBoostingRegressor  # type: ignore[import-untyped]

        t_start = time.perf_counter()
        m = config.step_minutes
        every_steps = config.origin_every_hours * 60 // m  # m divides 60
        earliest = grid.first + pd.Timedelta(days=_HISTORY_DAYS)
        first_origin = math.ceil((earliest - grid.t0) / pd.Timedelta(minutes=m))
        first_origin += (-first_origin) % every_steps
        origins = np.arange(first_origin, len(grid.means) + 1, every_steps, dtype=np.int64)
        leads = np.arange(config.horizon_steps, dtype=np.int64)
        # every (origin, lead) whose target is a complete training step and whose step
        # before the origin has data
        o_all = np.repeat(origins, len(leads))
        s_all = np.tile(leads, len(origins))
        t_all = o_all + s_all
        valid = t_all < len(grid.means)
        valid[valid] = ok[t_all[valid]] & np.isfinite(grid.means[o_all[valid] - 1])
        pairs = np.flatnonzero(valid)
        if len(pairs) < 100:
            raise InputError(
                f"forecast training: only {len(pairs)} (origin, lead) pairs with "
                f"{_HISTORY_DAYS} days of history before the origin and a target in the "
                "training period: give more data"
            )
        rng = np.random.default_rng([config.seed, 0xF0CA])
        if len(pairs) > config.max_rows:
            pairs = np.sort(rng.choice(pairs, size=config.max_rows, replace=False))
        o, s = o_all[pairs], s_all[pairs]
        names = config.feature_names
        x, level = _features(grid, o, s)
        keep = np.isfinite(level) & (level > 0)
        x = x[keep][:, [ALL_FEATURES.index(f) for f in names]]
        o, s, level = o[keep], s[keep], level[keep]
        y = grid.means[o + s] / level
        categorical = [name in _CATEGORICAL for name in names]

        def fit_all(rows: NDArray[np.bool_] | slice) -> list[Any]:
            models = []
            for q in config.quantiles:
                if check is not None:
                    check()
                model = HistGradientBoostingRegressor(
                    loss="quantile",
                    quantile=q,
                    max_iter=config.max_iter,
                    learning_rate=config.learning_rate,
                    max_leaf_nodes=config.max_leaf_nodes,
                    min_samples_leaf=config.min_samples_leaf,
                    l2_regularization=config.l2_regularization,
                    categorical_features=categorical,
                    early_stopping=False,
                    random_state=config.seed % 2**32,
                )
                model.fit(x[rows], y[rows])
                models.append(model)
            return models

        factors = {q: 1.0 for q in config.quantiles}
        calibration: dict[str, Any] = {"fraction": config.calibration_fraction}
        with _threads(config.threads):
            if config.calibration_fraction > 0:
                factors, calibration = _calibrate(fit_all, x, y, o, s, config)
            models = fit_all(slice(None))
        if check is not None:
            check()
        targets = grid.t0 + pd.to_timedelta((o + s) * m, unit="min")
        meta = {
            **meta,
            "targets": [str(targets.min()), str(targets.max() + pd.Timedelta(minutes=m))],
            "rows": len(y),
            "origins": len(np.unique(o)),
            "pairs_available": int(valid.sum()),
            "fit_seconds": round(time.perf_counter() - t_start, 3),
            "sklearn_version": sklearn_version,
            "features": list(names),
            "calibration": calibration,
        }
        return cls(config, models, meta, factors)

    # ------------------------------------------------------------------ serving
    def predict(
        self,
        history_m3h: pd.Series,
        origins: Sequence[pd.Timestamp] | pd.DatetimeIndex,
        hours: float = 24.0,
    ) -> Forecast:
        """Forecasts of the next ``hours`` (rounded up to whole steps; at most the horizon)
        after each origin, from the history strictly before it.

        ``history_m3h`` is demand (m³/h) by time, as for :meth:`fit`; it must hold at least
        7 days before each origin and reach the step before it. Origins lie on the step grid
        (from midnight). One feature matrix and one call of each model serve all origins.
        """
        c = self.config
        index = _origins(origins, c.step_minutes)
        steps = _steps_of(hours, c.horizon_hours, c.step_minutes)
        grid, first = _grid_for(history_m3h, index, steps, c.step_minutes, c.holiday_region)
        o = np.repeat(first, steps)
        s = np.tile(np.arange(steps, dtype=np.int64), len(index))
        x, level = _features(grid, o, s)
        x = x[:, [ALL_FEATURES.index(f) for f in c.feature_names]]
        level = np.where(np.isfinite(level), level, 0.0)
        out = np.empty((len(self._models), len(o)))
        with _threads(c.threads):
            for k, model in enumerate(self._models):
                out[k] = model.predict(x)
        ratios = _calibrated(out, c.quantiles, self.factors)
        values = np.maximum(ratios * level[None, :], 0.0)
        values = values.reshape(len(self._models), len(index), steps).transpose(1, 0, 2)
        return Forecast(
            origins=index,
            step_minutes=c.step_minutes,
            quantiles=c.quantiles,
            values=np.ascontiguousarray(values, dtype=np.float64),
        )

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        """Write the forecaster to ``path`` (joblib) and its manifest to ``path`` + ``.json``
        (format, version, configuration, ``meta``, the model file's SHA-256), each
        atomically. Returns ``path``."""
        import joblib  # type: ignore[import-untyped]

        target = Path(path)
        payload = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "config": self.config.to_dict(),
            "meta": self.meta,
            "features": list(self.config.feature_names),
            "factors": {str(q): f for q, f in self.factors.items()},
            "models": self._models,
        }
        write_atomically(target, lambda tmp: joblib.dump(payload, tmp, compress=3))
        manifest = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "file": target.name,
            "sha256": file_sha256(target),
            "config": self.config.to_dict(),
            "meta": self.meta,
        }
        text = json.dumps(json_safe(manifest), indent=2, default=str) + "\n"
        write_atomically(_manifest_path(target), lambda tmp: tmp.write_text(text))
        return target

    @classmethod
    def load(cls, path: str | Path) -> DemandForecaster:
        """Read a forecaster written by :meth:`save`; :class:`InputError` for a missing,
        corrupt or foreign file. The file is unpickled only when it matches its manifest's
        hash; still, load only files you trust (joblib runs code of the pickle)."""
        import joblib

        target = Path(path)
        where = f"forecaster {target}"
        manifest_path = _manifest_path(target)
        if not target.is_file():
            raise InputError(f"{where}: no such file")
        if not manifest_path.is_file():
            raise InputError(f"{where}: its manifest {manifest_path.name} is missing beside it")
        try:
            manifest = json.loads(manifest_path.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise InputError(f"{where}: manifest {manifest_path.name} is not JSON ({exc})") from exc
        if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
            raise InputError(f"{where}: not a pumpsched demand forecaster")
        if manifest.get("version") != FORMAT_VERSION:
            raise InputError(
                f"{where}: format version {manifest.get('version')!r}; this pumpsched reads "
                f"version {FORMAT_VERSION}"
            )
        if file_sha256(target) != manifest.get("sha256"):
            raise InputError(f"{where}: the file does not match its manifest's hash (corrupt?)")
        try:
            payload = joblib.load(target)
        except Exception as exc:  # unpickling raises many kinds for a broken file
            raise InputError(f"{where}: cannot be read ({type(exc).__name__}: {exc})") from exc
        if (
            not isinstance(payload, dict)
            or payload.get("format") != FORMAT
            or payload.get("version") != FORMAT_VERSION
            or not isinstance(payload.get("config"), dict)
            or not isinstance(payload.get("models"), list)
            or not isinstance(payload.get("factors"), dict)
        ):
            raise InputError(f"{where}: not a pumpsched demand forecaster of this version")
        config = ForecastConfig.from_dict(dict(payload["config"]))
        if payload.get("features") != list(config.feature_names):
            raise InputError(f"{where}: its features are not this pumpsched's")
        meta = payload.get("meta")
        factors = {float(q): float(f) for q, f in payload["factors"].items()}
        return cls(config, payload["models"], dict(meta) if isinstance(meta, dict) else {}, factors)


def _manifest_path(path: Path) -> Path:
    return path.with_name(path.name + ".json")


def _demand_of(frame: pd.DataFrame) -> pd.Series:
    """The ``demand_m3h`` column of a data-set frame, indexed by ``timestamp``."""
    return pd.Series(
        frame["demand_m3h"].to_numpy(dtype=np.float64),
        index=pd.DatetimeIndex(frame["timestamp"]),
        name="demand_m3h",
    )


# ---------------------------------------------------------------------- baseline, scores
def seasonal_naive(
    history_m3h: pd.Series,
    origins: Sequence[pd.Timestamp] | pd.DatetimeIndex,
    hours: float,
    step_minutes: int,
) -> NDArray[np.float64]:
    """The seasonal-naive forecast: each step's mean demand one week (168 h) earlier, m³/h,
    shape (origins, steps); NaN where the history has no sample in that step."""
    if isinstance(step_minutes, bool) or not isinstance(step_minutes, int) or step_minutes < 1:
        raise InputError(f"seasonal naive step_minutes is {step_minutes!r}")
    if 1440 % step_minutes:
        raise InputError(f"seasonal naive step of {step_minutes} min does not divide a day")
    index = _origins(origins, step_minutes)
    steps = _steps_of(hours, float(_WEEK_HOURS), step_minutes)
    grid, first = _grid_for(history_m3h, index, steps, step_minutes, "DE")
    week = _WEEK_HOURS * 60 // step_minutes
    targets = first[:, None] + np.arange(steps)[None, :] - week
    result: NDArray[np.float64] = grid.means[targets]
    return result


def pinball_loss(
    actual: NDArray[np.floating] | Sequence[float],
    predicted: NDArray[np.floating] | Sequence[float],
    q: float,
) -> float:
    """Mean quantile loss :math:`\\max(q (y − \\hat y), (q − 1)(y − \\hat y))` of the
    pairs (same unit as the values)."""
    if not isinstance(q, int | float) or not 0.0 < q < 1.0:
        raise InputError(f"pinball loss quantile {q!r}: it must lie strictly within (0, 1)")
    y = np.asarray(actual, dtype=np.float64)
    y_hat = np.asarray(predicted, dtype=np.float64)
    if y.shape != y_hat.shape:
        raise InputError(f"pinball loss: actual {y.shape} and predicted {y_hat.shape} differ")
    if y.size == 0:
        raise InputError("pinball loss of no values")
    error = y - y_hat
    return float(np.mean(np.maximum(q * error, (q - 1.0) * error)))


def _mape(actual: NDArray[np.float64], predicted: NDArray[np.float64]) -> float:
    positive = actual > 0
    if not positive.any():
        return float("nan")
    y, y_hat = actual[positive], predicted[positive]
    return float(np.mean(np.abs(y - y_hat) / y) * 100.0)


@dataclass(frozen=True)
class ForecastEvaluation:
    """Scores of a forecaster on a held-out period, beside the seasonal-naive baseline.

    Parameters
    ----------
    origins
        Forecast origins scored.
    steps
        Forecast steps scored in all (origins × steps per origin, less steps without data
        now or one week earlier).
    hours, step_minutes
        Length of each forecast (h) and its step (min).
    mape_pct, naive_mape_pct
        MAPE (%) of the P50 and of the seasonal naive.
    pinball
        Mean pinball loss (m³/h) of each quantile.
    naive_pinball_50
        Mean pinball loss (m³/h) of the seasonal naive taken as the median.
    coverage_pct
        Share (%) of the actual step means within [lowest, highest quantile].
    mean_width_m3h
        Mean width of that band (m³/h).
    seconds
        Wall time of the forecasts, the baseline and the scores.
    """

    origins: int
    steps: int
    hours: float
    step_minutes: int
    mape_pct: float
    naive_mape_pct: float
    pinball: dict[float, float]
    naive_pinball_50: float
    coverage_pct: float
    mean_width_m3h: float
    seconds: float

    def as_dict(self) -> dict[str, Any]:
        """The scores as plain JSON data (quantile keys as strings such as ``"0.1"``)."""
        data = asdict(self)
        data["pinball"] = {f"{q:g}": v for q, v in self.pinball.items()}
        result = json_safe(data)
        assert isinstance(result, dict)
        return result


def evaluate_forecaster(
    forecaster: DemandForecaster,
    demand_m3h: pd.Series,
    start: pd.Timestamp | str,
    end: pd.Timestamp | str,
    *,
    hours: float = 24.0,
    origin_every_hours: int = 24,
    origin_hour: int = 0,
) -> ForecastEvaluation:
    """Score ``forecaster`` on the steps of ``[start, end)`` against the seasonal naive, in
    the same run on the same steps.

    Origins are every ``origin_every_hours`` from ``origin_hour`` o'clock of ``start``'s
    day, from ``start`` on, with the whole forecast of ``hours`` before ``end`` and 7 days of
    ``demand_m3h`` before the origin (earlier data serve as history); the actual value of a
    step is its mean demand.
    """
    t_start = time.perf_counter()
    c = forecaster.config
    if (
        isinstance(origin_every_hours, bool)
        or not isinstance(origin_every_hours, int)
        or (origin_every_hours < 1)
    ):
        raise InputError(f"evaluation origin_every_hours is {origin_every_hours!r}: give >= 1")
    if not isinstance(origin_hour, int) or not 0 <= origin_hour < 24:
        raise InputError(f"evaluation origin_hour is {origin_hour!r}: give 0 … 23")
    steps = _steps_of(hours, c.horizon_hours, c.step_minutes)
    times, values = _series(demand_m3h, "evaluation demand")
    lo, hi = pd.Timestamp(start), pd.Timestamp(end)
    length = pd.Timedelta(minutes=c.step_minutes * steps)
    earliest = max(lo, pd.Timestamp(times[0]) + pd.Timedelta(days=_HISTORY_DAYS))
    first = lo.normalize() + pd.Timedelta(hours=origin_hour)
    every = pd.Timedelta(hours=origin_every_hours)
    if first < earliest:
        first += every * math.ceil((earliest - first) / every)
    origins = pd.date_range(first, hi - length, freq=every)
    if len(origins) == 0:
        raise InputError(
            f"evaluation from {lo} to {hi}: no origin with {hours:g} h to forecast before the "
            f"end and {_HISTORY_DAYS} days of history before it"
        )
    forecast = forecaster.predict(demand_m3h, origins, hours)
    naive = seasonal_naive(demand_m3h, origins, hours, c.step_minutes)
    grid = _grid(times, values, c.step_minutes, c.holiday_region)
    targets = grid.index(origins)[:, None] + np.arange(steps)[None, :]
    inside = targets < len(grid.means)
    actual = np.full(targets.shape, np.nan)
    actual[inside] = grid.means[targets[inside]]
    complete = np.zeros(targets.shape, dtype=bool)
    complete[inside] = grid.complete[targets[inside]]
    scored = complete & np.isfinite(actual) & np.isfinite(naive)
    if not scored.any():
        raise InputError(f"evaluation from {lo} to {hi}: no step with data to score")
    y = actual[scored]
    median = forecast.quantile(0.5)[scored]
    low, high = forecast.values[:, 0, :][scored], forecast.values[:, -1, :][scored]
    pinball = {q: pinball_loss(y, forecast.quantile(q)[scored], q) for q in c.quantiles}
    return ForecastEvaluation(
        origins=len(origins),
        steps=int(scored.sum()),
        hours=float(hours),
        step_minutes=c.step_minutes,
        mape_pct=_mape(y, median),
        naive_mape_pct=_mape(y, naive[scored]),
        pinball=pinball,
        naive_pinball_50=pinball_loss(y, naive[scored], 0.5),
        coverage_pct=float(np.mean((y >= low) & (y <= high)) * 100.0),
        mean_width_m3h=float(np.mean(high - low)),
        seconds=time.perf_counter() - t_start,
    )


def evaluate_dataset(
    forecaster: DemandForecaster,
    dataset: Dataset,
    split: str = "eval",
    **kw: Any,  # noqa: ANN401 - the keywords of evaluate_forecaster
) -> ForecastEvaluation:
    """:func:`evaluate_forecaster` on the steps of one split of a data set (the rows before
    it serve as history)."""
    rows = dataset.split(split)
    if rows.empty:
        raise InputError(f"data set has no rows in split {split}")
    times = pd.DatetimeIndex(rows["timestamp"])
    step = pd.Timedelta(seconds=int(dataset.manifest.get("step_seconds", 60)))
    return evaluate_forecaster(
        forecaster, _demand_of(dataset.frame), times[0], times[-1] + step, **kw
    )
