"""Imitation baselines on the LSTM network: behaviour cloning, filtered BC and TOPR.

All three read the same :class:`~policies.networks.QNetwork` as the DQN family (one head,
no imitation head); its head's outputs are the logits ℓ_θ(s, ·) of a policy
:math:`π_θ(a|s) = \\operatorname{softmax}(ℓ_θ(s, ·))_a`. They share the
:class:`~policies.learners.base.Learner` machinery (Adam, L2 on the dense weights,
checkpoints, artifacts), so ``make_learner("bc")``, ``Learner.load`` and the training job
treat them like the others. :meth:`BC.q_values` returns the **log-probabilities**
:math:`\\log π_θ(a|s)` as the actions' scores (their argmax is the policy's action; they
are not Q-values), and ``act`` takes that argmax (the most probable action).

* **BC** clones every logged action of the train split.
* **Filtered BC** clones only the operator days whose return
  :math:`G_d = \\sum_{t \\in d} r_t` (undiscounted, under the run's reward) is in the top
  q % of the complete training days (:func:`top_days`); the data selection is the
  algorithm, the loss is BC's.
* **TOPR**, tapered off-policy REINFORCE (Le Roux et al. 2025, "Tapered Off-Policy
  REINFORCE"): every transition of day d carries the day's advantage
  :math:`A_d = (G_d - b) / σ_G` (b the mean of the training days' returns, σ_G their
  standard deviation: :func:`day_advantages`; the sign of A splits the days into
  positive and negative ones), and the gradient is

  .. math::

      ∇_θ J = \\frac1B \\sum_{i: A_i ≥ 0} A_i\\, ∇_θ \\log π_θ(a_i|s_i)
            + \\frac1B \\sum_{i: A_i < 0} \\left[\\frac{π_θ(a_i|s_i)}{μ(a_i|s_i)}\\right]_0^1
              A_i\\, ∇_θ \\log π_θ(a_i|s_i),

  the truncated ratio :math:`[x]_0^1 = \\min(1, x)` held constant (no gradient through
  it), μ the behaviour policy of a fitted BC model (:meth:`TOPR.set_behaviour`). Positive
  days get the BC-like (supervised) term, negative days are pushed away only as long as
  π still gives their actions more probability than μ did. The ratio is per decision
  (per step): the trajectory ratio of TOPR's language-model setting, a product over
  1,440 steps, would be 0 or overflow here (interpretation).

For these learners the batch's ``reward`` carries, for TOPR, the advantage :math:`A_d` of
the transition's day (the training job puts it there with :func:`with_rewards`); BC and
filtered BC ignore it. ``td`` of their :class:`~policies.learners.base.Loss` is the
per-sample loss (−log π for BC), so that prioritised replay favours the transitions
imitated worst.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import Tensor

from policies.learners.base import Learner, LearnerConfig, Loss, TensorBatch
from policies.networks import QNetwork
from simulator.errors import InputError
from simulator.transitions import Transitions

__all__ = [
    "BASELINES",
    "BC",
    "FBC",
    "TOPR",
    "BCConfig",
    "DayAdvantages",
    "DayReturns",
    "FBCConfig",
    "TOPRConfig",
    "day_advantages",
    "day_returns",
    "select_days",
    "top_days",
    "topr_weights",
    "with_rewards",
]

#: Baselines b of TOPR's advantage: the mean or median training-day return, or 0.
BASELINES = ("mean", "median", "zero")


@dataclass(frozen=True)
class BCConfig(LearnerConfig):
    """Behaviour cloning: maximum likelihood of the logged actions.

    .. math::

        L(θ) = \\frac1B \\sum_i w_i \\left[-\\log π_θ(a_i|s_i)\\right], \\qquad
        π_θ(\\cdot|s) = \\operatorname{softmax}(ℓ_θ(s, \\cdot)),

    w the importance weights of the batch, ℓ_θ the one head of the LSTM network. The
    defaults of :class:`~policies.learners.base.LearnerConfig` (SIMIL paper Table 1:
    batch 36, Adam 3e-5, L2 1e-6) apply; γ, the TD loss and the target network are not
    used.
    """


@dataclass(frozen=True)
class FBCConfig(BCConfig):
    """Filtered BC: BC on the days whose return is in the top ``top_percent`` %.

    Parameters
    ----------
    top_percent
        q in (0, 100]: the ⌈q/100 · D⌉ best of the D complete training days are cloned
        (10 %, as the "10 %BC" of Chen et al. 2021, Decision Transformer).
    """

    top_percent: float = 10.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (math.isfinite(self.top_percent) and 0.0 < self.top_percent <= 100.0):
            raise InputError(f"FBC top_percent is {self.top_percent!r}: it must lie in (0, 100]")


@dataclass(frozen=True)
class TOPRConfig(BCConfig):
    """TOPR: see the module notes for the gradient.

    Parameters
    ----------
    baseline
        b of :math:`A_d = (G_d - b)/σ_G`: ``"mean"`` (default), ``"median"`` or ``"zero"``
        of the complete training days' returns. Under Π1 and Π2 nearly every day's return
        is negative, so without a baseline every day would be a "negative" one.
    scale_returns
        Divide by σ_G, the standard deviation of the days' returns (True), so that the
        weights are of order 1 whatever the reward.
    """

    baseline: str = "mean"
    scale_returns: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.baseline not in BASELINES:
            raise InputError(
                f"TOPR baseline {self.baseline!r}: expected one of {', '.join(BASELINES)}"
            )
        if not isinstance(self.scale_returns, bool):
            raise InputError(f"TOPR scale_returns is {self.scale_returns!r}: true or false")


class BC(Learner):
    """Behaviour cloning on the LSTM network (see :class:`BCConfig`)."""

    algo: ClassVar[str] = "bc"
    config_class: ClassVar[type[LearnerConfig]] = BCConfig

    def log_policy(self, obs: Tensor) -> Tensor:
        """:math:`\\log π_θ(\\cdot|s)` (B, n_actions) of the online network."""
        logits: Tensor = self.online(obs)[:, 0]
        return logits.log_softmax(dim=1)

    def q_tensor(self, obs: Tensor) -> Tensor:
        """The actions' scores: :math:`\\log π_θ(a|s)` (B, n_actions), not Q-values."""
        return self.log_policy(obs)

    def compute_loss(self, t: TensorBatch) -> Loss:
        """Weighted mean of −log π(a|s); ``td`` is the per-sample −log π(a|s)."""
        log_pi = self.log_policy(t.obs)
        chosen = log_pi.gather(1, t.action[:, None]).squeeze(1)
        nll = -chosen
        accuracy = (log_pi.argmax(dim=1) == t.action).to(torch.float32).mean()
        terms = {"nll": nll.mean(), "accuracy": accuracy}
        return Loss((t.weights * nll).mean(), chosen.detach(), nll.detach(), terms)

    def compute_target(self, t: TensorBatch) -> Tensor:
        """Imitation learners bootstrap nothing: InputError."""
        raise InputError(f"{self.algo} has no TD target: it imitates, it does not bootstrap")

    def behaviour_probs(self, obs_batch: ArrayLike) -> NDArray[np.float32]:
        """π_θ(a|s) (B, n_actions) float32."""
        with torch.inference_mode():
            return self.log_policy(self.obs_tensor(obs_batch)).exp().numpy()


