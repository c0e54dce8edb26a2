"""The sample-selection strategies of the two replay studies, each one :class:`Replay`.

Rank-based priorities use :math:`p_i = \\mathrm{rank}(i)^{-α}` (rank 1 = the metric's
favoured end, ties sharing the mean of their ranks' :math:`r^{-α}`,
:func:`~policies.replay.priorities.rank_priorities`) and are sampled with probability
:math:`P(i) = p_i / \\sum_k p_k`; proportional ones keep :math:`p_i` in a sum tree. All of
them sample stratified (B equal segments of the total, one draw in each, see
:mod:`policies.replay.buffers`), and, with importance sampling, weight the losses by
:math:`w_i = (\\min_{j∈batch} P(j) / P(i))^{β}`, β annealed 0.4 → 1 (α 0.6: docs/training.md).

From the batch-RL study of priority metrics (all with importance sampling):

``td`` / ``per``
    :class:`~policies.replay.buffers.PrioritizedReplay`: proportional on :math:`|δ_i| + ε`.
:class:`NStepReturnReplay` ``nstep``
    rank of the N-step return :math:`R_i^N = \\sum_{t<N} γ^t r_{i+t}` (N = 20, truncated
    at the day's end), largest first; static.
:class:`GSILReplay` ``gsil``
    proportional on the self-imitation gap :math:`[R_i^N - Q(s_i, a_i)]_+ + ε`, updated
    from the learner's Q-values.
:class:`PseudoCountReplay` ``pseudocount``
    rank of the SimHash pseudo-count :math:`n(φ(s_i))`, the rarest state first; static.
:class:`UncertaintyReplay` ``uncertainty``
    rank of :math:`σ_i^{-1}`, the inverse disagreement of an ensemble of 7 probabilistic
    dynamics models, largest first: **the most certain transitions first**; static.
:class:`LikelihoodReplay` ``likelihood``
    rank of :math:`\\log μ(a_i|s_i)` under a behaviour model, the most typical action
    first; static.

From the DQN sampling study (without importance sampling unless ``+is``):

``uniform``, ``prioritized`` (``+is``)
    :class:`~policies.replay.buffers.UniformReplay`; proportional TD PER.
:class:`AgedReplay` ``age`` (``+is``)
    TD priorities scaled by :math:`η_i = (1 + κ_i)^{-0.05}` of the age :math:`κ_i`.
:class:`SequenceReplay` ``sequences``
    runs of consecutive transitions of one day, uniform run starts.
:class:`HybridReplay` ``hybrid`` (``+is``)
    half of each batch uniform, half prioritized (TD).
:class:`LastReplay` ``…+last``
    any of them, plus the newest transition(s) of the split in every batch.

The static strategies compute their metric once, at construction (vectorised, seconds on
a year of minutes, :mod:`benchmarks.bench_sampling`); no rank is recomputed afterwards.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policies.replay.buffers import PERConfig, PrioritizedReplay, Replay, bytes_to_array
from policies.replay.models import (
    INPUTS,
    BehaviourConfig,
    BehaviourLogProb,
    DynamicsConfig,
    ensemble_disagreement,
    fit_behaviour_log_prob,
)
from policies.replay.priorities import (
    MAX_BITS,
    choose_bits,
    code_counts,
    nstep_returns,
    ordinal_ranks,
    rank_priorities,
    simhash_bits,
)
from simulator.errors import InputError
from simulator.transitions import Transitions

__all__ = [
    "AgedReplay",
    "GSILReplay",
    "HybridReplay",
    "LastReplay",
    "LikelihoodReplay",
    "NStepReturnReplay",
    "PseudoCountReplay",
    "RankReplay",
    "SequenceReplay",
    "UncertaintyReplay",
]

_CHUNK = 65_536  # rows per call of a behaviour model
_D = TypeVar("_D")


# ---------------------------------------------------------------------------- checks
def _int_option(value: object, what: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise InputError(f"replay option {what} {value!r}: it must be an integer ≥ {minimum}")
    return int(value)


def _float_option(value: object, what: str, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InputError(f"replay option {what} {value!r}: it must be a number")
    number = float(value)
    if not (math.isfinite(number) and low <= number <= high):
        raise InputError(f"replay option {what} {value!r}: it must be in [{low}, {high}]")
    return number


def _choice_option(value: object, what: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise InputError(f"replay option {what} {value!r}: expected one of {', '.join(choices)}")
    return str(value)


def _config_option(config: object) -> PERConfig:
    if config is None:
        return PERConfig()
    if not isinstance(config, PERConfig):
        raise InputError(f"replay option config {config!r}: it must be a PERConfig")
    return config


def _dataclass_option(value: object, cls: type[_D], what: str) -> _D:
    """``value`` as an instance of the dataclass ``cls`` (None: its defaults; a mapping:
    its fields)."""
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        known = {f.name for f in dataclasses.fields(cast(Any, cls))}
        unknown = sorted(set(value) - known)
        if unknown:
            raise InputError(
                f"replay option {what}: unknown keys {', '.join(map(str, unknown))}; known: "
                f"{', '.join(sorted(known))}"
            )
        return cls(**value)
    raise InputError(f"replay option {what} {value!r}: give a {cls.__name__} or a mapping")


def _split_returns(
    transitions: Transitions, rows: NDArray[np.int64], gamma: float, horizon: int
) -> NDArray[np.float64]:
    """:math:`R_i^N` of ``rows`` (computed on the span of rows they cover, plus N)."""
    lo = int(rows[0])
    hi = min(int(rows[-1]) + horizon, len(transitions))
    returns = nstep_returns(transitions.reward[lo:hi], transitions.done[lo:hi], gamma, horizon)
    result: NDArray[np.float64] = returns[rows - lo]
    return result


def _state_features(
    transitions: Transitions, rows: NDArray[np.int64], state: str
) -> NDArray[np.float32]:
    """``(n, F)`` last observation of each :math:`s_t`, or ``(n, S·F)`` the flattened stack."""
    if state == "last":
        result: NDArray[np.float32] = transitions.observations[transitions.stack_index[rows, -1]]
        return result
    stacked = transitions.observations[transitions.stack_index[rows]]
    return stacked.reshape(len(rows), -1)


# ---------------------------------------------------------------------------- DQN study
class AgedReplay(PrioritizedReplay):
    """TD priorities scaled by the age of the transition (``age``, ``age+is``):

    .. math:: p_i = η_i\\,(|δ_i| + ε)^{α}, \\qquad η_i = (1 + κ_i)^{-c}, \\quad c = 0.05,

    before the first replay :math:`p_i = η_i` (the maximal TD priority, 1, scaled).

    The age :math:`κ_i` of a transition of a fixed data set is its distance, in
    transitions, to the newest one of the split in collection order:
    :math:`κ_i = N - 1 - k` for the k-th of the N transitions (k = 0 the oldest). For a
    split of one year of one-minute steps that is the minutes (of the split) before its
    last step; the oldest minute of a year is scaled by
    :math:`(1 + 525\\,599)^{-0.05} ≈ 0.52`. (Interpretation: in the online DQN study the age
    is the time since the transition entered the buffer; over a fixed set it is its age in
    the collection. "Updates since last sampled" would change every transition's η at
    every step, an O(N) rebuild per step, and favour the transitions just replayed.)

    Parameters
    ----------
    transitions, split, seed, config, importance_sampling
        As for :class:`~policies.replay.buffers.PrioritizedReplay`
        (``importance_sampling``: ``age+is``).
    age_exponent
        c ≥ 0 (0.05; 0: plain TD priorities).
    """

    name: str = "age"

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        config: PERConfig | None = None,
        *,
        importance_sampling: bool = False,
        age_exponent: float = 0.05,
    ) -> None:
        self.age_exponent = _float_option(age_exponent, "age_exponent", 0.0, math.inf)
        super().__init__(transitions, split, seed, config, importance_sampling=importance_sampling)

    @property
    def options(self) -> dict[str, Any]:
        """``importance_sampling``, ``age_exponent``."""
        return {**super().options, "age_exponent": self.age_exponent}

    @property
    def age(self) -> NDArray[np.float64]:
        """``(N,)`` age :math:`κ_i = N - 1 - k` (transitions) in the order of :attr:`indices`."""
        return np.arange(len(self) - 1, -1, -1, dtype=np.float64)

    @property
    def age_factor(self) -> NDArray[np.float64]:
        """``(N,)`` :math:`η_i = (1 + κ_i)^{-c}` in the order of :attr:`indices`."""
        result: NDArray[np.float64] = (1.0 + self.age) ** -self.age_exponent
        return result

    def _initial_priorities(self) -> NDArray[np.float64]:
        self._eta = self.age_factor
        result: NDArray[np.float64] = self._eta * self._max_priority
        return result

    def _new_priorities(
        self,
        positions: NDArray[np.int64],
        td_errors: NDArray[np.float64],
        q_values: NDArray[np.float64] | None,
    ) -> NDArray[np.float64]:
        return self._eta[positions] * super()._new_priorities(positions, td_errors, q_values)


class HybridReplay(PrioritizedReplay):
    """Half of each batch uniform, half prioritized by TD (``hybrid``, ``hybrid+is``).

    Of a batch of B, :math:`B_u = ⌊f B⌋` transitions are drawn uniformly and independently
    and :math:`B_p = B - B_u` stratified by the TD priorities :math:`p_i = (|δ_i| + ε)^α`
    (f = ``uniform_fraction``, 0.5; the prioritized part comes first in the batch). The
    expected count of i in a batch is :math:`B\\,P_{mix}(i)` with

    .. math:: P_{mix}(i) = \\frac{B_u}{B}\\,\\frac1N + \\frac{B_p}{B}\\,\\frac{p_i}{\\sum_k p_k},

    and with importance sampling (``hybrid+is``) every transition of the batch, whichever
    half drew it, has the weight of that mixture,
    :math:`w_i = (N P_{mix}(i))^{-β} / \\max_j (N P_{mix}(j))^{-β}`: the batch's
    weighted gradient is then unbiased (β = 1) for uniform replay. All transitions
    sampled, in either half, get new TD priorities from :meth:`update`.
    """

    name: str = "hybrid"

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        config: PERConfig | None = None,
        *,
        importance_sampling: bool = False,
        uniform_fraction: float = 0.5,
    ) -> None:
        self.uniform_fraction = _float_option(uniform_fraction, "uniform_fraction", 0.0, 1.0)
        super().__init__(transitions, split, seed, config, importance_sampling=importance_sampling)

    @property
    def options(self) -> dict[str, Any]:
        """``importance_sampling``, ``uniform_fraction``."""
        return {**super().options, "uniform_fraction": self.uniform_fraction}

    def split_batch(self, batch_size: int) -> tuple[int, int]:
        """:math:`(B_p, B_u)`: prioritized and uniform draws of a batch of B."""
        uniform = math.floor(self.uniform_fraction * batch_size)
        return batch_size - uniform, uniform

    def probabilities(
        self, indices: ArrayLike, batch_size: int | None = None
    ) -> NDArray[np.float64]:
        """:math:`P_{mix}(i)`, the expected share of i in a batch of ``batch_size``
        (None: the exact fraction f instead of :math:`B_u / B`)."""
        prioritized = super().probabilities(indices)
        if batch_size is None:
            f = self.uniform_fraction
        else:
            f = self.split_batch(batch_size)[1] / batch_size
        result: NDArray[np.float64] = f / len(self) + (1.0 - f) * prioritized
        return result

    def _draw(self, batch_size: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        n_prioritized, n_uniform = self.split_batch(batch_size)
        prioritized = (
            self._stratified(n_prioritized) if n_prioritized else np.zeros(0, dtype=np.int64)
        )
        uniform = self._rng.integers(0, len(self), size=n_uniform, dtype=np.int64)
        positions = np.concatenate((prioritized, uniform))
        share = self._tree.get(positions) / self._tree.total()
        mixture = n_uniform / batch_size / len(self) + n_prioritized / batch_size * share
        return positions, self._weights(mixture)


class SequenceReplay(Replay):
    """Runs of consecutive transitions of one day (``sequences``).

    A batch of B is :math:`⌈B / L⌉` runs of L consecutive transitions (L =
    ``sequence_length``, 9: four runs for the batch of 36), the last run cut to fill B
    exactly. A run starts at a transition drawn uniformly (with replacement) among the
    valid starts: positions k of the split whose L transitions k … k+L−1 are consecutive
    rows of the data set, all of the split and of one day (only the last may end the day,
    ``done``). Within a run the transitions are in time order, so that a change of
    :math:`Q(s_{t+1})` reaches :math:`Q(s_t)` in the same batch's neighbours (the study's
    point: value changes propagate backwards along the run over successive updates).
    Weights are all 1 (no importance sampling: a transition's chance is the share of the
    valid runs that cover it, :meth:`coverage`, lower for the first and last L − 1 steps of
    a day).
    """

    name: str = "sequences"

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        *,
        sequence_length: int = 9,
    ) -> None:
        super().__init__(transitions, split, seed)
        self.sequence_length = _int_option(sequence_length, "sequence_length")
        length = self.sequence_length
        rows = self._rows
        done = transitions.done[rows].astype(np.int64)
        if rows.size < length:
            starts = np.zeros(0, dtype=np.int64)
        else:
            ends_before = np.concatenate(([0], np.cumsum(done)))  # dones in rows[:k]
            k = np.arange(rows.size - length + 1)
            consecutive = rows[k + length - 1] - rows[k] == length - 1
            no_day_end = ends_before[k + length - 1] - ends_before[k] == 0
            starts = k[consecutive & no_day_end].astype(np.int64)
        if starts.size == 0:
            raise InputError(
                f"replay option sequence_length {length}: no run of {length} consecutive "
                "transitions within one day in the split"
            )
        starts.setflags(write=False)
        self._starts: NDArray[np.int64] = starts

    @property
    def options(self) -> dict[str, Any]:
        """``sequence_length``."""
        return {"sequence_length": self.sequence_length}

    @property
    def starts(self) -> NDArray[np.int64]:
        """Positions (into :attr:`indices`) where a run may start, increasing (read-only)."""
        return self._starts

    def coverage(self) -> NDArray[np.float64]:
        """``(N,)`` share of the valid runs that hold each transition: the expected count of
        transition k in a run is its coverage, in a batch of R whole runs R times that."""
        counts = np.zeros(len(self) + 1, dtype=np.float64)
        np.add.at(counts, self._starts, 1.0)
        np.add.at(counts, self._starts + self.sequence_length, -1.0)
        result: NDArray[np.float64] = np.cumsum(counts)[:-1] / self._starts.size
        return result

    def _draw(self, batch_size: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        length = self.sequence_length
        runs = -(-batch_size // length)
        starts = self._starts[self._rng.integers(0, self._starts.size, size=runs)]
        positions = (starts[:, None] + np.arange(length, dtype=np.int64)).ravel()[:batch_size]
        return positions, np.ones(batch_size, dtype=np.float32)


class LastReplay(Replay):
    """Any strategy plus the newest transition(s) of the split in every batch (``…+last``).

    Combined experience replay (Zhang & Sutton 2017, "A Deeper Look at Experience
    Replay"): of a batch of B, :math:`B - L` come from the wrapped strategy and the last L
    (``last``, 1) are the newest L transitions of the split (the last rows, in collection
    order), always, with weight 1 (the batch's largest weight: as in that paper they are
    not corrected for being over-sampled). For data collected online and then replayed
    (e.g. SIMIL's simulator transitions) these are the latest collected. Updates go to the
    wrapped strategy (all B transitions, the newest included).

    Parameters
    ----------
    inner
        The wrapped strategy (it keeps its own generator, sample count and state).
    last
        L ≥ 1 (at most N); batches must be larger than L.
    """

    name: str = "uniform+last"

    def __init__(self, inner: Replay, *, last: int = 1) -> None:
        super().__init__(inner.transitions, inner.split, inner.seed)
        self.inner = inner
        self.last = _int_option(last, "last")
        if self.last > len(self):
            raise InputError(
                f"replay option last {self.last}: the split has only {len(self)} transitions"
            )
        self.name = inner.name + "+last"
        self._newest = np.arange(len(self) - self.last, len(self), dtype=np.int64)

    @property
    def options(self) -> dict[str, Any]:
        """``last``."""
        return {"last": self.last}

    @property
    def newest(self) -> NDArray[np.int64]:
        """``(L,)`` transition indices included in every batch."""
        result: NDArray[np.int64] = self._rows[self._newest]
        return result

    def update(
        self,
        indices: NDArray[np.int64],
        td_errors: NDArray[np.floating[Any]],
        *,
        q_values: NDArray[np.floating[Any]] | None = None,
    ) -> None:
        """The wrapped strategy's :meth:`~Replay.update`."""
        self.inner.update(indices, td_errors, q_values=q_values)

    def state_dict(self) -> dict[str, Any]:
        """:meth:`Replay.state_dict` with ``inner``, the wrapped strategy's state."""
        state = super().state_dict()
        state["inner"] = self.inner.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume this and the wrapped strategy (both checked before either changes)."""
        common = self._check_state(state)
        try:
            inner_state = state["inner"]
        except KeyError as exc:
            raise InputError(f"replay state is malformed ({exc!r})") from exc
        self.inner.load_state_dict(inner_state)
        self._restore(*common)

    def _draw(self, batch_size: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        if batch_size <= self.last:
            raise InputError(
                f"batch size {batch_size}: {self.name} needs more than the {self.last} "
                "newest transition(s) it adds"
            )
        positions, weights = self.inner.draw(batch_size - self.last)
        return (
            np.concatenate((positions, self._newest)),
            np.concatenate((weights, np.ones(self.last, dtype=np.float32))),
        )


# ---------------------------------------------------------------------------- batch RL
class GSILReplay(PrioritizedReplay):
    """Proportional on the self-imitation gap (``gsil``; Oh et al. 2018, "Self-Imitation
    Learning", with the N-step return of :class:`NStepReturnReplay`):

    .. math:: p_i = \\big([R_i^N - Q(s_i, a_i)]_+ + ε\\big)^{α},
              \\qquad R_i^N = \\sum_{t<N} γ^t r_{i+t}

    (reward units; :math:`R^N` truncated at the day's end, not bootstrapped), set from the
    learner's :math:`Q(s_i, a_i)` (``q_values`` of :meth:`update`, the online network's
    before the step) each time i is replayed, so the priority follows Q as it changes.
    Transitions whose return the network already reaches are replayed at the floor ε^α;
    those it undervalues, more. With importance sampling (β 0.4 → 1), as all batch-RL
    metrics.

    Before its first replay a transition has no Q yet: ``initial="max"`` (default) gives it
    the maximal priority, 1, as PER does (every transition is then replayed once early on);
    ``initial="return"`` uses :math:`Q = 0`, :math:`p_i = ([R_i^N]_+ + ε)^α`. Under this
    project's rewards (Π1, Π2 ≤ 0 but for the water-quality bonus) :math:`R^N` is mostly
    negative, so ``"return"`` starts nearly all transitions at the floor ε^α and the first
    replayed ones (gaps of tens of reward units) would crowd the others out.

    Notes
    -----
    :math:`R^N` spans N = 20 steps, Q the whole discounted future (≈ 100 steps at
    γ = 0.99): with negative rewards Q sits below :math:`R^N` and the gap stays positive for
    most transitions (interpretation, as the issue defines :math:`R^N`; a bootstrapped
    return would need the target network here).

    Parameters
    ----------
    transitions, split, seed, config
        As for :class:`~policies.replay.buffers.PrioritizedReplay` (always with IS).
    gamma
        γ of the return, in [0, 1]: pass the learner's (0.99).
    horizon
        N ≥ 1 (20).
    initial
        ``"max"`` or ``"return"``, as above.
    """

    name: str = "gsil"
    INITIAL: ClassVar[tuple[str, ...]] = ("max", "return")

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        config: PERConfig | None = None,
        *,
        gamma: float = 0.99,
        horizon: int = 20,
        initial: str = "max",
    ) -> None:
        self.gamma = _float_option(gamma, "gamma", 0.0, 1.0)
        self.horizon = _int_option(horizon, "horizon")
        self.initial = _choice_option(initial, "initial", self.INITIAL)
        super().__init__(transitions, split, seed, config, importance_sampling=True)

    @property
    def options(self) -> dict[str, Any]:
        """``gamma``, ``horizon``, ``initial``."""
        return {"gamma": self.gamma, "horizon": self.horizon, "initial": self.initial}

    @property
    def returns(self) -> NDArray[np.float64]:
        """``(N,)`` :math:`R_i^N` in the order of :attr:`indices` (a copy)."""
        return self._returns.copy()

    def update(
        self,
        indices: NDArray[np.int64],
        td_errors: NDArray[np.floating[Any]],
        *,
        q_values: NDArray[np.floating[Any]] | None = None,
    ) -> None:
        """Set :math:`p_i = ([R_i^N - Q_i]_+ + ε)^α` from ``q_values`` (required; the TD
        errors are checked, not used)."""
        if q_values is None:
            self._positions(indices, td_errors)  # bad indices first: they are named
            raise InputError(
                "gsil replay needs q_values in update (pass learner.last_q_values): its "
                "priority compares the return with Q(s, a)"
            )
        super().update(indices, td_errors, q_values=q_values)

    def _initial_priorities(self) -> NDArray[np.float64]:
        self._returns = _split_returns(self._transitions, self._rows, self.gamma, self.horizon)
        if self.initial == "max":
            return np.full(len(self), self._max_priority)
        gap = np.maximum(self._returns, 0.0)
        result: NDArray[np.float64] = (gap + self.config.epsilon) ** self.config.alpha
        return result

    def _new_priorities(
        self,
        positions: NDArray[np.int64],
        td_errors: NDArray[np.float64],
        q_values: NDArray[np.float64] | None,
    ) -> NDArray[np.float64]:
        assert q_values is not None  # checked in update
        gap = np.maximum(self._returns[positions] - q_values, 0.0)
        result: NDArray[np.float64] = (gap + self.config.epsilon) ** self.config.alpha
        return result


class RankReplay(Replay):
    """Rank-based prioritized replay on a metric computed once (the static strategies).

    .. math:: p_i = \\mathrm{rank}(i)^{-α}, \\qquad P(i) = p_i / \\sum_k p_k,
              \\qquad w_i = (\\min_{j ∈ batch} p_j / p_i)^{β}

    with rank 1 at the largest metric (:attr:`descending`) or at the smallest, ties
    sharing their ranks' mean :math:`r^{-α}` (:func:`~policies.replay.priorities.rank_priorities`).
    The priorities never change, so sampling needs no tree: their cumulative sum is
    computed once and a stratified batch is B ``np.searchsorted`` lookups in it
    (O(B log N)); :meth:`update` only checks its input. The state holds the metric (the
    priorities follow from it), so a resumed buffer samples identically even if refitting
    the metric's model would not give the same bits.
    """

    name: str = ""
    #: True: rank 1 = the largest metric; False: the smallest.
    descending: ClassVar[bool] = True

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        config: PERConfig | None = None,
    ) -> None:
        super().__init__(transitions, split, seed)
        self.config = _config_option(config)
        self.importance_sampling = True
        self._metric = np.zeros(len(self), dtype=np.float64)
        self._priorities = np.ones(len(self), dtype=np.float64)
        self._cumulative = np.cumsum(self._priorities)

    def _set_metric(self, metric: ArrayLike) -> None:
        values = np.array(metric, dtype=np.float64)
        if values.shape != (len(self),):
            raise InputError(
                f"{self.name} metric has shape {values.shape}: expected ({len(self)},)"
            )
        priorities = rank_priorities(values if self.descending else -values, self.config.alpha)
        values.setflags(write=False)
        self._metric = values
        self._priorities = priorities
        self._cumulative = np.cumsum(priorities)

    @property
    def metric(self) -> NDArray[np.float64]:
        """``(N,)`` the metric ranked, in the order of :attr:`indices` (read-only)."""
        return self._metric

    @property
    def ranks(self) -> NDArray[np.float64]:
        """``(N,)`` rank of each transition (1 = highest priority; ties at their mean rank)."""
        return ordinal_ranks(self._metric if self.descending else -self._metric)

    @property
    def priorities(self) -> NDArray[np.float64]:
        """``(N,)`` :math:`p_i = \\mathrm{rank}(i)^{-α}` (ties shared), a copy."""
        return self._priorities.copy()

    @property
    def beta(self) -> float:
        """β of the next :meth:`sample` call (``config.beta(samples)``)."""
        return self.config.beta(self._samples)

    def probabilities(self, indices: ArrayLike) -> NDArray[np.float64]:
        """:math:`P(i) = p_i / \\sum_k p_k` of transitions ``indices``."""
        index = np.asarray(indices)
        positions, _ = self._positions(index.ravel(), np.zeros(index.size))
        result: NDArray[np.float64] = (self._priorities[positions] / self._cumulative[-1]).reshape(
            index.shape
        )
        return result

    def state_dict(self) -> dict[str, Any]:
        """:meth:`Replay.state_dict` with ``config`` and ``metric`` (``bytes``, N float64)."""
        state = super().state_dict()
        state["config"] = dataclasses.asdict(self.config)
        state["metric"] = self._metric.astype("<f8").tobytes()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume, with the saved metric; the configuration must match."""
        common = self._check_state(state)
        try:
            config = PERConfig(**state["config"])
            metric = bytes_to_array(state["metric"])
        except InputError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"replay state is malformed ({exc!r})") from exc
        if config != self.config:
            raise InputError(
                f"replay state was saved with {config}, this buffer has {self.config}: "
                "resume with the same configuration"
            )
        if metric.shape != (len(self),) or np.isnan(metric).any():
            raise InputError(f"replay state holds a metric of shape {metric.shape}, or NaN")
        self._set_metric(metric)
        self._restore(*common)

    def _draw(self, batch_size: int) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        total = self._cumulative[-1]
        u = (np.arange(batch_size, dtype=np.float64) + self._rng.random(batch_size)) * (
            total / batch_size
        )
        positions = np.minimum(
            np.searchsorted(self._cumulative, u, side="right"), len(self) - 1
        ).astype(np.int64)
        p = self._priorities[positions]
        weights = (p.min() / p) ** self.beta if self.importance_sampling else np.ones_like(p)
        return positions, weights.astype(np.float32)


class NStepReturnReplay(RankReplay):
    """Rank of the N-step return, the largest first (``nstep``):

    .. math:: R_i^N = \\sum_{t=0}^{N-1} γ^t r_{i+t}, \\qquad p_i = \\mathrm{rank}(R_i^N)^{-α}

    (reward units; truncated at the end of the operating day, no bootstrap;
    :func:`~policies.replay.priorities.nstep_returns`), computed once at construction in N
    vectorised passes. Under Π1 / Π2 the largest returns are those of the cheapest
    stretches (pumps idle, or the most efficient pump) and of the water-quality bonus.

    Parameters
    ----------
    transitions, split, seed, config
        As for :class:`RankReplay`.
    gamma
        γ in [0, 1]: pass the learner's (0.99).
    horizon
        N ≥ 1 (20).
    """

    name: str = "nstep"
    descending: ClassVar[bool] = True

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        config: PERConfig | None = None,
        *,
        gamma: float = 0.99,
        horizon: int = 20,
    ) -> None:
        super().__init__(transitions, split, seed, config)
        self.gamma = _float_option(gamma, "gamma", 0.0, 1.0)
        self.horizon = _int_option(horizon, "horizon")
        self._set_metric(_split_returns(transitions, self._rows, self.gamma, self.horizon))

    @property
    def options(self) -> dict[str, Any]:
        """``gamma``, ``horizon``."""
        return {"gamma": self.gamma, "horizon": self.horizon}


class PseudoCountReplay(RankReplay):
    """Rank of the SimHash pseudo-count, the rarest state first (``pseudocount``):

    .. math:: φ(s) = \\operatorname{sgn}(A\\,(g(s) - \\bar g)) ∈ \\{0,1\\}^k, \\qquad
              c_i = \\#\\{j : φ(s_j) = φ(s_i)\\}, \\qquad p_i = \\mathrm{rank}(c_i)^{-α}

    with rank 1 at the smallest count (Tang et al. 2017, "#Exploration", SimHash),
    counted over the split's transitions (dimensionless, a number of transitions). g(s) is
    the **last observation** of :math:`s_t` by default (``state="last"``: the 10 features
    of the current step; the stack's three earlier steps are nearly the same minute-old
    state and would only add noise to the cells) or the flattened stack (``"stack"``);
    :math:`\\bar g` its mean over the split (hyperplanes through the data's centre);
    A is k × D standard normal, drawn from the buffer's seed.

    The code length k (``bits=None``): the candidate (``bit_candidates``, 2, 4, …, 32)
    whose counts spread the most between common and rare states, the ratio of the 90 % to
    the 10 % quantile of :math:`c_i` over the transitions (``count_quantiles``,
    :func:`~policies.replay.priorities.choose_bits`; interpretation of the study's "k
    chosen from the quantiles of the counts": too few bits make all counts large and
    alike, too many make them all 1, both ratio 1). The k chosen is :attr:`bits`, the
    quantiles of every candidate :attr:`bit_table`. Give ``bits`` to fix k.
    """

    name: str = "pseudocount"
    descending: ClassVar[bool] = False
    STATES: ClassVar[tuple[str, ...]] = INPUTS

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        config: PERConfig | None = None,
        *,
        bits: int | None = None,
        bit_candidates: Sequence[int] = tuple(range(2, 33, 2)),
        count_quantiles: tuple[float, float] = (0.1, 0.9),
        state: str = "last",
    ) -> None:
        super().__init__(transitions, split, seed, config)
        self.state = _choice_option(state, "state", self.STATES)
        if isinstance(bit_candidates, str | bytes) or not isinstance(bit_candidates, Sequence):
            raise InputError(f"replay option bit_candidates {bit_candidates!r}: give integers")
        candidates = [_int_option(k, "bit_candidates") for k in bit_candidates]
        if not candidates or max(candidates) > MAX_BITS:
            raise InputError(
                f"replay option bit_candidates {list(bit_candidates)}: give 1 … {MAX_BITS}"
            )
        if not (isinstance(count_quantiles, Sequence) and len(count_quantiles) == 2):
            raise InputError(f"replay option count_quantiles {count_quantiles!r}: give (lo, hi)")
        low = _float_option(count_quantiles[0], "count_quantiles", 0.0, 1.0)
        high = _float_option(count_quantiles[1], "count_quantiles", 0.0, 1.0)
        if not low < high:
            raise InputError(f"replay option count_quantiles {count_quantiles!r}: need lo < hi")
        given = None if bits is None else _int_option(bits, "bits")
        if given is not None and given > MAX_BITS:
            raise InputError(f"replay option bits {given}: give 1 … {MAX_BITS}")
        self.bit_candidates = sorted(set(candidates))
        self.count_quantiles = (low, high)
        self._given_bits = given
        features = _state_features(transitions, self._rows, self.state)
        rng = np.random.default_rng([self._seed, 0xC0DE])
        code = simhash_bits(features, given or max(self.bit_candidates), rng)
        if given is None:
            self.bits, self.bit_table = choose_bits(code, self.bit_candidates, (low, high))
        else:
            self.bits, self.bit_table = given, {}
        self._set_metric(code_counts(code, self.bits).astype(np.float64))

    @property
    def options(self) -> dict[str, Any]:
        """``bits`` (as given), ``bit_candidates``, ``count_quantiles``, ``state``."""
        return {
            "bits": self._given_bits,
            "bit_candidates": list(self.bit_candidates),
            "count_quantiles": list(self.count_quantiles),
            "state": self.state,
        }


