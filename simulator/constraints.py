"""Operating limits of the tank and the figures that say whether a run kept them.

The limits are those of the Worms water works (problem.md §1): at least 3 m of water for
safety, the level below half (5 m) once per operating day for water quality, and the
tank's maximum level (10 m) as the physical limit whose reaching is an overflow.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from simulator.hydraulics import Trace

__all__ = ["OperatingLimits", "RunSummary", "summarize"]


@dataclass(frozen=True)
class OperatingLimits:
    """Tank levels (m above the bottom) that operation must respect.

    Parameters
    ----------
    safety_level_m
        Below this level supply is at risk (3 m: head 50 m).
    quality_level_m
        The level must fall below this once per operating day (5 m: head 52 m).
    """

    safety_level_m: float = 3.0
    quality_level_m: float = 5.0


@dataclass(frozen=True)
class RunSummary:
    """What a run used and whether it kept the limits.

    Attributes
    ----------
    energy_kwh
        Electric energy of all pumps (kWh).
    pumped_m3, delivered_m3, requested_m3
        Water pumped into the tank, delivered to consumers (pumped − stored) and asked for
        (m³); delivered < requested only while the tank was empty.
    kwh_per_m3_pumped, kwh_per_m3_delivered
        Specific energy (kWh/m³); NaN when nothing was pumped / delivered.
    minutes_below_safety
        Minutes of steps during which the level was below ``safety_level_m``.
    minutes_overflow
        Minutes of steps during which the tank stood at its maximum level.
    minutes_empty
        Minutes of steps during which the tank was empty.
    switches
        Changes of action between consecutive steps.
    pump_starts
        Starts of each pump (a pump running in the first step counts as started:
        the engine begins with all pumps off).
    """

    steps: int
    hours: float
    energy_kwh: float
    pumped_m3: float
    delivered_m3: float
    requested_m3: float
    kwh_per_m3_pumped: float
    kwh_per_m3_delivered: float
    start_level_m: float
    end_level_m: float
    min_level_m: float
    max_level_m: float
    minutes_below_safety: float
    minutes_overflow: float
    minutes_empty: float
    switches: int
    pump_starts: dict[str, int]

    def as_dict(self) -> dict[str, object]:
        """Plain data for JSON."""
        return asdict(self)

    def line(self) -> str:
        """The one-line summary the command line prints."""
        return (
            f"energy {self.energy_kwh:,.1f} kWh | {self.kwh_per_m3_delivered:.4f} kWh/m³ "
            f"delivered | {self.delivered_m3:,.0f} m³ delivered | "
            f"{self.minutes_below_safety:g} min below safety level | "
            f"{self.minutes_overflow:g} min overflowing | {self.switches} switches | "
            f"level {self.start_level_m:.2f} → {self.end_level_m:.2f} m"
        )


def summarize(
    trace: Trace,
    actions: tuple[str, ...],
    step_seconds: int,
    tank_area_m2: float,
    limits: OperatingLimits | None = None,
) -> RunSummary:
    """Totals and limit counts of ``trace``: steps of ``step_seconds``, tank of ``tank_area_m2``."""
    if len(trace) == 0:
        raise ValueError("cannot summarise an empty run")
    limits = limits or OperatingLimits()
    hours_per_step = step_seconds / 3600.0
    minutes_per_step = step_seconds / 60.0
    pumped = float(trace.flow_m3h.sum() * hours_per_step)
    stored = float((trace.tank_level_end_m[-1] - trace.tank_level_m[0]) * tank_area_m2)
    delivered = pumped - stored
    energy = float(trace.energy_kwh.sum())
    low = np.minimum(trace.tank_level_m, trace.tank_level_end_m)
    changes = np.flatnonzero(np.diff(trace.action)) + 1
    started = np.concatenate(([0], changes)) if trace.action[0] else changes
    starts = {
        name: int(np.count_nonzero(trace.action[started] == i))
        for i, name in enumerate(actions)
        if i
    }
    levels = np.concatenate((trace.tank_level_m, trace.tank_level_end_m[-1:]))
    return RunSummary(
        steps=len(trace),
        hours=len(trace) * hours_per_step,
        energy_kwh=energy,
        pumped_m3=pumped,
        delivered_m3=delivered,
        requested_m3=float(trace.demand_m3h.sum() * hours_per_step),
        kwh_per_m3_pumped=energy / pumped if pumped > 0 else float("nan"),
        kwh_per_m3_delivered=energy / delivered if delivered > 0 else float("nan"),
        start_level_m=float(trace.tank_level_m[0]),
        end_level_m=float(trace.tank_level_end_m[-1]),
        min_level_m=float(levels.min()),
        max_level_m=float(levels.max()),
        minutes_below_safety=float(np.count_nonzero(low < limits.safety_level_m))
        * minutes_per_step,
        minutes_overflow=float(np.count_nonzero(trace.overflow)) * minutes_per_step,
        minutes_empty=float(np.count_nonzero(trace.empty)) * minutes_per_step,
        switches=len(changes),
        pump_starts=starts,
    )
