"""Judging a policy: day episodes of the vectorised simulator against the recorded operation.

Every chosen day of a split is an episode from its recorded 00:00 level with its recorded
demand, all stepped in lockstep (one batched policy call per minute), and the figures are
compared with what the operators did on those days (the protocol: ``docs/evaluation.md``).

:func:`evaluate` is the full protocol: per day and in total, raw and stored-water-corrected
energy, kWh per m³, the difference from the record, action shares, starts of each pump,
switches, constraint minutes, quality, the returns under Π1 and Π2, and the cost under a
time-of-use tariff. A policy is a batched callable (a learner's ``act``), the recorded
operation (``"recorded"``), or a fixed schedule per day (an ``(days, steps)`` action array,
e.g. the optimum's). :func:`rollout` is the summary of it that the training job logs
periodically (raw energy).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from policies.pump_model import PumpModel, pump_model
from simulator.constraints import pumps_on_from_actions
from simulator.dataset import Dataset
from simulator.env import DayEpisodes, EnvConfig, PumpSchedulingVectorEnv
from simulator.errors import InputError
from simulator.network import build_network
from simulator.tariff import Tariff

__all__ = [
    "RECORDED",
    "EpisodeFigures",
    "EvalConfig",
    "Evaluation",
    "Policy",
    "evaluate",
    "is_safe",
    "rollout",
]

#: A policy maps a batch of observation stacks ``(B, 4, 10)`` to action indices ``(B,)``.
Policy = Callable[[NDArray[np.float32]], NDArray[np.int64]]

#: The policy name of the recorded operation replayed through the simulator.
RECORDED = "recorded"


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
    correction of the full evaluation (:func:`evaluate`, which this summarises), and the
    mean return under ``config.reward``.
    """
    evaluation = evaluate(policy, dataset, EvalConfig(split=config.split, env=config), days)
    totals = evaluation.totals()
    return EpisodeFigures(
        days=totals["days"],
        energy_kwh=totals["energy_kwh"],
        recorded_energy_kwh=totals["recorded_energy_kwh"],
        energy_vs_recorded_pct=totals["raw_energy_vs_recorded_pct"],
        mean_return=totals[f"mean_return_{config.reward}"],
        minutes_below_safety=totals["minutes_below_safety"],
        minutes_overflow=totals["minutes_overflow"],
        quality_missed_days=totals["quality_missed_days"],
        pump_starts_per_day=totals["pump_starts_per_day"],
        switches_per_day=totals["switches_per_day"],
    )


@dataclass(frozen=True)
class EvalConfig:
    """What :func:`evaluate` runs and how it prices energy.

    Parameters
    ----------
    split
        The period: ``"eval"`` (the evaluation year, default), ``"test"``, ``"train"`` or
        ``None`` (every day).
    env
        The environment (reward for the episode rewards, problem, engine, network); its
        ``split`` is replaced by ``split``.
    tariff
        The price of electricity (:class:`~simulator.tariff.Tariff`: flat, time of use or a
        day-ahead price series; 24 prices per hour of day in €/kWh are taken as a time-of-use
        tariff), or ``None`` (no cost figures). The stored-water correction is priced at the
        day's cheapest price.
    """

    split: str | None = "eval"
    env: EnvConfig = field(default_factory=EnvConfig)
    tariff: Tariff | None = None

    def __post_init__(self) -> None:
        if self.tariff is not None and not isinstance(self.tariff, Tariff):
            prices = np.asarray(self.tariff, dtype=float).reshape(-1)
            if len(prices) != 24:
                raise InputError(
                    f"tariff: give a Tariff or 24 prices per hour of day in €/kWh "
                    f"(got {len(prices)} values)"
                )
            object.__setattr__(self, "tariff", Tariff.time_of_use(prices))


