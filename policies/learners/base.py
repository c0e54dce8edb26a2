"""What every learner shares: the batch it reads, its configuration, the update plumbing,
checkpoints (:meth:`Learner.state_dict`) and artifacts (:meth:`Learner.save`).

An algorithm subclasses :class:`Learner` and writes :meth:`Learner.compute_loss` (and,
for the DQN family, ``compute_target``); :meth:`Learner.update` does the rest: tensors
from the batch, one Adam step, the hard target copy every ``target_update_interval``
updates, the figures of the log and the per-sample |TD| for prioritised replay.
"""

from __future__ import annotations

import copy
import json
import math
import pickle
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, Protocol, TypeVar

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import Tensor
from torch.nn.functional import huber_loss, mse_loss

from policies.networks import QNetwork, QNetworkConfig
from simulator.errors import InputError, known_fields
from simulator.files import write_atomically

__all__ = [
    "ARTIFACT_FORMAT",
    "ARTIFACT_VERSION",
    "TD_LOSSES",
    "Batch",
    "Learner",
    "LearnerConfig",
    "Loss",
    "TensorBatch",
    "masked",
    "registered_learners",
]

ARTIFACT_FORMAT = "pumpsched-learner"
ARTIFACT_VERSION = 1

#: Names of :attr:`LearnerConfig.loss`.
TD_LOSSES = ("huber", "mse")

_LEARNERS: dict[str, type[Learner]] = {}


class Batch(Protocol):
    """A mini-batch of B transitions, as the replay layer (:mod:`policies.replay`) samples it.

    ``obs`` and ``next_obs`` are (B, stack, n_features) float32 in [0, 1]; ``action``
    (B,) int64; ``reward`` (B,) float32 (reward units per step); ``done`` (B,) float32
    (1 at the end of an episode: no bootstrap); ``weights`` (B,) float32 importance
    weights that multiply the per-sample losses (all ones for uniform sampling).
    Decision transitions add ``discount`` (B,) float32, the successor's discount
    :math:`γ^k` (replacing the learner's γ), and ``next_mask`` (B, n_actions) bool, the
    actions the start mask allows at :math:`s'`; both are None otherwise.
    """

    @property
    def obs(self) -> NDArray[np.float32]: ...
    @property
    def action(self) -> NDArray[np.int64]: ...
    @property
    def reward(self) -> NDArray[np.float32]: ...
    @property
    def next_obs(self) -> NDArray[np.float32]: ...
    @property
    def done(self) -> NDArray[np.float32]: ...
    @property
    def weights(self) -> NDArray[np.float32]: ...
    @property
    def discount(self) -> NDArray[np.float32] | None: ...
    @property
    def next_mask(self) -> NDArray[np.bool_] | None: ...


class TensorBatch(NamedTuple):
    """:class:`Batch` as torch tensors (shared memory with the arrays where possible)."""

    obs: Tensor
    action: Tensor
    reward: Tensor
    next_obs: Tensor
    done: Tensor
    weights: Tensor
    discount: Tensor | None = None
    next_mask: Tensor | None = None


def masked(q: Tensor, mask: Tensor | None) -> Tensor:
    """``q`` (B, A) with the actions ``mask`` (B, A) forbids set to −∞ (None: all allowed)."""
    return q if mask is None else q.masked_fill(~mask, -math.inf)


@dataclass(frozen=True)
class Loss:
    """What :meth:`Learner.compute_loss` hands to the optimiser and the log.

    ``total`` is the scalar to minimise; ``q`` (B,) the online Q(s, a) and ``td`` (B,)
    the TD error y − Q(s, a), both detached; ``terms`` named scalar parts for the log.
    """

    total: Tensor
    q: Tensor
    td: Tensor
    terms: dict[str, Tensor] = field(default_factory=dict)


def _default_network() -> QNetworkConfig:
    return QNetworkConfig()


