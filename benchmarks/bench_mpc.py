"""Speed of the receding-horizon planner ``mpc``: time per re-plan, against the optimum's day.

On a data set (``--data``, default ``data/generated/worms``; its forecaster
``forecaster.joblib`` is trained here first if missing, and timed) it re-plans from the
recorded state at every hour of ``--days`` evaluation days, on the learned forecaster's
P10/P50/P90 issued at that hour, and prints one JSON object:

* ``forecaster``: training time (if trained here), one forecast of 48 h (ms) and the 24
  forecasts of a day's re-plans in one call (ms);
* ``replan``: the DP's time per re-plan (s: mean, p50, p95, max; goal ≤ 1 s) with the
  planner's defaults (horizon 25–48 h, 5 cm grid) and the horizon lengths;
* ``baseline``: in the same run, the perfect-foresight optimum's DP for one 24 h day with
  its own defaults (2 cm grid, 8 polish rounds), from the same states at 00:00.

Run: ``.venv/bin/python benchmarks/bench_mpc.py [--days 5]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import pandas as pd

from policies.forecast import DemandForecaster
from policies.mpc import FORECASTER_FILE, ModelForecast, MPCPolicy, demand_series
from policies.optimum import OptimumConfig, plan_schedule
from policies.pump_model import CheckedState, PlantState, pump_model
from simulator.dataset import read_dataset
from simulator.env import DayEpisodes
from simulator.problem import ProblemConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default="data/generated/worms")
    parser.add_argument("--days", type=int, default=5, help="evaluation days (spread evenly)")
    args = parser.parse_args()
    dataset = read_dataset(args.data)
    path = Path(args.data) / FORECASTER_FILE
    result: dict[str, object] = {
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count()},
        "data": args.data,
    }
    fit_seconds = None
    if not path.is_file():
        t0 = time.perf_counter()
        DemandForecaster.fit_dataset(dataset).save(path)
        fit_seconds = time.perf_counter() - t0
    forecaster = DemandForecaster.load(path)
    history = demand_series(dataset.frame)
    model = pump_model()
    source = ModelForecast(forecaster, history)
    planner = MPCPolicy(source, model=model)
    episodes = DayEpisodes(dataset.frame, "eval", ProblemConfig())
    chosen = np.linspace(0, len(episodes) - 2, args.days).round().astype(int).tolist()
    levels = dataset.frame["tank_level_m"].to_numpy(dtype=float)

    day0 = episodes.dates[chosen[0]]
    t0 = time.perf_counter()
    source.forecast([day0], 2880, model.step_seconds)
    one_ms = 1000 * (time.perf_counter() - t0)
    hours = [day0 + pd.Timedelta(hours=h) for h in range(24)]
    t0 = time.perf_counter()
    source.forecast(hours, 2880, model.step_seconds)
    day_ms = 1000 * (time.perf_counter() - t0)

    replan: list[float] = []
    steps: list[int] = []
    baseline: list[float] = []
    for day in chosen:
        start = int(episodes.starts[day])
        date = episodes.dates[day]
        origins = [date + pd.Timedelta(hours=h) for h in range(24)]
        forecasts = source.forecast(origins, 2880, model.step_seconds)
        for h, origin in enumerate(origins):
            n = planner.horizon_steps(origin)
            level = float(np.clip(levels[start + 60 * h], model.min_level_m, model.max_level_m))
            state = CheckedState(origin, level, 0, 0, False)
            t0 = time.perf_counter()
            planner.plan(state, forecasts[h][:, :n], float(levels[start]))
            replan.append(time.perf_counter() - t0)
            steps.append(n)
        t0 = time.perf_counter()
        plan_schedule(model, PlantState(date, float(levels[start])), episodes.demand(day),
                      config=OptimumConfig())  # fmt: skip
        baseline.append(time.perf_counter() - t0)
    seconds = np.array(replan)
    result["forecaster"] = {
        "fit_seconds": fit_seconds,
        "trained_here": fit_seconds is not None,
        "predict_48h_ms": one_ms,
        "predict_24_origins_48h_ms": day_ms,
    }
    result["replan"] = {
        "replans": len(replan),
        "days": [str(episodes.dates[d].date()) for d in chosen],
        "mean_s": float(seconds.mean()),
        "p50_s": float(np.percentile(seconds, 50)),
        "p95_s": float(np.percentile(seconds, 95)),
        "max_s": float(seconds.max()),
        "horizon_hours": [min(steps) / 60, max(steps) / 60],
        "goal_s": 1.0,
        "met": bool(np.percentile(seconds, 95) <= 1.0),
    }
    result["baseline"] = {
        "what": "the perfect-foresight optimum's DP for one 24 h day (2 cm grid, 8 polish rounds)",
        "mean_s": float(np.mean(baseline)),
        "max_s": float(np.max(baseline)),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
