"""Speed and quality of the perfect-foresight optimum and the safety shield, in one run.

Generates ``--days`` + 1 days of operation (demand and the operator emulation through the
step-wise engine; the extra day gives the last day its recorded end level), then prints
one JSON object:

* ``pump_model``: time to tabulate the pumps from EPANET;
* ``optimum``: per day and in total, the DP's solve time (s/day, mean and max), the
  EPANET re-simulation time, the optimum's energy (kWh) against the recorded energy of
  the operator emulation on the same days, the saving (%) and the record's gap to the
  optimum (%), whether every re-simulated day keeps every constraint;
* ``baseline``: the operator emulation's energy on the same days, logged and replayed
  through the engine from the same 00:00 level (the evaluation's "real world" row),
  and the replay time;
* ``sensitivity``: the same days solved with ``--fine-minutes`` (5) decision blocks: energy
  and solve time, i.e. what the coarser default block costs;
* ``shield``: an always-NOP policy rolled out over the days without and with the shield
  (look-ahead on the recorded demand, on the current demand held, and the stricter
  "held over the window" check): minutes below 3 m, overflow minutes, interventions and
  the shield's cost per step (ms); and the optimum's schedules with the shield, to show
  how little it touches a policy that keeps the limits;
* ``level_grid``: the same days on the coarser ``--coarse-step`` (0.04 m) level grid: energy
  against the default grid's (an option only if it costs < 0.1 %) and solve time;
* ``speed``: a 24 h schedule as the service makes it (:func:`optimum_schedule`, the engine
  reused) from each day's recorded 00:00 state and from a mid-day state (13:07, NP2
  running, NP3 used), p50/p90 wall and CPU time: cold (the transition cache cleared) and
  warm (the same demand again), each run in turn with the baseline — the implementation
  at ``--baseline-rev`` (before issue 21's work; the same answers, checked here) loaded
  from git — and a fixed numpy operation (a sort of 10⁶ doubles) as a gauge of the
  machine's load; and whether the goal (p50 ≤ 150 ms cold) is met.

Run: ``.venv/bin/python benchmarks/bench_optimum.py [--days 7] [--start 2019-07-20]``;
``--speed-only`` for the ``speed`` section alone.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pandas as pd

from policies import optimum as optimum_module
from policies.evaluation import rollout
from policies.optimum import DayOptimum, OptimumConfig, optimum_days, schedule_policy
from policies.pump_model import PlantState, PumpModel, build_pump_model
from policies.shield import SafetyShield, ShieldConfig, recorded_demand
from simulator.dataset import Dataset
from simulator.env import DayEpisodes, EnvConfig
from simulator.generate import GenerateConfig, generate_operation
from simulator.hydraulics import HydraulicEngine
from simulator.problem import ProblemConfig


def stats(values: list[float], digits: int = 3) -> dict[str, float]:
    return {
        "mean": round(statistics.fmean(values), digits),
        "max": round(max(values), digits),
        "min": round(min(values), digits),
    }


def replay_recorded(dataset: Dataset, days: list[int]) -> tuple[list[float], float]:
    """The recorded actions replayed through the engine from each day's 00:00 level."""
    episodes = DayEpisodes(dataset.frame, "train", ProblemConfig())
    energies = []
    with HydraulicEngine() as engine:
        t0 = time.perf_counter()
        for i in days:
            engine.reset(episodes.initial_level(i))
            trace = engine.run(episodes.recorded_actions(i), episodes.demand(i))
            energies.append(float(trace.energy_kwh.sum()))
        seconds = time.perf_counter() - t0
    return energies, seconds


def shielded(
    policy: Callable[[np.ndarray], np.ndarray],
    dataset: Dataset,
    days: list[int],
    config: ShieldConfig,
    demand: np.ndarray | None,
) -> dict[str, Any]:
    shield = SafetyShield(policy, config=config, demand_m3h=demand)
    t0 = time.perf_counter()
    figures = rollout(shield, dataset, EnvConfig(split="train"), days)
    seconds = time.perf_counter() - t0
    return {
        "minutes_below_safety": figures.minutes_below_safety,
        "minutes_overflow": figures.minutes_overflow,
        "quality_missed_days": figures.quality_missed_days,
        "interventions_per_day": round(shield.total_interventions / len(days), 1),
        "rescues_per_day": round(float(shield.rescues.mean()), 2),
        "pump_starts_per_day": round(figures.pump_starts_per_day, 2),
        "energy_kwh": round(figures.energy_kwh, 1),
        "seconds": round(seconds, 3),
    }


