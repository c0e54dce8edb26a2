"""A data set's transitions as a `Minari <https://minari.farama.org>`_ data set.

:func:`export_minari` writes the transitions of one reward (``transitions-<kind>.npz``,
:mod:`simulator.transitions`) of a data set as a Minari data set, one episode per
operating day, in Minari's default HDF5 format under Minari's root (``--root`` or
``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``). Nothing is downloaded.

Per episode (a day of T rows; T = 96 decisions at 15 min, 1,440 minutes for Π1/Π2):

* ``observations`` ``(T + 1, S, F)`` float32 in [0, 1]: the stacks :math:`s_0 … s_{T-1}`
  and the successor of the day's last row (the stand-in :mod:`simulator.transitions`
  stores there);
* ``actions`` ``(T,)`` the logged action indices (0 = NOP, 1… = the pumps);
* ``rewards`` ``(T,)`` the transitions' rewards as stored (the objective ones: the
  semi-MDP sum over the decision's minutes, reward units of 60 kWh, the day-end terms in
  the last row; Π1/Π2: per minute);
* ``terminations`` True at midnight, ``truncations`` True only at the last row of a set
  that ends within a day (the paper's minute transitions of a cut set);
* ``infos["action_mask"]`` ``(T + 1, A)`` bool, decision transitions only: the start mask
  at each state (at 00:00 every action is allowed: no pump has started yet);
* the episode's reset options ``{"day": "YYYY-MM-DD"}`` (``reset(options=…)`` of the
  recovered environment starts the same day) and its metadata ``set`` (``operators``,
  ``perturbed``, ``simil``, ``learned``; ``recorded`` for Π1/Π2) and ``split``.

The data set's metadata hold the Gymnasium spec of the environment that rebuilds the
problem from the data-set directory: ``pumpsched/Decisions-v0``
(:func:`make_decision_env`, the decision problem of the objective rewards) or
``pumpsched/Minutes-v0`` (:func:`make_minute_env`, the paper's minute problem), with
JSON kwargs (the directory, the reward, the split, the stored configurations and the
data set's SHA-256), so that ``minari.load_dataset(NAME).recover_environment()`` gives the
project's environment on the exported split, and ``recover_environment(eval_env=True)``
the same on the eval split (when the set has eval days). Under ``"pumpsched"`` the
metadata also hold the reward, the sets, the decision interval, the discount of a step
and both configurations.

Importing this module registers both ids with Gymnasium (it imports Gymnasium, neither
Minari nor the environments, nor WNTR); Minari is imported by the functions that use it.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from simulator.choices import REWARD_KINDS, SPLITS
from simulator.errors import InputError

if TYPE_CHECKING:
    from gymnasium.envs.registration import EnvSpec

    from simulator.decision_env import PumpSchedulingDecisionEnv
    from simulator.env import PumpSchedulingEnv
    from simulator.transitions import Transitions

__all__ = [
    "EXPORT_FORMATS",
    "EXPORT_SPLITS",
    "MINARI_DECISION_ENV_ID",
    "MINARI_MINUTE_ENV_ID",
    "MinariExport",
    "check_dataset_id",
    "export_minari",
    "make_decision_env",
    "make_minute_env",
    "minari_root",
    "register_export_environments",
]

#: What ``pumpsched data export --format`` writes.
EXPORT_FORMATS: tuple[str, ...] = ("minari",)
#: ``--split``: one of the data set's splits, or ``all`` of them.
EXPORT_SPLITS: tuple[str, ...] = (*SPLITS, "all")
#: The objective decision problem rebuilt from a data-set directory (JSON kwargs).
MINARI_DECISION_ENV_ID = "pumpsched/Decisions-v0"
#: The paper's minute problem rebuilt from a data-set directory (JSON kwargs).
MINARI_MINUTE_ENV_ID = "pumpsched/Minutes-v0"
_ENTRY_POINTS = {
    MINARI_DECISION_ENV_ID: f"{__name__}:make_decision_env",
    MINARI_MINUTE_ENV_ID: f"{__name__}:make_minute_env",
}
#: Episodes written per call to Minari (and per progress report).
_CHUNK_EPISODES = 256

Progress = Callable[[int, int], object]


# ---------------------------------------------------------------------- the environments
def register_export_environments() -> None:
    """Register :data:`MINARI_DECISION_ENV_ID` and :data:`MINARI_MINUTE_ENV_ID` with
    Gymnasium (once: again is a no-op). Importing this module does it."""
    import gymnasium as gym

    for env_id, entry_point in _ENTRY_POINTS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


def _stored_meta(dataset: str | Path, reward: str) -> dict[str, Any]:
    """The metadata of ``transitions-<reward>.npz`` (read without its arrays)."""
    from simulator.transitions import transitions_path

    path = transitions_path(dataset, reward)
    if not path.is_file():
        raise InputError(
            f"no {path.name} in {dataset}: build it with `pumpsched data transitions "
            f"{dataset} --reward {reward}`, or pass the configurations"
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            meta: dict[str, Any] = json.loads(str(data["meta"]))
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"transitions {path}: not readable ({exc})") from exc
    return meta


def _check_sha256(dataset: str | Path, expected: str | None) -> None:
    """Refuse a data set whose manifest's hash is not ``expected`` (None: no check)."""
    if expected is None:
        return
    from simulator.dataset import MANIFEST_FILE

    try:
        found = json.loads((Path(dataset) / MANIFEST_FILE).read_text()).get("sha256")
    except (OSError, ValueError, AttributeError) as exc:
        raise InputError(f"{dataset} is not a data set: no readable {MANIFEST_FILE}") from exc
    if found != expected:
        raise InputError(
            f"data set {dataset} holds {str(found)[:12]}…, not the {expected[:12]}… the "
            "exported transitions were built from: pass dataset= of that set, or "
            "dataset_sha256=None to use this one"
        )


