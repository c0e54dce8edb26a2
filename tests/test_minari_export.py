"""``pumpsched data export DIR --format minari``: the transitions as a Minari data set that
loads with ``minari.load_dataset`` and gives the project's environment back
(:mod:`simulator.minari_export`), and its errors, each named before any work."""

from __future__ import annotations

import gymnasium as gym
import minari
import numpy as np
import pytest

from app.cli import main
from policies.collection import objective_config
from simulator.dataset import read_dataset, write_dataset
from simulator.decision_env import PumpSchedulingDecisionEnv
from simulator.decisions import DecisionConfig
from simulator.env import PumpSchedulingEnv
from simulator.minari_export import MINARI_DECISION_ENV_ID, MINARI_MINUTE_ENV_ID
from simulator.transitions import Transitions, dataset_day_runs, decision_transitions

ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")
TRAIN_DAYS, EVAL_DAYS = 21, 7


def _copy(generated, path):
    """The session's four weeks with the last seven days the eval split, written at path."""
    frame = generated.frame.copy()
    frame.loc[frame.index[-EVAL_DAYS * 1440 :], "split"] = "eval"
    write_dataset(path, frame, {"source": "test"}, ACTIONS, 10.0)
    return path


@pytest.fixture(scope="module")
def spring(generated, tmp_path_factory):
    """The four weeks with the objective transitions of the operators' days (energy, no
    play in the simulator) and the paper's Π2, both built by ``data transitions``."""
    path = _copy(generated, tmp_path_factory.mktemp("export") / "spring")
    for reward in (["energy", "--sets", "operators"], ["pi2"]):
        assert main(["data", "transitions", str(path), "--reward", *reward]) == 0
    return path


@pytest.fixture(scope="module")
def two_sets(generated, tmp_path_factory):
    """Decision transitions of two sets: the recorded days, and the first five of them again
    under the name ``perturbed`` (a second set to choose, without simulating)."""
    path = _copy(generated, tmp_path_factory.mktemp("export") / "two")
    dataset = read_dataset(path)
    runs = dataset_day_runs(dataset.frame, ACTIONS)
    first = type(runs)(**{k: v[:5] for k, v in vars(runs).items() if v is not None})
    transitions = decision_transitions(
        [("operators", runs), ("perturbed", first)], DecisionConfig(), objective_config(),
        dataset_sha256=dataset.sha256,
    )  # fmt: skip
    transitions.save(path)
    return path


@pytest.fixture
def root(tmp_path, monkeypatch):
    """Minari's root for the test (``MINARI_DATASETS_PATH``): never ``~/.minari``."""
    where = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(where))
    return where


def _rows_of_days(transitions, mask):
    """The transitions' rows grouped by day, of the days whose first row is in mask."""
    ends = np.flatnonzero(transitions.done)
    starts = np.concatenate(([0], ends[:-1] + 1))
    return [np.arange(s, e + 1) for s, e in zip(starts, ends, strict=True) if mask[s]]


def test_the_export_holds_every_training_day_with_its_rewards_and_spaces(spring, root, capsys):
    out = "pumpsched/spring-energy-v0"
    assert main(["data", "export", str(spring), "--format", "minari", "--out", out]) == 0
    printed = capsys.readouterr().out
    assert f"energy → Minari data set {out}: 21 days (operators 21) of split train" in printed
    assert "2,016 decisions every 15 min" in printed and "eval env on the eval split" in printed
    data = minari.load_dataset(out)
    transitions = Transitions.load(spring, "energy")
    days = _rows_of_days(transitions, transitions.split_mask("train"))
    assert data.total_episodes == len(days) == TRAIN_DAYS
    assert data.total_steps == TRAIN_DAYS * 96
    written = sum(float(episode.rewards.astype(np.float64).sum()) for episode in data)
    expected = float(transitions.reward[transitions.split_mask("train")].astype(np.float64).sum())
    assert written == pytest.approx(expected, rel=1e-9)
    assert data.observation_space == gym.spaces.Box(0.0, 1.0, (4, 16), np.float32)
    assert data.action_space == gym.spaces.Discrete(5)
    episode, rows = data[3], days[3]
    np.testing.assert_array_equal(episode.observations[:-1], transitions.obs(rows))
    np.testing.assert_array_equal(episode.observations[-1], transitions.next_obs(rows[-1:])[0])
    np.testing.assert_array_equal(episode.actions, transitions.action[rows])
    assert episode.terminations.tolist() == [False] * 95 + [True] and not episode.truncations.any()
    mask = episode.infos["action_mask"]
    assert mask.shape == (97, 5) and mask[0].all()  # at 00:00 every action is allowed
    np.testing.assert_array_equal(mask[1:], transitions.next_mask[rows])
    meta = next(iter(data.storage.get_episode_metadata([3])))
    assert meta["options"] == {"day": "2019-04-04"}
    assert (meta["set"], meta["split"]) == ("operators", "train")
    info = data.storage.metadata["pumpsched"]
    assert info["decision_minutes"] == 15 and info["sets"] == ["operators"]
    assert info["dataset_sha256"] == read_dataset(spring).sha256


