"""Operating limits of the tank and the figures that say whether a run kept them.

The limits are those of the Worms water works (docs/engine.md, "The reference plant"):
at least 3 m of water for safety, the level below half (5 m) once per operating day for
water quality, and the tank's maximum level (10 m) as the physical limit whose reaching
is an overflow.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from simulator.hydraulics import Trace

__all__ = [
    "OperatingLimits",
    "RunSummary",
    "StepFlags",
    "daily_constraints",
    "day_problems",
    "days_summary",
    "pumps_on_from_actions",
    "pumps_on_from_names",
    "step_flags",
    "summarize",
]


@dataclass(frozen=True)
class OperatingLimits:
    """Tank levels (m above the bottom) that operation must respect.

    Parameters
    ----------
    safety_level_m
        Below this level supply is at risk (3 m: head 50 m).
    quality_level_m
        The level must fall below this once per operating day (5 m: head 52 m).
    overflow_margin_m
        A *logged* level within this distance of the tank's maximum counts as an
        overflow (sensor noise); simulated runs use the engine's own overflow flags.
    """

    safety_level_m: float = 3.0
    quality_level_m: float = 5.0
    overflow_margin_m: float = 0.02


def pumps_on_from_names(
    pump: Sequence[str] | NDArray[np.object_] | pd.Series, pump_names: Sequence[str]
) -> NDArray[np.bool_]:
    """``(steps, pumps)`` on/off matrix of a column of action names (``NOP``, ``NP1`` …)."""
    names = np.asarray(pump, dtype=object)
    on: NDArray[np.bool_] = names[:, None] == np.asarray(pump_names, dtype=object)[None, :]
    return on


def day_problems(
    days: pd.DataFrame,
    pump_names: Sequence[str],
    end: pd.Timestamp,
    limits: OperatingLimits,
    quality_met_before: bool = False,
    used_before: Collection[str] = (),
) -> list[str]:
    """What a run breaks, a sentence per problem and day, from :func:`daily_constraints`.

    ``end`` is the end of the run: a day that does not end before it is not blamed for
    the quality condition. ``quality_met_before`` and ``used_before`` (pumps that ran
    earlier on the first day and are not running at the start) carry the first day's
    state from before the run: meeting the quality condition, and starting a pump again.
    """
    problems: list[str] = []
    for position, stamp in enumerate(pd.DatetimeIndex(days.index)):
        row = days.iloc[position]
        day = stamp.date()
        if row["minutes_below_safety"] > 0:
            problems.append(
                f"{day}: {row['minutes_below_safety']:g} min below {limits.safety_level_m:g} m"
            )
        if row["minutes_overflow"] > 0:
            problems.append(f"{day}: {row['minutes_overflow']:g} min overflowing")
        if row["simultaneous_pump_minutes"] > 0:
            problems.append(f"{day}: {row['simultaneous_pump_minutes']:g} min with two pumps")
        complete = stamp + pd.Timedelta(days=1) <= end
        met = bool(row["quality_met"]) or (position == 0 and quality_met_before)
        if complete and not met:
            problems.append(f"{day}: the level never fell below {limits.quality_level_m:g} m")
        for name in pump_names:
            starts = int(row[f"starts_{name}"])
            again = position == 0 and name in used_before
            if starts > 1 or (starts and again):
                problems.append(f"{day}: {name} started again (once a day)")
    return problems


def days_summary(days: pd.DataFrame, pump_names: Sequence[str]) -> dict[str, object]:
    """Totals of a :func:`daily_constraints` table, as plain numbers for reports and JSON."""
    return {
        "days": len(days),
        "violating_days": int(days["violating"].sum()),
        "minutes_below_safety": float(days["minutes_below_safety"].sum()),
        "minutes_overflow": float(days["minutes_overflow"].sum()),
        "quality_missed_days": int((~days["quality_met"]).sum()),
        "simultaneous_pump_minutes": float(days["simultaneous_pump_minutes"].sum()),
        "pump_starts_per_day": {p: round(float(days[f"starts_{p}"].mean()), 2) for p in pump_names},
        "switches_per_day": round(float(days["switches"].mean()), 2),
    }


def pumps_on_from_actions(actions: NDArray[np.integer], n_pumps: int) -> NDArray[np.bool_]:
    """``(steps, n_pumps)`` on/off matrix of action indices (0 = NOP, i = pump i)."""
    index = np.asarray(actions, dtype=np.int64)
    if index.size and (index.min() < 0 or index.max() > n_pumps):
        raise ValueError(f"actions must be indices 0..{n_pumps}")
    on: NDArray[np.bool_] = index[:, None] == np.arange(1, n_pumps + 1)[None, :]
    return on


@dataclass(frozen=True)
class StepFlags:
    """What each step did to the limits (arrays over steps; the definitions used everywhere).

    Attributes
    ----------
    low_m, high_m
        The lowest and highest level of the step (m).
    below_safety
        The level was below the safety level during the step.
    overflow
        The tank stood at its maximum level.
    quality
        The level was below the quality level (the day's condition is met by any such step).
    starts
        ``(steps, pumps)``: the pump started at this step.
    switch
        The running pumps changed at this step.
    simultaneous
        Two or more pumps ran.
    """

    low_m: NDArray[np.float64]
    high_m: NDArray[np.float64]
    below_safety: NDArray[np.bool_]
    overflow: NDArray[np.bool_]
    quality: NDArray[np.bool_]
    starts: NDArray[np.bool_]
    switch: NDArray[np.bool_]
    simultaneous: NDArray[np.bool_]


def step_flags(
    level_m: NDArray[np.floating],
    pumps_on: NDArray[np.bool_],
    previous_on: NDArray[np.bool_],
    max_level_m: float,
    limits: OperatingLimits | None = None,
    level_end_m: NDArray[np.floating] | None = None,
    overflow: NDArray[np.bool_] | None = None,
) -> StepFlags:
    """The limit flags of steps, each given its start level, its pumps and the pumps before.

    Works on any batch of steps — consecutive steps of one run (``previous_on`` is then
    ``pumps_on`` shifted by one) or the same step of many episodes at once. Arguments as
    in :func:`daily_constraints`; ``previous_on`` is ``(steps, pumps)``.
    """
    limits = limits or OperatingLimits()
    level = np.asarray(level_m, dtype=float)
    low = level if level_end_m is None else np.minimum(level, np.asarray(level_end_m, float))
    high = level if level_end_m is None else np.maximum(level, np.asarray(level_end_m, float))
    if overflow is None:
        overflow = high >= max_level_m - limits.overflow_margin_m
    on = np.asarray(pumps_on, dtype=bool)
    before = np.asarray(previous_on, dtype=bool)
    return StepFlags(
        low_m=low,
        high_m=high,
        below_safety=low < limits.safety_level_m,
        overflow=np.asarray(overflow, dtype=bool),
        quality=low < limits.quality_level_m,
        starts=on & ~before,
        switch=(on != before).any(axis=1),
        simultaneous=on.sum(axis=1) > 1,
    )


def daily_constraints(
    timestamps: pd.DatetimeIndex | pd.Series,
    level_m: NDArray[np.floating],
    pumps_on: NDArray[np.bool_],
    pump_names: Sequence[str],
    max_level_m: float,
    step_seconds: int,
    limits: OperatingLimits | None = None,
    level_end_m: NDArray[np.floating] | None = None,
    overflow: NDArray[np.bool_] | None = None,
    previous_on: NDArray[np.bool_] | None = None,
) -> pd.DataFrame:
    """The constraint figures of every operating day, the one check used everywhere.

    Parameters
    ----------
    timestamps
        Step starts (naive, plant time); a day is a calendar day.
    level_m
        Tank level at each step start (m); with ``level_end_m`` (the level at each step
        end, as a simulation gives it) the lower of the two counts for the safety check.
    pumps_on
        ``(steps, pumps)`` booleans: which pumps run during each step.
    pump_names
        Names of the pump columns, for the ``starts_<name>`` columns.
    max_level_m
        The tank's maximum level (m).
    step_seconds
        Δt (s), to turn steps into minutes.
    limits
        The limits; default :class:`OperatingLimits`.
    overflow
        Per-step overflow flags (a simulation's); without them a level within
        ``limits.overflow_margin_m`` of ``max_level_m`` counts.
    previous_on
        Pumps running before the first step (default: none), for the starts.

    Returns
    -------
    pandas.DataFrame
        One row per day (index ``date``): ``steps``, ``minutes_below_safety``,
        ``minutes_overflow``, ``quality_met`` (the level went below
        ``limits.quality_level_m``), ``min_level_m``, ``max_level_m``, ``switches``
        (changes of the running pumps, one at the first step of a day counts for that
        day), ``simultaneous_pump_minutes`` (two or more pumps at once; must be 0),
        ``starts_<pump>`` for each pump, ``pump_starts`` (their sum) and ``violating``
        (any minute below safety, overflowing or with two pumps).
    """
    limits = limits or OperatingLimits()
    times = pd.DatetimeIndex(timestamps)
    level = np.asarray(level_m, dtype=float)
    on = np.asarray(pumps_on, dtype=bool)
    n = len(times)
    if level.shape != (n,) or on.shape != (n, len(pump_names)):
        raise ValueError(
            f"{n} timestamps, {level.shape} levels and {on.shape} pump states do not match "
            f"({len(pump_names)} pumps)"
        )
    if n == 0:
        raise ValueError("no steps to check")
    before = np.zeros(len(pump_names), bool) if previous_on is None else np.asarray(previous_on)
    flags = step_flags(
        level,
        on,
        np.vstack((before[None, :], on[:-1])),
        max_level_m,
        limits,
        level_end_m=level_end_m,
        overflow=overflow,
    )
    minutes = step_seconds / 60.0
    frame = pd.DataFrame(
        {
            "steps": 1,
            "minutes_below_safety": flags.below_safety * minutes,
            "minutes_overflow": flags.overflow * minutes,
            "quality_met": flags.quality,
            "min_level_m": flags.low_m,
            "max_level_m": flags.high_m,
            "switches": flags.switch,
            "simultaneous_pump_minutes": flags.simultaneous * minutes,
            **{f"starts_{name}": flags.starts[:, i] for i, name in enumerate(pump_names)},
        },
        index=pd.Index(times.normalize(), name="date"),
    )
    days = frame.groupby(level="date").agg(
        {
            "steps": "sum",
            "minutes_below_safety": "sum",
            "minutes_overflow": "sum",
            "quality_met": "any",
            "min_level_m": "min",
            "max_level_m": "max",
            "switches": "sum",
            "simultaneous_pump_minutes": "sum",
            **{f"starts_{name}": "sum" for name in pump_names},
        }
    )
    days["pump_starts"] = days[[f"starts_{name}" for name in pump_names]].sum(axis=1)
    days["violating"] = (
        (days["minutes_below_safety"] > 0)
        | (days["minutes_overflow"] > 0)
        | (days["simultaneous_pump_minutes"] > 0)
    )
    return days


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
        Changes of the running pumps from step to step; a pump running in the first step
        counts (the engine begins with all pumps off), as in :func:`daily_constraints`.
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
    # The day grouping does not matter for totals: any calendar will do.
    clock = pd.date_range("2000-01-01", periods=len(trace), freq=pd.Timedelta(seconds=step_seconds))
    pumps = list(actions[1:])
    days = daily_constraints(
        clock,
        trace.tank_level_m,
        pumps_on_from_actions(trace.action, len(pumps)),
        pumps,
        max_level_m=np.inf,
        step_seconds=step_seconds,
        limits=limits,
        level_end_m=trace.tank_level_end_m,
        overflow=trace.overflow,
    )
    pumped = float(trace.flow_m3h.sum() * hours_per_step)
    stored = float((trace.tank_level_end_m[-1] - trace.tank_level_m[0]) * tank_area_m2)
    delivered = pumped - stored
    energy = float(trace.energy_kwh.sum())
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
        minutes_below_safety=float(days["minutes_below_safety"].sum()),
        minutes_overflow=float(days["minutes_overflow"].sum()),
        minutes_empty=float(np.count_nonzero(trace.empty)) * minutes_per_step,
        switches=int(days["switches"].sum()),
        pump_starts={name: int(days[f"starts_{name}"].sum()) for name in pumps},
    )
