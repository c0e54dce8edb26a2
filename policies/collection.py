"""Data for the objective decision problem: the operators' days, and days played in the
simulator by decision-level behaviour policies, as one set of semi-MDP transitions.

Three sets, each a list of whole days of the train split (and, for ``operators``, every
split, for the value check on evaluation days):

``operators``
    the recorded days as logged (:func:`simulator.transitions.dataset_day_runs`);
``perturbed``
    the operator emulation (:class:`~policies.operator_policy.OperatorPolicy`) deciding in
    closed loop on every training day, ``copies`` times with different seeds, at the
    decision interval, with probability ε at each decision replaced by a random action the
    start mask allows, held for 1 to ``max_hold`` decisions: what follows a NOP near
    3.5 m, an early stop or a pump kept on is then in the data;
``simil``
    the SIMIL k-NN imitation of the demonstrations (:class:`~policies.simil.SimilPolicy`)
    played on every training day at the decision interval (SIMIL's collection);
``fill``
    the operator emulation ε-perturbed as in ``perturbed`` (``fill_copies`` plays), each
    day with one *fill* (:class:`DecisionBehaviour`): from a random decision a pump is kept
    on until the level reaches a target drawn in ``fill_levels_m`` (8.5–10 m): the top of
    the tank with a pump running, which the operators' days and the other sets hardly
    visit (above 9.5 m: none), and where a value learned without it is extrapolated;
``learned``
    a learned decision policy (``policy``, an artifact) played on every training day,
    ``copies`` times, ε-perturbed like the operators: data where that policy goes, for
    the next one to learn from.

Every row also carries η(s′), the SIMIL density bonus of the operators' demonstrations at
the decision state reached (:class:`~policies.simil.DensityBonus`), so that
``simil-rem`` trains on :math:`r + ρ η` over all the sets it reads.
:func:`build_decision_sets` builds and :func:`load_decision_sets` reads them
(``transitions-<kind>.npz`` next to the data set, with an ``eta-<kind>.npy`` beside it).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from policies.decision_policy import DecisionAgent
from policies.evaluation import Policy
from policies.operator_policy import OperatorPolicy
from policies.pump_model import PumpModel, pump_model
from policies.simil import Demonstrations, DensityBonus, SimilConfig, SimilPolicy, phi_columns
from simulator.dataset import SPLITS, Dataset
from simulator.decisions import DecisionConfig, DecisionTracker, MinuteView
from simulator.env import DayEpisodes, EnvConfig, PumpSchedulingVectorEnv
from simulator.errors import InputError
from simulator.files import file_sha256, write_atomically
from simulator.objective import ObjectiveConfig
from simulator.problem import ProblemConfig, normalise
from simulator.tariff import Tariff
from simulator.transitions import (
    DayRuns,
    Transitions,
    dataset_day_runs,
    decision_transitions,
    transitions_path,
)

__all__ = [
    "DEFAULT_SETS",
    "SETS",
    "CollectionConfig",
    "DecisionBehaviour",
    "build_decision_sets",
    "decision_sets_eta",
    "eta_path",
    "load_decision_sets",
    "objective_config",
    "play_days",
    "save_decision_sets",
]

#: The sets :func:`build_decision_sets` can make, in order.
SETS: tuple[str, ...] = ("operators", "perturbed", "simil", "fill", "learned")
#: The sets made unless told otherwise (``learned`` needs a policy to play).
DEFAULT_SETS: tuple[str, ...] = ("operators", "perturbed", "simil")

_log = logging.getLogger(__name__)
Progress = Callable[[int, int], object]


def objective_config(
    kind: str = "energy",
    tariff: Tariff | None = None,
    model: PumpModel | None = None,
    **overrides: Any,  # noqa: ANN401 - ObjectiveConfig fields of several types
) -> ObjectiveConfig:
    """The objective reward with the pump table's refill price e* (kWh/m³) at every grid
    level, the evaluation's stored-water price, and the tank's area and maximum level."""
    model = model or pump_model()
    grid = np.asarray(model.level_m, dtype=np.float64)
    return ObjectiveConfig(
        kind=kind,
        tariff=tariff,
        refill_levels_m=tuple(grid.tolist()),
        refill_kwh_m3=tuple(model.cheapest_specific_energy_kwh_m3(grid).tolist()),
        tank_area_m2=model.tank_area_m2,
        max_level_m=model.max_level_m,
        **overrides,
    )


class DecisionBehaviour:
    """A minute policy made a decision-level behaviour policy, optionally ε-perturbed.

    It is called every minute (the inner policy too, so that a closed-loop emulation keeps
    its clock); at each decision minute the inner policy's action is taken and, with
    probability ``epsilon`` where no perturbation holds, replaced by a random action the
    start mask allows, held for a uniform 1 … ``max_hold`` decisions. Between decisions
    the action of the last decision is held.

    With ``fill_levels_m`` = (low, high) every day also has one *fill*: from a decision
    drawn uniformly among the day's first ``fill_window`` (all by default), the running
    pump (or, if none runs, a random pump the start mask allows) is held at every decision
    until the tank's level reaches a target drawn uniformly in [low, high] m (or for
    ``max_fill`` decisions), then the behaviour goes on as before. The days then visit
    the top of the tank with a pump running, and what follows keeping it on there (the
    band, the overflow) or stopping it.
    """

    def __init__(
        self,
        policy: Policy,
        decision: DecisionConfig,
        problem: ProblemConfig | None = None,
        epsilon: float = 0.0,
        max_hold: int = 4,
        seed: int = 0,
        fill_levels_m: tuple[float, float] | None = None,
        max_fill: int = 32,
        fill_window: int | None = None,
    ) -> None:
        if not 0.0 <= epsilon <= 1.0:
            raise InputError(f"--epsilon {epsilon!r}: it must lie in [0, 1]")
        if max_hold < 1:
            raise InputError(f"max_hold {max_hold!r}: give at least one decision")
        if fill_levels_m is not None and not fill_levels_m[0] <= fill_levels_m[1]:
            raise InputError(f"fill levels {fill_levels_m!r}: give (low, high) with low <= high")
        self.fill_levels_m = fill_levels_m
        self.max_fill = int(max_fill)
        self.fill_window = int(fill_window or decision.decisions_per_day)
        if not 1 <= self.fill_window <= decision.decisions_per_day:
            raise InputError(
                f"--fill-window {self.fill_window}: give 1 to {decision.decisions_per_day} "
                "(the decisions of a day)"
            )
        self.policy = policy
        self.decision = decision
        self.view = MinuteView(problem)
        self.tracker = DecisionTracker(decision)
        self.epsilon = float(epsilon)
        self.max_hold = int(max_hold)
        self.rng = np.random.default_rng(seed)
        self.start_days([], np.zeros((0, decision.steps_per_day)))

    def start_days(self, dates: Sequence[Any], demand_m3h: NDArray[np.float64]) -> None:
        """New episodes (passed on to the inner policy if it plans days)."""
        inner = getattr(self.policy, "start_days", None)
        if callable(inner):
            inner(dates, demand_m3h)
        self.tracker.start_days(dates)
        batch = len(dates)
        self._held = np.zeros(batch, dtype=np.int64)
        self._hold_left = np.zeros(batch, dtype=np.int64)
        self._started = False
        self.perturbations = np.zeros(batch, dtype=np.int64)
        # the fill of each day: its first decision, its target level (m), decisions left;
        # -1: not started, 0: over (or none)
        self._fill_at = self.rng.integers(0, self.fill_window, batch)
        low, high = self.fill_levels_m or (0.0, 0.0)
        self._fill_target = self.rng.uniform(low, high, batch)
        self._fill_left = np.full(batch, -1 if self.fill_levels_m else 0, dtype=np.int64)
        self._decision_index = np.zeros(batch, dtype=np.int64)
        self.fills = np.zeros(batch, dtype=np.int64)

    def __call__(self, obs: NDArray[np.float32]) -> NDArray[np.int64]:
        proposed = np.asarray(self.policy(obs), dtype=np.int64).reshape(-1)
        self.view.feed(self.tracker, obs)
        decide = self.tracker.is_decision() | (not self._started)
        self._started = True
        if decide.any():
            rows = np.flatnonzero(decide)
            mask = self.tracker.mask()[rows]
            held = self._hold_left[rows] > 0
            self._hold_left[rows[held]] -= 1
            choose = rows[~held]
            self._held[choose] = proposed[choose]
            draw = self.rng.random(len(choose)) < self.epsilon
            for i in np.flatnonzero(draw):
                b = choose[i]
                options = np.flatnonzero(mask[np.searchsorted(rows, b)])
                self._held[b] = int(self.rng.choice(options))
                self._hold_left[b] = int(self.rng.integers(0, self.max_hold))
                self.perturbations[b] += 1
            if self.fill_levels_m is not None:
                self._fill(obs, rows, mask)
            self._decision_index[rows] += 1
        return self._held.copy()

    def _fill(
        self, obs: NDArray[np.float32], rows: NDArray[np.int64], mask: NDArray[np.bool_]
    ) -> None:
        """Start, hold or end the day's fill of the episodes ``rows`` that decide now."""
        level = self.view.decode(obs, "tank_level")
        running = np.rint(self.view.decode(obs, "previous_action")).astype(np.int64)
        for i, b in enumerate(rows):
            if self._fill_left[b] < 0 and self._decision_index[b] >= self._fill_at[b]:
                pumps = np.flatnonzero(mask[i, 1:]) + 1
                if running[b] > 0:
                    self._held[b] = running[b]
                elif len(pumps):
                    self._held[b] = int(self.rng.choice(pumps))
                else:  # every pump has started today: no fill
                    self._fill_left[b] = 0
                    continue
                self._fill_left[b] = self.max_fill
                self._hold_left[b] = 0
                self.fills[b] += 1
            elif self._fill_left[b] > 0:
                if level[b] >= self._fill_target[b] or running[b] == 0:
                    self._fill_left[b] = 0  # reached (or the pump is gone): the behaviour's
                    continue
                self._held[b] = running[b]
                self._fill_left[b] -= 1