def make_decision_env(
    dataset: str,
    reward: str = "energy",
    split: str | None = "train",
    decision: Mapping[str, Any] | None = None,
    objective: Mapping[str, Any] | None = None,
    dataset_sha256: str | None = None,
) -> PumpSchedulingDecisionEnv:
    """The objective decision problem on the days of ``split`` of the data set ``dataset``
    (:class:`~simulator.decision_env.PumpSchedulingDecisionEnv`), from plain data.

    Parameters
    ----------
    dataset
        The data-set directory.
    reward
        ``energy`` or ``cost``: whose ``transitions-<reward>.npz`` gives the configurations
        not passed.
    split
        The split whose days are the episodes (None: every day).
    decision, objective
        :meth:`DecisionConfig.to_dict <simulator.decisions.DecisionConfig.to_dict>` and
        :meth:`ObjectiveConfig.to_dict <simulator.objective.ObjectiveConfig.to_dict>`
        (default: those the transitions were built with).
    dataset_sha256
        Refuse a data set of another hash (None: no check).
    """
    from simulator.decision_env import PumpSchedulingDecisionEnv
    from simulator.decisions import DecisionConfig
    from simulator.env import EnvConfig
    from simulator.objective import ObjectiveConfig, is_objective

    if not is_objective(reward):
        raise InputError(f"{MINARI_DECISION_ENV_ID}: reward {reward!r} is not energy or cost")
    _check_sha256(dataset, dataset_sha256)
    if decision is None or objective is None:
        meta = _stored_meta(dataset, reward)
        decision = meta["problem_config"] if decision is None else decision
        objective = meta["reward_config"] if objective is None else objective
    return PumpSchedulingDecisionEnv(
        dataset,
        objective=ObjectiveConfig.from_dict(objective),
        config=EnvConfig(split=split),
        decision=DecisionConfig.from_dict(decision),
    )


