"""The imitation baselines: BC learns a separable behaviour, filtered BC keeps the right
days, TOPR's weights and gradient by hand, the three end to end through ``pumpsched train``."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from app.cli import main
from policies.learners import BC, FBC, TOPR, Learner, make_learner
from policies.learners.imitation import (
    FBCConfig,
    TOPRConfig,
    day_advantages,
    day_returns,
    select_days,
    top_days,
    topr_weights,
)
from policies.training import TrainConfig, train
from simulator.dataset import write_dataset
from simulator.errors import InputError
from simulator.problem import ProblemConfig, stack_index
from simulator.rewards import RewardConfig
from simulator.transitions import Transitions

ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")
SMALL = {"lstm_hidden": 8, "hidden": (16,)}
DAY0 = 17_987  # 2019-04-01


@pytest.fixture(autouse=True, scope="module")
def one_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@dataclass(frozen=True)
class Batch:
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    done: np.ndarray
    weights: np.ndarray


def batch(obs: np.ndarray, action, reward=None, weights=None) -> Batch:
    n = len(obs)
    return Batch(
        obs=obs.astype(np.float32),
        action=np.asarray(action, dtype=np.int64),
        reward=np.zeros(n, np.float32) if reward is None else np.asarray(reward, np.float32),
        next_obs=obs.astype(np.float32),
        done=np.ones(n, np.float32),
        weights=np.ones(n, np.float32) if weights is None else np.asarray(weights, np.float32),
    )


def hand_transitions(step_rewards: list[float], steps: list[int] | None = None) -> Transitions:
    """Days of constant per-step rewards (1,440 steps each unless ``steps`` says otherwise)."""
    steps = steps or [1440] * len(step_rewards)
    day = np.repeat(DAY0 + np.arange(len(step_rewards)), steps)
    n = len(day)
    done = np.ones(n, dtype=bool)
    done[:-1] = day[1:] != day[:-1]
    current = stack_index(day, 4).astype(np.int32)
    following = np.arange(n, dtype=np.int32) + 1
    following[done] -= 1
    return Transitions(
        kind="pi1",
        observations=np.random.default_rng(0).random((n, 10), dtype=np.float32),
        stack_index=current,
        next_stack_index=np.concatenate((current[:, 1:], following[:, None]), axis=1),
        action=np.arange(n, dtype=np.int64) % 5,
        reward=np.repeat(np.asarray(step_rewards, np.float32), steps),
        done=done,
        day=day.astype(np.int32),
        split=np.zeros(n, dtype=np.int8),
        problem_config=ProblemConfig(),
        reward_config=RewardConfig(),
    )


# ---------------------------------------------------------------------- BC
def states(level: np.ndarray) -> np.ndarray:
    """Stacks whose every observation holds ``level`` in feature 0 and 0.5 elsewhere."""
    obs = np.full((len(level), 4, 10), 0.5, dtype=np.float32)
    obs[:, :, 0] = level[:, None]
    return obs


def test_bc_learns_a_separable_behaviour() -> None:
    rng = np.random.default_rng(0)
    level = rng.random(64)
    action = np.where(level > 0.5, 2, 0)  # NP2 above half the tank, else NOP
    bc = make_learner("bc", seed=0, learning_rate=1e-2, network=SMALL)
    assert isinstance(bc, BC)
    for _ in range(300):
        figures = bc.update(batch(states(level), action))
    assert figures["accuracy"] == 1.0 and figures["nll"] < 0.1
    fresh = np.concatenate([np.linspace(0.0, 0.45, 50), np.linspace(0.55, 1.0, 50)])
    np.testing.assert_array_equal(bc.act(states(fresh)), np.where(fresh > 0.5, 2, 0))
    scores = bc.q_values(states(fresh))  # log π(a|s): the actions' scores
    np.testing.assert_allclose(np.exp(scores).sum(axis=1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(bc.behaviour_probs(states(fresh)), np.exp(scores), rtol=1e-5)
    assert np.exp(scores[[0, -1]].max(axis=1)).min() > 0.9  # confident far from 0.5


def test_bc_loss_is_the_weighted_negative_log_likelihood() -> None:
    rng = np.random.default_rng(1)
    obs = rng.random((6, 4, 10), dtype=np.float32)
    action, weights = np.array([0, 1, 2, 3, 4, 2]), np.array([1, 0.5, 1, 0.2, 1, 1])
    bc = make_learner("bc", seed=3, network=SMALL)
    log_pi = bc.q_values(obs).astype(np.float64)
    nll = -log_pi[np.arange(6), action]
    figures = bc.update(batch(obs, action, weights=weights))
    assert figures["loss"] == pytest.approx(float(np.mean(weights * nll)), rel=1e-5)
    np.testing.assert_allclose(bc.last_td_errors, nll, rtol=1e-5)  # PER: the worst imitated
    with pytest.raises(InputError, match="no TD target"):
        bc.td_target(batch(obs, action))


# ---------------------------------------------------------------------- filtered BC
def test_fbc_keeps_the_top_days() -> None:
    t = hand_transitions([-1.0, -3.0, -2.0, -5.0, -4.0])  # returns −1440, −4320, −2880 …
    figures = day_returns(t)
    np.testing.assert_allclose(figures.returns, [-1440, -4320, -2880, -7200, -5760])
    assert top_days(t, 40).tolist() == [DAY0, DAY0 + 2]  # ⌈0.4 · 5⌉ = 2 best
    assert top_days(t, 10).tolist() == [DAY0]  # ⌈0.5⌉ = 1
    assert top_days(t, 100).tolist() == list(DAY0 + np.arange(5))
    kept = select_days(t, top_days(t, 40))
    assert len(kept) == 2 * 1440 and set(kept.day.tolist()) == {DAY0, DAY0 + 2}
    assert kept.observations is t.observations  # shared, not copied
    np.testing.assert_array_equal(kept.obs([1440]), t.obs([2 * 1440]))  # day 2's first state
    # equal returns: the earlier day; an incomplete day is never ranked
    tied = hand_transitions([-2.0, -1.0, -1.0, 0.0], steps=[1440, 1440, 1440, 100])
    assert top_days(tied, 34).tolist() == [DAY0 + 1, DAY0 + 2]
    assert top_days(tied, 1).tolist() == [DAY0 + 1]
    with pytest.raises(InputError, match="percent"):
        top_days(t, 0)


# ---------------------------------------------------------------------- TOPR
def test_topr_weights_by_hand() -> None:
    advantage = torch.tensor([2.0, 0.5, -1.0, -1.0, -3.0, 0.0])
    ratio = torch.tensor([0.3, 4.0, 0.5, 2.0, 0.25, 0.1])  # π/μ
    log_mu = torch.log(torch.tensor([0.5, 0.1, 0.4, 0.2, 0.8, 0.9]))
    log_pi = log_mu + torch.log(ratio)
    weights = topr_weights(advantage, log_pi, log_mu)
    # positive days: A (no ratio); negative: A · min(1, π/μ)
    torch.testing.assert_close(weights, torch.tensor([2.0, 0.5, -0.5, -1.0, -0.75, 0.0]))


def test_topr_loss_and_gradient_by_hand() -> None:
    rng = np.random.default_rng(2)
    obs = rng.random((8, 4, 10), dtype=np.float32)
    action = np.array([0, 1, 2, 3, 4, 0, 1, 2])
    advantage = np.array([1.5, 0.2, -0.7, -2.0, 0.0, -1.0, 3.0, -0.1])
    is_weights = rng.uniform(0.5, 1.0, 8)
    topr = make_learner("topr", seed=0, network=SMALL)
    behaviour = make_learner("bc", seed=9, network=SMALL)  # another network: μ ≠ π
    assert isinstance(topr, TOPR)
    topr.set_behaviour(behaviour, warm_start=False)
    with torch.no_grad():
        x = torch.from_numpy(obs)
        pi = topr.online(x)[:, 0].softmax(dim=1).double().numpy()
        mu = behaviour.online(x)[:, 0].softmax(dim=1).double().numpy()
    rows = np.arange(8)
    ratio = pi[rows, action] / mu[rows, action]
    assert (ratio[advantage < 0] < 1).any() and (ratio[advantage < 0] > 1).any()
    c = np.where(advantage >= 0, advantage, advantage * np.minimum(1.0, ratio))
    expected = -np.mean(is_weights * c * np.log(pi[rows, action]))

    loss = topr.compute_loss(topr.tensors(batch(obs, action, advantage, is_weights)))
    assert float(loss.total.detach()) == pytest.approx(expected, rel=1e-5)
    # ∂L/∂b_a of the head's bias (no L2 on biases): −(1/B) Σ_i w_i c_i (1[a = a_i] − π_i(a))
    topr.backward(loss)
    onehot = np.eye(5)[action]
    grad = -np.mean((is_weights * c)[:, None] * (onehot - pi), axis=0)
    np.testing.assert_allclose(topr.online.q_head.bias.grad.numpy(), grad, atol=1e-6)


def test_topr_raises_the_actions_of_good_days_and_lowers_those_of_bad_days() -> None:
    obs = np.random.default_rng(3).random((10, 4, 10), dtype=np.float32)
    action = np.full(10, 3)
    for sign in (1.0, -1.0):
        topr = make_learner("topr", seed=0, learning_rate=1e-2, network=SMALL)
        before = topr.q_values(obs)[:, 3]
        for _ in range(20):
            topr.update(batch(obs, action, np.full(10, sign)))
        change = topr.q_values(obs)[:, 3] - before
        assert (np.sign(change) == sign).all()


def test_day_advantages_by_hand() -> None:
    t = hand_transitions([-1.0, -3.0, -2.0, -5.0, -4.0], steps=[1440] * 4 + [7])
    adv = day_advantages(t)  # the incomplete last day is left out
    returns = np.array([-1440.0, -4320.0, -2880.0, -7200.0])
    expected = (returns - returns.mean()) / returns.std()
    np.testing.assert_allclose(adv.advantage, expected)
    assert adv.baseline == pytest.approx(returns.mean()) and adv.days.tolist() == [
        DAY0 + i for i in range(4)
    ]
    np.testing.assert_allclose(adv.per_row[:1440], expected[0], rtol=1e-6)
    assert (adv.per_row[-7:] == 0).all()
    zero = day_advantages(t, baseline="zero", scale=False)
    np.testing.assert_allclose(zero.advantage, returns)  # every day negative without b


# ---------------------------------------------------------------------- configurations
@pytest.mark.parametrize(
    ("changes", "flag"),
    [
        ({"rho": -1.0}, "--rho"),
        ({"rho": float("inf")}, "--rho"),
        ({"k": 0}, "--k"),
        ({"k_candidates": ()}, "--k-candidates"),
        ({"k_candidates": (3, 3)}, "--k-candidates"),
        ({"k_days": 0}, "--k-days"),
        ({"subsample": 0}, "--subsample"),
        ({"subsample": 1441}, "--subsample"),
        ({"fbc_quantile": 0.0}, "--fbc-quantile"),
        ({"fbc_quantile": 101.0}, "--fbc-quantile"),
        ({"behaviour_steps": -1}, "--behaviour-steps"),
        ({"algo": "gail"}, "--algo"),
    ],
)
def test_bad_training_options_name_the_flag(changes: dict[str, object], flag: str) -> None:
    with pytest.raises(InputError, match=flag):
        TrainConfig(**changes)


def test_imitation_configs_are_checked_and_registered() -> None:
    assert TrainConfig(k_candidates=[1, 3]).k_candidates == (1, 3)  # a list from JSON
    with pytest.raises(InputError, match="top_percent"):
        FBCConfig(top_percent=0.0)
    with pytest.raises(InputError, match="baseline"):
        TOPRConfig(baseline="max")
    fbc = make_learner("fbc", top_percent=25.0)
    assert isinstance(fbc, FBC) and fbc.config.top_percent == 25.0
    with pytest.raises(InputError, match="top_percent"):
        make_learner("fbc", top_percent=-3.0)


# ---------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def small_set(generated, tmp_path_factory):
    """The session's four weeks, the last seven days relabelled as the evaluation split."""
    frame = generated.frame.copy()
    frame.loc[frame.index[-7 * 1440 :], "split"] = "eval"
    path = tmp_path_factory.mktemp("imitation") / "set"
    write_dataset(path, frame, {"source": "test"}, ACTIONS, 10.0)
    return path


