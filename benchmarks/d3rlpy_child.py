"""d3rlpy's DiscreteBCQ timed on given batches: the other side of bench_training's comparison.

Runs in its own environment (``.venv-d3rlpy``, made by ``make bench-d3rlpy``): d3rlpy 2.8.1
pins gymnasium 1.0.0, the project 1.4.0, so the two cannot share one. bench_training.py
starts it as a child process and talks to it over stdin/stdout, one JSON object per line,
so that both learners are timed alternately in the same run:

* child → ``{"ready": true, "d3rlpy": version, "torch": version, "parameters": n}``
* parent → ``{"run": steps}``; child → ``{"seconds": s}`` (``steps`` calls of
  ``DiscreteBCQ.update`` on the batches, cycled; numpy → tensors included, as in ours)
* parent closes stdin; the child exits.

Arguments: ``--batches FILE.npz`` (``obs``/``next_obs`` (n, B, stack · features),
``action``/``reward``/``done`` (n, B)), ``--threads N``, the shared settings
``--learning-rate``, ``--gamma``, ``--hidden``, ``--target-update-interval``,
``--threshold``, ``--logit-penalty``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import d3rlpy
import numpy as np
import torch
from d3rlpy.dataset import TransitionMiniBatch


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--batches", required=True)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--learning-rate", type=float, required=True)
    parser.add_argument("--gamma", type=float, required=True)
    parser.add_argument("--hidden", required=True, help="comma-separated units")
    parser.add_argument("--target-update-interval", type=int, required=True)
    parser.add_argument("--threshold", type=float, required=True)
    parser.add_argument("--logit-penalty", type=float, required=True)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    d3rlpy.seed(args.seed)

    data = np.load(args.batches)
    n, b, width = data["obs"].shape
    column = {name: data[name].astype(np.float32)[..., None] for name in ("action", "reward")}
    batches = [
        TransitionMiniBatch(
            observations=data["obs"][i],
            actions=column["action"][i],
            rewards=column["reward"][i],
            next_observations=data["next_obs"][i],
            next_actions=np.zeros((b, 1), dtype=np.float32),
            terminals=data["done"][i].astype(np.float32)[:, None],
            intervals=np.ones((b, 1), dtype=np.float32),
            transitions=[],
        )
        for i in range(n)
    ]
    n_actions = int(data["n_actions"])
    algo = d3rlpy.algos.DiscreteBCQConfig(
        learning_rate=args.learning_rate,
        batch_size=b,
        gamma=args.gamma,
        encoder_factory=d3rlpy.models.VectorEncoderFactory(
            hidden_units=[int(u) for u in args.hidden.split(",")]
        ),
        action_flexibility=args.threshold,
        beta=args.logit_penalty,
        target_update_interval=args.target_update_interval,
        share_encoder=True,
    ).create(device="cpu:0")
    algo.create_impl((width,), n_actions)
    assert algo.impl is not None
    trained = {  # the online Q-function and the imitator share the encoder: count it once
        id(p): p.numel()
        for name, module in algo.impl.modules.get_torch_modules().items()
        if name != "targ_q_funcs"
        for p in module.parameters()
    }
    parameters = sum(trained.values())
    print(
        json.dumps(
            {
                "ready": True,
                "d3rlpy": d3rlpy.__version__,
                "torch": torch.__version__,
                "parameters": parameters,
            }
        ),
        flush=True,
    )
    for line in sys.stdin:
        steps = int(json.loads(line)["run"])
        t0 = time.perf_counter()
        for i in range(steps):
            algo.update(batches[i % n])
        print(json.dumps({"seconds": time.perf_counter() - t0}), flush=True)


if __name__ == "__main__":
    main()
