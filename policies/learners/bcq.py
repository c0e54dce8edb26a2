"""Discrete batch-constrained Q-learning (Fujimoto, Conti, Ghavamzadeh & Pineau 2019).

Double DQN plus an imitation mask: an imitation head on the Q-network's trunk learns the
behaviour policy π(a|s) of the data; only actions the data makes likely enough may be
picked, when bootstrapping and when acting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import Tensor
from torch.nn.functional import cross_entropy

from policies.learners.base import LearnerConfig, Loss, TensorBatch, masked
from policies.learners.dqn import DoubleDQN, DoubleDQNConfig
from policies.networks import QNetworkConfig
from simulator.errors import InputError

__all__ = ["BCQ", "BCQConfig"]


def _bcq_network() -> QNetworkConfig:
    return QNetworkConfig(imitation_head=True)


@dataclass(frozen=True)
class BCQConfig(DoubleDQNConfig):
    """Discrete BCQ: Double DQN whose next action is restricted to the data's support.

    .. math::

        \\mathcal A_τ(s) = \\{a : π(a|s) / \\max_{\\hat a} π(\\hat a|s) > τ\\}, \\qquad
        a^* = \\arg\\max_{a' \\in \\mathcal A_τ(s')} Q_θ(s', a'),

        y = r + γ\\,(1 - d)\\,Q_{θ^-}(s', a^*),

        L(θ) = \\frac1B \\sum_i w_i \\Big[(y_i - Q_θ(s_i, a_i))^2
               - \\log π(a_i|s_i) + β\\, \\tfrac1{|A|} \\textstyle\\sum_a \\ell(s_i, a)^2\\Big],

    π = softmax of the imitation logits ℓ (on the Q-network's trunk); the policy acts by
    :math:`\\arg\\max_{a \\in \\mathcal A_τ(s)} Q_θ(s, a)`. An action is allowed iff its
    ratio exceeds τ (so ratio = τ is masked); the most likely action always is.

    Parameters
    ----------
    threshold
        τ (0.3, SIMIL paper Table 1), in [0, 1).
    logit_penalty
        β of the squared-logit regulariser (1e-2, as Fujimoto et al.).
    loss
        ``"mse"`` by Table 1 (``"huber"`` selectable); the other fields are those of
        :class:`~policies.learners.base.LearnerConfig`.
    """

    imitation: ClassVar[bool] = True

    loss: str = "mse"
    network: QNetworkConfig = field(default_factory=_bcq_network)
    threshold: float = 0.3
    logit_penalty: float = 1e-2

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.threshold < 1.0:
            raise InputError(f"BCQ threshold is {self.threshold!r}: it must lie in [0, 1)")
        if not self.logit_penalty >= 0.0:
            raise InputError(f"BCQ logit_penalty is {self.logit_penalty!r}: it must be >= 0")


class BCQ(DoubleDQN):
    """Discrete BCQ: :class:`DoubleDQN` with the imitation mask and the imitation loss."""

    algo: ClassVar[str] = "bcq"
    config_class: ClassVar[type[LearnerConfig]] = BCQConfig
    config: BCQConfig

    def allowed(self, logits: Tensor, mask: Tensor | None = None) -> Tensor:
        """Mask (B, A): π(a|s) / max π(·|s) > τ, computed in log space; with a start mask,
        among the actions it allows (the ratio to the likeliest of those, which is
        always allowed)."""
        if self.config.threshold == 0.0:  # every ratio is > 0; log 0 would not compare
            ones = torch.ones_like(logits, dtype=torch.bool)
            return ones if mask is None else mask
        log_pi = masked(logits.log_softmax(dim=1), mask)
        log_ratio = log_pi - log_pi.max(dim=1, keepdim=True).values
        return log_ratio > math.log(self.config.threshold)

    def masked_argmax(self, q: Tensor, logits: Tensor, mask: Tensor | None = None) -> Tensor:
        """argmax (B,) of ``q`` (B, A) over the actions :meth:`allowed` by ``logits`` (and
        the start ``mask``)."""
        return q.masked_fill(~self.allowed(logits, mask), -math.inf).argmax(dim=1)

    def next_action(self, t: TensorBatch) -> Tensor:
        """a* (B,): the online network's best next action among the allowed ones."""
        q_next, logits_next = self.online.q_and_logits(t.next_obs)
        return self.masked_argmax(q_next[:, 0], logits_next, t.next_mask)

    def compute_loss(self, t: TensorBatch) -> Loss:
        """TD loss + imitation NLL + β · mean squared logit, per sample, weighted."""
        q_all, logits = self.online.q_and_logits(t.obs)
        q = q_all[:, 0].gather(1, t.action[:, None]).squeeze(1)
        with torch.no_grad():
            y = self.compute_target(t)  # Double DQN target with a* from next_action
        td_loss = self.td_loss(q, y)
        nll = cross_entropy(logits, t.action, reduction="none")  # −log π(a|s)
        logit_loss = logits.pow(2).mean(dim=1)
        per_sample = td_loss + nll + self.config.logit_penalty * logit_loss
        terms = {
            "td_loss": (t.weights * td_loss).mean(),
            "imitation_loss": (t.weights * nll).mean(),
            "logit_loss": logit_loss.mean(),
        }
        per_sample = self.add_conservative_term(per_sample, q_all[:, 0], q, t.weights, terms)
        return Loss((t.weights * per_sample).mean(), q.detach(), (y - q).detach(), terms)

    # ------------------------------------------------------------------ acting
    def action_tensor(self, obs: Tensor, mask: Tensor | None = None) -> Tensor:
        """argmax of Q over the allowed actions (B,)."""
        q, logits = self.online.q_and_logits(obs)
        return self.masked_argmax(q[:, 0], logits, mask)

    def behaviour_probs(self, obs_batch: ArrayLike) -> NDArray[np.float32]:
        """π(a|s) (B, n_actions) of the imitation head."""
        with torch.inference_mode():
            _, logits = self.online.q_and_logits(self.obs_tensor(obs_batch))
            return logits.softmax(dim=1).numpy()

    def allowed_actions(self, obs_batch: ArrayLike) -> NDArray[np.bool_]:
        """Mask (B, n_actions) of the actions BCQ may pick in each state."""
        with torch.inference_mode():
            _, logits = self.online.q_and_logits(self.obs_tensor(obs_batch))
            return self.allowed(logits).numpy()