@pytest.mark.parametrize("algo", ["bc", "fbc", "topr"])
def test_the_train_command_runs_each_baseline(algo, small_set, tmp_path, capsys) -> None:
    out = tmp_path / algo
    # each flag to the algorithm that uses it (the others refuse it: test_cli_unused_options)
    own = {"bc": [], "fbc": ["--fbc-quantile", "15"], "topr": ["--behaviour-steps", "8"]}[algo]
    status = main(
        ["train", "--algo", algo, "--steps", "12", "--log-every", "6", "--checkpoint-every",
         "6", "--eval-days", "1", *own, "--data", str(small_set), "--out", str(out)]
    )  # fmt: skip
    captured = capsys.readouterr()
    printed = captured.out
    assert status == 0
    assert f"trained {algo} (pi1, uniform replay) to update 12" in printed
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    last = [line for line in lines if line["kind"] == "eval"][-1]
    broke = last["minutes_below_safety"] + last["minutes_overflow"] > 0
    assert ("warning: the policy broke the tank's limits" in captured.err) == broke
    policy = Learner.load(out / "policy.pt")
    assert type(policy) is {"bc": BC, "fbc": FBC, "topr": TOPR}[algo]
    assert policy.meta["algo"] == algo and policy.n_updates == 12
    if algo == "fbc":
        transitions = Transitions.load(small_set, "pi1")
        figures = day_returns(transitions)
        best = figures.days[np.argsort(-figures.returns)[: math.ceil(0.15 * 21)]]
        expected = [str(np.datetime64(int(d), "D")) for d in np.sort(best)]
        assert policy.meta["fbc_days"] == expected and len(expected) == 4
        assert "the 4 best days of the top 15 %" in printed
    if algo == "topr":
        assert Learner.load(out / "behaviour.pt").n_updates == 8
        lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
        assert lines[0]["kind"] == "behaviour" and lines[0]["updates"] == 8
        assert "μ from BC after 8 updates" in printed


def test_topr_resumes_to_the_same_result(small_set, tmp_path) -> None:
    config = TrainConfig(algo="topr", steps=20, checkpoint_every=10, log_every=10,
                         eval_days=0, behaviour_steps=10)  # fmt: skip
    train(small_set, tmp_path / "whole", config)

    class KilledError(Exception):
        pass

    def kill_at_15(step, figures):
        if step == 15:
            raise KilledError

    with pytest.raises(KilledError):
        train(small_set, tmp_path / "broken", config, progress=kill_at_15)
    train(small_set, tmp_path / "broken", config, resume=True)
    whole = torch.load(tmp_path / "whole" / "policy.pt", weights_only=True)
    resumed = torch.load(tmp_path / "broken" / "policy.pt", weights_only=True)
    for key, tensor in whole["weights"].items():
        assert torch.equal(tensor, resumed["weights"][key]), key
    metrics = [(tmp_path / run / "metrics.jsonl").read_text() for run in ("whole", "broken")]
    assert metrics[0] == metrics[1]
