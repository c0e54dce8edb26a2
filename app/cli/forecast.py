"""``pumpsched forecast train|evaluate``: the demand forecaster (P10/P50/P90)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from app.cli.common import Commands, names
from simulator.choices import SPLITS
from simulator.errors import InputError

__all__ = ["register"]


def _forecast_train(args: argparse.Namespace) -> None:
    from policies.forecast import DemandForecaster, ForecastConfig
    from policies.mpc import FORECASTER_FILE
    from simulator.dataset import read_dataset
    from simulator.files import json_safe

    dataset = read_dataset(args.data)
    out = Path(args.out) if args.out else Path(args.data) / FORECASTER_FILE
    if out.exists() and not args.overwrite:
        raise InputError(f"{out} exists: give --overwrite to replace it")
    splits = list(names(args.splits))
    t0 = time.perf_counter()
    forecaster = DemandForecaster.fit_dataset(dataset, splits, ForecastConfig(seed=args.seed))
    forecaster.save(out)
    figures = {"forecaster": str(out), "fit_seconds": time.perf_counter() - t0, **forecaster.meta}
    if args.json:
        print(json.dumps(json_safe(figures), indent=2, default=str))
    else:
        print(
            f"forecaster trained on {', '.join(splits)} in {figures['fit_seconds']:.1f} s → {out}"
        )


def _forecast_evaluate(args: argparse.Namespace) -> None:
    from policies.forecast import DemandForecaster, evaluate_dataset
    from policies.mpc import FORECASTER_FILE
    from simulator.dataset import read_dataset
    from simulator.files import json_safe

    dataset = read_dataset(args.data)
    path = Path(args.forecaster) if args.forecaster else Path(args.data) / FORECASTER_FILE
    forecaster = DemandForecaster.load(path)
    result = evaluate_dataset(forecaster, dataset, args.period, hours=args.hours)
    figures = result.as_dict()
    if args.json:
        print(json.dumps(json_safe(figures), indent=2, default=str))
        return
    print(f"{args.period}: {figures['origins']} forecasts of {args.hours:g} h from 00:00")
    mape, naive = figures["mape_pct"], figures["naive_mape_pct"]
    print(f"  MAPE (P50)      {mape:6.2f} %   seasonal naive {naive:6.2f} %")
    pinball = ", ".join(f"P{round(float(q) * 100)} {v:.1f}" for q, v in figures["pinball"].items())
    print(f"  pinball (m³/h)  {pinball}   naive as P50 {figures['naive_pinball_50']:.1f}")
    print(f"  P10–P90 covers  {figures['coverage_pct']:.1f} % of the step means")


def register(commands: Commands) -> None:
    """Add ``forecast train`` and ``forecast evaluate``."""
    fc = commands.add_parser(
        "forecast", help="the demand forecaster (P10/P50/P90): train, evaluate"
    )
    sub = fc.add_subparsers(dest="forecast_command", required=True, metavar="COMMAND")
    train = sub.add_parser("train", help="learn the quantile forecaster from a data set's demand")
    train.add_argument("data", metavar="DIR", help="data-set directory")
    train.add_argument(
        "--splits", default="train", help="splits whose demand it learns from (default train)"
    )
    train.add_argument("--out", metavar="FILE", help="default DIR/forecaster.joblib")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--overwrite", action="store_true", help="replace an existing file")
    train.add_argument("--json", action="store_true", help="print JSON")
    train.set_defaults(handler=_forecast_train)
    ev = sub.add_parser("evaluate", help="score it on a split against the seasonal-naive forecast")
    ev.add_argument("data", metavar="DIR", help="data-set directory")
    ev.add_argument("--forecaster", metavar="FILE", help="default DIR/forecaster.joblib")
    ev.add_argument("--period", default="eval", choices=list(SPLITS))
    ev.add_argument("--hours", type=float, default=24.0, help="lead of each forecast (h)")
    ev.add_argument("--json", action="store_true", help="print JSON")
    ev.set_defaults(handler=_forecast_evaluate)
