"""The receding-horizon planner: the band worked out by hand, a perfect forecast close to the
perfect-foresight optimum, a time-of-use plan cheaper than the energy-optimal one, an
under-predicting forecast kept safe by the shield, and the spec, CLI and API wiring."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from app.cli import main
from policies.catalog import evaluate_optimum, evaluate_spec, load_policy
from policies.evaluation import EvalConfig, evaluate
from policies.forecast import DemandForecaster
from policies.mpc import (
    FORECASTER_FILE,
    KnownDemand,
    ModelForecast,
    MPCConfig,
    MPCPolicy,
    band_of,
    dataset_mpc,
    demand_series,
    mpc_options,
)
from policies.optimum import Band, OptimumConfig, plan_schedule
from policies.planning import PlantNow, policy_schedule, recommend
from policies.pump_model import PlantState, pump_model
from policies.shield import SafetyShield
from simulator.errors import InputError
from simulator.tariff import Tariff

TRAIN = EvalConfig(split="train")
#: Two spring Wednesdays of the session's four generated weeks (the day after each is in the set;
#: a weekday, so that the default time-of-use tariff has its day rate).
DAYS = [2, 9]


def test_band_is_the_cumulative_quantile_gap_by_hand():
    model = pump_model()
    steps = 120
    forecast = np.stack([np.full(steps, 900.0), np.full(steps, 1060.0), np.full(steps, 820.0)])
    band = band_of(forecast, 60, model.tank_area_m2, cap_m=0.5)
    # 160 m³/h more than planned for 60 min is 160 m³ less in the tank: 160 / A metres
    assert band.raise_m[59] == pytest.approx(160.0 / model.tank_area_m2)
    assert band.lower_m[59] == pytest.approx(80.0 / model.tank_area_m2)
    assert band.raise_m.max() == pytest.approx(min(0.5, 2 * 160.0 / model.tank_area_m2))
    with pytest.raises(InputError, match="raise_m"):
        Band(np.array([-0.1]), np.array([0.0]))


def test_a_band_raises_the_plans_lowest_level():
    model = pump_model()
    times = pd.date_range("2024-06-03 06:00", periods=180, freq="60s")
    demand = np.full(len(times), 1000.0)
    config = OptimumConfig(polish_rounds=0)
    state = PlantState(times[0], 4.0)
    plain = plan_schedule(model, state, demand, terminal_level_m=3.2, config=config)
    band = Band(np.full(180, 0.5), np.zeros(180))
    raised = plan_schedule(model, state, demand, terminal_level_m=3.2, config=config, band=band)
    floor = config.limits.safety_level_m + config.safety_margin_m
    assert plain.level_m.min() < floor + 0.5  # without the band it goes lower
    assert raised.feasible and raised.level_m.min() >= floor + 0.5 - 1e-9


@pytest.fixture(scope="module")
def optimum(generated):
    return evaluate_optimum(generated, TRAIN, DAYS)


def test_a_perfect_forecast_is_within_one_percent_of_the_optimum(generated, optimum):
    planner = MPCPolicy(KnownDemand(demand_series(generated.frame)))
    mpc = evaluate(planner, generated, TRAIN, DAYS, name="mpc")
    assert (planner.replans == 24).all()  # hourly, never more with a perfect forecast
    best = optimum.totals()["corrected_energy_kwh"]
    mine = mpc.totals()["corrected_energy_kwh"]
    assert abs(mine - best) / best < 0.01
    assert mpc.totals()["violating_days"] == 0


def test_under_a_time_of_use_tariff_it_costs_less_than_the_energy_plan(generated):
    tariff = Tariff.default_time_of_use()
    config = EvalConfig(split="train", tariff=tariff)
    known = KnownDemand(demand_series(generated.frame))
    cheap = evaluate(MPCPolicy(known, tariff), generated, config, DAYS[:1], name="mpc")
    frugal = evaluate(MPCPolicy(known), generated, config, DAYS[:1], name="mpc:flat")
    assert cheap.totals()["corrected_cost_eur"] < frugal.totals()["corrected_cost_eur"]
    # it buys the lower cost with some more energy, never with a violation
    assert cheap.totals()["violating_days"] == 0


def test_a_forecast_20_percent_low_keeps_3_m_with_the_shield(generated):
    planner = MPCPolicy(KnownDemand(demand_series(generated.frame), scale=0.8))
    shielded = SafetyShield(planner, pump_model())
    result = evaluate(shielded, generated, TRAIN, DAYS, name="shield:mpc")
    assert result.days["minutes_below_safety"].sum() == 0
    assert planner.replans.min() >= 24


def test_specs_and_their_errors(generated, tmp_path):
    assert mpc_options("mpc") == frozenset()
    assert mpc_options("mpc:perfect,flat") == {"perfect", "flat"}
    with pytest.raises(InputError, match=r"unknown mpc option.*hourly"):
        mpc_options("mpc:hourly")
    assert load_policy("shield:mpc:flat")[1].kind == "shield"
    with pytest.raises(InputError, match=r"no forecaster at .*pumpsched forecast train"):
        dataset_mpc("mpc", generated.frame, tmp_path, None)
    with pytest.raises(InputError, match="horizon_hours"):
        MPCConfig(horizon_hours=30.0)
    with pytest.raises(InputError, match="overflow_quantile <= plan_quantile"):
        MPCConfig(overflow_quantile=0.6)


def test_perfect_spec_through_the_catalog_and_the_cli(generated, capsys):
    flat = EvalConfig("train", tariff=Tariff.flat(0.25))
    evaluation, info = evaluate_spec("mpc:perfect", generated, flat, DAYS[:1])
    assert info.kind == "mpc" and evaluation.totals()["days"] == 1
    # a flat tariff prices energy: the cost is 0.25 €/kWh of it
    frame = evaluation.days
    assert frame["cost_eur"].iloc[0] == pytest.approx(0.25 * frame["energy_kwh"].iloc[0])
    args = ["--data", str(generated.path), "--period", "train", "--days", "1"]
    assert main(["evaluate", "--policies", "mpc:perfect", *args, "--tariff", "flat:0.25"]) == 0
    out = capsys.readouterr().out
    assert "mpc:perfect" in out and "cost €" in out
    assert main(["evaluate", "--policies", "mpc:perfect", *args, "--tariff", "flat:250"]) == 2
    assert "did you give €/MWh" in capsys.readouterr().err


def test_schedules_and_recommendations_with_mpc():
    tou = Tariff.default_time_of_use()
    plain = policy_schedule("mpc", "2024-06-05T05:00", 4.5, 6.0, tariff=tou)
    assert plain.kind == "mpc" and not plain.violations
    assert plain.cost == pytest.approx(
        float((plain.trace.energy_kwh * tou.prices_eur_kwh(plain.times)).sum())
    )
    shielded = policy_schedule("shield:mpc:flat", "2024-06-05T05:00", 4.5, 6.0)
    assert shielded.shielded and shielded.policy == "shield:mpc:flat"
    state = PlantNow(pd.Timestamp("2024-06-05T05:00"), 3.1, 900.0, "NOP", None)
    answer = recommend("mpc", state)
    assert answer.kind == "mpc" and answer.action != "NOP"  # 15 min of NOP: below 3.05 m


@pytest.fixture(scope="module")
def learned(generated):
    return DemandForecaster.fit_dataset(generated)


def test_a_replan_between_forecast_steps_reads_the_forecast_from_its_minute(generated, learned):
    source = ModelForecast(learned, demand_series(generated.frame))
    between = pd.Timestamp("2019-04-20 12:28")  # 13 min into the 12:15 step
    on_grid = source.forecast([pd.Timestamp("2019-04-20 12:15")], 600, 60)
    off_grid = source.forecast([between], 587, 60)
    np.testing.assert_array_equal(off_grid[0], on_grid[0][:, 13:])
    assert source.forecast([between], 2880, 60).shape == (1, 3, 2880 - 13)  # the 48 h end


def test_the_learned_spec_forecasts_from_the_data_sets_forecaster(generated, learned):
    learned.save(generated.path / FORECASTER_FILE)
    try:
        evaluation, info = evaluate_spec("shield:mpc", generated, TRAIN, [20])
    finally:
        (generated.path / FORECASTER_FILE).unlink()
        (generated.path / (FORECASTER_FILE + ".json")).unlink()
    assert info.name == "shield:mpc"
    assert evaluation.totals()["minutes_below_safety"] == 0
