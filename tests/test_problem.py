"""The POMDP observation: hand-computed features, stacking, and the step-wise tracker."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from simulator.constraints import OperatingLimits
from simulator.errors import InputError
from simulator.network import PlantLayout, build_network
from simulator.problem import (
    FEATURES,
    ObservationTracker,
    ProblemConfig,
    observations,
    operating_day,
    stack_index,
    step_history,
)

# Hourly steps, a 3-step run-time window and a 3-stack keep the hand computation short.
HOURLY = ProblemConfig(
    step_seconds=3600,
    episode_steps=24,
    stack=3,
    runtime_window_steps=3,
    runtime_bounds_steps=(0.0, 3.0),
)
TIMES = pd.date_range("2024-03-01 21:00", periods=6, freq="h")  # 3 steps on each of 2 days
LEVEL = np.array([6.0, 4.5, 5.5, 6.0, 4.0, 7.0])
DEMAND = np.array([1000.0, 2500.0, 3000.0, 0.0, 500.0, 1250.0])
ACTIONS = np.array([2, 2, 0, 1, 2, 2])


def test_default_configuration_and_feature_names():
    config = ProblemConfig()
    assert FEATURES == (
        "tank_level",
        "demand",
        "previous_action",
        "runtime_NP1",
        "runtime_NP2",
        "runtime_NP3",
        "runtime_NP4",
        "month",
        "time_of_day",
        "quality_flag",
    )
    assert config.n_features == len(FEATURES) == 10
    assert config.actions == ("NOP", "NP1", "NP2", "NP3", "NP4")
    assert config.feature_bounds == (
        (0.0, 10.0),
        (0.0, 2500.0),
        (0.0, 4.0),
        *((0.0, 1440.0),) * 4,
        (1.0, 12.0),
        (0.0, 1439.0),
        (0.0, 1.0),
    )
    assert (config.step_seconds, config.episode_steps, config.stack) == (60, 1440, 4)
    assert config.runtime_window_steps == 1440
    assert config.limits == OperatingLimits()


def test_configuration_variants_and_round_trip():
    config = ProblemConfig().with_demand_bound(np.array([100.0, 2210.5, 900.0]))
    assert config.demand_bounds_m3h == (0.0, 2210.5)
    assert ProblemConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    layout = PlantLayout.from_network(build_network())
    assert ProblemConfig().for_layout(layout) == ProblemConfig()
    with pytest.raises(InputError, match="no positive"):
        ProblemConfig().with_demand_bound([0.0, 0.0])


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"episode_steps": 1000}, "one operating day"),
        ({"stack": 0}, "stack"),
        ({"demand_bounds_m3h": (5.0, 5.0)}, "demand_bounds_m3h"),
        ({"actions": ("NP1", "NP2")}, "actions"),
    ],
)
def test_bad_configuration_is_refused(changes, message):
    with pytest.raises(InputError, match=message):
        ProblemConfig(**changes)


def test_observations_by_hand():
    obs = observations(TIMES, LEVEL, DEMAND, ACTIONS, HOURLY)
    month = (3 - 1) / 11
    # level/10, demand/2500 (clipped), previous/4, runtimes/3 (NP1..NP4), month, minute/1439, flag
    expected = np.array(
        [
            [0.60, 0.4, 0 / 4, 0, 0, 0, 0, month, 1260 / 1439, 0],
            [0.45, 1.0, 2 / 4, 0, 1 / 3, 0, 0, month, 1320 / 1439, 1],
            [0.55, 1.0, 2 / 4, 0, 2 / 3, 0, 0, month, 1380 / 1439, 1],
            [0.60, 0.0, 0 / 4, 0, 2 / 3, 0, 0, month, 0, 0],  # new day: flag cleared
            [0.40, 0.2, 1 / 4, 1 / 3, 1 / 3, 0, 0, month, 60 / 1439, 1],
            [0.70, 0.5, 2 / 4, 1 / 3, 1 / 3, 0, 0, month, 120 / 1439, 1],
        ]
    )
    assert obs.dtype == np.float32
    assert obs.shape == (6, 10)
    np.testing.assert_allclose(obs, expected, rtol=1e-6, atol=0)


def test_history_feeds_previous_action_runtimes_and_same_day_flag():
    # Three earlier steps (18:00, 19:00, 20:00 of the same day), the first below 5 m.
    history = step_history(
        TIMES, LEVEL, ACTIONS, HOURLY, history_actions=[1, 1, 3], history_level_m=[4.9, 6, 6]
    )
    assert history.previous_action.tolist() == [3, 2, 2, 0, 1, 2]
    assert history.runtime_steps[0].tolist() == [0, 2, 0, 1, 0]  # window 18:00–20:00
    assert history.runtime_steps[1].tolist() == [0, 1, 1, 1, 0]  # 19:00–21:00
    assert history.today_steps[0].tolist() == [0, 2, 0, 1, 0]
    assert history.today_steps[2].tolist() == [0, 2, 2, 1, 0]
    assert history.today_steps[3].tolist() == [0, 0, 0, 0, 0]  # next day starts empty
    assert history.quality_met.tolist() == [True, True, True, False, True, True]
    assert history.day.tolist() == operating_day(TIMES).tolist()
    assert np.datetime64(int(history.day[3]), "D") == np.datetime64("2024-03-02")


def test_runtime_window_edges_at_one_minute_steps():
    times = pd.date_range("2024-07-01", periods=2 * 1440, freq="min")
    actions = np.zeros(len(times), dtype=np.int64)
    actions[:100] = 2  # NP2 from 00:00 to 01:39 on day 1
    history = step_history(times, np.full(len(times), 6.0), actions)
    np2 = history.runtime_steps[:, 2]
    assert np2[100] == 100
    assert np2[1450] == 90  # window [10, 1449]
    assert np2[1539] == 1  # window [99, 1538]
    assert np2[1540] == 0
    assert history.runtime_steps[1450, 0] == 1440 - 90  # NOP counts in the window too
    obs = observations(times, np.full(len(times), 6.0), np.full(len(times), 800.0), actions)
    assert obs[1450, FEATURES.index("runtime_NP2")] == np.float32(90 / 1440)


def test_stack_index_pads_each_day_with_its_first_row():
    expected = [[0, 0, 0], [0, 0, 1], [0, 1, 2], [3, 3, 3], [3, 3, 4], [3, 4, 5]]
    assert stack_index(TIMES, 3).tolist() == expected
    assert stack_index(np.array([7, 7, 7, 8, 8, 8]), 3).tolist() == expected
    assert stack_index(np.array([1, 1, 1, 1, 1]), 4).tolist()[-1] == [1, 2, 3, 4]
    assert stack_index(np.array([1, 2]), 1).tolist() == [[0], [1]]


def _assert_tracker_matches(config, times, level, demand, actions, history=None, levels=None):
    obs = observations(times, level, demand, actions, config, history, levels)
    stacks = stack_index(times, config.stack)
    past = step_history(times, level, actions, config, history, levels)
    tracker = ObservationTracker(config)
    tracker.reset(times[0], history, levels)
    for t in range(len(times)):
        stack = tracker.observe(level[t], demand[t])
        expected = obs[stacks[t]]
        assert stack.dtype == np.float32
        assert np.array_equal(stack.view(np.uint32), expected.view(np.uint32)), t
        context = tracker.record(int(actions[t]))
        assert context.previous_action == past.previous_action[t]
        assert context.runtime_steps == past.runtime_steps[t, actions[t]]
        assert context.ran_today == (past.today_steps[t, actions[t]] > 0)
        assert context.quality_met == past.quality_met[t]
    assert tracker.steps == len(times)


def test_tracker_is_bit_identical_to_the_vectorised_builder():
    rng = np.random.default_rng(7)
    # Mid-day start, across 29 February into March: day changes and a month change.
    times = pd.date_range("2024-02-28 13:17", periods=3 * 1440, freq="min")
    n = len(times)
    level = rng.uniform(2.0, 9.5, n)
    demand = rng.uniform(0.0, 3000.0, n)
    actions = np.repeat(rng.integers(0, 5, n // 40 + 1), 40)[:n]
    history = rng.integers(0, 5, 2000)
    levels = rng.uniform(4.0, 9.0, 2000)
    _assert_tracker_matches(ProblemConfig(), times, level, demand, actions, history, levels)
    _assert_tracker_matches(ProblemConfig(), times[:500], level[:500], demand[:500], actions[:500])
    _assert_tracker_matches(HOURLY, TIMES, LEVEL, DEMAND, ACTIONS, [1, 1, 3], [4.9, 6, 6])


def test_tracker_refuses_misuse():
    tracker = ObservationTracker()
    with pytest.raises(InputError, match="reset"):
        tracker.observe(5.0, 800.0)
    tracker.reset("2024-01-01")
    with pytest.raises(InputError, match="observe"):
        tracker.record(1)
    tracker.observe(5.0, 800.0)
    with pytest.raises(InputError, match="twice"):
        tracker.observe(5.0, 800.0)
    with pytest.raises(InputError, match="out of range"):
        tracker.record(5)
    tracker.record(1)
    with pytest.raises(InputError, match="finite"):
        tracker.observe(float("nan"), 800.0)
    assert tracker.timestamp == pd.Timestamp("2024-01-01 00:01")
    assert tracker.runtime_steps().tolist() == [0, 1, 0, 0, 0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"level_m": np.r_[LEVEL[:5], np.nan]}, "level_m is nan at step 5"),
        ({"demand_m3h": DEMAND[:5]}, "demand_m3h has 5 values for 6 steps"),
        ({"actions": np.r_[ACTIONS[:5], 5]}, "actions is 5 at step 5"),
        ({"actions": ACTIONS.astype(float)}, "integer action"),
        ({"timestamps": TIMES.delete(3)}, "not 3600 s apart"),
        ({"timestamps": TIMES.tz_localize("UTC")}, "naive"),
        ({"history_actions": [1, 2], "history_level_m": [5.0]}, "history_level_m has 1"),
    ],
)
def test_bad_input_names_the_problem(kwargs, message):
    arguments = {
        "timestamps": TIMES,
        "level_m": LEVEL,
        "demand_m3h": DEMAND,
        "actions": ACTIONS,
        "config": HOURLY,
    }
    arguments.update(kwargs)
    with pytest.raises(InputError, match=message):
        observations(**arguments)
