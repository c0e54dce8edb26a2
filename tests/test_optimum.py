"""The perfect-foresight optimum: hand-computed DP instances, the fixture's days re-simulated
in EPANET against the operators' record, the tariff, a horizon from a state, bad inputs."""

import itertools
import json
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
import pytest
from numpy.typing import NDArray

from policies import optimum
from policies.evaluation import EvalConfig, evaluate, rollout
from policies.optimum import (
    Band,
    DayOptimum,
    OptimumConfig,
    optimum_days,
    optimum_schedule,
    plan_schedule,
    schedule_policy,
)
from policies.pump_model import PlantState, PumpModel, pump_model
from simulator.constraints import daily_constraints, pumps_on_from_actions
from simulator.dataset import Dataset
from simulator.env import DayEpisodes, EnvConfig
from simulator.errors import InputError
from simulator.problem import ProblemConfig

PUMPS = ["NP1", "NP2", "NP3", "NP4"]
DAYS = [0, 3, 6, 9, 12, 18, 27]  # a spread of the fixture's four weeks, the last one included


def hand_model():
    """NOP and one pump of 1,000 m³/h at 100 kW at every level; a tank of 1,000 m²."""
    grid = np.linspace(0.0, 10.0, 11)
    flow = np.vstack((np.zeros(11), np.full(11, 1000.0)))
    power = np.vstack((np.zeros(11), np.full(11, 100.0)))
    return PumpModel(("NOP", "P1"), grid, flow, power, 1000.0, 0.0, 10.0, 60)


def tariff(*first_hours):
    return [*first_hours, *[1.0] * (24 - len(first_hours))]


HOURLY = OptimumConfig(decision_minutes=60, polish_rounds=0)  # the bare DP, by hand


def test_two_blocks_two_actions_hand_computed():
    # Demand 500 m³/h for 2 h from 5 m, end at >= 5 m: the pump must run one of the two
    # hours (+0.5 m, then -0.5 m). Energy 100 kWh either way; at 2 and 1 per kWh the
    # second hour costs 100 against 200: the optimum is [NOP, P1] at cost 100.
    plan = plan_schedule(
        hand_model(),
        PlantState("2019-01-01T00:00", 5.0),
        np.full(120, 500.0),
        tariff_per_kwh=tariff(2.0, 1.0),
        config=HOURLY,
    )
    assert plan.actions.tolist() == [0] * 60 + [1] * 60
    assert plan.energy_kwh == pytest.approx(100.0)
    assert plan.cost == pytest.approx(100.0)
    assert plan.objective == pytest.approx(100.0, abs=1e-2)
    assert plan.level_m[60] == pytest.approx(4.5) and plan.level_m[-1] == pytest.approx(5.0)
    assert plan.feasible and plan.block_edges.tolist() == [0, 60, 120]


def test_each_pump_once_a_day_is_kept():
    # Three hours, 2 pump-hours needed (5 m → 5.5 m); prices 1, 5, 2. Pumping hours 1 and 3
    # would cost 300 but restarts the pump: the best contiguous run is hours 1–2, cost 600.
    demand, state = np.full(180, 500.0), PlantState("2019-01-01T00:00", 5.0)
    plan = plan_schedule(
        hand_model(),
        state,
        demand,
        terminal_level_m=5.5,
        tariff_per_kwh=tariff(1.0, 5.0, 2.0),
        config=HOURLY,
    )
    assert plan.actions[::60].tolist() == [1, 1, 0]
    assert plan.cost == pytest.approx(600.0) and plan.energy_kwh == pytest.approx(200.0)
    # The pump already ran today: nothing can be pumped, 2 m short (5 → 3.5 m).
    used = PlantState("2019-01-01T00:00", 5.0, pumps_used_today=("P1",))
    none = plan_schedule(hand_model(), used, demand, terminal_level_m=5.5, config=HOURLY)
    assert (none.actions == 0).all() and not none.feasible
    assert none.shortfall_m == pytest.approx(2.0)
    # ... unless it is running now: going on with it is no new start. Prices 5, 1, 1:
    # [NOP, P1, P1] (cost 200) would be a restart; it must go on, [P1, P1, NOP] at 600.
    running = PlantState("2019-01-01T00:00", 5.0, previous_action="P1")
    cheap_late = tariff(5.0, 1.0, 1.0)
    go_on = plan_schedule(
        hand_model(), running, demand, terminal_level_m=5.5, tariff_per_kwh=cheap_late,
        config=HOURLY,
    )  # fmt: skip
    fresh = plan_schedule(
        hand_model(), state, demand, terminal_level_m=5.5, tariff_per_kwh=cheap_late,
        config=HOURLY,
    )  # fmt: skip
    assert fresh.actions[::60].tolist() == [0, 1, 1] and fresh.cost == pytest.approx(200.0)
    used_and_running = PlantState("2019-01-01T00:00", 5.0, "P1", ("P1",))
    stuck = plan_schedule(
        hand_model(), used_and_running, demand, terminal_level_m=5.5,
        tariff_per_kwh=cheap_late, config=HOURLY,
    )  # fmt: skip
    assert go_on.actions[::60].tolist() == stuck.actions[::60].tolist() == [1, 1, 0]
    assert stuck.cost == pytest.approx(600.0)


