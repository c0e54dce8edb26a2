"""Our discrete BCQ or CQL against d3rlpy's on the same MLP, settings and batches, one thread.

Both learners get the same MLP network (the flattened 4 × 10 stack → 100 → 100 (ReLU) → Q(5),
``QNetworkConfig(encoder="mlp")``, and for BCQ an imitation head on the shared encoder),
Adam at the same learning rate, the same γ, batch size and target update interval, and the
same batches in the same order. d3rlpy runs in its own environment (``make bench-d3rlpy``
builds ``.venv-d3rlpy``: d3rlpy 2.8.1 pins gymnasium 1.0.0, we 1.4.0) as a child process
(``benchmarks/d3rlpy_child.py``); the two are timed alternately, one round of ``--every``
updates each, on one thread in the same run, so that a machine's drift hits them alike. The
first round is the warm-up and is not counted in the rates.

For CQL the comparison is also a check that the two compute the same thing: our CQL is
configured to d3rlpy's ``DiscreteCQL`` loss (Huber δ = 1 TD loss of Double DQN, mean over
the batch, plus α times the batch mean of log Σ_a exp Q(s, a) − Q(s, a_data); α = 1; no
weight penalty, as d3rlpy's Adam has none: ``l2=0``), both start from the same weights (ours,
copied into d3rlpy's online and target networks) and copy the target after the same updates,
and every ``--every`` updates both report their loss, TD loss, conservative gap and mean
Q(s, a_data) on one fixed batch that is not trained on: the learning curves side by side,
with the largest difference between them.

The batches: 64 distinct batches of 36 transitions from a synthetic behaviour policy, so
that the curves have something to learn (observations uniform in [0, 1]; the logged action
is the argmax of the last observation's first five features with probability 0.7, uniform
otherwise; the reward is the last observation's sixth feature less 0.2 per action away from
that argmax, plus N(0, 0.1) noise; an episode ends with probability 1/1440). What is timed
does not depend on their content.

Prints one JSON object. Run: ``.venv/bin/python benchmarks/d3rlpy_compare.py [--algo cql]
[--every 500] [--rounds 40] [--d3rlpy-python .venv-d3rlpy/bin/python]``;
``bench_training.py`` calls :func:`compare` for its BCQ figures.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import statistics
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policies.learners import BCQConfig, CQLConfig, Learner, make_learner

BATCH = 36
DISTINCT_BATCHES = 64
DEFAULT_PYTHON = Path(__file__).resolve().parents[1] / ".venv-d3rlpy" / "bin" / "python"
NETWORKS = {
    "bcq": "MLP 40 → 100 → 100 → Q(5) + imitation(5), shared encoder",
    "cql": "MLP 40 → 100 → 100 → Q(5)",
}


@dataclass(frozen=True)
class Transitions:
    """A batch of B transitions with the fields :class:`policies.learners.Batch` reads."""

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    done: np.ndarray
    weights: np.ndarray


def behaviour_batches(n: int = DISTINCT_BATCHES, seed: int = 0) -> list[Transitions]:
    """``n`` batches of the synthetic behaviour policy of the module's docstring."""
    rng = np.random.default_rng(seed)
    shape = (BATCH, 4, 10)
    batches = []
    for _ in range(n):
        obs = rng.random(shape, dtype=np.float32)
        best = obs[:, -1, :5].argmax(axis=1)
        action = np.where(rng.random(BATCH) < 0.7, best, rng.integers(0, 5, BATCH))
        reward = obs[:, -1, 5] - 0.2 * np.abs(action - best) + rng.normal(0.0, 0.1, BATCH)
        batches.append(
            Transitions(
                obs=obs,
                action=action.astype(np.int64),
                reward=reward.astype(np.float32),
                next_obs=rng.random(shape, dtype=np.float32),
                done=(rng.random(BATCH) < 1 / 1440).astype(np.float32),
                weights=np.ones(BATCH, dtype=np.float32),
            )
        )
    return batches


def our_learner(algo: str) -> Learner:
    """Our learner of the comparison: the MLP network and, for CQL, d3rlpy's loss."""
    if algo == "cql":  # d3rlpy's Adam has no weight decay; Huber δ = 1 and α = 1 as theirs
        return make_learner("cql", seed=0, loss="huber", cql_alpha=1.0, l2=0.0,
                            network={"encoder": "mlp"})  # fmt: skip
    return make_learner("bcq", seed=0, loss="huber", network={"encoder": "mlp"})


