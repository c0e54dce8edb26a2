"""The learners: Q-network shape and equations, TD targets by hand, convergence to Q* on a
tiny chain, BCQ's support constraint, L2 on the dense layers only, artifacts, checkpoints.

Tests about an update rule use small networks (the rule does not depend on the size).
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from policies.learners import (
    ALGORITHMS,
    BC,
    BCQ,
    CQL,
    DQN,
    FBC,
    REM,
    TOPR,
    BCQConfig,
    DoubleDQN,
    DQNConfig,
    Learner,
    REMConfig,
    make_learner,
)
from policies.learners.base import ARTIFACT_FORMAT, ARTIFACT_VERSION, registered_learners
from policies.networks import QNetwork, QNetworkConfig
from simulator.errors import InputError
from simulator.problem import ProblemConfig

SMALL: dict[str, Any] = {"lstm_hidden": 6, "hidden": (8,)}
STACK, FEATURES = 4, 10


@pytest.fixture(autouse=True, scope="module")
def one_thread() -> Iterator[None]:
    """Small networks run fastest on one thread (see benchmarks/bench_training.py)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@dataclass(frozen=True)
class Batch:
    """The replay layer's batch, as the learners read it."""

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    done: np.ndarray
    weights: np.ndarray


def random_batch(rng: np.random.Generator, n: int = 7, n_actions: int = 5) -> Batch:
    return Batch(
        obs=rng.random((n, STACK, FEATURES), dtype=np.float32),
        action=rng.integers(0, n_actions, n),
        reward=rng.normal(size=n).astype(np.float32),
        next_obs=rng.random((n, STACK, FEATURES), dtype=np.float32),
        done=(np.arange(n) % 3 == 0).astype(np.float32),
        weights=rng.uniform(0.2, 1.0, n).astype(np.float32),
    )


