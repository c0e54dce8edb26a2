"""Learning the objective decision problem: masked targets, discounts, soft target updates,
the acting wrapper, the collected sets and the training job end to end (small seeded data)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch

from policies.catalog import load_policy
from policies.collection import (
    CollectionConfig,
    DecisionBehaviour,
    build_decision_sets,
    objective_config,
    play_days,
    save_decision_sets,
)
from policies.decision_policy import DecisionAgent
from policies.evaluation import EvalConfig, evaluate
from policies.learners import Learner, make_learner
from policies.operator_policy import OperatorPolicy
from policies.replay.buffers import Batch
from policies.training import TrainConfig, selection_score, train
from simulator.dataset import read_dataset, write_dataset
from simulator.decisions import DecisionConfig
from simulator.env import EnvConfig
from simulator.errors import InputError
from simulator.transitions import decision_transitions, monte_carlo_returns

ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")
NETWORK = {"n_features": 16, "stack": 4, "encoder": "mlp", "hidden": (8,)}


def _batch(n: int = 3, mask: np.ndarray | None = None) -> Batch:
    rng = np.random.default_rng(1)
    return Batch(
        indices=np.arange(n),
        obs=rng.random((n, 4, 16), dtype=np.float32),
        action=np.array([0, 2, 4][:n]),
        reward=np.array([-1.0, -0.5, -2.0][:n], dtype=np.float32),
        next_obs=rng.random((n, 4, 16), dtype=np.float32),
        done=np.array([0.0, 0.0, 1.0][:n], dtype=np.float32),
        weights=np.ones(n, dtype=np.float32),
        discount=np.array([1.0, 0.5, 0.0][:n], dtype=np.float32),
        next_mask=mask,
    )


def test_targets_use_the_discounts_and_the_start_mask():
    learner = make_learner("dqn", network=NETWORK, gamma=0.9)
    mask = np.array([[True, False, True, False, False]] * 3)
    batch = _batch(mask=mask)
    with torch.no_grad():
        next_q = learner.target(torch.from_numpy(batch.next_obs))[:, 0].numpy()
    allowed = np.where(mask, next_q, -np.inf).max(axis=1)
    expected = batch.reward + batch.discount * (1 - batch.done) * allowed
    np.testing.assert_allclose(learner.td_target(batch), expected, rtol=1e-6)
    rem = make_learner("rem", network=NETWORK)
    with torch.no_grad():
        heads = rem.target(torch.from_numpy(batch.next_obs)).numpy()
    alpha = np.array([0.2, 0.2, 0.2, 0.2, 0.2], dtype=np.float32)
    mixed = np.where(mask, np.einsum("k,bka->ba", alpha, heads), -np.inf).max(axis=1)
    np.testing.assert_allclose(
        rem.td_target(batch, alpha=alpha), batch.reward + batch.discount * mixed, rtol=1e-5
    )


def test_bcq_picks_among_the_start_mask_by_the_likeliest_allowed_action():
    bcq = make_learner("bcq", network=NETWORK, threshold=0.5)
    logits = torch.log(torch.tensor([[0.05, 0.05, 0.8, 0.06, 0.04]]))
    mask = torch.tensor([[True, True, False, True, True]])  # NP2 started, not running
    # without NP2 the likeliest allowed is NP3 (0.06): NOP and NP1 (0.05) pass 0.5 × 0.06
    assert bcq.allowed(logits, mask).tolist() == [[True, True, False, True, True]]
    assert bcq.allowed(logits).tolist() == [[False, False, True, False, False]]


def test_soft_target_updates_move_the_target_by_tau():
    learner = make_learner("dqn", network=NETWORK, target_tau=0.25, learning_rate=1e-2)
    before = [p.detach().clone() for p in learner.target.parameters()]
    learner.update(_batch())
    for old, target, online in zip(
        before, learner.target.parameters(), learner.online.parameters(), strict=True
    ):
        torch.testing.assert_close(target, 0.75 * old + 0.25 * online.detach())


def test_the_agent_holds_its_decisions_and_never_restarts_a_pump(generated):
    learner = make_learner("rem", seed=3, network=NETWORK)
    rng = np.random.default_rng(7)
    # a learner that picks any action the start mask allows: the wrapper must hold it for
    # the interval and never restart a pump
    learner.act = lambda obs, mask: np.array(  # type: ignore[method-assign]
        [rng.choice(np.flatnonzero(row)) for row in mask], dtype=np.int64
    )
    agent = DecisionAgent(learner, DecisionConfig())
    evaluation = evaluate(agent, generated, EvalConfig(split="train"), days=[0, 1, 2])
    actions = evaluation.actions
    changes = np.flatnonzero((np.diff(actions, axis=1) != 0).any(axis=0)) + 1
    assert changes.size and (changes % 15 == 0).all()  # only at decision minutes
    for day in actions:
        for pump in range(1, 5):
            on = day == pump
            starts = int((on[1:] & ~on[:-1]).sum())
            assert starts <= 1, f"pump {pump} started {starts} times"
    assert agent.decisions.tolist() == [96, 96, 96]


def test_a_perturbed_operator_plays_on_the_decision_grid(generated):
    config = DecisionConfig()
    behaviour = DecisionBehaviour(OperatorPolicy(seed=2), config, epsilon=0.5, seed=2)
    runs, seen = play_days(behaviour, generated, [0, 1], EnvConfig(split="train"))
    assert runs.level_m.shape == (2, 1440) and seen.shape == (2, 1440, 10)
    assert (np.diff(runs.action, axis=1)[:, [k for k in range(1439) if (k + 1) % 15]] == 0).all()
    assert behaviour.perturbations.min() >= 10  # about 96 × 0.5 decisions, holds included
    # the level integrates the engine's own steps: each start is the previous end
    np.testing.assert_allclose(runs.level_m[:, 1:], runs.level_end_m[:, :-1])


def test_a_fill_keeps_a_pump_on_until_the_target_level(generated):
    config = DecisionConfig()
    behaviour = DecisionBehaviour(
        OperatorPolicy(seed=3), config, seed=3, fill_levels_m=(7.0, 7.0), max_fill=60
    )
    runs, _ = play_days(behaviour, generated, [0, 1, 2], EnvConfig(split="train"))
    assert behaviour.fills.tolist() == [1, 1, 1]
    filled = []
    for day in range(3):
        start = int(behaviour._fill_at[day]) * 15  # the fill's first decision minute
        pump = runs.action[day, start]
        assert pump > 0
        # held at every decision until a decision minute finds the level at 7 m
        minutes = np.arange(start, 1440, 15)
        reached = minutes[runs.level_m[day, minutes] >= 7.0]
        # held until then, or for max_fill decisions, or to the day's end
        end = int(reached[0]) if len(reached) else min(1440, start + 60 * 15)
        assert (runs.action[day, start:end] == pump).all()
        filled.append(len(reached) > 0)
    assert any(filled), "a held pump fills the tank to the target"
    with pytest.raises(InputError, match=r"fill levels \(9.0, 8.0\)"):
        CollectionConfig(fill_levels_m=(9.0, 8.0))
    with pytest.raises(InputError, match=r"--fill-window 97: give 1 to 96"):
        DecisionBehaviour(OperatorPolicy(), config, fill_levels_m=(9.0, 9.5), fill_window=97)
    hourly = DecisionConfig(decision_minutes=60)  # the default window: any of the day's 24
    window = CollectionConfig(sets=("fill",)).fill_window
    assert DecisionBehaviour(OperatorPolicy(), hourly, fill_window=window).fill_window == 24


@pytest.fixture(scope="module")
def objective_set(generated, tmp_path_factory):
    """The session's four weeks (the last seven the evaluation split) with its decision sets:
    the operators, one perturbed copy and SIMIL, built once."""
    frame = generated.frame.copy()
    frame.loc[frame.index[-7 * 1440 :], "split"] = "eval"
    path = tmp_path_factory.mktemp("objective") / "set"
    write_dataset(path, frame, {"source": "test"}, ACTIONS, 10.0)
    dataset = read_dataset(path)
    collection = CollectionConfig(copies=1, epsilon=0.3)
    transitions, eta = build_decision_sets(
        dataset, DecisionConfig(), objective_config(), collection
    )
    save_decision_sets(path, transitions, eta, collection)
    return path


def test_the_fill_set_plays_each_training_day_and_is_kept_for_another_reward(objective_set):
    dataset = read_dataset(objective_set)
    collection = CollectionConfig(sets=("operators", "fill"), fill_copies=1, fill_window=8)
    t, eta = build_decision_sets(dataset, DecisionConfig(), objective_config(), collection)
    assert t.source_rows() == {"operators": 28 * 96, "fill": 21 * 96} and len(eta) == len(t)
    plays = objective_set / "decision-plays-fill.npz"
    stamp = plays.stat().st_mtime_ns
    band = objective_config(high_margin_m=1.5)  # another reward: the same played days
    again, _ = build_decision_sets(dataset, DecisionConfig(), band, collection)
    assert plays.stat().st_mtime_ns == stamp and len(again) == len(t)
    assert (again.reward <= t.reward + 1e-6).all() and (again.reward < t.reward).any()


def test_training_learns_the_fill_set_only_at_the_top_of_the_tank():
    from policies.replay import make_replay
    from policies.training import SUCCESSOR_ONLY, _fill_rows
    from simulator.transitions import DayRuns, n_step

    def runs(level: float) -> DayRuns:
        levels = np.full((2, 1440), level)
        levels[:, 720:] = level + 3.0  # the afternoon 3 m higher
        return DayRuns(
            dates=pd.date_range("2019-05-06", periods=2), level_m=levels,
            level_end_m=levels.copy(), demand_m3h=np.full((2, 1440), 900.0),
            energy_kwh=np.zeros((2, 1440)), action=np.zeros((2, 1440), dtype=np.int64),
            previous_action=np.zeros(2, dtype=np.int64),
            recorded_end_level_m=np.full(2, level), split=np.zeros(2, dtype=np.int8),
        )  # fmt: skip

    decision = DecisionConfig()
    t = decision_transitions(
        [("operators", runs(4.0)), ("fill", runs(5.5))], decision, objective_config()
    )
    t = n_step(t, 8)
    learned, rows = _fill_rows(t, decision, 8.5)
    fill = t.source == t.sources.index("fill")
    assert rows == 2 * 48  # the fill days' afternoons at 8.5 m
    assert (learned.split[fill][:48] == SUCCESSOR_ONLY).all()  # their mornings at 5.5 m
    assert (learned.split[~fill] == t.split[~fill]).all()  # the other sets untouched
    np.testing.assert_array_equal(learned.reward, t.reward)  # the n-step targets kept
    sampled = make_replay("uniform", learned, split="train", seed=0).sample(4096).indices
    assert not np.isin(sampled, np.flatnonzero(learned.split == SUCCESSOR_ONLY)).any()
    assert _fill_rows(t, decision, 0.0)[1] == fill.sum()


def test_the_sets_return_minus_the_corrected_energy(objective_set):
    """A perturbed day's undiscounted return × 60 kWh is minus the evaluation's corrected
    energy of the same actions (when it keeps the limits)."""
    dataset = read_dataset(objective_set)
    config, objective = DecisionConfig(), objective_config()
    behaviour = DecisionBehaviour(OperatorPolicy(seed=5), config, epsilon=0.1, seed=5)
    runs, _ = play_days(behaviour, dataset, [0, 1, 2], EnvConfig(split="train"))
    t = decision_transitions([("perturbed", runs)], config, objective)
    day_returns = monte_carlo_returns(t)[::96]
    replayed = evaluate(runs.action, dataset, EvalConfig(split="train"), days=[0, 1, 2])
    days = replayed.days
    clean = ~days["violating"] & days["quality_met"]
    low, high = 3.0 + objective.low_margin_m, 10.0 - objective.high_margin_m
    band = [
        bool((runs.level_m[i] > low).all() and (runs.level_m[i] < high).all()) for i in range(3)
    ]
    keep = clean.to_numpy() & np.array(band)
    assert keep.any()
    np.testing.assert_allclose(
        -day_returns[keep] * objective.energy_scale_kwh,
        days["corrected_energy_kwh"].to_numpy()[keep],
        rtol=2e-5,
    )


def test_training_on_the_objective_reward_end_to_end(objective_set, tmp_path):
    config = TrainConfig(algo="rem", reward="energy", steps=40, checkpoint_every=20,
                         log_every=20, eval_days=1, encoder="mlp", batch_size=16)  # fmt: skip
    result = train(objective_set, tmp_path / "run", config)
    check = result.notes["value_check"]
    assert check["rows"] == 21 * 96 and math.isfinite(check["relative_gap"])
    assert result.notes["sets"] == ["operators", "perturbed", "simil"]
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [x["kind"] for x in lines][-3:] == ["eval", "value_check", "value_check_on_policy"]
    own = result.notes["value_check_on_policy"]  # the policy's own decisions of 1 eval day
    assert own["rows"] == 96 and math.isfinite(own["relative_gap"])
    policy, info = load_policy(str(tmp_path / "run" / "policy.pt"))
    assert isinstance(policy, DecisionAgent) and info.meta["n_step"] == 8
    assert info.meta["decision"]["decision_minutes"] == 15
    simil = train(objective_set, tmp_path / "simil", TrainConfig(
        algo="simil-rem", reward="energy", steps=5, eval_days=0, rho=0.5, encoder="mlp",
        sets=("simil",),
    ))  # fmt: skip
    assert simil.notes["sets"] == ["simil"] and simil.notes["simil"]["rho"] == 0.5


def test_a_conservative_run_logs_its_term_and_loads_as_its_learner(objective_set, tmp_path):
    """--algo cql and REM with --cql-alpha train end to end: the log has the TD part and
    the conservative gap (≥ 0), and the artifact loads with its α."""
    for algo, alpha in (("cql", None), ("rem", 0.25)):
        config = TrainConfig(
            algo=algo, reward="energy", steps=10, log_every=10, eval_days=0, encoder="mlp",
            batch_size=16, select_every=0, cql_alpha=alpha,
        )  # fmt: skip
        train(objective_set, tmp_path / algo, config)
        metrics = (tmp_path / algo / "metrics.jsonl").read_text().splitlines()
        line = next(json.loads(x) for x in metrics if json.loads(x)["kind"] == "train")
        assert line["cql_gap"] >= 0.0 and math.isfinite(line["td_loss"])
        learner = Learner.load(tmp_path / algo / "policy.pt")
        assert learner.algo == algo and learner.config.cql_alpha == (alpha or 1.0)


def test_the_run_serves_its_best_candidate_on_the_training_days(objective_set, tmp_path):
    """Candidates at updates 20, 30 and 40 each play 3 training days; the policy is the one
    of fewest violating days, then quality misses, then least corrected energy, and its
    figures are those of the evaluation of the same days."""
    config = TrainConfig(algo="rem", reward="energy", steps=40, log_every=20, eval_days=0,
                         encoder="mlp", batch_size=16, select_every=10, select_days=3)  # fmt: skip
    result = train(objective_set, tmp_path / "run", config)
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    selects = [x for x in lines if x["kind"] == "select"]
    assert [x["step"] for x in selects] == [20, 30, 40]
    chosen = result.notes["selection"]
    best = min(selects, key=selection_score)
    assert chosen["chosen_step"] == best["step"] and chosen["days"] == 3
    candidate = tmp_path / "run" / "candidates" / f"step-{best['step']:07d}.pt"
    served, info = load_policy(str(tmp_path / "run" / "policy.pt"))
    again, _ = load_policy(str(candidate))
    assert info.meta["policy_step"] == best["step"] and info.meta["steps"] == 40
    dataset = read_dataset(objective_set)
    days = [0, 10, 20]  # three of the 21 training days, evenly spread
    totals = [
        evaluate(p, dataset, EvalConfig(split="train"), days).totals() for p in (served, again)
    ]
    assert totals[0]["energy_kwh"] == totals[1]["energy_kwh"]
    assert totals[0]["energy_vs_recorded_pct"] == pytest.approx(best["energy_vs_recorded_pct"])
    assert totals[0]["violating_days"] == best["violating_days"]

    class KilledError(Exception):
        pass

    def kill_at_35(step, figures):
        if step == 35:
            raise KilledError

    broken = replace(config, checkpoint_every=20)  # resumed from update 20: 30 is replayed
    with pytest.raises(KilledError):
        train(objective_set, tmp_path / "broken", broken, progress=kill_at_35)
    resumed = train(objective_set, tmp_path / "broken", broken, resume=True)
    assert resumed.notes["selection"] == chosen
    whole = torch.load(tmp_path / "run" / "policy.pt", weights_only=True)
    again = torch.load(tmp_path / "broken" / "policy.pt", weights_only=True)
    for key, tensor in whole["weights"].items():
        assert torch.equal(tensor, again["weights"][key]), key


def test_the_selection_ranks_violations_before_energy():
    safe = {"violating_days": 0, "quality_missed_days": 2, "energy_vs_recorded_pct": 1.0}
    cheap = {"violating_days": 1, "quality_missed_days": 0, "energy_vs_recorded_pct": -9.0}
    better = {**safe, "quality_missed_days": 0}
    assert sorted([cheap, safe, better], key=selection_score) == [better, safe, cheap]


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"reward": "pi1", "decision_minutes": 15}, "the paper's rewards"),
        ({"reward": "pi1", "select_days": 5}, "--select-days is for the objective rewards"),
        ({"reward": "energy", "select_every": -1}, "--select-every -1: give an integer >= 0"),
        ({"reward": "energy", "algo": "topr"}, "does not learn the objective reward"),
        ({"reward": "pi1", "n_step": 3}, "--n-step is for the objective rewards"),
        ({"reward": "pi1", "fill_from": 8.0}, "--fill-from is for the objective rewards"),
        ({"reward": "energy", "fill_from": -1.0}, "--fill-from -1.0: give a level in m >= 0"),
        ({"reward": "energy", "sets": ("logs",)}, "--sets logs"),
        ({"reward": "energy", "decision_minutes": 7}, "it must divide the day"),
        ({"reward": "energy", "huber_delta": 0}, "--huber-delta 0: give a finite number > 0"),
        ({"reward": "energy", "huber_delta": float("inf")}, "--huber-delta inf"),
        ({"reward": "energy", "cql_alpha": -0.5}, "--cql-alpha -0.5: give a finite number >= 0"),
        ({"reward": "energy", "algo": "cql", "cql_alpha": 0}, "--cql-alpha 0: .* > 0"),
        ({"reward": "energy", "algo": "bc", "cql_alpha": 1.0}, "--cql-alpha is for the value"),
    ],
)
def test_bad_objective_runs_are_refused(changes, message):
    with pytest.raises(InputError, match=message):
        TrainConfig(**{"algo": "rem", "steps": 10, **changes})


def test_the_huber_width_reaches_the_learner_and_caps_the_gradient():
    from policies.training import learner_overrides

    config = TrainConfig(algo="rem", reward="energy", steps=10, huber_delta=20.0)
    overrides = learner_overrides(config)
    assert overrides["huber_delta"] == 20.0
    learner = make_learner("rem", network=NETWORK, **overrides)
    assert learner.config.huber_delta == 20.0
    # a TD error of 30: beyond δ = 20 the loss grows by δ per unit of error, δ(|e| − δ/2)
    q = torch.tensor([0.0], requires_grad=True)
    loss = learner.td_loss(q, torch.tensor([30.0]))
    loss.sum().backward()
    assert loss.item() == pytest.approx(20.0 * (30.0 - 10.0))
    assert q.grad is not None and q.grad.item() == pytest.approx(-20.0)
    # within δ the loss is ½e²: an error of 5 pulls with 5
    assert learner.td_loss(torch.tensor([0.0]), torch.tensor([5.0])).item() == pytest.approx(12.5)
    # unset: the learner's own default (1)
    default = learner_overrides(TrainConfig(algo="rem", reward="energy", steps=10))
    assert "huber_delta" not in default and "cql_alpha" not in default


def test_the_conservative_weight_reaches_the_learner():
    from policies.training import learner_overrides

    overrides = learner_overrides(TrainConfig(algo="rem", reward="energy", steps=10, cql_alpha=0.5))
    assert overrides["cql_alpha"] == 0.5
    assert make_learner("rem", network=NETWORK, **overrides).config.cql_alpha == 0.5
    # --algo cql without the option: CQL's own α of 1
    cql = learner_overrides(TrainConfig(algo="cql", reward="energy", steps=10))
    assert make_learner("cql", network=NETWORK, **cql).config.cql_alpha == 1.0


def test_a_run_with_another_interval_is_refused_before_any_work(objective_set, tmp_path):
    config = TrainConfig(algo="rem", reward="energy", steps=5, decision_minutes=30)
    with pytest.raises(InputError, match="decide every 15 min, not 30: rebuild them"):
        train(objective_set, tmp_path / "run", config)


@pytest.fixture(scope="module")
def decision_policy(objective_set, tmp_path_factory):
    """A decision-problem REM policy trained for a few updates on the small set."""
    out = tmp_path_factory.mktemp("decision") / "run"
    config = TrainConfig(algo="rem", reward="energy", steps=20, eval_days=0, encoder="mlp",
                         batch_size=16)  # fmt: skip
    train(objective_set, out, config)
    return out / "policy.pt"


def test_a_decision_policy_recommends_and_plans(decision_policy):
    from policies.planning import PlantNow, load_planning_policy, policy_schedule, recommend

    planned = load_planning_policy(str(decision_policy))
    assert planned.kind == "decision"
    state = PlantNow("2019-04-10T10:07", 6.0, 950.0, "NP2")
    result = recommend(str(decision_policy), state, apply_shield=False)
    assert result.kind == "decision" and result.score_kind == "q_value"
    assert set(result.scores) == {"NOP", "NP1", "NP2", "NP3", "NP4"}
    # the proposal is the best-scored action the start mask allows (NP2 runs: all allowed)
    assert result.policy_action == max(result.scores, key=lambda a: result.scores[a])
    plan = policy_schedule(
        str(decision_policy), "2019-04-10T10:07", 6.0, horizon_hours=6.0, running_pump="NP2"
    )
    actions = plan.trace.action
    switches = np.flatnonzero(np.diff(actions) != 0) + 1
    minutes = (plan.times[switches] - plan.times[switches].normalize()).total_seconds() / 60
    assert (np.asarray(minutes) % 15 == 0).all()  # after the first decision, on the grid


def test_the_shield_counts_overrides_as_runs_of_replaced_steps(generated):
    from policies.pump_model import pump_model
    from policies.shield import SafetyShield

    def never(obs: np.ndarray) -> np.ndarray:
        return np.zeros(len(obs), dtype=np.int64)

    shield = SafetyShield(never, pump_model())
    evaluation = evaluate(shield, generated, EvalConfig(split="train"), days=[0, 1])
    on = evaluation.actions != 0  # every pump minute is a replaced NOP
    runs = (on[:, 1:] & ~on[:, :-1]).sum(axis=1) + on[:, 0]
    assert shield.interventions.tolist() == on.sum(axis=1).tolist()
    assert shield.overrides.tolist() == runs.tolist() and runs.min() >= 1


def test_data_transitions_refuses_bad_options_before_any_work(objective_set, capsys):
    from app.cli import main

    assert main(["data", "transitions", str(objective_set), "--reward", "pi1",
                 "--copies", "3"]) == 2  # fmt: skip
    assert "--copies is for the objective rewards" in capsys.readouterr().err
    assert main(["data", "transitions", str(objective_set), "--reward", "energy",
                 "--sets", "operators,logs"]) == 2  # fmt: skip
    assert "--sets 'operators,logs'" in capsys.readouterr().err
    assert main(["data", "transitions", str(objective_set), "--reward", "energy",
                 "--decision-minutes", "7"]) == 2  # fmt: skip
    assert "--decision-minutes 7" in capsys.readouterr().err
    assert main(["data", "transitions", str(objective_set), "--reward", "energy",
                 "--band", "3.3"]) == 2  # fmt: skip
    assert "--band '3.3': give two levels in metres, LOW,HIGH" in capsys.readouterr().err
    assert main(["data", "transitions", str(objective_set), "--reward", "energy",
                 "--band", "3.3,10.5"]) == 2  # fmt: skip
    assert "band 3.3,10.5 m: give LOW,HIGH" in capsys.readouterr().err
    assert main(["data", "transitions", str(objective_set), "--reward", "pi1",
                 "--band", "3.3,8.5"]) == 2  # fmt: skip
    assert "--band is for the objective rewards" in capsys.readouterr().err
    assert main(["data", "transitions", str(objective_set), "--reward", "energy",
                 "--sets", "operators,fill", "--fill-levels", "9"]) == 2  # fmt: skip
    assert "--fill-levels '9': give two levels in metres" in capsys.readouterr().err
    assert main(["data", "transitions", str(objective_set), "--reward", "energy",
                 "--sets", "operators,fill", "--fill-copies", "0"]) == 2  # fmt: skip
    assert "--fill-copies 0: give a positive integer" in capsys.readouterr().err
    assert main(["data", "transitions", str(objective_set), "--reward", "pi1",
                 "--observation-version", "3"]) == 2  # fmt: skip
    assert "--observation-version is for the objective rewards" in capsys.readouterr().err
    assert main(["data", "transitions", str(objective_set), "--reward", "energy",
                 "--band-sides", "above"]) == 2  # fmt: skip
    assert "--band-sides: only observation version 3" in capsys.readouterr().err
    assert main(["data", "transitions", str(objective_set), "--reward", "energy",
                 "--observation-version", "3", "--band-sides", "top"]) == 2  # fmt: skip
    assert "band_sides ('top',): give one or both of above, below" in capsys.readouterr().err


def test_train_prints_the_served_candidate_and_refuses_bad_selection_options(
    objective_set, tmp_path, capsys
):
    from app.cli import main

    common = ["train", "--algo", "rem", "--reward", "energy", "--steps", "20",
              "--eval-days", "0", "--batch-size", "16", "--encoder", "mlp",
              "--data", str(objective_set)]  # fmt: skip
    assert main([*common, "--select-days", "-1", "--out", str(tmp_path / "bad")]) == 2
    assert "--select-days -1: give an integer >= 0" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    out = tmp_path / "run"
    assert main([*common, "--select-every", "10", "--select-days", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    steps = [json.loads(x)["step"] for x in (out / "metrics.jsonl").read_text().splitlines()
             if json.loads(x)["kind"] == "select"]  # fmt: skip
    assert steps == [10, 20]
    chosen = torch.load(out / "policy.pt", weights_only=True)["meta"]["policy_step"]
    assert f"selection: 2 candidates on 2 training days; update {chosen} chosen" in printed


def test_the_objective_table_aggregates_seeds_and_the_shield():
    from app.experiments import objective_table

    def totals(energy: float, violating: int, starts: float) -> dict:
        return {
            "energy_vs_recorded_pct": energy, "corrected_energy_kwh": 1.0,
            "violating_days": violating, "minutes_below_safety": 10.0 * violating,
            "minutes_overflow": 0.0, "quality_missed_days": 0, "pump_starts_per_day": starts,
        }  # fmt: skip

    runs = [
        {"algo": "rem", "evaluation": totals(-4.0, 0, 2.0), "value_check": {"relative_gap": 0.05},
         "shielded": {"evaluation": totals(-3.9, 0, 2.0), "interventions_per_day": 1.0,
                      "overrides_per_day": 0.1}},
        {"algo": "rem", "evaluation": totals(-5.0, 2, 3.0), "value_check": {"relative_gap": 0.07},
         "shielded": {"evaluation": totals(-4.5, 0, 3.0), "interventions_per_day": 3.0,
                      "overrides_per_day": 0.3}},
    ]  # fmt: skip
    table = objective_table(runs, {"recorded": totals(0.0, 0, 3.6)})
    rem, shielded, recorded = table
    assert rem["policy"] == "rem" and rem["energy_vs_recorded_pct"]["mean"] == pytest.approx(-4.5)
    assert rem["seed_spread_pp"] == pytest.approx(1.0) and rem["violating_days_total"] == 2
    assert rem["violating_days_max"] == 2 and rem["minutes_below_safety"] == 20.0
    assert rem["value_gap"]["mean"] == pytest.approx(0.06)
    assert shielded["policy"] == "shield:rem" and shielded["violating_days_total"] == 0
    assert shielded["overrides_per_day"]["mean"] == pytest.approx(0.2)
    assert recorded["policy"] == "recorded" and recorded["interventions_per_day"] is None


def test_the_decision_environment_gives_the_transitions_of_the_same_actions(objective_set):
    import gymnasium as gym

    import simulator.decision_env  # noqa: F401 - registers the environments

    dataset = read_dataset(objective_set)
    objective, config = objective_config(), DecisionConfig()
    env = gym.make(
        "pumpsched/PumpSchedulingDecisions-v0", dataset=dataset, objective=objective,
        config=EnvConfig(split="train"),
    )  # fmt: skip
    obs, info = env.reset(options={"day": 3})
    rng = np.random.default_rng(11)
    chosen, observations, rewards = [], [obs], []
    done = False
    while not done:
        action = int(rng.choice(np.flatnonzero(info["action_mask"])))
        obs, reward, done, _, info = env.step(action)
        chosen.append(action)
        rewards.append(reward)
        observations.append(obs)
    assert len(chosen) == 96

    schedule = np.repeat(np.array(chosen), 15)

    def replay(obs: np.ndarray) -> np.ndarray:  # the same actions, minute by minute
        t = round(float(obs[0, -1, 8]) * 1439)
        return np.array([schedule[t]], dtype=np.int64)

    runs, _ = play_days(replay, dataset, [3], EnvConfig(split="train"))
    t = decision_transitions([("replayed", runs)], config, objective)
    np.testing.assert_allclose(rewards, t.reward, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.stack(observations[:96]), t.obs(np.arange(96)), atol=1e-6)
    with pytest.raises(InputError, match="call reset"):
        env.step(0)


def test_the_decision_environment_refuses_a_second_start(objective_set):
    from simulator.decision_env import PumpSchedulingDecisionEnv

    env = PumpSchedulingDecisionEnv(read_dataset(objective_set), objective_config(),
                                    EnvConfig(split="train"))  # fmt: skip
    env.reset(options={"day": 0})
    env.step(2)
    _, _, _, _, info = env.step(0)
    if info["action_mask"][2]:  # NP2 ran over midnight: the next NP2 is its first start
        env.step(2)
        _, _, _, _, info = env.step(0)
    assert not info["action_mask"][2] and info["action_mask"][0]
    with pytest.raises(InputError, match="NP2: the pump started earlier today"):
        env.step(2)
    with pytest.raises(InputError, match="needs the objective reward"):
        PumpSchedulingDecisionEnv(read_dataset(objective_set))
