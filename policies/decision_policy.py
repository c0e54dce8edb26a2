"""A learner of the objective decision problem as a minute policy: what the evaluation, the
shield, the reports and the service run.

:class:`DecisionAgent` is called every minute with the environment's minute observation
(:mod:`simulator.problem`'s layout), like every other policy. It keeps each episode's
decision state (:class:`~simulator.decisions.DecisionTracker`: pumps started today, the
day's demand so far and expected, the quality flag) and at every decision minute asks the
learner for the best action the start mask allows; between decisions it holds that action.
An episode met between two decision minutes (a recommendation at 10:07) decides at once
and then on the decision grid.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import torch
from numpy.typing import NDArray

from policies.learners import Learner
from policies.learners.base import masked
from simulator.decisions import DecisionConfig, DecisionTracker, MinuteView
from simulator.errors import InputError
from simulator.problem import ProblemConfig

__all__ = ["DecisionAgent", "decision_config_of"]


def decision_config_of(meta: Mapping[str, Any]) -> DecisionConfig | None:
    """The decision problem recorded in a learner artifact's metadata (None: the paper's
    minute problem). InputError for an artifact of another observation version."""
    data = meta.get("decision")
    if not isinstance(data, Mapping):
        return None
    return DecisionConfig.from_dict(data)


class DecisionAgent:
    """A decision-problem learner acting every ``decision_minutes`` (module doc).

    Parameters
    ----------
    learner
        A learner trained on decision transitions (observations of ``decision``).
    decision
        The decision problem it was trained on.
    problem
        The layout of the minute observations it is called with.

    Attributes
    ----------
    decisions
        ``(B,)`` decisions taken per episode since :meth:`start_days`.
    """

    name = "decision"

    def __init__(
        self, learner: Learner, decision: DecisionConfig, problem: ProblemConfig | None = None
    ) -> None:
        network = learner.config.network
        if (network.stack, network.n_features, network.n_actions) != (
            decision.stack,
            decision.n_features,
            decision.n_actions,
        ):
            raise InputError(
                f"decision policy: the network reads ({network.stack}, {network.n_features}) "
                f"observations with {network.n_actions} actions; the decision problem has "
                f"({decision.stack}, {decision.n_features}) and {decision.n_actions}"
            )
        self.learner = learner
        self.decision = decision
        self.view = MinuteView(problem)
        self.tracker = DecisionTracker(decision)
        self.start_days([])

    def start_days(self, dates: Sequence[Any], demand_m3h: object = None) -> None:
        """New episodes starting at 00:00 of ``dates``; ``demand_m3h`` is not used."""
        self.tracker.start_days(dates)
        self._held = np.zeros(len(dates), dtype=np.int64)
        self._seen = np.zeros(len(dates), dtype=bool)
        self.decisions = np.zeros(len(dates), dtype=np.int64)

    def fresh(self) -> DecisionAgent:
        """A new agent of the same learner, with its own episode state (one per request:
        agents keep state, learners do not)."""
        return DecisionAgent(self.learner, self.decision, self.view.problem)

    def resume(
        self,
        time: pd.Timestamp,
        running: int,
        started: Sequence[bool],
        demand_so_far_m3: float,
        quality_met: bool,
    ) -> None:
        """One episode standing at ``time`` (after 00:00) of its day: the pump running, the
        pumps started today, the demand delivered since midnight (m³), the quality flag.
        The next call decides at once (then on the decision grid)."""
        self.start_days([pd.Timestamp(time).normalize()])
        step = int((time - time.normalize()).total_seconds()) // self.decision.step_seconds
        if step > 0:
            self.tracker.resume(0, step, running, started, demand_so_far_m3, quality_met)

    def observe(self, obs: NDArray[np.float32]) -> NDArray[np.bool_]:
        """Take the minute observations; ``(B,)`` which episodes decide now."""
        if len(obs) != self.tracker.batch:
            raise InputError(
                f"decision policy: {self.tracker.batch} episodes started, got {len(obs)} "
                "observations: call start_days first"
            )
        self.view.feed(self.tracker, obs)
        decide: NDArray[np.bool_] = self.tracker.is_decision() | ~self._seen
        self._seen[:] = True
        return decide

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        """The actions (B,) for minute observation stacks (B, stack, features)."""
        return self._decide(self.observe(obs))

    def _decide(self, decide: NDArray[np.bool_]) -> NDArray[np.int64]:
        """The actions (B,) after :meth:`observe`: the learner's for the episodes that
        ``decide``, the held ones for the others."""
        if decide.any():
            rows = np.flatnonzero(decide)
            stack = self.tracker.stack()[rows]
            mask = self.tracker.mask()[rows]
            self._held[rows] = self.learner.act(stack, mask)
            self.decisions[rows] += 1
        return self._held.copy()

    def scored(self, obs: NDArray[np.float32]) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """A call (the actions (B,) for ``obs``) and the Q-values (B, A) of the decision
        state it leaves (:meth:`q_values`), as ``self(obs)`` then ``self.q_values()`` give
        them, with one forward pass where that gives the same numbers: every episode
        decides now and the learner acts by the masked argmax of its Q-values (all but
        BCQ); else with the two passes."""
        decide = self.observe(obs)
        plain = type(self.learner).action_tensor is Learner.action_tensor
        if not (plain and decide.all()):
            return self._decide(decide), self.q_values()[0]
        learner = self.learner
        stack = self.tracker.stack()
        with torch.inference_mode():
            q = learner.q_tensor(learner.obs_tensor(stack))
            allowed = learner.mask_tensor(self.tracker.mask(), len(stack))
            self._held[:] = masked(q, allowed).argmax(dim=1).numpy().astype(np.int64)
            scores = q.numpy()
        self.decisions += 1
        return self._held.copy(), scores

    def q_values(self) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        """Q-values (B, A) of the current decision state and its start mask (after
        :meth:`observe` or a call)."""
        return self.learner.q_values(self.tracker.stack()), self.tracker.mask()