@dataclass(frozen=True)
class Evaluation:
    """A policy's evaluation: one row per day (:attr:`days`) and :meth:`totals`.

    Columns of :attr:`days` (energy kWh, volumes m³, levels m, times min, cost €):
    ``date, energy_kwh, corrected_energy_kwh, recorded_energy_kwh, energy_vs_recorded_pct``
    (corrected), ``raw_energy_vs_recorded_pct, pumped_m3, kwh_per_m3, start_level_m,
    end_level_m, recorded_end_level_m, stored_water_m3`` (ΔV, positive when the policy ends
    lower than the record), ``refill_kwh_per_m3`` (e*), ``minutes_below_safety,
    minutes_overflow, quality_met, violating, minutes_two_pumps, pump_starts,
    starts_NP1 … starts_NP4, switches, return_pi1, return_pi2, share_NOP … share_NP4`` (%
    of the day's steps), and with a tariff ``cost_eur, corrected_cost_eur``.
    :attr:`levels_m` ``(days, steps)`` holds the tank level (m) at the end of each step,
    :attr:`actions` ``(days, steps)`` the actions taken.
    """

    name: str
    split: str | None
    days: pd.DataFrame
    seconds: float
    levels_m: NDArray[np.float64] = field(repr=False, default_factory=lambda: np.zeros((0, 0)))
    actions: NDArray[np.int64] = field(
        repr=False, default_factory=lambda: np.zeros((0, 0), dtype=np.int64)
    )

    def totals(self) -> dict[str, Any]:
        """Totals and distributions over the days (JSON data)."""
        d = self.days
        energy, corrected = float(d["energy_kwh"].sum()), float(d["corrected_energy_kwh"].sum())
        recorded = float(d["recorded_energy_kwh"].sum())
        shares = [c for c in d.columns if c.startswith("share_")]
        steps = d[shares].sum()
        result: dict[str, Any] = {
            "policy": self.name,
            "split": self.split,
            "days": len(d),
            "energy_kwh": energy,
            "corrected_energy_kwh": corrected,
            "recorded_energy_kwh": recorded,
            "energy_vs_recorded_pct": _pct(corrected, recorded),
            "raw_energy_vs_recorded_pct": _pct(energy, recorded),
            "pumped_m3": float(d["pumped_m3"].sum()),
            "kwh_per_m3": energy / float(d["pumped_m3"].sum()) if d["pumped_m3"].sum() else None,
            "daily_energy_vs_recorded_pct": {
                "median": float(d["energy_vs_recorded_pct"].median()),
                "p5": float(d["energy_vs_recorded_pct"].quantile(0.05)),
                "p95": float(d["energy_vs_recorded_pct"].quantile(0.95)),
            },
            "minutes_below_safety": float(d["minutes_below_safety"].sum()),
            "minutes_overflow": float(d["minutes_overflow"].sum()),
            "minutes_two_pumps": float(d["minutes_two_pumps"].sum()),
            "violating_days": int(d["violating"].sum()),
            "violating_dates": d.loc[d["violating"], "date"].tolist(),
            "quality_missed_days": int((~d["quality_met"]).sum()),
            "pump_starts_per_day": float(d["pump_starts"].mean()),
            "starts_per_day": {
                c.removeprefix("starts_"): float(d[c].mean())
                for c in d.columns
                if c.startswith("starts_")
            },
            "switches_per_day": float(d["switches"].mean()),
            "action_shares_pct": {
                str(c).removeprefix("share_"): float(v)
                for c, v in (steps / steps.sum() * 100).items()
            },
            "mean_return_pi1": float(d["return_pi1"].mean()),
            "mean_return_pi2": float(d["return_pi2"].mean()),
            "seconds": self.seconds,
        }
        if "cost_eur" in d:
            result["cost_eur"] = float(d["cost_eur"].sum())
            result["corrected_cost_eur"] = float(d["corrected_cost_eur"].sum())
        return result


def _pct(value: float, reference: float) -> float:
    return 100.0 * (value - reference) / reference if reference else float("nan")


PolicyLike = Policy | str | NDArray[np.int64]


