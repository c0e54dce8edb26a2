"""Rolling a policy through day episodes of the vectorised environment, against the record.

This is the evaluation the training job runs periodically: every chosen day of a split is
an episode from its recorded 00:00 level with its recorded demand, all stepped in lockstep
(one batched policy call per minute), and the figures are compared with what the
operators did on those days (their logged energy). The full evaluation protocol of
``../shared/design/evaluation.md`` (stored-water correction, optimum, reports) builds on it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from simulator.dataset import Dataset
from simulator.env import DayEpisodes, EnvConfig, PumpSchedulingVectorEnv

__all__ = ["EpisodeFigures", "Policy", "rollout"]

#: A policy maps a batch of observation stacks ``(B, 4, 10)`` to action indices ``(B,)``.
Policy = Callable[[NDArray[np.float32]], NDArray[np.int64]]


@dataclass(frozen=True)
class EpisodeFigures:
    """Totals over the evaluated days (energy in kWh, times in minutes)."""

    days: int
    energy_kwh: float
    recorded_energy_kwh: float
    energy_vs_recorded_pct: float
    mean_return: float
    minutes_below_safety: float
    minutes_overflow: float
    quality_missed_days: int
    pump_starts_per_day: float
    switches_per_day: float

    def as_dict(self) -> dict[str, float | int]:
        """Plain numbers for logs and JSON."""
        return asdict(self)


def rollout(
    policy: Policy,
    dataset: Dataset,
    config: EnvConfig,
    days: Sequence[int] | None = None,
) -> EpisodeFigures:
    """Run ``policy`` on ``days`` (episode indices of ``config.split``; default: all) at once.

    The raw energy difference from the record is reported, without the stored-water
    correction of the full evaluation.
    """
    if days is None:
        days = range(len(DayEpisodes(dataset.frame, config.split, config.problem)))
    chosen = list(days)
    env = PumpSchedulingVectorEnv(len(chosen), dataset, config)
    obs, infos = env.reset(options={"days": chosen})
    recorded = float(
        sum(
            dataset.frame["energy_kwh"].iloc[start : start + config.problem.episode_steps].sum()
            for start in env.episodes.starts[chosen]
        )
    )
    returns = np.zeros(len(chosen))
    terminated = np.zeros(len(chosen), dtype=bool)
    while not terminated.all():
        obs, rewards, terminated, _, infos = env.step(policy(obs))
        returns += rewards
    env.close()
    energy = float(infos["energy_kwh"].sum())
    return EpisodeFigures(
        days=len(chosen),
        energy_kwh=energy,
        recorded_energy_kwh=recorded,
        energy_vs_recorded_pct=100.0 * (energy - recorded) / recorded if recorded else float("nan"),
        mean_return=float(returns.mean()),
        minutes_below_safety=float(infos["minutes_below_safety"].sum()),
        minutes_overflow=float(infos["minutes_overflow"].sum()),
        quality_missed_days=int((~infos["quality_met"].astype(bool)).sum()),
        pump_starts_per_day=float(infos["pump_starts"].mean()),
        switches_per_day=float(infos["switches"].mean()),
    )
