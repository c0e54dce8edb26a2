"""The training job end to end: every learner runs, logs, evaluates, saves; resume is exact."""

import json

import numpy as np
import pytest
import torch

from policies.learners import ALGORITHMS, Learner
from policies.training import TrainConfig, train
from simulator.dataset import write_dataset
from simulator.errors import InputError

ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")


@pytest.fixture(scope="module")
def small_set(generated, tmp_path_factory):
    """The session's four weeks, the last seven days relabelled as the evaluation split."""
    frame = generated.frame.copy()
    frame.loc[frame.index[-7 * 1440 :], "split"] = "eval"
    path = tmp_path_factory.mktemp("train") / "set"
    write_dataset(path, frame, {"source": "test"}, ACTIONS, 10.0)
    return path


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_every_learner_trains_logs_evaluates_and_saves(small_set, tmp_path, algo):
    config = TrainConfig(algo=algo, replay="per" if algo == "rem" else "uniform", steps=30,
                         checkpoint_every=10, log_every=10, eval_every=0, eval_days=1)  # fmt: skip
    seen = []
    result = train(small_set, tmp_path / "run", config, progress=lambda s, f: seen.append(s))
    assert seen == list(range(1, 31)) and result.steps == 30
    lines = [
        json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    ]
    assert [r["step"] for r in lines if r["kind"] == "train"] == [10, 20, 30]
    assert all(np.isfinite(r["loss"]) for r in lines if r["kind"] == "train")
    evaluation = [r for r in lines if r["kind"] == "eval"]
    assert len(evaluation) == 1 and evaluation[0]["days"] == 1
    assert evaluation[0]["energy_kwh"] >= 0 and evaluation[0]["recorded_energy_kwh"] > 0
    policy = Learner.load(tmp_path / "run" / "policy.pt")
    obs = np.random.default_rng(0).random((3, 4, 10), dtype=np.float32)
    assert policy.q_values(obs).shape == (3, 5)
    assert set(policy.act(obs).tolist()) <= set(range(5))


@pytest.mark.parametrize("replay", ["per", "gsil", "hybrid+is", "nstep"])
def test_a_killed_run_resumes_to_the_same_result(small_set, tmp_path, replay):
    """Also for the sample-selection strategies: gsil's priorities follow Q(s, a) of each
    update (the training loop hands them over), nstep's are ranked returns."""
    config = TrainConfig(algo="rem", replay=replay, steps=40, checkpoint_every=20, log_every=10,
                         eval_days=0)  # fmt: skip
    train(small_set, tmp_path / "whole", config)

    class KilledError(Exception):
        pass

    def kill_at_25(step, figures):
        if step == 25:
            raise KilledError

    with pytest.raises(KilledError):
        train(small_set, tmp_path / "broken", config, progress=kill_at_25)
    assert not (tmp_path / "broken" / "policy.pt").exists()
    train(small_set, tmp_path / "broken", config, resume=True)
    whole = torch.load(tmp_path / "whole" / "policy.pt", weights_only=True)
    resumed = torch.load(tmp_path / "broken" / "policy.pt", weights_only=True)
    for key, tensor in whole["weights"].items():
        assert torch.equal(tensor, resumed["weights"][key]), key
    lines = (tmp_path / "broken" / "metrics.jsonl").read_text().splitlines()
    kinds = [(json.loads(line)["kind"], json.loads(line)["step"]) for line in lines]
    assert kinds == [("train", 10), ("train", 20), ("train", 30), ("train", 40),
                     ("value_check", 40)]  # fmt: skip
    assert lines == (tmp_path / "whole" / "metrics.jsonl").read_text().splitlines()


def test_bad_runs_are_refused(small_set, tmp_path):
    with pytest.raises(InputError, match="--algo 'sac'"):
        TrainConfig(algo="sac")
    with pytest.raises(InputError, match="--replay 'rank'"):
        TrainConfig(replay="rank")
    with pytest.raises(InputError, match=r"no checkpoint\.pt"):
        train(small_set, tmp_path / "none", TrainConfig(steps=5), resume=True)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("x")
    with pytest.raises(InputError, match="not empty"):
        train(small_set, tmp_path / "busy", TrainConfig(steps=5))
    train(
        small_set,
        tmp_path / "a",
        TrainConfig(steps=4, log_every=2, checkpoint_every=2, eval_days=0),
    )
    with pytest.raises(InputError, match="another configuration"):
        train(small_set, tmp_path / "a", TrainConfig(steps=8, eval_days=0), resume=True)


def test_the_train_command(small_set, tmp_path):
    import subprocess
    import sys

    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "app.cli", "train", *args],
            capture_output=True, text=True, check=False,
        )  # fmt: skip

    out = tmp_path / "cli"
    done = run(
        "--algo", "ddqn", "--steps", "6", "--log-every", "3", "--checkpoint-every", "3",
        "--eval-days", "1", "--data", str(small_set), "--out", str(out), "--json",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["steps"] == 6 and summary["eval"]["days"] == 1
    assert (out / "policy.pt").is_file()
    bad = run(
        "--algo", "sac", "--steps", "6", "--data", str(small_set), "--out", str(tmp_path / "x")
    )
    assert bad.returncode == 2 and "--algo 'sac': expected one of dqn, ddqn, rem, bcq" in bad.stderr
