"""Gradient steps per second of the learners on the paper's network, CPU, batch 36.

Prints one JSON object:

* ``steps_per_s``: for each algorithm and torch thread count, ``Learner.update`` on random
  batches (36 transitions of (4, 10) observations, SIMIL paper Table 1 network and
  settings): the best and the median of ``--repeats`` runs of ``--steps`` updates, the
  thread counts interleaved so that the machine's drift hits them alike;
* ``breakdown_us``: where one update's time goes, per algorithm on one thread, in µs:
  batch to tensors, forward and loss (``of_which_target``: the TD target's forward passes
  alone), backward (with the L2 gradient), Adam step, figures; and the LSTM alone
  (``lstm_forward_backward``: online LSTM forward + backward, ``lstm_forward``: one
  forward without gradients);
* ``baseline``: the same REM update written with torch's defaults in the same run (Adam's
  per-tensor loop, the L2 penalty as a loss term, ``loss.item()`` per figure), the
  reference for what the learners' choices buy;
* ``flops``: the multiply-adds of one update (online forward, its backward ≈ 2× forward,
  the target's forward) and the rate they run at, against a large single-thread matrix
  product in the same run: how far the small batch-36 kernels are from the core's peak;
* ``d3rlpy``: our discrete BCQ and CQL against d3rlpy's ``DiscreteBCQ`` and
  ``DiscreteCQL`` on the same MLP network (flattened 4 × 10 stack → 100 → 100 → Q, and
  for BCQ an imitation head on the shared encoder), the same settings (Adam 3e-5, γ 0.99,
  Huber TD loss, batch 36; BCQ's threshold 0.3 and β 1e-2, CQL's α 1) and the same
  batches, timed alternately on one thread in rounds of ``--steps`` updates
  (``benchmarks/d3rlpy_compare.py``, which also prints CQL's learning curves side by side
  when run on its own). d3rlpy runs in its own environment (``make bench-d3rlpy`` builds
  ``.venv-d3rlpy``: d3rlpy 2.8.1 pins gymnasium 1.0.0, we 1.4.0) as a child process
  (``benchmarks/d3rlpy_child.py``); skipped if it is missing.

Run: ``.venv/bin/python benchmarks/bench_training.py [--steps 500] [--repeats 3]
[--threads 1,2] [--algos dqn,ddqn,rem,bcq] [--d3rlpy-python .venv-d3rlpy/bin/python]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import d3rlpy_compare  # the sibling script (benchmarks/ is on the path)
import numpy as np
import torch
from torch.nn.functional import huber_loss

from policies.learners import REM, Learner, make_learner
from policies.networks import QNetwork, QNetworkConfig

BATCH = 36
DISTINCT_BATCHES = 64


@dataclass(frozen=True)
class RandomBatch:
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    done: np.ndarray
    weights: np.ndarray


def random_batches(seed: int = 0) -> list[RandomBatch]:
    rng = np.random.default_rng(seed)
    shape = (BATCH, 4, 10)
    return [
        RandomBatch(
            obs=rng.random(shape, dtype=np.float32),
            action=rng.integers(0, 5, BATCH),
            reward=rng.normal(size=BATCH).astype(np.float32),
            next_obs=rng.random(shape, dtype=np.float32),
            done=(rng.random(BATCH) < 1 / 1440).astype(np.float32),
            weights=np.ones(BATCH, dtype=np.float32),
        )
        for _ in range(DISTINCT_BATCHES)
    ]


def time_updates(learner: Learner, batches: list[RandomBatch], steps: int) -> float:
    """Seconds of ``steps`` calls of ``learner.update``."""
    t0 = time.perf_counter()
    for i in range(steps):
        learner.update(batches[i % DISTINCT_BATCHES])
    return time.perf_counter() - t0


def breakdown(learner: Learner, batches: list[RandomBatch], steps: int) -> dict[str, float]:
    """Mean µs per phase of :meth:`Learner.update`, called phase by phase."""
    phases = dict.fromkeys(
        ("batch_to_tensors", "forward_and_loss", "backward", "adam_step", "figures"), 0.0
    )
    for i in range(steps):
        b = batches[i % DISTINCT_BATCHES]
        t0 = time.perf_counter()
        t = learner.tensors(b)
        t1 = time.perf_counter()
        loss = learner.compute_loss(t)
        t2 = time.perf_counter()
        learner.backward(loss)
        t3 = time.perf_counter()
        learner.step()
        t4 = time.perf_counter()
        learner.record(loss)
        t5 = time.perf_counter()
        for name, dt in zip(phases, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
            phases[name] += dt
    result = {name: round(1e6 * total / steps, 1) for name, total in phases.items()}

    t = learner.tensors(batches[0])
    alpha = learner.draw_alpha() if isinstance(learner, REM) else None
    with torch.no_grad():
        t0 = time.perf_counter()
        for _ in range(steps):
            if isinstance(learner, REM):
                learner.compute_target(t, alpha)
            else:
                learner.compute_target(t)
        result["of_which_target"] = round(1e6 * (time.perf_counter() - t0) / steps, 1)
    lstm = learner.online.lstm
    assert lstm is not None
    t0 = time.perf_counter()
    for _ in range(steps):
        lstm(t.obs)[1][0].sum().backward()
    result["lstm_forward_backward"] = round(1e6 * (time.perf_counter() - t0) / steps, 1)
    with torch.no_grad():
        t0 = time.perf_counter()
        for _ in range(steps):
            lstm(t.obs)
    result["lstm_forward"] = round(1e6 * (time.perf_counter() - t0) / steps, 1)
    return result


class BaselineREM:
    """REM written with torch's defaults (what the learners are measured against)."""

    def __init__(self) -> None:
        torch.manual_seed(0)
        self.online = QNetwork(QNetworkConfig(heads=5))
        self.target = QNetwork(QNetworkConfig(heads=5))
        self.target.load_state_dict(self.online.state_dict())
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=3e-5)
        self.generator = torch.Generator().manual_seed(0)

    def update(self, b: RandomBatch) -> dict[str, float]:
        obs, next_obs = torch.from_numpy(b.obs), torch.from_numpy(b.next_obs)
        action, reward = torch.from_numpy(b.action), torch.from_numpy(b.reward)
        done, weights = torch.from_numpy(b.done), torch.from_numpy(b.weights)
        alpha = torch.rand(5, generator=self.generator)
        alpha = alpha / alpha.sum()
        q = (self.online(obs) * alpha[None, :, None]).sum(1).gather(1, action[:, None])[:, 0]
        with torch.no_grad():
            next_q = (self.target(next_obs) * alpha[None, :, None]).sum(1).max(1).values
            y = reward + 0.99 * (1 - done) * next_q
        td_loss = (weights * huber_loss(q, y, reduction="none")).mean()
        loss = td_loss + 1e-6 * self.online.l2_penalty()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return {"loss": loss.item(), "q_mean": q.mean().item()}


