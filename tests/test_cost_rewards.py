"""Rewards that price the power by a tariff: worked out by hand, bit-identical between the
array and the step path, unchanged under a flat tariff, and kept through a round trip."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from simulator.errors import InputError
from simulator.problem import ActionContext
from simulator.rewards import RewardConfig, reward, step_reward
from simulator.tariff import Tariff

#: A Monday: 05:00 is off-peak, 12:00 peak under the default time-of-use tariff.
TIMES = pd.DatetimeIndex(["2024-06-03 05:00", "2024-06-03 12:00"])
STEP = {
    "action": [2, 2], "previous_action": [2, 2], "runtime_steps": [10, 10],
    "ran_today": [True, True], "quality_met": [True, True], "flow_m3h": [1200.0, 1200.0],
    "power_kw": [228.0, 228.0], "level_end_m": [6.0, 6.0],
}  # fmt: skip


def test_the_energy_term_weighs_power_by_the_relative_price_by_hand():
    tou = Tariff.default_time_of_use()
    config = RewardConfig(tariff=tou)
    # the default week: 5 days × 16 h at 0.32, the rest at 0.20 €/kWh
    mean = (5 * 16 * 0.32 + (168 - 80) * 0.20) / 168
    assert config.tariff_mean_eur_kwh == pytest.approx(mean)
    factors = config.price_factors(TIMES)
    np.testing.assert_allclose(factors, [0.20 / mean, 0.32 / mean])
    r = reward("pi2", **STEP, config=config, price_factor=factors)
    kwn = 228.0 / 400.0
    rest = -np.log(10 + 1.0)  # P = 10 steps, ω = 1 (going on with the running pump)
    np.testing.assert_allclose(r, -np.exp(-1.0 / (kwn * factors)) + rest)
    assert r[1] < r[0]  # the same pumping costs more reward at the day rate


def test_a_flat_tariff_changes_nothing_and_the_step_path_matches_bit_for_bit():
    flat = RewardConfig(tariff=Tariff.flat(0.25))
    factors = flat.price_factors(TIMES)
    assert (factors == 1.0).all()
    for kind in ("pi1", "pi2"):
        plain = reward(kind, **STEP)
        assert (reward(kind, **STEP, config=flat, price_factor=factors) == plain).all()
        tou = RewardConfig(tariff=Tariff.default_time_of_use())
        priced = reward(kind, **STEP, config=tou, price_factor=tou.price_factors(TIMES))
        context = ActionContext(2, 2, 10, True, True)
        for i, f in enumerate(tou.price_factors(TIMES)):
            one = step_reward(kind, context, 1200.0, 228.0, 6.0, None, tou, float(f))
            assert one == priced[i]


def test_the_tariff_survives_a_round_trip_and_a_free_tariff_is_refused():
    config = RewardConfig(tariff=Tariff.default_time_of_use())
    again = RewardConfig.from_dict(config.to_dict())
    assert again.to_dict() == config.to_dict()
    np.testing.assert_array_equal(again.price_factors(TIMES), config.price_factors(TIMES))
    with pytest.raises(InputError, match="mean price must be above 0"):
        RewardConfig(tariff=Tariff.flat(0.0))