def play_days(
    policy: Policy,
    dataset: Dataset,
    days: Sequence[int],
    env_config: EnvConfig,
    progress: Progress | None = None,
) -> tuple[DayRuns, NDArray[np.float32]]:
    """Play ``policy`` on ``days`` (episode indices of ``env_config.split``) in lockstep.

    Returns the days as :class:`~simulator.transitions.DayRuns` (start and end levels,
    demand, energy, actions and overflow flags of every step, as the engine ran them; the
    recorded end level of each day as the stored-water reference) and the ``(D, T, F)``
    minute observations the policy saw (for the density bonus).
    """
    problem = env_config.problem
    episodes = DayEpisodes(dataset.frame, env_config.split, problem)
    chosen = [int(d) for d in days]
    if not chosen:
        raise InputError("play: no days to play")
    steps = problem.episode_steps
    b = len(chosen)
    level = np.empty((b, steps))
    end = np.empty((b, steps))
    energy = np.empty((b, steps))
    action = np.empty((b, steps), dtype=np.int64)
    overflow = np.empty((b, steps), dtype=bool)
    seen = np.empty((b, steps, problem.n_features), dtype=np.float32)
    demand = np.stack([episodes.demand(d) for d in chosen])
    env = PumpSchedulingVectorEnv(b, dataset, env_config, episodes)
    try:
        obs, infos = env.reset(options={"days": chosen})
        start_days = getattr(policy, "start_days", None)
        if callable(start_days):
            start_days([episodes.dates[d] for d in chosen], demand)
        for t in range(steps):
            level[:, t] = infos["tank_level_m"]
            before_energy = infos["energy_kwh"].astype(float)
            before_overflow = infos["minutes_overflow"].astype(float)
            seen[:, t] = obs[:, -1]
            action[:, t] = np.asarray(policy(obs), dtype=np.int64).reshape(-1)
            obs, _, _, _, infos = env.step(action[:, t])
            end[:, t] = infos["tank_level_m"]
            energy[:, t] = infos["energy_kwh"] - before_energy
            overflow[:, t] = infos["minutes_overflow"] > before_overflow
            if progress is not None and ((t + 1) % 60 == 0 or t + 1 == steps):
                progress(t + 1, steps)
    finally:
        env.close()
    recorded_end = np.array([episodes.recorded_end_level(d) for d in chosen])
    previous = np.array(
        [int(h[-1]) if len(h) else 0 for h in (episodes.history(d)[0] for d in chosen)],
        dtype=np.int64,
    )
    split = SPLITS.index(env_config.split) if env_config.split is not None else 0
    runs = DayRuns(
        dates=pd.DatetimeIndex([episodes.dates[d] for d in chosen]),
        level_m=level,
        level_end_m=end,
        demand_m3h=demand,
        energy_kwh=energy,
        action=action,
        previous_action=previous,
        recorded_end_level_m=recorded_end,
        split=np.full(b, split, dtype=np.int8),
        overflow=overflow,
    )
    return runs, seen


