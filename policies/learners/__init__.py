"""Offline deep-RL learners of the DQN family on the LSTM Q-network (docs/training.md).

``DQN`` → ``DoubleDQN`` → ``BCQ`` (Double DQN plus an imitation mask) and ``CQL``
(Double DQN plus the conservative term, which any of them can carry), and ``REM`` on
``DQN`` with K heads; the imitation baselines ``BC`` → ``FBC`` (filtered BC) and ``TOPR``
(:mod:`policies.learners.imitation`) on the same network; all share
:class:`~policies.learners.base.Learner`. Build one with :func:`make_learner`::

    learner = make_learner("rem", seed=0)                  # SIMIL paper Table 1
    learner = make_learner("dqn", learning_rate=1e-3, network={"lstm_hidden": 16})
    figures = learner.update(batch)                         # {"loss": …, "q_mean": …}
    learner.save("policy.pt", {"problem": …, "dataset_sha256": …})
    learner = Learner.load("policy.pt"); actions = learner.act(obs_batch)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields, replace
from typing import Any

from policies.learners.base import (
    ARTIFACT_FORMAT,
    ARTIFACT_VERSION,
    Batch,
    Learner,
    LearnerConfig,
    Loss,
    TensorBatch,
)
from policies.learners.bcq import BCQ, BCQConfig
from policies.learners.cql import CQL, CQLConfig
from policies.learners.dqn import DQN, DoubleDQN, DoubleDQNConfig, DQNConfig
from policies.learners.imitation import BC, FBC, TOPR, BCConfig, FBCConfig, TOPRConfig
from policies.learners.rem import REM, REMConfig
from policies.networks import QNetworkConfig
from simulator.errors import InputError

__all__ = [
    "ALGORITHMS",
    "ARTIFACT_FORMAT",
    "ARTIFACT_VERSION",
    "BC",
    "BCQ",
    "CQL",
    "DQN",
    "FBC",
    "LEARNERS",
    "REM",
    "TOPR",
    "BCConfig",
    "BCQConfig",
    "Batch",
    "CQLConfig",
    "DQNConfig",
    "DoubleDQN",
    "DoubleDQNConfig",
    "FBCConfig",
    "Learner",
    "LearnerConfig",
    "Loss",
    "REMConfig",
    "TOPRConfig",
    "TensorBatch",
    "make_learner",
]

#: Learner classes by algorithm name.
LEARNERS: dict[str, type[Learner]] = {
    "dqn": DQN,
    "ddqn": DoubleDQN,
    "rem": REM,
    "bcq": BCQ,
    "cql": CQL,
    "bc": BC,
    "fbc": FBC,
    "topr": TOPR,
}

#: Algorithm names :func:`make_learner` accepts.
ALGORITHMS: tuple[str, ...] = tuple(LEARNERS)


def make_learner(
    algo: str,
    *,
    seed: int = 0,
    network: QNetworkConfig | Mapping[str, Any] | None = None,
    **overrides: object,
) -> Learner:
    """A new learner of ``algo`` with its configuration's defaults changed by ``overrides``.

    Parameters
    ----------
    algo
        One of :data:`ALGORITHMS`: ``dqn``, ``ddqn``, ``rem``, ``bcq``, ``cql``, ``bc``,
        ``fbc``, ``topr``.
    seed
        Seed of the network initialisation and of the learner's generator.
    network
        A whole :class:`~policies.networks.QNetworkConfig`, or a mapping of its fields
        that changes the algorithm's default network (REM keeps its 5 heads, BCQ its
        imitation head).
    **overrides
        Fields of the algorithm's config (``learning_rate=1e-3``,
        ``target_update_interval=100`` …).

    Raises
    ------
    InputError
        On an unknown algorithm, field or value.
    """
    if algo not in LEARNERS:
        raise InputError(f"algorithm {algo!r}: expected one of {', '.join(ALGORITHMS)}")
    learner_class = LEARNERS[algo]
    defaults = learner_class.config_class()
    known = {f.name for f in fields(defaults)} - {"network"}
    unknown = set(overrides) - known
    if unknown:
        raise InputError(
            f"{algo} configuration: unknown fields {', '.join(sorted(unknown))}; "
            f"known: {', '.join(sorted(known | {'network'}))}"
        )
    if network is None:
        net = defaults.network
    elif isinstance(network, QNetworkConfig):
        net = network
    else:
        net = QNetworkConfig.from_dict({**defaults.network.to_dict(), **dict(network)})
    changes: dict[str, Any] = dict(overrides)
    return learner_class(replace(defaults, network=net, **changes), seed=seed)