def network_flops(config: QNetworkConfig) -> int:
    """Floating-point operations (2 per multiply-add) of one forward pass of one sample."""
    c = config
    flops = 0
    width = c.stack * c.n_features
    if c.encoder == "lstm":  # 4 gates of (input + hidden) × hidden per step
        flops += 2 * c.stack * 4 * c.lstm_hidden * (c.n_features + c.lstm_hidden)
        width = c.lstm_hidden
    for units in c.hidden:
        flops += 2 * width * units
        width = units
    flops += 2 * width * c.heads * c.n_actions
    if c.imitation_head:
        flops += 2 * width * c.n_actions
    return flops


def gemm_gflops(size: int = 512, repeats: int = 40) -> float:
    """GFLOP/s of a (size × size) float32 matrix product on the current thread count."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    for _ in range(5):
        a @ b
    t0 = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * size**3 * repeats / (time.perf_counter() - t0) / 1e9


def flops_report(rem_steps_per_s: float) -> dict[str, float | int | str]:
    """FLOPs of one REM update on the paper's network and the rate they run at."""
    per_sample = network_flops(QNetworkConfig(heads=5))
    # online forward + backward (≈ 2 × forward) + target forward, for each sample
    per_update = BATCH * per_sample * 4
    torch.set_num_threads(1)
    peak = gemm_gflops()
    achieved = per_update * rem_steps_per_s / 1e9
    return {
        "forward_flops_per_sample": per_sample,
        "rem_update_mflops": round(per_update / 1e6, 1),
        "rem_gflops_achieved": round(achieved, 1),
        "gemm_512_gflops_1_thread": round(peak, 1),
        "fraction_of_gemm": round(achieved / peak, 3),
        "what": "REM update = 36 × (forward + 2 × forward for backward + target forward)",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=500, help="updates per timed run")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per setting")
    parser.add_argument("--threads", default="1,2", help="torch thread counts to compare")
    parser.add_argument("--algos", default="dqn,ddqn,rem,bcq", help="algorithms to time")
    parser.add_argument(
        "--d3rlpy-python",
        default=str(d3rlpy_compare.DEFAULT_PYTHON),
        help="python of the environment that has d3rlpy (default .venv-d3rlpy)",
    )
    args = parser.parse_args()
    default_threads = torch.get_num_threads()
    threads = [int(n) for n in args.threads.split(",")]
    algos = args.algos.split(",")
    batches = random_batches()
    d3rlpy_python = Path(args.d3rlpy_python)

    learners = {(algo, n): make_learner(algo, seed=0) for algo in algos for n in threads}
    baseline = BaselineREM()
    seconds: dict[tuple[str, int], list[float]] = {key: [] for key in learners}
    baseline_seconds: list[float] = []
    for n in threads:  # warm-up: allocator, oneDNN primitive caches
        torch.set_num_threads(n)
        for algo in algos:
            time_updates(learners[algo, n], batches, 100)
    for _ in range(args.repeats):
        for n in threads:
            torch.set_num_threads(n)
            for algo in algos:
                seconds[algo, n].append(time_updates(learners[algo, n], batches, args.steps))
        torch.set_num_threads(1)
        t0 = time.perf_counter()
        for i in range(args.steps):
            baseline.update(batches[i % DISTINCT_BATCHES])
        baseline_seconds.append(time.perf_counter() - t0)

    def rates(times: list[float]) -> dict[str, float]:
        return {
            "best": round(args.steps / min(times), 1),
            "median": round(args.steps / statistics.median(times), 1),
        }

    steps_per_s = {
        algo: {f"threads_{n}": rates(seconds[algo, n]) for n in threads} for algo in algos
    }
    torch.set_num_threads(1)
    parts = {algo: breakdown(learners[algo, threads[0]], batches, args.steps) for algo in algos}
    report = {
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "torch_default_threads": default_threads,
        },
        "batch": BATCH,
        "steps": args.steps,
        "repeats": args.repeats,
        "steps_per_s": steps_per_s,
        "breakdown_us": parts,
        "baseline": {
            "what": "REM with torch defaults: for-loop Adam, L2 as a loss term, .item() figures",
            "threads": 1,
            "steps_per_s": rates(baseline_seconds),
        },
        "flops": flops_report(steps_per_s["rem"]["threads_1"]["best"])
        if "rem" in algos and 1 in threads
        else "skipped: needs rem on 1 thread",
        "d3rlpy": {
            algo: d3rlpy_compare.compare(
                algo, batches, every=args.steps, rounds=args.repeats, python=d3rlpy_python
            )
            for algo in ("bcq", "cql")
        },
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