def evaluate(
    policy: PolicyLike,
    dataset: Dataset,
    config: EvalConfig | None = None,
    days: Sequence[int] | None = None,
    name: str | None = None,
    model: PumpModel | None = None,
    start_states: Sequence[tuple[float, int] | None] | None = None,
) -> Evaluation:
    """Run ``policy`` on ``days`` of ``config.split`` (default: all its days) at once.

    Parameters
    ----------
    policy
        A batched policy ``obs (B, 4, 10) -> actions (B,)``; ``"recorded"`` (the operators'
        actions replayed); or an ``(len(days), steps)`` int array of actions per day. A
        policy with a ``start_days(dates, demand_m3h)`` method is told the days' dates
        and demand ``(days, steps)`` before the first step (e.g.
        :class:`~policies.operator_policy.OperatorPolicy`).
    dataset
        The operation data: demand, recorded levels, actions and energy.
    config
        Period, environment and tariff (:class:`EvalConfig`).
    days
        Episode indices of the split (default: every complete day).
    name
        The policy's name in the figures (default: ``"recorded"``, ``"schedule"`` or
        ``"policy"``).
    model
        The pump table for the refill price e* (default: measured on the network).
    start_states
        Per chosen day, ``None`` (the day starts as the protocol says: its recorded 00:00
        level, the record's action before it) or ``(level_m, action)``: the day continues
        a schedule of the day before it, from that 00:00 level (m) with that action
        running before it (e.g. the multi-day optimum's days after a window's first).

    The stored-water correction (docs/evaluation.md): ΔV = (recorded end level − policy end
    level) · A (m³), corrected energy = E + ΔV · e*(policy end level), e* the lowest
    specific energy of any pump there (kWh/m³). A day whose next chosen day continues it
    (``start_states``) gets ΔV = 0: the water it leaves is the next day's start, so the
    correction is made once, on the last day of the chain, against the record's level
    at the chain's end — with ΔV per day the chain would be billed twice.
    """
    config = config or EvalConfig()
    env_config = replace(config.env, split=config.split)
    episodes = DayEpisodes(dataset.frame, config.split, env_config.problem)
    chosen = list(range(len(episodes))) if days is None else [int(d) for d in days]
    if not chosen:
        raise InputError("evaluate: no days to evaluate")
    for d in chosen:
        episodes.index_of(d)  # InputError on a day out of range
    steps = env_config.problem.episode_steps
    schedule: NDArray[np.int64] | None = None
    if isinstance(policy, str):
        if policy != RECORDED:
            raise InputError(f"policy {policy!r}: expected {RECORDED!r} or a callable")
        label = name or RECORDED
    elif isinstance(policy, np.ndarray):
        schedule = np.asarray(policy)
        if schedule.shape != (len(chosen), steps) or schedule.dtype.kind not in "iu":
            raise InputError(
                f"schedule has shape {schedule.shape} ({schedule.dtype}): expected "
                f"({len(chosen)}, {steps}) integer actions"
            )
        label = name or "schedule"
    else:
        label = name or "policy"
    n_actions = env_config.problem.n_actions

    t0 = time.perf_counter()
    env = PumpSchedulingVectorEnv(len(chosen), dataset, env_config, episodes)
    obs, infos = env.reset(options={"days": chosen})
    if isinstance(policy, str):
        schedule = env.recorded_actions()
    if start_states is not None:
        obs, infos = _continue_days(env, episodes, chosen, start_states, obs)
    start_days = getattr(policy, "start_days", None)
    if callable(start_days):  # a policy that plans each day (the operator emulation)
        start_days(
            [episodes.dates[d] for d in chosen], np.stack([episodes.demand(d) for d in chosen])
        )
    start_level = infos["tank_level_m"].astype(float)
    step_hours = env_config.engine.step_seconds / 3600.0
    prices = None  # (days, steps) €/kWh of each step
    if config.tariff is not None:
        offsets = pd.to_timedelta(np.arange(steps) * env_config.engine.step_seconds, unit="s")
        prices = np.stack(
            [config.tariff.prices_eur_kwh(episodes.dates[d] + offsets) for d in chosen]
        )
    cost = np.zeros(len(chosen))
    energy_before = np.zeros(len(chosen))
    two_pumps = np.zeros(len(chosen))
    levels = np.empty((len(chosen), steps))
    taken = np.empty((len(chosen), steps), dtype=np.int64)
    n_pumps = n_actions - 1
    for t in range(steps):
        if schedule is not None:
            actions = schedule[:, t].astype(np.int64)
        else:
            assert callable(policy)
            actions = np.asarray(policy(obs)).astype(np.int64).reshape(-1)
        if actions.shape != (len(chosen),) or actions.min() < 0 or actions.max() >= n_actions:
            raise InputError(
                f"policy gave actions {actions[:5].tolist()}… of shape {actions.shape} at step "
                f"{t}: expected {len(chosen)} indices 0..{n_actions - 1}"
            )
        two_pumps += pumps_on_from_actions(actions, n_pumps).sum(axis=1) > 1
        obs, _, _, _, infos = env.step(actions)
        taken[:, t] = actions
        levels[:, t] = infos["tank_level_m"]
        if prices is not None:
            cost += (infos["energy_kwh"] - energy_before) * prices[:, t]
            energy_before = infos["energy_kwh"].astype(float)
    env.close()
    seconds = time.perf_counter() - t0

    model = model or pump_model(build_network(env_config.network), env_config.engine)
    frame = dataset.frame
    level = frame["tank_level_m"].to_numpy(dtype=float)
    logged_energy = frame["energy_kwh"].to_numpy(dtype=float)
    starts = episodes.starts[chosen]
    recorded_energy = np.array([logged_energy[k : k + steps].sum() for k in starts])
    # the recorded level at the next 00:00 (the day's last logged level if it is the end)
    recorded_end = np.array([level[min(k + steps, len(level) - 1)] for k in starts])
    end_level = infos["tank_level_m"].astype(float)
    energy = infos["energy_kwh"].astype(float)
    stored = (recorded_end - end_level) * model.tank_area_m2
    if start_states is not None:  # a day the next one continues: no correction (see above)
        continued = np.array([s is not None for s in [*start_states[1:], None]])
        stored[continued] = 0.0
    refill = model.cheapest_specific_energy_kwh_m3(end_level)
    corrected = energy + stored * refill
    pumped = infos["pumped_m3"].astype(float)
    below, overflow = infos["minutes_below_safety"], infos["minutes_overflow"]
    columns: dict[str, Any] = {
        "date": [str(episodes.dates[d].date()) for d in chosen],
        "energy_kwh": energy,
        "corrected_energy_kwh": corrected,
        "recorded_energy_kwh": recorded_energy,
        "energy_vs_recorded_pct": 100.0 * (corrected - recorded_energy) / recorded_energy,
        "raw_energy_vs_recorded_pct": 100.0 * (energy - recorded_energy) / recorded_energy,
        "pumped_m3": pumped,
        "kwh_per_m3": np.divide(energy, pumped, out=np.full_like(energy, np.nan), where=pumped > 0),
        "start_level_m": start_level,
        "end_level_m": end_level,
        "recorded_end_level_m": recorded_end,
        "stored_water_m3": stored,
        "refill_kwh_per_m3": refill,
        "minutes_below_safety": below.astype(float),
        "minutes_overflow": overflow.astype(float),
        "quality_met": infos["quality_met"].astype(bool),
        "violating": (below > 0) | (overflow > 0),
        "minutes_two_pumps": two_pumps * step_hours * 60.0,
        "pump_starts": infos["pump_starts"].astype(int),
    }
    actions_names = env_config.problem.actions
    for p, pump in enumerate(actions_names[1:]):
        columns[f"starts_{pump}"] = infos["starts_each"][:, p].astype(int)
    columns["switches"] = infos["switches"].astype(int)
    columns["return_pi1"] = infos["return_pi1"].astype(float)
    columns["return_pi2"] = infos["return_pi2"].astype(float)
    action_steps = infos["action_steps"].astype(float)
    for a, action in enumerate(actions_names):
        columns[f"share_{action}"] = 100.0 * action_steps[:, a] / steps
    if prices is not None:
        columns["cost_eur"] = cost
        columns["corrected_cost_eur"] = cost + stored * refill * prices.min(axis=1)
    return Evaluation(label, config.split, pd.DataFrame(columns), seconds, levels, taken)