class UncertaintyReplay(RankReplay):
    """Rank of the inverse disagreement of a dynamics ensemble (``uncertainty``):

    .. math:: σ_i = \\Big\\lVert \\operatorname{std}_{m=1…7}\\, μ_m(s_i, a_i) \\Big\\rVert_2,
              \\qquad p_i = \\mathrm{rank}(σ_i^{-1})^{-α}

    with :math:`μ_m` the mean next observation predicted by member m of an ensemble of 7
    probabilistic MLPs (Gaussian mean and log-variance, Gaussian NLL;
    :class:`~policies.replay.models.DynamicsConfig`), fitted briefly on the split at
    construction; :math:`σ_i` in standard deviations of the one-step change of each
    feature (:func:`~policies.replay.models.ensemble_disagreement`).

    **Direction.** The issue ranks :math:`σ_i^{-1}`, and rank 1 is the largest value (as
    for every metric here), so rank 1 is the *smallest* σ: the transitions the models agree
    on, the well-covered, in-distribution ones, are replayed most; the ones they disagree
    on (rare or noisy dynamics) least. That is the conservative reading suited to batch RL
    (the opposite of exploration bonuses); ``pseudocount`` is the strategy that favours
    the rare.

    The models read the last observation of :math:`s_t` and the one-hot action
    (``dynamics.inputs="stack"``: the flattened stack) and predict the change of the last
    observation from :math:`s_t` to :math:`s_{t+1}`; the last step of each day (whose
    :math:`s_{t+1}` is a stand-in) is not fitted on, but scored.
    """

    name: str = "uncertainty"
    descending: ClassVar[bool] = False  # rank 1 = the smallest σ = the largest 1/σ

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        config: PERConfig | None = None,
        *,
        dynamics: DynamicsConfig | Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(transitions, split, seed, config)
        self.dynamics: DynamicsConfig = _dataclass_option(dynamics, DynamicsConfig, "dynamics")
        rows = self._rows
        t = transitions
        n_actions = t.problem_config.n_actions
        actions = t.action[rows]
        if actions.size and (actions.min() < 0 or actions.max() >= n_actions):
            raise InputError(f"transitions hold actions outside 0 … {n_actions - 1}")
        state = _state_features(t, rows, self.dynamics.inputs)
        inputs = np.concatenate(
            (state, np.eye(n_actions, dtype=np.float32)[actions]), axis=1
        ).astype(np.float32)
        targets = (
            t.observations[t.next_stack_index[rows, -1]] - t.observations[t.stack_index[rows, -1]]
        )
        sigma = ensemble_disagreement(inputs, targets, ~t.done[rows], self.dynamics, self._seed)
        self._set_metric(sigma)

    @property
    def options(self) -> dict[str, Any]:
        """``dynamics`` (its fields)."""
        return {"dynamics": dataclasses.asdict(self.dynamics)}


