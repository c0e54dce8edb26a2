"""SIMIL: the k-NN vote on hand-made demonstrations, the density bonus, k selection, the
transitions the k-NN policy makes in the simulator, the saved policy, SIMIL + REM end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch

from app.cli import main
from policies.learners import REM, Learner
from policies.simil import (
    PHI_FEATURES,
    Demonstrations,
    DensityBonus,
    KSelection,
    SimilConfig,
    SimilPolicy,
    SimilRollouts,
    augment_rewards,
    collect_transitions,
    phi_columns,
    select_k,
    validation_days,
)
from policies.training import TrainConfig, train
from simulator.dataset import write_dataset
from simulator.env import EnvConfig, PumpSchedulingVectorEnv
from simulator.errors import InputError
from simulator.problem import ProblemConfig

ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")
NOP, NP1, NP2, NP3, NP4 = range(5)
PROBLEM = ProblemConfig()
FAST = SimilConfig(k=3, subsample_minutes=30, kde_max_points=400)


def demos(rows: list[tuple[str, float, float, int]]) -> Demonstrations:
    """Demonstrations from (timestamp, level m, demand m³/h, action) rows."""
    times, level, demand, action = zip(*rows, strict=True)
    return Demonstrations.from_arrays(list(times), level, demand, list(action))


def obs_of(rows: list[tuple[str, float, float]]) -> np.ndarray:
    """(B, 4, 10) observation stacks whose latest observation has these φ inputs."""
    probe = demos([(t, h, q, 0) for t, h, q in rows]).phi(PROBLEM)
    obs = np.zeros((len(rows), PROBLEM.stack, PROBLEM.n_features), dtype=np.float32)
    obs[:, -1, list(phi_columns(PROBLEM))] = probe
    return obs


# ---------------------------------------------------------------------- φ and the vote
def test_phi_is_the_pomdp_normalisation_of_level_demand_time_and_month() -> None:
    d = demos([("2019-07-15 06:30", 5.0, 1250.0, NP2), ("2019-12-31 23:59", 10.0, 0.0, NOP)])
    phi = d.phi(PROBLEM)
    assert PHI_FEATURES == ("tank_level", "demand", "time_of_day", "month")
    assert phi_columns(PROBLEM) == (0, 1, 8, 7)
    np.testing.assert_allclose(phi[0], [0.5, 0.5, 390 / 1439, 6 / 11], rtol=1e-6)
    np.testing.assert_allclose(phi[1], [1.0, 0.0, 1.0, 1.0])
    assert phi.dtype == np.float32


LEVELS = [  # one morning of April: four demonstrations near 5 m, three low ones
    ("2019-04-02 06:00", 5.00, 800.0, NP2),
    ("2019-04-02 06:00", 5.01, 800.0, NP2),
    ("2019-04-02 06:00", 5.02, 800.0, NOP),
    ("2019-04-02 06:00", 5.03, 800.0, NP2),
    ("2019-04-02 06:00", 4.50, 800.0, NOP),
    ("2019-04-02 06:00", 4.40, 800.0, NOP),
    ("2019-04-02 06:00", 4.30, 800.0, NOP),
]


@pytest.mark.parametrize(
    ("k", "expected"),
    [(1, NP2), (3, NP2), (5, NP2), (7, NOP)],  # 5.012 m: NP2 ×3 before the NOP ×4 further away
)
def test_knn_returns_the_majority_action_of_a_hand_made_set(k: int, expected: int) -> None:
    policy = SimilPolicy(demos(LEVELS), SimilConfig(k=k))
    query = obs_of([("2019-04-02 06:00", 5.012, 800.0)])
    assert policy.act(query).tolist() == [expected]
    distance, index = policy.neighbours(policy.phi(query), 4)
    assert index[0].tolist() == [1, 2, 0, 3]  # 5.01, 5.02, 5.00, 5.03 m
    # Manhattan distance in φ: only the level differs, by |Δh| / 10 m
    np.testing.assert_allclose(distance[0], [0.0002, 0.0008, 0.0012, 0.0018], atol=2e-7)


def test_ties_go_to_the_action_of_the_nearest_voter() -> None:
    policy = SimilPolicy(demos(LEVELS), SimilConfig(k=2))
    # k = 2: one NP2 vote (5.01 m) and one NOP vote (5.02 m); the nearer voter decides
    near_np2 = obs_of([("2019-04-02 06:00", 5.012, 800.0)])
    near_nop = obs_of([("2019-04-02 06:00", 5.018, 800.0)])
    assert policy.act(near_np2).tolist() == [NP2]
    assert policy.act(near_nop).tolist() == [NOP]
    # k = 4 at 5.012 m: NP2 ×3, NOP ×1; per-row k in one call
    both = np.concatenate([near_np2, near_nop])
    assert policy.act_phi(policy.phi(both), k=[4, 1]).tolist() == [NP2, NOP]
    # a vote by hand: [NP1, NP3, NP3, NP1] with k = 4 ties 2:2, NP1 voted first
    assert policy.vote(np.array([[NP1, NP3, NP3, NP1]]), 4).tolist() == [NP1]
    assert policy.vote(np.array([[NP1, NP3, NP3, NP1]]), 3).tolist() == [NP3]


def test_equal_distances_are_settled_by_the_demonstrations_order() -> None:
    same = [("2019-04-02 12:00", 6.0, 900.0, NP3), ("2019-04-09 12:00", 6.0, 900.0, NP1)]
    query = obs_of([("2019-04-20 12:00", 6.0, 900.0)])  # at distance 0 from both
    assert SimilPolicy(demos(same), SimilConfig(k=1)).act(query).tolist() == [NP3]
    assert SimilPolicy(demos(same[::-1]), SimilConfig(k=1)).act(query).tolist() == [NP1]


def test_the_metric_is_manhattan_not_euclidean() -> None:
    # A differs by 0.3 in level and in demand (L1 0.6, L2 0.42); B by 0.5 in level alone
    # (L1 0.5, L2 0.5): Manhattan picks B, Euclidean would pick A
    rows = [
        ("2019-04-02 12:00", 8.0, 1750.0, NP1),  # A: +3 m, +750 m³/h
        ("2019-04-02 12:00", 0.0, 1000.0, NP4),  # B: −5 m
    ]
    policy = SimilPolicy(demos(rows), SimilConfig(k=1))
    query = obs_of([("2019-04-02 12:00", 5.0, 1000.0)])
    distance, index = policy.neighbours(policy.phi(query), 2)
    assert index[0].tolist() == [1, 0]
    np.testing.assert_allclose(distance[0], [0.5, 0.6], atol=1e-6)
    assert policy.act(query).tolist() == [NP4]


def test_nearest_lists_the_historical_situations() -> None:
    policy = SimilPolicy(demos(LEVELS), SimilConfig(k=3))
    [situations] = policy.nearest(obs_of([("2019-04-02 06:00", 5.012, 800.0)]), n=2)
    assert [s.tank_level_m for s in situations] == [5.01, 5.02]
    assert [s.action for s in situations] == ["NP2", "NOP"]
    first = situations[0].as_dict()
    assert first["timestamp"] == "2019-04-02T06:00:00"
    assert (first["time_of_day"], first["month"], first["demand_m3h"]) == ("06:00", 4, 800.0)
    assert first["distance"] == pytest.approx(0.0002, abs=2e-7)


def test_demonstrations_are_subsampled_every_n_minutes_of_the_train_split(generated) -> None:
    frame = generated.frame
    d = Demonstrations.from_frame(frame, ACTIONS, "train", subsample_minutes=30)
    assert len(d) == 28 * 48
    assert set(d.minute_of_day.tolist()) == set(range(0, 1440, 30))
    row = frame.index[frame["timestamp"] == pd.Timestamp("2019-04-05 13:30")][0]
    k = int(np.flatnonzero(d.timestamp_ns == pd.Timestamp("2019-04-05 13:30").value)[0])
    assert d.tank_level_m[k] == frame["tank_level_m"][row]
    assert ACTIONS[d.action[k]] == frame["pump"][row]
    assert len(d.without_days(d.day[:1])) == 27 * 48


# ---------------------------------------------------------------------- density bonus
def test_eta_is_higher_in_a_dense_region_than_in_a_sparse_one() -> None:
    rng = np.random.default_rng(0)
    dense = [  # 300 mornings near 5 m and 800 m³/h
        (f"2019-04-{1 + i % 28:02d} 06:00", 5.0 + rng.normal(0, 0.1), 800 + rng.normal(0, 20), NP2)
        for i in range(300)
    ]
    sparse = [  # 5 evenings near 9 m
        (f"2019-04-{1 + i:02d} 18:00", 9.0 + rng.normal(0, 0.3), 1200.0, NOP) for i in range(5)
    ]
    policy = SimilPolicy(demos(dense + sparse), SimilConfig(k=3))
    eta = policy.eta(
        obs_of(
            [
                ("2019-04-10 06:00", 5.0, 800.0),  # the dense cluster's centre
                ("2019-04-10 18:00", 9.0, 1200.0),  # the sparse group
                ("2019-04-10 23:00", 0.5, 100.0),  # nowhere near any demonstration
            ]
        )
    )
    assert eta[0] > 0.9 and 0.0 < eta[1] < 0.6 and eta[2] == 0.0
    assert eta[0] > eta[1] > eta[2]
    # over the demonstrations η spans [0, 1] exactly (normalised over them)
    on_demos = policy.density.eta(policy.demonstration_phi)
    assert on_demos.min() == pytest.approx(0.0, abs=1e-9)
    assert on_demos.max() == pytest.approx(1.0, abs=1e-9)
    # Scott's rule in σ units: h = n^(−1/(d+4)), n = 305, d = 4; σ over the demonstrations
    assert policy.density.bandwidth == pytest.approx(305 ** (-1 / 8))
    np.testing.assert_allclose(
        policy.density.scale[:3], policy.demonstration_phi.std(axis=0)[:3], rtol=1e-6
    )
    assert policy.density.scale[3] == 0.01  # one month only: the floor


def test_the_kde_uses_at_most_kde_max_points_evenly_spaced() -> None:
    phi = np.random.default_rng(1).random((1000, 4))
    bonus = DensityBonus.fit(phi, SimilConfig(kde_max_points=300))
    assert DensityBonus.stride(1000, 300) == 4 and bonus.points == 250
    assert bonus.bandwidth == pytest.approx(250 ** (-1 / 8))


def test_augmented_reward_is_r_plus_rho_eta() -> None:
    r, eta = np.array([-3.0, 0.5, -10.0]), np.array([0.25, 1.0, 0.0])
    for rho in (0, 1, 5):
        np.testing.assert_allclose(augment_rewards(r, eta, rho), r + rho * eta)
    with pytest.raises(InputError, match="rho"):
        augment_rewards(r, eta, -1.0)
    with pytest.raises(InputError, match="rho"):
        augment_rewards(r, eta, float("nan"))


# ---------------------------------------------------------------------- k selection
def test_k_table_and_the_choice() -> None:
    selection = KSelection((1, 3, 5), (0.42, 0.31, 0.31), (1.0, 0.9, 0.8), ("2019-04-02",))
    assert selection.best_k == 3  # ties: the smaller k
    assert KSelection.from_dict(selection.as_dict()) == selection
    text = selection.format()
    assert "3    0.310" in text and "← chosen" in text.splitlines()[3]
    np.testing.assert_array_equal(validation_days(28, 4), [0, 9, 18, 27])
    assert len(validation_days(3, 28)) == 2  # one day is always left to imitate


def test_select_k_rolls_every_candidate_on_held_out_days(generated) -> None:
    d = Demonstrations.from_dataset(generated, "train", subsample_minutes=30)
    selection = select_k(d, generated, EnvConfig(), candidates=(1, 5), k_days=2, config=FAST)
    assert selection.candidates == (1, 5)
    assert selection.days == ("2019-04-01", "2019-04-28")
    assert all(0.0 < v < 5.0 for v in selection.distance_m)
    assert all(m >= v for m, v in zip(selection.max_distance_m, selection.distance_m, strict=True))
    assert selection.best_k == (1, 5)[int(np.argmin(selection.distance_m))]
    again = select_k(d, generated, EnvConfig(), candidates=(1, 5), k_days=2, config=FAST)
    assert again == selection  # deterministic


# ---------------------------------------------------------------------- transitions
def test_collected_transitions_hold_only_the_knn_actions(generated) -> None:
    policy = SimilPolicy(
        Demonstrations.from_dataset(generated, "train", subsample_minutes=30), FAST
    )
    config = EnvConfig()
    rollouts = collect_transitions(policy, generated, config, rho=5.0, days=[3, 4])
    t = rollouts.transitions
    assert len(t) == 2 * 1440 and int(t.done.sum()) == 2 and t.done[1439] and t.done[-1]
    # every transition's action is what the k-NN policy does in its state
    np.testing.assert_array_equal(policy.act(t.obs()), t.action)
    # r' = r + ρ η(s') with η of the next state, in [0, 1]
    np.testing.assert_allclose(t.reward, rollouts.env_reward + 5.0 * rollouts.eta, atol=1e-5)
    np.testing.assert_allclose(rollouts.eta, policy.eta(t.next_obs()), atol=1e-6)
    assert rollouts.eta.min() >= 0.0 and rollouts.eta.max() <= 1.0
    # the stacks are those the environment showed: replay day 3 in a fresh environment
    env = PumpSchedulingVectorEnv(1, generated, config)
    obs, _ = env.reset(options={"days": [3]})
    for step in range(1440):
        np.testing.assert_array_equal(obs[0], t.obs([step])[0])
        obs, reward, *_ = env.step(t.action[step : step + 1])
        assert reward[0] == pytest.approx(float(rollouts.env_reward[step]), rel=1e-6)
    env.close()
    assert t.day[0] == np.datetime64("2019-04-04", "D").astype(np.int64)
    with pytest.raises(InputError, match="twice"):
        collect_transitions(policy, generated, config, days=[3, 3])


def test_policy_and_rollouts_round_trip_through_npz(generated, tmp_path) -> None:
    policy = SimilPolicy(
        Demonstrations.from_dataset(generated, "train", subsample_minutes=30), FAST
    )
    path = policy.save(tmp_path / "simil.npz", {"note": "test"})
    with np.load(path, allow_pickle=False) as data:  # plain arrays, no pickle
        assert json.loads(str(data["meta"]))["format"] == "pumpsched-simil"
    loaded = SimilPolicy.load(path)
    assert loaded.config == policy.config and loaded.meta == {"note": "test"}
    obs = np.random.default_rng(2).random((50, 4, 10), dtype=np.float32)
    np.testing.assert_array_equal(loaded.act(obs), policy.act(obs))
    np.testing.assert_array_equal(loaded.eta(obs), policy.eta(obs))
    assert loaded.nearest(obs[:1], 3) == policy.nearest(obs[:1], 3)

    rollouts = collect_transitions(policy, generated, EnvConfig(), days=[0])
    rollouts.save(tmp_path / "rollouts.npz", {"k": 3})
    back, meta = SimilRollouts.load(tmp_path / "rollouts.npz")
    assert meta == {"k": 3} and back.rho == 1.0
    for name in ("observations", "stack_index", "next_stack_index", "action", "reward", "done"):
        np.testing.assert_array_equal(
            getattr(back.transitions, name), getattr(rollouts.transitions, name)
        )

    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(InputError, match=r"junk\.npz"):
        SimilPolicy.load(tmp_path / "junk.npz")


def test_bad_inputs_name_the_problem(generated) -> None:
    for changes, field in [
        ({"k": 0}, "k"),
        ({"subsample_minutes": 0}, "subsample_minutes"),
        ({"subsample_minutes": 1441}, "subsample_minutes"),
        ({"kde_max_points": -1}, "kde_max_points"),
        ({"scale_floor": 0.0}, "scale_floor"),
    ]:
        with pytest.raises(InputError, match=field):
            SimilConfig(**changes)
    with pytest.raises(InputError, match="unknown keys kk"):
        SimilConfig.from_dict({"kk": 3})
    with pytest.raises(InputError, match="only 7 demonstrations"):
        SimilPolicy(demos(LEVELS), SimilConfig(k=8))
    policy = SimilPolicy(demos(LEVELS), SimilConfig(k=3))
    with pytest.raises(InputError, match="expected"):
        policy.act(np.zeros((2, 10), dtype=np.float32))
    with pytest.raises(InputError, match="action 7"):
        SimilPolicy(demos([("2019-04-02 06:00", 5.0, 800.0, 7)]), SimilConfig(k=1))
    with pytest.raises(InputError, match="none"):
        Demonstrations.from_frame(generated.frame, ACTIONS, "eval")
    with pytest.raises(InputError, match="k candidate"):
        select_k(demos(LEVELS), generated, candidates=(0,))


# ---------------------------------------------------------------------- SIMIL + REM
@pytest.fixture(scope="module")
def small_set(generated, tmp_path_factory):
    """The session's first six days: five to train on, the sixth as the evaluation split."""
    frame = generated.frame.iloc[: 6 * 1440].copy()
    frame.loc[frame.index[-1440:], "split"] = "eval"
    path = tmp_path_factory.mktemp("simil") / "set"
    write_dataset(path, frame, {"source": "test"}, ACTIONS, 10.0)
    return path


