"""The shortcuts of the recommendation path give the numbers of the long way, bit for bit:
the expected demand from the day's cached profile, the decision tracker's cached
remaining demand, the agent's single forward pass, and the shield's verdict that looks at
the proposal before the whole table. (The answers end to end:
test_recommendation_answers.py.)"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

from policies.decision_policy import DecisionAgent
from policies.learners import make_learner
from policies.planning import expected_demand_m3h
from policies.pump_model import PlantState, pump_model
from policies.shield import ShieldConfig, _cheapest, _fresh, _outlook, _window, shield_verdict
from simulator.decisions import (
    DecisionConfig,
    DecisionTracker,
    _remaining_m3,
    _remaining_of_day,
)
from simulator.demand import DemandConfig, default_demand_m3h
from simulator.problem import ObservationTracker, ProblemConfig

NETWORK = {"n_features": 16, "stack": 4, "encoder": "mlp", "hidden": (16, 16)}


@pytest.mark.parametrize(
    ("start", "steps", "step"),
    [
        ("2024-07-15T00:00", 1440, 60),
        ("2024-07-15T10:07", 3000, 60),  # over two midnights
        ("2024-07-15T23:59", 5, 60),
        ("2024-07-15T10:07:30", 100, 60),  # between the step's grid: floored per step
        ("2024-03-01T06:00", 200, 900),
        ("2024-03-01T06:00", 0, 60),
        ("2024-03-01T06:00", 50, 7),  # 7 s does not divide the day: computed as before
    ],
)
def test_the_expected_demand_is_the_demand_models_at_each_step(start, steps, step):
    when = pd.Timestamp(start)
    times = pd.date_range(when, periods=steps, freq=pd.Timedelta(seconds=step))
    if 86_400 % step:
        with pytest.raises(ValueError, match="does not divide a day"):
            expected_demand_m3h(when, steps, step)
        return
    fast = expected_demand_m3h(when, steps, step)
    assert fast.dtype == np.float64 and fast.flags.writeable
    np.testing.assert_array_equal(fast, default_demand_m3h(times, step, DemandConfig()))


def test_one_days_remaining_demand_is_computed_once_and_read_only():
    day = pd.Timestamp("2024-12-25")
    row = _remaining_of_day(day, 60, DemandConfig())
    assert _remaining_of_day(pd.Timestamp("2024-12-25T00:00"), 60, DemandConfig()) is row
    assert not row.flags.writeable
    np.testing.assert_array_equal(
        row, _remaining_m3(pd.DatetimeIndex([day]), 60, DemandConfig())[0]
    )
    # the tracker gets a copy of its own: a new day it meets overwrites only its copy
    tracker = DecisionTracker()
    tracker.start_days([day])
    tracker._remaining[0, :] = 0.0
    np.testing.assert_array_equal(row, _remaining_of_day(day, 60, DemandConfig()))


def _minute_obs(problem: ProblemConfig, time: pd.Timestamp, level: float, demand: float, pump: int):
    tracker = ObservationTracker(problem)
    tracker.reset(time - pd.Timedelta(minutes=1), np.array([pump]))
    tracker.observe(level, demand)
    tracker.record(pump)
    return tracker.observe(level, demand)[None]


@pytest.mark.parametrize("algo", ["rem", "bcq"])
def test_the_agents_single_pass_gives_the_call_and_the_q_values_of_two(algo):
    learner = make_learner(algo, seed=2, network=NETWORK)
    problem, decision = ProblemConfig(), DecisionConfig()
    agent = DecisionAgent(learner, decision, problem)
    cases = itertools.product(["2024-01-15T00:15", "2024-07-15T10:07", "2024-12-31T23:59"],
                              [3.2, 6.0, 9.7], [0, 2, 4])  # fmt: skip
    for time, level, pump in cases:
        when = pd.Timestamp(time)
        obs = _minute_obs(problem, when, level, 1100.0, pump)
        started = [False, True, False, pump == 4]
        one, two = agent.fresh(), agent.fresh()
        for a in (one, two):
            a.resume(when, pump, started, 9_000.0, level < 5.0)
        actions, q = one.scored(obs)
        held = two(obs)
        expected_q, _ = two.q_values()
        assert actions.tolist() == held.tolist() and one.decisions.tolist() == [1]
        np.testing.assert_array_equal(q, expected_q)


def _long_verdict(state: PlantState, proposed: int, demand: np.ndarray) -> dict[str, object]:
    """The verdict as it was computed before: the whole table, then the choice."""
    model, config = pump_model(), ShieldConfig()
    checked = state.checked(model)
    window = _window(demand, round(config.lookahead_minutes * 60 / model.step_seconds))[None, :]
    fresh = _fresh(model, np.array([checked.used_mask]), np.array([checked.previous]))
    outlook = _outlook(model, np.array([checked.level_m]), window, fresh, config)
    safe = bool(outlook.safe[0, proposed])
    chosen = proposed if safe else int(_cheapest(outlook, fresh)[0])
    return {
        "action": model.actions[chosen], "safe": safe,
        "proposed_min_level_m": float(outlook.low_m[0, proposed]),
        "proposed_max_level_m": float(outlook.high_m[0, proposed]),
        "action_min_level_m": float(outlook.low_m[0, chosen]),
        "action_max_level_m": float(outlook.high_m[0, chosen]),
    }  # fmt: skip


def test_the_shields_verdict_is_the_whole_tables():
    model = pump_model()
    seen = set()
    for level, demand, running, proposed in itertools.product(
        [3.05, 3.4, 5.0, 8.0, 9.85], [300.0, 1200.0, 2100.0], ["NOP", "NP2"], range(5)
    ):
        state = PlantState(pd.Timestamp("2024-07-15T12:00"), level, running, ("NP3",), False)
        ahead = np.full(60, demand)
        verdict = shield_verdict(state, proposed, ahead, model=model).as_dict()
        assert {k: verdict[k] for k in _long_verdict(state, proposed, ahead)} == _long_verdict(
            state, proposed, ahead
        )
        seen.add(verdict["safe"])
    assert seen == {True, False}
