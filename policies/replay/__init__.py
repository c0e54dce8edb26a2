"""Replay over a fixed set of transitions: uniform and proportional prioritized (PER).

* :class:`UniformReplay`, :class:`PrioritizedReplay` (:mod:`policies.replay.buffers`):
  mini-batches (:class:`Batch`) of one split of a :class:`~simulator.transitions.Transitions`,
  the 4-step stacked states gathered through its stack indices;
* :class:`SumTree` (:mod:`policies.replay.sum_tree`): the vectorised sum tree PER samples
  and updates its priorities with, O(B log n) per batch;
* :func:`make_replay` builds either by name (:data:`REPLAYS`).
"""

from __future__ import annotations

from policies.replay.buffers import (
    REPLAYS,
    STATE_VERSION,
    Batch,
    PERConfig,
    PrioritizedReplay,
    Replay,
    UniformReplay,
    make_replay,
)
from policies.replay.sum_tree import SumTree

__all__ = [
    "REPLAYS",
    "STATE_VERSION",
    "Batch",
    "PERConfig",
    "PrioritizedReplay",
    "Replay",
    "SumTree",
    "UniformReplay",
    "make_replay",
]