@dataclass(frozen=True)
class CollectionConfig:
    """What :func:`build_decision_sets` makes.

    Parameters
    ----------
    sets
        Which of :data:`SETS` (default :data:`DEFAULT_SETS`).
    copies
        Perturbed plays of every training day (8), each with its own seed.
    epsilon
        Probability of a perturbation at a decision (0.2).
    max_hold
        A perturbation holds for 1 … this many decisions (4: up to an hour at 15 min).
    seed
        Seed of the perturbations and of the operator emulation's variability.
    k
        Neighbours of the SIMIL k-NN policy (5).
    subsample_minutes
        SIMIL demonstrations every this many minutes (10).
    policy
        The decision policy artifact the ``learned`` set plays.
    fill_copies
        Plays of every training day in the ``fill`` set (4).
    fill_levels_m
        The range (m) of the fill's target level (8.5, 10.0).
    fill_window
        A fill starts at one of the day's first this many decisions (None: any).
    """

    sets: tuple[str, ...] = DEFAULT_SETS
    copies: int = 8
    epsilon: float = 0.2
    max_hold: int = 4
    seed: int = 0
    k: int = 5
    subsample_minutes: int = 10
    policy: str | None = None
    fill_copies: int = 4
    fill_levels_m: tuple[float, float] = (8.5, 10.0)
    fill_window: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "sets", tuple(self.sets))
        object.__setattr__(self, "fill_levels_m", tuple(float(v) for v in self.fill_levels_m))
        low, high = (*self.fill_levels_m, np.nan, np.nan)[:2]
        if len(self.fill_levels_m) != 2 or not (np.isfinite(low) and low <= high):
            raise InputError(
                f"fill levels {self.fill_levels_m!r}: give (low, high) in m with low <= high"
            )
        if ("learned" in self.sets) != (self.policy is not None):
            raise InputError(
                "--sets learned plays a learned policy: give it with --policy FILE (and "
                "--policy only with the learned set)"
            )
        if self.policy is not None and not Path(self.policy).is_file():
            raise InputError(f"--policy {self.policy}: no such file")
        unknown = [s for s in self.sets if s not in SETS]
        if unknown or not self.sets or len(set(self.sets)) != len(self.sets):
            raise InputError(
                f"--sets {','.join(self.sets)!r}: give distinct names among {', '.join(SETS)}"
            )
        if isinstance(self.copies, bool) or not isinstance(self.copies, int) or self.copies < 1:
            raise InputError(f"--copies {self.copies!r}: give a positive integer")
        if not 0.0 <= self.epsilon <= 1.0:
            raise InputError(f"--epsilon {self.epsilon!r}: it must lie in [0, 1]")
        for name in ("max_hold", "k", "subsample_minutes", "fill_copies", "fill_window"):
            value = getattr(self, name)
            if value is None and name == "fill_window":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"--{name.replace('_', '-')} {value!r}: give a positive integer")