def test_the_quality_condition_binds_at_midnight():
    # 23:00–01:00 from 5.4 m, demand 500 m³/h, end >= 5.0 m. [P1, NOP] (cost 100 at the
    # 23:00 price 1) never goes below 5 m before midnight; [NOP, P1] reaches 4.9 m at
    # midnight and costs 200 at the 00:00 price 2.
    prices = [2.0, *[1.0] * 23]
    demand = np.full(120, 500.0)
    fresh_day = plan_schedule(
        hand_model(), PlantState("2019-01-01T23:00", 5.4), demand, terminal_level_m=5.0,
        tariff_per_kwh=prices, config=HOURLY,
    )  # fmt: skip
    assert fresh_day.actions[::60].tolist() == [0, 1] and fresh_day.cost == pytest.approx(200.0)
    assert fresh_day.level_m[60] == pytest.approx(4.9) and fresh_day.quality_missed_days == 0
    met = PlantState("2019-01-01T23:00", 5.4, quality_met_today=True)
    relaxed = plan_schedule(
        hand_model(), met, demand, terminal_level_m=5.0, tariff_per_kwh=prices, config=HOURLY
    )
    assert relaxed.actions[::60].tolist() == [1, 0] and relaxed.cost == pytest.approx(100.0)


def test_the_polish_trims_a_run_to_the_minute():
    # As above from a fresh day, but the end only needs 4.995 m. Over the 2 h the tank
    # loses 1 m to the demand and gains 1/60 m per pump minute: 5.4 - 1 + m/60 >= 4.995
    # takes m = 36 minutes (35 give 4.983 m), all after midnight (quality before it).
    plan = plan_schedule(
        hand_model(), PlantState("2019-01-01T23:00", 5.4), np.full(120, 500.0),
        terminal_level_m=4.995, tariff_per_kwh=[2.0, *[1.0] * 23],
        config=OptimumConfig(decision_minutes=60),
    )  # fmt: skip
    assert (plan.actions[:60] == 0).all() and (plan.actions == 1).sum() == 36
    assert plan.cost == pytest.approx(36 / 60 * 100 * 2.0)
    assert plan.level_m[-1] == pytest.approx(5.0) and plan.feasible


@pytest.fixture(scope="module")
def days(generated):
    return optimum_days(generated, "train", DAYS)


def test_the_optimum_beats_the_operators_every_day(days):
    assert [d.day for d in days] == DAYS
    for d in days:
        assert d.energy_kwh <= d.recorded_energy_kwh, d.date
        assert d.saving_pct > 2.0  # the operators use NP1 and fill high; the optimum does not
        assert d.corrected_energy_kwh <= d.energy_kwh  # it ends at least as high
        assert d.end_level_m >= d.recorded_end_level_m - 1e-3
        assert d.recorded_gap_pct == pytest.approx(
            100 * (d.recorded_energy_kwh - d.energy_kwh) / d.energy_kwh
        )


