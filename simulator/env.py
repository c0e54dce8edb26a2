"""The pump-scheduling POMDP as a Gymnasium environment, and a lockstep vector of day episodes.

``gymnasium.make("pumpsched/PumpScheduling-v0")`` (registered when this module is
imported: :mod:`simulator.registration`) gives :class:`PumpSchedulingEnv`: one operating
day (1,440 one-minute steps) per episode, driven by the step-wise EPANET engine with the
demand of a day of an operation data set and, at 00:00, that day's recorded tank level.
Observations, rewards and the constraint counts come from the functions the offline
transitions use
(:class:`~simulator.problem.ObservationTracker`, :func:`~simulator.rewards.step_reward`,
:func:`~simulator.constraints.step_flags`), so an episode replaying the recorded actions
on noise-free data reproduces the transitions of that day exactly.

:class:`PumpSchedulingVectorEnv` steps many day episodes in lockstep, one EPANET project
each, for evaluating a policy over a whole year with one batched forward pass per minute.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from simulator.constraints import pumps_on_from_actions, step_flags
from simulator.dataset import SPLITS, Dataset, action_indices, read_dataset
from simulator.errors import InputError
from simulator.hydraulics import EngineConfig, HydraulicEngine
from simulator.network import NetworkConfig, build_network
from simulator.problem import ObservationTracker, ProblemConfig
from simulator.registration import ENV_ID, register_environments
from simulator.rewards import REWARD_KINDS, RewardConfig, check_kind, step_reward

__all__ = [
    "ENV_ID",
    "DayEpisodes",
    "EnvConfig",
    "PumpSchedulingEnv",
    "PumpSchedulingVectorEnv",
    "complete_day_starts",
    "missing_days_message",
    "split_day_counts",
]


@dataclass(frozen=True)
class EnvConfig:
    """How the environment is set up.

    Parameters
    ----------
    reward
        ``"pi1"`` (efficiency) or ``"pi2"`` (electricity), docs/engine.md.
    split
        Days are drawn from this split of the data set (``None``: every day).
    problem, rewards, engine, network
        The POMDP, the reward constants, the engine's step and the network.
    default_days, default_seed
        Without a data set, this many days are generated with this seed (demand and
        operator emulation) to drive the episodes.
    """

    reward: str = "pi1"
    split: str | None = "train"
    problem: ProblemConfig = field(default_factory=ProblemConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    engine: EngineConfig = field(default_factory=EngineConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    default_days: int = 14
    default_seed: int = 0


DataSource = Dataset | pd.DataFrame | str | Path | None


def complete_day_starts(frame: pd.DataFrame, split: str | None, config: ProblemConfig) -> list[int]:
    """Row indices of the 00:00 rows that begin a complete operating day of ``split``
    (``None``: any split): ``config.episode_steps`` rows, one step apart, to 23:59."""
    if split is not None and split not in SPLITS:
        raise InputError(f"unknown split {split!r}: expected one of {', '.join(SPLITS)}")
    times = pd.DatetimeIndex(frame["timestamp"])
    per_day = config.episode_steps
    starts = np.flatnonzero(times == times.normalize())
    last = pd.Timedelta(seconds=86_400 - config.step_seconds)
    splits = frame["split"].to_numpy()
    return [
        k
        for k in starts.tolist()
        if k + per_day <= len(times)
        and times[k + per_day - 1] == times[k] + last
        and (split is None or splits[k] == split)
    ]


def split_day_counts(frame: pd.DataFrame, config: ProblemConfig) -> dict[str, int]:
    """Complete operating days per split, e.g. ``{"train": 365, "eval": 366, "test": 0}``."""
    return {name: len(complete_day_starts(frame, name, config)) for name in SPLITS}


def missing_days_message(frame: pd.DataFrame, split: str | None, config: ProblemConfig) -> str:
    """Why ``split`` has no complete day, with the splits the data set does have."""
    where = f"split {split!r}" if split is not None else "the data"
    counts = split_day_counts(frame, config)
    have = " · ".join(f"{name} {n}" for name, n in counts.items())
    text = f"no complete operating day of {config.episode_steps} steps in {where}"
    return (
        f"{text}. A data set's splits are its years from its first day: the 1st is train, "
        f"the 2nd eval, the 3rd and later test; this one has complete days {have}"
        + (f": it needs {SPLITS.index(split) + 1} years or more" if split in SPLITS else "")
    )


class DayEpisodes:
    """The complete operating days of a data set, as episodes.

    Parameters
    ----------
    frame
        A data-set frame (:data:`simulator.dataset.COLUMNS`).
    split
        Keep the days of this split only (``None``: all).
    config
        The problem (its step and episode length).
    """

    def __init__(self, frame: pd.DataFrame, split: str | None, config: ProblemConfig) -> None:
        complete = complete_day_starts(frame, split, config)
        if not complete:
            raise InputError(missing_days_message(frame, split, config))
        times = pd.DatetimeIndex(frame["timestamp"])
        self.config = config
        self.split = split
        self.starts = np.asarray(complete, dtype=np.int64)
        self.dates = [times[k] for k in complete]
        self._demand = frame["demand_m3h"].to_numpy(dtype=float)
        self._level = frame["tank_level_m"].to_numpy(dtype=float)
        self._action = action_indices(frame["pump"], config.actions)

    def __len__(self) -> int:
        return len(self.starts)

    def index_of(self, day: int | str | pd.Timestamp) -> int:
        """The episode index of ``day``: an index, or a date (``"2019-04-03"``)."""
        if isinstance(day, int | np.integer) and not isinstance(day, bool):
            if not 0 <= int(day) < len(self):
                raise InputError(f"day {day} out of range 0..{len(self) - 1}")
            return int(day)
        try:
            wanted = pd.Timestamp(day).normalize()
        except (ValueError, TypeError):
            raise InputError(f"day {day!r} is neither an index nor a date") from None
        for i, date in enumerate(self.dates):
            if date == wanted:
                return i
        raise InputError(f"day {wanted.date()} is not a complete day of the episodes' data")

    def demand(self, i: int) -> NDArray[np.float64]:
        """The day's demand (m³/h), one value per step."""
        k = self.starts[i]
        return self._demand[k : k + self.config.episode_steps]

    def initial_level(self, i: int) -> float:
        """The recorded tank level (m) at the day's 00:00."""
        return float(self._level[self.starts[i]])

    def recorded_end_level(self, i: int) -> float:
        """The recorded tank level (m) at the next 00:00 (the data's last level if the day
        is the data's last): the stored-water reference of the day."""
        k = int(self.starts[i]) + self.config.episode_steps
        return float(self._level[min(k, len(self._level) - 1)])

    def recorded_actions(self, i: int) -> NDArray[np.int64]:
        """The actions the operators took that day."""
        k = self.starts[i]
        return self._action[k : k + self.config.episode_steps]

    def history(self, i: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Actions and levels of up to 24 h before the day (for the run-time windows)."""
        k = int(self.starts[i])
        first = max(0, k - self.config.runtime_window_steps)
        return self._action[first:k], self._level[first:k]


def _frame_of(source: DataSource, config: EnvConfig) -> pd.DataFrame:
    if source is None:
        from simulator.generate import GenerateConfig, generate_operation

        generated = GenerateConfig(
            days=config.default_days, seed=config.default_seed, network=config.network,
            engine=config.engine,
        )  # fmt: skip
        return generate_operation(generated)
    if isinstance(source, Dataset):
        return source.frame
    if isinstance(source, pd.DataFrame):
        return source
    return read_dataset(source).frame


class _Episode:
    """One day episode: an engine, an observation tracker and the running counts."""

    def __init__(self, config: EnvConfig, network: Any) -> None:  # noqa: ANN401 - WNTR model
        self.config = config
        self.kind = check_kind(config.reward)
        self.kinds = tuple(check_kind(k) for k in REWARD_KINDS)
        self.engine = HydraulicEngine(network, config.engine)
        self.tracker = ObservationTracker(config.problem)
        self.n_pumps = len(self.engine.layout.pump_names)
        self.max_level_m = self.engine.layout.tank_max_level_m
        self.minutes = config.engine.step_seconds / 60.0
        self.day = 0
        self.date = ""
        self.t = 0
        self.start_level = self.level = 0.0
        self.last_overflow = False
        self.previous = 0

    def reset(
        self, episodes: DayEpisodes, day: int, initial_level_m: float | None
    ) -> NDArray[np.float32]:
        self.day = day
        self.date = str(episodes.dates[day].date())
        self.demand = episodes.demand(day)
        level = episodes.initial_level(day) if initial_level_m is None else initial_level_m
        self.level = self.engine.reset(level)
        history_actions, history_level = episodes.history(day)
        self.tracker.reset(episodes.dates[day], history_actions, history_level)
        self.t = 0
        rewards = self.config.rewards
        self.price_factor: list[float] | None = None
        if rewards.tariff is not None:  # the energy term weighs power by the step's price
            step = pd.Timedelta(seconds=self.config.engine.step_seconds)
            times = pd.date_range(episodes.dates[day], periods=len(self.demand), freq=step)
            self.price_factor = rewards.price_factors(times).tolist()
        self.previous = int(history_actions[-1]) if len(history_actions) else 0
        self.energy_kwh = 0.0
        self.pumped_m3 = 0.0
        self.action_steps = np.zeros(self.n_pumps + 1, dtype=np.int64)
        self.returns = dict.fromkeys(REWARD_KINDS, 0.0)
        self.minutes_below_safety = 0.0
        self.minutes_overflow = 0.0
        self.quality_met = False
        self.pump_starts = 0
        self.starts_each = np.zeros(self.n_pumps, dtype=np.int64)
        self.switches = 0
        self.obs = self.tracker.observe(self.level, self.demand[0])
        return self.obs

    def advance(self, action: int) -> tuple[float, bool]:
        """Run the step; returns the reward and whether the day is over."""
        context = self.tracker.record(action)
        result = self.engine.step(action, self.demand[self.t])
        rewards = {  # both kinds, for reports; the episode's own is returned
            name: step_reward(
                kind,
                context,
                result.flow_m3h,
                result.power_kw,
                result.tank_level_end_m,
                result.overflow,
                self.config.rewards,
                None if self.price_factor is None else self.price_factor[self.t],
            )
            for name, kind in zip(REWARD_KINDS, self.kinds, strict=True)
        }
        for name, value in rewards.items():
            self.returns[name] += value
        reward = rewards[self.config.reward]
        self.pumped_m3 += result.flow_m3h * self.minutes / 60.0
        self.action_steps[action] += 1
        self.start_level = result.tank_level_m
        self.level = result.tank_level_end_m
        self.last_overflow = result.overflow
        self.energy_kwh += result.energy_kwh
        self.t += 1
        done = self.t >= len(self.demand)
        if not done:
            self.obs = self.tracker.observe(self.level, self.demand[self.t])
        return reward, done

    def count(
        self, below: bool, overflow: bool, quality: bool, starts: NDArray[np.bool_], switch: bool
    ) -> None:
        self.minutes_below_safety += below * self.minutes
        self.minutes_overflow += overflow * self.minutes
        self.quality_met = self.quality_met or quality
        self.pump_starts += int(starts.sum())
        self.starts_each += starts
        self.switches += switch

    def info(self) -> dict[str, Any]:
        return {
            "day": self.date,
            "step": self.t,
            "tank_level_m": self.level,
            "energy_kwh": self.energy_kwh,
            "minutes_below_safety": self.minutes_below_safety,
            "minutes_overflow": self.minutes_overflow,
            "quality_met": self.quality_met,
            "pump_starts": self.pump_starts,
            "starts_each": self.starts_each.copy(),
            "switches": self.switches,
            "pumped_m3": self.pumped_m3,
            "action_steps": self.action_steps.copy(),
            **{f"return_{name}": value for name, value in self.returns.items()},
        }


def _count(episodes: Sequence[_Episode], actions: NDArray[np.int64]) -> None:
    """Constraint counts of the step just run by ``episodes`` (one batched flag call)."""
    first = episodes[0]
    previous = np.array([e.previous for e in episodes], dtype=np.int64)
    flags = step_flags(
        np.array([e.start_level for e in episodes]),
        pumps_on_from_actions(actions, first.n_pumps),
        pumps_on_from_actions(previous, first.n_pumps),
        first.max_level_m,
        first.config.problem.limits,
        level_end_m=np.array([e.level for e in episodes]),
        overflow=np.array([e.last_overflow for e in episodes]),
    )
    for i, e in enumerate(episodes):
        e.count(
            bool(flags.below_safety[i]),
            bool(flags.overflow[i]),
            bool(flags.quality[i]),
            flags.starts[i],
            bool(flags.switch[i]),
        )
        e.previous = int(actions[i])


def _spaces(config: EnvConfig) -> tuple[spaces.Box, spaces.Discrete]:
    problem = config.problem
    observation = spaces.Box(0.0, 1.0, shape=(problem.stack, problem.n_features), dtype=np.float32)
    return observation, spaces.Discrete(problem.n_actions)


class PumpSchedulingEnv(gym.Env[NDArray[np.float32], np.int64]):
    """One operating day of pump scheduling per episode (Gymnasium API).

    Parameters
    ----------
    dataset
        A data set (object, frame or directory) whose days drive the episodes; ``None``
        generates ``config.default_days`` days.
    config
        Reward, split, problem, engine and network.

    Observations are the stack of the last 4 normalised observations, ``(4, 10)`` float32
    in [0, 1] (:data:`simulator.problem.FEATURES`); actions are 0 = NOP, 1–4 = NP1–NP4.
    ``reset(options={"day": i or "YYYY-MM-DD", "initial_level_m": m})`` picks the day
    (default: a random one of the split) and overrides the recorded initial level.
    ``info`` carries the tank level (m), the episode's energy so far (kWh), minutes below
    the safety level, overflow minutes, whether the quality condition was met, pump
    starts (in all and of each pump, ``starts_each``) and switches, the water pumped so
    far (``pumped_m3``, m³), the steps of each action (``action_steps``, (5,) int) and
    the returns so far under both rewards (``return_pi1``, ``return_pi2``).
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - Gymnasium's convention

    def __init__(self, dataset: DataSource = None, config: EnvConfig | None = None) -> None:
        self.config = config or EnvConfig()
        self.episodes = DayEpisodes(
            _frame_of(dataset, self.config), self.config.split, self.config.problem
        )
        observation, action = _spaces(self.config)
        self.observation_space = observation  # type: ignore[assignment] # Box of float32
        self.action_space = action
        self._episode = _Episode(self.config, build_network(self.config.network))
        self._running = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        if "day" in options:
            day = self.episodes.index_of(options["day"])
        else:
            day = int(self.np_random.integers(len(self.episodes)))
        obs = self._episode.reset(self.episodes, day, options.get("initial_level_m"))
        self._running = True
        return obs, self._episode.info()

    def step(
        self, action: np.int64 | int
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if not self._running:
            raise InputError("call reset() before step() (and after an episode ended)")
        if not self.action_space.contains(np.int64(action)):
            raise InputError(
                f"action {action!r} out of range 0..{self.config.problem.n_actions - 1}"
            )
        a = int(action)
        episode = self._episode
        reward, done = episode.advance(a)
        _count([episode], np.array([a], dtype=np.int64))
        self._running = not done
        return episode.obs, reward, done, False, episode.info()

    @property
    def recorded_actions(self) -> NDArray[np.int64]:
        """The operators' actions of the current episode's day."""
        return self.episodes.recorded_actions(self._episode.day)

    @property
    def day(self) -> int:
        """The episode index (in :attr:`episodes`) of the current day."""
        return self._episode.day

    @property
    def previous_action(self) -> int:
        """The action of the step before the current one (the history's before 00:00)."""
        return self._episode.previous

    def close(self) -> None:
        self._episode.engine.close()


class PumpSchedulingVectorEnv(VectorEnv[NDArray[np.float32], NDArray[np.int64], NDArray[Any]]):
    """``num_envs`` day episodes stepped in lockstep, one EPANET project each.

    All episodes last one day, so they end together; the next :meth:`step` then resets
    them all to new days (Gymnasium's next-step autoreset). ``reset(options={"days":
    [...]})`` chooses the days (indices or dates, one per episode), e.g. every day of the
    evaluation year for a year-long evaluation in one pass. ``infos`` holds the per-episode
    figures of :class:`PumpSchedulingEnv` as arrays. ``episodes``: the
    :class:`DayEpisodes` of ``dataset`` for the config's split and problem, when the
    caller has built them already (they are not built twice).
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int,
        dataset: DataSource = None,
        config: EnvConfig | None = None,
        episodes: DayEpisodes | None = None,
    ) -> None:
        if num_envs < 1:
            raise InputError(f"num_envs {num_envs}: give at least one episode")
        self.config = config or EnvConfig()
        self.num_envs = num_envs
        if episodes is None:
            episodes = DayEpisodes(
                _frame_of(dataset, self.config), self.config.split, self.config.problem
            )
        elif episodes.split != self.config.split or episodes.config != self.config.problem:
            raise InputError("episodes: made for another split or problem than the config's")
        self.episodes = episodes
        self.single_observation_space, self.single_action_space = _spaces(self.config)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        network = build_network(self.config.network)
        self._envs = [_Episode(self.config, network) for _ in range(num_envs)]
        self._autoreset = False
        self._started = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seed)
        options = options or {}
        if "days" in options:
            days = [self.episodes.index_of(d) for d in options["days"]]
            if len(days) != self.num_envs:
                raise InputError(f"{len(days)} days for {self.num_envs} episodes")
        else:
            days = self.np_random.integers(len(self.episodes), size=self.num_envs).tolist()
        level = options.get("initial_level_m")
        obs = np.stack(
            [e.reset(self.episodes, d, level) for e, d in zip(self._envs, days, strict=True)]
        )
        self._autoreset = False
        self._started = True
        return obs, self._infos()

    def step(
        self, actions: NDArray[np.int64]
    ) -> tuple[
        NDArray[np.float32],
        NDArray[np.float64],
        NDArray[np.bool_],
        NDArray[np.bool_],
        dict[str, Any],
    ]:
        if not self._started:
            raise InputError("call reset() before step()")
        if self._autoreset:
            obs, infos = self.reset()
            zeros = np.zeros(self.num_envs, dtype=bool)
            return obs, np.zeros(self.num_envs), zeros, zeros.copy(), infos
        acts = np.asarray(actions, dtype=np.int64).reshape(-1)
        if (
            acts.shape != (self.num_envs,)
            or acts.min() < 0
            or acts.max() >= self.config.problem.n_actions
        ):
            raise InputError(
                f"actions must be {self.num_envs} indices 0..{self.config.problem.n_actions - 1}"
            )
        rewards = np.empty(self.num_envs)
        done = False
        for i, (e, a) in enumerate(zip(self._envs, acts.tolist(), strict=True)):
            rewards[i], done = e.advance(a)
        _count(self._envs, acts)
        terminated = np.full(self.num_envs, done)
        self._autoreset = done
        obs = np.stack([e.obs for e in self._envs])
        return obs, rewards, terminated, np.zeros(self.num_envs, dtype=bool), self._infos()

    def _infos(self) -> dict[str, Any]:
        rows = [e.info() for e in self._envs]
        return {key: np.array([row[key] for row in rows]) for key in rows[0]}

    def recorded_actions(self) -> NDArray[np.int64]:
        """``(num_envs, steps)``: the operators' actions of each episode's day."""
        return np.stack([self.episodes.recorded_actions(e.day) for e in self._envs])

    def close_extras(self, **kwargs: Any) -> None:  # noqa: ANN401 - Gymnasium's signature
        for e in self._envs:
            e.engine.close()


register_environments()
