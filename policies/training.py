"""The training job: a data set's transitions, a replay strategy and a learner, resumable.

``pumpsched train --algo rem --reward pi1 --replay per --steps N --seed S --data DIR --out
DIR`` calls :func:`train`. The run directory holds

``metrics.jsonl``
    one JSON object per line: ``{"kind": "train", "step", "loss", "q_mean", …}`` every
    ``log_every`` updates (means over the last ``log_every``), and ``{"kind": "eval", …}``
    every ``eval_every`` updates (:func:`policies.evaluation.rollout` on evaluation days);
``checkpoint.pt``
    every ``checkpoint_every`` updates and at the end: learner (networks, optimiser, its
    random generator), replay (priorities, its random generator) and the step, written
    atomically. ``--resume`` continues from it and gives the same result as an unbroken
    run of the same seed;
``policy.pt``
    the final artifact (:meth:`Learner.save`): weights, configurations, the problem's
    normalisation bounds and the data set's hash;
``run.json``
    the configuration of the run (checked on resume: a different one is refused).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policies.evaluation import rollout
from policies.learners import ALGORITHMS, make_learner
from policies.replay import REPLAYS, PERConfig, make_replay
from simulator.dataset import Dataset, read_dataset
from simulator.env import EnvConfig
from simulator.errors import InputError
from simulator.files import write_atomically
from simulator.rewards import REWARD_KINDS
from simulator.transitions import Transitions, dataset_transitions

__all__ = ["TrainConfig", "TrainResult", "train"]

CHECKPOINT = "checkpoint.pt"
POLICY = "policy.pt"
METRICS = "metrics.jsonl"
RUN = "run.json"


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    Parameters
    ----------
    algo, reward, replay
        Learner (``dqn``, ``ddqn``, ``rem``, ``bcq``), reward (``pi1``, ``pi2``) and
        replay strategy (``uniform``, ``per``).
    steps
        Gradient updates.
    seed
        Seed of the networks' initialisation, the replay's sampling and the learner.
    checkpoint_every, log_every, eval_every
        Updates between checkpoints, between log lines and between evaluations
        (0: no periodic evaluation; the final one runs whenever ``eval_days`` > 0).
    eval_days
        Evaluation-year days of each evaluation (the first ones of the split).
    """

    algo: str = "rem"
    reward: str = "pi1"
    replay: str = "uniform"
    steps: int = 100_000
    seed: int = 0
    checkpoint_every: int = 10_000
    log_every: int = 1_000
    eval_every: int = 0
    eval_days: int = 7

    def __post_init__(self) -> None:
        for name, value, choices in (
            ("algo", self.algo, ALGORITHMS),
            ("reward", self.reward, REWARD_KINDS),
            ("replay", self.replay, REPLAYS),
        ):
            if value not in choices:
                raise InputError(f"--{name} {value!r}: expected one of {', '.join(choices)}")
        for name in ("steps", "checkpoint_every", "log_every"):
            if getattr(self, name) < 1:
                raise InputError(f"--{name.replace('_', '-')} {getattr(self, name)}: give >= 1")
        if self.eval_every < 0 or self.eval_days < 0 or self.seed < 0:
            raise InputError("--eval-every, --eval-days and --seed must be >= 0")


@dataclass(frozen=True)
class TrainResult:
    """Where the run wrote and what its last figures were."""

    out: Path
    steps: int
    seconds: float
    last_train: dict[str, float]
    last_eval: dict[str, float | int] | None


def _transitions(dataset: Dataset, kind: str) -> Transitions:
    """The set's saved transitions of ``kind``, built and saved first if missing or stale."""
    assert dataset.path is not None
    try:
        return Transitions.load(dataset.path, kind)
    except (InputError, OSError):
        transitions = dataset_transitions(dataset, kind)
        transitions.save(dataset.path)
        return transitions


def _append(path: Path, record: dict[str, Any]) -> None:
    with path.open("a") as handle:
        handle.write(json.dumps(record) + "\n")


