"""d3rlpy's DiscreteBCQ or DiscreteCQL on given batches: the other side of d3rlpy_compare.py.

Runs in its own environment (``.venv-d3rlpy``, made by ``make bench-d3rlpy``): d3rlpy 2.8.1
pins gymnasium 1.0.0, the project 1.4.0, so the two cannot share one. d3rlpy_compare.py
(for bench_training.py, or on its own) starts it as a child process and talks to it over
stdin/stdout, one JSON object per line, so that both learners are timed alternately in the
same run:

* child → ``{"ready": true, "d3rlpy": version, "torch": version, "parameters": n}``
* parent → ``{"run": steps}``; child → ``{"seconds": s}`` (``steps`` calls of the
  algorithm's ``update`` on the batches, cycled, the cycle going on from one run to the
  next; numpy → tensors included, as in ours)
* parent → ``{"eval": true}``; child → the algorithm's loss and its parts, and the mean
  Q(s, a) of the data actions, on the file's fixed ``eval_*`` batch, without a step
  (CQL: ``loss``, ``td_loss``, ``cql_gap``, ``q_mean``; BCQ: ``loss``, ``td_loss``,
  ``imitation_loss``, ``q_mean``)
* parent closes stdin; the child exits.

The update counter starts at 1 rather than d3rlpy's 0 (``set_grad_step``), so that the hard
target copies fall after the same updates as ours (after update k·interval; d3rlpy's own
count also copies after its very first update).

Arguments: ``--algo bcq|cql``, ``--batches FILE.npz`` (``obs``/``next_obs``
(n, B, stack · features), ``action``/``reward``/``done`` (n, B), ``n_actions``; optional
``eval_obs``, ``eval_next_obs`` (B, stack · features), ``eval_action``, ``eval_reward``,
``eval_done`` (B,), and ``init_<i>_weight``/``init_<i>_bias`` for the i-th linear layer of
the Q-network, which then starts from these weights in both its online and target copies),
``--threads N``, the shared settings ``--learning-rate``, ``--gamma``, ``--hidden``,
``--target-update-interval``, and BCQ's ``--threshold`` and ``--logit-penalty`` or CQL's
``--alpha``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import d3rlpy
import numpy as np
import torch
from d3rlpy.dataset import TransitionMiniBatch
from d3rlpy.torch_utility import TorchMiniBatch


def minibatch(data: Any, prefix: str, index: int | None = None) -> TransitionMiniBatch:
    """The transitions ``data[prefix + name]`` (row ``index`` if given) as d3rlpy's batch."""

    def column(name: str) -> np.ndarray:
        values = data[prefix + name]
        return values if index is None else values[index]

    b = len(column("action"))
    return TransitionMiniBatch(
        observations=column("obs").astype(np.float32),
        actions=column("action").astype(np.float32)[:, None],
        rewards=column("reward").astype(np.float32)[:, None],
        next_observations=column("next_obs").astype(np.float32),
        next_actions=np.zeros((b, 1), dtype=np.float32),
        terminals=column("done").astype(np.float32)[:, None],
        intervals=np.ones((b, 1), dtype=np.float32),
        transitions=[],
    )


def build(args: argparse.Namespace, batch_size: int) -> Any:
    """The d3rlpy algorithm of ``--algo`` with the shared settings (not yet created)."""
    shared = {
        "learning_rate": args.learning_rate,
        "batch_size": batch_size,
        "gamma": args.gamma,
        "encoder_factory": d3rlpy.models.VectorEncoderFactory(
            hidden_units=[int(u) for u in args.hidden.split(",")]
        ),
        "target_update_interval": args.target_update_interval,
    }
    if args.algo == "bcq":
        return d3rlpy.algos.DiscreteBCQConfig(
            **shared,
            action_flexibility=args.threshold,
            beta=args.logit_penalty,
            share_encoder=True,
        ).create(device="cpu:0")
    return d3rlpy.algos.DiscreteCQLConfig(**shared, alpha=args.alpha).create(device="cpu:0")