class FBC(BC):
    """Filtered BC: BC's loss on the top days (chosen by the training job, :func:`top_days`)."""

    algo: ClassVar[str] = "fbc"
    config_class: ClassVar[type[LearnerConfig]] = FBCConfig


def topr_weights(advantage: Tensor, log_pi: Tensor, log_mu: Tensor) -> Tensor:
    """TOPR's per-sample weight of :math:`∇_θ \\log π_θ(a|s)`, without gradient.

    .. math::

        c_i = A_i \\quad (A_i ≥ 0), \\qquad
        c_i = A_i \\min\\left(1, \\frac{π_θ(a_i|s_i)}{μ(a_i|s_i)}\\right) \\quad (A_i < 0).

    Parameters
    ----------
    advantage
        (B,) :math:`A_i`, the advantage of each transition's day.
    log_pi, log_mu
        (B,) :math:`\\log π_θ(a_i|s_i)` and :math:`\\log μ(a_i|s_i)`.
    """
    with torch.no_grad():
        ratio = (log_pi - log_mu).exp().clamp(max=1.0)
        return torch.where(advantage >= 0, advantage, advantage * ratio)


class TOPR(BC):
    """TOPR on the LSTM network; μ from a BC model (:meth:`set_behaviour`).

    Attributes
    ----------
    behaviour
        The frozen behaviour network μ. Until :meth:`set_behaviour` it is a copy of the
        initial online network (μ = π at the start); it is checkpointed with the learner
        (:meth:`state_dict`) but not part of the acting artifact.
    """

    algo: ClassVar[str] = "topr"
    config_class: ClassVar[type[LearnerConfig]] = TOPRConfig

    def __init__(self, config: LearnerConfig | None = None, *, seed: int = 0) -> None:
        super().__init__(config, seed=seed)
        self.behaviour: QNetwork = copy.deepcopy(self.online)
        self.behaviour.requires_grad_(False)

    def set_behaviour(self, model: Learner | QNetwork, warm_start: bool = True) -> None:
        """Take μ from a fitted BC model (its network's weights; same shape required).

        With ``warm_start`` the policy π_θ (online and target networks) starts from the
        same weights, as TOPR starts from a supervised model; Adam keeps its state.
        """
        network = model.online if isinstance(model, Learner) else model
        if network.config != self.config.network:
            raise InputError(
                "TOPR behaviour model has another network shape: fit it with the same network"
            )
        weights = network.state_dict()
        self.behaviour.load_state_dict(weights)
        if warm_start:
            self.online.load_state_dict(weights)
            self.sync_target()

    def log_behaviour(self, obs: Tensor) -> Tensor:
        """:math:`\\log μ(\\cdot|s)` (B, n_actions) of the behaviour network."""
        with torch.no_grad():
            logits: Tensor = self.behaviour(obs)[:, 0]
            return logits.log_softmax(dim=1)

    def compute_loss(self, t: TensorBatch) -> Loss:
        """:math:`-\\frac1B \\sum_i w_i\\, c_i \\log π_θ(a_i|s_i)` with ``t.reward`` = A_i and
        :math:`c_i` of :func:`topr_weights`; its gradient is the module's ∇J (negated)."""
        index = t.action[:, None]
        chosen = self.log_policy(t.obs).gather(1, index).squeeze(1)
        log_mu = self.log_behaviour(t.obs).gather(1, index).squeeze(1)
        c = topr_weights(t.reward, chosen.detach(), log_mu)
        per_sample = -c * chosen
        negative = t.reward < 0
        ratio = (chosen.detach() - log_mu).exp()
        terms = {
            "nll": (-chosen.detach()).mean(),
            "positive_share": (~negative).to(torch.float32).mean(),
            "ratio_mean": ratio.mean(),
        }
        return Loss((t.weights * per_sample).mean(), chosen.detach(), per_sample.detach(), terms)

    def state_dict(self) -> dict[str, Any]:
        """:meth:`Learner.state_dict` and the behaviour network's weights."""
        state = super().state_dict()
        state["behaviour"] = copy.deepcopy(self.behaviour.state_dict())
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` (the behaviour network included)."""
        if "behaviour" not in state:
            raise InputError("TOPR checkpoint without its behaviour network")
        super().load_state_dict(state)
        self.behaviour.load_state_dict(state["behaviour"])


# ---------------------------------------------------------------------- the days
@dataclass(frozen=True)
class DayReturns:
    """Undiscounted returns :math:`G_d = \\sum_{t \\in d} r_t` of the days of a split.

    Attributes
    ----------
    days
        (D,) int64 operating days (days since 1970-01-01), increasing.
    returns
        (D,) float64 :math:`G_d` (reward units · steps), summed in float64.
    steps
        (D,) int64 transitions of each day.
    complete
        (D,) bool: the day has a whole episode of steps (only these are ranked).
    """

    days: NDArray[np.int64]
    returns: NDArray[np.float64]
    steps: NDArray[np.int64]
    complete: NDArray[np.bool_]


def _rows(transitions: Transitions, split: str | None) -> NDArray[np.int64]:
    if split is None:
        return np.arange(len(transitions), dtype=np.int64)
    return np.flatnonzero(transitions.split_mask(split)).astype(np.int64)


def day_returns(transitions: Transitions, split: str | None = "train") -> DayReturns:
    """:class:`DayReturns` of ``split`` (None: all rows), from the transitions' ``day``."""
    rows = _rows(transitions, split)
    if rows.size == 0:
        raise InputError(f"split {split!r} holds no transition")
    days, inverse = np.unique(transitions.day[rows].astype(np.int64), return_inverse=True)
    returns = np.bincount(inverse, weights=transitions.reward[rows].astype(np.float64)).astype(
        np.float64
    )
    steps = np.bincount(inverse).astype(np.int64)
    complete: NDArray[np.bool_] = steps == transitions.rows_per_day
    return DayReturns(days.astype(np.int64), returns, steps, complete)


def top_days(
    transitions: Transitions, percent: float, split: str | None = "train"
) -> NDArray[np.int64]:
    """The ⌈percent/100 · D⌉ complete days of largest return (ties: the earlier day), sorted.

    Parameters
    ----------
    percent
        q in (0, 100].
    """
    if not (isinstance(percent, int | float) and math.isfinite(percent) and 0 < percent <= 100):
        raise InputError(f"top days: percent is {percent!r}; it must lie in (0, 100]")
    figures = day_returns(transitions, split)
    days, returns = figures.days[figures.complete], figures.returns[figures.complete]
    if days.size == 0:
        raise InputError(f"split {split!r} has no complete operating day to rank")
    keep = math.ceil(percent / 100.0 * len(days) - 1e-9)
    order = np.lexsort((days, -returns))  # largest return first, then the earlier day
    result: NDArray[np.int64] = np.sort(days[order[:keep]])
    return result


@dataclass(frozen=True)
class DayAdvantages:
    """TOPR's advantages :math:`A_d = (G_d - b) / σ_G` of the complete days of a split.

    Attributes
    ----------
    days
        (D,) int64 the complete days (days since 1970-01-01), increasing.
    advantage
        (D,) float64 :math:`A_d` of each.
    per_row
        (N,) float32 the advantage of every transition's day (0 outside ``days``).
    baseline, scale
        b and the σ_G divided by (1 without scaling, or if the returns are all equal).
    """

    days: NDArray[np.int64]
    advantage: NDArray[np.float64]
    per_row: NDArray[np.float32]
    baseline: float
    scale: float


def day_advantages(
    transitions: Transitions,
    baseline: str = "mean",
    scale: bool = True,
    split: str | None = "train",
) -> DayAdvantages:
    """TOPR's :math:`A_d = (G_d - b) / σ_G` over the complete days of ``split``.

    b is the mean, the median or 0 of their returns :math:`G_d`, σ_G their standard
    deviation (population; 1 if it is 0 or ``scale`` is False).
    """
    if baseline not in BASELINES:
        raise InputError(f"TOPR baseline {baseline!r}: expected one of {', '.join(BASELINES)}")
    figures = day_returns(transitions, split)
    days, returns = figures.days[figures.complete], figures.returns[figures.complete]
    if days.size == 0:
        raise InputError(f"split {split!r} has no complete operating day")
    b = float({"mean": returns.mean(), "median": np.median(returns), "zero": 0.0}[baseline])
    sigma = float(returns.std()) if scale else 1.0
    sigma = sigma if sigma > 0 else 1.0
    advantage = (returns - b) / sigma
    per_row = np.zeros(len(transitions), dtype=np.float64)
    rows = _rows(transitions, split)
    row_days = transitions.day[rows].astype(np.int64)
    position = np.minimum(np.searchsorted(days, row_days), len(days) - 1)
    inside = days[position] == row_days
    per_row[rows[inside]] = advantage[position[inside]]
    return DayAdvantages(days, advantage, per_row.astype(np.float32), b, sigma)


def select_days(
    transitions: Transitions, days: ArrayLike, split: str | None = "train"
) -> Transitions:
    """The transitions of ``split`` on ``days`` only (the observations are shared, not copied)."""
    rows = _rows(transitions, split)
    rows = rows[np.isin(transitions.day[rows], np.asarray(days, dtype=np.int64))]
    if rows.size == 0:
        raise InputError("select days: no transition on those days")
    return replace(
        transitions,
        stack_index=transitions.stack_index[rows],
        next_stack_index=transitions.next_stack_index[rows],
        action=transitions.action[rows],
        reward=transitions.reward[rows],
        done=transitions.done[rows],
        day=transitions.day[rows],
        split=transitions.split[rows],
    )


def with_rewards(transitions: Transitions, reward: ArrayLike) -> Transitions:
    """The transitions with another ``reward`` column (N,) (TOPR: the days' advantages)."""
    values = np.asarray(reward, dtype=np.float32)
    if values.shape != (len(transitions),) or not np.isfinite(values).all():
        raise InputError(f"rewards of shape {values.shape}: expected ({len(transitions)},) finite")
    return replace(transitions, reward=values)
