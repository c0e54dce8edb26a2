"""The tabulated pump model: it is what the engine computes, step by step and over a day."""

import numpy as np
import pandas as pd
import pytest

from policies.pump_model import (
    PlantState,
    PumpModel,
    build_pump_model,
    clear_pump_model_cache,
    pump_model,
)
from simulator.demand import default_demand_m3h
from simulator.errors import InputError


@pytest.fixture(scope="module")
def model():
    return pump_model()


def test_the_table_is_a_grid_over_the_tank_with_nop_first(model):
    assert model.actions == ("NOP", "NP1", "NP2", "NP3", "NP4")
    assert model.level_m[0] == 0.0 and model.level_m[-1] == pytest.approx(10.0)
    assert len(model.level_m) == 101 and model.level_step_m == pytest.approx(0.1)
    assert model.tank_area_m2 == pytest.approx(1600.0, rel=1e-4)
    assert (model.flow_m3h[0] == 0).all() and (model.power_kw[0] == 0).all()
    # the reference's check table at 3 / 5 / 7 m (flow m³/h), power ≈ constant (kW)
    flow = model.flow_at(np.array([3.0, 5.0, 7.0]), np.array([[1], [2], [3], [4]]))
    expected = [[1621, 1576, 1531], [1313, 1277, 1240], [1096, 1062, 1026], [856, 826, 794]]
    np.testing.assert_allclose(flow, expected, atol=1.0)
    np.testing.assert_allclose(model.power_at(5.0, np.arange(1, 5)), [324, 229, 197, 168], atol=1.0)
    # the flow falls with the level (head), every pump, everywhere
    assert (np.diff(model.flow_m3h[1:], axis=1) < 0).all()


def test_table_matches_a_direct_engine_step(model, engine):
    rng = np.random.default_rng(4)
    for level in [*rng.uniform(0.05, 9.8, 12), 3.0, 5.0, 9.5]:
        for action in range(1, 5):
            demand = float(rng.uniform(0.0, 2500.0))  # a pump's flow does not depend on it
            engine.reset(level)
            result = engine.step(action, demand)
            flow, power = model.lookup(level, action)
            assert flow == pytest.approx(result.flow_m3h, abs=0.05)  # m³/h (of ~1,000)
            assert power == pytest.approx(result.power_kw, abs=0.01)  # kW
    engine.reset(4.0)
    assert engine.step("NOP", 900.0).flow_m3h == model.flow_at(4.0, 0) == 0.0


def test_integrating_the_table_follows_the_engine_over_a_day(model, engine):
    times = pd.date_range("2019-04-01", periods=1440, freq="min")
    demand = default_demand_m3h(times, 60)
    actions = np.repeat(np.random.default_rng(1).integers(0, 5, 24), 60)
    engine.reset(5.0)
    trace = engine.run(actions, demand)
    levels, power = model.integrate(5.0, actions, demand, per_step=True)
    assert levels.shape == (1441,) and power.shape == (1440,)
    assert np.abs(levels[1:] - trace.tank_level_end_m).max() < 1e-3  # m
    assert power.sum() / 60 == pytest.approx(trace.energy_kwh.sum(), rel=1e-4)  # kWh


def test_integrate_broadcasts_levels_actions_and_demand(model):
    levels, power = model.integrate(
        np.array([4.0, 6.0])[:, None], np.arange(5)[None, :], 1000.0 * np.ones(30)
    )
    assert levels.shape == (2, 5, 31) and power.shape == (2, 5, 30)
    # NOP: the tank loses exactly demand · t / A
    assert levels[0, 0, -1] == pytest.approx(4.0 - 1000.0 * 0.5 / model.tank_area_m2)
    assert (power[:, 0] == 0).all()