def make_minute_env(
    dataset: str,
    reward: str = "pi1",
    split: str | None = "train",
    problem: Mapping[str, Any] | None = None,
    rewards: Mapping[str, Any] | None = None,
    dataset_sha256: str | None = None,
) -> PumpSchedulingEnv:
    """The paper's minute problem under ``reward`` (``pi1``, ``pi2``) on the days of
    ``split`` of the data set ``dataset`` (:class:`~simulator.env.PumpSchedulingEnv`).

    ``problem`` and ``rewards`` are :meth:`ProblemConfig.to_dict
    <simulator.problem.ProblemConfig.to_dict>` and :meth:`RewardConfig.to_dict
    <simulator.rewards.RewardConfig.to_dict>` (default: those of
    ``transitions-<reward>.npz``); ``dataset_sha256`` as :func:`make_decision_env`.
    """
    from simulator.env import EnvConfig, PumpSchedulingEnv
    from simulator.problem import ProblemConfig
    from simulator.rewards import RewardConfig

    if reward not in REWARD_KINDS:
        raise InputError(f"{MINARI_MINUTE_ENV_ID}: reward {reward!r} is not pi1 or pi2")
    _check_sha256(dataset, dataset_sha256)
    if problem is None or rewards is None:
        meta = _stored_meta(dataset, reward)
        problem = meta["problem_config"] if problem is None else problem
        rewards = meta["reward_config"] if rewards is None else rewards
    config = EnvConfig(
        reward=reward,
        split=split,
        problem=ProblemConfig.from_dict(problem),
        rewards=RewardConfig.from_dict(rewards),
    )
    return PumpSchedulingEnv(dataset, config)


# ---------------------------------------------------------------------- names and places
def check_dataset_id(name: str) -> str:
    """``name`` if Minari takes it as a data-set id, ``(namespace/)name-vN``."""
    from minari.dataset.minari_dataset import (  # type: ignore[import-untyped]
        parse_dataset_id,
    )

    try:
        parse_dataset_id(name)
    except (ValueError, TypeError):  # TypeError: no -vN (Minari 0.5.4 needs one)
        raise InputError(
            f"--out {name!r}: a Minari data-set id is (NAMESPACE/)NAME-vVERSION, letters, "
            "digits, - and _ (e.g. pumpsched/worms-energy-v0)"
        ) from None
    return name


def minari_root(root: str | Path | None = None) -> Path:
    """Where Minari keeps its data sets: ``root``, else ``MINARI_DATASETS_PATH``, else
    ``~/.minari/datasets`` (Minari's own rule)."""
    if root is not None:
        path = Path(root)
    elif os.environ.get("MINARI_DATASETS_PATH"):
        path = Path(os.environ["MINARI_DATASETS_PATH"])
    else:
        path = Path.home() / ".minari" / "datasets"
    if path.exists() and not path.is_dir():
        raise InputError(f"--root {path} is a file; give a directory for Minari's data sets")
    return path