def test_simil_rem_trains_only_on_knn_actions_and_resumes_exactly(
    small_set, tmp_path, monkeypatch
) -> None:
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    update = REM.update

    def spy(self, batch, alpha=None):
        seen.append((batch.obs.copy(), batch.action.copy()))
        return update(self, batch, alpha)

    monkeypatch.setattr(REM, "update", spy)
    config = TrainConfig(algo="simil-rem", k=3, subsample=30, rho=5.0, steps=30,
                         checkpoint_every=10, log_every=10, eval_days=0)  # fmt: skip
    result = train(small_set, tmp_path / "whole", config)
    # every batch REM learnt from holds the k-NN policy's actions in its states
    policy = SimilPolicy.load(tmp_path / "whole" / "simil.npz")
    assert len(seen) == 30 and policy.k == 3 and len(policy) == 5 * 48
    obs = np.concatenate([o for o, _ in seen])
    np.testing.assert_array_equal(policy.act(obs), np.concatenate([a for _, a in seen]))
    collect = result.notes["simil"]["collect"]
    assert collect["transitions"] == 5 * 1440 and collect["days"] == 5 and collect["rho"] == 5.0
    artifact = Learner.load(tmp_path / "whole" / "policy.pt")
    assert isinstance(artifact, REM) and artifact.meta["algo"] == "simil-rem"
    assert artifact.meta["simil"]["k"] == 3 and artifact.meta["simil"]["rho"] == 5.0
    lines = (tmp_path / "whole" / "metrics.jsonl").read_text().splitlines()
    kinds = [json.loads(x)["kind"] for x in lines]
    assert kinds == ["collect", "train", "train", "train", "value_check"]

    class KilledError(Exception):
        pass

    def kill_at_15(step, figures):
        if step == 15:
            raise KilledError

    with pytest.raises(KilledError):
        train(small_set, tmp_path / "broken", config, progress=kill_at_15)
    train(small_set, tmp_path / "broken", config, resume=True)  # no second collection
    whole = torch.load(tmp_path / "whole" / "policy.pt", weights_only=True)
    resumed = torch.load(tmp_path / "broken" / "policy.pt", weights_only=True)
    for key, tensor in whole["weights"].items():
        assert torch.equal(tensor, resumed["weights"][key]), key
    assert (tmp_path / "broken" / "metrics.jsonl").read_text().splitlines() == lines


