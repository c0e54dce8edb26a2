"""SIMIL (docs/training.md): imitate the operators with k nearest neighbours, reward
familiar states.

The SIMIL paper's Algorithm 1, lines 1–8, and what it needs:

1. **Demonstrations.** The operators' logged states of the train split, every n-th minute
   of the day (``subsample_minutes``, 10 by default: consecutive minutes are near
   duplicates, so without subsampling the k nearest neighbours of a state come from one
   or two days), each described by

   .. math:: φ(s) = ⟨h, q, τ, m⟩ ∈ [0, 1]^4,

   the tank level h, the consumption q, the time of day τ and the month m of the state's
   latest observation, min–max normalised exactly as in the POMDP
   (:func:`simulator.problem.normalise`: the same bounds, the same float32 numbers the
   policy sees). Time of day and month are not wrapped around (23:59 is far from 00:00),
   as in the POMDP's observation.
2. **k-NN imitation policy** :math:`π_{kNN}`: the k demonstrations nearest to φ(s) in
   the Manhattan (L1) distance :math:`d(x, y) = \\sum_j |x_j - y_j|` (scikit-learn
   :class:`~sklearn.neighbors.KDTree`), each voting for its logged action; the most
   frequent action wins. **Ties** (two actions with as many votes) go to the tied action
   whose nearest voter is the closer one; the neighbours are ordered by (distance,
   demonstration index), so equal distances are settled by the demonstrations' time
   order and the policy is deterministic.
3. **k** is chosen by :func:`select_k`: for each candidate k the k-NN policy (built from
   the other training days) is rolled through the vectorised simulator
   (:class:`~simulator.env.PumpSchedulingVectorEnv`) on held-out training days from
   their recorded 00:00 level with their recorded demand, and the candidate whose tank
   level trajectories lie closest to the recorded ones wins:

   .. math:: D(k) = \\frac{1}{|V|} \\sum_{d \\in V} \\frac{1}{T - 1} \\sum_{t=1}^{T-1}
             |h^{sim}_{d,k}(t) - h^{rec}_d(t)| \\quad (m),

   with V the held-out days and h(t) the step-start levels (t = 0 is the shared start).
4. **Density bonus** :math:`η(s) ∈ [0, 1]` (:class:`DensityBonus`): a Gaussian kernel
   density estimate (scikit-learn :class:`~sklearn.neighbors.KernelDensity`) of φ over
   the demonstrations, each feature divided by its standard deviation σ_j over them, with
   the bandwidth of **Scott's rule** in those units, :math:`h = n^{-1/(d+4)}` (d = 4;
   n the KDE's points, at most ``kde_max_points`` demonstrations evenly spaced in time;
   i.e. :math:`h_j = σ_j\\, n^{-1/8}` per feature), normalised over the demonstrations
   by the min–max of the log-density :math:`\\log \\hat p` at the KDE's points:

   .. math:: η(s) = \\operatorname{clip}\\left(\\frac{\\log \\hat p(φ(s)) - L_{\\min}}
             {L_{\\max} - L_{\\min}}, 0, 1\\right),

   so that the sparsest demonstration has η = 0, the densest 1, and ρ means the same
   whatever the data.
5. **Transitions** (:func:`collect_transitions`): the k-NN policy plays every training
   day in the vectorised simulator; each step's reward is augmented with the bonus of the
   state the step leads to,

   .. math:: r'_t = r_t + ρ\\, η(s_{t+1}), \\qquad ρ ∈ \\{0, 1, 5\\} \\text{ (1 by default)},

   (interpretation: η of the state reached, so that the bonus depends on the action; at a
   day's last step :math:`s_{t+1}` is the stand-in of the transitions, the last state
   again). REM then learns from these transitions only (``pumpsched train --algo
   simil-rem``, :mod:`policies.training`): every action it is trained on is one the
   k-NN policy took.

:class:`SimilPolicy` holds the demonstrations, the tree and the bonus; it acts like a
learner (``act(obs_batch) -> actions``), lists the nearest historical situations of a
state (:meth:`SimilPolicy.nearest`, for the REST API) and is saved as one ``.npz`` of
plain arrays with its configuration as JSON (:meth:`SimilPolicy.save`; no pickle). The
tree and the KDE are rebuilt on loading (deterministic, ~0.1 s for a year).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray
from sklearn.neighbors import KDTree, KernelDensity  # type: ignore[import-untyped]

from policies.choices import DEFAULT_K_CANDIDATES, SUBSAMPLE_MINUTES
from simulator.dataset import SPLITS, Dataset, action_indices
from simulator.env import DayEpisodes, EnvConfig, PumpSchedulingVectorEnv
from simulator.errors import InputError, known_fields
from simulator.files import write_atomically
from simulator.problem import ProblemConfig, normalise, stack_index
from simulator.rewards import RewardConfig, check_kind
from simulator.transitions import Transitions

__all__ = [
    "DEFAULT_K_CANDIDATES",
    "PHI_FEATURES",
    "ROLLOUTS_FORMAT",
    "SIMIL_FORMAT",
    "SIMIL_VERSION",
    "Demonstrations",
    "DensityBonus",
    "KSelection",
    "Progress",
    "SimilConfig",
    "SimilPolicy",
    "SimilRollouts",
    "Situation",
    "augment_rewards",
    "collect_transitions",
    "phi_columns",
    "select_k",
    "spread_days",
    "validation_days",
]

SIMIL_FORMAT = "pumpsched-simil"
SIMIL_VERSION = 1
ROLLOUTS_FORMAT = "pumpsched-simil-rollouts"

#: The features of φ(s), names of :attr:`simulator.problem.ProblemConfig.feature_names`.
PHI_FEATURES: tuple[str, ...] = ("tank_level", "demand", "time_of_day", "month")


#: A progress callback: ``(done, total)`` in the unit of the call (steps, rows).
Progress = Callable[[int, int], object]

_NS_PER_MINUTE = 60_000_000_000
_DAY_NS = 1440 * _NS_PER_MINUTE
_ARRAYS = ("timestamp_ns", "tank_level_m", "demand_m3h", "action")
_TRANSITION_ARRAYS = (
    "observations",
    "stack_index",
    "next_stack_index",
    "action",
    "reward",
    "done",
    "day",
    "split",
)


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise InputError(f"SIMIL {name} is {value!r}: it must be a positive integer")
    return int(value)


@dataclass(frozen=True)
class SimilConfig:
    """The k-NN policy and its density bonus (defaults: the project's choices, see the module).

    Parameters
    ----------
    k
        Neighbours that vote (≥ 1); :func:`select_k` picks it from candidates.
    subsample_minutes
        Keep the demonstrations whose minute of the day is a multiple of this (1–1,440
        min; 10 → 144 per day, 52,560 a year).
    leaf_size
        Leaf size of the KD-tree (20: the fastest for 1,440 queries on a year, measured in
        ``benchmarks/bench_simil.py``).
    kde_max_points
        At most this many demonstrations, evenly spaced in time, make the KDE (5,000: a
        year at 10 min gives every 11th, 4,778 points, one per 110 min, against a
        Scott bandwidth of ≈ 140 min in time of day). A query costs about linear time in
        the points (≈ 70 µs at 4,400, ≈ 110 µs at 8,800 on this machine), and η is
        evaluated once per collected transition, 525,600 times for a year.
    kde_rtol
        Relative tolerance of scikit-learn's tree KDE (1e-3: log-density within 1e-3).
    scale_floor
        Smallest σ_j (in normalised units) a feature is divided by before the KDE: a
        feature constant over the demonstrations (one month of data) gets this width.
    """

    k: int = 5
    subsample_minutes: int = SUBSAMPLE_MINUTES
    leaf_size: int = 20
    kde_max_points: int = 5_000
    kde_rtol: float = 1e-3
    scale_floor: float = 0.01

    def __post_init__(self) -> None:
        for name in ("k", "subsample_minutes", "leaf_size", "kde_max_points"):
            _positive_int(name, getattr(self, name))
        if self.subsample_minutes > 1440:
            raise InputError(
                f"SIMIL subsample_minutes is {self.subsample_minutes}: at most 1440 (one a day)"
            )
        for name in ("kde_rtol", "scale_floor"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise InputError(f"SIMIL {name} is {value!r}: it must be a finite number >= 0")
        if not self.scale_floor > 0:
            raise InputError(f"SIMIL scale_floor is {self.scale_floor!r}: it must be > 0")

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON) of the configuration."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SimilConfig:
        """The configuration written by :meth:`to_dict`; unknown keys are an InputError."""
        return cls(**known_fields(cls, data, "SIMIL configuration"))


def phi_columns(problem: ProblemConfig) -> tuple[int, ...]:
    """Columns of :data:`PHI_FEATURES` in an observation of ``problem``."""
    names = problem.feature_names
    return tuple(names.index(name) for name in PHI_FEATURES)


def _minute_of_day(ns: NDArray[np.int64]) -> NDArray[np.int64]:
    result: NDArray[np.int64] = (ns % _DAY_NS) // _NS_PER_MINUTE
    return result


def _month(ns: NDArray[np.int64]) -> NDArray[np.int64]:
    months = ns.astype("datetime64[ns]").astype("datetime64[M]").astype(np.int64)
    result: NDArray[np.int64] = months % 12 + 1
    return result


# ---------------------------------------------------------------------- demonstrations
@dataclass(frozen=True, eq=False)
class Demonstrations:
    """Logged states and actions the k-NN policy imitates (M rows, in time order).

    Attributes
    ----------
    timestamp_ns
        ``(M,)`` int64 step starts, ns since 1970 (naive plant time).
    tank_level_m
        ``(M,)`` logged tank level at the step start (m).
    demand_m3h
        ``(M,)`` logged consumption of the step (m³/h).
    action
        ``(M,)`` int64 the operators' action index (0 = NOP).
    """

    timestamp_ns: NDArray[np.int64]
    tank_level_m: NDArray[np.float64]
    demand_m3h: NDArray[np.float64]
    action: NDArray[np.int64]

    def __post_init__(self) -> None:
        n = len(self.action)
        if n == 0:
            raise InputError(
                "demonstrations: none (an empty split, or a subsample that keeps none)"
            )
        for name in _ARRAYS:
            array = np.asarray(getattr(self, name))
            if array.shape != (n,):
                raise InputError(f"demonstrations {name} has shape {array.shape}: expected ({n},)")
        for name in ("tank_level_m", "demand_m3h"):
            if not np.isfinite(getattr(self, name)).all():
                raise InputError(f"demonstrations {name}: every value must be finite")
        if (self.action < 0).any():
            raise InputError("demonstrations action: indices must be >= 0")

    @classmethod
    def from_arrays(
        cls,
        timestamps: ArrayLike,
        tank_level_m: ArrayLike,
        demand_m3h: ArrayLike,
        action: ArrayLike,
    ) -> Demonstrations:
        """Demonstrations from plain arrays (timestamps: anything :class:`pandas.DatetimeIndex`
        reads, naive)."""
        try:
            times = pd.DatetimeIndex(np.asarray(timestamps))
        except (TypeError, ValueError) as exc:
            raise InputError(f"demonstrations timestamps are not date-times ({exc})") from exc
        if times.tz is not None or times.hasnans:
            raise InputError("demonstrations timestamps must be naive and without NaT")
        actions = np.asarray(action)
        if actions.size and not np.issubdtype(actions.dtype, np.integer):
            raise InputError(f"demonstrations action must be integers, not {actions.dtype}")
        return cls(
            timestamp_ns=np.asarray(times.as_unit("ns").asi8, dtype=np.int64),
            tank_level_m=np.asarray(tank_level_m, dtype=np.float64),
            demand_m3h=np.asarray(demand_m3h, dtype=np.float64),
            action=actions.astype(np.int64),
        )

    @classmethod
    def from_frame(
        cls,
        frame: pd.DataFrame,
        actions: Sequence[str],
        split: str | None = "train",
        subsample_minutes: int = SUBSAMPLE_MINUTES,
    ) -> Demonstrations:
        """The rows of ``split`` of a data-set frame whose minute of the day is a multiple of
        ``subsample_minutes`` (00:00, 00:10, … for 10)."""
        step = _positive_int("subsample_minutes", subsample_minutes)
        if split is not None and split not in SPLITS:
            raise InputError(f"unknown split {split!r}: expected one of {', '.join(SPLITS)}")
        ns = np.asarray(pd.DatetimeIndex(frame["timestamp"]).as_unit("ns").asi8, dtype=np.int64)
        keep = _minute_of_day(ns) % step == 0
        if split is not None:
            keep &= frame["split"].to_numpy() == split
        rows = np.flatnonzero(keep)
        return cls(
            timestamp_ns=ns[rows],
            tank_level_m=frame["tank_level_m"].to_numpy(dtype=np.float64)[rows],
            demand_m3h=frame["demand_m3h"].to_numpy(dtype=np.float64)[rows],
            action=action_indices(frame["pump"].iloc[rows], actions),
        )

    @classmethod
    def from_dataset(
        cls,
        dataset: Dataset,
        split: str | None = "train",
        subsample_minutes: int = SUBSAMPLE_MINUTES,
        problem: ProblemConfig | None = None,
    ) -> Demonstrations:
        """:meth:`from_frame` of a data set, with the actions of ``problem``."""
        actions = (problem or ProblemConfig()).actions
        return cls.from_frame(dataset.frame, actions, split, subsample_minutes)

    def __len__(self) -> int:
        return len(self.action)

    @property
    def day(self) -> NDArray[np.int64]:
        """``(M,)`` operating day, days since 1970-01-01."""
        result: NDArray[np.int64] = self.timestamp_ns // _DAY_NS
        return result

    @property
    def minute_of_day(self) -> NDArray[np.int64]:
        """``(M,)`` minute of the day of the step start (0–1439)."""
        return _minute_of_day(self.timestamp_ns)

    @property
    def month(self) -> NDArray[np.int64]:
        """``(M,)`` month of the step start (1–12)."""
        return _month(self.timestamp_ns)

    def phi(self, problem: ProblemConfig) -> NDArray[np.float32]:
        """``(M, 4)`` float32 φ, normalised by ``problem`` exactly as the observations are."""
        names = problem.feature_names
        raw = np.zeros((len(self), problem.n_features), dtype=np.float64)
        raw[:, names.index("tank_level")] = self.tank_level_m
        raw[:, names.index("demand")] = self.demand_m3h
        raw[:, names.index("time_of_day")] = self.minute_of_day
        raw[:, names.index("month")] = self.month
        full = normalise(raw, problem)
        result: NDArray[np.float32] = np.ascontiguousarray(full[:, list(phi_columns(problem))])
        return result

    def select(self, rows: ArrayLike | slice) -> Demonstrations:
        """The demonstrations at ``rows`` (indices, a boolean mask or a slice)."""
        index = rows if isinstance(rows, slice) else np.asarray(rows)
        return Demonstrations(
            self.timestamp_ns[index],
            self.tank_level_m[index],
            self.demand_m3h[index],
            self.action[index],
        )

    def without_days(self, days: ArrayLike) -> Demonstrations:
        """The demonstrations of every operating day but ``days`` (days since 1970-01-01)."""
        return self.select(~np.isin(self.day, np.asarray(days, dtype=np.int64)))


# ---------------------------------------------------------------------- density bonus
class DensityBonus:
    """η(s): the min–max normalised Gaussian-KDE log-density of φ (see the module notes).

    Parameters
    ----------
    points
        ``(n, 4)`` φ of the KDE's demonstrations (normalised units).
    scale
        ``(4,)`` σ_j the features are divided by.
    bandwidth
        Kernel width in the scaled units (Scott: :math:`n^{-1/8}`).
    log_density_bounds
        :math:`(L_{\\min}, L_{\\max})`, the log-density's range over the KDE's points.
    rtol
        Relative tolerance of the tree KDE.

    Build one with :meth:`fit`.
    """

    def __init__(
        self,
        points: NDArray[np.floating[Any]],
        scale: ArrayLike,
        bandwidth: float,
        log_density_bounds: tuple[float, float],
        rtol: float = 1e-3,
    ) -> None:
        self.scale = np.asarray(scale, dtype=np.float64)
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != len(PHI_FEATURES) or len(pts) == 0:
            raise InputError(f"density points have shape {pts.shape}: expected (n, 4), n >= 1")
        if self.scale.shape != (len(PHI_FEATURES),) or not (self.scale > 0).all():
            raise InputError(f"density scale {self.scale.tolist()}: expected 4 values > 0")
        if not (math.isfinite(bandwidth) and bandwidth > 0):
            raise InputError(f"density bandwidth {bandwidth!r}: it must be > 0")
        self.bandwidth = float(bandwidth)
        self.rtol = float(rtol)
        self.points = len(pts)
        self.log_density_bounds = (float(log_density_bounds[0]), float(log_density_bounds[1]))
        self._kde = KernelDensity(kernel="gaussian", bandwidth=self.bandwidth, rtol=self.rtol)
        self._kde.fit(pts / self.scale)

    @staticmethod
    def stride(n_demonstrations: int, max_points: int) -> int:
        """Every how many demonstrations one goes into the KDE: ⌈M / max_points⌉."""
        return max(1, -(-n_demonstrations // max_points))

    @classmethod
    def fit(cls, phi: NDArray[np.floating[Any]], config: SimilConfig | None = None) -> DensityBonus:
        """Fit on the demonstrations' φ ``(M, 4)``: every :meth:`stride`-th row, σ_j-scaled,
        Scott's bandwidth, and the log-density bounds over those points."""
        config = config or SimilConfig()
        pts = np.asarray(phi, dtype=np.float64)[:: cls.stride(len(phi), config.kde_max_points)]
        scale = np.maximum(pts.std(axis=0), config.scale_floor)
        scott = KernelDensity(kernel="gaussian", bandwidth="scott").fit(pts / scale).bandwidth_
        bonus = cls(pts, scale, float(scott), (0.0, 1.0), config.kde_rtol)
        log_p = bonus.log_density(pts)
        bonus.log_density_bounds = (float(log_p.min()), float(log_p.max()))
        return bonus

    def log_density(self, phi: ArrayLike) -> NDArray[np.float64]:
        """:math:`\\log \\hat p(φ)` (B,) of φ ``(B, 4)``, in the scaled units' measure."""
        x = np.asarray(phi, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(PHI_FEATURES):
            raise InputError(f"φ has shape {x.shape}: expected (B, {len(PHI_FEATURES)})")
        if len(x) == 0:
            return np.zeros(0)
        result: NDArray[np.float64] = self._kde.score_samples(x / self.scale)
        return result

    def eta(self, phi: ArrayLike) -> NDArray[np.float64]:
        """η (B,) in [0, 1] of φ ``(B, 4)``: the clipped min–max of the log-density."""
        low, high = self.log_density_bounds
        span = high - low if high > low else 1.0
        result: NDArray[np.float64] = np.clip((self.log_density(phi) - low) / span, 0.0, 1.0)
        return result

    def parameters(self) -> dict[str, Any]:
        """Plain data that, with the demonstrations, rebuilds this bonus."""
        return {
            "scale": self.scale.tolist(),
            "bandwidth": self.bandwidth,
            "log_density_bounds": list(self.log_density_bounds),
            "rtol": self.rtol,
            "points": self.points,
            "bandwidth_rule": "scott",
        }


# ---------------------------------------------------------------------- the policy
@dataclass(frozen=True)
class Situation:
    """One historical situation near a state: what the operators saw and did then.

    ``distance`` is the Manhattan distance between the two φ (normalised units, 0–4).
    """

    timestamp: str
    tank_level_m: float
    demand_m3h: float
    time_of_day: str
    month: int
    action: str
    distance: float

    def as_dict(self) -> dict[str, Any]:
        """Plain data (JSON)."""
        return asdict(self)


class SimilPolicy:
    """The k-NN imitation policy π_kNN and its density bonus η (see the module notes).

    Parameters
    ----------
    demonstrations
        What to imitate (their actions must be actions of ``problem``).
    config
        k, the tree and the bonus (default :class:`SimilConfig`).
    problem
        The POMDP whose observations the policy reads (its normalisation bounds).
    density
        A ready bonus (from :meth:`load`); fitted on the demonstrations if None, unless
        ``fit_density`` is False (a policy that only acts: :attr:`density` then raises).
    meta
        JSON data kept with the policy (data set hash, k table …).

    Examples
    --------
    >>> policy = SimilPolicy(Demonstrations.from_dataset(dataset))  # doctest: +SKIP
    >>> actions = policy.act(obs_batch)          # (B, 4, 10) -> (B,) int64
    >>> policy.nearest(obs_batch[:1], n=5)[0]    # five Situation of the record
    """

    def __init__(
        self,
        demonstrations: Demonstrations,
        config: SimilConfig | None = None,
        problem: ProblemConfig | None = None,
        *,
        density: DensityBonus | None = None,
        fit_density: bool = True,
        meta: Mapping[str, Any] | None = None,
    ) -> None:
        self.config = config or SimilConfig()
        self.problem = problem or ProblemConfig()
        if int(demonstrations.action.max()) >= self.problem.n_actions:
            raise InputError(
                f"demonstrations hold action {int(demonstrations.action.max())}; the problem "
                f"has {self.problem.n_actions} actions"
            )
        if self.config.k > len(demonstrations):
            raise InputError(
                f"SIMIL k is {self.config.k}, but there are only {len(demonstrations)} "
                "demonstrations"
            )
        self.demonstrations = demonstrations
        self._columns = list(phi_columns(self.problem))
        self._phi = demonstrations.phi(self.problem)
        self._tree = KDTree(
            self._phi.astype(np.float64), leaf_size=self.config.leaf_size, metric="manhattan"
        )
        if density is None and fit_density:
            density = DensityBonus.fit(self._phi, self.config)
        self._density = density
        self.meta: dict[str, Any] = json.loads(json.dumps(dict(meta or {})))

    def __len__(self) -> int:
        return len(self.demonstrations)

    @property
    def k(self) -> int:
        """Neighbours that vote."""
        return self.config.k

    @property
    def density(self) -> DensityBonus:
        """The bonus η (InputError for a policy built with ``fit_density=False``)."""
        if self._density is None:
            raise InputError("this SIMIL policy was built without its density bonus")
        return self._density

    @property
    def demonstration_phi(self) -> NDArray[np.float32]:
        """``(M, 4)`` float32 φ of the demonstrations (read-only view)."""
        view = self._phi.view()
        view.flags.writeable = False
        return view

    # ------------------------------------------------------------------ φ of observations
    def phi(self, obs_batch: ArrayLike) -> NDArray[np.float32]:
        """φ ``(B, 4)`` of the latest observation of each stack ``(B, stack, n_features)``."""
        obs = np.asarray(obs_batch, dtype=np.float32)
        shape = (self.problem.stack, self.problem.n_features)
        if obs.ndim != 3 or obs.shape[1:] != shape:
            raise InputError(
                f"observations have shape {obs.shape}: expected (B, {shape[0]}, {shape[1]})"
            )
        result: NDArray[np.float32] = np.ascontiguousarray(obs[:, -1, self._columns])
        return result

    def _check_phi(self, phi: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(phi, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(PHI_FEATURES):
            raise InputError(f"φ has shape {x.shape}: expected (B, {len(PHI_FEATURES)})")
        if not np.isfinite(x).all():
            raise InputError("φ must be finite")
        return x

    # ------------------------------------------------------------------ neighbours, votes
    def neighbours(self, phi: ArrayLike, k: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """The k nearest demonstrations of each φ ``(B, 4)``: Manhattan distances and
        indices ``(B, k)``, ordered by (distance, index)."""
        x = self._check_phi(phi)
        k = _positive_int("k", k)
        if k > len(self):
            raise InputError(f"k = {k} neighbours of {len(self)} demonstrations")
        if len(x) == 0:
            return np.zeros((0, k)), np.zeros((0, k), dtype=np.int64)
        distance, index = self._tree.query(x, k=k)
        order = np.lexsort((index, distance))  # along each row: distance, then index
        return (
            np.take_along_axis(distance, order, axis=1),
            np.take_along_axis(index, order, axis=1).astype(np.int64),
        )

    def vote(self, neighbour_actions: NDArray[np.int64], k: ArrayLike) -> NDArray[np.int64]:
        """The majority action of the first ``k`` (scalar or per row) of ordered neighbours.

        ``neighbour_actions`` is ``(B, K)``, nearest first. The action with the most
        votes wins; among tied actions, the one whose first voter is nearest (smallest
        rank). ``score = votes · (K + 1) − first rank`` orders exactly that.
        """
        acts = np.asarray(neighbour_actions, dtype=np.int64)
        b, kmax = acts.shape
        k_rows = np.broadcast_to(np.asarray(k, dtype=np.int64), (b,))
        if (k_rows < 1).any() or (k_rows > kmax).any():
            raise InputError(f"vote: k must lie in 1..{kmax}")
        rank = np.arange(kmax)
        within = rank[None, :] < k_rows[:, None]
        hits = (acts[:, :, None] == np.arange(self.problem.n_actions)) & within[:, :, None]
        votes = hits.sum(axis=1)
        first = np.where(hits, rank[None, :, None], kmax).min(axis=1)
        result: NDArray[np.int64] = (votes * (kmax + 1) - first).argmax(axis=1).astype(np.int64)
        return result

    def act_phi(self, phi: ArrayLike, k: ArrayLike | None = None) -> NDArray[np.int64]:
        """π_kNN of φ ``(B, 4)`` with ``k`` neighbours (default :attr:`k`; one per row allowed)."""
        k_rows = np.asarray(self.k if k is None else k, dtype=np.int64)
        kmax = int(k_rows.max()) if k_rows.size else self.k
        _, index = self.neighbours(phi, kmax)
        return self.vote(self.demonstrations.action[index], k_rows)

    def act(self, obs_batch: ArrayLike) -> NDArray[np.int64]:
        """Actions ``(B,)`` int64 of observation stacks ``(B, stack, n_features)``."""
        return self.act_phi(self.phi(obs_batch))

    # ------------------------------------------------------------------ bonus
    def eta(self, obs_batch: ArrayLike) -> NDArray[np.float64]:
        """η ``(B,)`` in [0, 1] of the latest observation of each stack."""
        return self.density.eta(self.phi(obs_batch))

    # ------------------------------------------------------------------ explanations
    def nearest(self, obs_batch: ArrayLike, n: int = 5) -> list[list[Situation]]:
        """The ``n`` historical situations nearest to each state, nearest first."""
        distance, index = self.neighbours(self.phi(obs_batch), n)
        demos = self.demonstrations
        names = self.problem.actions
        result: list[list[Situation]] = []
        for row_d, row_i in zip(distance, index, strict=True):
            situations = []
            for d, i in zip(row_d.tolist(), row_i.tolist(), strict=True):
                stamp = pd.Timestamp(int(demos.timestamp_ns[i]), unit="ns")
                minute = int(demos.minute_of_day[i])
                situations.append(
                    Situation(
                        timestamp=stamp.isoformat(),
                        tank_level_m=float(demos.tank_level_m[i]),
                        demand_m3h=float(demos.demand_m3h[i]),
                        time_of_day=f"{minute // 60:02d}:{minute % 60:02d}",
                        month=int(demos.month[i]),
                        action=names[int(demos.action[i])],
                        distance=float(d),
                    )
                )
            result.append(situations)
        return result

    def with_k(self, k: int) -> SimilPolicy:
        """This policy with another k (the tree and the bonus are shared)."""
        clone = object.__new__(SimilPolicy)
        clone.__dict__.update(self.__dict__)
        config = SimilConfig.from_dict({**self.config.to_dict(), "k": k})
        if config.k > len(self):
            raise InputError(f"SIMIL k is {config.k}: only {len(self)} demonstrations")
        clone.config = config
        clone.meta = dict(self.meta)
        return clone

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path, meta: Mapping[str, Any] | None = None) -> Path:
        """Write the policy as one ``.npz`` atomically: the demonstrations as plain arrays and
        the configurations, the bonus's parameters and ``meta`` as JSON (no pickle)."""
        extra = {**self.meta, **dict(meta or {})}
        try:
            header = json.dumps(
                {
                    "format": SIMIL_FORMAT,
                    "version": SIMIL_VERSION,
                    "config": self.config.to_dict(),
                    "problem": self.problem.to_dict(),
                    "density": self.density.parameters(),
                    "meta": extra,
                }
            )
        except (TypeError, ValueError) as exc:
            raise InputError(f"SIMIL policy meta is not JSON data: {exc}") from exc
        arrays = {name: getattr(self.demonstrations, name) for name in _ARRAYS}

        def write(tmp: Path) -> None:
            with tmp.open("wb") as stream:
                np.savez(stream, meta=np.array(header), **arrays)

        return write_atomically(path, write)

    @classmethod
    def load(cls, path: str | Path) -> SimilPolicy:
        """The policy written by :meth:`save`; InputError for another or a broken file."""
        try:
            with np.load(Path(path), allow_pickle=False) as data:
                header = json.loads(str(data["meta"]))
                arrays = {name: data[name] for name in _ARRAYS}
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"{path}: not a readable SIMIL policy ({exc})") from exc
        if not isinstance(header, dict) or header.get("format") != SIMIL_FORMAT:
            raise InputError(f"{path}: not a pumpsched SIMIL policy")
        if header.get("version") != SIMIL_VERSION:
            raise InputError(
                f"{path}: SIMIL policy version {header.get('version')!r}, this pumpsched reads "
                f"version {SIMIL_VERSION}"
            )
        config = SimilConfig.from_dict(header["config"])
        problem = ProblemConfig.from_dict(header["problem"])
        demonstrations = Demonstrations(**arrays)
        phi = demonstrations.phi(problem)
        p = header["density"]
        stride = DensityBonus.stride(len(phi), config.kde_max_points)
        density = DensityBonus(
            phi[::stride], p["scale"], p["bandwidth"], tuple(p["log_density_bounds"]), p["rtol"]
        )
        return cls(demonstrations, config, problem, density=density, meta=header.get("meta"))


# ---------------------------------------------------------------------- choosing k
def spread_days(n_days: int, count: int) -> NDArray[np.int64]:
    """``count`` of ``n_days`` episode indices evenly spread over them, first and last
    included (all of them when ``count`` ≥ ``n_days``)."""
    if count >= n_days:
        return np.arange(n_days, dtype=np.int64)
    result: NDArray[np.int64] = np.unique(np.linspace(0, n_days - 1, count).round()).astype(
        np.int64
    )
    return result


def validation_days(n_days: int, count: int) -> NDArray[np.int64]:
    """``count`` episode indices of ``n_days`` evenly spread over them (first and last
    included), for :func:`select_k`; at most ``n_days − 1`` so that one day is left to
    imitate."""
    if n_days < 2:
        raise InputError(f"k selection needs at least 2 training days, the split has {n_days}")
    return spread_days(n_days, min(_positive_int("k_days", count), n_days - 1))


@dataclass(frozen=True)
class KSelection:
    """The outcome of :func:`select_k`.

    Attributes
    ----------
    candidates
        The k tried, in the order given.
    distance_m
        D(k) per candidate: mean absolute tank-level difference to the record (m).
    max_distance_m
        The largest per-day mean absolute difference of each candidate (m).
    days
        The held-out days (``YYYY-MM-DD``) rolled out.
    best_k
        The candidate of smallest D(k) (ties: the smaller k).
    """

    candidates: tuple[int, ...]
    distance_m: tuple[float, ...]
    max_distance_m: tuple[float, ...]
    days: tuple[str, ...]
    best_k: int = field(init=False)

    def __post_init__(self) -> None:
        pairs = sorted(zip(self.distance_m, self.candidates, strict=True))
        object.__setattr__(self, "best_k", int(pairs[0][1]))

    def table(self) -> list[dict[str, float | int]]:
        """One row per candidate: ``k``, ``distance_m``, ``max_distance_m``."""
        return [
            {"k": k, "distance_m": d, "max_distance_m": m}
            for k, d, m in zip(self.candidates, self.distance_m, self.max_distance_m, strict=True)
        ]

    def as_dict(self) -> dict[str, Any]:
        """Plain data (JSON): the table, the days and the chosen k."""
        return {"table": self.table(), "days": list(self.days), "best_k": self.best_k}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> KSelection:
        """The selection written by :meth:`as_dict`."""
        try:
            rows = list(data["table"])
            return cls(
                candidates=tuple(int(row["k"]) for row in rows),
                distance_m=tuple(float(row["distance_m"]) for row in rows),
                max_distance_m=tuple(float(row["max_distance_m"]) for row in rows),
                days=tuple(str(day) for day in data["days"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"k selection data is malformed ({exc!r})") from exc

    def format(self) -> str:
        """The k table as text (one line per candidate, the chosen one marked)."""
        lines = [
            f"k selection on {len(self.days)} held-out training days "
            "(mean |level − recorded level| per step, m):",
            "    k   mean m   worst day m",
        ]
        for k, d, m in zip(self.candidates, self.distance_m, self.max_distance_m, strict=True):
            mark = "  ← chosen" if k == self.best_k else ""
            lines.append(f"  {k:>3}   {d:6.3f}   {m:11.3f}{mark}")
        return "\n".join(lines)


def select_k(
    demonstrations: Demonstrations,
    dataset: Dataset,
    env_config: EnvConfig | None = None,
    *,
    candidates: Sequence[int] = DEFAULT_K_CANDIDATES,
    k_days: int = 28,
    config: SimilConfig | None = None,
    progress: Progress | None = None,
) -> KSelection:
    """Choose k by rolling the k-NN policy for every candidate through the simulator.

    ``k_days`` training days (episodes of ``env_config.split``, evenly spread) are held
    out; the policy imitates the demonstrations of the other days, so that a candidate is
    not rewarded for finding the very day it is replaying. All candidates × days run in
    one lockstep vector of episodes; one k-NN query of the largest k per step serves every
    candidate. Returns :class:`KSelection` (D(k) in m, see the module notes).

    ``progress(step, steps)`` is called every 60 simulated minutes.
    """
    env_config = env_config or EnvConfig()
    config = config or SimilConfig()
    ks = [_positive_int("k candidate", k) for k in candidates]
    if not ks or len(set(ks)) != len(ks):
        raise InputError(f"k candidates {list(candidates)!r}: give distinct positive integers")
    episodes = DayEpisodes(dataset.frame, env_config.split, env_config.problem)
    held_out = validation_days(len(episodes), k_days)
    dates = [episodes.dates[int(i)] for i in held_out]
    held_days = np.array([d.value // _DAY_NS for d in dates], dtype=np.int64)
    imitated = demonstrations.without_days(held_days)
    if max(ks) > len(imitated):
        raise InputError(
            f"k candidate {max(ks)} exceeds the {len(imitated)} demonstrations left after "
            f"holding out {len(held_out)} days"
        )
    policy = SimilPolicy(
        imitated,
        SimilConfig.from_dict({**config.to_dict(), "k": max(ks)}),
        env_config.problem,
        fit_density=False,
    )
    days = held_out.tolist() * len(ks)
    k_rows = np.repeat(np.asarray(ks, dtype=np.int64), len(held_out))
    env = PumpSchedulingVectorEnv(len(days), dataset, env_config)
    steps = env_config.problem.episode_steps
    recorded = dataset.frame["tank_level_m"].to_numpy(dtype=np.float64)
    starts = env.episodes.starts[np.asarray(days, dtype=np.int64)]
    total = np.zeros(len(days))
    try:
        obs, _ = env.reset(options={"days": days})
        for t in range(steps):
            actions = policy.act_phi(policy.phi(obs), k_rows)
            obs, _, _, _, infos = env.step(actions)
            if t < steps - 1:  # the level at the start of step t + 1, against the record's
                total += np.abs(infos["tank_level_m"] - recorded[starts + t + 1])
            if progress is not None and ((t + 1) % 60 == 0 or t + 1 == steps):
                progress(t + 1, steps)
    finally:
        env.close()
    per_day = (total / max(steps - 1, 1)).reshape(len(ks), len(held_out))
    return KSelection(
        candidates=tuple(ks),
        distance_m=tuple(float(v) for v in per_day.mean(axis=1)),
        max_distance_m=tuple(float(v) for v in per_day.max(axis=1)),
        days=tuple(str(d.date()) for d in dates),
    )


# ---------------------------------------------------------------------- transitions
def augment_rewards(reward: ArrayLike, eta: ArrayLike, rho: float) -> NDArray[np.float32]:
    """:math:`r' = r + ρ\\, η` (float64, then float32), ρ ≥ 0 finite (the paper: 0, 1, 5)."""
    if isinstance(rho, bool) or not isinstance(rho, int | float) or not math.isfinite(rho):
        raise InputError(f"rho is {rho!r}: it must be a finite number >= 0")
    if rho < 0:
        raise InputError(f"rho is {rho!r}: it must be >= 0 (a bonus, the paper uses 0, 1, 5)")
    r = np.asarray(reward, dtype=np.float64)
    e = np.asarray(eta, dtype=np.float64)
    if r.shape != e.shape:
        raise InputError(f"rewards {r.shape} and η {e.shape} differ in shape")
    result: NDArray[np.float32] = (r + float(rho) * e).astype(np.float32)
    return result


@dataclass(frozen=True, eq=False)
class SimilRollouts:
    """The transitions the k-NN policy made in the simulator (Algorithm 1, lines 1–8).

    Attributes
    ----------
    transitions
        :class:`~simulator.transitions.Transitions` whose ``reward`` is
        :math:`r' = r + ρ\\,η(s_{t+1})` and whose ``action`` is π_kNN's.
    env_reward
        ``(N,)`` float32 the environment's reward r (Π1 or Π2) before the bonus.
    eta
        ``(N,)`` float32 η(s_{t+1}) of each transition.
    rho
        ρ.
    """

    transitions: Transitions
    env_reward: NDArray[np.float32]
    eta: NDArray[np.float32]
    rho: float

    def summary(self) -> dict[str, Any]:
        """Plain figures: transitions, days, mean r, mean η, mean r′, action shares (%)."""
        t = self.transitions
        shares = np.bincount(t.action, minlength=t.problem_config.n_actions) / max(len(t), 1)
        return {
            "transitions": len(t),
            "days": int(t.done.sum()),
            "rho": self.rho,
            "mean_env_reward": float(self.env_reward.mean()),
            "mean_eta": float(self.eta.mean()),
            "mean_reward": float(t.reward.mean()),
            "action_shares_pct": {
                name: round(100.0 * float(s), 3)
                for name, s in zip(t.problem_config.actions, shares, strict=True)
            },
        }

    def with_rho(self, rho: float) -> SimilRollouts:
        """The same transitions with the bonus weighted by ``rho`` instead:
        :math:`r' = r + ρ\\,η(s_{t+1})` recomputed from the stored r and η."""
        reward = augment_rewards(self.env_reward, self.eta, rho)
        return replace(self, transitions=replace(self.transitions, reward=reward), rho=float(rho))

    def save(self, path: str | Path, meta: Mapping[str, Any] | None = None) -> Path:
        """Write one ``.npz`` (plain arrays, JSON header), atomically."""
        t = self.transitions
        header = json.dumps(
            {
                "format": ROLLOUTS_FORMAT,
                "version": SIMIL_VERSION,
                "kind": t.kind,
                "rho": self.rho,
                "dataset_sha256": t.dataset_sha256,
                "problem_config": t.problem_config.to_dict(),
                "reward_config": t.reward_config.to_dict(),
                "meta": dict(meta or {}),
            }
        )
        arrays = {name: getattr(t, name) for name in _TRANSITION_ARRAYS}

        def write(tmp: Path) -> None:
            with tmp.open("wb") as stream:
                np.savez(
                    stream,
                    meta=np.array(header),
                    env_reward=self.env_reward,
                    eta=self.eta,
                    **arrays,
                )

        return write_atomically(path, write)

    @classmethod
    def load(cls, path: str | Path) -> tuple[SimilRollouts, dict[str, Any]]:
        """The rollouts written by :meth:`save`, and their ``meta``."""
        try:
            with np.load(Path(path), allow_pickle=False) as data:
                header = json.loads(str(data["meta"]))
                arrays = {name: data[name] for name in _TRANSITION_ARRAYS}
                env_reward, eta = data["env_reward"], data["eta"]
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"{path}: not readable SIMIL rollouts ({exc})") from exc
        if header.get("format") != ROLLOUTS_FORMAT or header.get("version") != SIMIL_VERSION:
            raise InputError(f"{path}: not pumpsched SIMIL rollouts of version {SIMIL_VERSION}")
        transitions = Transitions(
            kind=str(header["kind"]),
            problem_config=ProblemConfig.from_dict(header["problem_config"]),
            reward_config=RewardConfig.from_dict(header["reward_config"]),
            dataset_sha256=str(header["dataset_sha256"]),
            **arrays,
        )
        rollouts = cls(transitions, env_reward, eta, float(header["rho"]))
        return rollouts, dict(header.get("meta", {}))


def collect_transitions(
    policy: SimilPolicy,
    dataset: Dataset,
    env_config: EnvConfig | None = None,
    *,
    rho: float = 1.0,
    days: Sequence[int] | None = None,
    progress: Progress | None = None,
    eta_chunk: int = 14_400,
) -> SimilRollouts:
    """Play π_kNN on ``days`` (episode indices of ``env_config.split``; default: all of them)
    in the vectorised simulator and return the transitions with :math:`r' = r + ρ\\,η(s')`.

    Every day is one episode from its recorded 00:00 level with its recorded demand, all
    in lockstep (one k-NN query per minute for the whole batch). The transitions have the
    layout of :mod:`simulator.transitions` (observations stored once, stack indices, the
    day's last step done, its next state the last state again), split ``env_config.split``.

    ``progress(done, total)`` is called every 60 simulated minutes (unit: steps) and for
    every chunk of η computed (unit: rows, after the simulation).
    """
    env_config = env_config or EnvConfig()
    kind = check_kind(env_config.reward)
    problem = env_config.problem
    if problem != policy.problem:
        raise InputError("the environment's problem differs from the SIMIL policy's")
    episodes = DayEpisodes(dataset.frame, env_config.split, problem)
    chosen = list(range(len(episodes))) if days is None else [int(d) for d in days]
    if not chosen:
        raise InputError("collect: no days to play")
    if len(set(chosen)) != len(chosen):
        raise InputError("collect: a day is given twice (each day is one episode)")
    augment_rewards(np.zeros(1), np.zeros(1), rho)  # check ρ before simulating
    steps, width = problem.episode_steps, problem.n_features
    b = len(chosen)
    rows = np.empty((b, steps, width), dtype=np.float32)
    actions = np.empty((b, steps), dtype=np.int64)
    rewards = np.empty((b, steps), dtype=np.float64)
    env = PumpSchedulingVectorEnv(len(chosen), dataset, env_config, episodes)
    try:
        obs, _ = env.reset(options={"days": chosen})
        for t in range(steps):
            rows[:, t] = obs[:, -1]
            actions[:, t] = policy.act(obs)
            obs, rewards[:, t], _, _, _ = env.step(actions[:, t])
            if progress is not None and ((t + 1) % 60 == 0 or t + 1 == steps):
                progress(t + 1, steps)
        dates = [env.episodes.dates[d] for d in chosen]
    finally:
        env.close()

    n = b * steps
    observations = rows.reshape(n, width)
    day = np.repeat(np.array([d.value // _DAY_NS for d in dates], dtype=np.int64), steps)
    done = np.zeros(n, dtype=bool)
    done[steps - 1 :: steps] = True
    current = stack_index(day, problem.stack).astype(np.int32)
    following = np.arange(n, dtype=np.int32) + 1
    following[done] -= 1  # a day's last step: its own row again (masked by done)
    upcoming = np.concatenate((current[:, 1:], following[:, None]), axis=1)

    phi = np.ascontiguousarray(observations[:, list(phi_columns(problem))])
    eta_rows = np.empty(n, dtype=np.float64)
    for start in range(0, n, eta_chunk):
        eta_rows[start : start + eta_chunk] = policy.density.eta(phi[start : start + eta_chunk])
        if progress is not None:
            progress(min(start + eta_chunk, n), n)
    # r and η are kept as float32 and r' is computed from those, so that
    # SimilRollouts.with_rho gives bit for bit what collecting with that ρ gives
    eta_next = eta_rows[upcoming[:, -1]].astype(np.float32)
    env_reward = rewards.reshape(n).astype(np.float32)
    split = SPLITS.index(env_config.split) if env_config.split is not None else 0
    transitions = Transitions(
        kind=kind,
        observations=observations,
        stack_index=current,
        next_stack_index=upcoming,
        action=actions.reshape(n),
        reward=augment_rewards(env_reward, eta_next, rho),
        done=done,
        day=day.astype(np.int32),
        split=np.full(n, split, dtype=np.int8),
        problem_config=problem,
        reward_config=env_config.rewards,
        dataset_sha256=dataset.sha256,
    )
    return SimilRollouts(
        transitions=transitions, env_reward=env_reward, eta=eta_next, rho=float(rho)
    )
