"""Time to make and prepare the operation data, against the bare simulation in the same run.

Prints one JSON object:

* ``generate``: :func:`simulator.generate.generate_dataset` for ``--years`` (default 3)
  years — demand generator, operator emulation deciding every minute in closed loop with
  the step-wise engine, sensor noise, Parquet + manifest — with its action shares and
  their differences from the paper's real-world operation (per split and overall), and
  the constraint counts;
* ``baseline_open_loop``: the same actions and demand through :meth:`HydraulicEngine.run`
  (no operator, no noise, nothing written), the floor of what a closed loop can cost;
* ``transitions``: building the transition arrays of each reward (Π1, Π2) and saving them;
* ``import``: the generated log written as a CSV and read back by ``data import``.

Run: ``.venv/bin/python benchmarks/bench_data.py [--years 3] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from simulator.constraints import daily_constraints, days_summary, pumps_on_from_names
from simulator.dataset import action_indices
from simulator.generate import GenerateConfig, generate_dataset
from simulator.hydraulics import HydraulicEngine
from simulator.network import build_network

PAPER_SHARES = {"NOP": 30.47, "NP1": 8.30, "NP2": 43.42, "NP3": 8.31, "NP4": 9.50}


def shares(pumps: np.ndarray) -> dict[str, float]:
    return {a: round(100.0 * float(np.mean(pumps == a)), 2) for a in PAPER_SHARES}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--years", type=int, default=3, help="years to generate (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    parser.add_argument("--skip-import", action="store_true", help="leave out the import")
    args = parser.parse_args()

    config = GenerateConfig(years=args.years, seed=args.seed)
    result: dict[str, object] = {
        "benchmark": "data",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "years": args.years,
        "seed": args.seed,
    }
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "set"
        t0 = time.perf_counter()
        dataset = generate_dataset(out, config)
        generate_s = time.perf_counter() - t0
        frame = dataset.frame
        pumps = frame["pump"].to_numpy()
        overall = shares(pumps)
        per_split = {
            name: shares(pumps[frame["split"].to_numpy() == name])
            for name in ("train", "eval", "test")
        }
        worst = max(abs(s[a] - PAPER_SHARES[a]) for s in (overall, *per_split.values()) for a in s)
        names = ["NP1", "NP2", "NP3", "NP4"]
        days = daily_constraints(
            frame["timestamp"], frame["tank_level_m"].to_numpy(),
            pumps_on_from_names(pumps, names), names, 10.0, 60,
        )  # fmt: skip
        daily_volume = frame.set_index("timestamp")["demand_m3h"].resample("D").sum() / 60
        result["generate"] = {
            "rows": len(frame),
            "seconds": round(generate_s, 2),
            "steps_per_s": round(len(frame) / generate_s),
            "action_shares_pct": overall,
            "action_shares_pct_per_split": per_split,
            "paper_shares_pct": PAPER_SHARES,
            "max_abs_difference_pp": round(worst, 2),
            "goal_pp": 3.0,
            "mean_daily_volume_m3": round(float(daily_volume.mean()), 1),
            "max_daily_volume_m3": round(float(daily_volume.max()), 1),
            **days_summary(days, names),
        }

        engine = HydraulicEngine(build_network(config.network), config.engine)
        actions = action_indices(pumps, engine.actions)
        engine.reset(config.initial_level_m)
        t0 = time.perf_counter()
        engine.run(actions, frame["demand_m3h"].to_numpy())
        open_s = time.perf_counter() - t0
        engine.close()
        result["baseline_open_loop"] = {
            "seconds": round(open_s, 2),
            "steps_per_s": round(len(frame) / open_s),
            "ratio_generate_vs_open_loop": round(open_s / generate_s, 3),
        }

        try:
            from simulator.transitions import build_transitions
        except ImportError:  # pragma: no cover - the module comes with the POMDP
            build_transitions = None
        if build_transitions is not None:
            timings: dict[str, object] = {}
            for kind in ("pi1", "pi2"):
                t0 = time.perf_counter()
                transitions = build_transitions(frame, kind)
                built = time.perf_counter() - t0
                t0 = time.perf_counter()
                transitions.save(out)
                saved = time.perf_counter() - t0
                timings[kind] = {
                    "transitions": len(transitions.action),
                    "build_seconds": round(built, 2),
                    "save_seconds": round(saved, 2),
                    "mean_reward": round(float(np.mean(transitions.reward)), 4),
                }
            result["transitions"] = timings

        if not args.skip_import:
            from simulator.scada import import_scada

            csv = Path(tmp) / "log.csv"
            t0 = time.perf_counter()
            frame.drop(columns=["split", "energy_kwh"]).to_csv(csv, index=False)
            written = time.perf_counter() - t0
            t0 = time.perf_counter()
            report = import_scada(csv, Path(tmp) / "imported")
            imported = time.perf_counter() - t0
            result["import"] = {
                "rows": report.rows_read,
                "csv_write_seconds": round(written, 2),
                "import_seconds": round(imported, 2),
                "rows_per_s": round(report.rows_read / imported),
            }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