def test_the_resimulated_schedule_keeps_every_constraint(days, generated):
    episodes = DayEpisodes(generated.frame, "train", ProblemConfig())
    for d in days:
        trace = d.schedule.trace
        assert d.schedule.feasible and d.schedule.violations == ()
        assert trace.tank_level_m[0] == pytest.approx(episodes.initial_level(d.day))
        np.testing.assert_allclose(trace.demand_m3h, episodes.demand(d.day))
        times = pd.date_range(d.date, periods=1440, freq="min")
        check = daily_constraints(
            times, trace.tank_level_m, pumps_on_from_actions(trace.action, 4), PUMPS, 10.0, 60,
            level_end_m=trace.tank_level_end_m, overflow=trace.overflow,
        )  # fmt: skip
        assert len(check) == 1
        row = check.iloc[0]
        assert row["minutes_below_safety"] == 0 and row["minutes_overflow"] == 0
        assert row["quality_met"] and row["simultaneous_pump_minutes"] == 0
        assert all(row[f"starts_{p}"] <= 1 for p in PUMPS), d.date
        assert trace.tank_level_end_m.min() >= 3.0 and trace.tank_level_end_m.max() < 10.0
        # each pump in one run at most
        runs = [int(b) for a, b in itertools.pairwise([0, *trace.action]) if b != a and b]
        assert len(runs) == len(set(runs)), d.date


def test_the_dp_decides_per_block_and_the_polish_only_trims(generated, days):
    blocky = optimum_days(generated, "train", [DAYS[1]], config=OptimumConfig(polish_rounds=0))
    dp, polished = blocky[0], days[1]
    blocks = dp.schedule.plan.actions.reshape(96, 15)  # 15 min blocks: one action per block
    assert (blocks == blocks[:, :1]).all()
    assert dp.feasible and polished.feasible
    # the local search only removes pump minutes: less energy, a closer end level
    pumped = polished.schedule.plan.actions != 0
    assert not (pumped & (dp.schedule.plan.actions == 0)).any()
    assert polished.energy_kwh <= dp.energy_kwh
    assert polished.end_level_m - polished.recorded_end_level_m <= (
        dp.end_level_m - dp.recorded_end_level_m
    )


def test_the_model_predicts_what_epanet_does(days):
    for d in days:
        plan, trace = d.schedule.plan, d.schedule.trace
        assert np.abs(plan.level_m[1:] - trace.tank_level_end_m).max() < 5e-3  # m
        assert plan.energy_kwh == pytest.approx(trace.energy_kwh.sum(), rel=1e-3)
        assert d.energy_kwh == pytest.approx(trace.energy_kwh.sum())


def test_a_wrong_model_is_caught_by_the_resimulation(generated):
    # A table 2 % optimistic on every pump's flow: the plan looks fine, EPANET disagrees.
    true = pump_model()
    optimistic = PumpModel(
        true.actions, true.level_m, 1.02 * true.flow_m3h, true.power_kw, true.tank_area_m2,
        true.min_level_m, true.max_level_m, true.step_seconds,
    )  # fmt: skip
    day = optimum_days(generated, "train", [3], model=optimistic)[0]
    assert day.schedule.plan.feasible and not day.feasible
    assert day.schedule.attempts == 1 + OptimumConfig().repair_attempts  # margins widened
    assert any("below the terminal level" in v for v in day.schedule.violations)
    assert day.end_level_m < day.recorded_end_level_m - 0.05


def test_the_schedules_replay_in_the_evaluation_rollout(days, generated):
    chosen = days[:2]
    policy = schedule_policy([d.schedule.plan.actions for d in chosen])
    figures = rollout(policy, generated, EnvConfig(split="train"), [d.day for d in chosen])
    assert figures.energy_kwh == pytest.approx(sum(d.energy_kwh for d in chosen), rel=1e-9)
    assert figures.minutes_below_safety == figures.minutes_overflow == 0
    assert figures.quality_missed_days == 0


