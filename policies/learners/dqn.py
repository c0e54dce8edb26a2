"""DQN and Double DQN on the LSTM Q-network, trained offline from logged transitions."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from policies.learners.base import Learner, LearnerConfig, Loss, TensorBatch, masked

__all__ = ["DQN", "DQNConfig", "DoubleDQN", "DoubleDQNConfig"]


@dataclass(frozen=True)
class DQNConfig(LearnerConfig):
    """Deep Q-learning (Mnih et al. 2015) with a target network and the Huber loss.

    .. math::

        y = r + γ\\,(1 - d)\\,\\max_{a'} Q_{θ^-}(s', a'), \\qquad
        L(θ) = \\frac1B \\sum_i w_i\\, \\mathrm{Huber}_δ\\big(y_i - Q_θ(s_i, a_i)\\big),

    θ⁻ the target network, copied from θ every ``target_update_interval`` updates (or
    moved towards it by ``target_tau``), w the importance weights of the batch. On
    decision transitions γ is each transition's own :math:`γ^k` and the max runs over the
    actions the start mask allows at s′. Defaults: SIMIL paper, Table 1 (see
    :class:`~policies.learners.base.LearnerConfig` for every field).
    """


@dataclass(frozen=True)
class DoubleDQNConfig(DQNConfig):
    """Double DQN (van Hasselt et al. 2016): the online network picks a', the target values it.

    .. math::

        a^* = \\arg\\max_{a'} Q_θ(s', a'), \\qquad
        y = r + γ\\,(1 - d)\\,Q_{θ^-}(s', a^*),

    with the loss of :class:`DQNConfig`.
    """


class DQN(Learner):
    """DQN: the target is the target network's best next value."""

    algo: ClassVar[str] = "dqn"
    config_class: ClassVar[type[LearnerConfig]] = DQNConfig

    def compute_target(self, t: TensorBatch) -> Tensor:
        """y (B,) = r + γ(1 − d) max_a' Q_target(s', a') (call without gradients)."""
        next_q = masked(self.target(t.next_obs)[:, 0], t.next_mask)
        return t.reward + self.bootstrap(t) * next_q.max(dim=1).values

    def compute_loss(self, t: TensorBatch) -> Loss:
        """Weighted TD loss of Q(s, a) against :meth:`compute_target` (no gradient through y)."""
        q_all = self.online(t.obs)[:, 0]
        q = q_all.gather(1, t.action[:, None]).squeeze(1)
        with torch.no_grad():
            y = self.compute_target(t)
        return self.td_terms(q, y, t.weights, q_all)


class DoubleDQN(DQN):
    """Double DQN: :meth:`next_action` by the online network, valued by the target."""

    algo: ClassVar[str] = "ddqn"
    config_class: ClassVar[type[LearnerConfig]] = DoubleDQNConfig

    def next_action(self, t: TensorBatch) -> Tensor:
        """a* (B,) = argmax_a' Q_online(s', a') over the allowed a'."""
        return masked(self.online(t.next_obs)[:, 0], t.next_mask).argmax(dim=1)

    def compute_target(self, t: TensorBatch) -> Tensor:
        """y (B,) = r + γ(1 − d) Q_target(s', a*) (call without gradients)."""
        next_q = self.target(t.next_obs)[:, 0].gather(1, self.next_action(t)[:, None])
        return t.reward + self.bootstrap(t) * next_q.squeeze(1)
