"""Replay over a fixed set of transitions: uniform, and proportional prioritized replay.

Both buffers sample transition indices of one split of a
:class:`~simulator.transitions.Transitions` (``split=None``: all of them) and gather each
mini-batch through its stack indices: a batch of B holds ``(B, 4, 10)`` float32 states
:math:`s_t` and :math:`s_{t+1}`, the 4-step sequences the LSTM reads, and nothing of the
data set is copied (the observations are stored once, see :mod:`simulator.transitions`).

:class:`UniformReplay`
    B indices drawn independently and uniformly (with replacement) from the N transitions
    of the split; importance weights all 1.

:class:`PrioritizedReplay`
    Proportional prioritized experience replay (Schaul et al. 2016, "Prioritized Experience
    Replay", ICLR 2016: §3.3–3.4 and appendix B.2.1; problem.md §5: α 0.6, β 0.4 → 1).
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
    of :meth:`~Replay.sample`. Sampling is **stratified**: the total priority
    :math:`T = \\sum_k p_k` is cut into B equal segments and one prefix sum is drawn
    uniformly in each, :math:`u_k = (k + U_k)\\,T/B`, :math:`U_k \\sim U[0, 1)`,
    :math:`k = 0 … B-1`, then looked up in a :class:`~policies.replay.sum_tree.SumTree`
    (O(B log N) for the batch, as is each update). Every draw still lands on i with
    probability P(i) averaged over the segments, so the expected count of i in a batch is
    exactly :math:`B\\,P(i)`, with less spread than B independent draws. The batch comes
    out in increasing order of index (segment order); an index can appear more than once
    only if its share of the total crosses a segment boundary (as it must when
    :math:`p_i > T/B`).

Both draw from their own :class:`numpy.random.Generator` (PCG64, seeded); their
:meth:`~Replay.state_dict` holds that generator's state, the count of ``sample`` calls and
the priorities, so a run resumed from it draws the identical next batches.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import zlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policies.replay.sum_tree import SumTree
from simulator.errors import InputError
from simulator.transitions import Transitions

__all__ = [
    "REPLAYS",
    "STATE_VERSION",
    "Batch",
    "PERConfig",
    "PrioritizedReplay",
    "Replay",
    "UniformReplay",
    "make_replay",
]

#: Names accepted by :func:`make_replay`.
REPLAYS: tuple[str, ...] = ("uniform", "per")
#: Version of the :meth:`Replay.state_dict` layout.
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
    """

    indices: NDArray[np.int64]
    obs: NDArray[np.float32]
    action: NDArray[np.int64]
    reward: NDArray[np.float32]
    next_obs: NDArray[np.float32]
    done: NDArray[np.float32]
    weights: NDArray[np.float32]