def test_the_evaluation_scores_the_optimum_as_it_does(days, generated):
    chosen = days[:3]
    schedules = np.stack([d.schedule.plan.actions for d in chosen])
    result = evaluate(
        schedules, generated, EvalConfig(split="train"), [d.day for d in chosen], name="optimum"
    )
    table = result.days
    np.testing.assert_allclose(table["energy_kwh"], [d.energy_kwh for d in chosen], rtol=1e-9)
    np.testing.assert_allclose(
        table["corrected_energy_kwh"], [d.corrected_energy_kwh for d in chosen], rtol=1e-9
    )
    np.testing.assert_allclose(table["end_level_m"], [d.end_level_m for d in chosen])
    assert (table["minutes_below_safety"] == 0).all() and table["quality_met"].all()
    assert (table["energy_vs_recorded_pct"] < 0).all()


def test_a_tariff_moves_the_pumping_to_cheap_hours(generated):
    prices = np.array([0.1] * 6 + [0.3] * 16 + [0.1] * 2)
    plain = optimum_days(generated, "train", [4])[0].schedule
    priced = optimum_days(generated, "train", [4], tariff_per_kwh=prices)[0].schedule
    assert plain.feasible and priced.feasible
    hour = np.asarray(plain.times.hour)
    plain_cost = float((plain.trace.energy_kwh * prices[hour]).sum())
    assert priced.cost is not None and priced.cost < 0.97 * plain_cost
    assert plain.energy_kwh <= priced.energy_kwh + 1e-6
    cheap = prices[hour] < 0.2
    share = priced.trace.energy_kwh[cheap].sum() / priced.energy_kwh
    assert share > plain.trace.energy_kwh[cheap].sum() / plain.energy_kwh


def test_a_horizon_from_a_state_for_the_api(generated):
    frame = generated.frame
    start = pd.Timestamp("2019-04-10T14:07")
    rows = frame[frame["timestamp"] >= start.floor("h")].iloc[: 36 * 60]
    hourly = rows["demand_m3h"].to_numpy().reshape(36, 60).mean(axis=1)
    state = PlantState(start, 6.0, previous_action="NP2", pumps_used_today=("NP3",))
    result = optimum_schedule(state, hourly, demand_step_seconds=3600)
    assert len(result.times) == 36 * 60 and result.times[0] == start
    assert result.plan.block_edges[1] == 8  # 14:07 → 14:15: blocks on the clock
    assert result.feasible, result.violations
    assert result.end_level_m >= 6.0 - 1e-3
    first_day = result.days.iloc[0]
    assert first_day["starts_NP3"] == 0  # used earlier today
    assert first_day["starts_NP2"] == 0  # it may go on running, not start again
    assert first_day["quality_met"]  # the day ends in the horizon
    blocks = result.blocks()
    assert blocks[0].start == start and blocks[-1].end == start + pd.Timedelta(hours=36)
    assert all(a.end == b.start for a, b in itertools.pairwise(blocks))
    assert sum(b.energy_kwh for b in blocks) == pytest.approx(result.energy_kwh)
    summary = json.loads(json.dumps(result.summary()))
    assert summary["feasible"] and summary["blocks"][0]["start"] == "2019-04-10T14:07:00"


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"demand_m3h": [800.0, float("nan"), 800.0]}, "demand_m3h"),
        ({"demand_m3h": [800.0, -5.0]}, "demand_m3h"),
        ({"demand_m3h": np.full(49 * 60, 800.0)}, "horizon"),
        ({"state": PlantState("2019-04-01", 10.2)}, "tank_level_m"),
        ({"state": PlantState("2019-04-01", 5.0, "NP7")}, "previous_action"),
        ({"state": PlantState("2019-04-01", 5.0, pumps_used_today=("NP5",))}, "pumps_used_today"),
        ({"tariff_per_kwh": [0.2] * 23}, "tariff_per_kwh"),
        ({"terminal_level_m": 12.0}, "terminal_level_m"),
        ({"demand_step_seconds": 90}, "demand_step_seconds"),
    ],
)
def test_bad_inputs_raise_input_errors_naming_the_field(change, field):
    arguments = {"state": PlantState("2019-04-01", 5.0), "demand_m3h": np.full(60, 800.0)}
    arguments.update(change)
    state, demand = arguments.pop("state"), arguments.pop("demand_m3h")
    with pytest.raises(InputError, match=field):
        optimum_schedule(state, demand, **arguments)


