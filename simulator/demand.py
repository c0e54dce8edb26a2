"""Water demand: the documented default daily curve built from WNTR's pattern library.

The default curve stands in for measured demand wherever none is given. It blends the
Micropolis residential, commercial and industrial 24-hour patterns of WNTR's
``DemandPatternLibrary`` (70 % / 20 % / 10 %), interpolates them linearly and
periodically to the simulation step, and scales the result so that one day delivers
``daily_volume_m3`` (20,000 m³ for the Worms reference, problem.md §1).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from wntr.library import DemandPatternLibrary

__all__ = ["DemandCurveConfig", "default_demand_m3h", "hourly_multipliers"]

SECONDS_PER_DAY = 86_400


@dataclass(frozen=True)
class DemandCurveConfig:
    """The default daily demand curve.

    Parameters
    ----------
    daily_volume_m3
        Water delivered per day (m³); 20,000 m³ is the Worms average.
    blend
        ``(WNTR library pattern name, weight)`` pairs; weights are normalised to sum 1.
        Micropolis_2 is residential, Micropolis_4 commercial (schools, shops, offices),
        Micropolis_3 industrial (a three-shift factory).
    """

    daily_volume_m3: float = 20_000.0
    blend: tuple[tuple[str, float], ...] = (
        ("Micropolis_2", 0.7),
        ("Micropolis_4", 0.2),
        ("Micropolis_3", 0.1),
    )

    @property
    def mean_demand_m3h(self) -> float:
        """Mean demand (m³/h) over a day."""
        return self.daily_volume_m3 / 24.0


@cache
def _library() -> DemandPatternLibrary:
    return DemandPatternLibrary()


def hourly_multipliers(config: DemandCurveConfig = DemandCurveConfig()) -> NDArray[np.float64]:
    """The 24 hourly multipliers (hour 0 = 00:00–01:00) of the blend, with mean 1."""
    total_weight = sum(weight for _, weight in config.blend)
    blended = np.zeros(24)
    for name, weight in config.blend:
        entry = _library().get_pattern(name)
        multipliers = np.asarray(entry["multipliers"], dtype=float)
        if multipliers.shape != (24,) or entry["pattern_timestep"] != 3600:
            raise ValueError(f"demand pattern {name!r} is not a 24-hour hourly pattern")
        blended += weight / total_weight * multipliers / multipliers.mean()
    result: NDArray[np.float64] = blended / blended.mean()
    return result


def _daily_profile(step_seconds: int, config: DemandCurveConfig) -> NDArray[np.float64]:
    """Demand (m³/h) at each step start of one day, mean exactly ``mean_demand_m3h``."""
    hours = np.arange(0, SECONDS_PER_DAY, step_seconds) / 3600.0
    hourly = hourly_multipliers(config)
    # Each hourly value is placed at the middle of its hour; interpolate periodically.
    profile = np.interp(hours, np.arange(24) + 0.5, hourly, period=24.0)
    result: NDArray[np.float64] = config.mean_demand_m3h * profile / profile.mean()
    return result


def default_demand_m3h(
    timestamps: pd.DatetimeIndex,
    step_seconds: int,
    config: DemandCurveConfig = DemandCurveConfig(),
) -> NDArray[np.float64]:
    """Default demand (m³/h) for steps starting at ``timestamps``.

    The value depends only on the time of day; with a step that divides 24 h, every
    whole day sums to ``config.daily_volume_m3``.
    """
    if SECONDS_PER_DAY % step_seconds:
        raise ValueError(f"step of {step_seconds} s does not divide a day")
    profile = _daily_profile(step_seconds, config)
    midnight = timestamps.normalize()
    seconds_of_day = (timestamps - midnight).total_seconds().to_numpy()
    index = np.floor(seconds_of_day / step_seconds).astype(np.int64) % len(profile)
    return profile[index]
