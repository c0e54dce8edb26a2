"""The objective decision problem: observation, start mask, minute tracker, objective reward,
semi-MDP and n-step transitions, all checked against numbers worked out by hand."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from simulator.decisions import DecisionConfig, DecisionTracker, allowed_actions, day_decisions
from simulator.demand import expected_demand_m3h, generate_demand
from simulator.errors import InputError
from simulator.objective import ObjectiveConfig, objective_rewards
from simulator.transitions import (
    DayRuns,
    Transitions,
    decision_transitions,
    monte_carlo_returns,
    n_step,
)

STEPS = 1440
REFILL = {"refill_levels_m": (0.0, 10.0), "refill_kwh_m3": (0.2, 0.2)}


def _day(actions: dict[tuple[int, int], int], level: float = 6.0, demand: float = 800.0):
    """One day with the given (first, last+1) minute blocks of an action, NOP elsewhere."""
    action = np.zeros(STEPS, dtype=np.int64)
    for (first, last), a in actions.items():
        action[first:last] = a
    return np.full(STEPS, level), np.full(STEPS, demand), action


def test_the_start_mask_allows_nop_the_running_pump_and_pumps_not_started():
    started = np.array([[False, True, True, False]])  # NP2, NP3 started today
    assert allowed_actions([2], started, 5).tolist() == [[True, True, True, False, True]]
    assert allowed_actions([0], started, 5).tolist() == [[True, True, False, False, True]]
    every = allowed_actions([0], np.ones((1, 4), dtype=bool), 5)
    assert every.tolist() == [[True, False, False, False, False]]


def test_decision_features_of_a_day_worked_out_by_hand():
    config = DecisionConfig()
    assert config.n_features == 16 and config.decisions_per_day == 96
    level, demand, action = _day({(360, 600): 2, (720, 780): 3})
    level[700:] = 4.5  # below the quality level from 11:40 on
    date = pd.Timestamp("2019-07-01")
    decided = day_decisions([date], level[None], demand[None], action[None], [2], config)
    names = config.feature_names
    low = np.array([b[0] for b in config.feature_bounds])
    span = np.array([b[1] - b[0] for b in config.feature_bounds])
    raw = decided.observations[0].astype(np.float64) * span + low  # (96, 16)
    col = {n: names.index(n) for n in names}
    # 00:00: NP2 runs over midnight (running, not started), nothing delivered yet
    assert raw[0, col["running_NP2"]] == 1 and raw[0, col["started_NP2"]] == 0
    assert raw[0, col["demand_so_far"]] == pytest.approx(0.0, abs=0.01)
    assert raw[0, col["minutes_left"]] == pytest.approx(1440, abs=0.01)
    # 01:00 (decision 4): 60 min of 800 m³/h delivered = 800 m³, NP2 stopped at 00:00
    assert raw[4, col["demand_so_far"]] == pytest.approx(800.0, abs=0.01)
    assert raw[4, col["running_NP2"]] == 0 and raw[4, col["time_of_day"]] == pytest.approx(60)
    # 06:15 (decision 25): NP2 started at 06:00 and runs
    assert raw[25, col["started_NP2"]] == 1 and raw[25, col["running_NP2"]] == 1
    # 13:00 (decision 52): NP3 ran 12:00–12:59 (the minute before), at 13:15 it is off
    assert raw[52, col["started_NP3"]] == 1 and raw[52, col["running_NP3"]] == 1
    assert raw[53, col["running_NP3"]] == 0
    assert raw[46, col["quality_flag"]] == 0 and raw[47, col["quality_flag"]] == 1  # 11:45
    assert raw[:, col["month"]] == pytest.approx(7.0, abs=1e-5)
    expected = expected_demand_m3h([date])[0] / 60.0
    assert raw[4, col["expected_remaining_demand"]] == pytest.approx(expected[60:].sum(), abs=0.05)
    # the start mask at 13:15: NP2 and NP3 have started, NOP runs
    assert decided.mask[0, 53].tolist() == [True, True, False, False, True]


@pytest.mark.parametrize("version", [2, 3])
def test_the_tracker_gives_the_vectorised_observations_minute_by_minute(version):
    band = (3.3, 9.0) if version == 3 else None
    config = DecisionConfig(version=version, band_m=band)
    rng = np.random.default_rng(4)
    dates = [pd.Timestamp("2019-03-04"), pd.Timestamp("2019-12-25")]
    level = 3.0 + 6.0 * rng.random((2, STEPS))
    demand = generate_demand("2019-03-04", 1, seed=1)["demand_m3h"].to_numpy()[None].repeat(2, 0)
    action = np.repeat(rng.integers(0, 5, (2, 96)), 15, axis=1)
    previous = np.array([0, 3])
    decided = day_decisions(dates, level, demand, action, previous, config)
    stacks = decided.observations[:, decided.stack_index(config.stack)]  # (2, 96, 4, F)
    tracker = DecisionTracker(config)
    tracker.start_days(dates)
    before = previous.copy()
    for t in range(STEPS):
        tracker.observe(level[:, t], demand[:, t], before, np.full(2, t))
        if t % 15 == 0:
            assert tracker.is_decision().all()
            np.testing.assert_array_equal(tracker.stack(), stacks[:, t // 15])
            np.testing.assert_array_equal(tracker.mask(), decided.mask[:, t // 15])
        before = action[:, t]


def test_version_3_observes_the_height_above_and_below_the_band():
    config = DecisionConfig(version=3, band_m=(3.3, 9.0))
    assert config.n_features == 18
    assert config.feature_names[-2:] == ("above_band", "below_band")
    level, demand, action = _day({})
    level[:] = 6.0
    level[0:15] = 9.4  # decision 0: 0.4 m above the band's top
    level[15:30] = 3.0  # decision 1: 0.3 m below its bottom
    level[30:45] = 11.0  # decision 2: 2 m above, clipped at 1 m
    date = pd.Timestamp("2019-07-01")
    decided = day_decisions([date], level[None], demand[None], action[None], [0], config)
    obs = decided.observations[0]
    np.testing.assert_allclose(obs[:4, -2], [0.4, 0.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(obs[:4, -1], [0.0, 0.3, 0.0, 0.0], atol=1e-6)
    # the first 16 features are version 2's
    plain = day_decisions([date], level[None], demand[None], action[None], [0], DecisionConfig())
    np.testing.assert_array_equal(obs[:, :16], plain.observations[0])
    again = DecisionConfig.from_dict(config.to_dict())
    assert again == config and again.band_m == (3.3, 9.0)
    above = DecisionConfig(version=3, band_m=(3.3, 9.0), band_sides=("above",))
    assert above.n_features == 17 and above.feature_names[-1] == "above_band"
    top = day_decisions([date], level[None], demand[None], action[None], [0], above)
    np.testing.assert_array_equal(top.observations[0], obs[:, :17])
    assert DecisionConfig.from_dict(above.to_dict()) == above


def test_bad_decision_intervals_are_refused():
    with pytest.raises(InputError, match="--decision-minutes 7: it must divide the day"):
        DecisionConfig(decision_minutes=7)
    with pytest.raises(InputError, match="observation version 1: this pumpsched reads versions 2"):
        DecisionConfig.from_dict({**DecisionConfig().to_dict(), "version": 1})
    with pytest.raises(InputError, match="observation version 4"):
        DecisionConfig(version=4)
    with pytest.raises(InputError, match="version 3 observes the band: give band_m"):
        DecisionConfig(version=3)
    with pytest.raises(InputError, match="band_sides \\('top',\\): give one or both of above"):
        DecisionConfig(version=3, band_m=(3.3, 9.0), band_sides=("top",))
    with pytest.raises(InputError, match=r"band_m is \(9.0, 3.3\)"):
        DecisionConfig(version=3, band_m=(9.0, 3.3))


def _objective(**changes):
    return ObjectiveConfig(**{**REFILL, **changes})


def test_the_objective_reward_worked_out_by_hand():
    config = _objective()
    energy = np.zeros((1, STEPS))
    energy[0, 10] = 60.0  # one reward unit
    level = np.full((1, STEPS), 4.8)  # quality met (below 5 m) all day
    end = level.copy()
    level[0, 100:102] = end[0, 100:102] = 3.2  # two minutes in the band's margin
    level[0, 200] = end[0, 200] = 2.9  # one minute below safety: band and violation
    end[0, -1] = 4.0  # ends 1 m below the recorded 5 m
    action = np.zeros((1, STEPS), dtype=np.int64)
    r = objective_rewards(energy, level, end, action, [0], [5.0], config)
    assert r[0, 10] == pytest.approx(-1.0)
    assert r[0, 100] == r[0, 101] == pytest.approx(-1.0)
    assert r[0, 200] == pytest.approx(-2.0)
    # the stored water: −(5 − 4) m · 1,600 m² · 0.2 kWh/m³ / 60 kWh
    assert r[0, -1] == pytest.approx(-(1.0 * config.tank_area_m2 * 0.2) / 60.0)
    assert r.sum() == pytest.approx(-1 - 2 - 2 - 1600 * 0.2 / 60, rel=1e-4)


def test_missing_quality_and_overflow_are_penalised():
    config = _objective()
    level = np.full((1, STEPS), 6.0)
    level[0, 50] = 10.0  # at the maximum: overflow (logged data, no flags)
    r = objective_rewards(
        np.zeros((1, STEPS)), level, level, np.zeros((1, STEPS), dtype=int), [0], [6.0], config
    )
    assert r[0, 50] == pytest.approx(-2.0)
    assert r[0, -1] == pytest.approx(-config.quality_penalty)


def test_a_lower_band_top_penalises_the_minutes_above_it():
    level = np.full((1, STEPS), 4.8)
    level[0, 30:33] = 8.7  # three minutes between 8.5 and 9.0 m
    args = (np.zeros((1, STEPS)), level, level, np.zeros((1, STEPS), dtype=int), [0], [4.8])
    lowered = _objective(**ObjectiveConfig.band_margins(3.3, 8.5, 10.0))
    assert lowered.band_m == pytest.approx((3.3, 8.5))
    assert objective_rewards(*args, lowered)[0, 30:33].tolist() == pytest.approx([-1.0] * 3)
    assert objective_rewards(*args, _objective())[0, 30:33].tolist() == [0.0] * 3


def test_a_band_outside_the_limits_is_refused():
    with pytest.raises(InputError, match=r"band 2.5,8 m: give LOW,HIGH with 3 m"):
        ObjectiveConfig.band_margins(2.5, 8.0, 10.0)
    with pytest.raises(InputError, match=r"LOW < HIGH <= 10 m"):
        ObjectiveConfig.band_margins(6.0, 5.0, 10.0)
    with pytest.raises(InputError, match=r"band \[9, 8\] m is empty"):
        _objective(low_margin_m=6.0, high_margin_m=2.0)


def test_the_cost_reward_needs_a_tariff():
    with pytest.raises(InputError, match="needs a tariff"):
        _objective(kind="cost")
    with pytest.raises(InputError, match="refill table"):
        ObjectiveConfig()


def _runs(days: int = 2) -> DayRuns:
    rng = np.random.default_rng(0)
    action = np.repeat(rng.integers(0, 5, (days, 96)), 15, axis=1)
    level = np.full((days, STEPS), 5.5)
    level[:, 600:] = 4.5
    return DayRuns(
        dates=pd.date_range("2019-05-06", periods=days),
        level_m=level,
        level_end_m=level.copy(),
        demand_m3h=np.full((days, STEPS), 900.0),
        energy_kwh=np.where(action > 0, 4.0, 0.0),
        action=action,
        previous_action=np.zeros(days, dtype=np.int64),
        recorded_end_level_m=np.full(days, 4.5),
        split=np.zeros(days, dtype=np.int8),
    )


def test_semi_mdp_transitions_sum_the_minutes_of_each_decision():
    config, objective = DecisionConfig(), _objective()
    runs = _runs()
    t = decision_transitions([("operators", runs)], config, objective)
    assert len(t) == 192 and t.sources == ("operators",) and t.done.sum() == 2
    minute = objective_rewards(
        runs.energy_kwh, runs.level_m, runs.level_end_m, runs.action, runs.previous_action,
        runs.recorded_end_level_m, objective,
    )  # fmt: skip
    np.testing.assert_allclose(t.reward, minute.reshape(2, 96, 15).sum(axis=2).reshape(-1),
                               rtol=1e-6)  # fmt: skip
    assert t.action[:96].tolist() == runs.action[0, ::15].tolist()
    assert (t.discount[~t.done] == 1.0).all() and (t.discount[t.done] == 0.0).all()
    # the next state of a decision is the next decision's stack
    np.testing.assert_array_equal(t.next_stack_index[:95], t.stack_index[1:96])
    returns = monte_carlo_returns(t)
    assert returns[0] == pytest.approx(minute[0].sum(), rel=1e-5)
    assert returns[96] == pytest.approx(minute[1].sum(), rel=1e-5)


def test_n_step_returns_stop_at_midnight():
    t = decision_transitions([("operators", _runs())], DecisionConfig(), _objective())
    three = n_step(t, 3)
    r = t.reward.astype(np.float64)
    assert three.reward[0] == pytest.approx(r[0] + r[1] + r[2], rel=1e-6)
    assert three.next_stack_index[0].tolist() == t.next_stack_index[2].tolist()
    assert three.reward[94] == pytest.approx(r[94] + r[95], rel=1e-6)  # the day ends first
    assert three.done[93] and not three.done[92] and three.discount[93] == 0.0
    with pytest.raises(InputError, match="--n-step 0"):
        n_step(t, 0)


def test_decision_transitions_save_load_and_select(tmp_path):
    t = decision_transitions(
        [("operators", _runs()), ("perturbed", _runs(3))], DecisionConfig(), _objective()
    )
    (tmp_path / "manifest.json").write_text('{"sha256": "abc"}')
    t.save(tmp_path)
    back = Transitions.load(tmp_path, "energy")
    assert back.is_decision and back.sources == ("operators", "perturbed")
    assert back.source_rows() == {"operators": 192, "perturbed": 288}
    np.testing.assert_array_equal(back.next_mask, t.next_mask)
    part = back.select(back.source_mask(["perturbed"]))
    assert len(part) == 288 and part.stack_index.max() < 288
    np.testing.assert_array_equal(part.obs(np.arange(5)), back.obs(192 + np.arange(5)))
    with pytest.raises(InputError, match="not simil"):
        back.source_mask(["simil"])
