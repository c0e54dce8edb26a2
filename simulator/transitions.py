"""Offline-RL transitions of an operation data set, saved next to it.

Every row t of a data set (one step, see :mod:`simulator.dataset`) is one transition
:math:`(s_t, a_t, r_t, s_{t+1}, d_t)`:

* :math:`s_t` is the stack of observations of rows ``stack_index[t]`` (docs/engine.md,
  :mod:`simulator.problem`); the 24 h windows reach back into the data set's earlier rows,
  across days (the first day of a set has a shorter past: its run times count only the
  rows present, its first previous action is NOP);
* :math:`a_t` the logged action, :math:`r_t` the reward Π1 or Π2 (:mod:`simulator.rewards`)
  with the step-end level :math:`h^{end}_t` = the next row's logged level; for the set's
  last row the mass balance :math:`h_t + (Q_t - q_t)\\,Δt / A`, clipped to the tank's
  level range, with A the tank area (m²);
* :math:`s_{t+1}` the stack of rows ``next_stack_index[t]``: ``stack_index[t]`` shifted by
  one with row t + 1 appended, or, at the last step of an operating day, with row t
  repeated (a stand-in: it is masked by ``done``);
* :math:`d_t` is True at the last step of each operating day (episodes are days).

Observations are stored once, ``(N, 10)`` float32, with int32 stack indices into them:
three years (about 1.58 million rows) take 142 MB (file and memory), where materialised
:math:`s_t` and :math:`s_{t+1}` (``(N, 4, 10)`` float32 each) would take 505 MB.
The file ``transitions-<kind>.npz`` holds the arrays, the configurations and the SHA-256
of the data set it was built from; :meth:`Transitions.load` refuses a stale file.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from simulator.dataset import MANIFEST_FILE, SPLITS, Dataset, action_indices, validate_frame
from simulator.decisions import DecisionConfig, day_decisions
from simulator.errors import InputError
from simulator.files import write_atomically
from simulator.network import TankConfig
from simulator.objective import OBJECTIVE_KINDS, ObjectiveConfig, is_objective, objective_rewards
from simulator.problem import (
    ProblemConfig,
    observations_from_history,
    stack_index,
    step_history,
)
from simulator.rewards import REWARD_KINDS, RewardConfig, check_kind, history_rewards

__all__ = [
    "ALL_REWARD_KINDS",
    "TRANSITIONS_FORMAT",
    "TRANSITIONS_VERSION",
    "DayRuns",
    "Transitions",
    "build_transitions",
    "check_reward_kind",
    "dataset_day_runs",
    "dataset_transitions",
    "decision_transitions",
    "monte_carlo_returns",
    "n_step",
    "step_end_levels",
    "transitions_path",
]

#: Every reward transitions can be built for: the paper's Π1, Π2 and the objective ones.
ALL_REWARD_KINDS: tuple[str, ...] = (*REWARD_KINDS, *OBJECTIVE_KINDS)

TRANSITIONS_FORMAT = "pumpsched-transitions"
TRANSITIONS_VERSION = 1
_ARRAYS = (
    "observations",
    "stack_index",
    "next_stack_index",
    "action",
    "reward",
    "done",
    "day",
    "split",
)
#: Arrays of decision transitions only (None in the paper's minute transitions).
_OPTIONAL = ("discount", "next_mask", "source")


def check_reward_kind(kind: str) -> str:
    """``kind`` if transitions can be built for it (:data:`ALL_REWARD_KINDS`)."""
    if is_objective(kind):
        return kind
    return check_kind(kind)


def transitions_path(directory: str | Path, kind: str) -> Path:
    """``<directory>/transitions-<kind>.npz``."""
    return Path(directory) / f"transitions-{check_reward_kind(kind)}.npz"


@dataclass(frozen=True, eq=False)
class Transitions:
    """The transitions of a data set under one reward (N rows, stack S, F features).

    Attributes
    ----------
    kind
        The reward, ``"pi1"`` or ``"pi2"``.
    observations
        ``(N, F)`` float32: the observation of every row, in [0, 1].
    stack_index, next_stack_index
        ``(N, S)`` int32 rows of ``observations`` forming :math:`s_t` and :math:`s_{t+1}`.
    action
        ``(N,)`` int64 logged action indices (0 = NOP).
    reward
        ``(N,)`` float32 rewards.
    done
        ``(N,)`` bool, True at the last step of each operating day.
    day
        ``(N,)`` int32 operating day (days since 1970-01-01: ``np.datetime64(day, "D")``).
    split
        ``(N,)`` int8 index into :data:`simulator.dataset.SPLITS` (train / eval / test).
    problem_config, reward_config
        The configurations the transitions were built with: :class:`ProblemConfig` and
        :class:`RewardConfig` for the paper's rewards, :class:`DecisionConfig` and
        :class:`ObjectiveConfig` for the objective ones.
    dataset_sha256
        SHA-256 of the data set's Parquet file (empty for a bare frame).
    discount
        Decision transitions: ``(N,)`` float32 discount of the successor's value
        (:math:`γ^k` over the k minutes it spans; None: the learner's γ).
    next_mask
        Decision transitions: ``(N, A)`` the start mask at :math:`s_{t+1}` (None: every
        action allowed).
    source
        Decision transitions: ``(N,)`` int8 index into ``sources``, the set each row comes
        from (``operators``, ``perturbed``, ``simil`` …).
    sources
        The names of the sets.
    """

    kind: str
    observations: NDArray[np.float32]
    stack_index: NDArray[np.int32]
    next_stack_index: NDArray[np.int32]
    action: NDArray[np.int64]
    reward: NDArray[np.float32]
    done: NDArray[np.bool_]
    day: NDArray[np.int32]
    split: NDArray[np.int8]
    problem_config: ProblemConfig | DecisionConfig
    reward_config: RewardConfig | ObjectiveConfig
    dataset_sha256: str = ""
    discount: NDArray[np.float32] | None = None
    next_mask: NDArray[np.bool_] | None = None
    source: NDArray[np.int8] | None = None
    sources: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.action)

    @property
    def is_decision(self) -> bool:
        """Transitions of the objective decision problem (not the paper's minute ones)."""
        return isinstance(self.problem_config, DecisionConfig)

    @property
    def rows_per_day(self) -> int:
        """Rows of a complete operating day (1,440 minutes, or the decisions of a day)."""
        if isinstance(self.problem_config, DecisionConfig):
            return self.problem_config.decisions_per_day
        return self.problem_config.episode_steps

    def source_mask(self, names: Sequence[str]) -> NDArray[np.bool_]:
        """Rows from the sets ``names`` (InputError for a set these transitions lack)."""
        if self.source is None:
            raise InputError("these transitions have no sets (build decision transitions)")
        unknown = [n for n in names if n not in self.sources]
        if unknown:
            raise InputError(
                f"transitions hold the sets {', '.join(self.sources)}, not {', '.join(unknown)}"
            )
        wanted = [self.sources.index(n) for n in names]
        result: NDArray[np.bool_] = np.isin(self.source, wanted)
        return result

    def select(self, rows: NDArray[np.bool_]) -> Transitions:
        """The transitions of whole days ``rows`` (a row mask that keeps days whole), with
        the stack indices renumbered."""
        keep = np.flatnonzero(rows)
        renumber = np.full(len(self), -1, dtype=np.int64)
        renumber[keep] = np.arange(len(keep))
        # observations are per row for decision transitions, shared for minute ones
        if len(self.observations) != len(self):
            raise InputError("select: only decision transitions can be cut by rows")
        stack = renumber[self.stack_index[keep]]
        following = renumber[self.next_stack_index[keep]]
        if (stack < 0).any() or (following < 0).any():
            raise InputError("select: the rows must keep whole days")
        return replace(
            self,
            observations=self.observations[keep],
            stack_index=stack.astype(np.int32),
            next_stack_index=following.astype(np.int32),
            action=self.action[keep],
            reward=self.reward[keep],
            done=self.done[keep],
            day=self.day[keep],
            split=self.split[keep],
            discount=None if self.discount is None else self.discount[keep],
            next_mask=None if self.next_mask is None else self.next_mask[keep],
            source=None if self.source is None else self.source[keep],
        )

    def obs(self, index: ArrayLike | None = None) -> NDArray[np.float32]:
        """Stacked states :math:`s_t`, ``(N, S, F)`` or ``(len(index), S, F)`` for a batch."""
        rows = self.stack_index if index is None else self.stack_index[np.asarray(index)]
        result: NDArray[np.float32] = self.observations[rows]
        return result

    def next_obs(self, index: ArrayLike | None = None) -> NDArray[np.float32]:
        """Stacked next states :math:`s_{t+1}`, as :meth:`obs`."""
        rows = self.next_stack_index if index is None else self.next_stack_index[np.asarray(index)]
        result: NDArray[np.float32] = self.observations[rows]
        return result

    def split_mask(self, name: str) -> NDArray[np.bool_]:
        """Rows of split ``name`` (one of :data:`simulator.dataset.SPLITS`)."""
        if name not in SPLITS:
            raise InputError(f"unknown split {name!r}: expected one of {', '.join(SPLITS)}")
        result: NDArray[np.bool_] = self.split == SPLITS.index(name)
        return result

    def _meta(self) -> dict[str, Any]:
        return {
            "format": TRANSITIONS_FORMAT,
            "version": TRANSITIONS_VERSION,
            "kind": self.kind,
            "rows": len(self),
            "splits": list(SPLITS),
            "dataset_sha256": self.dataset_sha256,
            "problem_config": self.problem_config.to_dict(),
            "reward_config": self.reward_config.to_dict(),
            "decision": self.is_decision,
            "sources": list(self.sources),
            "source_rows": self.source_rows(),
        }

    def source_rows(self) -> dict[str, int]:
        """Rows of each set (empty for minute transitions)."""
        if self.source is None:
            return {}
        counts = np.bincount(self.source, minlength=len(self.sources))
        return {name: int(c) for name, c in zip(self.sources, counts, strict=True)}

    def save(self, directory: str | Path) -> Path:
        """Write ``transitions-<kind>.npz`` into the data set ``directory``, atomically.

        The data set's SHA-256 is taken from its manifest; transitions built from another
        set (a different hash) are refused.
        """
        folder = Path(directory)
        sha = _manifest_sha256(folder)
        if self.dataset_sha256 and self.dataset_sha256 != sha:
            raise InputError(
                f"transitions were built from data set {self.dataset_sha256[:12]}…, but "
                f"{folder} holds {sha[:12]}…"
            )
        meta = {**self._meta(), "dataset_sha256": sha}
        target = transitions_path(folder, self.kind)
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays.update(
            {name: getattr(self, name) for name in _OPTIONAL if getattr(self, name) is not None}
        )

        def write(tmp: Path) -> None:
            with tmp.open("wb") as stream:  # a stream: np.savez would add ".npz" to a name
                np.savez(stream, meta=np.array(json.dumps(meta)), **arrays)

        return write_atomically(target, write)

    @classmethod
    def load(
        cls,
        directory: str | Path,
        kind: str,
        problem_config: ProblemConfig | None = None,
        reward_config: RewardConfig | None = None,
    ) -> Transitions:
        """Read ``transitions-<kind>.npz`` of the data set in ``directory``.

        Refused (:class:`InputError`) if the data set's manifest hash differs from the one
        stored (the set changed: rebuild), or if ``problem_config`` / ``reward_config``,
        when given, differ from the stored configurations.
        """
        folder = Path(directory)
        path = transitions_path(folder, kind)
        if not path.is_file():
            raise InputError(f"no transitions {path.name} in {folder}: build them first")
        sha = _manifest_sha256(folder)
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                arrays = {name: data[name] for name in _ARRAYS}
                optional = {name: data[name] for name in _OPTIONAL if name in data.files}
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"transitions {path}: not readable ({exc})") from exc
        if meta.get("format") != TRANSITIONS_FORMAT or meta.get("version") != TRANSITIONS_VERSION:
            raise InputError(
                f"transitions {path}: format {meta.get('format')!r} version "
                f"{meta.get('version')!r}; expected {TRANSITIONS_FORMAT} {TRANSITIONS_VERSION}"
            )
        if meta.get("kind") != kind:
            raise InputError(f"transitions {path}: holds reward {meta.get('kind')!r}, not {kind!r}")
        if meta.get("dataset_sha256") != sha:
            raise InputError(
                f"transitions {path} were built from another version of the data set "
                "(its hash changed): rebuild them"
            )
        stored_problem: ProblemConfig | DecisionConfig
        stored_reward: RewardConfig | ObjectiveConfig
        if meta.get("decision"):
            stored_problem = DecisionConfig.from_dict(meta["problem_config"])
            stored_reward = ObjectiveConfig.from_dict(meta["reward_config"])
        else:
            stored_problem = ProblemConfig.from_dict(meta["problem_config"])
            stored_reward = RewardConfig.from_dict(meta["reward_config"])
        for name, given, stored in (
            ("problem", problem_config, stored_problem),
            ("reward", reward_config, stored_reward),
        ):
            if given is not None and given.to_dict() != stored.to_dict():
                raise InputError(
                    f"transitions {path} were built with another {name} configuration: rebuild "
                    "them or load without one"
                )
        n = len(arrays["action"])
        lengths = [len(arrays[name]) for name in _ARRAYS if name != "observations"]
        lengths += [len(v) for v in optional.values()]
        if meta.get("rows") != n or any(length != n for length in lengths):
            raise InputError(f"transitions {path}: arrays of different lengths")
        return cls(
            kind=kind,
            problem_config=stored_problem,
            reward_config=stored_reward,
            dataset_sha256=sha,
            sources=tuple(meta.get("sources", ())),
            **arrays,
            **optional,
        )


def _manifest_sha256(directory: Path) -> str:
    manifest = directory / MANIFEST_FILE
    try:
        sha = json.loads(manifest.read_text()).get("sha256")
    except (OSError, ValueError, AttributeError) as exc:
        raise InputError(f"{directory} is not a data set: no readable {MANIFEST_FILE}") from exc
    if not isinstance(sha, str) or not sha:
        raise InputError(f"{manifest} has no sha256")
    return sha


def step_end_levels(
    level_m: NDArray[np.float64],
    flow_m3h: NDArray[np.float64],
    demand_m3h: NDArray[np.float64],
    step_seconds: int,
    tank_area_m2: float,
    level_bounds_m: tuple[float, float],
) -> NDArray[np.float64]:
    """Level at the end of each step (m): the next row's logged level; for the last row
    the mass balance :math:`h + (Q - q)\\,Δt / (3600 A)` clipped to ``level_bounds_m``."""
    if not tank_area_m2 > 0:
        raise InputError(f"tank area {tank_area_m2!r} m²: it must be positive")
    end = np.empty_like(level_m)
    end[:-1] = level_m[1:]
    balance = level_m[-1] + (flow_m3h[-1] - demand_m3h[-1]) * step_seconds / 3600.0 / tank_area_m2
    end[-1] = min(max(balance, level_bounds_m[0]), level_bounds_m[1])
    return end


def build_transitions(
    frame: pd.DataFrame,
    kind: str,
    problem_config: ProblemConfig | None = None,
    reward_config: RewardConfig | None = None,
    *,
    tank_area_m2: float | None = None,
    dataset_sha256: str = "",
) -> Transitions:
    """The transitions of a data-set frame (:data:`simulator.dataset.COLUMNS`), vectorised.

    Parameters
    ----------
    frame
        Consecutive rows of a data set (a whole set, or a contiguous part of one).
    kind
        ``"pi1"`` or ``"pi2"``.
    problem_config, reward_config
        Defaults :class:`ProblemConfig`, :class:`RewardConfig`; their operating limits
        must agree (the quality flag and the reward use the same 5 m).
    tank_area_m2
        Tank cross-section (m²) for the last row's mass balance; default the reference
        tank's (1,600 m²).
    dataset_sha256
        Hash of the data set the frame is (from its manifest), kept with the transitions.
    """
    kind = check_kind(kind)
    problem = problem_config or ProblemConfig()
    rewards = reward_config or RewardConfig()
    if problem.limits != rewards.limits:
        raise InputError(
            f"problem limits {problem.limits} and reward limits {rewards.limits} differ: the "
            "quality flag and the reward must use the same levels"
        )
    validate_frame(frame, problem.actions, problem.level_bounds_m[1], problem.step_seconds)
    area = TankConfig().area_m2 if tank_area_m2 is None else float(tank_area_m2)
    times = pd.DatetimeIndex(frame["timestamp"])
    level = frame["tank_level_m"].to_numpy(dtype=np.float64)
    demand = frame["demand_m3h"].to_numpy(dtype=np.float64)
    flow = frame["flow_m3h"].to_numpy(dtype=np.float64)
    power = frame["power_kw"].to_numpy(dtype=np.float64)
    action = action_indices(frame["pump"], problem.actions)
    split = pd.Categorical(frame["split"], categories=list(SPLITS)).codes.astype(np.int8)

    history = step_history(times, level, action, problem)
    obs = observations_from_history(history, level, demand, problem)
    level_end = step_end_levels(
        level, flow, demand, problem.step_seconds, area, problem.level_bounds_m
    )
    factor = None if rewards.tariff is None else rewards.price_factors(times)
    r = history_rewards(
        kind, history, action, flow, power, level_end, config=rewards, price_factor=factor
    )

    n = len(frame)
    done = np.ones(n, dtype=bool)
    done[:-1] = history.day[1:] != history.day[:-1]
    current = stack_index(history.day, problem.stack).astype(np.int32)
    following = np.arange(n, dtype=np.int32) + 1
    following[done] -= 1  # a day's last step: its own row repeated (masked by done)
    upcoming = np.concatenate((current[:, 1:], following[:, None]), axis=1)
    return Transitions(
        kind=kind,
        observations=obs,
        stack_index=current,
        next_stack_index=upcoming,
        action=action,
        reward=r.astype(np.float32),
        done=done,
        day=history.day.astype(np.int32),
        split=split,
        problem_config=problem,
        reward_config=rewards,
        dataset_sha256=dataset_sha256,
    )


def dataset_transitions(
    dataset: Dataset,
    kind: str,
    problem_config: ProblemConfig | None = None,
    reward_config: RewardConfig | None = None,
    *,
    tank_area_m2: float | None = None,
) -> Transitions:
    """:func:`build_transitions` of a whole :class:`~simulator.dataset.Dataset`, with its hash.

    Save them next to it with ``transitions.save(dataset.path)``.
    """
    return build_transitions(
        dataset.frame,
        kind,
        problem_config,
        reward_config,
        tank_area_m2=tank_area_m2,
        dataset_sha256=dataset.sha256,
    )


# ---------------------------------------------------------------------- decision transitions
@dataclass(frozen=True)
class DayRuns:
    """D whole operating days of operation, one row per day, one column per minute step.

    What decision transitions are built from: the recorded days of a data set
    (:func:`dataset_day_runs`) and days played in the simulator by a behaviour policy
    (``policies.collection``), alike.

    Attributes
    ----------
    dates
        ``(D,)`` the days (00:00).
    level_m, level_end_m
        ``(D, T)`` tank level at the start and at the end of each step (m).
    demand_m3h, energy_kwh
        ``(D, T)`` demand (m³/h) and pump energy (kWh) of each step.
    action
        ``(D, T)`` int64 action of each step.
    previous_action
        ``(D,)`` the action of the minute before each day's 00:00.
    recorded_end_level_m
        ``(D,)`` the recorded level at the next 00:00 (the stored-water reference).
    split
        ``(D,)`` int8 index into :data:`simulator.dataset.SPLITS`.
    overflow
        ``(D, T)`` the simulator's overflow flags, or None for logged data.
    """

    dates: pd.DatetimeIndex
    level_m: NDArray[np.float64]
    level_end_m: NDArray[np.float64]
    demand_m3h: NDArray[np.float64]
    energy_kwh: NDArray[np.float64]
    action: NDArray[np.int64]
    previous_action: NDArray[np.int64]
    recorded_end_level_m: NDArray[np.float64]
    split: NDArray[np.int8]
    overflow: NDArray[np.bool_] | None = None

    def __len__(self) -> int:
        return len(self.dates)


def dataset_day_runs(
    frame: pd.DataFrame,
    actions: Sequence[str],
    step_seconds: int = 60,
    tank_area_m2: float | None = None,
    level_bounds_m: tuple[float, float] | None = None,
) -> DayRuns:
    """The complete operating days of a data-set frame as :class:`DayRuns`.

    The end level of a step is the next row's logged level (the mass balance for the last
    row, :func:`step_end_levels`); the recorded end level of a day is the level at the next
    00:00 (its own end level on the last day).
    """
    tank = TankConfig()
    area = tank.area_m2 if tank_area_m2 is None else float(tank_area_m2)
    bounds = (tank.min_level_m, tank.max_level_m) if level_bounds_m is None else level_bounds_m
    times = pd.DatetimeIndex(frame["timestamp"])
    steps = 86_400 // step_seconds
    starts = np.flatnonzero(times == times.normalize())
    complete = [
        int(k)
        for k in starts
        if k + steps <= len(times)
        and times[int(k) + steps - 1] == times[int(k)] + pd.Timedelta(seconds=86_400 - step_seconds)
    ]
    if not complete:
        raise InputError(f"no complete operating day of {steps} steps in the data")
    level = frame["tank_level_m"].to_numpy(dtype=np.float64)
    demand = frame["demand_m3h"].to_numpy(dtype=np.float64)
    flow = frame["flow_m3h"].to_numpy(dtype=np.float64)
    energy = frame["energy_kwh"].to_numpy(dtype=np.float64)
    action = action_indices(frame["pump"], actions)
    split = pd.Categorical(frame["split"], categories=list(SPLITS)).codes.astype(np.int8)
    end = step_end_levels(level, flow, demand, step_seconds, area, bounds)
    index = np.asarray(complete)[:, None] + np.arange(steps)[None, :]
    next_midnight = np.minimum(index[:, -1] + 1, len(level) - 1)
    recorded_end = np.where(index[:, -1] + 1 < len(level), level[next_midnight], end[index[:, -1]])
    first = index[:, 0]
    previous = np.where(first > 0, action[np.maximum(first - 1, 0)], 0)
    return DayRuns(
        dates=times[first].normalize(),
        level_m=level[index],
        level_end_m=end[index],
        demand_m3h=demand[index],
        energy_kwh=energy[index],
        action=action[index].astype(np.int64),
        previous_action=previous.astype(np.int64),
        recorded_end_level_m=recorded_end,
        split=split[first],
    )


def decision_transitions(
    runs: Sequence[tuple[str, DayRuns]],
    decision: DecisionConfig,
    objective: ObjectiveConfig,
    *,
    dataset_sha256: str = "",
) -> Transitions:
    """Semi-MDP transitions of the objective decision problem from named sets of days.

    Row j of a day is the decision at step :math:`t_j = jN`: :math:`s_j` the stack of the
    day's decision observations (:func:`simulator.decisions.day_decisions`), :math:`a_j`
    the action of step :math:`t_j`, the reward :math:`\\sum_{i<N} γ^i r_{t_j+i}` of the
    objective rewards (:func:`simulator.objective.objective_rewards`) of the N minutes it
    spans, :math:`s_{j+1}` the next decision's stack with its start mask, discount
    :math:`γ^N`, and ``done`` at the day's last decision (its reward holds the day-end
    terms). On recorded days an action that changes within an interval is credited with
    the minutes as they ran; sets played by a decision-level policy hold their action.
    """
    if not runs:
        raise InputError("decision transitions: no set of days given")
    n_actions = decision.n_actions
    per_decision = decision.steps_per_decision
    per_day = decision.decisions_per_day
    weights = decision.gamma ** np.arange(per_decision)
    parts: dict[str, list[NDArray[Any]]] = {
        key: []
        for key in ("obs", "stack", "next", "action", "reward", "done", "day", "split",
                    "discount", "mask", "source")
    }  # fmt: skip
    names = [name for name, _ in runs]
    if len(set(names)) != len(names):
        raise InputError(f"decision transitions: set names repeat: {names}")
    offset = 0
    for s, (_, days) in enumerate(runs):
        if len(days) == 0:
            continue
        decided = day_decisions(
            days.dates, days.level_m, days.demand_m3h, days.action, days.previous_action,
            decision,
        )  # fmt: skip
        prices = objective.prices(days.dates, decision.steps_per_day, decision.step_seconds)
        minute_rewards = objective_rewards(
            days.energy_kwh, days.level_m, days.level_end_m, days.action,
            days.previous_action, days.recorded_end_level_m, objective,
            prices_eur_kwh=prices, overflow=days.overflow, step_seconds=decision.step_seconds,
        )  # fmt: skip
        n_days = len(days)
        reward = (minute_rewards.reshape(n_days, per_day, per_decision) * weights).sum(axis=2)
        stack = decided.stack_index(decision.stack)  # (J, S) within a day
        following = np.concatenate((stack[1:], stack[-1:]), axis=0)
        base = offset + per_day * np.arange(n_days)[:, None, None]
        parts["obs"].append(decided.observations.reshape(n_days * per_day, -1))
        parts["stack"].append((base + stack[None]).reshape(-1, decision.stack))
        parts["next"].append((base + following[None]).reshape(-1, decision.stack))
        parts["action"].append(days.action[:, decided.minutes].reshape(-1))
        parts["reward"].append(reward.reshape(-1))
        done = np.zeros((n_days, per_day), dtype=bool)
        done[:, -1] = True
        parts["done"].append(done.reshape(-1))
        day_ids = (days.dates.asi8 // (86_400 * 10**9)).astype(np.int32)
        parts["day"].append(np.repeat(day_ids, per_day))
        parts["split"].append(np.repeat(days.split, per_day))
        discount = np.full((n_days, per_day), decision.step_discount, dtype=np.float32)
        discount[:, -1] = 0.0
        parts["discount"].append(discount.reshape(-1))
        next_mask = np.concatenate(
            (decided.mask[:, 1:], np.ones((n_days, 1, n_actions), dtype=bool)), axis=1
        )
        parts["mask"].append(next_mask.reshape(-1, n_actions))
        parts["source"].append(np.full(n_days * per_day, s, dtype=np.int8))
        offset += n_days * per_day
    if offset == 0:
        raise InputError("decision transitions: the sets hold no day")
    joined = {key: np.concatenate(value) for key, value in parts.items()}
    return Transitions(
        kind=objective.kind,
        observations=joined["obs"].astype(np.float32),
        stack_index=joined["stack"].astype(np.int32),
        next_stack_index=joined["next"].astype(np.int32),
        action=joined["action"].astype(np.int64),
        reward=joined["reward"].astype(np.float32),
        done=joined["done"],
        day=joined["day"],
        split=joined["split"].astype(np.int8),
        problem_config=decision,
        reward_config=objective,
        dataset_sha256=dataset_sha256,
        discount=joined["discount"],
        next_mask=joined["mask"],
        source=joined["source"],
        sources=tuple(names),
    )


def _day_ends(done: NDArray[np.bool_]) -> NDArray[np.int64]:
    """For each row the index of the last row of its day (the next ``done``)."""
    ends = np.flatnonzero(done)
    if not len(ends) or ends[-1] != len(done) - 1:
        raise InputError("transitions must end each day with done")
    result: NDArray[np.int64] = ends[np.searchsorted(ends, np.arange(len(done)))]
    return result


def n_step(transitions: Transitions, n: int) -> Transitions:
    """The n-step version of decision transitions (n = 1: themselves).

    Row t's reward becomes :math:`\\sum_{m<n'} (\\prod_{l<m} γ_{t+l}) r_{t+m}`, its
    successor the one of row :math:`t + n' - 1`, its discount :math:`\\prod_{m<n'}
    γ_{t+m}` and ``done`` that row's, with :math:`n' = \\min(n, \\text{rows to the day's
    end})`: the bootstrap never crosses midnight.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"--n-step {n!r}: give a positive integer")
    if n == 1:
        return transitions
    if transitions.discount is None:
        raise InputError("n-step returns need decision transitions (with their discounts)")
    end = _day_ends(transitions.done)
    rows = np.arange(len(transitions))
    reward = np.zeros(len(rows), dtype=np.float64)
    factor = np.ones(len(rows), dtype=np.float64)
    last = rows.copy()
    for m in range(n):
        at = np.minimum(rows + m, end)
        active = rows + m <= end
        reward += np.where(active, factor * transitions.reward[at], 0.0)
        last = np.where(active, at, last)
        factor = np.where(active, factor * transitions.discount[at], factor)
    return replace(
        transitions,
        reward=reward.astype(np.float32),
        next_stack_index=transitions.next_stack_index[last],
        done=transitions.done[last],
        discount=factor.astype(np.float32),
        next_mask=None if transitions.next_mask is None else transitions.next_mask[last],
    )


def monte_carlo_returns(transitions: Transitions, gamma: float = 1.0) -> NDArray[np.float64]:
    """``(N,)`` each row's return to the end of its day,
    :math:`G_t = r_t + γ_t G_{t+1}` (0 after ``done``), from the one-step rows; γ_t is the
    row's own discount (decision transitions) or ``gamma`` (the paper's minute ones)."""
    if transitions.discount is None:
        discount = np.full(len(transitions), float(gamma))
    else:
        discount = transitions.discount.astype(np.float64)
    _day_ends(transitions.done)
    returns = np.zeros(len(transitions), dtype=np.float64)
    following = 0.0
    reward = transitions.reward.astype(np.float64)
    for t in range(len(transitions) - 1, -1, -1):
        if transitions.done[t]:
            following = 0.0
        following = reward[t] + discount[t] * following
        returns[t] = following
    return returns
