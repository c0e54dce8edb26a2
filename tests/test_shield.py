"""The safety shield: verdicts computed by hand, NOP and always-pump policies made safe in the
vectorised rollout, the interventions counted, bad inputs."""

import numpy as np
import pytest

from policies.evaluation import EvalConfig, evaluate, rollout
from policies.optimum import optimum_days, schedule_policy
from policies.pump_model import PlantState, pump_model
from policies.shield import SafetyShield, ShieldConfig, recorded_demand, shield_verdict
from simulator.constraints import OperatingLimits
from simulator.env import EnvConfig
from simulator.errors import InputError
from simulator.problem import ProblemConfig

DAYS = [0, 12, 26]
CONFIG = EnvConfig(split="train")
NOON = "2019-04-01T12:00"
HOLD = ShieldConfig(commit_minutes=45)  # the action held over the whole window


def always(action):
    return lambda obs: np.full(len(obs), action, dtype=np.int64)


class Recorder:
    """A policy wrapper that keeps what it was asked and what it answered."""

    def __init__(self, shield):
        self.shield, self.applied = shield, []

    def __call__(self, obs):
        actions = self.shield(obs)
        self.applied.append(actions.copy())
        return actions


def test_a_safe_action_passes_unchanged():
    verdict = shield_verdict(PlantState(NOON, 5.0), "NP2", 800.0)
    assert verdict.safe and not verdict.intervened and verdict.action == "NP2"
    assert verdict.reason == ""


def test_nop_near_the_safety_level_gets_the_cheapest_safe_pump():
    # 1,200 m³/h + 10 % = 1,320 m³/h: NOP for 5 min costs 1320 · 5/60 / 1600 = 0.06875 m.
    # From 3.3 m that leaves 3.23125 m and then the largest pump (NP1, 1,615 m³/h) lifts
    # the level again: NOP is safe. From 3.1 m it leaves 3.03125 m < 3.05 m: unsafe, and
    # NP4 (168 kW, the least power) for 5 min, then NP1, keeps the level above 3.05 m.
    model = pump_model()
    passes = shield_verdict(PlantState(NOON, 3.3), "NOP", 1200.0)
    assert passes.safe and passes.action == "NOP"
    assert passes.proposed_min_level_m == pytest.approx(3.3 - 0.06875)
    verdict = shield_verdict(PlantState(NOON, 3.1), "NOP", 1200.0)
    assert not verdict.safe and verdict.intervened and verdict.action == "NP4"
    assert verdict.proposed_min_level_m == pytest.approx(3.1 - 0.06875)
    assert "fall to 3.03 m within 45 min even with the largest pump after it" in verdict.reason
    levels, _ = model.integrate(3.1, [4] * 5 + [1] * 40, np.full(45, 1320.0), per_step=True)
    assert verdict.action_min_level_m == pytest.approx(levels.min()) and levels.min() > 3.05


def test_held_over_the_window_the_check_is_stricter():
    # Held 45 min: NOP from 3.3 m falls 1320 · 0.75 / 1600 = 0.61875 m, to 2.68125 m.
    verdict = shield_verdict(PlantState(NOON, 3.3), "NOP", 1200.0, config=HOLD)
    assert not verdict.safe and verdict.action == "NP4"
    assert verdict.proposed_min_level_m == pytest.approx(3.3 - 0.61875, abs=1e-5)  # A ≈ 1,600 m²
    assert "NOP for 45 min would let the level fall to 2.68 m within 45 min (" in verdict.reason
    levels, _ = pump_model().integrate(3.3, 4, np.full(45, 1320.0))
    assert verdict.action_min_level_m == pytest.approx(levels.min()) and levels.min() > 3.05


