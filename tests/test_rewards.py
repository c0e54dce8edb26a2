"""Π1 and Π2, step by step by hand (docs/engine.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simulator.errors import InputError
from simulator.problem import ActionContext
from simulator.rewards import (
    REWARD_KINDS,
    RewardConfig,
    constraint_weight,
    reward,
    step_reward,
)

NOP, NP1, NP2 = 0, 1, 2
# NP2 at 5 m (reference): 1,277 m³/h and 229 kW, normalised by 2,000 m³/h and 400 kW.
Q_NP2, KW_NP2 = 1277.0, 229.0
PI1_NP2 = math.exp(1.0 / (-(Q_NP2 / 2000.0) / (KW_NP2 / 400.0)))
PI2_NP2 = -math.exp(-1.0 / (KW_NP2 / 400.0))
REL = 1e-12


def one(
    kind,
    *,
    action=NOP,
    previous=NOP,
    runtime=0,
    ran_today=False,
    quality_met=True,
    flow=0.0,
    power=0.0,
    level_end=6.0,
    overflow=None,
    config=None,
):
    context = ActionContext(action, previous, runtime, ran_today, quality_met)
    return step_reward(kind, context, flow, power, level_end, overflow, config)


def test_defaults_are_the_papers():
    config = RewardConfig()
    assert (config.psi, config.omega_repeat, config.omega) == (10.0, 30.0, 1.0)
    assert (config.flow_bound_m3h, config.power_bound_kw) == (2000.0, 400.0)
    assert (config.safety_level_m, config.shortage_level_m, config.quality_level_m) == (3, 4, 5)
    assert config.max_level_m - config.overflow_margin_m == pytest.approx(9.98)
    assert REWARD_KINDS == ("pi1", "pi2")


def test_energy_term_of_a_pump_step_under_both_rewards():
    assert math.isclose(PI1_NP2, math.exp(-0.5725 / 0.6385), rel_tol=REL)
    assert math.isclose(PI1_NP2, 0.407941, rel_tol=1e-5)
    assert math.isclose(PI2_NP2, -0.174344, rel_tol=1e-5)
    # NP2 keeps running (no switch), 200 steps of NP2 in the last 24 h: ω = 1.
    common = {"action": NP2, "previous": NP2, "runtime": 200, "ran_today": True}
    common |= {"flow": Q_NP2, "power": KW_NP2}
    assert one("pi1", **common) == pytest.approx(PI1_NP2 + math.log(1 / 201), rel=REL)
    assert one("pi2", **common) == pytest.approx(PI2_NP2 + math.log(1 / 201), rel=REL)


def test_switch_to_a_pump_that_already_ran_today():
    # NOP → NP2, NP2 ran this morning and 150 steps in the last 24 h: ω = 30.
    common = {"action": NP2, "previous": NOP, "runtime": 150, "ran_today": True}
    common |= {"flow": Q_NP2, "power": KW_NP2}
    assert one("pi1", **common) == pytest.approx(PI1_NP2 + math.log(1 / 180), rel=REL)
    assert one("pi2", **common) == pytest.approx(PI2_NP2 + math.log(1 / 180), rel=REL)
    # The same switch to a pump not yet used today: ω = 1.
    common["ran_today"] = False
    assert one("pi1", **common) == pytest.approx(PI1_NP2 + math.log(1 / 151), rel=REL)
    # Switching pump to pump counts too (NP1 → NP2).
    common |= {"previous": NP1, "ran_today": True}
    assert one("pi1", **common) == pytest.approx(PI1_NP2 + math.log(1 / 180), rel=REL)


def test_nop_accumulates_under_pi2_only():
    # 300 NOP steps in the window: Π1 ignores them, Π2 pays log(1 / (300 + 1)).
    assert one("pi1", runtime=300) == 0.0
    assert one("pi2", runtime=300) == pytest.approx(math.log(1 / 301), rel=REL)
    # NOP never gets ω = 30, even after a pump ran today.
    assert one("pi2", previous=NP2, runtime=300, ran_today=True) == pytest.approx(
        math.log(1 / 301), rel=REL
    )


def test_overflow_step():
    assert one("pi1", level_end=9.99) == pytest.approx(-10.0, rel=REL)  # ≥ 10 − 0.02 m
    assert one("pi1", level_end=9.97) == 0.0
    # A simulation's own flag decides when given.
    assert one("pi1", level_end=9.9, overflow=True) == pytest.approx(-10.0, rel=REL)
    assert one("pi1", level_end=9.99, overflow=False) == 0.0
    pump = {"action": NP2, "previous": NP2, "runtime": 59, "flow": Q_NP2, "power": KW_NP2}
    assert one("pi2", level_end=10.0, **pump) == pytest.approx(
        PI2_NP2 - 10.0 + math.log(1 / 60), rel=REL
    )


def test_near_shortage_and_below_safety():
    # Boundary at 3 + 1 m: B = (4 − 3.4) / 1 = 0.6 → −6.
    assert one("pi1", level_end=3.4) == pytest.approx(-6.0, rel=1e-9)
    assert one("pi1", level_end=3.9) == pytest.approx(-1.0, rel=1e-9)
    assert one("pi1", level_end=4.0) == 0.0
    # Below the 3 m safety level B is capped at 1.
    assert one("pi1", level_end=2.5) == pytest.approx(-10.0, rel=REL)
    assert one("pi1", level_end=0.0) == pytest.approx(-10.0, rel=REL)
    # A larger margin normalises by it: (3 + 2 − 3.4) / 2 = 0.8.
    wide = RewardConfig(shortage_margin_m=2.0)
    assert one("pi1", level_end=3.4, config=wide) == pytest.approx(-8.0, rel=1e-9)


def test_quality_reached_step_is_a_bonus_once():
    # Step end below 5 m while no step-start level of the day was: B = −1 → +10.
    assert one("pi1", level_end=4.99, quality_met=False) == pytest.approx(10.0, rel=REL)
    assert one("pi2", level_end=4.5, quality_met=False, runtime=10) == pytest.approx(
        10.0 + math.log(1 / 11), rel=REL
    )
    # Already met today (a start level was below 5 m): no bonus.
    assert one("pi1", level_end=4.99, quality_met=True) == 0.0
    assert one("pi1", level_end=5.0, quality_met=False) == 0.0
    # Shortage takes precedence over the bonus.
    assert one("pi1", level_end=3.5, quality_met=False) == pytest.approx(-5.0, rel=1e-9)


def test_degenerate_pump_readings_give_the_limits():
    # A pump that delivers nothing: exp(−kWn/Qn) → 0; one that draws nothing: −exp(−1/kWn) → 0.
    assert one("pi1", action=NP2, previous=NP2, flow=0.0, power=KW_NP2) == 0.0
    assert one("pi2", action=NP2, previous=NP2, flow=Q_NP2, power=0.0) == 0.0


def test_runtime_unit_is_configuration():
    hours = RewardConfig(runtime_unit=1 / 60)  # P in hours
    assert one("pi2", runtime=120, config=hours) == pytest.approx(math.log(1 / 3), rel=REL)
    pi1_too = RewardConfig(nop_accumulates=("pi1", "pi2"))
    assert one("pi1", runtime=120, config=pi1_too) == pytest.approx(math.log(1 / 121), rel=REL)


def test_vectorised_and_step_forms_agree_exactly():
    rng = np.random.default_rng(3)
    n = 2000
    arrays = {
        "action": rng.integers(0, 5, n),
        "previous_action": rng.integers(0, 5, n),
        "runtime_steps": rng.integers(0, 1441, n),
        "ran_today": rng.random(n) < 0.5,
        "quality_met": rng.random(n) < 0.5,
        "flow_m3h": rng.uniform(0, 1850, n),
        "power_kw": rng.uniform(0, 330, n),
        "level_end_m": rng.uniform(0, 10, n),
    }
    # Edge cases: no flow, no power, levels on the overflow and shortage boundaries.
    arrays["flow_m3h"][::7] = 0.0
    arrays["power_kw"][::11] = 0.0
    arrays["level_end_m"][::13] = 9.98
    arrays["level_end_m"][::17] = 4.0
    arrays["level_end_m"][::19] = 5.0
    flags = rng.random(n) < 0.1
    for kind, overflow in [(k, o) for k in REWARD_KINDS for o in (None, flags)]:
        many = reward(kind, **arrays, overflow=overflow)
        single = [
            step_reward(
                kind,
                ActionContext(
                    int(arrays["action"][i]),
                    int(arrays["previous_action"][i]),
                    int(arrays["runtime_steps"][i]),
                    bool(arrays["ran_today"][i]),
                    bool(arrays["quality_met"][i]),
                ),
                float(arrays["flow_m3h"][i]),
                float(arrays["power_kw"][i]),
                float(arrays["level_end_m"][i]),
                None if overflow is None else bool(overflow[i]),
            )
            for i in range(n)
        ]
        assert many.dtype == np.float64
        assert np.array_equal(many, np.array(single))


def test_constraint_weight_precedence():
    level = np.array([9.99, 3.4, 2.0, 4.5, 4.5, 6.0])
    quality = np.array([False, False, False, False, True, False])
    weight = constraint_weight(level, quality, None, RewardConfig())
    np.testing.assert_allclose(weight, [1.0, 0.6, 1.0, -1.0, 0.0, 0.0], rtol=1e-12)


def test_bad_input_names_the_problem():
    with pytest.raises(InputError, match="unknown reward kind 'pi3'"):
        one("pi3")
    with pytest.raises(InputError, match="flow_m3h=nan"):
        one("pi1", action=NP2, flow=float("nan"))
    with pytest.raises(InputError, match="power_kw has 1 values for 2 steps"):
        reward(
            "pi1",
            action=[0, 0],
            previous_action=[0, 0],
            runtime_steps=[0, 0],
            ran_today=[False, False],
            quality_met=[False, False],
            flow_m3h=[0.0, 0.0],
            power_kw=[0.0],
            level_end_m=[5.0, 5.0],
        )
    with pytest.raises(InputError, match="omega"):
        RewardConfig(omega=0.0)
    with pytest.raises(InputError, match="unknown reward kind"):
        RewardConfig(nop_accumulates=("pi9",))
