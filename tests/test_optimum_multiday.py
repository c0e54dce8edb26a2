"""The multi-day optimum (``optimum:Nd``): windows of consecutive days solved as one horizon
by the optimum's DP, ending at the recorded level (policies/optimum.py, optimum_windows)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import policies.optimum as optimum_module
from policies.catalog import evaluate_spec, load_policy, optimum_window_days
from policies.evaluation import EvalConfig
from policies.optimum import (
    DayOptimum,
    OptimumConfig,
    WindowOptimum,
    day_windows,
    optimum_days,
    optimum_windows,
)
from simulator.dataset import Dataset
from simulator.env import DayEpisodes
from simulator.errors import InputError
from simulator.problem import ProblemConfig
from simulator.tariff import parse_tariff

DAYS = [2, 3, 4]  # three consecutive days of the fixture's training split
TOU = parse_tariff("tou")


@pytest.fixture(scope="module")
def per_day(generated: Dataset) -> list[DayOptimum]:
    return optimum_days(generated, "train", DAYS, tariff_per_kwh=TOU)


@pytest.fixture(scope="module")
def window(generated: Dataset) -> WindowOptimum:
    (result,) = optimum_windows(generated, "train", DAYS, horizon_days=3, tariff_per_kwh=TOU)
    return result


def test_one_day_windows_are_the_per_day_optimum(generated: Dataset) -> None:
    """H = 1 from all pumps off (as optimum_days starts a day) is the per-day optimum:
    the same schedules and energy, bit for bit."""
    windows = optimum_windows(
        generated, "train", DAYS[:2], horizon_days=1, recorded_running_pump=False
    )
    days = optimum_days(generated, "train", DAYS[:2])
    assert [w.days for w in windows] == [(d,) for d in DAYS[:2]]
    for w, d in zip(windows, days, strict=True):
        np.testing.assert_array_equal(w.schedule.plan.actions, d.schedule.plan.actions)
        assert w.schedule.energy_kwh == d.energy_kwh
        assert w.recorded_end_level_m == d.recorded_end_level_m


def test_a_window_costs_no_more_than_the_days_one_by_one(
    window: WindowOptimum, per_day: list[DayOptimum]
) -> None:
    """The window relaxes the day boundaries, but only up to the DP's discretisation.

    Exactly (levels continuous, runs to the minute): each per-day optimum ends exactly at
    the recorded end level R_d (pumping more costs), which is the next day's recorded start,
    and a pump running at midnight only adds options (going on with it is no start); so the
    per-day schedules chained are a feasible schedule of the window, and the window's
    optimum W* ≤ Σ_d D*_d. The DP's answers are not exact: the days end a few mm above
    R_d (the surplus carried over midnight is billed to neither) and the 2 cm grid and 15-min
    blocks err by ~0.05 % a day (under flat energy, where crossing midnight gains
    nothing, the 3-day window came out 0.003 % above the sum). So the test is W ≤
    Σ D_d · (1 + 0.2 %) in the corrected cost the DP minimises, and under the time-of-use
    tariff, where the night 22–06 h is one cheap stretch only across midnight, the window
    must be clearly cheaper (measured: 3.5 %)."""
    days_cost = sum(d.schedule.cost or 0.0 for d in per_day)
    cost = window.schedule.cost
    assert cost is not None
    assert cost <= days_cost * (1 + 0.002)
    assert cost < days_cost * (1 - 0.01)


def test_the_window_keeps_every_limit_and_the_daily_rules(
    window: WindowOptimum, generated: Dataset
) -> None:
    schedule = window.schedule
    assert schedule.feasible, schedule.violations
    days = schedule.days
    assert len(days) == 3
    assert (days["minutes_below_safety"] == 0).all()
    assert (days["minutes_overflow"] == 0).all()
    assert days["quality_met"].all()  # every day of the window dips below 5 m
    levels = schedule.trace.tank_level_m
    assert levels.min() >= 3.0
    # each pump starts at most once per operating day, counted from the actions: a start
    # is a step whose pump did not run in the step before (before the window: the record)
    actions = np.concatenate(([window.initial_action], schedule.plan.actions))
    starts = (actions[1:] != actions[:-1]) & (actions[1:] > 0)
    per_day = window.steps_per_day
    for d in range(3):
        started = actions[1:][d * per_day : (d + 1) * per_day][
            starts[d * per_day : (d + 1) * per_day]
        ]
        assert np.bincount(started, minlength=5).max() <= 1


def test_the_window_ends_at_the_recorded_level(window: WindowOptimum, generated: Dataset) -> None:
    episodes = DayEpisodes(generated.frame, "train", ProblemConfig())
    recorded = episodes.recorded_end_level(DAYS[-1])
    assert window.recorded_end_level_m == recorded
    end = window.schedule.end_level_m
    assert recorded - 1e-3 <= end <= recorded + OptimumConfig().level_step_m
    assert window.initial_level_m == episodes.initial_level(DAYS[0])


def test_the_evaluation_continues_the_days_and_corrects_once(
    window: WindowOptimum, generated: Dataset
) -> None:
    """``optimum:3d`` as a row of the evaluation: the env replays each day from the
    window's re-simulated 00:00 level, so its energy per day is the window's; the
    stored-water correction is made once, on the window's last day."""
    evaluation, info = evaluate_spec(
        "optimum:3d", generated, EvalConfig(split="train", tariff=TOU), DAYS
    )
    assert evaluation.name == info.name == "optimum:3d"
    d = evaluation.days
    trace = window.schedule.trace
    per_day = trace.energy_kwh.reshape(3, -1).sum(axis=1)
    np.testing.assert_allclose(d["energy_kwh"], per_day, rtol=1e-6)
    starts = [level for level, _ in window.day_starts()]
    np.testing.assert_allclose(d["start_level_m"], starts, atol=1e-9)
    np.testing.assert_allclose(d["end_level_m"].iloc[-1], window.schedule.end_level_m, atol=1e-6)
    assert (d["stored_water_m3"].iloc[:2] == 0).all()
    assert d["stored_water_m3"].iloc[2] != 0
    assert (d["corrected_energy_kwh"].iloc[:2] == d["energy_kwh"].iloc[:2]).all()
    assert int(d["violating"].sum()) == 0
    assert (d[[c for c in d.columns if c.startswith("starts_NP")]] <= 1).all().all()
    np.testing.assert_allclose(d["cost_eur"].sum(), window.schedule.cost, rtol=1e-6)