def linear_layers(learner: Learner) -> dict[str, np.ndarray]:
    """Weights and biases of the Q-network's linear layers in order (``init_<i>_…``), the
    imitation head left out: what d3rlpy's Q-network starts from."""
    layers = [
        m
        for m in learner.online.modules()
        if isinstance(m, torch.nn.Linear) and m is not learner.online.imitation
    ]
    arrays = {}
    for i, layer in enumerate(layers):
        arrays[f"init_{i}_weight"] = layer.weight.detach().numpy().copy()
        arrays[f"init_{i}_bias"] = layer.bias.detach().numpy().copy()
    return arrays


def write_batches(
    path: Path,
    batches: Sequence[Any],
    n_actions: int,
    eval_batch: Any | None = None,
    init: dict[str, np.ndarray] | None = None,
) -> None:
    """The child's ``--batches`` file: the batches with flattened observations, the fixed
    evaluation batch (``eval_*``) and the initial weights (``init_*``) when given."""
    arrays: dict[str, Any] = {
        "obs": np.stack([b.obs.reshape(len(b.obs), -1) for b in batches]),
        "next_obs": np.stack([b.next_obs.reshape(len(b.next_obs), -1) for b in batches]),
        "action": np.stack([b.action for b in batches]),
        "reward": np.stack([b.reward for b in batches]),
        "done": np.stack([b.done for b in batches]),
        "n_actions": n_actions,
    }
    if eval_batch is not None:
        arrays |= {
            "eval_obs": eval_batch.obs.reshape(len(eval_batch.obs), -1),
            "eval_next_obs": eval_batch.next_obs.reshape(len(eval_batch.next_obs), -1),
            "eval_action": eval_batch.action,
            "eval_reward": eval_batch.reward,
            "eval_done": eval_batch.done,
        }
    arrays |= init or {}
    np.savez(path, **arrays)


class D3rlpyChild:
    """d3rlpy's algorithm of the same name in its own environment (d3rlpy_child.py), set
    up with ``learner``'s settings, timed and evaluated on request."""

    def __init__(
        self, python: Path, batches: Path, algo: str, learner: Learner, threads: int = 1
    ) -> None:
        c = learner.config
        if algo == "bcq":
            assert isinstance(c, BCQConfig)
            own = ["--threshold", str(c.threshold), "--logit-penalty", str(c.logit_penalty)]
        else:
            assert isinstance(c, CQLConfig)
            own = ["--alpha", str(c.cql_alpha)]
        script = Path(__file__).with_name("d3rlpy_child.py")
        self.process = subprocess.Popen(
            [
                str(python), str(script), "--algo", algo, "--batches", str(batches),
                "--threads", str(threads),
                "--learning-rate", str(c.learning_rate), "--gamma", str(c.gamma),
                "--hidden", ",".join(str(u) for u in c.network.hidden),
                "--target-update-interval", str(c.target_update_interval), *own,
            ],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )  # fmt: skip
        self.info = self._read()

    def _ask(self, request: dict[str, object]) -> dict[str, Any]:
        assert self.process.stdin is not None
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        return self._read()

    def _read(self) -> dict[str, Any]:
        assert self.process.stdout is not None
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError("d3rlpy child process ended early (run it by hand to see why)")
        result: dict[str, Any] = json.loads(line)
        return result

    def time_updates(self, steps: int) -> float:
        """Seconds of the next ``steps`` updates."""
        return float(self._ask({"run": steps})["seconds"])

    def evaluate(self) -> dict[str, float]:
        """Loss, its parts and the mean Q(s, a_data) on the fixed batch."""
        return {name: float(v) for name, v in self._ask({"eval": True}).items()}

    def close(self) -> None:
        """End the child (it exits when its input closes)."""
        assert self.process.stdin is not None
        self.process.stdin.close()
        self.process.wait(timeout=60)


class OurSide:
    """Our learner on the same batches, cycled from one round to the next as the child's."""

    def __init__(self, learner: Learner, batches: Sequence[Any]) -> None:
        self.learner = learner
        self.batches = batches
        self.done = 0

    def time_updates(self, steps: int) -> float:
        """Seconds of the next ``steps`` calls of ``learner.update``."""
        n = len(self.batches)
        t0 = time.perf_counter()
        for i in range(self.done, self.done + steps):
            self.learner.update(self.batches[i % n])
        self.done += steps
        return time.perf_counter() - t0

    def evaluate(self, batch: Any) -> dict[str, float]:
        """The loss, its parts and the mean Q(s, a_data) on ``batch``, without a step."""
        with torch.no_grad():
            loss = self.learner.compute_loss(self.learner.tensors(batch))
        terms = {name: float(v) for name, v in loss.terms.items() if name != "logit_loss"}
        return {"loss": float(loss.total), **terms, "q_mean": float(loss.q.mean())}


def rates(steps: int, seconds: list[float]) -> dict[str, float]:
    """Best and median updates per second of rounds of ``steps`` updates."""
    return {
        "best": round(steps / min(seconds), 1),
        "median": round(steps / statistics.median(seconds), 1),
    }


