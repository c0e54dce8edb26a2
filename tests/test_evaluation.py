"""The evaluation protocol: the record replayed gives back its energy, the stored-water
correction and the tariff cost worked out by hand, mass balance per day, the counts, and
bad requests refused."""

from __future__ import annotations

import numpy as np
import pytest

from policies.evaluation import RECORDED, EvalConfig, evaluate
from policies.learners import make_learner
from policies.operator_policy import OperatorPolicy
from policies.pump_model import pump_model
from simulator.errors import InputError

DAYS = 3
STEPS = 1440
#: The 28-day fixture lies in its first year: the train split.
TRAIN = EvalConfig(split="train")


@pytest.fixture(scope="module")
def recorded(generated):
    return evaluate(RECORDED, generated, TRAIN, days=range(DAYS))


def test_the_record_replayed_gives_back_the_recorded_energy(recorded):
    totals = recorded.totals()
    assert totals["policy"] == "recorded" and totals["days"] == DAYS
    assert abs(totals["raw_energy_vs_recorded_pct"]) < 1.0  # docs/evaluation.md: within 1 %
    assert abs(totals["energy_vs_recorded_pct"]) < 1.0
    days = recorded.days
    np.testing.assert_allclose(days["energy_kwh"], days["recorded_energy_kwh"], rtol=0.01)
    # the operators kept the limits on these days; one pump at a time by construction
    assert totals["violating_days"] == 0 and totals["minutes_two_pumps"] == 0.0
    assert sum(totals["action_shares_pct"].values()) == pytest.approx(100.0)


def test_each_day_balances_water_and_counts_what_the_record_shows(generated, recorded):
    model = pump_model()
    frame = generated.frame
    for i, row in recorded.days.iterrows():
        day = frame.iloc[i * STEPS : (i + 1) * STEPS]
        consumed_m3 = day["demand_m3h"].sum() / 60.0
        stored_m3 = (row["end_level_m"] - row["start_level_m"]) * model.tank_area_m2
        assert row["pumped_m3"] - consumed_m3 == pytest.approx(stored_m3, abs=1e-3 * consumed_m3)
        shares = day["pump"].value_counts(normalize=True) * 100
        for action, share in shares.items():
            assert row[f"share_{action}"] == pytest.approx(share)
        assert row["kwh_per_m3"] == pytest.approx(row["energy_kwh"] / row["pumped_m3"])
        assert row["recorded_end_level_m"] == frame["tank_level_m"].iloc[(i + 1) * STEPS]


def test_stored_water_correction_by_hand(generated):
    """Never pumping costs nothing raw; corrected, it pays for refilling what it used."""
    nop = np.zeros((DAYS, STEPS), dtype=np.int64)
    ev = evaluate(nop, generated, TRAIN, days=range(DAYS), name="never")
    model = pump_model()
    d = ev.days
    assert ev.name == "never" and (d["energy_kwh"] == 0.0).all() and (d["pumped_m3"] == 0).all()
    e_star = model.cheapest_specific_energy_kwh_m3(d["end_level_m"].to_numpy())
    delta_v = (d["recorded_end_level_m"] - d["end_level_m"]) * model.tank_area_m2
    np.testing.assert_allclose(d["stored_water_m3"], delta_v)
    np.testing.assert_allclose(d["corrected_energy_kwh"], delta_v * e_star)
    assert (d["stored_water_m3"] > 0).all()  # it ends far below the operators
    # the cheapest refill (kWh/m³) is at most what any pump costs at that level
    assert (d["refill_kwh_per_m3"] <= model.specific_energy_kwh_m3(d["end_level_m"]).min(0)).all()
    assert ev.totals()["violating_days"] == DAYS  # the tank runs below 3 m every day
    assert (d["minutes_below_safety"] > 0).all()
    assert ev.totals()["action_shares_pct"]["NOP"] == 100.0


def test_tariff_cost_by_hand(generated):
    """NP2 from 03:00 to 04:00 only: the cost is that hour's energy at that hour's price."""
    schedule = np.zeros((1, STEPS), dtype=np.int64)
    schedule[0, 180:240] = 2
    prices = tuple(0.10 + 0.01 * h for h in range(24))
    ev = evaluate(schedule, generated, EvalConfig(split="train", tariff=prices), days=[0])
    row = ev.days.iloc[0]
    assert row["energy_kwh"] > 0
    assert row["cost_eur"] == pytest.approx(row["energy_kwh"] * prices[3], rel=1e-9)
    correction = row["corrected_energy_kwh"] - row["energy_kwh"]
    assert row["corrected_cost_eur"] == pytest.approx(row["cost_eur"] + correction * 0.10)
    assert row["pump_starts"] == 1 and row["starts_NP2"] == 1 and row["switches"] == 2


def test_a_learned_policy_is_run_batched(generated):
    learner = make_learner("rem", seed=0, network={"lstm_hidden": 8, "hidden": (8,)})
    calls = []

    def policy(obs):
        calls.append(obs.shape)
        return learner.act(obs)

    ev = evaluate(policy, generated, TRAIN, days=[0, 1])
    assert len(calls) == STEPS and set(calls) == {(2, 4, 10)}  # one batched call a minute
    assert len(ev.days) == 2 and ev.days["date"].tolist() == ["2019-04-01", "2019-04-02"]
    assert ev.actions.shape == ev.levels_m.shape == (2, STEPS)
    np.testing.assert_array_equal(ev.levels_m[:, -1], ev.days["end_level_m"])
    shares = [(ev.actions == a).mean(axis=1) * 100 for a in range(5)]
    np.testing.assert_allclose(np.array(shares).T, ev.days.filter(like="share_").to_numpy())


def test_bad_requests_are_refused(generated):
    with pytest.raises(InputError, match="tariff"):
        EvalConfig(tariff=(0.1,) * 23)
    with pytest.raises(InputError, match="tariff"):
        EvalConfig(tariff=(float("nan"),) * 24)
    with pytest.raises(InputError, match="schedule has shape"):
        evaluate(np.zeros((2, 10), dtype=np.int64), generated, TRAIN, days=[0, 1])
    with pytest.raises(InputError, match="expected 'recorded'"):
        evaluate("operators", generated, TRAIN, days=[0])
    with pytest.raises(InputError, match="out of range"):
        evaluate(RECORDED, generated, TRAIN, days=[99])
    with pytest.raises(InputError, match="policy gave actions"):
        evaluate(lambda obs: np.full(len(obs), 7), generated, TRAIN, days=[0])
    with pytest.raises(InputError, match="no complete operating day"):
        evaluate(RECORDED, generated)  # the fixture has no evaluation year


def test_the_operator_emulation_as_a_policy_keeps_the_limits_like_the_record(generated):
    """On generated data the record is the emulation plus sensor noise: the same habits,
    so close energy, the limits kept, and NP2 running once a day."""
    policy = OperatorPolicy(seed=5)
    ev = evaluate(policy, generated, TRAIN, days=range(DAYS), name="operator")
    totals = ev.totals()
    assert totals["violating_days"] == 0 and totals["minutes_two_pumps"] == 0.0
    assert abs(totals["raw_energy_vs_recorded_pct"]) < 10.0
    assert (ev.days["starts_NP2"] >= 1).all()
    with pytest.raises(InputError, match="start_days"):
        OperatorPolicy()(np.zeros((2, 4, 10), dtype=np.float32))