def test_grid_runs_share_one_collection_reweighted_by_their_rho(
    small_set, tmp_path, monkeypatch
) -> None:
    import policies.training as training

    calls: list[float] = []
    collect = training.collect_transitions

    def counting(*args, **kwargs):
        calls.append(kwargs["rho"])
        return collect(*args, **kwargs)

    monkeypatch.setattr(training, "collect_transitions", counting)
    base = TrainConfig(algo="simil-rem", k=3, subsample=30, steps=3, eval_days=0)
    cache = tmp_path / "cache"
    train(small_set, tmp_path / "a", replace(base, rho=1.0, seed=0), cache_dir=cache)
    train(small_set, tmp_path / "b", replace(base, rho=5.0, seed=1), cache_dir=cache)
    train(small_set, tmp_path / "c", replace(base, rho=5.0, seed=1))  # no cache: collects
    assert calls == [1.0, 5.0] and len(list(cache.glob("simil-pi1-k3-*.npz"))) == 1
    # the reweighted cache is bit for bit the collection with that ρ
    cached, _ = SimilRollouts.load(tmp_path / "b" / "simil-transitions.npz")
    fresh, _ = SimilRollouts.load(tmp_path / "c" / "simil-transitions.npz")
    assert cached.rho == fresh.rho == 5.0
    np.testing.assert_array_equal(cached.transitions.reward, fresh.transitions.reward)
    np.testing.assert_array_equal(cached.transitions.action, fresh.transitions.action)
    b = torch.load(tmp_path / "b" / "policy.pt", weights_only=True)["weights"]
    c = torch.load(tmp_path / "c" / "policy.pt", weights_only=True)["weights"]
    assert all(torch.equal(b[key], c[key]) for key in b)
    # Π2 is another collection, in its own file
    train(small_set, tmp_path / "d", replace(base, reward="pi2"), cache_dir=cache)
    assert len(calls) == 3 and len(list(cache.glob("simil-pi2-k3-*.npz"))) == 1


