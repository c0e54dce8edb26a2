"""The one constraint check: per-day counts on hand-made days."""

import numpy as np
import pandas as pd
import pytest

from simulator.constraints import (
    OperatingLimits,
    daily_constraints,
    pumps_on_from_actions,
    step_flags,
)

PUMPS = ["NP1", "NP2", "NP3", "NP4"]


def two_days():
    times = pd.date_range("2021-07-01 22:00", periods=8 * 60, freq="60s")  # 22:00 → 06:00
    level = np.full(len(times), 6.0)
    actions = np.zeros(len(times), dtype=np.int64)
    actions[30:200] = 2  # NP2 22:30–01:20: started on day 1, runs across midnight
    actions[250:260] = 3  # NP3 started on day 2
    actions[300:310] = 3  # … and again: a second start of NP3 on day 2
    level[40:43] = 9.995  # 3 minutes at the top (logged) on day 1
    level[130:135] = 2.9  # 5 minutes below the 3 m safety level on day 2 (and below 5 m)
    return times, level, actions


def test_daily_counts_on_a_hand_made_case():
    times, level, actions = two_days()
    on = pumps_on_from_actions(actions, 4)
    days = daily_constraints(times, level, on, PUMPS, 10.0, 60)
    first, second = days.iloc[0], days.iloc[1]
    assert list(days.index) == [pd.Timestamp("2021-07-01"), pd.Timestamp("2021-07-02")]
    assert (first["steps"], second["steps"]) == (120, 360)
    assert first["minutes_below_safety"] == 0 and second["minutes_below_safety"] == 5
    assert first["minutes_overflow"] == 3 and second["minutes_overflow"] == 0
    assert (bool(first["quality_met"]), bool(second["quality_met"])) == (False, True)
    assert first["starts_NP2"] == 1 and second["starts_NP2"] == 0  # no new start at midnight
    assert second["starts_NP3"] == 2 and second["pump_starts"] == 2
    assert first["switches"] == 1 and second["switches"] == 5
    assert second["min_level_m"] == pytest.approx(2.9)
    assert first["max_level_m"] == pytest.approx(9.995)
    assert bool(first["violating"]) and bool(second["violating"])


def test_two_pumps_at_once_are_a_violation():
    times = pd.date_range("2021-07-01", periods=10, freq="60s")
    on = np.zeros((10, 4), dtype=bool)
    on[2:6, 0] = True
    on[4:8, 1] = True  # NP1 and NP2 together at minutes 4 and 5
    days = daily_constraints(times, np.full(10, 6.0), on, PUMPS, 10.0, 60)
    assert days["simultaneous_pump_minutes"].iloc[0] == 2
    assert bool(days["violating"].iloc[0])


def test_simulated_levels_and_flags_take_precedence_over_the_logged_margin():
    times = pd.date_range("2021-07-01", periods=3, freq="60s")
    on = np.zeros((3, 4), dtype=bool)
    start = np.array([3.2, 3.1, 9.0])
    end = np.array([3.1, 2.95, 9.1])  # the second step ends below 3 m
    days = daily_constraints(
        times, start, on, PUMPS, 10.0, 60, level_end_m=end, overflow=np.array([0, 0, 1], bool)
    )
    assert days["minutes_below_safety"].iloc[0] == 1
    assert days["minutes_overflow"].iloc[0] == 1


def test_step_flags_work_across_episodes_in_one_call():
    limits = OperatingLimits()
    on = np.array([[1, 0, 0, 0], [0, 0, 0, 0], [0, 1, 0, 0]], dtype=bool)
    before = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 0]], dtype=bool)
    flags = step_flags(np.array([5.0, 2.0, 9.99]), on, before, 10.0, limits)
    assert flags.starts.sum(axis=1).tolist() == [0, 0, 1]
    assert flags.switch.tolist() == [False, True, True]
    assert flags.below_safety.tolist() == [False, True, False]
    assert flags.overflow.tolist() == [False, False, True]
    with pytest.raises(ValueError, match=r"indices 0\.\.4"):
        pumps_on_from_actions(np.array([0, 5]), 4)
