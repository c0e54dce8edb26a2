"""Speed of the step-wise engine against a raw EPANET toolkit loop, measured in one run.

Prints one JSON object:

* ``engine``: :meth:`HydraulicEngine.run` over ``--days`` (default 60) simulated days of
  one-minute steps with the default demand curve and a pump switch every three hours
  (the pump of each block picked from the level at its start, so the tank stays in its
  normal range as under real operation);
* ``engine_step_api``: the same steps through :meth:`HydraulicEngine.step`, one call each;
* ``raw_toolkit_loop``: ``ENrunH``/``ENnextH`` only, through WNTR's ``ENepanet``, on the same
  working file with the same steps and the same pump switches (demand left at its base);
* ``raw_ctypes_loop``: the same, calling the EPANET library directly (a stricter baseline);
* the ratios engine / raw, and ``year``: the wall time of a 365-day simulation;
* ``simulate_process``: ``pumpsched simulate`` over ``--simulate-days`` (default 120) days
  of the same kind of plan, timed as a whole process (start-up, WNTR's import, the replay
  and the CSV), against the raw toolkit loop of the same steps and switches, in this
  process and as a process of its own (interpreter, WNTR's import, the loop); the ratio
  raw loop / ``simulate`` process is the issue's figure (goal ≥ 0.3);
* ``cli_startup``: ``pumpsched --help`` and ``python -c "import app.cli"`` against
  ``python -c pass`` as whole processes (goal: ``--help`` ≤ 0.5 s).

Run: ``.venv/bin/python benchmarks/bench_simulator.py [--days 60] [--repeats 3]``.
Whole processes are timed with a monotonic clock around ``subprocess.run``; the figures are
the median and the minimum of ``--process-repeats`` runs, interleaved.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from wntr.epanet.toolkit import ENepanet

if TYPE_CHECKING:
    from simulator.hydraulics import HydraulicEngine

BLOCK_STEPS = 180  # a switch every three hours
#: ``pumpsched`` beside this interpreter (the venv's script).
PUMPSCHED = shutil.which("pumpsched", path=str(Path(sys.executable).parent)) or "pumpsched"
#: The plant's start of the benchmark's days.
START = "2026-01-01T00:00"


def block_rule(level_m: float, block: int) -> str:
    """Pump for the next block from the level at its start (keeps the tank in range)."""
    if level_m < 4.0:
        return "NP1"
    if level_m < 6.0:
        return ("NP2", "NP3")[block % 2]
    if level_m < 8.0:
        return ("NP4", "NOP")[block % 2]
    return "NOP"


def plan(engine: HydraulicEngine, demand: np.ndarray) -> np.ndarray:
    """Actions of the benchmark run, decided block by block on the engine itself."""
    engine.reset(5.0)
    actions = np.zeros(len(demand), dtype=np.int64)
    for block, start in enumerate(range(0, len(demand), BLOCK_STEPS)):
        stop = min(len(demand), start + BLOCK_STEPS)
        actions[start:stop] = engine.action_index(block_rule(engine.tank_level_m, block))
        engine.run(actions[start:stop], demand[start:stop])
    return actions


def time_engine_run(engine: HydraulicEngine, actions: np.ndarray, demand: np.ndarray) -> float:
    engine.reset(5.0)
    t0 = time.perf_counter()
    engine.run(actions, demand)
    return time.perf_counter() - t0


def time_engine_step(engine: HydraulicEngine, actions: np.ndarray, demand: np.ndarray) -> float:
    engine.reset(5.0)
    step = engine.step
    pairs = list(zip(actions.tolist(), demand.tolist(), strict=True))
    t0 = time.perf_counter()
    for action, q in pairs:
        step(action, q)
    return time.perf_counter() - t0


def open_raw(inp: Path, days: int) -> tuple[ENepanet, list[int]]:
    """The working file opened as the engine opens it: 60 s steps, tank at 5 m."""
    en = ENepanet()
    en.ENopen(str(inp), os.devnull, "")
    en.ENsettimeparam(0, (days + 1) * 86_400)  # EN_DURATION
    en.ENsettimeparam(1, 60)  # EN_HYDSTEP
    en.ENsettimeparam(5, 60)  # EN_REPORTSTEP
    en.ENsetnodevalue(en.ENgetnodeindex("T"), 8, 5.0)  # EN_TANKLEVEL
    en.ENopenH()
    en.ENinitH(10)
    pumps = [en.ENgetlinkindex(name) for name in ("NP1", "NP2", "NP3", "NP4")]
    return en, pumps


def blocks(actions: np.ndarray) -> list[tuple[int, int, int, int]]:
    """``(first step, step count, previous action, action)`` of each run of one action."""
    starts = [0, *(np.flatnonzero(np.diff(actions)) + 1).tolist()]
    stops = [*starts[1:], len(actions)]
    previous = [0, *(int(actions[k - 1]) for k in starts[1:])]
    return [
        (start, stop - start, prev, int(actions[start]))
        for start, stop, prev in zip(starts, stops, previous, strict=True)
    ]


def time_raw_wrapper(inp: Path, days: int, actions: np.ndarray) -> float:
    """ENrunH/ENnextH through WNTR's toolkit wrapper, switching pumps as the engine does."""
    en, pumps = open_raw(inp, days)
    run_h, next_h, set_link = en.ENrunH, en.ENnextH, en.ENsetlinkvalue
    t0 = time.perf_counter()
    for _, count, previous, action in blocks(actions):
        if previous:
            set_link(pumps[previous - 1], 11, 0.0)
        if action:
            set_link(pumps[action - 1], 11, 1.0)
        for _ in range(count):
            run_h()
            next_h()
    elapsed = time.perf_counter() - t0
    en.ENcloseH()
    en.ENclose()
    return elapsed


