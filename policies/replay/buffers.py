"""Replay over a fixed set of transitions: the interface, uniform, and proportional PER.

Every buffer samples transition indices of one split of a
:class:`~simulator.transitions.Transitions` (``split=None``: all of them) and gathers each
mini-batch through its stack indices: a batch of B holds ``(B, 4, 10)`` float32 states
:math:`s_t` and :math:`s_{t+1}`, the 4-step sequences the LSTM reads, and nothing of the
data set is copied (the observations are stored once, see :mod:`simulator.transitions`).
The other strategies (:mod:`policies.replay.strategies`) are further subclasses of
:class:`Replay`; :func:`~policies.replay.make_replay` builds any of them by name.

:class:`UniformReplay`
    B indices drawn independently and uniformly (with replacement) from the N transitions
    of the split; importance weights all 1.

:class:`PrioritizedReplay`
    Proportional prioritized experience replay (Schaul et al. 2016, "Prioritized Experience
    Replay", ICLR 2016: §3.3–3.4 and appendix B.2.1; docs/training.md: α 0.6, β 0.4 → 1).
    Transition i of the N of the split has the priority

    .. math:: p_i = (|δ_i| + ε)^{α}

    from its latest TD error :math:`δ_i` (:meth:`~PrioritizedReplay.update`); a new
    transition starts at the maximal priority seen so far: over a fixed set all are new at
    the start, so all start at 1 and keep it until first replayed.
    It is sampled with probability

    .. math:: P(i) = p_i / \\sum_k p_k

    and its loss is weighted by the importance-sampling weight, normalised by its maximum
    **over the batch** (as Dopamine does; Schaul et al. normalise by :math:`\\max_j w_j`
    without saying over what):

    .. math:: w_i = (N \\, P(i))^{-β} \\,/\\, \\max_{j ∈ batch} (N \\, P(j))^{-β}
              = (\\min_{j ∈ batch} p_j \\,/\\, p_i)^{β} ∈ (0, 1],

    with β annealed linearly from ``beta_start`` to ``beta_end`` over ``beta_steps`` calls
    of :meth:`~Replay.sample` (``importance_sampling=False``: all weights 1, the DQN
    study's ``prioritized`` without ``+is``). Sampling is **stratified**: the total
    priority :math:`T = \\sum_k p_k` is cut into B equal segments and one prefix sum is
    drawn uniformly in each, :math:`u_k = (k + U_k)\\,T/B`, :math:`U_k \\sim U[0, 1)`,
    :math:`k = 0 … B-1`, then looked up in a :class:`~policies.replay.sum_tree.SumTree`
    (O(B log N) for the batch, as is each update). Every draw still lands on i with
    probability P(i) averaged over the segments, so the expected count of i in a batch is
    exactly :math:`B\\,P(i)`, with less spread than B independent draws. The batch comes
    out in increasing order of index (segment order); an index can appear more than once
    only if its share of the total crosses a segment boundary (as it must when
    :math:`p_i > T/B`).

All draw from their own :class:`numpy.random.Generator` (PCG64, seeded); their
:meth:`~Replay.state_dict` holds that generator's state, the count of ``sample`` calls,
the strategy's options and its priorities, so a run resumed from it draws the identical
next batches.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import zlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policies.replay.names import canonical_name
from policies.replay.sum_tree import SumTree
from simulator.errors import InputError
from simulator.transitions import Transitions

__all__ = [
    "STATE_VERSION",
    "Batch",
    "PERConfig",
    "PrioritizedReplay",
    "Replay",
    "UniformReplay",
    "bytes_to_array",
    "crc32_rows",
]

#: Version of the :meth:`Replay.state_dict` layout (version-1 states without ``options``
#: still load: their options are not checked).
STATE_VERSION = 1


@dataclass(frozen=True)
class Batch:
    """One mini-batch of B transitions :math:`(s_t, a_t, r_t, s_{t+1}, d_t)` and weights.

    Attributes
    ----------
    indices
        ``(B,)`` int64 transition indices (rows of the :class:`Transitions`); pass them back
        to :meth:`Replay.update` with the batch's TD errors.
    obs
        ``(B, S, F)`` float32 stacked states :math:`s_t` (S = 4 steps, F = 10 features),
        ``transitions.obs(indices)``.
    action
        ``(B,)`` int64 logged action indices (0 = NOP).
    reward
        ``(B,)`` float32 rewards.
    next_obs
        ``(B, S, F)`` float32 stacked next states :math:`s_{t+1}`,
        ``transitions.next_obs(indices)``.
    done
        ``(B,)`` float32, 1.0 at the last step of an operating day (no bootstrap), else 0.0.
    weights
        ``(B,)`` float32 importance-sampling weights in (0, 1], max-normalised over the
        batch (all 1 for uniform replay): multiply each transition's loss by its weight.
    discount, next_mask
        Decision transitions: ``(B,)`` the successors' discounts and ``(B, A)`` their
        start masks (None for the paper's minute transitions).
    """

    indices: NDArray[np.int64]
    obs: NDArray[np.float32]
    action: NDArray[np.int64]
    reward: NDArray[np.float32]
    next_obs: NDArray[np.float32]
    done: NDArray[np.float32]
    weights: NDArray[np.float32]
    discount: NDArray[np.float32] | None = None
    next_mask: NDArray[np.bool_] | None = None


@dataclass(frozen=True)
class PERConfig:
    """Prioritized replay's exponents (docs/training.md), for every prioritized strategy.

    Parameters
    ----------
    alpha
        Priority exponent α ≥ 0: :math:`p_i = (|δ_i| + ε)^α` for proportional PER,
        :math:`p_i = \\mathrm{rank}(i)^{-α}` for the rank-based strategies (0: uniform).
    beta_start, beta_end
        Importance-sampling exponent β in [0, 1] at the first ``sample`` call and after
        ``beta_steps`` calls (1: full correction of the sampling bias; 0 and 0: no
        correction, weights all 1).
    beta_steps
        Number of ``sample`` calls (≥ 0) over which β goes linearly from ``beta_start`` to
        ``beta_end`` (0: ``beta_end`` from the start).
    epsilon
        ε > 0 added to :math:`|δ_i|` (or to GSIL's gap) so that no transition's
        probability falls to 0; unused by the rank-based strategies.
    """

    alpha: float = 0.6
    beta_start: float = 0.4
    beta_end: float = 1.0
    beta_steps: int = 100_000
    epsilon: float = 1e-6

    def __post_init__(self) -> None:
        if not (math.isfinite(self.alpha) and self.alpha >= 0):
            raise InputError(f"PER alpha {self.alpha!r}: it must be finite and ≥ 0")
        for name in ("beta_start", "beta_end"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise InputError(f"PER {name} {value!r}: it must be in [0, 1]")
        if isinstance(self.beta_steps, bool) or not isinstance(self.beta_steps, int):
            raise InputError(f"PER beta_steps {self.beta_steps!r}: it must be an integer")
        if self.beta_steps < 0:
            raise InputError(f"PER beta_steps {self.beta_steps}: it must be ≥ 0")
        if not (math.isfinite(self.epsilon) and self.epsilon > 0):
            raise InputError(f"PER epsilon {self.epsilon!r}: it must be finite and > 0")

    def beta(self, samples: int) -> float:
        """β after ``samples`` calls of ``sample``:
        :math:`β_0 + (β_1 - β_0)\\,\\min(1, k / K)` with k = ``samples``, K = ``beta_steps``."""
        if self.beta_steps == 0:
            return float(self.beta_end)
        fraction = min(1.0, samples / self.beta_steps)
        return float(self.beta_start + (self.beta_end - self.beta_start) * fraction)


class Replay(ABC):
    """Mini-batches of the transitions of one split, drawn with a seeded generator.

    Parameters
    ----------
    transitions
        The transitions (kept by reference; nothing is copied but the ``(N,)`` int64 list
        of the split's row indices).
    split
        One of :data:`simulator.dataset.SPLITS` (``"train"``, ``"eval"``, ``"test"``); only
        its rows are ever sampled. ``None``: all rows.
    seed
        Seed of the buffer's own :func:`numpy.random.default_rng` generator.

    Attributes
    ----------
    name
        The strategy's name (:data:`~policies.replay.REPLAYS`): the class's own, or the
        one :func:`~policies.replay.make_replay` built it under (an alias, a ``+is``
        variant).

    Raises
    ------
    InputError
        For an unknown split, or one without any transition.
    """

    name: str = ""

    def __init__(
        self, transitions: Transitions, split: str | None = "train", seed: int = 0
    ) -> None:
        if split is None:
            rows = np.arange(len(transitions), dtype=np.int64)
        else:
            rows = np.flatnonzero(transitions.split_mask(split)).astype(np.int64)
        if rows.size == 0:
            where = "the transitions" if split is None else f"split {split!r}"
            raise InputError(f"{where} hold no transition to replay")
        rows.setflags(write=False)
        self._transitions = transitions
        self._split = split
        self._rows: NDArray[np.int64] = rows
        self._seed = int(seed)
        self._rng = np.random.default_rng(self._seed)
        self._samples = 0

    def __len__(self) -> int:
        """N, the number of transitions that can be sampled (those of the split)."""
        return int(self._rows.size)

    @property
    def transitions(self) -> Transitions:
        """The transitions sampled from."""
        return self._transitions

    @property
    def split(self) -> str | None:
        """The split sampled from (``None``: all rows)."""
        return self._split

    @property
    def indices(self) -> NDArray[np.int64]:
        """``(N,)`` int64 transition indices that can be sampled, increasing (read-only)."""
        return self._rows

    @property
    def seed(self) -> int:
        """Seed of the generator (the saved one after :meth:`load_state_dict`)."""
        return self._seed

    @property
    def samples(self) -> int:
        """Number of :meth:`sample` calls so far (restored by :meth:`load_state_dict`)."""
        return self._samples

    @property
    def options(self) -> dict[str, Any]:
        """The strategy's options as JSON data (saved in :meth:`state_dict` and checked on
        resume); ``{}`` for uniform replay."""
        return {}

    def sample(self, batch_size: int) -> Batch:
        """Draw a mini-batch of ``batch_size`` transitions (with replacement).

        Parameters
        ----------
        batch_size
            B ≥ 1.
        """
        positions, weights = self.draw(batch_size)
        return self._gather(self._rows[positions], weights)

    def draw(self, batch_size: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """What :meth:`sample` draws, before the gather: ``(B,)`` positions into
        :attr:`indices` and their ``(B,)`` float32 weights; counts as one ``sample`` call."""
        if isinstance(batch_size, bool) or not isinstance(batch_size, int | np.integer):
            raise InputError(f"batch size {batch_size!r}: it must be an integer")
        if batch_size < 1:
            raise InputError(f"batch size {batch_size}: it must be ≥ 1")
        positions, weights = self._draw(int(batch_size))
        self._samples += 1
        return positions, weights

    def update(
        self,
        indices: NDArray[np.int64],
        td_errors: NDArray[np.floating[Any]],
        *,
        q_values: NDArray[np.floating[Any]] | None = None,
    ) -> None:
        """Feed back what the learner computed on a sampled batch.

        Here only the input is checked: a strategy without changing priorities (uniform,
        sequences, the static rank-based ones) keeps this; the others override it.

        Parameters
        ----------
        indices
            ``(B,)`` transition indices, as in :attr:`Batch.indices`.
        td_errors
            ``(B,)`` finite TD errors (any float dtype; only :math:`|δ|` matters).
        q_values
            ``(B,)`` finite :math:`Q(s_i, a_i)` before the step
            (``learner.last_q_values``); only GSIL needs them, the others ignore them.
        """
        positions, _ = self._positions(indices, td_errors)
        self._q_values(q_values, positions.shape)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-identically, in Python built-in types only.

        Keys: ``name``, ``version``, ``split``, ``rows`` (N), ``rows_crc32`` (of the split's
        indices), ``seed``, ``samples`` (``sample`` calls so far), ``rng`` (the PCG64
        bit-generator state) and ``options`` (:attr:`options`); :class:`PrioritizedReplay`
        adds ``config``, ``max_priority`` and ``priorities`` (``bytes``: N little-endian
        float64 :math:`p_i` in the order of :attr:`indices`), the other strategies what
        they need. Built-in types only, so that ``pickle``, JSON (but for the bytes) and
        ``torch.load(weights_only=True)`` all take it.
        """
        return {
            "name": self.name,
            "version": STATE_VERSION,
            "split": self._split,
            "rows": len(self),
            "rows_crc32": crc32_rows(self._rows),
            "seed": self._seed,
            "samples": self._samples,
            "rng": copy.deepcopy(self._rng.bit_generator.state),
            "options": copy.deepcopy(self.options),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume from :meth:`state_dict`: the next batches are those the saved buffer drew.

        Raises
        ------
        InputError
            If the state is of another strategy (names are compared after resolving the
            aliases of PER, :func:`~policies.replay.names.canonical_name`), another layout
            version, another split, another set of transitions (different row indices) or
            other options, or malformed. Nothing is changed then.
        """
        self._restore(*self._check_state(state))

    def _check_state(self, state: dict[str, Any]) -> tuple[np.random.Generator, int, int]:
        """The generator, sample count and seed of a checked ``state``."""
        try:
            checks = (
                ("name", canonical_name(state["name"]), canonical_name(self.name)),
                ("version", state["version"], STATE_VERSION),
                ("split", state["split"], self._split),
                ("rows", state["rows"], len(self)),
                ("rows_crc32", state["rows_crc32"], crc32_rows(self._rows)),
            )
            for key, saved, own in checks:
                if saved != own:
                    raise InputError(
                        f"replay state has {key} {saved!r} where this {self.name} buffer has "
                        f"{own!r}: it was saved from another buffer or data set"
                    )
            if "options" in state and state["options"] != self.options:
                raise InputError(
                    f"replay state was saved with options {state['options']}, this "
                    f"{self.name} buffer has {self.options}: resume with the same options"
                )
            rng = np.random.default_rng()
            rng.bit_generator.state = copy.deepcopy(state["rng"])
            samples = int(state["samples"])
            seed = int(state["seed"])
        except InputError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"replay state is malformed ({exc!r})") from exc
        if samples < 0:
            raise InputError(f"replay state has {samples} samples: it must be ≥ 0")
        return rng, samples, seed

    def _restore(self, rng: np.random.Generator, samples: int, seed: int) -> None:
        self._rng = rng
        self._samples = samples
        self._seed = seed

    @abstractmethod
    def _draw(self, batch_size: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """``(B,)`` positions into :attr:`indices` and their ``(B,)`` weights."""

    def _gather(self, index: NDArray[np.int64], weights: NDArray[np.float32]) -> Batch:
        t = self._transitions
        return Batch(
            indices=index,
            obs=t.observations[t.stack_index[index]],
            action=t.action[index].astype(np.int64, copy=False),
            reward=t.reward[index].astype(np.float32, copy=False),
            next_obs=t.observations[t.next_stack_index[index]],
            done=t.done[index].astype(np.float32),
            weights=weights,
            discount=None if t.discount is None else t.discount[index],
            next_mask=None if t.next_mask is None else t.next_mask[index],
        )

    def _positions(
        self, indices: ArrayLike, td_errors: ArrayLike
    ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Positions of ``indices`` in :attr:`indices` and the TD errors as float64, checked."""
        index = np.asarray(indices)
        delta = np.asarray(td_errors, dtype=np.float64)
        if index.ndim != 1 or delta.shape != index.shape:
            raise InputError(
                f"update needs (B,) indices and (B,) TD errors: got shapes {index.shape} and "
                f"{delta.shape}"
            )
        if index.size and not np.issubdtype(index.dtype, np.integer):
            raise InputError(f"update indices must be integers, not {index.dtype}")
        if not np.isfinite(delta).all():
            raise InputError("update TD errors must be finite (a NaN or inf loss upstream?)")
        index = index.astype(np.int64, copy=False)
        positions = np.searchsorted(self._rows, index)
        inside = positions < self._rows.size
        inside[inside] = self._rows[positions[inside]] == index[inside]
        if not inside.all():
            where = "the transitions" if self._split is None else f"split {self._split!r}"
            raise InputError(
                f"update indices {index[~inside][:5].tolist()} are not transitions of {where}"
            )
        return positions.astype(np.int64, copy=False), delta

    @staticmethod
    def _q_values(q_values: ArrayLike | None, shape: tuple[int, ...]) -> NDArray[np.float64] | None:
        """``q_values`` as float64 of ``shape``, checked (None stays None)."""
        if q_values is None:
            return None
        q = np.asarray(q_values, dtype=np.float64)
        if q.shape != shape:
            raise InputError(f"update q_values have shape {q.shape}: expected {shape}")
        if not np.isfinite(q).all():
            raise InputError("update q_values must be finite (a NaN or inf Q upstream?)")
        return q


class UniformReplay(Replay):
    """Uniform replay: B independent uniform draws (with replacement) from the N rows.

    :math:`P(i) = 1/N`; the weights are all 1 and :meth:`update` only checks its input.
    """

    name: str = "uniform"

    def _draw(self, batch_size: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        positions = self._rng.integers(0, len(self), size=batch_size, dtype=np.int64)
        return positions, np.ones(batch_size, dtype=np.float32)


class PrioritizedReplay(Replay):
    """Proportional prioritized replay over a sum tree (see the module notes for the maths).

    Parameters
    ----------
    transitions, split, seed
        As for :class:`Replay`.
    config
        α, β schedule and ε; default :class:`PERConfig` (α 0.6, β 0.4 → 1 over 100,000
        ``sample`` calls, ε 1e-6).
    importance_sampling
        Whether batches carry the weights :math:`w_i` (True: ``td``, ``per``,
        ``prioritized+is``); False: all 1 (``prioritized``), whatever β.

    Notes
    -----
    Over a fixed data set every transition is present from the start, so all are "new"
    at construction and start at the maximum priority seen by then, 1; a transition keeps
    it until its first replay (it does not follow the running maximum later, as it would
    not in an online buffer once inserted). The running maximum :attr:`max_priority` of
    all priorities set is tracked and saved all the same (no transitions are added here).

    Subclasses change the priority rule by overriding :meth:`_initial_priorities` and
    :meth:`_new_priorities` (the sum tree, the stratified draws and the weights stay).
    """

    name: str = "per"

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        config: PERConfig | None = None,
        *,
        importance_sampling: bool = True,
    ) -> None:
        super().__init__(transitions, split, seed)
        if config is not None and not isinstance(config, PERConfig):
            raise InputError(f"replay option config {config!r}: it must be a PERConfig")
        if not isinstance(importance_sampling, bool):
            raise InputError(
                f"replay option importance_sampling {importance_sampling!r}: give True or False"
            )
        self.config = config if config is not None else PERConfig()
        self.importance_sampling = importance_sampling
        self._max_priority = 1.0
        self._tree = SumTree.from_values(self._initial_priorities())

    @property
    def options(self) -> dict[str, Any]:
        """``importance_sampling``."""
        return {"importance_sampling": self.importance_sampling}

    @property
    def beta(self) -> float:
        """β the next :meth:`sample` call uses: ``config.beta(samples)``, linear in the
        number of calls so far (``beta_start`` at the first, ``beta_end`` from call
        ``beta_steps + 1`` on); unused without importance sampling."""
        return self.config.beta(self._samples)

    @property
    def max_priority(self) -> float:
        """Largest priority :math:`p_i` set so far (1 before any update)."""
        return self._max_priority

    @property
    def priorities(self) -> NDArray[np.float64]:
        """``(N,)`` float64 priorities :math:`p_i` in the order of :attr:`indices` (a copy)."""
        return self._tree.values

    def probabilities(self, indices: ArrayLike) -> NDArray[np.float64]:
        """Sampling probabilities :math:`P(i) = p_i / \\sum_k p_k` of transitions ``indices``:
        the expected share of i in a batch."""
        positions = self._lookup(indices)
        result: NDArray[np.float64] = (self._tree.get(positions) / self._tree.total()).reshape(
            np.shape(indices)
        )
        return result

    def update(
        self,
        indices: NDArray[np.int64],
        td_errors: NDArray[np.floating[Any]],
        *,
        q_values: NDArray[np.floating[Any]] | None = None,
    ) -> None:
        """Set the priorities of the sampled transitions, in O(B log N): here
        :math:`p_i = (|δ_i| + ε)^α` (``q_values`` are checked, not used).

        A transition given twice takes its last value.
        """
        positions, delta = self._positions(indices, td_errors)
        q = self._q_values(q_values, positions.shape)
        if positions.size == 0:
            return
        priorities = self._new_priorities(positions, delta, q)
        self._tree.set(positions, priorities)
        self._max_priority = max(self._max_priority, float(priorities.max()))

    def state_dict(self) -> dict[str, Any]:
        """:meth:`Replay.state_dict` with ``config``, ``max_priority`` and ``priorities``."""
        state = super().state_dict()
        state["config"] = dataclasses.asdict(self.config)
        state["max_priority"] = self._max_priority
        state["priorities"] = self._tree.values.astype("<f8").tobytes()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """:meth:`Replay.load_state_dict`, and the priorities; the configuration must match.

        ``priorities`` may be the saved ``bytes`` or an ``(N,)`` array of :math:`p_i`.
        """
        common = self._check_state(state)
        try:
            config = PERConfig(**state["config"])
            priorities = bytes_to_array(state["priorities"])
            max_priority = float(state["max_priority"])
        except InputError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"replay state is malformed ({exc!r})") from exc
        if config != self.config:
            raise InputError(
                f"replay state was saved with {config}, this buffer has {self.config}: "
                "resume with the same configuration"
            )
        if priorities.shape != (len(self),):
            raise InputError(
                f"replay state holds {priorities.shape} priorities for {len(self)} transitions"
            )
        tree = SumTree.from_values(priorities)
        if not tree.total() > 0:
            raise InputError("replay state priorities are all 0")
        self._restore(*common)
        self._tree = tree
        self._max_priority = max_priority

    # ------------------------------------------------------------------ the rule
    def _initial_priorities(self) -> NDArray[np.float64]:
        """``(N,)`` priorities at construction: the maximum priority, 1."""
        return np.full(len(self), self._max_priority)

    def _new_priorities(
        self,
        positions: NDArray[np.int64],
        td_errors: NDArray[np.float64],
        q_values: NDArray[np.float64] | None,
    ) -> NDArray[np.float64]:
        """Priorities of the updated positions: :math:`(|δ_i| + ε)^α`."""
        result: NDArray[np.float64] = (np.abs(td_errors) + self.config.epsilon) ** self.config.alpha
        return result

    # ------------------------------------------------------------------ sampling
    def _lookup(self, indices: ArrayLike) -> NDArray[np.int64]:
        index = np.asarray(indices).ravel()
        positions, _ = self._positions(index, np.zeros(index.size))
        return positions

    def _stratified(self, batch_size: int) -> NDArray[np.int64]:
        """B positions, one prefix sum drawn in each of B equal segments of the total."""
        total = self._tree.total()
        segment = total / batch_size
        u = (np.arange(batch_size, dtype=np.float64) + self._rng.random(batch_size)) * segment
        return self._tree.find(u)

    def _weights(self, p: NDArray[np.float64]) -> NDArray[np.float32]:
        """:math:`(\\min_j p_j / p_i)^β` of the batch's shares :math:`p` (1 without IS)."""
        if not self.importance_sampling:
            return np.ones(p.shape, dtype=np.float32)
        # (N P(i))^-β / max_j (N P(j))^-β, written without N and T: (min_j p_j / p_i)^β.
        weights: NDArray[np.float32] = ((p.min() / p) ** self.beta).astype(np.float32)
        return weights

    def _draw(self, batch_size: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        positions = self._stratified(batch_size)
        return positions, self._weights(self._tree.get(positions))


def bytes_to_array(saved: object) -> NDArray[np.float64]:
    """A saved float64 array: ``bytes`` of little-endian float64, or an array-like."""
    if isinstance(saved, bytes | bytearray | memoryview):
        return np.frombuffer(saved, dtype="<f8").astype(np.float64)
    return np.asarray(saved, dtype=np.float64)


def crc32_rows(rows: NDArray[np.int64]) -> int:
    """CRC-32 of the row indices (little-endian int64): tells another split or set apart."""
    return zlib.crc32(rows.astype("<i8", copy=False).tobytes())