def test_it_prefers_a_pump_that_has_not_run_today():
    # 1,100 m³/h for 5 min from 3.1 m: 3.043 m, unsafe; NP4 and NP3 would both do.
    fresh = shield_verdict(PlantState(NOON, 3.1, pumps_used_today=("NP4",)), "NOP", 1000.0)
    assert fresh.action == "NP3"  # NP4 would start a second time today
    every = PlantState(NOON, 3.1, pumps_used_today=("NP1", "NP2", "NP3", "NP4"))
    assert shield_verdict(every, "NOP", 1000.0).action == "NP4"  # safety first: a restart
    running = PlantState(NOON, 3.1, previous_action="NP4", pumps_used_today=("NP4",))
    assert shield_verdict(running, "NOP", 1000.0).action == "NP4"  # going on is no restart


def test_a_pump_near_the_top_is_stopped():
    # NP1 (≈1,463 m³/h) against 300 − 10 % for 5 min from 9.85 m: +0.062 m > 9.90 m.
    verdict = shield_verdict(PlantState(NOON, 9.85), "NP1", 300.0)
    assert verdict.action == "NOP" and verdict.intervened  # 0 kW, and safe
    assert verdict.proposed_max_level_m == pytest.approx(
        9.85 + (pump_model().flow_at(9.85, 1) - 270.0) * 5 / 60 / 1600, abs=1e-3
    )
    assert verdict.action_max_level_m == 9.85
    assert "raise the level to 9.91 m within 45 min even with every pump off" in verdict.reason
    assert shield_verdict(PlantState(NOON, 9.5), "NP1", 300.0).safe  # 9.56 m, then off


def test_with_no_safe_action_the_least_unsafe_one():
    verdict = shield_verdict(PlantState(NOON, 3.06), "NOP", 2500.0)  # beyond every pump
    assert verdict.action == "NP1" and not verdict.safe
    assert verdict.action_min_level_m < 3.05


def test_a_forecast_is_used_over_the_window():
    rising = np.concatenate((np.full(10, 300.0), np.full(50, 1800.0)))
    held = shield_verdict(PlantState(NOON, 3.5), "NOP", 300.0, config=HOLD)
    ahead = shield_verdict(PlantState(NOON, 3.5), "NOP", rising, config=HOLD)
    assert held.safe and not ahead.safe
    area = pump_model().tank_area_m2  # π · 45.135² / 4 ≈ 1,600 m²
    assert ahead.proposed_min_level_m == pytest.approx(
        3.5 - 1.1 * (300.0 * 10 + 1800.0 * 35) / 60.0 / area
    )


@pytest.fixture(scope="module")
def nop_unshielded(generated):
    return rollout(always(0), generated, CONFIG, DAYS)


def shielded_nop_run(generated, **shield_options):
    shield = SafetyShield(always(0), **shield_options)
    recorder = Recorder(shield)
    figures = rollout(recorder, generated, CONFIG, DAYS)
    return figures, shield, np.array(recorder.applied)  # applied: (steps, episodes)


@pytest.fixture(scope="module")
def nop_recorded(generated):
    return shielded_nop_run(generated, demand_m3h=recorded_demand(generated, "train", DAYS))


def check_nop_run(figures, shield, applied):
    assert figures.minutes_below_safety == 0 and figures.minutes_overflow == 0
    assert applied.shape == (1440, len(DAYS))
    # every pump minute is an intervention: the policy only ever said NOP
    np.testing.assert_array_equal(shield.interventions, (applied != 0).sum(axis=0))
    assert (shield.interventions > 0).all() and shield.total_interventions > 1000
    assert (shield.rescues >= 1).all() and (shield.stops == 0).all()
    # the rescue latch holds the pump: a few runs a day, not a switch every minute
    switches = (np.diff(applied, axis=0) != 0).sum(axis=0)
    assert (switches <= 8).all()
    assert figures.energy_kwh > 0


def test_the_shield_keeps_an_always_nop_policy_above_3_m(nop_unshielded, nop_recorded):
    assert nop_unshielded.minutes_below_safety > 0  # without it the tank runs empty
    check_nop_run(*nop_recorded)