# ---------------------------------------------------------------------- numpy reference
def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def reference_q(net: QNetwork, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Q (B, heads, A) and imitation logits by the LSTM equations, in float64 numpy."""
    p = {k: v.detach().double().numpy() for k, v in net.state_dict().items()}
    c = net.config
    h = np.zeros((obs.shape[0], c.lstm_hidden))
    cell = np.zeros_like(h)
    for t in range(obs.shape[1]):
        gates = obs[:, t] @ p["lstm.weight_ih_l0"].T + p["lstm.bias_ih_l0"]
        gates += h @ p["lstm.weight_hh_l0"].T + p["lstm.bias_hh_l0"]
        i, f, g, o = np.split(gates, 4, axis=1)  # torch's gate order
        cell = _sigmoid(f) * cell + _sigmoid(i) * np.tanh(g)
        h = _sigmoid(o) * np.tanh(cell)
    z = h
    for k in range(len(c.hidden)):
        z = np.maximum(z @ p[f"dense.{2 * k}.weight"].T + p[f"dense.{2 * k}.bias"], 0.0)
    q = (z @ p["q_head.weight"].T + p["q_head.bias"]).reshape(-1, c.heads, c.n_actions)
    logits = z @ p["imitation.weight"].T + p["imitation.bias"] if c.imitation_head else None
    return q, logits


def perturb(learner: Learner, seed: int = 1) -> None:
    """Move the online network away from the target one (so Double DQN differs from DQN)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in learner.online.parameters():
            p.add_(torch.randn(p.shape, generator=gen))


# ---------------------------------------------------------------------- network
def test_network_defaults_are_table_1_on_the_reference_problem() -> None:
    c = QNetworkConfig()
    problem = ProblemConfig()
    assert (c.n_features, c.stack, c.n_actions) == (problem.n_features, problem.stack, 5)
    assert (c.lstm_hidden, c.hidden, c.heads, c.activation) == (100, (100, 100), 1, "relu")
    assert REMConfig().network.heads == 5
    assert BCQConfig().network.imitation_head


def test_network_output_shapes_and_equations() -> None:
    torch.manual_seed(0)
    net = QNetwork(QNetworkConfig(heads=3, imitation_head=True, **SMALL))
    obs = np.random.default_rng(0).random((9, STACK, FEATURES), dtype=np.float32)
    q, logits = net.q_and_logits(torch.from_numpy(obs))
    assert q.shape == (9, 3, 5) and logits.shape == (9, 5)
    ref_q, ref_logits = reference_q(net, obs.astype(np.float64))
    np.testing.assert_allclose(q.detach().numpy(), ref_q, atol=1e-5)
    np.testing.assert_allclose(logits.detach().numpy(), ref_logits, atol=1e-5)
    assert net(torch.from_numpy(obs)).shape == (9, 3, 5)


def test_paper_network_size() -> None:
    net = QNetwork()
    lstm = 4 * 100 * (10 + 100) + 2 * 4 * 100
    dense = (100 * 100 + 100) * 2 + 100 * 5 + 5
    assert sum(p.numel() for p in net.parameters()) == lstm + dense
    assert net(torch.zeros(36, 4, 10)).shape == (36, 1, 5)


def test_mlp_encoder_reads_the_flattened_stack() -> None:
    """The MLP network of the d3rlpy comparison: 40 → 100 → 100 → Q(5) + imitation(5)."""
    net = QNetwork(QNetworkConfig(encoder="mlp", imitation_head=True))
    assert net.lstm is None
    sizes = (40 * 100 + 100) + (100 * 100 + 100) + 2 * (100 * 5 + 5)
    assert sum(p.numel() for p in net.parameters()) == sizes == 15_210
    obs = torch.rand(3, 4, 10)
    first = net.dense[1]  # Flatten, then the first Linear
    assert isinstance(first, torch.nn.Linear)
    z = obs.reshape(3, 40) @ first.weight.T + first.bias
    torch.testing.assert_close(net.dense[2](z), net.dense[:3](obs))
    q, logits = net.q_and_logits(obs)
    assert q.shape == (3, 1, 5) and logits.shape == (3, 5)
    bcq = make_learner("bcq", seed=0, network={"encoder": "mlp"})
    assert set(bcq.update(random_batch(np.random.default_rng(0), 8))) >= {"loss", "q_mean"}


@pytest.mark.parametrize(
    "changes",
    [
        {"heads": 0},
        {"hidden": (8, -1)},
        {"activation": "swish"},
        {"n_actions": 1},
        {"encoder": "gru"},
    ],
)
def test_network_config_is_checked(changes: dict[str, object]) -> None:
    with pytest.raises(InputError):
        replace(QNetworkConfig(), **changes)


# ---------------------------------------------------------------------- factory, configs
def test_make_learner_builds_each_algorithm_with_table_1_defaults() -> None:
    assert ALGORITHMS == ("dqn", "ddqn", "rem", "bcq", "cql", "bc", "fbc", "topr")
    classes = {
        "dqn": DQN, "ddqn": DoubleDQN, "rem": REM, "bcq": BCQ, "cql": CQL, "bc": BC, "fbc": FBC,
        "topr": TOPR,
    }  # fmt: skip
    for algo in ("dqn", "ddqn", "rem", "bcq"):  # the DQN family (imitation: test_imitation)
        learner = make_learner(algo, seed=0)
        assert type(learner) is classes[algo] and learner.algo == algo
        c = learner.config
        assert (c.batch_size, c.gamma, c.learning_rate, c.l2) == (36, 0.99, 3e-5, 1e-6)
        assert c.target_update_interval == 12_000
        assert c.loss == ("mse" if algo == "bcq" else "huber")
    bcq = make_learner("bcq")
    assert isinstance(bcq, BCQ) and bcq.config.threshold == 0.3
    cql = make_learner("cql")  # Double DQN with α = 1 (d3rlpy's DiscreteCQL default)
    assert isinstance(cql, DoubleDQN) and cql.config.cql_alpha == 1.0
    assert {make_learner(a).config.cql_alpha for a in ("dqn", "ddqn", "rem", "bcq")} == {0.0}
    assert registered_learners() == {algo: classes[algo] for algo in ALGORITHMS}


def test_make_learner_overrides_and_network_mapping() -> None:
    rem = make_learner("rem", seed=3, learning_rate=1e-3, network={"lstm_hidden": 8})
    assert rem.config.learning_rate == 1e-3
    assert rem.config.network.lstm_hidden == 8 and rem.config.network.heads == 5
    assert rem.online.lstm.hidden_size == 8
    bcq = make_learner("bcq", network={"hidden": (4,)})
    assert bcq.config.network.imitation_head and bcq.online.imitation is not None


def test_make_learner_rejects_unknown_names_and_values() -> None:
    with pytest.raises(InputError, match="dqn, ddqn, rem, bcq"):
        make_learner("sac")
    with pytest.raises(InputError, match="learning_rte"):
        make_learner("dqn", learning_rte=1e-3)
    with pytest.raises(InputError, match="lstm_hiden"):
        make_learner("dqn", network={"lstm_hiden": 4})
    for algo, changes in [
        ("dqn", {"gamma": 1.5}),
        ("dqn", {"loss": "l1"}),
        ("dqn", {"target_update_interval": 0}),
        ("bcq", {"threshold": 1.0}),
    ]:
        with pytest.raises(InputError):
            make_learner(algo, **changes)
    with pytest.raises(InputError, match="one Q-head"):
        make_learner("dqn", network={"heads": 5})
    with pytest.raises(InputError, match="imitation_head"):
        make_learner("bcq", network={"imitation_head": False})


def test_config_round_trips_through_json() -> None:
    config = BCQConfig(threshold=0.2, network=QNetworkConfig(imitation_head=True, **SMALL))
    data = json.loads(json.dumps(config.to_dict()))
    assert BCQConfig.from_dict(data) == config
    with pytest.raises(InputError, match="unknown keys"):
        DQNConfig.from_dict({**DQNConfig().to_dict(), "tau": 0.1})


def test_batch_and_observation_shapes_are_checked() -> None:
    learner = make_learner("dqn", network=SMALL)
    batch = random_batch(np.random.default_rng(0))
    with pytest.raises(InputError, match="next_obs"):
        learner.update(replace(batch, next_obs=batch.next_obs[:, :3]))
    with pytest.raises(InputError, match="weights"):
        learner.update(replace(batch, weights=batch.weights[:-1]))
    with pytest.raises(InputError, match="expected"):
        learner.act(np.zeros((4, 10), dtype=np.float32))


# ---------------------------------------------------------------------- one harness
@pytest.mark.parametrize("algo", ALGORITHMS)
def test_update_figures_act_and_q_values(algo: str) -> None:
    learner = make_learner(algo, seed=0, network=SMALL)
    batch = random_batch(np.random.default_rng(1))
    figures = learner.update(batch)
    assert {"loss", "q_mean", "td_abs_mean"} <= set(figures)
    assert all(isinstance(v, float) and np.isfinite(v) for v in figures.values())
    assert learner.n_updates == 1
    td = learner.last_td_errors
    assert td.shape == (7,) and td.dtype == np.float32 and (td >= 0).all()
    assert figures["td_abs_mean"] == pytest.approx(float(td.mean()), rel=1e-5)
    q_taken = learner.last_q_values
    assert q_taken.shape == (7,) and q_taken.dtype == np.float32
    assert figures["q_mean"] == pytest.approx(float(q_taken.mean()), rel=1e-5, abs=1e-7)
    q = learner.q_values(batch.obs)
    actions = learner.act(batch.obs)
    assert q.shape == (7, 5) and q.dtype == np.float32
    assert actions.shape == (7,) and actions.dtype == np.int64
    if algo != "bcq":
        np.testing.assert_array_equal(actions, q.argmax(axis=1))


def test_rem_acts_on_the_head_mean() -> None:
    learner = make_learner("rem", seed=0, network=SMALL)
    perturb(learner)
    obs = np.random.default_rng(2).random((11, STACK, FEATURES), dtype=np.float32)
    heads = learner.online(torch.from_numpy(obs)).detach().numpy()
    np.testing.assert_allclose(learner.q_values(obs), heads.mean(axis=1), atol=1e-6)
    np.testing.assert_array_equal(learner.act(obs), heads.mean(axis=1).argmax(axis=1))


# ---------------------------------------------------------------------- TD targets by hand
def test_dqn_and_double_dqn_targets_by_hand() -> None:
    rng = np.random.default_rng(3)
    batch = random_batch(rng, n=16)
    gamma = 0.9
    dqn = make_learner("dqn", seed=0, gamma=gamma, network=SMALL)
    ddqn = make_learner("ddqn", seed=0, gamma=gamma, network=SMALL)
    perturb(dqn)
    perturb(ddqn)
    q_target, _ = reference_q(dqn.target, batch.next_obs.astype(np.float64))
    q_online, _ = reference_q(dqn.online, batch.next_obs.astype(np.float64))
    bootstrap = gamma * (1.0 - batch.done)
    y_dqn = batch.reward + bootstrap * q_target[:, 0].max(axis=1)
    best = q_online[:, 0].argmax(axis=1)
    y_ddqn = batch.reward + bootstrap * q_target[:, 0][np.arange(16), best]
    np.testing.assert_allclose(dqn.td_target(batch), y_dqn, atol=1e-5)
    np.testing.assert_allclose(ddqn.td_target(batch), y_ddqn, atol=1e-5)
    assert not np.allclose(y_dqn, y_ddqn)  # the online network picks other actions

    # the update's loss: importance-weighted Huber of y − Q(s, a)
    q_now, _ = reference_q(ddqn.online, batch.obs.astype(np.float64))
    td = y_ddqn - q_now[:, 0][np.arange(16), batch.action]
    huber = np.where(np.abs(td) <= 1.0, 0.5 * td**2, np.abs(td) - 0.5)
    figures = ddqn.update(batch)
    np.testing.assert_allclose(ddqn.last_td_errors, np.abs(td), atol=1e-5)
    assert figures["loss"] == pytest.approx(float(np.mean(batch.weights * huber)), rel=1e-5)


def test_the_conservative_term_by_hand() -> None:
    """CQL: loss = mean w·[Huber(y − Q(s, a)) + α(log Σ_a' exp Q(s, a') − Q(s, a))]."""
    batch = random_batch(np.random.default_rng(7), n=10)
    alpha = 0.7
    cql = make_learner("cql", seed=0, gamma=0.9, cql_alpha=alpha, network=SMALL)
    perturb(cql)
    y = cql.td_target(batch)  # Double DQN's, checked by hand above
    q_now, _ = reference_q(cql.online, batch.obs.astype(np.float64))
    q_all = q_now[:, 0]
    q = q_all[np.arange(10), batch.action]
    td = y - q
    huber = np.where(np.abs(td) <= 1.0, 0.5 * td**2, np.abs(td) - 0.5)
    peak = q_all.max(axis=1)
    gap = peak + np.log(np.exp(q_all - peak[:, None]).sum(axis=1)) - q
    assert (gap > 0).all()  # log-sum-exp exceeds every single term
    figures = cql.update(batch)
    assert figures["td_loss"] == pytest.approx(float(np.mean(batch.weights * huber)), rel=1e-5)
    assert figures["cql_gap"] == pytest.approx(float(np.mean(batch.weights * gap)), rel=1e-5)
    expected = np.mean(batch.weights * (huber + alpha * gap))
    assert figures["loss"] == pytest.approx(float(expected), rel=1e-5)


@pytest.mark.parametrize("algo", ["rem", "ddqn"])
def test_the_conservative_term_makes_the_logged_action_the_greedy_one(algo: str) -> None:
    """With every reward 0 and terminal, the TD loss holds Q(s, a_data) at 0 and leaves the
    other actions free; α pushes them below it, so the greedy action becomes the logged
    one, which without the term it is not."""
    rng = np.random.default_rng(11)
    n = 6
    batch = replace(
        random_batch(rng, n=n),
        action=np.arange(n) % 5,
        reward=np.zeros(n, np.float32),
        done=np.ones(n, np.float32),
        weights=np.ones(n, np.float32),
    )
    matches = {}
    for alpha in (0.0, 2.0):
        learner = make_learner(algo, seed=0, learning_rate=3e-3, cql_alpha=alpha, network=SMALL)
        for _ in range(300):
            figures = learner.update(batch)
        matches[alpha] = int((learner.act(batch.obs) == batch.action).sum())
        if alpha:
            assert figures["cql_gap"] < 0.3  # from log 5 ≈ 1.61 at the start
    assert matches[2.0] == n and matches[0.0] < n


def test_bcq_carries_the_conservative_term_beside_its_own() -> None:
    batch = random_batch(np.random.default_rng(5), n=8)
    plain = make_learner("bcq", seed=0, network=SMALL).update(batch)
    conservative = make_learner("bcq", seed=0, cql_alpha=0.5, network=SMALL).update(batch)
    assert conservative["loss"] == pytest.approx(plain["loss"] + 0.5 * conservative["cql_gap"])
    assert conservative["imitation_loss"] == pytest.approx(plain["imitation_loss"])


def test_cql_needs_a_positive_alpha_and_no_config_a_negative_one() -> None:
    with pytest.raises(InputError, match="CQL needs α > 0"):
        make_learner("cql", cql_alpha=0.0)
    with pytest.raises(InputError, match=r"cql_alpha is -1\.0: it must be a finite number >= 0"):
        make_learner("rem", cql_alpha=-1.0)


def test_rem_target_by_hand_for_a_given_alpha() -> None:
    batch = random_batch(np.random.default_rng(4), n=12)
    rem = make_learner("rem", seed=0, gamma=0.95, network=SMALL)
    perturb(rem)
    alpha = np.array([0.1, 0.4, 0.0, 0.3, 0.2])
    q_target, _ = reference_q(rem.target, batch.next_obs.astype(np.float64))
    mixture = np.einsum("k,bka->ba", alpha, q_target)
    y = batch.reward + 0.95 * (1.0 - batch.done) * mixture.max(axis=1)
    assert isinstance(rem, REM)
    np.testing.assert_allclose(rem.td_target(batch, alpha), y, atol=1e-5)
    # not the mixture of the maxima, nor the head mean
    assert not np.allclose(y, batch.reward + 0.95 * (1 - batch.done) * (q_target.max(2) @ alpha))
    assert not np.allclose(rem.td_target(batch), y)

    q_now, _ = reference_q(rem.online, batch.obs.astype(np.float64))
    q_alpha = np.einsum("k,bka->ba", alpha, q_now)[np.arange(12), batch.action]
    rem.update(batch, alpha=alpha)
    np.testing.assert_allclose(rem.last_td_errors, np.abs(y - q_alpha), atol=1e-5)
    with pytest.raises(InputError, match="alpha"):
        rem.update(batch, alpha=[0.5, 0.5])


def test_rem_draws_one_alpha_per_update_from_its_generator() -> None:
    batch = random_batch(np.random.default_rng(5), n=10)
    rem = make_learner("rem", seed=7, network=SMALL)
    perturb(rem)
    gen = torch.Generator().manual_seed(7)
    u = torch.rand(5, generator=gen).numpy().astype(np.float64)
    alpha = u / u.sum()
    q_target, _ = reference_q(rem.target, batch.next_obs.astype(np.float64))
    y = batch.reward + 0.99 * (1 - batch.done) * np.einsum("k,bka->ba", alpha, q_target).max(1)
    q_now, _ = reference_q(rem.online, batch.obs.astype(np.float64))
    q_alpha = np.einsum("k,bka->ba", alpha, q_now)[np.arange(10), batch.action]
    rem.update(batch)
    np.testing.assert_allclose(rem.last_td_errors, np.abs(y - q_alpha), atol=1e-5)
    torch.rand(5, generator=gen)  # the second update draws the next five numbers
    rem.update(batch)
    assert torch.equal(rem.generator.get_state(), gen.get_state())


def test_bcq_mask_is_the_threshold_rule() -> None:
    bcq = make_learner("bcq", seed=0, network=SMALL)
    assert isinstance(bcq, BCQ)
    ratios = np.array([[1.0, 0.3001, 0.2999, 0.5, 0.01], [0.31, 1.0, 1.0, 0.29, 0.0001]])
    logits = torch.from_numpy(np.log(ratios) + np.array([[0.7], [-2.0]]))
    expected = np.array([[1, 1, 0, 1, 0], [1, 1, 1, 0, 0]], dtype=bool)
    np.testing.assert_array_equal(bcq.allowed(logits).numpy(), expected)

    random_logits = np.random.default_rng(6).normal(0.0, 1.5, (2000, 5))
    pi = np.exp(random_logits) / np.exp(random_logits).sum(axis=1, keepdims=True)
    ratio = pi / pi.max(axis=1, keepdims=True)
    clear = np.abs(ratio - 0.3) > 1e-6
    mask = bcq.allowed(torch.from_numpy(random_logits)).numpy()
    np.testing.assert_array_equal(mask[clear], (ratio > 0.3)[clear])

    perturb(bcq)  # varied imitation logits over observations
    obs = np.random.default_rng(7).random((200, STACK, FEATURES), dtype=np.float32)
    probs = bcq.behaviour_probs(obs)
    ratio = probs / probs.max(axis=1, keepdims=True)
    clear = np.abs(ratio - 0.3) > 1e-4
    np.testing.assert_array_equal(bcq.allowed_actions(obs)[clear], (ratio > 0.3)[clear])
    assert 0.25 < (ratio > 0.3).mean() < 0.9  # the test sees both outcomes


def test_bcq_target_and_loss_by_hand() -> None:
    batch = random_batch(np.random.default_rng(8), n=16)
    bcq = make_learner("bcq", seed=0, gamma=0.9, network=SMALL)
    perturb(bcq)
    with torch.no_grad():
        bcq.online.imitation.weight.mul_(10.0)  # type: ignore[union-attr]
    q_target, _ = reference_q(bcq.target, batch.next_obs.astype(np.float64))
    q_next, logits_next = reference_q(bcq.online, batch.next_obs.astype(np.float64))
    assert logits_next is not None
    pi = np.exp(logits_next - logits_next.max(1, keepdims=True))
    allowed = pi / pi.max(1, keepdims=True) > 0.3
    best = np.where(allowed, q_next[:, 0], -np.inf).argmax(axis=1)
    assert (best != q_next[:, 0].argmax(axis=1)).any()  # the mask changes some choices
    y = batch.reward + 0.9 * (1 - batch.done) * q_target[:, 0][np.arange(16), best]
    np.testing.assert_allclose(bcq.td_target(batch), y, atol=1e-5)

    q_all, logits = reference_q(bcq.online, batch.obs.astype(np.float64))
    assert logits is not None
    q = q_all[:, 0][np.arange(16), batch.action]
    log_pi = logits - logits.max(1, keepdims=True)
    log_pi -= np.log(np.exp(log_pi).sum(1, keepdims=True))
    nll = -log_pi[np.arange(16), batch.action]
    per_sample = (y - q) ** 2 + nll + 1e-2 * (logits**2).mean(axis=1)
    figures = bcq.update(batch)
    assert figures["loss"] == pytest.approx(float(np.mean(batch.weights * per_sample)), rel=1e-5)
    assert figures["imitation_loss"] == pytest.approx(float(np.mean(batch.weights * nll)), 1e-5)
    np.testing.assert_allclose(bcq.last_td_errors, np.abs(y - q), atol=1e-4)


# ---------------------------------------------------------------------- convergence
GAMMA = 0.9
CHAIN_NEXT = np.array([[0, 1], [0, 2], [1, 0]])  # s2 with action 1 ends the episode
CHAIN_REWARD = np.array([[0.2, 0.0], [0.0, 0.0], [0.0, 1.0]])
CHAIN_DONE = np.array([[0, 0], [0, 0], [0, 1]])


def encode(states: np.ndarray) -> np.ndarray:
    """One-hot state in feature ``s`` of each of the four stacked observations."""
    obs = np.zeros((len(states), STACK, FEATURES), dtype=np.float32)
    obs[np.arange(len(states)), :, states] = 1.0
    return obs


def chain_q_star() -> np.ndarray:
    q = np.zeros((3, 2))
    for _ in range(500):  # value iteration; γ^500 is nothing
        q = CHAIN_REWARD + GAMMA * (1 - CHAIN_DONE) * q.max(axis=1)[CHAIN_NEXT]
    return q


def chain_batch(states: np.ndarray, actions: np.ndarray) -> Batch:
    return Batch(
        obs=encode(states),
        action=actions,
        reward=CHAIN_REWARD[states, actions].astype(np.float32),
        next_obs=encode(CHAIN_NEXT[states, actions]),
        done=CHAIN_DONE[states, actions].astype(np.float32),
        weights=np.ones(len(states), dtype=np.float32),
    )


@pytest.mark.parametrize(
    ("algo", "lr", "interval"), [("dqn", 1e-2, 25), ("ddqn", 1e-2, 25), ("rem", 5e-3, 15)]
)
def test_converges_to_q_star_on_a_chain(algo: str, lr: float, interval: int) -> None:
    q_star = chain_q_star()
    # the optimum stays in s0 (0.2 a step), so values reach 2 and actions disagree by state
    np.testing.assert_allclose(q_star, [[2.0, 1.62], [1.8, 1.458], [1.62, 1.0]], atol=1e-9)
    states, actions = np.repeat(np.arange(3), 2), np.tile(np.arange(2), 3)
    batch = chain_batch(states, actions)  # every (s, a) once
    learner = make_learner(
        algo,
        seed=0,
        gamma=GAMMA,
        learning_rate=lr,
        target_update_interval=interval,
        network={"lstm_hidden": 16, "hidden": (32,), "n_actions": 2},
    )
    for _ in range(1500):
        learner.update(batch)
    np.testing.assert_allclose(learner.q_values(encode(np.arange(3))), q_star, atol=0.05)
    np.testing.assert_array_equal(learner.act(encode(np.arange(3))), q_star.argmax(axis=1))


def test_bcq_never_picks_an_action_the_data_does_not_show() -> None:
    support = {0: [1], 1: [0, 2], 2: [3]}  # of 5 actions; action 4 is never logged
    states = np.array([s for s, acts in support.items() for _ in acts])
    actions = np.array([a for acts in support.values() for a in acts])
    nxt = {(0, 1): 1, (1, 0): 0, (1, 2): 2, (2, 3): 0}
    reward = {(0, 1): 0.0, (1, 0): 0.1, (1, 2): 0.0, (2, 3): 1.0}
    batch = Batch(
        obs=encode(states),
        action=actions,
        reward=np.array([reward[k] for k in zip(states, actions, strict=True)], np.float32),
        next_obs=encode(np.array([nxt[k] for k in zip(states, actions, strict=True)])),
        done=np.zeros(len(states), np.float32),
        weights=np.ones(len(states), np.float32),
    )
    bcq = make_learner(
        "bcq",
        seed=0,
        gamma=0.9,
        learning_rate=1e-2,
        target_update_interval=20,
        network={"lstm_hidden": 16, "hidden": (32,)},
    )
    assert isinstance(bcq, BCQ)
    with torch.no_grad():  # an unseen action that looks excellent: what BCQ must not take
        bcq.online.q_head.bias[4] = 100.0
    bcq.sync_target()
    for _ in range(800):
        bcq.update(batch)
    obs = encode(np.arange(3))
    assert (bcq.q_values(obs).argmax(axis=1) == 4).all()  # a greedy policy would take it
    allowed = bcq.allowed_actions(obs)
    for s, acts in support.items():
        assert sorted(np.flatnonzero(allowed[s])) == acts
        assert bcq.act(obs)[s] in acts
    q = bcq.q_values(obs)
    # the masked target never bootstraps from action 4: values stay near Q* (< 1/(1 − γ))
    assert np.abs(q[states, actions]).max() < 10.0


# ---------------------------------------------------------------------- L2
def test_l2_acts_on_the_dense_weights_only() -> None:
    net = make_learner("bcq", network=SMALL).online
    named = {id(p): name for name, p in net.named_parameters()}
    penalised = sorted(named[id(w)] for w in net.dense_weights())
    assert penalised == ["dense.0.weight", "imitation.weight", "q_head.weight"]

    batch = random_batch(np.random.default_rng(9))
    plain = make_learner("dqn", seed=0, l2=0.0, network=SMALL)
    heavy = make_learner("dqn", seed=0, l2=10.0, network=SMALL)
    plain.update(batch)
    heavy.update(batch)
    for (name, p), q in zip(
        plain.online.named_parameters(), heavy.online.parameters(), strict=True
    ):
        if name.endswith("weight") and not name.startswith("lstm"):
            assert not torch.equal(p, q), name
        else:  # the LSTM and every bias see the same gradient with or without L2
            assert torch.equal(p, q), name


def test_l2_equals_an_explicit_penalty_in_the_loss() -> None:
    batch = random_batch(np.random.default_rng(10))
    learner = make_learner("ddqn", seed=0, l2=0.05, network=SMALL)
    reference = make_learner("ddqn", seed=0, l2=0.0, network=SMALL)
    learner.update(batch)
    loss = reference.compute_loss(reference.tensors(batch))
    total = loss.total + 0.05 * reference.online.l2_penalty()
    reference.optimizer.zero_grad()
    torch.autograd.backward(total)
    reference.optimizer.step()
    for p, q in zip(learner.online.parameters(), reference.online.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7)


# ---------------------------------------------------------------------- artifacts
@pytest.mark.parametrize("algo", ALGORITHMS)
def test_save_and_load_give_the_same_policy(algo: str, tmp_path: Path) -> None:
    learner = make_learner(algo, seed=4, network=SMALL)
    batch = random_batch(np.random.default_rng(11))
    for _ in range(3):
        learner.update(batch)
    meta = {"problem": ProblemConfig().to_dict(), "dataset_sha256": "ab" * 32}
    path = tmp_path / "policy.pt"
    learner.save(path, meta)
    assert [p.name for p in tmp_path.iterdir()] == ["policy.pt"]  # no temporary file left

    raw = torch.load(path, weights_only=True)  # tensors and plain data only
    assert (raw["format"], raw["version"], raw["algo"]) == (ARTIFACT_FORMAT, ARTIFACT_VERSION, algo)

    loaded = Learner.load(path)
    assert type(loaded) is type(learner) and loaded.config == learner.config
    assert loaded.n_updates == 3 and loaded.meta == json.loads(json.dumps(meta))
    np.testing.assert_array_equal(loaded.q_values(batch.obs), learner.q_values(batch.obs))
    np.testing.assert_array_equal(loaded.act(batch.obs), learner.act(batch.obs))
    assert type(type(learner).load(path)) is type(learner)


def test_load_refuses_other_files_and_classes(tmp_path: Path) -> None:
    path = tmp_path / "dqn.pt"
    make_learner("dqn", network=SMALL).save(path)
    with pytest.raises(InputError, match="not a REM"):
        REM.load(path)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match=r"junk\.pt"):
        Learner.load(tmp_path / "junk.pt")
    payload = torch.load(path, weights_only=True)
    torch.save({**payload, "version": 99}, tmp_path / "future.pt")
    with pytest.raises(InputError, match="version 99"):
        Learner.load(tmp_path / "future.pt")
    with pytest.raises(InputError, match="JSON"):
        make_learner("dqn", network=SMALL).save(tmp_path / "x.pt", {"bad": np.float32(1)})


