"""Replay a schedule on a demand series through the step-wise engine."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from simulator.constraints import OperatingLimits, RunSummary, summarize
from simulator.demand import default_demand_m3h
from simulator.hydraulics import EngineConfig, HydraulicEngine
from simulator.schedule import (
    demand_for_steps,
    read_demand,
    read_schedule,
    schedule_actions,
    step_times,
)

__all__ = ["Replay", "replay_schedule"]


@dataclass(frozen=True)
class Replay:
    """One row per step (``timestamp``, ``pump``, then the ``Trace`` arrays) and the summary."""

    table: pd.DataFrame
    summary: RunSummary


def replay_schedule(
    engine: HydraulicEngine,
    schedule_path: str | Path,
    start: pd.Timestamp,
    days: float,
    initial_level_m: float | None = None,
    demand_path: str | Path | None = None,
    limits: OperatingLimits | None = None,
    progress: Callable[[int], object] | None = None,
) -> Replay:
    """Run the schedule in ``schedule_path`` for ``days`` from ``start``.

    The demand comes from ``demand_path`` (``timestamp,demand_m3h``) or, without one, from
    the default daily curve (:func:`simulator.demand.default_demand_m3h`). Every input is
    checked before the first step; errors are :class:`~simulator.errors.InputError`.
    """
    config: EngineConfig = engine.config
    times = step_times(start, days, config.step_seconds)
    schedule = read_schedule(schedule_path, engine.actions)
    actions = schedule_actions(schedule, times)
    if demand_path is None:
        demand = default_demand_m3h(times, config.step_seconds)
    else:
        series = read_demand(demand_path, engine.layout.pump_max_flow_m3h)
        demand = demand_for_steps(series, times)
    engine.reset(initial_level_m)  # checks the level before anything runs
    trace = engine.run(actions, demand, progress=progress)
    table = trace.to_frame(times, engine.actions)
    summary = summarize(
        trace, engine.actions, config.step_seconds, engine.layout.tank_area_m2, limits
    )
    return Replay(table, summary)