def shield_runs(
    dataset: Dataset, days: list[int], optimum_actions: list[np.ndarray]
) -> dict[str, object]:
    """The always-NOP policy and the optimum's schedules, without and with the shield."""
    config = EnvConfig(split="train")

    def nop(obs: np.ndarray) -> np.ndarray:
        return np.zeros(len(obs), dtype=np.int64)

    recorded = recorded_demand(dataset, "train", days)
    default, hold = ShieldConfig(), ShieldConfig(commit_minutes=ShieldConfig().lookahead_minutes)
    t0 = time.perf_counter()
    plain = rollout(nop, dataset, config, days)
    plain_seconds = time.perf_counter() - t0
    nop_default = shielded(nop, dataset, days, default, recorded)
    nop_default["shield_ms_per_step"] = round(
        1000 * (nop_default["seconds"] - plain_seconds) / 1440, 3
    )
    optimum = schedule_policy(optimum_actions)
    optimum_plain = rollout(optimum, dataset, config, days)
    return {
        "days": len(days),
        "config": {
            "lookahead_minutes": default.lookahead_minutes,
            "commit_minutes": default.commit_minutes,
            "demand_margin": default.demand_margin,
        },
        "nop_policy": {
            "unshielded": {
                "minutes_below_safety": plain.minutes_below_safety,
                "minutes_overflow": plain.minutes_overflow,
                "seconds": round(plain_seconds, 3),
            },
            "shielded_recorded_demand": nop_default,
            "shielded_persistence": shielded(nop, dataset, days, default, None),
            "shielded_held_45min_recorded_demand": shielded(nop, dataset, days, hold, recorded),
        },
        "optimum_policy": {
            "unshielded_energy_kwh": round(optimum_plain.energy_kwh, 1),
            "shielded_recorded_demand": shielded(optimum, dataset, days, default, recorded),
            "shielded_held_45min_recorded_demand": shielded(optimum, dataset, days, hold, recorded),
        },
    }


#: The last commit before issue 21's speed-up of the optimum: the baseline of ``speed``.
BASELINE_REV = "369fba5"
#: The goal: a 24 h schedule in at most this p50 (ms).
GOAL_P50_MS = 150.0
ROOT = Path(__file__).resolve().parents[1]