def train(
    data_dir: str | Path,
    out_dir: str | Path,
    config: TrainConfig,
    resume: bool = False,
    progress: Callable[[int, dict[str, float]], object] | None = None,
) -> TrainResult:
    """Run (or, with ``resume``, continue) the training of ``config`` on the set in ``data_dir``.

    ``progress`` is called after every update with the number of updates done and the
    latest figures (loss, Q-value).
    """
    dataset = read_dataset(data_dir)
    out = Path(out_dir)
    run = {"config": asdict(config), "dataset_sha256": dataset.sha256}
    checkpoint_path = out / CHECKPOINT
    if resume:
        if not checkpoint_path.is_file():
            raise InputError(f"--resume: no {CHECKPOINT} in {out}")
        stored = json.loads((out / RUN).read_text())
        if stored != run:
            raise InputError(
                f"--resume: {out} holds a run of another configuration or data set; "
                "start a new one with another --out"
            )
    else:
        if out.exists() and any(out.iterdir()):
            raise InputError(f"--out {out} is not empty (use --resume, or another directory)")
        out.mkdir(parents=True, exist_ok=True)
        (out / RUN).write_text(json.dumps(run, indent=2) + "\n")

    # The updates are too small to split across threads (measured): one thread leaves
    # the other core to sampling and evaluation.
    torch.set_num_threads(1)
    transitions = _transitions(dataset, config.reward)
    # PER's β anneals from 0.4 to 1 over the whole run.
    options = {"config": PERConfig(beta_steps=config.steps)} if config.replay == "per" else {}
    replay = make_replay(config.replay, transitions, split="train", seed=config.seed, **options)
    learner = make_learner(config.algo, seed=config.seed)
    step = 0
    if resume:
        state = torch.load(checkpoint_path, weights_only=True)
        learner.load_state_dict(state["learner"])
        replay.load_state_dict(state["replay"])
        step = int(state["step"])
        # Lines logged after the checkpoint will be logged again.
        lines = (out / METRICS).read_text().splitlines() if (out / METRICS).exists() else []
        kept = [line for line in lines if json.loads(line)["step"] <= step]
        (out / METRICS).write_text("".join(line + "\n" for line in kept))

    env_config = replace(EnvConfig(), reward=config.reward, split="eval")

    def evaluate() -> dict[str, float | int]:
        figures = rollout(learner.act, dataset, env_config, days=range(config.eval_days))
        record: dict[str, float | int] = {"step": step, **figures.as_dict()}
        _append(out / METRICS, {"kind": "eval", **record})
        return record

    def save_checkpoint() -> None:
        state = {"learner": learner.state_dict(), "replay": replay.state_dict(), "step": step}
        write_atomically(checkpoint_path, lambda p: torch.save(state, p))

    t0 = time.perf_counter()
    window: dict[str, list[float]] = {}
    last_train: dict[str, float] = {}
    last_eval: dict[str, float | int] | None = None
    while step < config.steps:
        batch = replay.sample(learner.config.batch_size)
        figures = learner.update(batch)
        replay.update(batch.indices, learner.last_td_errors)
        step += 1
        for key, value in figures.items():
            window.setdefault(key, []).append(value)
        if progress is not None:
            progress(step, figures)
        if step % config.log_every == 0 or step == config.steps:
            last_train = {k: float(np.mean(v)) for k, v in window.items()}
            _append(out / METRICS, {"kind": "train", "step": step, **last_train})
            window = {}
        if config.eval_every and step % config.eval_every == 0 and config.eval_days:
            last_eval = evaluate()
        if step % config.checkpoint_every == 0 or step == config.steps:
            save_checkpoint()
    if config.eval_days and (last_eval is None or last_eval["step"] != step):
        last_eval = evaluate()
    meta = {
        "algo": config.algo,
        "reward": config.reward,
        "replay": config.replay,
        "steps": step,
        "seed": config.seed,
        "dataset_sha256": dataset.sha256,
        "problem": transitions.problem_config.to_dict(),
        "rewards": transitions.reward_config.to_dict(),
    }
    learner.save(out / POLICY, meta)  # written atomically by the learner
    return TrainResult(out, step, time.perf_counter() - t0, last_train, last_eval)
