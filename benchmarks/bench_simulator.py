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
* the ratios engine / raw, and ``year``: the wall time of a 365-day simulation.

Run: ``.venv/bin/python benchmarks/bench_simulator.py [--days 60] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import wntr
from wntr.epanet.toolkit import ENepanet

from simulator.demand import default_demand_m3h
from simulator.hydraulics import EngineConfig, HydraulicEngine
from simulator.network import INP_FLOW_UNITS, build_network

BLOCK_STEPS = 180  # a switch every three hours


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=int, default=60, help="simulated days (default 60)")
    parser.add_argument("--year-days", type=int, default=365, help="days of the long run")
    parser.add_argument("--repeats", type=int, default=3, help="best of N (default 3)")
    args = parser.parse_args()

    config = EngineConfig()
    network = build_network()
    engine = HydraulicEngine(network, config)
    steps_per_day = 86_400 // config.step_seconds
    n = args.days * steps_per_day
    timestamps = pd.date_range("2026-01-01", periods=n, freq=f"{config.step_seconds}s")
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
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