@dataclass(frozen=True)
class PERConfig:
    """Proportional prioritized replay (problem.md §5).

    Parameters
    ----------
    alpha
        Priority exponent α ≥ 0 of :math:`p_i = (|δ_i| + ε)^α` (0: uniform).
    beta_start, beta_end
        Importance-sampling exponent β in [0, 1] at the first ``sample`` call and after
        ``beta_steps`` calls (1: full correction of the sampling bias).
    beta_steps
        Number of ``sample`` calls (≥ 0) over which β goes linearly from ``beta_start`` to
        ``beta_end`` (0: ``beta_end`` from the start).
    epsilon
        ε > 0 added to :math:`|δ_i|` so that no transition's probability falls to 0.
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

    Raises
    ------
    InputError
        For an unknown split, or one without any transition.
    """

    name: ClassVar[str]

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
    def samples(self) -> int:
        """Number of :meth:`sample` calls so far (restored by :meth:`load_state_dict`)."""
        return self._samples

    def sample(self, batch_size: int) -> Batch:
        """Draw a mini-batch of ``batch_size`` transitions (with replacement).

        Parameters
        ----------
        batch_size
            B ≥ 1.
        """
        if isinstance(batch_size, bool) or not isinstance(batch_size, int | np.integer):
            raise InputError(f"batch size {batch_size!r}: it must be an integer")
        if batch_size < 1:
            raise InputError(f"batch size {batch_size}: it must be ≥ 1")
        positions, weights = self._draw(int(batch_size))
        self._samples += 1
        return self._gather(self._rows[positions], weights)

    @abstractmethod
    def update(self, indices: NDArray[np.int64], td_errors: NDArray[np.floating[Any]]) -> None:
        """Feed back the TD errors :math:`δ` of a sampled batch.

        Parameters
        ----------
        indices
            ``(B,)`` transition indices, as in :attr:`Batch.indices`.
        td_errors
            ``(B,)`` finite TD errors (any float dtype; only :math:`|δ|` matters).
        """

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-identically, in Python built-in types only.

        Keys: ``name``, ``version``, ``split``, ``rows`` (N), ``rows_crc32`` (of the split's
        indices), ``seed``, ``samples`` (``sample`` calls so far) and ``rng`` (the PCG64
        bit-generator state); :class:`PrioritizedReplay` adds ``config``, ``max_priority``
        and ``priorities`` (``bytes``: N little-endian float64 :math:`p_i` in the order of
        :attr:`indices`). Built-in types only, so that ``pickle``, JSON (but for the bytes)
        and ``torch.load(weights_only=True)`` all take it.
        """
        return {
            "name": self.name,
            "version": STATE_VERSION,
            "split": self._split,
            "rows": len(self),
            "rows_crc32": _crc32(self._rows),
            "seed": self._seed,
            "samples": self._samples,
            "rng": copy.deepcopy(self._rng.bit_generator.state),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume from :meth:`state_dict`: the next batches are those the saved buffer drew.

        Raises
        ------
        InputError
            If the state is of another kind of buffer, another layout version, another
            split or another set of transitions (different row indices), or malformed.
            Nothing is changed then.
        """
        self._restore(*self._check_state(state))

    def _check_state(self, state: dict[str, Any]) -> tuple[np.random.Generator, int, int]:
        """The generator, sample count and seed of a checked ``state``."""
        try:
            checks = (
                ("name", state["name"], self.name),
                ("version", state["version"], STATE_VERSION),
                ("split", state["split"], self._split),
                ("rows", state["rows"], len(self)),
                ("rows_crc32", state["rows_crc32"], _crc32(self._rows)),
            )
            for key, saved, own in checks:
                if saved != own:
                    raise InputError(
                        f"replay state has {key} {saved!r} where this {self.name} buffer has "
                        f"{own!r}: it was saved from another buffer or data set"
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


class UniformReplay(Replay):
    """Uniform replay: B independent uniform draws (with replacement) from the N rows.

    :math:`P(i) = 1/N`; the weights are all 1 and :meth:`update` only checks its input.
    """

    name: ClassVar[str] = "uniform"

    def update(self, indices: NDArray[np.int64], td_errors: NDArray[np.floating[Any]]) -> None:
        """No-op (priorities do not exist here), but the input is checked as for PER."""
        self._positions(indices, td_errors)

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

    Notes
    -----
    Over a fixed data set every transition is present from the start, so all are "new"
    at construction and start at the maximum priority seen by then, 1; a transition keeps
    it until its first replay (it does not follow the running maximum later, as it would
    not in an online buffer once inserted). The running maximum :attr:`max_priority` of
    all priorities set is tracked and saved all the same (no transitions are added here).
    """

    name: ClassVar[str] = "per"

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        config: PERConfig | None = None,
    ) -> None:
        super().__init__(transitions, split, seed)
        self.config = config if config is not None else PERConfig()
        self._max_priority = 1.0
        self._tree = SumTree.from_values(np.full(len(self), self._max_priority))

    @property
    def beta(self) -> float:
        """β the next :meth:`sample` call uses: ``config.beta(samples)``, linear in the
        number of calls so far (``beta_start`` at the first, ``beta_end`` from call
        ``beta_steps + 1`` on)."""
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
        """Sampling probabilities :math:`P(i) = p_i / \\sum_k p_k` of transitions ``indices``."""
        index = np.asarray(indices)
        positions, _ = self._positions(index.ravel(), np.zeros(index.size))
        result: NDArray[np.float64] = (self._tree.get(positions) / self._tree.total()).reshape(
            index.shape
        )
        return result

    def update(self, indices: NDArray[np.int64], td_errors: NDArray[np.floating[Any]]) -> None:
        """Set :math:`p_i = (|δ_i| + ε)^α` for each sampled i, in O(B log N).

        A transition given twice takes its last TD error.
        """
        positions, delta = self._positions(indices, td_errors)
        if positions.size == 0:
            return
        priorities = (np.abs(delta) + self.config.epsilon) ** self.config.alpha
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
            saved = state["priorities"]
            if isinstance(saved, bytes | bytearray | memoryview):
                priorities = np.frombuffer(saved, dtype="<f8").astype(np.float64)
            else:
                priorities = np.asarray(saved, dtype=np.float64)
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

    def _draw(self, batch_size: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        total = self._tree.total()
        segment = total / batch_size
        u = (np.arange(batch_size, dtype=np.float64) + self._rng.random(batch_size)) * segment
        positions = self._tree.find(u)
        p = self._tree.get(positions)
        # (N P(i))^-β / max_j (N P(j))^-β, written without N and T: (min_j p_j / p_i)^β.
        weights = (p.min() / p) ** self.beta
        return positions, weights.astype(np.float32)


_REPLAY_CLASSES: dict[str, type[Replay]] = {"uniform": UniformReplay, "per": PrioritizedReplay}


def make_replay(
    name: str,
    transitions: Transitions,
    split: str | None = "train",
    seed: int = 0,
    **kwargs: PERConfig | None,
) -> Replay:
    """The replay buffer called ``name`` (one of :data:`REPLAYS`).

    Parameters
    ----------
    name
        ``"uniform"`` (:class:`UniformReplay`) or ``"per"`` (:class:`PrioritizedReplay`).
    transitions, split, seed
        As for :class:`Replay`.
    **kwargs
        Passed on: ``config`` (a :class:`PERConfig`) for ``"per"``; ``"uniform"`` takes
        none, except ``config=None``.

    Raises
    ------
    InputError
        For an unknown name (the message lists :data:`REPLAYS`), or an option the buffer
        does not take.
    """
    if name not in _REPLAY_CLASSES:
        raise InputError(f"unknown replay {name!r}: expected one of {', '.join(REPLAYS)}")
    if name == "uniform":
        if kwargs.get("config") is not None:
            raise InputError("uniform replay takes no config (it has no priorities)")
        kwargs.pop("config", None)
        if kwargs:
            raise InputError(f"uniform replay takes no option {', '.join(sorted(kwargs))}")
        return UniformReplay(transitions, split, seed)
    unknown = sorted(set(kwargs) - {"config"})
    if unknown:
        raise InputError(f"PER takes no option {', '.join(unknown)}: only config")
    return PrioritizedReplay(transitions, split, seed, config=kwargs.get("config"))


def _crc32(rows: NDArray[np.int64]) -> int:
    """CRC-32 of the row indices (little-endian int64): tells another split or set apart."""
    return zlib.crc32(rows.astype("<i8", copy=False).tobytes())
