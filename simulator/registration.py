"""The ids of the Gymnasium environments and their registration, without importing them.

:func:`register_environments` registers ``pumpsched/PumpScheduling-v0``
(:class:`simulator.env.PumpSchedulingEnv`, one step a minute, and its vector form) and
``pumpsched/PumpSchedulingDecisions-v0`` (:class:`simulator.decision_env.
PumpSchedulingDecisionEnv`, the objective decision problem) by their entry points: it
imports Gymnasium, not the environments (nor WNTR), which ``gymnasium.make`` loads when it
makes one. Importing :mod:`simulator.env` or :mod:`simulator.decision_env` registers both;
so does importing :mod:`simulator` once Gymnasium is imported.
"""

from __future__ import annotations

__all__ = ["DECISION_ENV_ID", "ENV_ID", "register_environments"]

#: The minute-step environment (:class:`simulator.env.PumpSchedulingEnv`).
ENV_ID = "pumpsched/PumpScheduling-v0"
#: The objective decision problem (:class:`simulator.decision_env.PumpSchedulingDecisionEnv`).
DECISION_ENV_ID = "pumpsched/PumpSchedulingDecisions-v0"


def register_environments() -> None:
    """Register both environments with Gymnasium (once: again is a no-op)."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="simulator.env:PumpSchedulingEnv",
            vector_entry_point="simulator.env:PumpSchedulingVectorEnv",
        )
    if DECISION_ENV_ID not in gym.registry:
        gym.register(
            id=DECISION_ENV_ID, entry_point="simulator.decision_env:PumpSchedulingDecisionEnv"
        )