def load_initial_weights(algo: Any, data: Any) -> None:
    """Copy ``init_<i>_weight``/``_bias`` into the i-th linear layer of both Q-networks."""
    modules = algo.impl.modules
    for networks in (modules.q_funcs, modules.targ_q_funcs):
        layers = [m for m in networks[0].modules() if isinstance(m, torch.nn.Linear)]
        with torch.no_grad():
            for i, layer in enumerate(layers):
                layer.weight.copy_(torch.from_numpy(data[f"init_{i}_weight"]))
                layer.bias.copy_(torch.from_numpy(data[f"init_{i}_bias"]))


def evaluate(algo: Any, batch: TransitionMiniBatch, gamma: float) -> dict[str, float]:
    """The algorithm's loss, its parts and the mean Q(s, a_data) on ``batch``, no step."""
    impl = algo.impl
    with torch.no_grad():
        t = TorchMiniBatch.from_batch(
            batch=batch, gamma=gamma, compute_returns_to_go=False, device="cpu:0"
        )
        loss = impl.compute_loss(t, impl.compute_target(t))
        q = impl._q_func_forwarder.compute_expected_q(t.observations)
        q_data = q.gather(1, t.actions.long()).mean()
    figures = {"loss": loss.loss, "td_loss": loss.td_loss}
    if hasattr(loss, "conservative_loss"):  # DiscreteCQLLoss: the bracket's mean, before α
        figures["cql_gap"] = loss.conservative_loss
    else:  # DiscreteBCQLoss
        figures["imitation_loss"] = loss.imitator_loss
    figures["q_mean"] = q_data
    return {name: float(value) for name, value in figures.items()}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--algo", choices=("bcq", "cql"), default="bcq")
    parser.add_argument("--batches", required=True)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--learning-rate", type=float, required=True)
    parser.add_argument("--gamma", type=float, required=True)
    parser.add_argument("--hidden", required=True, help="comma-separated units")
    parser.add_argument("--target-update-interval", type=int, required=True)
    parser.add_argument("--threshold", type=float, help="BCQ's action flexibility")
    parser.add_argument("--logit-penalty", type=float, help="BCQ's β")
    parser.add_argument("--alpha", type=float, help="CQL's α")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    needed = ("threshold", "logit_penalty") if args.algo == "bcq" else ("alpha",)
    for name in needed:
        if getattr(args, name) is None:
            parser.error(f"--algo {args.algo} needs --{name.replace('_', '-')}")
    torch.set_num_threads(args.threads)
    d3rlpy.seed(args.seed)

    data = np.load(args.batches)
    n, b, width = data["obs"].shape
    batches = [minibatch(data, "", i) for i in range(n)]
    eval_batch = minibatch(data, "eval_") if "eval_obs" in data else None
    algo = build(args, b)
    algo.create_impl((width,), int(data["n_actions"]))
    assert algo.impl is not None
    if "init_0_weight" in data:
        load_initial_weights(algo, data)
    algo.set_grad_step(1)  # copies after update k·interval, as ours (see the docstring)
    trained = {  # BCQ's Q-function and imitator share the encoder: count it once
        id(p): p.numel()
        for name, module in algo.impl.modules.get_torch_modules().items()
        if name != "targ_q_funcs"
        for p in module.parameters()
    }
    print(
        json.dumps(
            {
                "ready": True,
                "d3rlpy": d3rlpy.__version__,
                "torch": torch.__version__,
                "parameters": sum(trained.values()),
            }
        ),
        flush=True,
    )
    done = 0
    for line in sys.stdin:
        request = json.loads(line)
        if "eval" in request:
            if eval_batch is None:
                raise SystemExit("eval asked, but the batches file has no eval_* batch")
            print(json.dumps(evaluate(algo, eval_batch, args.gamma)), flush=True)
            continue
        steps = int(request["run"])
        t0 = time.perf_counter()
        for i in range(done, done + steps):
            algo.update(batches[i % n])
        print(json.dumps({"seconds": time.perf_counter() - t0}), flush=True)
        done += steps


if __name__ == "__main__":
    main()
