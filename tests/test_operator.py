"""The operator emulation: the paper's action shares and the operators' habits, in numbers."""

import numpy as np
import pandas as pd
import pytest

from simulator.constraints import daily_constraints
from simulator.errors import InputError
from simulator.network import PlantLayout, build_network
from simulator.operator import OperatorConfig, OperatorEmulation

ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")
PAPER_SHARES = {"NOP": 30.47, "NP1": 8.30, "NP2": 43.42, "NP3": 8.31, "NP4": 9.50}
FLOWS = {"NP1": 1576.0, "NP2": 1277.0, "NP3": 1062.0, "NP4": 826.0}


def make_operator(seed=0, **changes):
    config = OperatorConfig(**changes) if changes else None
    return OperatorEmulation(
        ACTIONS, FLOWS, 1600.0, np.ones(1440), config=config, seed=seed, step_seconds=60
    )


@pytest.fixture(scope="module")
def days(generated):
    frame = generated.frame
    pumps = list(ACTIONS[1:])
    on = frame["pump"].to_numpy()[:, None] == np.array(pumps)[None, :]
    return daily_constraints(
        frame["timestamp"], frame["tank_level_m"].to_numpy(), on, pumps, 10.0, 60
    )


@pytest.fixture(scope="module")
def seasons():
    """Three weeks of each season (January, April, July, October 2019, seed 0)."""
    from simulator.generate import GenerateConfig, generate_operation

    return pd.concat(
        [
            generate_operation(GenerateConfig(start=f"2019-{month:02d}-01", days=21, seed=0))
            for month in (1, 4, 7, 10)
        ]
    )


def test_action_shares_match_the_real_operation(seasons):
    shares = seasons["pump"].value_counts(normalize=True) * 100
    for action, paper in PAPER_SHARES.items():
        assert shares[action] == pytest.approx(paper, abs=3.0), action
    assert shares.idxmax() == "NP2"  # NP2 first


def test_operator_habits(days):
    assert len(days) == 28
    assert days["minutes_overflow"].sum() == 0  # never overflows
    assert days["minutes_below_safety"].sum() == 0
    assert days["min_level_m"].min() > 3.3  # well above the 3 m safety level
    assert days["quality_met"].mean() >= 0.9  # below half once per operating day
    assert days["simultaneous_pump_minutes"].sum() == 0
    # each pump about once a day, NP2 every day (the first day starts from the empty plant)
    assert days["starts_NP2"].iloc[1:].tolist() == [1] * 27
    for pump in ("NP1", "NP3", "NP4"):
        assert days[f"starts_{pump}"].max() <= 2
        assert 0.5 <= days[f"starts_{pump}"].mean() <= 1.1
    assert days["switches"].mean() < 9  # switches rarely


def test_safety_rules_act_at_once_and_hold():
    op = make_operator(late_switch_probability=1.0)  # every planned switch made late
    op.start_day(20_000.0)
    assert op.act(3.5) != 0  # at the alarm level a pump starts at once
    running = op.action
    assert op.act(9.7) == 0  # at the stop level every pump stops at once
    prompt = make_operator(late_switch_probability=0.0)
    prompt.start_day(20_000.0)
    for _ in range(600):  # 00:00–10:00 at 7 m: no pump (water exchange)
        assert prompt.act(7.0) == 0
    rescue = prompt.act(3.7)  # 10:00, the alarm: a top-up pump (in the day, not NP2)
    assert rescue not in (0, 2)
    # the plan (water exchange: no pump above the quality target) waits for the hold:
    # at least 30 min, and until the level is back above 3.8 + 1.0 m
    assert [prompt.act(6.0) for _ in range(29)] == [rescue] * 29
    assert [prompt.act(4.5) for _ in range(20)] == [rescue] * 20
    assert prompt.act(6.0) == 0
    assert running != 0


def test_hot_summer_days_keep_the_limits_without_flapping():
    from simulator.generate import GenerateConfig, generate_operation

    frame = generate_operation(GenerateConfig(start="2019-07-01", days=31, seed=6))
    daily_volume = frame.set_index("timestamp")["demand_m3h"].resample("D").sum() / 60
    assert daily_volume.max() > 25_000  # the month has hot days
    pumps = list(ACTIONS[1:])
    on = frame["pump"].to_numpy()[:, None] == np.array(pumps)[None, :]
    days = daily_constraints(
        frame["timestamp"], frame["tank_level_m"].to_numpy(), on, pumps, 10.0, 60
    )
    assert days["minutes_below_safety"].sum() == 0
    assert days["minutes_overflow"].sum() == 0
    assert days["switches"].max() <= 10
    assert days[[f"starts_{p}" for p in pumps]].to_numpy().max() <= 2


def test_late_switches_are_late():
    prompt, late = make_operator(seed=1), make_operator(seed=1, late_switch_probability=1.0)
    for op in (prompt, late):
        op.start_day(20_000.0)
    levels = np.linspace(7.0, 4.0, 1440)  # falling: the top-up starts at the quality target
    first_prompt = next(i for i, lv in enumerate(levels) if prompt.act(lv))
    first_late = next(i for i, lv in enumerate(levels) if late.act(lv))
    assert 3 <= first_late - first_prompt <= 30


def test_unknown_pumps_are_refused():
    with pytest.raises(InputError, match="NP9"):
        make_operator(main_pump="NP9")
    with pytest.raises(InputError, match="flow missing for NP4"):
        OperatorEmulation(ACTIONS, {"NP1": 1.0, "NP3": 1.0}, 1600.0, np.ones(1440))
    layout = PlantLayout.from_network(build_network())
    assert layout.actions == ACTIONS