def baseline_module(rev: str) -> ModuleType | None:
    """``policies/optimum.py`` as of ``rev``, imported under another name (None if git
    cannot show it, e.g. in a shallow clone)."""
    shown = subprocess.run(
        ["git", "show", f"{rev}:policies/optimum.py"], cwd=ROOT, capture_output=True, text=True
    )
    if shown.returncode:
        return None
    folder = Path(tempfile.mkdtemp(prefix="bench-optimum-"))
    path = folder / "optimum_baseline.py"
    path.write_text(shown.stdout)
    spec = importlib.util.spec_from_file_location("optimum_baseline", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def percentiles(seconds: list[float]) -> dict[str, float]:
    values = np.array(seconds) * 1000.0
    return {
        "p50_ms": round(float(np.percentile(values, 50)), 1),
        "p90_ms": round(float(np.percentile(values, 90)), 1),
    }


def timed(call: Callable[[], Any]) -> tuple[float, float, Any]:
    """Wall and CPU seconds of one call, and its result."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = call()
    return time.perf_counter() - wall, time.process_time() - cpu, result


def speed_runs(
    dataset: Dataset, days: int, model: PumpModel, rev: str, repeats: int
) -> dict[str, object]:
    """24 h schedules from 00:00 and from 13:07, the new path cold and warm beside the
    baseline and the numpy gauge, in turn."""
    frame = dataset.frame
    stamps = pd.DatetimeIndex(frame["timestamp"])
    demand = frame["demand_m3h"].to_numpy(dtype=float)
    levels = frame["tank_level_m"].to_numpy(dtype=float)
    per_day = 1440
    cases: dict[str, list[tuple[PlantState, np.ndarray]]] = {"00:00": [], "13:07": []}
    for day in range(days):
        for label, minute, running, used in (
            ("00:00", 0, "NOP", ()),
            ("13:07", 787, "NP2", ("NP3",)),
        ):
            i = day * per_day + minute
            if i + per_day <= len(demand):
                state = PlantState(stamps[i], float(levels[i]), running, used)
                cases[label].append((state, demand[i : i + per_day]))
    baseline = baseline_module(rev)
    gauge_data = np.random.default_rng(0).random(1_000_000)
    result: dict[str, object] = {
        "baseline_rev": rev if baseline is not None else None,
        "goal_p50_ms": GOAL_P50_MS,
        "repeats": repeats,
    }
    with HydraulicEngine() as engine:
        for label, chosen in cases.items():
            times: dict[str, list[tuple[float, float]]] = {
                "cold": [], "warm": [], "baseline": [], "gauge": []
            }  # fmt: skip
            worst = 0.0
            same = True
            for _ in range(repeats):
                for state, horizon in chosen:
                    new = partial(
                        optimum_module.optimum_schedule, state, horizon, model=model, engine=engine
                    )
                    optimum_module.clear_transition_cache()
                    wall, cpu, cold = timed(new)
                    times["cold"].append((wall, cpu))
                    wall, cpu, _ = timed(new)
                    times["warm"].append((wall, cpu))
                    if baseline is not None:
                        wall, cpu, old = timed(
                            partial(
                                baseline.optimum_schedule,
                                state,
                                horizon,
                                model=model,
                                engine=engine,
                            )
                        )
                        times["baseline"].append((wall, cpu))
                        same &= bool(np.array_equal(old.plan.actions, cold.plan.actions))
                        worst = max(worst, abs(old.energy_kwh - cold.energy_kwh) / old.energy_kwh)
                    wall, cpu, _ = timed(lambda: np.sort(gauge_data))
                    times["gauge"].append((wall, cpu))
            figures: dict[str, object] = {"schedules": len(chosen) * repeats}
            for name, pairs in times.items():
                if pairs:
                    figures[name] = {
                        "wall": percentiles([w for w, _ in pairs]),
                        "cpu": percentiles([c for _, c in pairs]),
                    }
            if baseline is not None:
                base = np.median([w for w, _ in times["baseline"]])
                figures["speed_up_p50"] = {
                    "cold": round(float(base / np.median([w for w, _ in times["cold"]])), 2),
                    "warm": round(float(base / np.median([w for w, _ in times["warm"]])), 2),
                }
                figures["same_actions_as_baseline"] = same
                figures["max_energy_rel_diff"] = worst
            cold_p50 = 1000.0 * float(np.median([w for w, _ in times["cold"]]))
            figures["goal_met_cold"] = cold_p50 <= GOAL_P50_MS
            result[label] = figures
    result["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    return result


def level_grid(
    dataset: Dataset, days: list[int], model: PumpModel, step: float, default: list[DayOptimum]
) -> dict[str, object]:
    """The days on a coarser level grid against the default's energy."""
    optimum_module.clear_transition_cache()
    coarse = optimum_days(
        dataset, "train", days, model=model, config=OptimumConfig(level_step_m=step)
    )
    energy = sum(r.energy_kwh for r in coarse)
    base = sum(r.energy_kwh for r in default)
    per_day = [
        100 * (c.energy_kwh - d.energy_kwh) / d.energy_kwh
        for c, d in zip(coarse, default, strict=True)
    ]
    return {
        "level_step_m": step,
        "energy_kwh": round(energy, 1),
        "vs_default_pct": round(100 * (energy - base) / base, 3),
        "per_day_vs_default_pct": stats(per_day, 3),
        "solve_seconds_per_day": stats([r.schedule.solve_seconds for r in coarse]),
        "all_days_feasible": all(r.feasible for r in coarse),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=7, help="days solved (default 7)")
    parser.add_argument("--start", default="2019-07-20", help="first day (default 2019-07-20)")
    parser.add_argument("--seed", type=int, default=0, help="generator seed (default 0)")
    parser.add_argument("--fine-minutes", type=int, default=5, help="sensitivity blocks (min)")
    parser.add_argument(
        "--coarse-step", type=float, default=0.04, help="the coarser level grid (m, 0.04)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="speed: runs of each day (3)")
    parser.add_argument(
        "--baseline-rev", default=BASELINE_REV, help=f"speed: the baseline ({BASELINE_REV})"
    )
    parser.add_argument("--speed-only", action="store_true", help="the speed section alone")
    args = parser.parse_args()

    t0 = time.perf_counter()
    frame = generate_operation(GenerateConfig(start=args.start, days=args.days + 1, seed=args.seed))
    generate_seconds = time.perf_counter() - t0
    dataset = Dataset(frame=frame)
    days = list(range(args.days))

    t0 = time.perf_counter()
    model = build_pump_model()
    model_seconds = time.perf_counter() - t0

    machine = {"python": platform.python_version(), "cpus": os.cpu_count()}
    if args.speed_only:
        load = round(os.getloadavg()[0], 2)
        speed = speed_runs(dataset, args.days, model, args.baseline_rev, args.repeats)
        output = {"benchmark": "optimum", "machine": machine, "load_average_1min": load}
        print(json.dumps({**output, "speed": speed}, indent=2))
        return

    results = optimum_days(dataset, "train", days, model=model)
    fine = optimum_days(
        dataset,
        "train",
        days,
        model=model,
        config=OptimumConfig(decision_minutes=args.fine_minutes),
    )
    replayed, replay_seconds = replay_recorded(dataset, days)

    per_day = []
    for r, f, rep in zip(results, fine, replayed, strict=True):
        per_day.append(
            {
                "date": r.date,
                "demand_m3": round(float(r.schedule.trace.demand_m3h.sum() / 60.0)),
                "recorded_kwh": round(r.recorded_energy_kwh, 1),
                "replayed_kwh": round(rep, 1),
                "optimum_kwh": round(r.energy_kwh, 1),
                "optimum_corrected_kwh": round(r.corrected_energy_kwh, 1),
                "saving_pct": round(r.saving_pct, 2),
                "recorded_gap_to_optimum_pct": round(r.recorded_gap_pct, 2),
                "end_level_m": {
                    "recorded": round(r.recorded_end_level_m, 3),
                    "optimum": round(r.end_level_m, 3),
                },
                "feasible": r.feasible,
                "solve_seconds": round(r.schedule.solve_seconds, 3),
                "resimulate_seconds": round(r.schedule.resimulate_seconds, 4),
                f"optimum_{args.fine_minutes}min_kwh": round(f.energy_kwh, 1),
                "pumps": [
                    f"{b.start:%H:%M}-{b.end:%H:%M} {b.pump}"
                    for b in r.schedule.blocks()
                    if b.pump != "NOP"
                ],
            }
        )
    recorded = sum(r.recorded_energy_kwh for r in results)
    optimum = sum(r.energy_kwh for r in results)
    fine_total = sum(f.energy_kwh for f in fine)
    output = {
        "benchmark": "optimum",
        "machine": machine,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "days": args.days,
        "start": args.start,
        "generate_seconds": round(generate_seconds, 2),
        "pump_model": {"levels": len(model.level_m), "build_seconds": round(model_seconds, 4)},
        "optimum": {
            "decision_minutes": OptimumConfig().decision_minutes,
            "level_step_m": OptimumConfig().level_step_m,
            "solve_seconds_per_day": stats([r.schedule.solve_seconds for r in results]),
            "resimulate_seconds_per_day": stats(
                [r.schedule.resimulate_seconds for r in results], 4
            ),
            "all_days_feasible": all(r.feasible for r in results),
            "energy_kwh": round(optimum, 1),
            "saving_vs_recorded_pct": round(100 * (recorded - optimum) / recorded, 2),
            "recorded_gap_to_optimum_pct": round(100 * (recorded - optimum) / optimum, 2),
            "saving_pct_per_day": stats([r.saving_pct for r in results], 2),
        },
        "baseline": {
            "name": "operator emulation",
            "recorded_energy_kwh": round(recorded, 1),
            "replayed_energy_kwh": round(sum(replayed), 1),
            "replayed_vs_recorded_pct": round(100 * (sum(replayed) - recorded) / recorded, 3),
            "replay_seconds_per_day": round(replay_seconds / args.days, 4),
        },
        "sensitivity": {
            "decision_minutes": args.fine_minutes,
            "energy_kwh": round(fine_total, 1),
            "vs_default_pct": round(100 * (fine_total - optimum) / optimum, 3),
            "solve_seconds_per_day": stats([f.schedule.solve_seconds for f in fine]),
            "all_days_feasible": all(f.feasible for f in fine),
        },
        "level_grid": level_grid(dataset, days, model, args.coarse_step, results),
        "shield": shield_runs(dataset, days, [r.schedule.plan.actions for r in results]),
        "speed": speed_runs(dataset, args.days, model, args.baseline_rev, args.repeats),
        "per_day": per_day,
    }
    print(json.dumps(output, indent=2))


if __name__ == "__main__":
    main()