@pytest.mark.parametrize(
    ("levels", "actions", "steps", "per_step"),
    [
        ([[[4.2]]], [[[2]]], 45, False),  # one look-ahead trajectory
        ([[[0.1]], [[9.95]]], [[[0, 1, 2, 3, 4]]], 40, False),  # 2 × 5: both ends of the tank
        ([3.0, 9.9], None, 30, True),  # an action per step
    ],
)
def test_few_trajectories_step_in_floats_to_the_same_bits(
    model, monkeypatch, levels, actions, steps, per_step
):
    import policies.pump_model as pump_module

    rng = np.random.default_rng(5)
    level = np.asarray(levels, dtype=float)
    acts = rng.integers(0, 5, (2, steps)) if actions is None else np.asarray(actions)
    demand = rng.uniform(0.0, 3000.0, (*level.shape[:-1], 1, steps) if not per_step else (2, steps))
    fast = model.integrate(level, acts, demand, per_step=per_step)
    monkeypatch.setattr(pump_module, "_SCALAR_TRAJECTORIES", 0)  # numpy's vector steps
    slow = model.integrate(level, acts, demand, per_step=per_step)
    for a, b in zip(fast, slow, strict=True):
        assert a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    assert fast[0].min() >= model.min_level_m and fast[0].max() <= model.max_level_m


def test_specific_energy_and_the_cheapest_refill(model):
    e = model.specific_energy_kwh_m3(np.array([3.0, 5.0, 7.0]))
    np.testing.assert_allclose(e[1], [0.173, 0.179, 0.185], atol=1e-3)  # NP2 (docs/engine.md)
    np.testing.assert_allclose(model.cheapest_specific_energy_kwh_m3(5.0), e[1, 1])


def test_it_is_built_once_and_cached_in_memory_and_on_disk(tmp_path):
    clear_pump_model_cache()
    first = pump_model(cache_dir=tmp_path)
    files = list(tmp_path.glob("pump_model-*.npz"))
    assert len(files) == 1 and first.signature in files[0].name
    assert pump_model() is first
    clear_pump_model_cache()
    loaded = pump_model(cache_dir=tmp_path)  # from the file this time
    assert loaded is not first and loaded.signature == first.signature
    np.testing.assert_array_equal(loaded.flow_m3h, first.flow_m3h)
    np.testing.assert_array_equal(loaded.power_kw, first.power_kw)
    coarse = pump_model(level_step_m=0.5)
    assert coarse.signature != first.signature and len(coarse.level_m) == 21


def test_bad_inputs_name_the_field(model, tmp_path):
    with pytest.raises(InputError, match="level_step_m"):
        build_pump_model(level_step_m=0.0)
    with pytest.raises(InputError, match="tank_level_m"):
        PlantState("2019-04-01", 10.5).checked(model)
    with pytest.raises(InputError, match="tank_level_m"):
        PlantState("2019-04-01", float("nan")).checked(model)
    with pytest.raises(InputError, match="previous_action: unknown pump 'NP9'"):
        PlantState("2019-04-01", 5.0, previous_action="NP9").checked(model)
    with pytest.raises(InputError, match="pumps_used_today"):
        PlantState("2019-04-01", 5.0, pumps_used_today=("NP2", "XX")).checked(model)
    with pytest.raises(InputError, match="time"):
        PlantState("yesterday-ish", 5.0).checked(model)
    with pytest.raises(InputError, match="uniform"):
        PumpModel(
            ("NOP", "P"),
            np.array([0.0, 1.0, 3.0]),
            np.zeros((2, 3)),
            np.zeros((2, 3)),
            1.0,
            0.0,
            3.0,
        )
    bad = tmp_path / "x.npz"
    bad.write_bytes(b"not a model")
    with pytest.raises(InputError, match="pump model"):
        PumpModel.load(bad)


def test_a_state_knows_the_running_pump_has_run_today(model):
    state = PlantState("2019-04-01T14:30", 6.0, "NP2", ("NP4",), True).checked(model)
    assert state.previous == 2 and state.used_mask == 0b1010 and state.quality_met