def time_raw_ctypes(inp: Path, days: int, actions: np.ndarray) -> float:
    """The same loop calling the EPANET library directly with prepared ctypes arguments."""
    en, pumps = open_raw(inp, days)
    lib, ph = en.ENlib, en._project
    run_h, next_h, set_link = lib.EN_runH, lib.EN_nextH, lib.EN_setlinkvalue
    t = ctypes.c_long()
    t_ref = ctypes.byref(t)
    status = ctypes.c_int(11)
    links = [ctypes.c_int(i) for i in pumps]
    t0 = time.perf_counter()
    for _, count, previous, action in blocks(actions):
        if previous:
            set_link(ph, links[previous - 1], status, ctypes.c_double(0.0))
        if action:
            set_link(ph, links[action - 1], status, ctypes.c_double(1.0))
        for _ in range(count):
            run_h(ph, t_ref)
            next_h(ph, t_ref)
    elapsed = time.perf_counter() - t0
    en.ENcloseH()
    en.ENclose()
    return elapsed


def write_schedule(path: Path, actions: np.ndarray, names: Sequence[str]) -> None:
    """``actions`` (one a minute from :data:`START`) as a ``simulate`` schedule: a row per
    switch."""
    start = np.datetime64(START)
    lines = ["timestamp,pump"]
    for first, _, _, action in blocks(actions):
        moment = start + np.timedelta64(first, "m")
        lines.append(f"{np.datetime_as_string(moment, unit='m')},{names[action]}")
    path.write_text("\n".join(lines) + "\n")


def wall(command: Sequence[str]) -> float:
    """Seconds of ``command`` as a whole process (it must succeed)."""
    t0 = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed: {result.stderr[-2000:]}")
    return elapsed


def processes(commands: dict[str, Sequence[str]], repeats: int) -> dict[str, dict[str, float]]:
    """Median and minimum wall seconds of each command, the commands run in turn."""
    times: dict[str, list[float]] = {name: [] for name in commands}
    for command in commands.values():  # a warm-up run each (disk cache, .pyc)
        wall(command)
    for _ in range(repeats):
        for name, command in commands.items():
            times[name].append(wall(command))
    return {
        name: {"median_s": round(statistics.median(v), 3), "min_s": round(min(v), 3)}
        for name, v in times.items()
    }


def simulate_process(
    plan_days: Callable[[int], np.ndarray],
    days: int,
    inp: Path,
    names: Sequence[str],
    repeats: int,
) -> dict[str, object]:
    """``pumpsched simulate`` over ``days`` days as a whole process beside the raw loop."""
    actions = plan_days(days)
    with tempfile.TemporaryDirectory() as tmp:
        schedule, out, saved = (
            Path(tmp) / "schedule.csv",
            Path(tmp) / "out.csv",
            Path(tmp) / "a.npy",
        )
        write_schedule(schedule, actions, names)
        np.save(saved, actions)
        simulate = [PUMPSCHED, "simulate", "--schedule", str(schedule), "--start", START,
                    "--days", str(days), "--initial-level", "5", "--out", str(out)]  # fmt: skip
        raw_process = [sys.executable, __file__, "--raw-loop", str(inp), str(days), str(saved)]
        walls = processes({"simulate": simulate, "raw_loop_process": raw_process}, repeats)
        raw_in_process = min(time_raw_wrapper(inp, days, actions) for _ in range(repeats))
        rows = sum(1 for _ in out.open()) - 1
        csv_mb = out.stat().st_size / 1e6
    simulate_s = walls["simulate"]["median_s"]
    return {
        "days": days,
        "steps": len(actions),
        "csv_rows": rows,
        "csv_mb": round(csv_mb, 1),
        "simulate": walls["simulate"],
        "raw_toolkit_loop_in_process_s": round(raw_in_process, 3),
        "raw_toolkit_loop_process": walls["raw_loop_process"],
        "ratio_raw_loop_vs_simulate_process": round(raw_in_process / simulate_s, 3),
        "ratio_raw_loop_process_vs_simulate_process": round(
            walls["raw_loop_process"]["median_s"] / simulate_s, 3
        ),
        "goal_ratio": 0.3,
    }


