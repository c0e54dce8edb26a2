"""Random Ensemble Mixture (Agarwal, Schuurmans & Norouzi 2020) on K Q-heads."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import Tensor

from policies.learners.base import Batch, LearnerConfig, Loss, TensorBatch, masked
from policies.learners.dqn import DQN, DQNConfig
from policies.networks import QNetworkConfig
from simulator.errors import InputError

__all__ = ["REM", "REMConfig"]


def _rem_network() -> QNetworkConfig:
    return QNetworkConfig(heads=5)


@dataclass(frozen=True)
class REMConfig(DQNConfig):
    """REM: a random convex combination of K heads, one draw per update for the whole batch.

    .. math::

        α_k = \\frac{u_k}{\\sum_j u_j},\\; u_k \\sim U(0, 1), \\qquad
        Q_α(s, a) = \\sum_{k=1}^{K} α_k\\, Q_{θ,k}(s, a),

        y = r + γ\\,(1 - d)\\,\\max_{a'} \\sum_k α_k\\, Q_{θ^-,k}(s', a'), \\qquad
        L(θ) = \\frac1B \\sum_i w_i\\, \\mathrm{Huber}_δ\\big(y_i - Q_α(s_i, a_i)\\big).

    The policy acts greedily on the head mean :math:`\\frac1K \\sum_k Q_{θ,k}`. K is
    ``network.heads``: 5 (SIMIL paper, Table 1, which also gives the Huber loss); the
    other defaults are those of :class:`~policies.learners.base.LearnerConfig`.

    ``double``: the next action is the online mixture's best,
    :math:`a^* = \\arg\\max_{a'} \\sum_k α_k Q_{θ,k}(s', a')`, valued by the target
    mixture (van Hasselt et al.'s correction of the max's overestimation; False: the
    paper's REM).
    """

    multi_head: ClassVar[bool] = True

    network: QNetworkConfig = field(default_factory=_rem_network)
    double: bool = False


class REM(DQN):
    """REM; :meth:`update` takes an optional fixed α (tests, analyses)."""

    algo: ClassVar[str] = "rem"
    config_class: ClassVar[type[LearnerConfig]] = REMConfig
    config: REMConfig

    def draw_alpha(self) -> Tensor:
        """α (K,): uniform draws normalised to sum 1, from the learner's generator."""
        u = torch.rand(self.config.network.heads, generator=self.generator)
        return u / u.sum()

    def alpha_tensor(self, alpha: ArrayLike) -> Tensor:
        """A given α as a (K,) float32 tensor; InputError unless K non-negative weights
        summing to 1."""
        a = np.asarray(alpha, dtype=np.float32)
        k = self.config.network.heads
        if a.shape != (k,) or (a < 0).any() or not np.isclose(a.sum(), 1.0, atol=1e-5):
            raise InputError(f"REM alpha {a.tolist()}: expected {k} weights >= 0 summing to 1")
        return torch.from_numpy(a.copy())

    def compute_target(self, t: TensorBatch, alpha: Tensor | None = None) -> Tensor:
        """y (B,) = r + γ(1 − d) max_a' Σ_k α_k Q_target,k(s', a'); α = head mean if None."""
        next_heads = self.target(t.next_obs)  # (B, K, A)
        next_q = next_heads.mean(dim=1) if alpha is None else alpha @ next_heads
        if self.config.double:  # the online mixture picks, the target values
            online = self.online(t.next_obs)
            picked = online.mean(dim=1) if alpha is None else alpha @ online
            best = masked(picked, t.next_mask).argmax(dim=1, keepdim=True)
            return t.reward + self.bootstrap(t) * next_q.gather(1, best).squeeze(1)
        next_q = masked(next_q, t.next_mask)
        return t.reward + self.bootstrap(t) * next_q.max(dim=1).values

    def compute_loss(self, t: TensorBatch, alpha: Tensor | None = None) -> Loss:
        """Weighted Huber loss of Q_α(s, a) against y_α; α drawn if None (one per batch)."""
        alpha = self.draw_alpha() if alpha is None else alpha
        q_mix = alpha @ self.online(t.obs)  # (K,) @ (B, K, A) -> (B, A): Q_α(s, ·)
        q = q_mix.gather(1, t.action[:, None]).squeeze(1)
        with torch.no_grad():
            y = self.compute_target(t, alpha)
        return self.td_terms(q, y, t.weights, q_mix)

    def update(self, batch: Batch, alpha: ArrayLike | None = None) -> dict[str, float]:
        """One REM step; α drawn from :attr:`generator` unless given."""
        a = None if alpha is None else self.alpha_tensor(alpha)
        return self.apply(self.compute_loss(self.tensors(batch), a))

    def td_target(self, batch: Batch, alpha: ArrayLike | None = None) -> NDArray[np.float32]:
        """y (B,) of ``batch`` for a given α (the head mean if None); draws nothing."""
        a = None if alpha is None else self.alpha_tensor(alpha)
        with torch.no_grad():
            return self.compute_target(self.tensors(batch), a).numpy()