# ---------------------------------------------------------------------- checkpoints
@pytest.mark.parametrize("algo", ALGORITHMS)
def test_resume_from_state_dict_is_bit_identical(algo: str) -> None:
    rng = np.random.default_rng(12)
    batches = [random_batch(rng) for _ in range(10)]
    run = make_learner(algo, seed=5, target_update_interval=3, network=SMALL)
    for b in batches[:5]:
        run.update(b)
    buffer = io.BytesIO()
    torch.save(run.state_dict(), buffer)  # as a checkpoint file would hold it
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    unbroken = [run.update(b) for b in batches[5:]]

    resumed = make_learner(algo, seed=99, target_update_interval=3, network=SMALL)
    resumed.load_state_dict(state)
    assert resumed.n_updates == 5
    again = [resumed.update(b) for b in batches[5:]]
    assert again == unbroken
    np.testing.assert_array_equal(resumed.last_td_errors, run.last_td_errors)
    for net in ("online", "target"):
        for p, q in zip(
            getattr(run, net).parameters(), getattr(resumed, net).parameters(), strict=True
        ):
            assert torch.equal(p, q)
    assert torch.equal(run.generator.get_state(), resumed.generator.get_state())


def test_state_dict_is_a_snapshot_and_refuses_another_configuration() -> None:
    learner = make_learner("rem", seed=0, network=SMALL)
    state = learner.state_dict()
    before = state["online"]["q_head.weight"].clone()
    learner.update(random_batch(np.random.default_rng(13)))
    assert torch.equal(state["online"]["q_head.weight"], before)
    with pytest.raises(InputError, match="another configuration"):
        make_learner("rem", seed=0, gamma=0.5, network=SMALL).load_state_dict(state)
    with pytest.raises(InputError, match="cannot resume"):
        make_learner("dqn", seed=0, network=SMALL).load_state_dict(state)
    as_json = {**state, "config": json.loads(json.dumps(state["config"]))}  # tuples → lists
    make_learner("rem", seed=1, network=SMALL).load_state_dict(as_json)


def test_target_network_is_copied_every_interval() -> None:
    learner = make_learner("dqn", seed=0, target_update_interval=4, network=SMALL)
    batch = random_batch(np.random.default_rng(14))
    start = learner.target.state_dict()["q_head.weight"].clone()
    for _ in range(3):
        learner.update(batch)
    assert torch.equal(learner.target.state_dict()["q_head.weight"], start)
    learner.update(batch)
    for p, q in zip(learner.online.parameters(), learner.target.parameters(), strict=True):
        assert torch.equal(p, q)
    assert not any(p.requires_grad for p in learner.target.parameters())
