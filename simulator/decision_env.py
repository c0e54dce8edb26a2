"""The objective decision problem as a Gymnasium environment: one decision every N minutes.

``gymnasium.make("pumpsched/PumpSchedulingDecisions-v0", dataset=…, objective=…)`` gives
:class:`PumpSchedulingDecisionEnv`: one operating day per episode, as
:class:`~simulator.env.PumpSchedulingEnv`, but each :meth:`~PumpSchedulingDecisionEnv.step`
holds its action for the ``decision_minutes`` of :class:`~simulator.decisions.DecisionConfig`
(15 by default: 96 steps a day) in the step-wise engine. The observation is the stack of
decision observations (:mod:`simulator.decisions`), the reward the semi-MDP sum
:math:`\\sum_{i<N} γ^i r_{t+i}` of the objective rewards of the minutes it spans
(:func:`simulator.objective.objective_rewards`), and the day's last step adds the midnight
terms (:func:`simulator.objective.day_end_reward`): the numbers of the offline decision
transitions of the same actions (tested). ``info["action_mask"]`` is the start mask of the
next decision; an action it forbids is refused.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
from gymnasium import spaces
from numpy.typing import NDArray

from simulator.decisions import DecisionConfig, DecisionTracker, MinuteView
from simulator.env import DataSource, EnvConfig, PumpSchedulingEnv
from simulator.errors import InputError
from simulator.objective import ObjectiveConfig, day_end_reward, objective_rewards
from simulator.registration import DECISION_ENV_ID, register_environments

__all__ = ["DECISION_ENV_ID", "PumpSchedulingDecisionEnv"]


class PumpSchedulingDecisionEnv(gym.Env[NDArray[np.float32], np.int64]):
    """One operating day per episode, one decision per ``decision_minutes`` (module doc).

    Parameters
    ----------
    dataset
        The data set whose days drive the episodes (as :class:`PumpSchedulingEnv`).
    objective
        The objective reward with its refill table (``policies.collection.objective_config``
        builds it from the pump table).
    config
        Split, engine and network of the minute environment underneath.
    decision
        The decision problem (interval, stack, discount).
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - Gymnasium's convention

    def __init__(
        self,
        dataset: DataSource = None,
        objective: ObjectiveConfig | None = None,
        config: EnvConfig | None = None,
        decision: DecisionConfig | None = None,
    ) -> None:
        if objective is None:
            raise InputError(
                "the decision environment needs the objective reward: pass objective="
                "policies.collection.objective_config()"
            )
        self.objective = objective
        self.decision = decision or DecisionConfig()
        self.minute = PumpSchedulingEnv(dataset, config)
        if self.minute.config.engine.step_seconds != self.decision.step_seconds:
            raise InputError("the engine's step and the decision problem's differ")
        self.view = MinuteView(self.minute.config.problem)
        self.tracker = DecisionTracker(self.decision)
        d = self.decision
        self.observation_space = spaces.Box(
            0.0, 1.0, shape=(d.stack, d.n_features), dtype=np.float32
        )
        self.action_space = spaces.Discrete(d.n_actions)
        self._weights = d.gamma ** np.arange(d.steps_per_decision)
        self._running = False

    def _observe(self, obs: NDArray[np.float32]) -> None:
        self.view.feed(self.tracker, obs[None])

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        return {**info, "action_mask": self.tracker.mask()[0]}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        obs, info = self.minute.reset(seed=seed, options=options)
        episodes, day = self.minute.episodes, self.minute.day
        self._date = pd.Timestamp(episodes.dates[day])
        self._recorded_end = episodes.recorded_end_level(day)
        prices = self.objective.prices(
            pd.DatetimeIndex([self._date]), self.decision.steps_per_day, self.decision.step_seconds
        )
        self._prices = prices[0]
        self._cheapest = float(prices.min())
        self._previous = self.minute.previous_action
        self._step = 0
        self.tracker.start_days([self._date])
        self._obs, self._last_info = obs, info
        self._observe(obs)
        self._running = True
        return self.tracker.stack()[0], self._info(info)

    def step(
        self, action: np.int64 | int
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if not self._running:
            raise InputError("call reset() before step() (and after an episode ended)")
        a = int(action)
        if not 0 <= a < self.decision.n_actions:
            raise InputError(f"action {action!r} out of range 0..{self.decision.n_actions - 1}")
        if not self.tracker.mask()[0, a]:
            raise InputError(
                f"action {self.decision.actions[a]}: the pump started earlier today and is "
                "not running (each pump starts at most once a day)"
            )
        n = self.decision.steps_per_decision
        energy, level, end, overflow = (np.zeros((1, n)) for _ in range(4))
        info: dict[str, Any] = {}
        done = False
        for i in range(n):
            if i:  # the minutes between two decisions: observed, the action held
                self._observe(self._obs)
            before = info if i else self._last_info
            level[0, i] = before["tank_level_m"]
            self._obs, _, done, _, info = self.minute.step(a)
            end[0, i] = info["tank_level_m"]
            energy[0, i] = info["energy_kwh"] - before["energy_kwh"]
            overflow[0, i] = info["minutes_overflow"] > before["minutes_overflow"]
        first = self._step * n
        minute = objective_rewards(
            energy, level, end, np.full((1, n), a), [self._previous], [self._recorded_end],
            self.objective, prices_eur_kwh=self._prices[None, first : first + n],
            overflow=overflow.astype(bool), step_seconds=self.decision.step_seconds,
            day_end=False,
        )[0]  # fmt: skip
        reward = float((minute * self._weights).sum())
        self._previous, self._last_info = a, info
        self._step += 1
        if done:
            reward += float(
                day_end_reward(
                    [info["quality_met"]], end[0, -1:], [self._recorded_end], [self._cheapest],
                    self.objective,
                )[0]
            )  # fmt: skip
            self._running = False
            return self.tracker.stack()[0], reward, True, False, self._info(info)
        self._observe(self._obs)
        return self.tracker.stack()[0], reward, False, False, self._info(info)

    def close(self) -> None:
        self.minute.close()


register_environments()