def test_bad_configurations_are_refused():
    with pytest.raises(InputError, match="decision_minutes"):
        OptimumConfig(decision_minutes=7)
    with pytest.raises(InputError, match="level_step_m"):
        OptimumConfig(level_step_m=0.0)


# ---------------------------------------------------------------------- the fast DP's answers
# Recorded with the implementation before issue 21's speed-up (commit 369fba5) on the
# fixture's data: runs (start step, pump), EPANET energy (kWh), the DP's value and the end
# level (m). The kernels, the cache, the pruned states and the polish must reproduce them.
RECORDED_DAYS = {
    0: (
        [(0, "NOP"), (450, "NP3"), (495, "NOP"), (510, "NP2"), (1422, "NOP")],
        3620.975248709913, 3638.0177583289405, 6.352867120508037,
    ),
    9: (
        [(0, "NOP"), (465, "NP3"), (555, "NOP"), (585, "NP2"), (1436, "NOP")],
        3531.5066214680214, 3547.0762834926604, 5.7058169518696005,
    ),
    27: (
        [(0, "NOP"), (330, "NP3"), (660, "NOP"), (780, "NP2"), (1438, "NOP")],
        3584.572231312748, 3607.466738200799, 5.44665008364705,
    ),
}  # fmt: skip


def runs_of(actions: NDArray[np.int64], names: Sequence[str]) -> list[tuple[int, str]]:
    change = np.flatnonzero(np.diff(actions)) + 1
    return [(int(s), names[int(actions[s])]) for s in np.concatenate(([0], change))]


def test_the_recorded_days_come_out_the_same(days: list[DayOptimum]) -> None:
    chosen = {d.day: d for d in days if d.day in RECORDED_DAYS}
    assert sorted(chosen) == sorted(RECORDED_DAYS)
    for day, (runs, energy, value, end) in RECORDED_DAYS.items():
        result = chosen[day]
        assert runs_of(result.schedule.plan.actions, result.schedule.actions) == runs, day
        assert result.energy_kwh == pytest.approx(energy, rel=1e-9, abs=0)
        assert result.schedule.plan.objective == pytest.approx(value, rel=1e-9, abs=0)
        assert result.end_level_m == pytest.approx(end, rel=1e-9, abs=0)


def test_recorded_plans_from_mid_day_states(generated: Dataset) -> None:
    # 13:07 with NP2 running and NP3 used (the first day's states are pruned to the sets
    # that hold both), and with NP1 and NP2 used, the quality met, a band and a tariff.
    frame = generated.frame
    i = int(pd.DatetimeIndex(frame["timestamp"]).searchsorted(pd.Timestamp("2019-04-10T13:07")))
    demand = frame["demand_m3h"].to_numpy()[i : i + 1440]
    model = pump_model()
    plan = plan_schedule(model, PlantState("2019-04-10T13:07", 6.2, "NP2", ("NP3",)), demand)
    assert runs_of(plan.actions, model.actions) == [
        (0, "NP2"), (322, "NOP"), (758, "NP2"), (1418, "NP3"), (1433, "NP4"),
    ]  # fmt: skip
    assert plan.energy_kwh == pytest.approx(3816.5644993594547, rel=1e-9, abs=0)
    assert plan.objective == pytest.approx(3819.921616694108, rel=1e-9, abs=0)
    assert plan.level_m[-1] == pytest.approx(6.201044067297109, rel=1e-9, abs=0)
    state = PlantState("2019-04-10T13:07", 6.2, "NOP", ("NP1", "NP2"), True)
    band = Band(np.linspace(0.0, 0.3, 1440), np.linspace(0.0, 0.2, 1440))
    prices = [0.1] * 6 + [0.3] * 16 + [0.1] * 2
    banded = plan_schedule(
        model, state, demand, terminal_level_m=5.5, tariff_per_kwh=prices, band=band
    )
    assert runs_of(banded.actions, model.actions) == [
        (0, "NOP"), (218, "NP3"), (653, "NP1"), (1013, "NOP"), (1298, "NP2"), (1433, "NOP"),
    ]  # fmt: skip
    assert banded.energy_kwh == pytest.approx(3888.5772843615705, rel=1e-9, abs=0)
    assert banded.cost == pytest.approx(698.3957215905664, rel=1e-9, abs=0)
    assert banded.objective == pytest.approx(700.117766820058, rel=1e-9, abs=0)