def _eta_of(
    density: DensityBonus, problem: ProblemConfig, runs: DayRuns, decision: DecisionConfig
) -> NDArray[np.float32]:
    """η of the state each decision leads to (the day's last decision: its own state)."""
    minutes = np.arange(0, decision.steps_per_day, decision.steps_per_decision)
    following = np.concatenate((minutes[1:], minutes[-1:]))
    n_days = len(runs)
    raw = np.zeros((n_days, len(minutes), problem.n_features))
    names = problem.feature_names
    raw[..., names.index("tank_level")] = runs.level_m[:, following]
    raw[..., names.index("demand")] = runs.demand_m3h[:, following]
    raw[..., names.index("time_of_day")] = following * decision.step_seconds / 60.0
    raw[..., names.index("month")] = runs.dates.month.to_numpy()[:, None]
    phi = normalise(raw.reshape(-1, problem.n_features), problem)[:, list(phi_columns(problem))]
    return density.eta(phi).astype(np.float32)


def eta_path(directory: str | Path, kind: str) -> Path:
    """``<directory>/eta-<kind>.npy``: η(s′) of every row of the decision transitions."""
    return Path(directory) / f"eta-{kind}.npy"


#: The days played for a set, kept beside the data set (``decision-plays-<set>.npz``): a
#: change of the reward's constants rebuilds the transitions from them without simulating
#: again, and a new set plays only itself.
PLAYS_FILE = "decision-plays-{}.npz"
_RUN_ARRAYS = (
    "level_m", "level_end_m", "demand_m3h", "energy_kwh", "action", "previous_action",
    "recorded_end_level_m", "split",
)  # fmt: skip
#: The collection settings each set's play depends on.
_SET_FIELDS = {
    "perturbed": ("copies", "epsilon", "max_hold", "seed"),
    "simil": ("k", "subsample_minutes"),
    "fill": ("fill_copies", "fill_levels_m", "fill_window", "epsilon", "max_hold", "seed"),
    "learned": ("copies", "epsilon", "max_hold", "seed"),
}


