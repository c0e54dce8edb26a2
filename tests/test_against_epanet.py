"""The step-wise engine against an ordinary extended-period EPANET run of the same case.

The schedule becomes time controls, the demand a 60 s pattern, and
``wntr.sim.EpanetSimulator`` solves the whole period at once. Tank levels must agree
within 0.01 m at every step and energy within 0.5 %.
"""

import numpy as np
import pandas as pd
import pytest
import wntr
from wntr.network.controls import Control, ControlAction, SimTimeCondition

from simulator.hydraulics import HydraulicEngine
from simulator.network import build_network

RHO_G = 1000.0 * 9.80665  # N/m³ (EPANET's constants differ by < 0.1 %)
EFFICIENCY = {"NP1": 0.74, "NP2": 0.83, "NP3": 0.79, "NP4": 0.71}
ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")

# (start minute, pump): switches at whole hours and at odd minutes, over two days
SCHEDULE = [
    (0, "NP2"), (377, "NOP"), (545, "NP4"), (781, "NP2"), (1093, "NOP"), (1231, "NP3"),
    (1440, "NP2"), (1790, "NOP"), (1983, "NP1"), (2117, "NP2"), (2503, "NOP"), (2701, "NP3"),
]  # fmt: skip
STEPS = 2 * 1440
INITIAL_LEVEL = 5.0


def step_actions():
    actions = np.zeros(STEPS, dtype=np.int64)
    for (start, pump), (stop, _) in zip(SCHEDULE, [*SCHEDULE[1:], (STEPS, None)], strict=True):
        actions[start:stop] = ACTIONS.index(pump)
    return actions


def demand_series():
    minutes = np.arange(STEPS)
    rng = np.random.default_rng(3)
    return 833 + 320 * np.sin((minutes / 1440 - 0.3) * 2 * np.pi) + rng.normal(0, 25, STEPS)


def extended_period_run(tmp_path, demand):
    wn = build_network()
    wn.options.time.duration = STEPS * 60
    wn.options.time.hydraulic_timestep = 60
    wn.options.time.pattern_timestep = 60
    wn.options.time.report_timestep = 60
    base = 1000.0  # m³/h
    wn.add_pattern("minute", list(demand / base))
    junction = wn.get_node("C")
    junction.demand_timeseries_list[0].base_value = base / 3600.0
    junction.demand_timeseries_list[0].pattern_name = "minute"
    wn.get_node("T").init_level = INITIAL_LEVEL
    first = SCHEDULE[0][1]
    for pump in wn.pump_name_list:
        wn.get_link(pump).initial_status = "Open" if pump == first else "Closed"
    for k, ((minute, pump), (_, previous)) in enumerate(zip(SCHEDULE[1:], SCHEDULE, strict=False)):
        seconds = minute * 60  # a number is read as seconds (a string as [dd-]hh:mm[:ss])
        for name, status in ((previous, 0), (pump, 1)):
            if name == "NOP":
                continue
            condition = SimTimeCondition(wn, None, seconds)
            action = ControlAction(wn.get_link(name), "status", status)
            wn.add_control(f"c{k}_{name}", Control(condition, action))
    results = wntr.sim.EpanetSimulator(wn).run_sim(file_prefix=str(tmp_path / "eps"))
    return wn, results


def test_stepwise_engine_matches_extended_period_epanet(tmp_path):
    demand = demand_series()
    actions = step_actions()
    with HydraulicEngine() as engine:
        engine.reset(INITIAL_LEVEL)
        trace = engine.run(actions, demand)

    _, results = extended_period_run(tmp_path, demand)
    head = results.node["head"]
    eps_level = (head["T"] - 47.0).to_numpy()
    assert len(eps_level) == STEPS + 1
    stepwise_level = np.concatenate((trace.tank_level_m, trace.tank_level_end_m[-1:]))
    assert np.abs(stepwise_level - eps_level).max() < 0.01
    assert eps_level.min() > 3.0 and eps_level.max() < 10.0  # a normal two days

    # energy of the EPS run: ρ·g·Q·H/η of each pump at each reported step, held 60 s
    flow = results.link["flowrate"]
    gain = (head["D"] - head["S"]).to_numpy()[:-1]
    eps_kwh = 0.0
    for pump, eta in EFFICIENCY.items():
        q = flow[pump].to_numpy()[:-1]
        running = q > 1e-6
        eps_kwh += float((RHO_G * q * gain / eta / 1000.0)[running].sum() / 60.0)
    assert trace.energy_kwh.sum() == pytest.approx(eps_kwh, rel=0.005)
    # and the pumps ran when the schedule said so
    eps_running = pd.DataFrame({p: flow[p].to_numpy()[:-1] > 1e-3 for p in EFFICIENCY})
    for i, pump in enumerate(ACTIONS[1:], start=1):
        agree = (eps_running[pump].to_numpy() == (actions == i)).mean()
        assert agree > 0.998, pump