@dataclass(frozen=True)
class LearnerConfig:
    """Settings shared by the DQN family; defaults from the SIMIL paper, Table 1 (docs/training.md).

    Parameters
    ----------
    batch_size
        Transitions per update (36). The replay layer samples it; kept here so that a
        run has one place for the paper's numbers.
    gamma
        Discount γ per step (0.99).
    learning_rate
        Adam step size (3e-5).
    adam_eps
        Adam ε (1e-8, torch's default; the paper does not state it).
    l2
        λ of the L2 penalty :math:`λ \\sum_W \\lVert W \\rVert^2` on the weight matrices of
        the dense layers and heads (1e-6); the LSTM and the biases are not penalised.
        Its gradient 2λW is added to those weights' gradients before the Adam step
        (exactly the gradient of an explicit loss term, as Keras' ``kernel_regularizer``
        adds it, without building it into the graph); the logged ``loss`` leaves the
        penalty out.
    target_update_interval
        Updates between hard copies of the online network into the target (12,000);
        unused when ``target_tau`` > 0.
    target_tau
        τ of soft (Polyak) target updates after every update,
        :math:`θ^- \\leftarrow τ θ + (1 - τ) θ^-` (0: hard copies, the paper's).
    loss
        Per-sample TD loss, ``"huber"`` (δ = ``huber_delta``) or ``"mse"`` (δ²).
    huber_delta
        Width of the Huber loss's quadratic zone (1.0, in reward units).
    cql_alpha
        α ≥ 0 of the conservative term of CQL (Kumar et al. 2020, discrete form), added
        to every sample's TD loss:
        :math:`α\\,\\big(\\log \\sum_a \\exp Q(s, a) - Q(s, a_{\\text{data}})\\big)` (0: none).
        It lowers the values of the actions the data do not take in a state and raises
        the logged one's, so that the greedy policy stays where the data have evidence.
    network
        Shape of the Q-network (:class:`~policies.networks.QNetworkConfig`).
    """

    #: Whether the algorithm uses several Q-heads (REM) and an imitation head (BCQ).
    multi_head: ClassVar[bool] = False
    imitation: ClassVar[bool] = False

    batch_size: int = 36
    gamma: float = 0.99
    learning_rate: float = 3e-5
    adam_eps: float = 1e-8
    l2: float = 1e-6
    target_update_interval: int = 12_000
    target_tau: float = 0.0
    loss: str = "huber"
    huber_delta: float = 1.0
    cql_alpha: float = 0.0
    network: QNetworkConfig = field(default_factory=_default_network)

    def __post_init__(self) -> None:
        for name in ("batch_size", "target_update_interval"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"learner {name} is {value!r}: it must be a positive integer")
        if not 0.0 <= self.gamma <= 1.0:
            raise InputError(f"learner gamma is {self.gamma!r}: it must lie in [0, 1]")
        for name in ("learning_rate", "adam_eps", "huber_delta"):
            if not getattr(self, name) > 0.0:
                raise InputError(f"learner {name} is {getattr(self, name)!r}: it must be > 0")
        for name in ("l2", "cql_alpha"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise InputError(f"learner {name} is {value!r}: it must be a finite number >= 0")
        if not 0.0 <= self.target_tau <= 1.0:
            raise InputError(f"learner target_tau is {self.target_tau!r}: it must lie in [0, 1]")
        if self.loss not in TD_LOSSES:
            raise InputError(f"learner loss {self.loss!r}: expected one of {', '.join(TD_LOSSES)}")
        if not isinstance(self.network, QNetworkConfig):
            raise InputError("learner network must be a QNetworkConfig")
        if not self.multi_head and self.network.heads != 1:
            raise InputError(
                f"{type(self).__name__}: network heads is {self.network.heads}; this "
                "algorithm uses one Q-head (REM uses several)"
            )
        if self.network.imitation_head != self.imitation:
            raise InputError(
                f"{type(self).__name__}: network imitation_head must be {self.imitation} "
                "(only BCQ has an imitation head)"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON) of the configuration."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> LearnerConfig:
        """The configuration written by :meth:`to_dict`; unknown keys are an InputError."""
        values = known_fields(cls, data, cls.__name__)
        if isinstance(values.get("network"), Mapping):
            values["network"] = QNetworkConfig.from_dict(values["network"])
        return cls(**values)


def _tensor(
    values: ArrayLike, dtype: type[np.generic], name: str, shape: tuple[int, ...]
) -> Tensor:
    array = np.ascontiguousarray(values, dtype=dtype)
    if array.shape != shape:
        raise InputError(f"batch {name} has shape {array.shape}: expected {shape}")
    if not array.flags.writeable:  # torch.from_numpy warns on read-only memory
        array = array.copy()
    return torch.from_numpy(array)


L = TypeVar("L", bound="Learner")


class Learner:
    """The shared machinery of the DQN family; subclasses write the loss.

    Parameters
    ----------
    config
        The algorithm's configuration (an instance of :attr:`config_class`; its defaults
        if None).
    seed
        Seeds the network initialisation (without touching torch's global generator)
        and the learner's own generator (REM's α draws).

    Attributes
    ----------
    online, target
        The online network (trained) and the target network (a copy, refreshed every
        ``target_update_interval`` updates).
    optimizer
        Adam (fused) over the online network's parameters.
    generator
        The learner's random generator (checkpointed with it).
    n_updates
        Gradient updates done.
    last_td_errors
        |y − Q(s, a)| (B,) float32 of the last update's batch: new PER priorities.
    last_q_values
        Q(s, a) (B,) float32 of the last update's batch, before the step (for priorities
        that compare Q with a return, e.g. GSIL's).
    meta
        The ``extra_meta`` of the artifact this learner was loaded from ({} otherwise).
    """

    algo: ClassVar[str] = ""
    config_class: ClassVar[type[LearnerConfig]] = LearnerConfig

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        if cls.algo:
            _LEARNERS[cls.algo] = cls

    def __init__(self, config: LearnerConfig | None = None, *, seed: int = 0) -> None:
        config = self.config_class() if config is None else config
        if type(config) is not self.config_class:
            raise InputError(
                f"{type(self).__name__} takes a {self.config_class.__name__}, "
                f"not a {type(config).__name__}"
            )
        self.config = config
        self.seed = int(seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.online = QNetwork(config.network)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self._online_params: list[Tensor] = list(self.online.parameters())
        self._target_params: list[Tensor] = list(self.target.parameters())
        self.optimizer = torch.optim.Adam(
            self.online.parameters(),
            lr=config.learning_rate,
            eps=config.adam_eps,
            fused=True,  # one kernel for all tensors: ~2x faster than foreach at this size
        )
        self._dense_weights = self.online.dense_weights()
        self.generator = torch.Generator().manual_seed(self.seed)
        self.n_updates = 0
        self.last_td_errors: NDArray[np.float32] = np.zeros(0, dtype=np.float32)
        self.last_q_values: NDArray[np.float32] = np.zeros(0, dtype=np.float32)
        self.meta: dict[str, Any] = {}

    # ------------------------------------------------------------------ the algorithm
    def compute_loss(self, t: TensorBatch) -> Loss:
        """The loss of one batch (with gradients to the online network)."""
        raise NotImplementedError

    def td_loss(self, q: Tensor, y: Tensor) -> Tensor:
        """Per-sample TD loss (B,): Huber with δ = ``huber_delta``, or (y − q)²."""
        if self.config.loss == "huber":
            return huber_loss(q, y, reduction="none", delta=self.config.huber_delta)
        return mse_loss(q, y, reduction="none")

    def td_terms(self, q: Tensor, y: Tensor, weights: Tensor, q_all: Tensor | None = None) -> Loss:
        """:class:`Loss` of the importance-weighted mean TD loss :math:`\\frac1B\\sum_i w_i\\,
        \\ell(y_i - Q_i)`, plus :meth:`add_conservative_term` (``q_all`` (B, A): the online
        Q(s, ·) that gave ``q``; needed when ``cql_alpha`` > 0)."""
        per_sample = self.td_loss(q, y)
        terms: dict[str, Tensor] = {}
        if self.config.cql_alpha > 0.0:
            if q_all is None:
                raise InputError(f"{type(self).__name__}: cql_alpha needs Q(s, ·) of the batch")
            terms["td_loss"] = (weights * per_sample).mean()
            per_sample = self.add_conservative_term(per_sample, q_all, q, weights, terms)
        return Loss((weights * per_sample).mean(), q.detach(), (y - q).detach(), terms)

    def add_conservative_term(
        self,
        per_sample: Tensor,
        q_all: Tensor,
        q: Tensor,
        weights: Tensor,
        terms: dict[str, Tensor],
    ) -> Tensor:
        """``per_sample`` (B,) + α · :meth:`conservative_gap` with α = ``cql_alpha``, the
        weighted mean gap logged as ``terms["cql_gap"]``; ``per_sample`` itself when α = 0."""
        if self.config.cql_alpha <= 0.0:
            return per_sample
        gap = self.conservative_gap(q_all, q)
        terms["cql_gap"] = (weights * gap).mean()
        return per_sample + self.config.cql_alpha * gap

    @staticmethod
    def conservative_gap(q_all: Tensor, q: Tensor) -> Tensor:
        """(B,) :math:`\\log \\sum_a \\exp Q(s, a) - Q(s, a_{\\text{data}})` ≥ 0, CQL's
        regulariser: its gradient lowers every action's value by its softmax weight and
        raises the logged action's by 1 − its weight."""
        return torch.logsumexp(q_all, dim=1) - q

    # ------------------------------------------------------------------ training
    def tensors(self, batch: Batch) -> TensorBatch:
        """The batch as tensors; :class:`InputError` on a shape that does not fit."""
        c = self.config.network
        obs = np.asarray(batch.obs)
        n = int(obs.shape[0]) if obs.ndim else 0
        stacked = (n, c.stack, c.n_features)
        discount = getattr(batch, "discount", None)
        next_mask = getattr(batch, "next_mask", None)
        return TensorBatch(
            obs=_tensor(obs, np.float32, "obs", stacked),
            action=_tensor(batch.action, np.int64, "action", (n,)),
            reward=_tensor(batch.reward, np.float32, "reward", (n,)),
            next_obs=_tensor(batch.next_obs, np.float32, "next_obs", stacked),
            done=_tensor(batch.done, np.float32, "done", (n,)),
            weights=_tensor(batch.weights, np.float32, "weights", (n,)),
            discount=None if discount is None else _tensor(discount, np.float32, "discount", (n,)),
            next_mask=None
            if next_mask is None
            else _tensor(next_mask, np.bool_, "next_mask", (n, c.n_actions)),
        )

    def bootstrap(self, t: TensorBatch) -> Tensor:
        """(B,) the weight of the successor's value: :math:`γ (1 - d)`, with the batch's own
        discounts :math:`γ^k` in place of γ where it has them."""
        gamma = self.config.gamma if t.discount is None else t.discount
        return gamma * (1.0 - t.done)

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step on ``batch``; returns ``loss``, ``q_mean``, ``td_abs_mean`` and
        the algorithm's own terms, and sets :attr:`last_td_errors`."""
        return self.apply(self.compute_loss(self.tensors(batch)))

    def apply(self, loss: Loss) -> dict[str, float]:
        """Adam step on ``loss.total``, target copy when due, figures of the step."""
        self.backward(loss)
        self.step()
        return self.record(loss)

    def backward(self, loss: Loss) -> None:
        """Fresh gradients of ``loss.total`` with the L2 penalty's gradient on the dense weights."""
        self.optimizer.zero_grad(set_to_none=True)
        torch.autograd.backward(loss.total)
        # 2λW, the gradient of λ‖W‖², added here rather than as a loss term (no extra
        # graph) or as a second Adam parameter group (a second kernel call)
        for w in self._dense_weights:
            if w.grad is not None:
                w.grad.add_(w, alpha=2.0 * self.config.l2)

    def step(self) -> None:
        """One Adam step; then the soft target update (``target_tau`` > 0), or the hard
        copy every ``target_update_interval`` updates."""
        self.optimizer.step()
        self.n_updates += 1
        if self.config.target_tau > 0.0:
            with torch.no_grad():
                torch._foreach_lerp_(
                    self._target_params, self._online_params, self.config.target_tau
                )
        elif self.n_updates % self.config.target_update_interval == 0:
            self.sync_target()

    def record(self, loss: Loss) -> dict[str, float]:
        """Set :attr:`last_td_errors` and :attr:`last_q_values`; the figures of the step as
        floats."""
        td_abs = loss.td.abs()
        self.last_td_errors = td_abs.numpy()
        self.last_q_values = loss.q.numpy()
        names = ("loss", *loss.terms, "q_mean", "td_abs_mean")
        values = torch.stack(
            [
                loss.total.detach(),
                *(v.detach() for v in loss.terms.values()),
                loss.q.mean(),
                td_abs.mean(),
            ]
        ).tolist()  # one conversion for all figures
        return dict(zip(names, values, strict=True))

    def td_target(self, batch: Batch) -> NDArray[np.float32]:
        """The TD targets y (B,) of ``batch`` under the current networks."""
        with torch.no_grad():
            return self.compute_target(self.tensors(batch)).numpy()

    def compute_target(self, t: TensorBatch) -> Tensor:
        """TD targets y (B,) (called without gradients)."""
        raise NotImplementedError

    def sync_target(self) -> None:
        """Copy the online network's weights into the target network."""
        self.target.load_state_dict(self.online.state_dict())

    # ------------------------------------------------------------------ acting
    def obs_tensor(self, obs_batch: ArrayLike) -> Tensor:
        """``obs_batch`` (B, stack, n_features) as a float32 tensor; InputError otherwise."""
        c = self.config.network
        obs = np.asarray(obs_batch, dtype=np.float32)
        if obs.ndim != 3 or obs.shape[1:] != (c.stack, c.n_features):
            raise InputError(
                f"observations have shape {obs.shape}: expected (B, {c.stack}, {c.n_features})"
            )
        return torch.from_numpy(np.array(obs, copy=True) if not obs.flags.writeable else obs)

    def q_tensor(self, obs: Tensor) -> Tensor:
        """Online Q-values (B, n_actions), the mean over the heads."""
        return self.online(obs).mean(dim=1)

    def action_tensor(self, obs: Tensor, mask: Tensor | None = None) -> Tensor:
        """Greedy actions (B,) of the online network among the actions ``mask`` allows."""
        return masked(self.q_tensor(obs), mask).argmax(dim=1)

    def q_values(self, obs_batch: ArrayLike) -> NDArray[np.float32]:
        """Online Q-values (B, n_actions) float32 of ``obs_batch`` (head mean for REM)."""
        with torch.inference_mode():
            return self.q_tensor(self.obs_tensor(obs_batch)).numpy()

    def mask_tensor(self, mask: ArrayLike | None, batch: int) -> Tensor | None:
        """``mask`` (B, n_actions) as a bool tensor (None stays None); InputError otherwise."""
        if mask is None:
            return None
        allowed = np.asarray(mask, dtype=bool)
        if allowed.shape != (batch, self.config.network.n_actions) or not allowed.any(1).all():
            raise InputError(
                f"action mask of shape {allowed.shape}: expected ({batch}, "
                f"{self.config.network.n_actions}) with an allowed action in every row"
            )
        return torch.from_numpy(np.ascontiguousarray(allowed))

    def act(self, obs_batch: ArrayLike, mask: ArrayLike | None = None) -> NDArray[np.int64]:
        """Greedy actions (B,) int64 of ``obs_batch`` (B, stack, n_features), among the
        actions ``mask`` (B, n_actions) allows (None: all)."""
        with torch.inference_mode():
            obs = self.obs_tensor(obs_batch)
            actions = self.action_tensor(obs, self.mask_tensor(mask, len(obs))).numpy()
        return actions.astype(np.int64, copy=False)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs to continue bit-identically: both networks, Adam,
        the update counter and the generator (a deep copy; tensors and plain data only)."""
        return copy.deepcopy(
            {
                "algo": self.algo,
                "config": self.config.to_dict(),
                "online": self.online.state_dict(),
                "target": self.target.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "n_updates": self.n_updates,
                "generator": self.generator.get_state(),
            }
        )

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` of a learner of the same algorithm and configuration."""
        if state.get("algo") != self.algo:
            raise InputError(
                f"checkpoint of a {state.get('algo')!r} learner cannot resume a {self.algo!r} one"
            )
        if self.config_class.from_dict(state["config"]) != self.config:
            raise InputError(
                f"checkpoint of a {self.algo!r} learner of another configuration: build the "
                "learner with the checkpoint's configuration to resume it"
            )
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.n_updates = int(state["n_updates"])
        self.generator.set_state(state["generator"])

    # ------------------------------------------------------------------ artifacts
    def save(self, path: str | Path, extra_meta: Mapping[str, Any] | None = None) -> None:
        """Write the policy artifact atomically (temporary file, then :func:`os.replace`).

        It holds the format and version, the algorithm, its configuration, the seed, the
        update count, the online weights and ``extra_meta`` (JSON data: the problem's
        configuration and normalisation bounds, the data set's hash …), so that
        ``torch.load(path, weights_only=True)`` reads it.
        """
        try:
            meta = json.loads(json.dumps(dict(extra_meta or {})))
        except (TypeError, ValueError) as exc:
            raise InputError(f"artifact extra_meta is not JSON data: {exc}") from exc
        payload = {
            "format": ARTIFACT_FORMAT,
            "version": ARTIFACT_VERSION,
            "algo": self.algo,
            "config": self.config.to_dict(),
            "seed": self.seed,
            "n_updates": self.n_updates,
            "weights": copy.deepcopy(self.online.state_dict()),
            "meta": meta,
        }
        write_atomically(path, lambda tmp: torch.save(payload, tmp))

    @classmethod
    def load(cls: type[L], path: str | Path) -> L:
        """The learner saved by :meth:`save` (its class from the artifact); ready to act.

        Its target network equals the online one and Adam starts afresh: resume training
        from :meth:`state_dict` checkpoints, not from artifacts.
        """
        try:
            payload = torch.load(Path(path), weights_only=True, map_location="cpu")
        except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as exc:
            first_line = (str(exc).splitlines() or [type(exc).__name__])[0]
            raise InputError(f"{path}: not a readable learner artifact ({first_line})") from exc
        if not isinstance(payload, dict) or payload.get("format") != ARTIFACT_FORMAT:
            raise InputError(f"{path}: not a pumpsched learner artifact")
        if payload.get("version") != ARTIFACT_VERSION:
            raise InputError(
                f"{path}: artifact version {payload.get('version')!r}, this pumpsched "
                f"reads version {ARTIFACT_VERSION}"
            )
        learner_class = _LEARNERS.get(payload["algo"])
        if learner_class is None or not issubclass(learner_class, cls):
            raise InputError(f"{path}: holds a {payload['algo']!r} learner, not a {cls.__name__}")
        config = learner_class.config_class.from_dict(payload["config"])
        learner = learner_class(config, seed=int(payload["seed"]))
        learner.online.load_state_dict(payload["weights"])
        learner.sync_target()
        learner.n_updates = int(payload["n_updates"])
        learner.meta = dict(payload["meta"])
        assert isinstance(learner, cls)
        return learner


def registered_learners() -> dict[str, type[Learner]]:
    """Learner classes by algorithm name, as registered by their modules."""
    return dict(_LEARNERS)