def test_the_recovered_environment_is_the_projects_decision_environment(spring, root):
    out = "pumpsched/recover-energy-v0"
    assert main(["data", "export", str(spring), "--out", out, "--root", str(root)]) == 0
    data = minari.load_dataset(out)
    assert data.spec.env_spec.id == MINARI_DECISION_ENV_ID
    env = data.recover_environment()
    assert isinstance(env.unwrapped, PumpSchedulingDecisionEnv)
    assert env.observation_space == data.observation_space
    assert env.action_space == data.action_space
    episode = data[3]
    options = next(iter(data.storage.get_episode_metadata([3])))["options"]
    obs, info = env.reset(seed=0, options=dict(options))
    np.testing.assert_array_equal(obs, episode.observations[0])  # the same day's 00:00
    _, reward, terminated, truncated, info = env.step(episode.actions[0])
    assert np.isfinite(reward) and not (terminated or truncated)
    assert info["action_mask"].shape == (5,)
    env.close()
    evaluation = data.recover_environment(eval_env=True)
    assert evaluation.unwrapped.minute.config.split == "eval"
    assert len(evaluation.unwrapped.minute.episodes) == EVAL_DAYS
    evaluation.close()
    # the registered id rebuilds the problem from the data-set directory alone
    again = gym.make(MINARI_DECISION_ENV_ID, dataset=str(spring))
    np.testing.assert_array_equal(again.reset(options=dict(options))[0], obs)
    again.close()


def test_the_papers_minute_transitions_export_with_the_minute_environment(spring, root, capsys):
    out = "pumpsched/spring-pi2-v0"
    assert main(["data", "export", str(spring), "--reward", "pi2", "--split", "all",
                 "--out", out]) == 0  # fmt: skip
    assert "28 days (recorded 28) of split all, 40,320 minute steps" in capsys.readouterr().out
    data = minari.load_dataset(out)
    transitions = Transitions.load(spring, "pi2")
    assert data.total_episodes == int(transitions.done.sum()) == TRAIN_DAYS + EVAL_DAYS
    written = sum(float(episode.rewards.astype(np.float64).sum()) for episode in data)
    assert written == pytest.approx(float(transitions.reward.astype(np.float64).sum()), rel=1e-9)
    assert data.observation_space == gym.spaces.Box(0.0, 1.0, (4, 10), np.float32)
    assert data.spec.env_spec.id == MINARI_MINUTE_ENV_ID
    env = data.recover_environment()
    assert isinstance(env.unwrapped, PumpSchedulingEnv)
    assert env.unwrapped.config.reward == "pi2" and env.unwrapped.config.split is None
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 10)
    env.close()


def test_sets_choose_the_episodes_and_force_replaces_a_data_set(two_sets, root, capsys):
    out = "pumpsched/two-v0"
    assert main(["data", "export", str(two_sets), "--sets", "perturbed", "--out", out]) == 0
    data = minari.load_dataset(out)
    assert data.total_episodes == 5
    metas = list(data.storage.get_episode_metadata(range(5)))
    assert {m["set"] for m in metas} == {"perturbed"}
    assert main(["data", "export", str(two_sets), "--out", out, "--force", "--json"]) == 0
    replaced = minari.load_dataset(out)
    assert replaced.total_episodes == TRAIN_DAYS + 5  # both sets, training days
    assert replaced.storage.metadata["pumpsched"]["episodes_per_set"] == {
        "operators": TRAIN_DAYS, "perturbed": 5,
    }  # fmt: skip
    assert sorted(p.name for p in root.iterdir()) == ["pumpsched"]  # no staging left
    assert '"episodes": 26' in capsys.readouterr().out


def test_bad_inputs_are_named_and_nothing_is_written(spring, two_sets, root, capsys):
    def refused(*args):
        assert main(["data", "export", *args]) == 2
        return capsys.readouterr().err

    common = (str(spring), "--out", "pumpsched/bad-v0")
    assert "no transitions-cost.npz in" in (err := refused(*common, "--reward", "cost"))
    assert f"build them with `pumpsched data transitions {spring} --reward cost --tariff" in err
    assert "--format 'd4rl': unknown; the formats are minari" in refused(
        *common, "--format", "d4rl"
    )
    assert "a Minari data-set id is (NAMESPACE/)NAME-vVERSION" in refused(
        str(spring), "--out", "spring"
    )
    assert "--sets simil: the transitions hold the sets operators, not simil" in refused(
        *common, "--sets", "simil"
    )
    assert "--sets is for the decision transitions" in refused(
        *common, "--reward", "pi2", "--sets", "operators"
    )
    assert "no day of split 'test'" in refused(*common, "--split", "test")
    assert "no such directory" in refused(str(spring / "nowhere"), "--out", "pumpsched/x-v0")
    assert not root.exists() or not any(root.iterdir())
    assert main(["data", "export", str(two_sets), "--out", "pumpsched/kept-v0"]) == 0
    capsys.readouterr()
    err = refused(str(spring), "--out", "pumpsched/kept-v0")
    assert "Minari data set pumpsched/kept-v0 already exists in" in err and "--force" in err
    assert minari.load_dataset("pumpsched/kept-v0").total_episodes == TRAIN_DAYS + 5