def cli_startup(repeats: int) -> dict[str, object]:
    """``pumpsched --help`` and ``import app.cli`` beside ``python -c pass``."""
    walls = processes(
        {
            "pumpsched_help": [PUMPSCHED, "--help"],
            "pumpsched_train_help": [PUMPSCHED, "train", "--help"],
            "import_app_cli": [sys.executable, "-c", "import app.cli"],
            "python_pass": [sys.executable, "-c", "pass"],
        },
        repeats,
    )
    base = walls["python_pass"]["median_s"]
    return {
        **walls,
        "help_minus_python_s": round(walls["pumpsched_help"]["median_s"] - base, 3),
        "goal_help_s": 0.5,
    }


def raw_loop_main(inp: str, days: str, actions: str) -> None:
    """``--raw-loop INP DAYS ACTIONS.npy``: the raw toolkit loop alone, in this process."""
    print(time_raw_wrapper(Path(inp), int(days), np.load(actions)))


def main() -> None:
    if sys.argv[1:2] == ["--raw-loop"]:  # the baseline process: WNTR's toolkit and the loop
        raw_loop_main(*sys.argv[2:5])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=60, help="simulated days (default 60)")
    parser.add_argument("--year-days", type=int, default=365, help="days of the long run")
    parser.add_argument("--repeats", type=int, default=3, help="best of N (default 3)")
    parser.add_argument(
        "--simulate-days", type=int, default=120, help="days of the simulate process (120)"
    )
    parser.add_argument(
        "--process-repeats", type=int, default=5, help="runs of each whole process (5)"
    )
    args = parser.parse_args()

    import pandas as pd
    import wntr

    from simulator.demand import default_demand_m3h
    from simulator.hydraulics import EngineConfig, HydraulicEngine
    from simulator.network import INP_FLOW_UNITS, build_network

    config = EngineConfig()
    network = build_network()
    engine = HydraulicEngine(network, config)
    steps_per_day = 86_400 // config.step_seconds

    def plan_days(days: int) -> np.ndarray:
        times = pd.date_range(START, periods=days * steps_per_day, freq=f"{config.step_seconds}s")
        return plan(engine, default_demand_m3h(times, config.step_seconds))

    n = args.days * steps_per_day
    timestamps = pd.date_range(START, periods=n, freq=f"{config.step_seconds}s")
    demand = default_demand_m3h(timestamps, config.step_seconds)
    actions = plan(engine, demand)

    with tempfile.TemporaryDirectory() as tmp:
        inp = Path(tmp) / "network.inp"
        wntr.network.write_inpfile(network, str(inp), units=INP_FLOW_UNITS)
        timings: dict[str, list[float]] = {"run": [], "step": [], "raw": [], "ctypes": []}
        for _ in range(args.repeats):  # interleaved, so that load hits all alike
            timings["run"].append(time_engine_run(engine, actions, demand))
            timings["step"].append(time_engine_step(engine, actions, demand))
            timings["raw"].append(time_raw_wrapper(inp, args.days, actions))
            timings["ctypes"].append(time_raw_ctypes(inp, args.days, actions))
        process = simulate_process(
            plan_days, args.simulate_days, inp, engine.actions, args.process_repeats
        )

    best = {name: min(values) for name, values in timings.items()}
    rate = {name: n / seconds for name, seconds in best.items()}

    year_steps = args.year_days * steps_per_day
    year_times = pd.date_range("2026-01-01", periods=year_steps, freq=f"{config.step_seconds}s")
    year_demand = default_demand_m3h(year_times, config.step_seconds)
    year_actions = np.resize(actions, year_steps)
    engine.reset(5.0)
    t0 = time.perf_counter()
    trace = engine.run(year_actions, year_demand)
    year_seconds = time.perf_counter() - t0

    result = {
        "benchmark": "simulator",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "days": args.days,
        "steps": n,
        "switches": len(blocks(actions)) - 1,
        "repeats": args.repeats,
        "engine": {"steps_per_s": round(rate["run"]), "seconds": round(best["run"], 3)},
        "engine_step_api": {"steps_per_s": round(rate["step"]), "seconds": round(best["step"], 3)},
        "raw_toolkit_loop": {"steps_per_s": round(rate["raw"]), "seconds": round(best["raw"], 3)},
        "raw_ctypes_loop": {
            "steps_per_s": round(rate["ctypes"]),
            "seconds": round(best["ctypes"], 3),
        },
        "ratio_engine_vs_raw_toolkit": round(rate["run"] / rate["raw"], 3),
        "ratio_step_api_vs_raw_toolkit": round(rate["step"] / rate["raw"], 3),
        "ratio_engine_vs_raw_ctypes": round(rate["run"] / rate["ctypes"], 3),
        "goal_ratio": 0.5,
        "year": {
            "days": args.year_days,
            "steps": year_steps,
            "seconds": round(year_seconds, 2),
            "overflow_steps": int(trace.overflow.sum()),
            "empty_steps": int(trace.empty.sum()),
        },
        "simulate_process": process,
        "cli_startup": cli_startup(args.process_repeats),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