def test_the_simil_rem_command_chooses_k_and_prints_the_table(small_set, tmp_path, capsys) -> None:
    out = tmp_path / "cli"
    done = subprocess.run(
        [sys.executable, "-m", "app.cli", "train", "--algo", "simil-rem", "--rho", "1",
         "--k", "auto", "--k-candidates", "1,5", "--k-days", "2", "--subsample", "30",
         "--steps", "6", "--log-every", "3", "--checkpoint-every", "3", "--eval-days", "1",
         "--data", str(small_set), "--out", str(out)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("k selection on 2 held-out training days")
    rows = [line.split() for line in lines[2:4]]
    assert [int(r[0]) for r in rows] == [1, 5]
    chosen = [int(r[0]) for r in rows if "chosen" in " ".join(r)]
    assert len(chosen) == 1 and f"k = {chosen[0]}," in done.stdout
    assert "trained simil-rem (pi1, uniform replay) to update 6" in done.stdout
    assert (out / "simil.npz").is_file() and (out / "simil-transitions.npz").is_file()
    metrics = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert metrics[0]["kind"] == "k_selection" and metrics[0]["best_k"] == chosen[0]
    for flags, message in [
        (["--rho", "-1"], "--rho -1.0: give a number >= 0"),
        (["--k", "many"], "--k 'many': give a positive integer, or auto"),
        (["--k-candidates", "1,x"], "--k-candidates '1,x'"),
        (["--subsample", "0"], "--subsample 0"),
    ]:
        status = main(["train", "--algo", "simil-rem", *flags, "--steps", "6",
                       "--data", str(small_set), "--out", str(tmp_path / "x")])  # fmt: skip
        assert status == 2 and message in capsys.readouterr().err
        assert not (tmp_path / "x").exists()


def test_a_check_raising_during_the_collection_stops_the_run_there(small_set, tmp_path):
    class StopError(Exception):
        pass

    phases: list[int] = []

    def check() -> None:
        phases.append(1)
        if len(phases) == 3:  # the third progress report of the collection
            raise StopError

    config = TrainConfig(algo="simil-rem", k=3, subsample=30, steps=5, eval_days=0)
    with pytest.raises(StopError):
        train(small_set, tmp_path / "run", config, check=check)
    assert len(phases) == 3
    assert not (tmp_path / "run" / "simil-transitions.npz").exists()
    assert not (tmp_path / "run" / "policy.pt").exists()