@contextmanager
def _datasets_path(path: Path) -> Iterator[None]:
    """``MINARI_DATASETS_PATH`` set to ``path`` for the block (Minari reads it per call)."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


# ---------------------------------------------------------------------- the export
@dataclass(frozen=True)
class MinariExport:
    """What :func:`export_minari` wrote.

    Attributes
    ----------
    dataset_id
        The Minari id (``minari.load_dataset(dataset_id)``).
    path
        The Minari data set's directory (``<root>/<dataset_id>``).
    root
        Minari's root it was written under (``MINARI_DATASETS_PATH`` to load it).
    reward
        The reward of the transitions.
    env_id
        The Gymnasium id of the recorded environment.
    split
        The exported split (``all``: every split).
    eval_split
        The split of the recorded evaluation environment (None: none recorded).
    episodes, steps
        Episodes (days) and steps (transitions) written.
    sets
        Episodes of each set.
    reward_sum
        Sum of the rewards written (reward units).
    decision_minutes
        Minutes between decisions (None: the paper's one-minute problem).
    seconds
        Wall time of the export (s).
    """

    dataset_id: str
    path: Path
    root: Path
    reward: str
    env_id: str
    split: str
    eval_split: str | None
    episodes: int
    steps: int
    sets: dict[str, int] = field(default_factory=dict)
    reward_sum: float = 0.0
    decision_minutes: int | None = None
    seconds: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        """Plain data (JSON) of the export."""
        return {
            "dataset_id": self.dataset_id,
            "path": str(self.path),
            "root": str(self.root),
            "reward": self.reward,
            "env_id": self.env_id,
            "split": self.split,
            "eval_split": self.eval_split,
            "episodes": self.episodes,
            "steps": self.steps,
            "sets": dict(self.sets),
            "reward_sum": self.reward_sum,
            "decision_minutes": self.decision_minutes,
            "seconds": self.seconds,
        }


def _day_bounds(done: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """First and last row of every day (the rows up to each ``done``)."""
    ends = np.flatnonzero(done).astype(np.int64)
    if not len(ends) or ends[-1] != len(done) - 1:
        raise InputError("transitions must end each day with done: rebuild them")
    starts = np.concatenate(([0], ends[:-1] + 1)).astype(np.int64)
    return starts, ends


def _env_spec(env_id: str, kwargs: dict[str, Any]) -> EnvSpec:
    """The registered spec of ``env_id`` with ``kwargs``, checked to serialise as JSON."""
    import gymnasium as gym
    from gymnasium.envs.registration import EnvSpec

    register_export_environments()
    registered = gym.spec(env_id)
    spec = EnvSpec(
        id=registered.id,
        entry_point=registered.entry_point,
        order_enforce=registered.order_enforce,
        disable_env_checker=registered.disable_env_checker,
        kwargs=kwargs,
    )
    spec.to_json()  # a TypeError here is a bug: the kwargs must be plain data
    return spec


def export_minari(
    directory: str | Path,
    name: str,
    *,
    reward: str = "energy",
    sets: Sequence[str] | None = None,
    split: str = "train",
    root: str | Path | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> MinariExport:
    """Write the transitions of ``reward`` of the data set ``directory`` as the Minari
    data set ``name`` (module doc).

    Parameters
    ----------
    directory
        The data-set directory holding ``transitions-<reward>.npz``.
    name
        The Minari id, ``(namespace/)name-vN``.
    reward
        ``energy`` or ``cost`` (decision transitions), ``pi1`` or ``pi2`` (the paper's).
    sets
        Decision transitions: which of their sets (default every set they hold).
    split
        The split whose days are exported (``train``, ``eval``, ``test``; ``all``).
    root
        Minari's root (default ``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``).
    force
        Replace an existing Minari data set of that id (else refused).
    progress
        ``progress(episodes written, episodes)`` after each chunk.

    Every input is checked before the episodes are written; the data set is written under
    a hidden staging directory of the root and renamed into place, so that a failure
    leaves no partial data set and ``force`` replaces the old one only once the new one
    is complete.
    """
    from simulator.decisions import DecisionConfig
    from simulator.transitions import Transitions, check_reward_kind, transitions_path

    t0 = time.perf_counter()
    kind = check_reward_kind(reward)
    if split not in EXPORT_SPLITS:
        raise InputError(f"--split {split!r}: expected one of {', '.join(EXPORT_SPLITS)}")
    dataset_id = check_dataset_id(name)
    base = minari_root(root)
    target = base / dataset_id
    if target.exists() and not force:
        raise InputError(
            f"Minari data set {dataset_id} already exists in {base}: give another --out "
            "(e.g. a higher -vN) or --force to replace it"
        )
    folder = Path(directory)
    if not folder.is_dir():
        raise InputError(f"data set {folder}: no such directory")
    if not transitions_path(folder, kind).is_file():
        tariff = " --tariff SPEC" if kind == "cost" else ""
        raise InputError(
            f"no transitions-{kind}.npz in {folder}: build them with "
            f"`pumpsched data transitions {folder} --reward {kind}{tariff}`"
        )
    transitions = Transitions.load(folder, kind)
    decision = transitions.is_decision
    if sets is not None and not decision:
        raise InputError(
            f"--sets is for the decision transitions (energy, cost); the {kind} "
            "transitions are the recorded days"
        )
    chosen = tuple(sets) if sets else transitions.sources
    starts, ends = _day_bounds(transitions.done)
    keep = np.ones(len(starts), dtype=bool)
    if decision:
        try:
            keep &= transitions.source_mask(list(chosen))[starts]
        except InputError as exc:
            raise InputError(f"--sets {','.join(chosen)}: the {exc}") from None
    if split != "all":
        keep &= transitions.split_mask(split)[starts]
    if not keep.any():
        where = f"the sets {', '.join(chosen)}" if decision else "the transitions"
        raise InputError(f"no day of split {split!r} in {where} of {folder}")
    rows = np.repeat(keep, ends - starts + 1)  # the rows of the days exported
    # the evaluation environment: the eval split, when training days are exported
    whole = ends - starts + 1 == transitions.rows_per_day
    has_eval = bool((transitions.split_mask("eval")[starts] & whole).any())
    starts, ends = starts[keep], ends[keep]

    dataset_sha = transitions.dataset_sha256
    problem = transitions.problem_config
    env_id = MINARI_DECISION_ENV_ID if decision else MINARI_MINUTE_ENV_ID
    config_names = ("decision", "objective") if decision else ("problem", "rewards")
    kwargs: dict[str, Any] = {
        "dataset": str(folder.resolve()),
        "reward": kind,
        "split": None if split == "all" else split,
        config_names[0]: problem.to_dict(),
        config_names[1]: transitions.reward_config.to_dict(),
        "dataset_sha256": dataset_sha,
    }
    spec = _env_spec(env_id, kwargs)
    eval_split = "eval" if split == "train" and has_eval else None
    eval_spec = None if eval_split is None else _env_spec(env_id, {**kwargs, "split": "eval"})
    observation_space, action_space = _check_environment(spec, transitions)

    if transitions.source is not None:
        set_names = [transitions.sources[int(s)] for s in transitions.source[starts]]
    else:
        set_names = ["recorded"] * len(starts)
    split_names = [SPLITS[int(s)] for s in transitions.split[starts]]
    decision_minutes = problem.decision_minutes if isinstance(problem, DecisionConfig) else None
    step_discount = problem.step_discount if isinstance(problem, DecisionConfig) else None
    reward_sum = float(transitions.reward[rows].astype(np.float64).sum())
    metadata = {
        "pumpsched": {
            "reward": kind,
            "env_id": env_id,
            "source_dataset": str(folder.resolve()),
            "dataset_sha256": dataset_sha,
            "transitions_file": transitions_path(folder, kind).name,
            "sets": list(chosen),
            "split": split,
            "episodes_per_set": _counts(set_names),
            "decision_minutes": decision_minutes,
            "step_discount": step_discount,
            "problem_config": problem.to_dict(),
            "reward_config": transitions.reward_config.to_dict(),
        }
    }
    steps = f"decisions every {decision_minutes} min" if decision else "the paper's minute steps"
    description = (
        f"pumpsched {kind} transitions ({steps}) of the data set {folder.resolve()} "
        f"(sha256 {dataset_sha[:12]}…), split {split}, sets "
        f"{', '.join(chosen or ('recorded',))}; one episode per operating day"
    )
    base.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".pumpsched-export-", dir=base))
    try:
        _write(
            staging, dataset_id, _episodes(transitions, starts, ends), len(starts), spec,
            eval_spec, (observation_space, action_space), description, metadata,
            [{"set": s, "split": p} for s, p in zip(set_names, split_names, strict=True)],
            progress,
        )  # fmt: skip
        _move_into_place(staging, base, dataset_id)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return MinariExport(
        dataset_id=dataset_id,
        path=target,
        root=base,
        reward=kind,
        env_id=env_id,
        split=split,
        eval_split=eval_split,
        episodes=len(starts),
        steps=int(rows.sum()),
        sets=_counts(set_names),
        reward_sum=reward_sum,
        decision_minutes=decision_minutes,
        seconds=round(time.perf_counter() - t0, 1),
    )


def _counts(names: Sequence[str]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for n in names:
        counts[n] = counts.get(n, 0) + 1
    return counts


def _check_environment(spec: EnvSpec, transitions: Transitions) -> tuple[Any, Any]:
    """Make the recorded environment once; its spaces must be the transitions'."""
    import gymnasium as gym

    env = gym.make(spec)
    try:
        observation_space, action_space = env.observation_space, env.action_space
    finally:
        env.close()
    shape = (transitions.stack_index.shape[1], transitions.observations.shape[1])
    n_actions = transitions.problem_config.n_actions
    if (
        not isinstance(observation_space, gym.spaces.Box)
        or observation_space.shape != shape
        or not isinstance(action_space, gym.spaces.Discrete)
        or int(action_space.n) != n_actions
    ):
        raise InputError(
            f"the environment {spec.id} observes {observation_space} and acts in "
            f"{action_space}; the transitions hold stacks of {shape} and {n_actions} actions: "
            "they were built for another plant (the environments simulate the reference)"
        )
    return observation_space, action_space


def _episodes(
    transitions: Transitions, starts: NDArray[np.int64], ends: NDArray[np.int64]
) -> Iterator[Any]:
    """Minari's episode buffers of the days ``starts[i] … ends[i]`` (module doc), lazily."""
    from minari.data_collector.episode_buffer import (  # type: ignore[import-untyped]
        EpisodeBuffer,
    )

    per_day = transitions.rows_per_day
    for first, last in zip(starts.tolist(), ends.tolist(), strict=True):
        rows = np.arange(first, last + 1)
        observations = np.concatenate(
            (transitions.obs(rows), transitions.next_obs(rows[-1:])), axis=0
        )
        # the last day of a set that ends within a day (the paper's transitions of a cut
        # set) is truncated, not terminated; a decision day is always whole
        cut = last == len(transitions) - 1 and len(rows) < per_day and not transitions.is_decision
        terminations = transitions.done[rows] & (not cut)
        truncations = np.zeros(len(rows), dtype=bool)
        truncations[-1] = cut
        infos = None
        if transitions.next_mask is not None:
            at_midnight = np.ones((1, transitions.next_mask.shape[1]), dtype=bool)
            infos = {"action_mask": np.concatenate((at_midnight, transitions.next_mask[rows]))}
        yield EpisodeBuffer(
            options={"day": str(np.datetime64(int(transitions.day[first]), "D"))},
            observations=observations,
            actions=transitions.action[rows].astype(np.int64),
            rewards=transitions.reward[rows],
            terminations=terminations,
            truncations=truncations,
            infos=infos,
        )


def _write(
    staging: Path,
    dataset_id: str,
    buffers: Iterator[Any],
    n_episodes: int,
    spec: EnvSpec,
    eval_spec: EnvSpec | None,
    spaces: tuple[Any, Any],
    description: str,
    metadata: dict[str, Any],
    episode_metadata: Sequence[dict[str, Any]],
    progress: Progress | None,
) -> None:
    """Create the Minari data set ``dataset_id`` under the root ``staging`` and fill it,
    :data:`_CHUNK_EPISODES` episodes at a time (``spaces``: observation and action)."""
    import warnings
    from importlib.metadata import PackageNotFoundError, version

    import minari  # type: ignore[import-untyped]

    try:
        requirements: list[str] | None = [f"pumpsched=={version('pumpsched')}"]
    except PackageNotFoundError:
        requirements = None
    with _datasets_path(staging), warnings.catch_warnings():
        # Minari warns of each field left empty (author e-mail, code permalink, …)
        warnings.simplefilter("ignore", UserWarning)
        created = minari.create_dataset_from_buffers(
            dataset_id,
            [],
            env=spec,
            eval_env=eval_spec,
            observation_space=spaces[0],
            action_space=spaces[1],
            algorithm_name="pumpsched data transitions",
            author="pumpsched",
            description=description,
            requirements=requirements,
            data_format="hdf5",
        )
        written = 0
        chunk: list[Any] = []
        for buffer in buffers:
            chunk.append(buffer)
            if len(chunk) == _CHUNK_EPISODES or written + len(chunk) == n_episodes:
                created.update_dataset_from_buffer(chunk)
                written += len(chunk)
                chunk = []
                if progress is not None:
                    progress(written, n_episodes)
        created.storage.update_episode_metadata(episode_metadata, range(n_episodes))
        created.storage.update_metadata(metadata)


def _move_into_place(staging: Path, base: Path, dataset_id: str) -> None:
    """Rename the staged data set to ``base/dataset_id`` (an old one is moved out first),
    creating its Minari namespace under ``base`` if it has one."""
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.namespace import (  # type: ignore[import-untyped]
        create_namespace,
        list_local_namespaces,
    )

    namespace = parse_dataset_id(dataset_id)[0]
    if namespace is not None:
        with _datasets_path(base):
            if namespace not in list_local_namespaces():
                create_namespace(namespace)
    target = base / dataset_id
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.exists():
        os.replace(target, staging / ".replaced")
    os.replace(staging / dataset_id, target)


register_export_environments()
