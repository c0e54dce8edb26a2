import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from simulator.errors import InputError
from simulator.hydraulics import EngineConfig, HydraulicEngine

AREA = math.pi * 45.135**2 / 4


def test_a_step_reports_units_and_advances_the_clock(engine):
    engine.reset(5.0)
    r = engine.step("NP2", 800.0)
    assert engine.time_s == 60
    assert r.tank_level_m == pytest.approx(5.0)
    assert r.flow_m3h == pytest.approx(1277, rel=0.005)  # NP2 at 5 m (reference)
    assert r.power_kw == pytest.approx(229, rel=0.01)
    assert r.energy_kwh == pytest.approx(r.power_kw / 60)
    # head at C = tank head minus friction in the city main: a little below 52 m
    assert 51.0 < r.head_m < 52.0
    # worked out by hand: Δh = (Q − demand)·Δt / A
    assert r.tank_level_end_m - r.tank_level_m == pytest.approx(
        (r.flow_m3h - 800.0) / 60 / AREA,
        rel=1e-5,  # EPANET works in feet internally
    )
    assert engine.tank_level_m == r.tank_level_end_m
    assert not (r.overflow or r.empty or r.warning)


def test_nop_draws_nothing(engine):
    engine.reset(6.0)
    r = engine.step("NOP", 900.0)
    assert (r.flow_m3h, r.power_kw, r.energy_kwh) == (0.0, 0.0, 0.0)
    assert r.tank_level_end_m == pytest.approx(6.0 - 900.0 / 60 / AREA)


def test_mass_balance_over_a_day_with_switches(engine):
    rng = np.random.default_rng(7)
    actions = np.repeat(rng.choice([0, 1, 2, 3, 4], size=12, p=[0.3, 0.1, 0.4, 0.1, 0.1]), 120)
    demand = 833 + 300 * np.sin(np.arange(1440) / 1440 * 2 * np.pi) + rng.normal(0, 20, 1440)
    engine.reset(5.0)
    trace = engine.run(actions, demand)
    assert not trace.overflow.any() and not trace.empty.any()
    stored = (trace.tank_level_end_m[-1] - trace.tank_level_m[0]) * AREA
    net_inflow = ((trace.flow_m3h - trace.demand_m3h) / 60).sum()
    assert stored == pytest.approx(net_inflow, rel=1e-3)
    # consecutive steps join: each start level is the previous end level
    assert trace.tank_level_m[1:] == pytest.approx(trace.tank_level_end_m[:-1], abs=0)


def test_reset_engine_repeats_a_fresh_one_and_engines_are_independent():
    actions = np.repeat([2, 0, 3, 1, 0, 4], 60)
    demand = np.full(len(actions), 850.0)
    with HydraulicEngine() as alone:
        expected = alone.run(actions, demand).tank_level_end_m
        alone.reset(5.0)
        alone.run(actions[::-1], demand)  # some other history
        alone.reset(5.0)
        # same up to the solver's convergence (the previous solution seeds it)
        assert alone.run(actions, demand).tank_level_end_m == pytest.approx(expected, abs=1e-9)
    with HydraulicEngine() as a, HydraulicEngine() as b:
        a.reset(5.0)
        b.reset(8.0)
        levels_a = []
        for k in range(len(actions)):  # interleaved, different actions and levels
            levels_a.append(a.step(int(actions[k]), 850.0).tank_level_end_m)
            b.step(int(actions[-1 - k]), 400.0)
        assert levels_a == pytest.approx(expected, abs=1e-9)
        assert b.tank_level_m != pytest.approx(a.tank_level_m)


def test_full_tank_is_an_overflow_and_the_pump_is_choked(engine):
    engine.reset(9.95)
    trace = engine.run(np.full(20, 1), np.full(20, 500.0))
    assert engine.time_s == 20 * 60  # steps keep their length although EPANET cuts them
    assert trace.overflow.sum() >= 15
    assert trace.tank_level_end_m.max() <= 10.0 + 1e-9
    # the first step is normal, later ones deliver far less than NP1's ~1,460 m³/h
    assert trace.flow_m3h[0] > 1400
    assert trace.flow_m3h[5:].mean() < 1000
    # while full, EPANET ends its steps on whole seconds and clips the tank at its
    # maximum, so the books balance only to a fraction of a second of pumping
    stored = (trace.tank_level_end_m - trace.tank_level_m) * AREA
    inflow = (trace.flow_m3h - 500.0) / 60
    assert stored[:4] == pytest.approx(inflow[:4], rel=1e-5)  # before it is full: exact
    assert np.abs(inflow - stored).max() < 0.5  # m³; NP1 delivers ~24 m³ a minute


def test_empty_tank_is_flagged_and_the_cut_off_head_is_nan(engine):
    engine.reset(0.05)
    trace = engine.run(np.zeros(5, dtype=int), np.full(5, 3000.0))
    assert trace.empty[-1] and trace.tank_level_end_m[-1] == pytest.approx(0.0, abs=1e-6)
    assert math.isnan(trace.head_m[-1])
    assert trace.warning[-1] > 0  # EPANET warned (negative pressures / disconnected)


