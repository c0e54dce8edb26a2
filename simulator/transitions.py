"""Offline-RL transitions of an operation data set, saved next to it.

Every row t of a data set (one step, see :mod:`simulator.dataset`) is one transition
:math:`(s_t, a_t, r_t, s_{t+1}, d_t)`:

* :math:`s_t` is the stack of observations of rows ``stack_index[t]`` (problem.md §4,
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from simulator.dataset import MANIFEST_FILE, SPLITS, Dataset, action_indices, validate_frame
from simulator.errors import InputError
from simulator.files import write_atomically
from simulator.network import TankConfig
from simulator.problem import (
    ProblemConfig,
    observations_from_history,
    stack_index,
    step_history,
)
from simulator.rewards import RewardConfig, check_kind, history_rewards

__all__ = [
    "TRANSITIONS_FORMAT",
    "TRANSITIONS_VERSION",
    "Transitions",
    "build_transitions",
    "dataset_transitions",
    "step_end_levels",
    "transitions_path",
]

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


def transitions_path(directory: str | Path, kind: str) -> Path:
    """``<directory>/transitions-<kind>.npz``."""
    return Path(directory) / f"transitions-{check_kind(kind)}.npz"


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
        The configurations the transitions were built with.
    dataset_sha256
        SHA-256 of the data set's Parquet file (empty for a bare frame).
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
    problem_config: ProblemConfig
    reward_config: RewardConfig
    dataset_sha256: str = ""

    def __len__(self) -> int:
        return len(self.action)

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
        }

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
        if meta.get("rows") != n or any(len(arrays[name]) != n for name in _ARRAYS):
            raise InputError(f"transitions {path}: arrays of different lengths")
        return cls(
            kind=kind,
            problem_config=stored_problem,
            reward_config=stored_reward,
            dataset_sha256=sha,
            **arrays,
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