def compare(
    algo: str,
    batches: Sequence[Any],
    *,
    every: int,
    rounds: int,
    python: Path = DEFAULT_PYTHON,
    eval_batch: Any | None = None,
) -> dict[str, Any] | str:
    """Our ``algo`` and d3rlpy's on the same network and batches, timed alternately on one
    thread in rounds of ``every`` updates (``rounds`` counted after a warm-up round); with
    ``eval_batch``, the learning curves on it (CQL: from the same initial weights)."""
    if not python.is_file():
        return f"skipped: {python} not found (make bench-d3rlpy builds it)"
    learner = our_learner(algo)
    ours = OurSide(learner, batches)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "batches.npz"
        init = linear_layers(learner) if algo == "cql" else None
        write_batches(path, batches, learner.config.network.n_actions, eval_batch, init)
        child = D3rlpyChild(python, path, algo, learner, threads=1)
        curve: dict[str, list[Any]] = {"updates": [], "ours": [], "d3rlpy": []}

        def point() -> None:
            curve["updates"].append(ours.done)
            curve["ours"].append(ours.evaluate(eval_batch))
            curve["d3rlpy"].append(child.evaluate())

        if eval_batch is not None:
            point()
        ours_seconds: list[float] = []
        theirs_seconds: list[float] = []
        for r in range(rounds + 1):  # round 0: the warm-up
            ours_time = ours.time_updates(every)
            theirs_time = child.time_updates(every)
            if r > 0:
                ours_seconds.append(ours_time)
                theirs_seconds.append(theirs_time)
            if eval_batch is not None:
                point()
        child.close()
    ours_rate, theirs_rate = rates(every, ours_seconds), rates(every, theirs_seconds)
    report: dict[str, Any] = {
        "algo": algo,
        "network": NETWORKS[algo],
        "threads": 1,
        "parameters": {
            "ours": sum(p.numel() for p in learner.online.parameters()),
            "d3rlpy": child.info["parameters"],
        },
        "d3rlpy_version": child.info["d3rlpy"],
        "torch": {"ours": torch.__version__, "d3rlpy": child.info["torch"]},
        "same_initial_weights": algo == "cql",  # BCQ's imitators start apart
        "updates_per_round": every,
        "rounds": rounds,
        "steps_per_s": {"ours": ours_rate, "d3rlpy": theirs_rate},
        "speedup_best": round(ours_rate["best"] / theirs_rate["best"], 2),
        "speedup_median": round(ours_rate["median"] / theirs_rate["median"], 2),
    }
    if eval_batch is not None:
        report["curve"] = side_by_side(curve)
    return report


def side_by_side(curve: dict[str, list[Any]]) -> dict[str, Any]:
    """The curves as columns per figure (5 significant digits) and their largest gaps."""
    names = [n for n in curve["ours"][0] if n in curve["d3rlpy"][0]]
    columns: dict[str, Any] = {"updates": curve["updates"]}
    largest: dict[str, float] = {}
    for name in names:
        ours = [p[name] for p in curve["ours"]]
        theirs = [p[name] for p in curve["d3rlpy"]]
        columns[name] = {
            "ours": [float(f"{v:.5g}") for v in ours],
            "d3rlpy": [float(f"{v:.5g}") for v in theirs],
        }
        largest[name] = float(f"{max(abs(a - b) for a, b in zip(ours, theirs, strict=True)):.3g}")
    columns["max_abs_difference"] = largest
    return columns


def compact_json(report: object) -> str:
    """``report`` as indented JSON with every list of numbers on one line."""
    text = json.dumps(report, indent=2)
    return re.sub(
        r"\[\s*([-0-9.e+,\s]*?)\s*\]",
        lambda m: "[" + " ".join(m.group(1).split()) + "]",
        text,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", choices=("bcq", "cql"), default="cql")
    parser.add_argument("--every", type=int, default=500, help="updates per timed round")
    parser.add_argument("--rounds", type=int, default=40, help="timed rounds after the warm-up")
    parser.add_argument(
        "--d3rlpy-python",
        default=str(DEFAULT_PYTHON),
        help="python of the environment that has d3rlpy (default .venv-d3rlpy)",
    )
    args = parser.parse_args()
    batches = behaviour_batches(DISTINCT_BATCHES + 1)
    report = compare(
        args.algo,
        batches[:DISTINCT_BATCHES],
        every=args.every,
        rounds=args.rounds,
        python=Path(args.d3rlpy_python),
        eval_batch=batches[DISTINCT_BATCHES],
    )
    if isinstance(report, dict):
        report = {"machine": platform.platform(), "batch": BATCH, **report}
    print(compact_json(report))


if __name__ == "__main__":
    main()