def _continue_days(
    env: PumpSchedulingVectorEnv,
    episodes: DayEpisodes,
    chosen: Sequence[int],
    start_states: Sequence[tuple[float, int] | None],
    obs: NDArray[np.float32],
) -> tuple[NDArray[np.float32], dict[str, Any]]:
    """Restart the days of ``start_states`` that are given from their level, with their
    action as the one running before 00:00 (the start and switch counts of the first step
    compare with it). The observation history stays the record's (a fixed schedule does
    not read it). The vector environment takes one start level for all its episodes, so
    its episodes are restarted one by one here."""
    if len(start_states) != len(chosen):
        raise InputError(f"start_states: {len(start_states)} for {len(chosen)} days")
    n_actions = env.config.problem.n_actions
    obs = obs.copy()
    episodes_ = env._envs  # private: per-episode start levels (see the docstring)
    for i, (episode, day, state) in enumerate(zip(episodes_, chosen, start_states, strict=True)):
        if state is None:
            continue
        level, action = float(state[0]), int(state[1])
        if not 0 <= action < n_actions:
            raise InputError(f"start_states[{i}]: action {action} is not in 0..{n_actions - 1}")
        obs[i] = episode.reset(episodes, day, level)
        episode.previous = action
    return obs, env._infos()


def is_safe(figures: Mapping[str, Any]) -> bool:
    """Whether an evaluation kept the tank's limits on every day: no minute below the
    safety level and none overflowing. ``figures`` are :meth:`Evaluation.totals`
    (``violating_days`` = 0) or a rollout's :class:`EpisodeFigures` (their minutes sum to
    0). The water-quality condition is reported beside it and does not make a policy
    unsafe."""
    if "violating_days" in figures:
        return int(figures["violating_days"]) == 0
    return float(figures["minutes_below_safety"]) + float(figures["minutes_overflow"]) == 0
