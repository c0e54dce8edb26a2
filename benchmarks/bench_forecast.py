"""Speed and accuracy of the quantile demand forecaster, printed as JSON.

Fits :class:`policies.forecast.DemandForecaster` on the train split of a data set (the
3-year generated set by default; without it, 16 weeks generated in memory, the first 12
training), times one forecast of 24 h for 1 origin and for 366 origins (one batched call),
and scores the forecasts of every day of the eval split (origins at 00:00, 24 h) against
the seasonal naive (the same step one week earlier), both in the same run on the same
steps. Goals: fit well under 120 s, 366 origins well under 2 s.

Run: ``.venv/bin/python benchmarks/bench_forecast.py [--data data/generated/worms]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import pandas as pd

from policies.forecast import (
    DemandForecaster,
    ForecastConfig,
    evaluate_dataset,
    evaluate_forecaster,
)
from simulator.dataset import read_dataset
from simulator.demand import generate_demand


def timed_ms(call, repeats: int) -> float:
    """Median wall time (ms) of ``repeats`` calls."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="data/generated/worms")
    args = parser.parse_args()
    config = ForecastConfig()
    if (Path(args.data) / "manifest.json").is_file():
        dataset = read_dataset(args.data)
        frame = dataset.frame
        source = str(args.data)
        t0 = time.perf_counter()
        forecaster = DemandForecaster.fit_dataset(dataset, ("train",), config)
        fit_s = time.perf_counter() - t0
        demand = pd.Series(
            frame["demand_m3h"].to_numpy(), index=pd.DatetimeIndex(frame["timestamp"])
        )
        evaluation_start = pd.Timestamp(dataset.split("eval")["timestamp"].iloc[0])

        def evaluate():
            return evaluate_dataset(forecaster, dataset, "eval")
    else:
        generated = generate_demand("2019-01-07", 16 * 7, seed=0)
        demand = pd.Series(
            generated["demand_m3h"].to_numpy(), index=pd.DatetimeIndex(generated["timestamp"])
        )
        source = "generated in memory: 16 weeks from 2019-01-07, seed 0 (no data set found)"
        evaluation_start = demand.index[0] + pd.Timedelta(weeks=12)
        t0 = time.perf_counter()
        forecaster = DemandForecaster.fit(demand, config, end=evaluation_start)
        fit_s = time.perf_counter() - t0
        end = demand.index[-1] + pd.Timedelta(minutes=1)

        def evaluate():
            return evaluate_forecaster(forecaster, demand, evaluation_start, end)

    origins = pd.date_range(evaluation_start + pd.Timedelta(days=7), periods=366, freq="D")
    origins = origins[origins <= demand.index[-1] - pd.Timedelta(hours=1)]
    forecaster.predict(demand, origins[:1])  # warm-up
    predict_1 = timed_ms(lambda: forecaster.predict(demand, origins[:1]), 20)
    predict_many = timed_ms(lambda: forecaster.predict(demand, origins), 5)
    evaluation = evaluate()
    report = {
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count()},
        "data": source,
        "config": config.to_dict(),
        "train_rows": forecaster.meta["rows"],
        "calibration_factors": {f"{q:g}": round(f, 4) for q, f in forecaster.factors.items()},
        "fit_seconds": round(fit_s, 2),
        "predict_1_ms": round(predict_1, 2),
        "predict_366_ms": round(predict_many, 2),
        "predict_366_origins": len(origins),
        "evaluation_eval_split": {
            k: (round(v, 4) if isinstance(v, float) else v)
            for k, v in evaluation.as_dict().items()
            if k != "pinball"
        }
        | {"pinball": {q: round(v, 4) for q, v in evaluation.as_dict()["pinball"].items()}},
        "goals": {"fit_seconds": 120, "predict_366_ms": 2000},
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
