"""Discrete conservative Q-learning (Kumar, Zhou, Tucker & Levine 2020) on Double DQN."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from policies.learners.base import LearnerConfig
from policies.learners.dqn import DoubleDQN, DoubleDQNConfig
from simulator.errors import InputError

__all__ = ["CQL", "CQLConfig"]


@dataclass(frozen=True)
class CQLConfig(DoubleDQNConfig):
    """CQL(H) for discrete actions: the Double DQN loss plus the conservative term.

    .. math::

        L(θ) = \\frac1B \\sum_i w_i \\Big[\\mathrm{Huber}_δ\\big(y_i - Q_θ(s_i, a_i)\\big)
              + α \\big(\\log \\sum_a \\exp Q_θ(s_i, a) - Q_θ(s_i, a_i)\\big)\\Big],

    y the Double DQN target. The second term is the log-sum-exp form of CQL's minimum
    over the action distribution (the paper's CQL(H), as d3rlpy's ``DiscreteCQL`` has
    it): it pushes Q down where the data did not act and up where they did, so that the
    greedy policy does not exploit values the data never tested. ``cql_alpha`` α > 0 (1,
    d3rlpy's default); the other fields are :class:`DoubleDQNConfig`'s.
    """

    cql_alpha: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.cql_alpha > 0.0:
            raise InputError(f"cql cql_alpha is {self.cql_alpha!r}: CQL needs α > 0")


class CQL(DoubleDQN):
    """Discrete CQL: :class:`DoubleDQN` whose loss carries the conservative term
    (:meth:`~policies.learners.base.Learner.td_terms` adds it whenever ``cql_alpha`` > 0,
    so REM and BCQ can carry it too)."""

    algo: ClassVar[str] = "cql"
    config_class: ClassVar[type[LearnerConfig]] = CQLConfig