def reference_transitions(
    model: PumpModel, level: NDArray[np.float64], horizon: Any, limits: Any
) -> tuple[NDArray[Any], ...]:
    """The block transitions step by step on PumpModel.lookup, padded steps masked."""
    k, width = horizon.demand.shape
    actions = np.arange(model.n_actions)[None, :, None]
    shape = (k, model.n_actions, len(level))
    h = np.broadcast_to(level, shape).astype(float)
    cost, outside, quality = np.zeros(shape), np.zeros(shape), np.zeros(shape, dtype=bool)
    scale = model.step_seconds / (3600.0 * model.tank_area_m2)
    for t in range(width):
        v = horizon.valid[:, t, None, None]
        flow, power = model.lookup(h, actions)
        after = np.clip(
            h + (flow - horizon.demand[:, t, None, None]) * (scale * v),
            model.min_level_m, model.max_level_m,
        )  # fmt: skip
        low, high = np.minimum(h, after), np.maximum(h, after)
        cost += (horizon.price[:, t, None, None] * (model.step_seconds / 3600.0)) * power * v
        floor = limits.low_m + horizon.raise_m[:, t, None, None]
        ceiling = limits.high_m - horizon.lower_m[:, t, None, None]
        outside += ((low < floor) | (high > ceiling)) * v
        quality |= (low < limits.quality_m) & (v > 0)
        h = after
    return h, cost, outside, quality


@pytest.mark.parametrize("banded", [False, True])
def test_the_block_kernels_are_the_step_by_step_recursion_bit_for_bit(
    generated: Dataset, banded: bool
) -> None:
    # 13:07 to 13:07: a short first and last block; levels all over the tank, clipped at
    # both ends; the NOP shortcut, the flat-band flags and the band's per-step limits.
    model = pump_model()
    frame = generated.frame
    demand = 1.3 * frame["demand_m3h"].to_numpy()[787 : 787 + 1440]
    band = Band(np.linspace(0.0, 0.4, 1440), np.linspace(0.3, 0.0, 1440)) if banded else None
    config = OptimumConfig()
    horizon = optimum._horizon(
        pd.Timestamp("2019-04-01T13:07"), demand, 60, config, np.linspace(0.1, 0.3, 24), band
    )
    limits = optimum._Limits.of(model, config)
    grid = np.linspace(0.0, 10.0, 101)
    optimum.clear_transition_cache()
    got = optimum._grid_transitions(optimum._Table.of(model), grid, horizon, limits)
    want = reference_transitions(model, grid, horizon, limits)
    for name, a, b in zip(("end", "cost", "outside", "quality"), got, want, strict=True):
        assert np.array_equal(a, b), name
    assert (want[0] == 0.0).any() and (want[0] == 10.0).any()  # the clip was exercised
    assert want[2].any() and not want[2].all() and want[3].any() and not want[3].all()


def reference_backward(
    terminal: NDArray[np.float64],
    cost: NDArray[np.float64],
    left: NDArray[np.int64],
    weight: NDArray[np.float64],
    quality: NDArray[np.bool_],
    day_end: NDArray[np.bool_],
    penalty: float,
    model: PumpModel,
) -> list[NDArray[np.float64]]:
    """The backward pass state by state on fancy indexing (every state)."""
    union, allowed = optimum._masks(model)
    n_sets = union.shape[1]
    value = np.broadcast_to(terminal, (model.n_actions, n_sets, 2, len(terminal))).astype(float)
    after = [value] * len(cost)
    a_index = np.arange(model.n_actions)[:, None, None, None]
    fresh = allowed[:, 0, :][:, :, None, None]
    for k in range(len(cost) - 1, -1, -1):
        nxt = optimum._after_block(value, bool(day_end[k + 1]), penalty)
        after[k] = nxt
        q_next = np.arange(2)[None, None, :, None] | quality[k][:, None, None, :]
        i0, w = left[k][:, None, None, :], weight[k][:, None, None, :]
        total = {}
        for name, sets in (
            ("start", union[:, :, None, None]),
            ("go on", np.arange(n_sets)[None, :, None, None]),
        ):
            v0, v1 = nxt[a_index, sets, q_next, i0], nxt[a_index, sets, q_next, i0 + 1]
            total[name] = cost[k][:, None, None, :] + v0 + w * (v1 - v0)
        best = np.where(fresh, total["start"], np.inf).min(axis=0)
        value = np.minimum(best[None], total["go on"])
        value[0] = best
    return after


