"""The operator emulation: the paper's action shares and the operators' habits, in numbers."""

import numpy as np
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


def test_action_shares_match_the_real_operation(generated):
    shares = generated.frame["pump"].value_counts(normalize=True) * 100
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
    # each pump about once a day, NP2 every day
    assert days["starts_NP2"].tolist() == [1] * 28
    for pump in ("NP1", "NP3", "NP4"):
        assert days[f"starts_{pump}"].max() <= 2
        assert 0.5 <= days[f"starts_{pump}"].mean() <= 1.1
    assert days["switches"].mean() < 9  # switches rarely


def test_safety_rules_act_at_once_whatever_the_plan():
    op = make_operator(late_switch_probability=1.0)  # every planned switch made late
    op.start_day(20_000.0)
    assert op.act(3.5) != 0  # at the alarm level a pump starts at once
    running = op.action
    assert op.act(5.0) == running
    assert op.act(9.7) == 0  # at the stop level every pump stops at once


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
