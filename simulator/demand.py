"""Water demand: the documented default daily curve, and a seeded generator of years of demand.

Both start from one diurnal shape: a blend of the Micropolis residential, commercial and
industrial 24-hour patterns of WNTR's ``DemandPatternLibrary`` (70 % / 20 % / 10 %),
interpolated linearly and periodically to the simulation step.

* :func:`default_demand_m3h` is that shape alone, scaled so that every day delivers
  ``daily_volume_m3`` (20,000 m³ for the Worms reference, docs/engine.md): it stands in for
  measured demand wherever none is given.
* :func:`generate_demand` makes a realistic stand-in for three years of 1-minute SCADA
  demand (docs/data.md), reproducible from a seed. Demand at step t of day d is

  .. math::

      q_t = \\bar q \\, f_d \\left[ s_{w(d)}(t) + h_d \\, g(t) \\right] (1 + \\eta_t)

  with :math:`\\bar q` the mean demand (m³/h), :math:`f_d` the day's volume factor
  (season × weekday/weekend/holiday × day-to-day noise), :math:`s_{w}` the diurnal shape of
  the day type (weekend and holiday mornings start later), :math:`h_d \\ge 0` the hot-day
  excess (an AR(1) "heat" index above a threshold, weighted towards midsummer) spread by
  :math:`g`, a garden-watering shape peaking in the evening, and :math:`\\eta_t` AR(1)
  noise at the step scale. The factors are scaled so that their expectation is 1: the
  mean daily volume is ``daily_volume_m3``; the hottest day of a three-year set reaches
  1.3–1.6 × that (median over seeds about 1.5 ×).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from functools import cache

import numpy as np
import pandas as pd
from dateutil.easter import easter
from numpy.typing import NDArray
from scipy.signal import lfilter
from scipy.stats import norm
from wntr.library import DemandPatternLibrary

__all__ = [
    "DemandConfig",
    "default_demand_m3h",
    "expected_demand_m3h",
    "generate_demand",
    "holidays",
    "hourly_multipliers",
]

SECONDS_PER_DAY = 86_400


@dataclass(frozen=True)
class DemandConfig:
    """Demand of the supplied city: the diurnal shape and the generator's variations.

    Parameters
    ----------
    daily_volume_m3
        Mean water delivered per day (m³); 20,000 m³ is the Worms average.
    blend
        ``(WNTR library pattern name, weight)`` pairs; weights are normalised to sum 1.
        Micropolis_2 is residential, Micropolis_4 commercial (schools, shops, offices),
        Micropolis_3 industrial (a three-shift factory).
    saturday_factor, sunday_factor, holiday_factor
        Daily volume of these day types relative to a working day.
    weekend_shift_hours
        Saturdays, Sundays and holidays follow the diurnal shape this many hours later
        (people get up later).
    seasonal_amplitude
        Relative amplitude of the yearly cosine of the daily volume; its maximum is on
        ``seasonal_peak_day`` (day of year, 196 = mid-July).
    heat_persistence, heat_threshold, heat_cap, heat_gain
        The heat index of a day is an AR(1) process of unit variance with this lag-1
        correlation; the excess demand of a hot day is ``heat_gain`` × (min(index, cap) −
        threshold)⁺, weighted by cos² of the distance to the seasonal peak (summer only):
        the cap keeps the hottest days near 1.5 × the mean volume whatever the seed.
    day_noise_std
        Relative standard deviation of the day-to-day volume noise.
    step_noise_persistence, step_noise_std
        AR(1) noise at the step scale: lag-1 correlation for 60 s steps (rescaled for
        other steps to the same time constant) and stationary relative standard deviation.
    holiday_region
        Public holidays of this German state (``RP``: Rhineland-Palatinate, where Worms is).
    """

    daily_volume_m3: float = 20_000.0
    blend: tuple[tuple[str, float], ...] = (
        ("Micropolis_2", 0.7),
        ("Micropolis_4", 0.2),
        ("Micropolis_3", 0.1),
    )
    saturday_factor: float = 0.97
    sunday_factor: float = 0.92
    holiday_factor: float = 0.92
    weekend_shift_hours: float = 1.5
    seasonal_amplitude: float = 0.07
    seasonal_peak_day: int = 196
    heat_persistence: float = 0.8
    heat_threshold: float = 0.8
    heat_cap: float = 2.2
    heat_gain: float = 0.29
    day_noise_std: float = 0.03
    step_noise_persistence: float = 0.98
    step_noise_std: float = 0.04
    holiday_region: str = "RP"

    @property
    def mean_demand_m3h(self) -> float:
        """Mean demand (m³/h) over a day."""
        return self.daily_volume_m3 / 24.0


@cache
def _library() -> DemandPatternLibrary:
    return DemandPatternLibrary()


def _pattern(name: str) -> NDArray[np.float64]:
    entry = _library().get_pattern(name)
    multipliers = np.asarray(entry["multipliers"], dtype=float)
    if multipliers.shape != (24,) or entry["pattern_timestep"] != 3600:
        raise ValueError(f"demand pattern {name!r} is not a 24-hour hourly pattern")
    result: NDArray[np.float64] = multipliers / multipliers.mean()
    return result


def hourly_multipliers(config: DemandConfig = DemandConfig()) -> NDArray[np.float64]:
    """The 24 hourly multipliers (hour 0 = 00:00–01:00) of the blend, with mean 1."""
    total_weight = sum(weight for _, weight in config.blend)
    blended = np.zeros(24)
    for name, weight in config.blend:
        blended += weight / total_weight * _pattern(name)
    result: NDArray[np.float64] = blended / blended.mean()
    return result


def _shape(
    hourly: NDArray[np.float64], step_seconds: int, shift_hours: float = 0.0
) -> NDArray[np.float64]:
    """``hourly`` (mean 1) at each step start of a day, interpolated, mean exactly 1."""
    hours = np.arange(0, SECONDS_PER_DAY, step_seconds) / 3600.0 - shift_hours
    # Each hourly value is placed at the middle of its hour; interpolate periodically.
    profile = np.interp(hours, np.arange(24) + 0.5, hourly, period=24.0)
    result: NDArray[np.float64] = profile / profile.mean()
    return result


def _steps_per_day(step_seconds: int) -> int:
    if step_seconds <= 0 or SECONDS_PER_DAY % step_seconds:
        raise ValueError(f"step of {step_seconds} s does not divide a day")
    return SECONDS_PER_DAY // step_seconds


def default_demand_m3h(
    timestamps: pd.DatetimeIndex,
    step_seconds: int,
    config: DemandConfig = DemandConfig(),
) -> NDArray[np.float64]:
    """Default demand (m³/h) for steps starting at ``timestamps``.

    The value depends only on the time of day; with a step that divides 24 h, every
    whole day sums to ``config.daily_volume_m3``.
    """
    _steps_per_day(step_seconds)
    profile = config.mean_demand_m3h * _shape(hourly_multipliers(config), step_seconds)
    midnight = timestamps.normalize()
    seconds_of_day = (timestamps - midnight).total_seconds().to_numpy()
    index = np.floor(seconds_of_day / step_seconds).astype(np.int64) % len(profile)
    result: NDArray[np.float64] = profile[index]
    return result


def holidays(years: range | list[int], region: str = "RP") -> set[dt.date]:
    """Public holidays of the German state ``region`` in ``years``.

    Nationwide: New Year, Good Friday, Easter Monday, Labour Day, Ascension, Whit Monday,
    German Unity Day, Christmas Day and St Stephen's Day; in Rhineland-Palatinate (``RP``)
    also Corpus Christi and All Saints' Day.
    """
    if region not in ("RP", "DE"):
        raise ValueError(f"holiday region {region!r}: known are RP and DE (nationwide)")
    days: set[dt.date] = set()
    for year in years:
        e = easter(year)
        days |= {
            dt.date(year, 1, 1),
            e - dt.timedelta(days=2),
            e + dt.timedelta(days=1),
            dt.date(year, 5, 1),
            e + dt.timedelta(days=39),
            e + dt.timedelta(days=50),
            dt.date(year, 10, 3),
            dt.date(year, 12, 25),
            dt.date(year, 12, 26),
        }
        if region == "RP":
            days |= {e + dt.timedelta(days=60), dt.date(year, 11, 1)}
    return days


def _ar1(rng: np.random.Generator, n: int, persistence: float, std: float) -> NDArray[np.float64]:
    """A stationary AR(1) series of length ``n`` with lag-1 correlation and std given."""
    innovations = rng.normal(0.0, std * np.sqrt(1.0 - persistence**2), n)
    first = rng.normal(0.0, std)
    series, _ = lfilter([1.0], [1.0, -persistence], innovations, zi=[persistence * first])
    result: NDArray[np.float64] = series
    return result


def _excess(x: float) -> float:
    """E[(Z − x)⁺] of a standard normal Z: φ(x) − x (1 − Φ(x))."""
    return float(norm.pdf(x) - x * norm.sf(x))


def _daily_curves(
    dates: pd.DatetimeIndex,
    step_seconds: int,
    config: DemandConfig,
    heat_excess: NDArray[np.float64],
    noise: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``(days, steps)`` demand relative to the mean, :math:`f_d [s_{w(d)}(t) + h_d g(t)]`.

    ``heat_excess`` is :math:`\\min((Z_d - c)^+, m - c)` of each day's heat index (or its
    expectation), ``noise`` the day-to-day volume factor (or 1).
    """
    day_of_year = dates.day_of_year.to_numpy()
    phase = 2.0 * np.pi * (day_of_year - config.seasonal_peak_day) / 365.25
    season = 1.0 + config.seasonal_amplitude * np.cos(phase)
    holiday_dates = holidays(range(dates[0].year, dates[-1].year + 1), config.holiday_region)
    is_holiday = np.array([d.date() in holiday_dates for d in dates])
    weekday = dates.day_of_week.to_numpy()
    day_type = np.select(
        [is_holiday, weekday == 6, weekday == 5],
        [config.holiday_factor, config.sunday_factor, config.saturday_factor],
        1.0,
    )
    summer = np.clip(np.cos(phase), 0.0, None) ** 2
    heat = config.heat_gain * heat_excess * summer

    # Expected values, so that the mean day delivers daily_volume_m3 whatever the seed:
    # a working week with its weekend, E[min((Z − c)⁺, m − c)] = E[(Z − c)⁺] − E[(Z − m)⁺]
    # for the heat, and E[cos²⁺] = 1/4 over a year; the seasonal cosine averages out.
    c, m = config.heat_threshold, config.heat_cap
    mean_heat = config.heat_gain * (_excess(c) - _excess(m)) * 0.25
    mean_week = (5.0 + config.saturday_factor + config.sunday_factor) / 7.0

    # --- the diurnal shapes of the two day types and of garden watering
    hourly = hourly_multipliers(config)
    working = _shape(hourly, step_seconds)
    weekend = _shape(hourly, step_seconds, config.weekend_shift_hours)
    residential = _pattern(config.blend[0][0])
    watering = _shape(residential**2 / np.mean(residential**2), step_seconds)

    late = (is_holiday | (weekday >= 5))[:, None]
    shape = np.where(late, weekend[None, :], working[None, :])
    daily = (season * day_type * noise)[:, None] * (shape + heat[:, None] * watering[None, :])
    result: NDArray[np.float64] = daily / (mean_week * (1.0 + mean_heat))
    return result