@pytest.mark.parametrize("level", [float("nan"), -0.1, 10.01, float("inf")])
def test_impossible_initial_levels_are_refused(engine, level):
    with pytest.raises(
        InputError, match=r"initial tank level .* is impossible: it must lie in \[0, 10\] m"
    ):
        engine.reset(level)


def test_bad_actions_and_demands_are_refused(engine):
    engine.reset(5.0)
    with pytest.raises(
        InputError, match="unknown pump 'NP7': expected one of NOP, NP1, NP2, NP3, NP4"
    ):
        engine.step("NP7", 800.0)
    with pytest.raises(InputError, match="out of range"):
        engine.step(5, 800.0)
    for bad in (float("nan"), -1.0):
        with pytest.raises(InputError, match="must be a finite number >= 0"):
            engine.step("NP2", bad)
    with pytest.raises(InputError, match="demand at step 2"):
        engine.run([0, 0, 0], [1.0, 2.0, float("nan")])
    with pytest.raises(InputError, match="one of each per step"):
        engine.run([0, 0], [1.0])
    assert engine.time_s == 0  # nothing was simulated


def test_operating_point_leaves_the_engine_as_it_was(engine):
    engine.reset(4.2)
    engine.operating_point(7.0, "NP1")
    assert engine.tank_level_m == pytest.approx(4.2)
    assert engine.time_s == 0


def test_a_longer_control_step():
    with HydraulicEngine(config=EngineConfig(step_seconds=300)) as e:
        e.reset(5.0)
        r = e.step("NP3", 700.0)
        assert e.time_s == 300
        assert r.tank_level_end_m - r.tank_level_m == pytest.approx(
            (r.flow_m3h - 700.0) * 300 / 3600 / AREA,
            rel=1e-5,  # EPANET works in feet internally
        )


@settings(max_examples=25, deadline=None)
@given(
    level=st.floats(0.5, 9.5),
    blocks=st.lists(st.tuples(st.integers(0, 4), st.integers(1, 90)), min_size=1, max_size=8),
    demand=st.floats(0.0, 1600.0),
)
# found by Hypothesis: the tank runs dry and NP4 then fights a demand above its flow, and
# EPANET reports the empty tank's head 5·10⁻⁵ m below its floor
@example(level=0.5, blocks=[(0, 29), (4, 23)], demand=1501.0)
def test_levels_stay_physical_and_water_is_conserved(engine, level, blocks, demand):
    actions = np.concatenate([np.full(n, a) for a, n in blocks])
    engine.reset(level)
    trace = engine.run(actions, np.full(len(actions), demand))
    # within EPANET's own numerical slack at an empty or full tank (0.1 mm, 0.16 m³)
    slack = 1e-4
    level_end = trace.tank_level_end_m
    assert (level_end >= -slack).all() and (level_end <= 10 + slack).all()
    assert (trace.energy_kwh >= 0).all()
    assert (trace.power_kw[actions == 0] == 0).all()
    normal = ~(trace.overflow | trace.empty)
    dh = (trace.tank_level_end_m - trace.tank_level_m)[normal]
    # to a litre a step: EPANET lets ~0.6 l/h seep through closed links
    assert dh * AREA == pytest.approx(((trace.flow_m3h - trace.demand_m3h) / 60)[normal], abs=1e-3)


def test_extra_demand_categories_and_patterns_of_the_file_are_replaced():
    """A junction with two demand categories, one on a pattern, and a demand multiplier in
    the file: the engine draws exactly the demand it is given, nothing more."""
    from simulator.network import build_network

    wn = build_network()
    wn.add_pattern("peaky", [3.0, 0.5, 2.0])
    city = wn.get_node("C")
    base = city.demand_timeseries_list[0].base_value
    city.demand_timeseries_list[0].base_value = 0.6 * base
    city.add_demand(0.4 * base, "peaky")
    wn.options.hydraulic.demand_multiplier = 1.7
    with HydraulicEngine(wn) as engine:
        engine.reset(5.0)
        demand = np.full(240, 900.0)
        trace = engine.run(np.zeros(240, dtype=np.int64), demand)
    drawn = (trace.tank_level_m[0] - trace.tank_level_end_m[-1]) * AREA
    assert drawn == pytest.approx(900.0 * 240 / 60, rel=1e-4)


def test_step_and_run_give_the_same_trace_when_mixed(engine):
    actions = np.repeat([2, 0, 3, 1], 200)
    demand = 700.0 + 200.0 * np.cos(np.arange(800) / 90.0)
    engine.reset(5.0)
    whole = engine.run(actions, demand).tank_level_end_m
    engine.reset(5.0)
    parts = [engine.run(actions[:333], demand[:333]).tank_level_end_m]
    parts.append(
        np.array(
            [
                engine.step(int(a), q).tank_level_end_m
                for a, q in zip(actions[333:350], demand[333:350], strict=True)
            ]
        )
    )
    parts.append(engine.run(actions[350:], demand[350:]).tank_level_end_m)
    assert np.concatenate(parts) == pytest.approx(whole, abs=1e-9)