class LikelihoodReplay(RankReplay):
    """Rank of the behaviour log-likelihood, the most typical action first (``likelihood``):

    .. math:: p_i = \\mathrm{rank}(\\log μ(a_i|s_i))^{-α}

    (natural log; rank 1 = the largest log μ). μ is ``behaviour_log_prob(obs (B, 4, 10),
    actions (B,)) -> (B,)`` when given (e.g. a fitted BC learner:
    ``log_prob_of_actions(bc.q_values)``, :func:`~policies.replay.models.log_prob_of_actions`),
    called on chunks of 65,536 transitions; otherwise a gradient-boosted classifier of the
    action from the last observation, fitted at construction on (a sample of) the split
    (:class:`~policies.replay.models.BehaviourConfig`). Its probabilities come in few
    distinct values (leaves), so ties are common and share their ranks.
    """

    name: str = "likelihood"
    descending: ClassVar[bool] = True

    def __init__(
        self,
        transitions: Transitions,
        split: str | None = "train",
        seed: int = 0,
        config: PERConfig | None = None,
        *,
        behaviour_log_prob: BehaviourLogProb | None = None,
        behaviour: BehaviourConfig | Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(transitions, split, seed, config)
        if behaviour_log_prob is not None and not callable(behaviour_log_prob):
            raise InputError(
                f"replay option behaviour_log_prob {behaviour_log_prob!r}: give a callable "
                "(obs, actions) -> log-probabilities"
            )
        if behaviour_log_prob is not None and behaviour is not None:
            raise InputError(
                "replay option behaviour configures the default model: give it or "
                "behaviour_log_prob, not both"
            )
        self.behaviour: BehaviourConfig | None = (
            None
            if behaviour_log_prob is not None
            else _dataclass_option(behaviour, BehaviourConfig, "behaviour")
        )
        rows = self._rows
        actions = transitions.action[rows].astype(np.int64)
        if behaviour_log_prob is None:
            assert self.behaviour is not None
            features = _state_features(transitions, rows, "last")
            log_prob = fit_behaviour_log_prob(features, actions, self.behaviour, self._seed)
        else:
            log_prob = np.empty(len(rows), dtype=np.float64)
            for start in range(0, len(rows), _CHUNK):
                chunk = rows[start : start + _CHUNK]
                values = np.asarray(
                    behaviour_log_prob(transitions.obs(chunk), actions[start : start + _CHUNK]),
                    dtype=np.float64,
                )
                if values.shape != chunk.shape or np.isnan(values).any():
                    raise InputError(
                        f"replay option behaviour_log_prob returned shape {values.shape} "
                        f"(or NaN) for {chunk.size} transitions: expected ({chunk.size},) "
                        "log-probabilities"
                    )
                log_prob[start : start + _CHUNK] = values
        self._callable = behaviour_log_prob is not None
        self._set_metric(log_prob)

    @property
    def options(self) -> dict[str, Any]:
        """``behaviour_log_prob`` (``"given"`` or None) and ``behaviour`` (its fields)."""
        return {
            "behaviour_log_prob": "given" if self._callable else None,
            "behaviour": None if self.behaviour is None else dataclasses.asdict(self.behaviour),
        }