def expected_demand_m3h(
    dates: pd.DatetimeIndex | list[pd.Timestamp],
    step_seconds: int = 60,
    config: DemandConfig = DemandConfig(),
) -> NDArray[np.float64]:
    """``(days, steps)``: the demand model's expectation (m³/h) of each step of ``dates``.

    What :func:`generate_demand` draws, with its random parts replaced by their
    expectations: the day-to-day noise and the step noise by 1 (mean 1), the hot-day
    excess by :math:`E[\\min((Z - c)^+, m - c)] = E[(Z - c)^+] - E[(Z - m)^+]` weighted
    by the day's summer factor. Season, day type (Saturday, Sunday, holiday) and their
    diurnal shapes are kept, so the expectation knows a July Sunday from a January
    Monday; the weather of the day it cannot know.
    """
    days = pd.DatetimeIndex(dates).normalize()
    if len(days) == 0:
        return np.zeros((0, _steps_per_day(step_seconds)))
    c, m = config.heat_threshold, config.heat_cap
    heat_excess = np.full(len(days), _excess(c) - _excess(m))
    expected = _daily_curves(days, step_seconds, config, heat_excess, np.ones(len(days)))
    result: NDArray[np.float64] = config.mean_demand_m3h * expected
    return result


def generate_demand(
    start: pd.Timestamp | str,
    days: int,
    seed: int,
    step_seconds: int = 60,
    config: DemandConfig = DemandConfig(),
) -> pd.DataFrame:
    """``days`` days of demand from ``start`` (floored to midnight), one row per step.

    Returns a frame with ``timestamp`` (step start, naive plant time) and ``demand_m3h``
    (m³/h, > 0). The same ``seed``, start, length and configuration give the same series;
    a longer series with the same seed does not repeat a shorter one's values.
    """
    if days < 1:
        raise ValueError(f"{days} days of demand: give at least one")
    per_day = _steps_per_day(step_seconds)
    first = pd.Timestamp(start).normalize()
    dates = pd.date_range(first, periods=days, freq="D")
    rng = np.random.default_rng(seed)

    heat_index = _ar1(rng, days, config.heat_persistence, 1.0)
    c, m = config.heat_threshold, config.heat_cap
    heat_excess = np.clip(heat_index - c, 0.0, m - c)
    noise = 1.0 + config.day_noise_std * rng.standard_normal(days)
    daily = _daily_curves(dates, step_seconds, config, heat_excess, noise)

    # --- AR(1) noise at the step scale, with the time constant of 60 s steps
    persistence = config.step_noise_persistence ** (step_seconds / 60.0)
    step_noise = _ar1(rng, days * per_day, persistence, config.step_noise_std)
    demand = config.mean_demand_m3h * daily.ravel() * np.clip(1.0 + step_noise, 0.2, None)
    timestamps = pd.date_range(
        first, periods=days * per_day, freq=pd.Timedelta(seconds=step_seconds), unit="ns"
    )
    return pd.DataFrame({"timestamp": timestamps, "demand_m3h": demand})
