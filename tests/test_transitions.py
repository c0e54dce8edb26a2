"""Transitions of a data set: counts, done flags, stacks, rewards by hand, the saved file."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from simulator.constraints import OperatingLimits
from simulator.dataset import COLUMNS, write_dataset
from simulator.errors import InputError
from simulator.network import TankConfig
from simulator.problem import ObservationTracker, ProblemConfig
from simulator.rewards import RewardConfig, step_reward
from simulator.transitions import (
    Transitions,
    build_transitions,
    dataset_transitions,
    transitions_path,
)

DAY = 1440
DAYS = 3
ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")
FLOW = {"NOP": 0.0, "NP1": 1576.0, "NP2": 1277.0, "NP3": 1062.0, "NP4": 826.0}
POWER = {"NOP": 0.0, "NP1": 324.0, "NP2": 229.0, "NP3": 197.0, "NP4": 168.0}
DEMAND_M3H = 800.0
PI1_NP2 = math.exp(-(229.0 / 400.0) / (1277.0 / 2000.0))


def level_at(minute):
    """The logged level of the test days: 7 m at 00:00 falling linearly to 3.5 m at 23:59."""
    return 7.0 - 3.5 * minute / (DAY - 1)


def make_frame():
    """Three days: NP2 01:00–03:59, NP1 05:00–05:29, NP2 again 20:00–20:09, else NOP."""
    minute = np.tile(np.arange(DAY), DAYS)
    pump = np.full(DAY * DAYS, "NOP", dtype=object)
    for start, stop, name in ((60, 240, "NP2"), (300, 330, "NP1"), (1200, 1210, "NP2")):
        pump[(minute >= start) & (minute < stop)] = name
    split = np.array(["train"] * (2 * DAY) + ["eval"] * DAY, dtype=object)
    return pd.DataFrame(
        {
            "timestamp": pd.date_range("2024-05-01", periods=DAY * DAYS, freq="min"),
            "tank_level_m": level_at(minute),
            "demand_m3h": DEMAND_M3H,
            "flow_m3h": [FLOW[p] for p in pump],
            "pump": pump,
            "power_kw": [POWER[p] for p in pump],
            "energy_kwh": [POWER[p] / 60 for p in pump],
            "split": split,
        }
    )[list(COLUMNS)]


@pytest.fixture(scope="module")
def frame():
    return make_frame()


@pytest.fixture(scope="module")
def pi1(frame):
    return build_transitions(frame, "pi1")


@pytest.fixture(scope="module")
def pi2(frame):
    return build_transitions(frame, "pi2")


def test_layout_counts_and_done_flags(pi1):
    n = DAY * DAYS
    assert len(pi1) == n
    assert pi1.observations.shape == (n, 10) and pi1.observations.dtype == np.float32
    assert pi1.stack_index.shape == pi1.next_stack_index.shape == (n, 4)
    assert pi1.stack_index.dtype == pi1.next_stack_index.dtype == np.int32
    assert pi1.action.dtype == np.int64 and pi1.reward.dtype == np.float32
    assert np.flatnonzero(pi1.done).tolist() == [DAY - 1, 2 * DAY - 1, 3 * DAY - 1]
    first = np.datetime64("2024-05-01").astype("datetime64[D]").astype(int)
    assert np.unique(pi1.day).tolist() == [first, first + 1, first + 2]
    assert pi1.split_mask("eval").sum() == DAY and pi1.split_mask("train")[: 2 * DAY].all()
    assert pi1.action[60] == 2 and pi1.action[300] == 1 and pi1.action[0] == 0


def test_stacks_are_padded_per_day_and_next_stacks_shift(pi1):
    assert pi1.stack_index[0].tolist() == [0, 0, 0, 0]
    assert pi1.stack_index[5].tolist() == [2, 3, 4, 5]
    assert pi1.stack_index[DAY + 1].tolist() == [DAY, DAY, DAY, DAY + 1]
    assert pi1.next_stack_index[5].tolist() == pi1.stack_index[6].tolist()
    # A day's last step: the stack shifted with its own row repeated (masked by done).
    assert pi1.next_stack_index[DAY - 1].tolist() == [DAY - 3, DAY - 2, DAY - 1, DAY - 1]
    last = 3 * DAY - 1
    assert pi1.next_stack_index[-1].tolist() == [last - 2, last - 1, last, last]
    not_done = np.flatnonzero(~pi1.done)
    assert np.array_equal(pi1.next_stack_index[not_done], pi1.stack_index[not_done + 1])
    assert pi1.obs().shape == (DAY * DAYS, 4, 10)
    batch = np.array([3, 1500, 4000])
    assert np.array_equal(pi1.obs(batch), pi1.obs()[batch])
    assert np.array_equal(pi1.next_obs(batch), pi1.obs(batch + 1))


def test_observations_by_hand(pi1):
    t = DAY + 1200  # day 2, 20:00
    # NP2 runs in [t − 1440, t − 1]: day 1 20:00–20:09 (10) + day 2 01:00–03:59 (180).
    expected = [level_at(1200) / 10, 800 / 2500, 0, 30 / 1440, 190 / 1440, 0, 0]
    expected += [(5 - 1) / 11, 1200 / 1439, 1]
    np.testing.assert_allclose(pi1.observations[t], expected, rtol=1e-6)
    # The first day's window has no past before the set: only today's rows count.
    assert pi1.observations[1200, 4] == np.float32(180 / 1440)
    # Quality flag: first start level below 5 m at 13:43 (minute 823).
    assert pi1.observations[822, 9] == 0 and pi1.observations[823, 9] == 1


def test_rewards_by_hand(pi1, pi2):
    t = DAY + 1200  # switch NOP → NP2, which ran this morning: ω = 30, P = 190
    assert pi1.reward[t] == pytest.approx(PI1_NP2 + math.log(1 / (190 + 30)), rel=1e-6)
    # Day 1 00:00: NOP, no past → 0 under both; day 2 00:00 under Π2: 1,220 NOP steps.
    assert pi1.reward[0] == 0.0 and pi2.reward[0] == 0.0
    assert pi1.reward[DAY] == 0.0
    assert pi2.reward[DAY] == pytest.approx(math.log(1 / (1440 - 180 - 30 - 10 + 1)), rel=1e-6)
    # The step whose end level first falls below 5 m (13:42 → 13:43): the +10 bonus.
    assert level_at(822) >= 5 > level_at(823)
    assert pi1.reward[822] == pytest.approx(10.0, rel=1e-6)
    assert pi1.reward[823] == 0.0
    # Near shortage at 21:40: B = 4 − level at 21:41.
    assert pi1.reward[1300] == pytest.approx(-10 * (4 - level_at(1301)), rel=1e-5)
    # Last row: the end level by mass balance, 3.5 m − 800 m³/h · 1 min / 1,600 m².
    end = 3.5 - DEMAND_M3H / 60 / TankConfig().area_m2
    assert pi1.reward[-1] == pytest.approx(-10 * (4 - end), rel=1e-6)


def test_closed_loop_tracker_reproduces_the_transitions(frame, pi1, pi2):
    tracker = ObservationTracker()
    tracker.reset(frame["timestamp"].iloc[0])
    level = frame["tank_level_m"].to_numpy()
    end = np.r_[level[1:], 3.5 - DEMAND_M3H / 60 / TankConfig().area_m2]
    for t in range(len(frame)):
        stack = tracker.observe(level[t], DEMAND_M3H)
        assert np.array_equal(stack, pi1.obs([t])[0])
        context = tracker.record(int(pi1.action[t]))
        row = frame.iloc[t]
        for transitions in (pi1, pi2):
            value = step_reward(transitions.kind, context, row["flow_m3h"], row["power_kw"], end[t])
            assert np.float32(value) == transitions.reward[t], t


def test_save_and_load_next_to_the_data_set(tmp_path, frame, pi1):
    dataset = write_dataset(tmp_path / "set", frame, {"source": "test"}, ACTIONS, 10.0)
    built = dataset_transitions(dataset, "pi1")
    path = built.save(dataset.path)
    assert path == transitions_path(dataset.path, "pi1") == dataset.path / "transitions-pi1.npz"
    assert sorted(p.name for p in dataset.path.iterdir()) == [
        "manifest.json",
        "operation.parquet",
        "transitions-pi1.npz",
    ]
    loaded = Transitions.load(dataset.path, "pi1", ProblemConfig(), RewardConfig())
    assert loaded.dataset_sha256 == dataset.sha256
    for name in ("observations", "stack_index", "next_stack_index", "action", "reward", "done"):
        assert np.array_equal(getattr(loaded, name), getattr(pi1, name)), name
    assert loaded.problem_config == ProblemConfig() and loaded.reward_config == RewardConfig()

    with pytest.raises(InputError, match="another reward configuration"):
        Transitions.load(dataset.path, "pi1", reward_config=RewardConfig(psi=5.0))
    with pytest.raises(InputError, match=r"no transitions transitions-pi2\.npz"):
        Transitions.load(dataset.path, "pi2")
    manifest = dataset.path / "manifest.json"
    content = json.loads(manifest.read_text())
    manifest.write_text(json.dumps({**content, "sha256": "0" * 64}))
    with pytest.raises(InputError, match="hash changed"):
        Transitions.load(dataset.path, "pi1")
    with pytest.raises(InputError, match="built from data set"):
        built.save(dataset.path)


def test_bad_input_names_the_problem(frame):
    with pytest.raises(InputError, match="unknown reward kind 'pi0'"):
        build_transitions(frame, "pi0")
    broken = frame.copy()
    broken.loc[5, "pump"] = "NP7"
    with pytest.raises(InputError, match="unknown pump 'NP7'"):
        build_transitions(broken, "pi1")
    broken = frame.copy()
    broken.loc[7, "demand_m3h"] = np.nan
    with pytest.raises(InputError, match="demand_m3h"):
        build_transitions(broken, "pi1")
    with pytest.raises(InputError, match="limits"):
        build_transitions(frame, "pi1", reward_config=RewardConfig(limits=OperatingLimits(4.0)))