def test_day_windows_split_at_the_horizon_and_at_gaps() -> None:
    dates = list(pd.date_range("2019-04-01", periods=6, freq="D"))
    dates[4:] = [d + pd.Timedelta(days=1) for d in dates[4:]]  # a missing day before 4
    assert day_windows(dates, range(6), 3) == [[0, 1, 2], [3], [4, 5]]
    assert day_windows(dates, range(6), 7) == [[0, 1, 2, 3], [4, 5]]
    assert day_windows(dates, [2, 1, 0], 7) == [[2], [1], [0]]  # not in order


@pytest.mark.parametrize(
    ("spec", "days"),
    [("optimum:multiday", 7), ("optimum:7d", 7), ("optimum:1d", 1), ("optimum:3d", 3),
     ("optimum", None), ("mpc:flat", None)],
)  # fmt: skip
def test_the_specs(spec: str, days: int | None) -> None:
    assert optimum_window_days(spec) == days


@pytest.mark.parametrize(
    ("spec", "words"),
    [("optimum:0d", "1 to 7 days"), ("optimum:8d", "1 to 7 days"),
     ("optimum:week", "optimum:Nd"), ("optimum:3", "optimum:Nd")],
)  # fmt: skip
def test_bad_specs_are_named(spec: str, words: str) -> None:
    with pytest.raises(InputError, match=words):
        load_policy(spec)


def test_bad_windows_are_refused_before_any_solve(
    generated: Dataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_solve(*args: object, **kwargs: object) -> None:
        raise AssertionError("solved before checking the input")

    monkeypatch.setattr(optimum_module, "_optimum", no_solve)
    with pytest.raises(InputError, match="1 to 7 days"):
        optimum_windows(generated, "train", DAYS, horizon_days=0)
    with pytest.raises(InputError, match="1 to 7 days"):
        optimum_windows(generated, "train", DAYS, horizon_days=8)
    with pytest.raises(InputError, match="whole number"):
        optimum_windows(generated, "train", DAYS, horizon_days=2.5)  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"the period has 3 days, fewer than .* 7 days"):
        optimum_windows(generated, "train", DAYS)
    with pytest.raises(InputError, match="fewer than"):
        evaluate_spec("optimum:multiday", generated, EvalConfig(split="train"), DAYS)
