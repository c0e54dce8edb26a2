"""The Q-network of the learners: an LSTM over the stacked observations, two dense layers.

SIMIL paper, Table 1 (docs/training.md): the last ``stack`` = 4 observations (oldest first)
go through LSTM(100); its last hidden state through Dense(100) → Dense(100) (ReLU); a
linear layer gives one Q-value per action and head,

.. math::

    h_t = \\mathrm{LSTM}(o_{t-3}, o_{t-2}, o_{t-1}, o_t), \\qquad
    z = \\sigma(W_2\\, \\sigma(W_1 h_t + b_1) + b_2), \\qquad
    Q_k(s, \\cdot) = W^{Q}_k z + b^{Q}_k, \\quad k = 1 … K,

with K = 1 for DQN, Double DQN and BCQ and K = 5 for REM. Discrete BCQ adds an imitation
head on the same trunk ``z`` (as Fujimoto et al. 2019 share the Atari torso, and as
d3rlpy's ``share_encoder=True``): logits :math:`\\ell(s, \\cdot) = W^{\\pi} z + b^{\\pi}` of
the behaviour policy :math:`\\pi(a|s) = \\mathrm{softmax}(\\ell)_a`.

Q-values are in the reward's units (one reward per one-minute step, discounted).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import Tensor, nn

from simulator.errors import InputError, known_fields
from simulator.problem import ProblemConfig

__all__ = ["ACTIVATIONS", "ENCODERS", "QNetwork", "QNetworkConfig"]

_PROBLEM = ProblemConfig()

#: Activation names of :attr:`QNetworkConfig.activation`.
ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}
#: Names of :attr:`QNetworkConfig.encoder`.
ENCODERS: tuple[str, ...] = ("lstm", "mlp")


@dataclass(frozen=True)
class QNetworkConfig:
    """Shape of :class:`QNetwork` (defaults: SIMIL paper Table 1 on the reference problem).

    Parameters
    ----------
    n_features
        Length of one observation (10: :attr:`simulator.problem.ProblemConfig.n_features`).
    stack
        Observations per input, oldest first (4: ``ProblemConfig.stack``).
    n_actions
        Actions NOP, NP1 … NP4 (5: ``ProblemConfig.n_actions``).
    lstm_hidden
        Units of the LSTM (100).
    hidden
        Units of the dense layers after the LSTM ((100, 100)); may be empty.
    encoder
        ``"lstm"`` (the paper's) or ``"mlp"``: no LSTM, the dense layers read the
        flattened stack (``stack · n_features`` inputs; ``lstm_hidden`` unused), the
        network of d3rlpy's vector encoder, for comparisons and ablations.
    heads
        Q-heads K (1; REM uses 5).
    activation
        Activation of the dense layers, a key of :data:`ACTIVATIONS` (``"relu"``).
    imitation_head
        Add BCQ's imitation head (logits over the actions) on the trunk.
    dueling
        Split each Q-head into a state value and action advantages (Wang et al. 2016),
        :math:`Q_k(s, a) = V_k(s) + A_k(s, a) - \\frac{1}{|A|}\\sum_{a'} A_k(s, a')`: the
        value of a state can be large (a day's energy) beside small gaps between actions.
    """

    n_features: int = _PROBLEM.n_features
    stack: int = _PROBLEM.stack
    n_actions: int = _PROBLEM.n_actions
    lstm_hidden: int = 100
    hidden: tuple[int, ...] = (100, 100)
    encoder: str = "lstm"
    heads: int = 1
    activation: str = "relu"
    imitation_head: bool = False
    dueling: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(self.hidden))  # a list from JSON
        for name in ("n_features", "stack", "n_actions", "lstm_hidden", "heads"):
            _check_positive_int(f"network {name}", getattr(self, name))
        for units in self.hidden:
            _check_positive_int("network hidden units", units)
        if self.n_actions < 2:
            raise InputError(f"network n_actions is {self.n_actions}: need at least 2")
        if self.encoder not in ENCODERS:
            raise InputError(
                f"network encoder {self.encoder!r}: expected one of {', '.join(ENCODERS)}"
            )
        if self.activation not in ACTIVATIONS:
            raise InputError(
                f"network activation {self.activation!r}: expected one of {', '.join(ACTIVATIONS)}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON) of the configuration."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> QNetworkConfig:
        """The configuration written by :meth:`to_dict`; unknown keys are an InputError."""
        return cls(**known_fields(cls, data, "network configuration"))


def _check_positive_int(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"{name} is {value!r}: it must be a positive integer")


class QNetwork(nn.Module):
    """LSTM → dense layers → K Q-heads (and, for BCQ, an imitation head); or, with
    ``encoder="mlp"``, flattened stack → dense layers → heads.

    Parameters
    ----------
    config
        The shape; :class:`QNetworkConfig` defaults to the paper's network.

    The parameters are initialised by torch's defaults from the global generator: seed it
    (or wrap in :func:`torch.random.fork_rng`) for a reproducible network.
    """

    __call__: Callable[[QNetwork, Tensor], Tensor]  # typed: Module.__call__ returns Any

    def __init__(self, config: QNetworkConfig | None = None) -> None:
        super().__init__()
        self.config = config or QNetworkConfig()
        c = self.config
        self.lstm: nn.LSTM | None = None
        if c.encoder == "lstm":
            self.lstm = nn.LSTM(c.n_features, c.lstm_hidden, batch_first=True)
        layers: list[nn.Module] = [] if self.lstm is not None else [nn.Flatten()]
        width = c.lstm_hidden if self.lstm is not None else c.stack * c.n_features
        for units in c.hidden:
            layers += [nn.Linear(width, units), ACTIVATIONS[c.activation]()]
            width = units
        self.dense = nn.Sequential(*layers)
        self.q_head = nn.Linear(width, c.heads * c.n_actions)
        self.value_head = nn.Linear(width, c.heads) if c.dueling else None
        self.imitation = nn.Linear(width, c.n_actions) if c.imitation_head else None

    def trunk(self, obs: Tensor) -> Tensor:
        """Features ``z`` (B, hidden[-1]) of observations ``obs`` (B, stack, n_features)."""
        if self.lstm is None:
            mlp: Tensor = self.dense(obs)
            return mlp
        _, (h_n, _) = self.lstm(obs)
        out: Tensor = self.dense(h_n[-1])
        return out

    def q_from_trunk(self, z: Tensor) -> Tensor:
        """Q-values (B, heads, n_actions) of trunk features ``z``."""
        q: Tensor = self.q_head(z).view(-1, self.config.heads, self.config.n_actions)
        if self.value_head is None:
            return q
        value: Tensor = self.value_head(z).view(-1, self.config.heads, 1)
        return value + q - q.mean(dim=2, keepdim=True)

    def forward(self, obs: Tensor) -> Tensor:
        """Q-values (B, heads, n_actions) of observations ``obs`` (B, stack, n_features)."""
        return self.q_from_trunk(self.trunk(obs))

    def q_and_logits(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Q-values (B, heads, n_actions) and imitation logits (B, n_actions), one trunk pass."""
        if self.imitation is None:
            raise InputError("this network has no imitation head (imitation_head=False)")
        z = self.trunk(obs)
        logits: Tensor = self.imitation(z)
        return self.q_from_trunk(z), logits

    def dense_weights(self) -> list[Tensor]:
        """Weight matrices of the dense layers and heads: what the L2 penalty acts on.

        The LSTM and every bias are left out (Keras' ``kernel_regularizer`` on the Dense
        layers, which is what "L2 on dense layers" reads as).
        """
        return [m.weight for m in self.modules() if isinstance(m, nn.Linear)]

    def l2_penalty(self) -> Tensor:
        """:math:`\\sum_W \\lVert W \\rVert_2^2` over :meth:`dense_weights` (a scalar)."""
        weights = self.dense_weights()
        return torch.stack([w.pow(2).sum() for w in weights]).sum()