def _plays_key(
    dataset: Dataset, decision: DecisionConfig, config: CollectionConfig, name: str
) -> str:
    key = {
        "set": name,
        "dataset_sha256": dataset.sha256,
        "decision_minutes": decision.decision_minutes,
        "step_seconds": decision.step_seconds,
        "collection": {f: getattr(config, f) for f in _SET_FIELDS[name]},
        "policy_sha256": file_sha256(Path(config.policy))
        if name == "learned" and config.policy is not None
        else None,
    }
    return json.dumps(key, sort_keys=True)


def _float32(runs: DayRuns) -> DayRuns:
    """The days with their levels, demand and energy rounded to float32 (what the plays file
    keeps): transitions built right after playing equal those rebuilt from the file."""

    def rounded(values: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(values, dtype=np.float32).astype(np.float64)

    return replace(
        runs,
        level_m=rounded(runs.level_m),
        level_end_m=rounded(runs.level_end_m),
        demand_m3h=rounded(runs.demand_m3h),
        energy_kwh=rounded(runs.energy_kwh),
        recorded_end_level_m=rounded(runs.recorded_end_level_m),
    )


def save_plays(path: Path, key: str, runs: Sequence[tuple[str, DayRuns]]) -> None:
    """Write played sets (float32 levels, demand and energy, int8 actions) atomically."""
    arrays: dict[str, NDArray[Any]] = {"key": np.array(key)}
    for name, days in runs:
        arrays[f"{name}/dates"] = days.dates.asi8
        for field_name in _RUN_ARRAYS:
            value = getattr(days, field_name)
            if value.dtype == np.float64:
                value = value.astype(np.float32)
            elif field_name in ("action", "previous_action"):
                value = value.astype(np.int8)
            arrays[f"{name}/{field_name}"] = value
        if days.overflow is not None:
            arrays[f"{name}/overflow"] = days.overflow
    arrays["sets"] = np.array(json.dumps([name for name, _ in runs]))

    def write(tmp: Path) -> None:
        with tmp.open("wb") as stream:
            np.savez_compressed(stream, allow_pickle=False, **arrays)

    write_atomically(path, write)


def load_plays(path: Path, key: str) -> list[tuple[str, DayRuns]] | None:
    """The sets saved by :func:`save_plays` under ``key`` (None: missing or another key)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            runs = []
            for name in json.loads(str(data["sets"])):
                values = {f: data[f"{name}/{f}"] for f in _RUN_ARRAYS}
                for f in ("action", "previous_action"):
                    values[f] = values[f].astype(np.int64)
                for f, v in values.items():
                    if v.dtype == np.float32:
                        values[f] = v.astype(np.float64)
                overflow = data[f"{name}/overflow"] if f"{name}/overflow" in data.files else None
                runs.append(
                    (
                        name,
                        DayRuns(
                            dates=pd.DatetimeIndex(data[f"{name}/dates"].astype("datetime64[ns]")),
                            overflow=overflow,
                            **values,
                        ),
                    )
                )
            return runs
    except (OSError, ValueError, KeyError):
        return None


def build_decision_sets(
    dataset: Dataset,
    decision: DecisionConfig,
    objective: ObjectiveConfig,
    config: CollectionConfig | None = None,
    progress: Callable[[str, int, int], object] | None = None,
) -> tuple[Transitions, NDArray[np.float32]]:
    """The decision transitions of the sets of ``config`` and η(s′) of every row.

    The played days of each set are kept in the data set's folder (:data:`PLAYS_FILE`) and
    reused while the data set, the interval and the set's settings are the same: a new
    reward needs no new simulation, a new set plays only itself. ``progress(phase, done,
    total)`` reports each play (unit: simulated minutes).
    """
    config = config or CollectionConfig()
    problem = ProblemConfig()
    demonstrations = Demonstrations.from_dataset(
        dataset, "train", config.subsample_minutes, problem
    )
    simil_config = SimilConfig(k=config.k, subsample_minutes=config.subsample_minutes)
    simil = SimilPolicy(demonstrations, simil_config, problem)

    def report(phase: str) -> Progress | None:
        if progress is None:
            return None
        return lambda done, total: progress(phase, done, total)

    runs: list[tuple[str, DayRuns]] = []
    for name in config.sets:
        if name == "operators":  # the recorded days: read, not played
            days = dataset_day_runs(dataset.frame, decision.actions, decision.step_seconds)
            runs.append((name, days))
            continue
        key = _plays_key(dataset, decision, config, name)
        path = None if dataset.path is None else Path(dataset.path) / PLAYS_FILE.format(name)
        cached = None if path is None else load_plays(path, key)
        if cached is None:
            days = _float32(_play_set(name, dataset, decision, config, simil, report))
            if path is not None:
                save_plays(path, key, [(name, days)])
        else:
            days = cached[0][1]
        runs.append((name, days))
    etas = [_eta_of(simil.density, problem, days, decision) for _, days in runs]
    transitions = decision_transitions(runs, decision, objective, dataset_sha256=dataset.sha256)
    return transitions, np.concatenate(etas)


def _play_set(
    name: str,
    dataset: Dataset,
    decision: DecisionConfig,
    config: CollectionConfig,
    simil: SimilPolicy,
    report: Callable[[str], Progress | None],
) -> DayRuns:
    """Play the set ``name`` (``perturbed``, ``simil``, ``learned``) on every training day."""
    problem = simil.problem
    env_config = EnvConfig(reward="pi1", split="train", problem=problem)
    train_days = list(range(len(DayEpisodes(dataset.frame, "train", problem))))
    if name == "simil":
        behaviour = DecisionBehaviour(simil.act, decision, problem)
        played, _ = play_days(behaviour, dataset, train_days, env_config, report("simil"))
        return played
    agent: DecisionAgent | None = None
    if name == "learned":
        assert config.policy is not None
        from policies.catalog import load_policy  # the catalog knows every artifact kind

        loaded, _ = load_policy(config.policy)
        if not isinstance(loaded, DecisionAgent):
            raise InputError(f"--policy {config.policy}: not a policy of the decision problem")
        agent = loaded
    plays = []
    fill = name == "fill"
    offset = 500 if agent is not None else 700 if fill else 0  # each set its own seeds
    for copy in range(config.fill_copies if fill else config.copies):
        seed = config.seed * 1000 + copy + offset
        inner: Policy = agent.fresh() if agent is not None else OperatorPolicy(seed=seed)
        behaviour = DecisionBehaviour(
            inner, decision, problem, epsilon=config.epsilon, max_hold=config.max_hold,
            seed=seed, fill_levels_m=config.fill_levels_m if fill else None,
            fill_window=config.fill_window,
        )  # fmt: skip
        played, _ = play_days(
            behaviour, dataset, train_days, env_config, report(f"{name} {copy + 1}")
        )
        plays.append(played)
    return _concat(plays)


def _concat(parts: Sequence[DayRuns]) -> DayRuns:
    return DayRuns(
        dates=pd.DatetimeIndex(np.concatenate([p.dates.to_numpy() for p in parts])),
        level_m=np.concatenate([p.level_m for p in parts]),
        level_end_m=np.concatenate([p.level_end_m for p in parts]),
        demand_m3h=np.concatenate([p.demand_m3h for p in parts]),
        energy_kwh=np.concatenate([p.energy_kwh for p in parts]),
        action=np.concatenate([p.action for p in parts]),
        previous_action=np.concatenate([p.previous_action for p in parts]),
        recorded_end_level_m=np.concatenate([p.recorded_end_level_m for p in parts]),
        split=np.concatenate([p.split for p in parts]),
        overflow=None
        if any(p.overflow is None for p in parts)
        else np.concatenate([p.overflow for p in parts if p.overflow is not None]),
    )


def save_decision_sets(
    directory: str | Path,
    transitions: Transitions,
    eta: NDArray[np.float32],
    config: CollectionConfig,
) -> Path:
    """Write the transitions (with the collection's settings in the data set's folder) and η."""
    if len(eta) != len(transitions):
        raise InputError(f"η has {len(eta)} rows for {len(transitions)} transitions")
    path = transitions.save(directory)
    write_atomically(eta_path(directory, transitions.kind), lambda tmp: _save_npy(tmp, eta))
    info = {"collection": asdict(config), "source_rows": transitions.source_rows()}
    target = Path(directory) / f"collection-{transitions.kind}.json"
    write_atomically(target, lambda tmp: tmp.write_text(json.dumps(info, indent=2) + "\n"))
    return path


def _save_npy(path: Path, array: NDArray[Any]) -> None:
    with path.open("wb") as stream:
        np.save(stream, array)


def decision_sets_eta(directory: str | Path, transitions: Transitions) -> NDArray[np.float32]:
    """η(s′) saved beside ``transitions`` (InputError if missing or of another length)."""
    path = eta_path(directory, transitions.kind)
    try:
        eta = np.load(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: no readable density bonus ({exc}); rebuild the sets") from exc
    if eta.shape != (len(transitions),):
        raise InputError(f"{path} does not match the transitions: rebuild the sets")
    result: NDArray[np.float32] = eta.astype(np.float32)
    return result


def load_decision_sets(directory: str | Path, kind: str) -> Transitions:
    """The decision transitions of ``kind`` saved in the data set ``directory``."""
    if not transitions_path(directory, kind).is_file():
        raise InputError(
            f"no transitions-{kind}.npz in {directory}: build them with "
            f"`pumpsched data transitions {directory} --reward {kind}`"
        )
    return Transitions.load(directory, kind)
