"""The Gymnasium environment: the checker, agreement with the offline transitions, the counts,
and the lockstep vector of day episodes."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from simulator.constraints import daily_constraints, pumps_on_from_actions
from simulator.env import (
    ENV_ID,
    DayEpisodes,
    EnvConfig,
    PumpSchedulingEnv,
    PumpSchedulingVectorEnv,
)
from simulator.errors import InputError
from simulator.generate import GenerateConfig, SensorNoiseConfig, generate_operation
from simulator.problem import ProblemConfig
from simulator.rewards import RewardConfig
from simulator.tariff import Tariff
from simulator.transitions import build_transitions

QUIET = SensorNoiseConfig(level_std_m=0.0, flow_relative_std=0.0, demand_relative_std=0.0)


@pytest.fixture(scope="module")
def quiet_days():
    """Three noise-free days: what the env simulates is exactly what was logged."""
    return generate_operation(GenerateConfig(start="2019-06-10", days=3, seed=8, noise=QUIET))


def test_the_environment_passes_gymnasiums_checker(generated):
    env = gym.make(ENV_ID, dataset=generated).unwrapped
    check_env(env)
    assert env.observation_space.shape == (4, 10)
    assert env.action_space.n == 5
    assert len(env.episodes) == 28


def test_it_is_registered_and_runs_on_generated_days_by_default():
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (4, 10)
    assert info["step"] == 0 and 0.0 <= info["tank_level_m"] <= 10.0
    env.close()


@pytest.mark.parametrize("priced", [False, True], ids=["energy", "cost"])
@pytest.mark.parametrize("kind", ["pi1", "pi2"])
def test_replaying_the_log_reproduces_the_offline_transitions(quiet_days, kind, priced):
    # priced: the rewards weigh power by the default time-of-use tariff (cost, not energy)
    rewards = RewardConfig(tariff=Tariff.default_time_of_use() if priced else None)
    env = PumpSchedulingEnv(quiet_days, EnvConfig(reward=kind, rewards=rewards))
    transitions = build_transitions(quiet_days, kind, reward_config=rewards)
    day = 1  # the second day: its 24 h windows reach into the first
    obs, _ = env.reset(options={"day": day})
    actions = env.recorded_actions
    rows = np.arange(day * 1440, (day + 1) * 1440)
    stacks, rewards = [obs], []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        stacks.append(obs)
        rewards.append(reward)
    assert terminated and not truncated
    np.testing.assert_allclose(np.array(stacks[:-1]), transitions.obs(rows), atol=1e-6)
    np.testing.assert_allclose(np.array(rewards), transitions.reward[rows], rtol=1e-5, atol=1e-5)
    with pytest.raises(InputError, match="reset"):
        env.step(0)


def test_episode_counts_are_the_daily_constraint_check(quiet_days):
    env = PumpSchedulingEnv(quiet_days)
    _, info = env.reset(options={"day": "2019-06-12", "initial_level_m": 2.6})
    rng = np.random.default_rng(0)
    actions = np.repeat(rng.integers(0, 5, 24), 60)  # a pump switched at random each hour
    starts, ends = [], []
    for a in actions:
        starts.append(info["tank_level_m"])
        info = env.step(a)[-1]
        ends.append(info["tank_level_m"])
    times = env.episodes.dates[2] + np.arange(1440) * np.timedelta64(60, "s")
    on = pumps_on_from_actions(actions, 4)
    before = pumps_on_from_actions(env.episodes.history(2)[0][-1:], 4)[0]
    day = daily_constraints(
        times, np.array(starts), on, ["NP1", "NP2", "NP3", "NP4"], 10.0, 60,
        level_end_m=np.array(ends), previous_on=before,
    ).iloc[0]  # fmt: skip
    assert info["minutes_below_safety"] == day["minutes_below_safety"] > 0  # started at 2.6 m
    assert info["quality_met"] == bool(day["quality_met"])
    assert info["pump_starts"] == day["pump_starts"]
    assert info["switches"] == day["switches"]
    assert info["energy_kwh"] > 0


def test_the_vector_steps_the_same_days_as_single_episodes(quiet_days):
    vector = PumpSchedulingVectorEnv(2, quiet_days, EnvConfig(split=None))
    obs, infos = vector.reset(options={"days": [2, 1]})
    recorded = vector.recorded_actions()
    single = PumpSchedulingEnv(quiet_days, EnvConfig(split=None))
    first, _ = single.reset(options={"day": 1})
    np.testing.assert_array_equal(obs[1], first)
    total_vector, total_single = np.zeros(2), 0.0
    for k in range(1440):
        obs, rewards, terminated, _, infos = vector.step(recorded[:, k])
        total_vector += rewards
        _, reward, done, _, info = single.step(recorded[1, k])
        total_single += reward
    assert terminated.all() and done
    assert total_vector[1] == pytest.approx(total_single, rel=1e-12)
    assert infos["energy_kwh"][1] == pytest.approx(info["energy_kwh"], rel=1e-12)
    assert list(infos["day"]) == ["2019-06-12", "2019-06-11"]
    # the next step starts new days (next-step autoreset) and ignores the actions
    obs, rewards, terminated, _, infos = vector.step(np.zeros(2, dtype=np.int64))
    assert (infos["step"] == 0).all() and not terminated.any() and (rewards == 0).all()


def test_bad_requests_are_refused(generated):
    env = PumpSchedulingEnv(generated)
    with pytest.raises(InputError, match="not a complete day"):
        env.reset(options={"day": "2030-01-01"})
    with pytest.raises(InputError, match="out of range"):
        env.reset(options={"day": 99})
    env.reset(seed=0)
    with pytest.raises(InputError, match=r"action 7 out of range 0\.\.4"):
        env.step(7)
    with pytest.raises(InputError, match="no complete operating day"):
        PumpSchedulingEnv(generated, EnvConfig(split="eval"))
    with pytest.raises(InputError, match="2 days for 3 episodes"):
        PumpSchedulingVectorEnv(3, generated).reset(options={"days": [0, 1]})
    train_days = DayEpisodes(generated.frame, "train", ProblemConfig())
    with pytest.raises(InputError, match="another split or problem"):
        PumpSchedulingVectorEnv(1, generated, EnvConfig(split=None), train_days)
    shared = PumpSchedulingVectorEnv(1, generated, EnvConfig(split="train"), train_days)
    assert shared.episodes is train_days


def test_info_carries_both_returns_the_water_pumped_and_the_action_steps(quiet_days):
    env = PumpSchedulingEnv(quiet_days, EnvConfig(reward="pi1"))
    day = 1
    _, info = env.reset(options={"day": day})
    start_level = info["tank_level_m"]
    actions = env.recorded_actions
    rewards = [env.step(a)[1] for a in actions]
    info = env._episode.info()
    rows = np.arange(day * 1440, (day + 1) * 1440)
    assert info["return_pi1"] == pytest.approx(sum(rewards), rel=1e-9)
    for kind in ("pi1", "pi2"):
        recorded = build_transitions(quiet_days, kind).reward[rows].sum()
        assert info[f"return_{kind}"] == pytest.approx(recorded, rel=1e-5)
    np.testing.assert_array_equal(info["action_steps"], np.bincount(actions, minlength=5))
    previous = np.concatenate([[env.episodes.history(day)[0][-1]], actions[:-1]])
    starts = [int(((actions == p) & (previous != p)).sum()) for p in range(1, 5)]
    np.testing.assert_array_equal(info["starts_each"], starts)
    assert info["pump_starts"] == sum(starts)
    # mass balance over the day: water pumped − water consumed = water stored (m³)
    consumed_m3 = env.episodes.demand(day).sum() / 60.0
    stored_m3 = (info["tank_level_m"] - start_level) * env._episode.engine.layout.tank_area_m2
    assert info["minutes_overflow"] == 0.0
    assert info["pumped_m3"] - consumed_m3 == pytest.approx(stored_m3, abs=1e-3 * consumed_m3)
    env.close()