def test_the_backward_pass_is_the_state_by_state_recursion_bit_for_bit() -> None:
    # Three pumps, ten blocks with a midnight after the sixth, random transitions; the
    # first day's states pruned to the sets that hold pump 2, with the quality met.
    grid = np.linspace(0.0, 10.0, 11)
    flow, power = np.zeros((4, 11)), np.zeros((4, 11))
    model = PumpModel(("NOP", "P1", "P2", "P3"), grid, flow, power, 1000.0, 0.0, 10.0, 60)
    rng = np.random.default_rng(7)
    k, a, n = 10, 4, 23
    cost = rng.uniform(0.0, 50.0, (k, a, n))
    left = rng.integers(0, n - 1, (k, a, n))
    weight = rng.random((k, a, n))
    quality = rng.random((k, a, n)) < 0.4
    day_end = np.zeros(k + 1, dtype=bool)
    day_end[[6, 10]] = True
    terminal = rng.uniform(0.0, 100.0, n)
    want = reference_backward(terminal, cost, left, weight, quality, day_end, 1e3, model)
    full = optimum._backward(terminal, cost, left, weight, quality, day_end, 1e3)
    assert all(np.array_equal(x, y) for x, y in zip(full, want, strict=True))
    first_day = optimum._States.of(3, fixed=0b010, quality_met=True)
    pruned = optimum._backward(terminal, cost, left, weight, quality, day_end, 1e3, first_day)
    reachable = [s for s in range(8) if s & 0b010]
    for block, (x, y) in enumerate(zip(pruned, want, strict=True)):
        if block + 1 < 6:  # Ṽ_{k+1} within the first day: the reachable states only
            assert np.array_equal(x[:, reachable, 1], y[:, reachable, 1]), block
        else:
            assert np.array_equal(x, y), block


def test_the_transition_cache_keeps_the_answers_and_misses_on_new_inputs(
    generated: Dataset,
) -> None:
    model = pump_model()
    demand = generated.frame["demand_m3h"].to_numpy()[:1440].copy()
    state = PlantState("2019-04-01T00:00", 5.0)
    optimum.clear_transition_cache()
    cold = plan_schedule(model, state, demand)
    assert len(optimum._TRANSITIONS) == 96
    warm = plan_schedule(model, state, demand)  # every block from the cache
    assert len(optimum._TRANSITIONS) == 96
    assert np.array_equal(cold.actions, warm.actions) and cold.objective == warm.objective
    changed = demand.copy()
    changed[600:615] *= 1.5  # one block's demand: that block is computed anew
    again = plan_schedule(model, state, changed)
    assert len(optimum._TRANSITIONS) == 97
    optimum.clear_transition_cache()
    fresh = plan_schedule(model, state, changed)
    assert np.array_equal(again.actions, fresh.actions) and again.objective == fresh.objective
    assert again.objective != cold.objective
    # the same demand under a tariff: new prices, new blocks
    prices = [0.1] * 6 + [0.3] * 16 + [0.1] * 2
    priced = plan_schedule(model, state, changed, tariff_per_kwh=prices)
    assert len(optimum._TRANSITIONS) == 192
    optimum.clear_transition_cache()
    alone = plan_schedule(model, state, changed, tariff_per_kwh=prices)
    assert np.array_equal(priced.actions, alone.actions) and priced.objective == alone.objective
    # another model (a 2 % stronger pump table) never reads this model's blocks
    stronger = PumpModel(
        model.actions, model.level_m, 1.02 * model.flow_m3h, model.power_kw,
        model.tank_area_m2, model.min_level_m, model.max_level_m, model.step_seconds,
    )  # fmt: skip
    plan_schedule(stronger, state, changed)
    assert len(optimum._TRANSITIONS) == 192