def test_it_does_so_without_foresight_too(generated):
    no_foresight = ShieldConfig(demand_forecast="persistence")
    check_nop_run(*shielded_nop_run(generated, config=no_foresight))


def test_evaluate_hands_the_shield_the_days_demand(generated, nop_recorded):
    shield = SafetyShield(always(0))  # no demand given: evaluate() calls start_days
    result = evaluate(shield, generated, EvalConfig(split="train"), DAYS, name="NOP+shield")
    assert result.days["minutes_below_safety"].sum() == 0
    np.testing.assert_array_equal(shield.interventions, (result.actions != 0).sum(axis=1))
    _, _, applied = nop_recorded  # the same decisions as with the recorded demand given
    np.testing.assert_array_equal(result.actions, applied.T)


def test_without_settings_it_keeps_the_problems_own_limits(generated):
    stricter = ProblemConfig(limits=OperatingLimits(safety_level_m=4.0))
    shield = SafetyShield(always(0), problem=stricter)
    assert shield.config.limits.safety_level_m == 4.0
    result = evaluate(shield, generated, EvalConfig(split="train"), [0])
    # the window keeps 4 m + the 5 cm margin, so the level never falls below 4 m
    assert result.levels_m.min() >= 4.0 and shield.total_interventions > 0


def test_the_shield_stops_an_always_pumping_policy_before_overflow(generated):
    unshielded = rollout(always(1), generated, CONFIG, DAYS)
    assert unshielded.minutes_overflow > 0
    shield = SafetyShield(always(1), demand_m3h=recorded_demand(generated, "train", DAYS))
    figures = rollout(shield, generated, CONFIG, DAYS)
    assert figures.minutes_overflow == 0 and figures.minutes_below_safety == 0
    assert (shield.stops >= 1).all() and (shield.interventions > 0).all()
    assert figures.energy_kwh < unshielded.energy_kwh


def test_a_policy_that_keeps_the_limits_is_hardly_touched(generated):
    days = optimum_days(generated, "train", DAYS)
    policy = schedule_policy([d.schedule.plan.actions for d in days])
    shield = SafetyShield(policy, demand_m3h=recorded_demand(generated, "train", DAYS))
    figures = rollout(shield, generated, CONFIG, DAYS)
    optimum = sum(d.energy_kwh for d in days)
    assert figures.minutes_below_safety == figures.minutes_overflow == 0
    assert (shield.interventions <= 15).all()  # of 1,440 steps a day
    assert figures.energy_kwh == pytest.approx(optimum, rel=0.01)


def test_bad_inputs_raise_input_errors_naming_the_field():
    with pytest.raises(InputError, match="proposed: unknown pump 'NP9'"):
        shield_verdict(PlantState(NOON, 5.0), "NP9", 800.0)
    with pytest.raises(InputError, match="tank_level_m"):
        shield_verdict(PlantState(NOON, -0.5), "NOP", 800.0)
    with pytest.raises(InputError, match="demand_m3h"):
        shield_verdict(PlantState(NOON, 5.0), "NOP", [800.0, float("nan")])
    with pytest.raises(InputError, match="demand_m3h"):
        shield_verdict(PlantState(NOON, 5.0), "NOP", -1.0)
    with pytest.raises(InputError, match="lookahead_minutes"):
        ShieldConfig(lookahead_minutes=0)
    with pytest.raises(InputError, match="demand_margin"):
        ShieldConfig(demand_margin=1.5)
    with pytest.raises(InputError, match="commit_minutes"):
        ShieldConfig(commit_minutes=60)
    with pytest.raises(InputError, match="demand_forecast"):
        ShieldConfig(demand_forecast="crystal ball")
    shield = SafetyShield(always(0), demand_m3h=np.full((2, 1440), 800.0))
    with pytest.raises(InputError, match="2 days for 3 episodes"):
        shield(np.zeros((3, 4, 10), dtype=np.float32))
