"""The grid runner behind the sweep commands: train and evaluate many runs, resumably.

A sweep is a list of :class:`Task` s, each one of

* a named training run (:class:`Run`: a :class:`~policies.training.TrainConfig` and the
  name of its run directory): it is trained (:func:`policies.training.train`) unless its
  directory already holds ``policy.pt``, continued from ``checkpoint.pt`` if it holds
  one (``--resume``), and then evaluated (:func:`policies.evaluation.evaluate`) on the
  chosen days; or
* a baseline: the recorded operation replayed (``"recorded"``) or the perfect-foresight
  optimum (``"optimum"``, :func:`policies.optimum.optimum_days`, its schedules evaluated
  like any policy).

:func:`run_task` does one task and returns a :class:`TaskResult`: JSON data (the
evaluation's totals, the training's figures, for a run the final mean \\|Q\\| on a sample of
the evaluated days' recorded observations and the learning curve of ``metrics.jsonl``)
and the :class:`~policies.evaluation.Evaluation` itself (for the reports). It also writes,
in the task's directory,

``training.json``
    how the run was trained in its last attempt (trained / resumed from step k /
    restarted), its wall time and the artifact's SHA-256;
``evaluation-days.parquet``, ``evaluation-arrays.npz``
    the evaluation's per-day table and its levels and actions per step;
``result.json``
    the JSON data, written last and atomically: a task whose ``result.json`` holds the
    same key (configuration, evaluated days, data set and artifact hashes) is not done
    again, its result is read back.

So a sweep that was killed continues where it stopped when run again with the same
arguments: finished tasks are read back, half-trained runs resume from their checkpoint,
runs killed before their first checkpoint start again.

:func:`execute` runs the tasks with one progress bar (tqdm): in local worker processes
(:class:`concurrent.futures.ProcessPoolExecutor`, ``spawn``; ``workers=0`` runs them in
this process) or as Ray tasks (``ray_address``: ``"local"`` starts a Ray instance on this
machine with ``workers`` CPUs, anything else is given to ``ray.init(address=…)``; the
cluster's nodes need pumpsched installed and the data and output paths on a shared file
system). Every worker trains with one torch thread.
"""

from __future__ import annotations

import concurrent.futures
import json
import logging
import math
import multiprocessing
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from policies.catalog import SHIELD_PREFIX, load_policy
from policies.evaluation import RECORDED, EvalConfig, Evaluation, evaluate
from policies.learners import Learner
from policies.shield import SafetyShield
from policies.training import TrainConfig, train
from simulator.dataset import Dataset, read_dataset
from simulator.env import DayEpisodes, EnvConfig
from simulator.errors import InputError
from simulator.files import file_sha256, write_atomically
from simulator.objective import is_objective
from simulator.problem import ProblemConfig
from simulator.transitions import Transitions, dataset_transitions

__all__ = [
    "BASELINES",
    "OPTIMUM",
    "RESULT",
    "EvalSpec",
    "Run",
    "Task",
    "TaskResult",
    "execute",
    "jsonable",
    "learning_curve",
    "prepare_dataset",
    "run_task",
]

RESULT = "result.json"
TRAINING = "training.json"
EVAL_DAYS = "evaluation-days.parquet"
EVAL_ARRAYS = "evaluation-arrays.npz"
RESULT_FORMAT = "pumpsched-sweep-result"
RESULT_VERSION = 1
#: The baseline of the perfect-foresight optimum.
OPTIMUM = "optimum"
#: The baselines a :class:`Task` can name.
BASELINES: tuple[str, ...] = (RECORDED, OPTIMUM)
#: Seed of the sample of evaluation observations the final \|Q\| is measured on (the same
#: states for every run).
Q_SAMPLE_SEED = 20_240_601

_POLICY = "policy.pt"
_CHECKPOINT = "checkpoint.pt"
_METRICS = "metrics.jsonl"
_RUN = "run.json"


def jsonable(value: object) -> Any:  # noqa: ANN401 - JSON data of any shape
    """``value`` as strict JSON data: numpy scalars as numbers, paths as strings, tuples as
    lists, NaN and infinities as None."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, str | int | bool):
        return value
    return str(value)


@dataclass(frozen=True)
class Run:
    """A named training run: its configuration and the name of its directory.

    ``labels`` are JSON data the sweep groups by (e.g. ``{"strategy": "nstep"}``); they
    are copied into the result.
    """

    name: str
    config: TrainConfig
    labels: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        name = self.name
        if not name or name in (".", "..") or "/" in name or "\\" in name or name.startswith("."):
            raise InputError(f"run name {name!r}: give a plain directory name")


@dataclass(frozen=True)
class EvalSpec:
    """Which days every task is evaluated on.

    Parameters
    ----------
    split
        ``"eval"`` (the evaluation year) or ``"test"``.
    days
        The first this many days of the split (None: all of them).
    q_sample
        Recorded observations of those days the final \\|Q\\| is averaged over.
    """

    split: str = "eval"
    days: int | None = None
    q_sample: int = 512

    def __post_init__(self) -> None:
        if self.split not in ("eval", "test"):
            raise InputError(f"--split {self.split!r}: expected eval or test")
        if self.days is not None and (isinstance(self.days, bool) or self.days < 1):
            raise InputError(f"--eval-days {self.days!r}: give a number of days >= 1")
        if self.q_sample < 1:
            raise InputError(f"q_sample {self.q_sample!r}: give >= 1")

    def day_indices(self, dataset: Dataset, problem: ProblemConfig | None = None) -> list[int]:
        """The episode indices of the evaluated days; InputError if the split is shorter."""
        episodes = DayEpisodes(dataset.frame, self.split, problem or ProblemConfig())
        if self.days is None:
            return list(range(len(episodes)))
        if self.days > len(episodes):
            raise InputError(
                f"--eval-days {self.days}: the {self.split} split of {dataset.path} has only "
                f"{len(episodes)} complete days"
            )
        return list(range(self.days))


@dataclass(frozen=True)
class Task:
    """One unit of a sweep: a training run or a baseline, and where it writes.

    Exactly one of ``run`` and ``baseline`` (one of :data:`BASELINES`) is given.
    ``directory`` is the run (or baseline) directory; ``cache_dir`` the directory where the
    grid's ``simil-rem`` runs share the k-NN policy's collected transitions (None: each
    run collects its own). ``shielded``: a run is also evaluated behind the safety shield
    (its figures and the shield's interventions per day under ``"shielded"``).
    """

    data_dir: str
    directory: str
    spec: EvalSpec
    run: Run | None = None
    baseline: str | None = None
    cache_dir: str | None = None
    shielded: bool = False

    def __post_init__(self) -> None:
        if (self.run is None) == (self.baseline is None):
            raise InputError("a task is either a run or a baseline")
        if self.baseline is not None and self.baseline not in BASELINES:
            raise InputError(f"baseline {self.baseline!r}: expected one of {', '.join(BASELINES)}")

    @property
    def name(self) -> str:
        """The run's name, or the baseline's."""
        if self.run is not None:
            return self.run.name
        assert self.baseline is not None
        return self.baseline


@dataclass(frozen=True)
class TaskResult:
    """What a task gives back: its JSON data and its evaluation."""

    name: str
    result: dict[str, Any]
    evaluation: Evaluation


# ---------------------------------------------------------------------- preparation
def prepare_dataset(data_dir: str | Path, rewards: Sequence[str]) -> Dataset:
    """Read the set (its hash checked) and make sure its transitions of ``rewards`` are saved.

    Done once before the tasks start, so that workers do not build the same file at once.
    """
    dataset = read_dataset(data_dir)
    assert dataset.path is not None
    for kind in dict.fromkeys(rewards):
        if is_objective(kind):  # decision sets: played in the simulator, built once
            _objective_sets(dataset, kind)
            continue
        try:
            Transitions.load(dataset.path, kind)
        except (InputError, OSError):
            dataset_transitions(dataset, kind).save(dataset.path)
    return dataset


def _objective_sets(dataset: Dataset, kind: str) -> None:
    """The decision sets of ``kind`` with their default settings, unless already built."""
    from policies.collection import (
        CollectionConfig,
        build_decision_sets,
        objective_config,
        save_decision_sets,
    )
    from simulator.decisions import DecisionConfig

    assert dataset.path is not None
    try:
        if Transitions.load(dataset.path, kind).is_decision:
            return
    except (InputError, OSError):
        pass
    collection = CollectionConfig()
    transitions, eta = build_decision_sets(
        dataset, DecisionConfig(), objective_config(kind), collection
    )
    save_decision_sets(dataset.path, transitions, eta, collection)


def learning_curve(path: str | Path) -> list[dict[str, float]]:
    """The ``train`` lines of a ``metrics.jsonl``: step and the logged figures (loss, q_mean…)."""
    file = Path(path)
    if not file.is_file():
        return []
    curve = []
    for line in file.read_text().splitlines():
        record = json.loads(line)
        if record.get("kind") == "train":
            curve.append(
                {
                    k: float(v)
                    for k, v in record.items()
                    if k != "kind" and isinstance(v, int | float) and not isinstance(v, bool)
                }
            )
    return curve


# ---------------------------------------------------------------------- one task
def _expected_run(config: TrainConfig, dataset_sha256: str) -> dict[str, Any]:
    """What :func:`policies.training.train` writes as ``run.json`` for ``config``."""
    data: dict[str, Any] = json.loads(
        json.dumps({"config": asdict(config), "dataset_sha256": dataset_sha256})
    )
    return data


def _read_json(path: Path) -> Any:  # noqa: ANN401 - JSON data
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _write_json(path: Path, data: object) -> None:
    text = json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n"
    write_atomically(path, lambda tmp: tmp.write_text(text))


def _ensure_trained(task: Task, dataset: Dataset) -> dict[str, Any]:
    """Train the task's run unless its artifact exists; how it went (``training.json``)."""
    assert task.run is not None
    config, folder = task.run.config, Path(task.directory)
    expected = _expected_run(config, dataset.sha256)
    stored = _read_json(folder / _RUN)
    other = (
        f"{folder} holds a run of another configuration or data set "
        "(remove it, or use another --out)"
    )
    if (folder / _POLICY).is_file():
        if stored != expected:
            raise InputError(other)
        info = _read_json(folder / TRAINING)
        policy_sha = file_sha256(folder / _POLICY)
        if not isinstance(info, dict) or info.get("policy_sha256") != policy_sha:
            info = {"steps": config.steps, "seconds": None, "policy_sha256": policy_sha}
        return {**info, "status": "skipped", "previous_status": info.get("status")}
    resume = (folder / _CHECKPOINT).is_file()
    status, from_step = "trained", 0
    if resume:
        if stored != expected:
            raise InputError(other)
        status = "resumed"
        from_step = int(torch.load(folder / _CHECKPOINT, weights_only=True)["step"])
    elif folder.exists() and any(folder.iterdir()):
        if stored != expected:
            raise InputError(other)
        shutil.rmtree(folder)  # killed before its first checkpoint: start it again
        status = "restarted"
    t0 = time.perf_counter()
    result = train(task.data_dir, folder, config, resume=resume, cache_dir=task.cache_dir)
    info = {
        "status": status,
        "resumed_from_step": from_step,
        "steps": result.steps,
        "seconds": time.perf_counter() - t0,
        "update_seconds": result.seconds,
        "prepare_seconds": result.notes.get("prepare_seconds"),
        "last_train": result.last_train,
        "notes": {k: v for k, v in result.notes.items() if k != "prepare_seconds"},
        "policy_sha256": file_sha256(folder / _POLICY),
    }
    _write_json(folder / TRAINING, info)
    return info


def _store(folder: Path, result: dict[str, Any], evaluation: Evaluation) -> None:
    """Write the evaluation's files, then ``result.json`` (last: it marks the task done)."""

    def write_arrays(tmp: Path) -> None:
        with tmp.open("wb") as handle:
            np.savez(handle, levels_m=evaluation.levels_m, actions=evaluation.actions)

    write_atomically(folder / EVAL_DAYS, lambda tmp: evaluation.days.to_parquet(tmp))
    write_atomically(folder / EVAL_ARRAYS, write_arrays)
    _write_json(folder / RESULT, result)


def _cached(folder: Path, key: Mapping[str, Any], name: str) -> TaskResult | None:
    """The stored result of ``folder`` if it was made with ``key``."""
    result = _read_json(folder / RESULT)
    if not isinstance(result, dict) or result.get("key") != jsonable(key):
        return None
    try:
        days = pd.read_parquet(folder / EVAL_DAYS)
        with np.load(folder / EVAL_ARRAYS, allow_pickle=False) as arrays:
            levels, actions = arrays["levels_m"], arrays["actions"]
    except (OSError, ValueError, KeyError):
        return None
    evaluation = Evaluation(
        name, result["evaluation"]["split"], days, float(result["evaluation"]["seconds"] or 0.0),
        levels, actions,
    )  # fmt: skip
    return TaskResult(name, result, evaluation)


def _q_figures(
    learner: Learner, dataset: Dataset, spec: EvalSpec, days: Sequence[int], kind: str
) -> dict[str, float | int]:
    """Mean \\|Q(s, a)\\| over all actions, and the mean of max_a Q(s, a), on a fixed sample
    of the recorded observations of the evaluated days."""
    assert dataset.path is not None
    problem = ProblemConfig()
    transitions = Transitions.load(dataset.path, kind)
    starts = DayEpisodes(dataset.frame, spec.split, problem).starts[list(days)]
    rows = (starts[:, None] + np.arange(problem.episode_steps)[None, :]).reshape(-1)
    rng = np.random.default_rng(Q_SAMPLE_SEED)
    picked = np.sort(rng.choice(rows, size=min(spec.q_sample, len(rows)), replace=False))
    q = learner.q_values(transitions.obs(picked)).astype(np.float64)
    return {
        "q_abs_mean": float(np.abs(q).mean()),
        "q_greedy_mean": float(q.max(axis=1).mean()),
        "q_sample": len(picked),
    }


def _spec_key(spec: EvalSpec, days: Sequence[int]) -> dict[str, Any]:
    return {"split": spec.split, "days": list(days), "q_sample": spec.q_sample}


def _train_and_evaluate(task: Task) -> TaskResult:
    assert task.run is not None
    run, spec, folder = task.run, task.spec, Path(task.directory)
    dataset = read_dataset(task.data_dir)
    days = spec.day_indices(dataset)
    training = _ensure_trained(task, dataset)
    key = {
        "config": asdict(run.config),
        "eval": _spec_key(spec, days),
        "dataset_sha256": dataset.sha256,
        "policy_sha256": training["policy_sha256"],
        **({"shielded": True} if task.shielded else {}),
    }
    cached = _cached(folder, key, run.name)
    if cached is not None:  # evaluated before: read back, with this call's training status
        return replace(cached, result={**cached.result, "training": training, "cached": True})
    learner = Learner.load(folder / _POLICY)
    policy, _ = load_policy(str(folder / _POLICY))  # a decision learner acts on its grid
    assert callable(policy)
    minute_reward = "pi1" if run.config.objective else run.config.reward
    eval_config = EvalConfig(split=spec.split, env=replace(EnvConfig(), reward=minute_reward))
    evaluation = evaluate(policy, dataset, eval_config, days=days, name=run.name)
    shielded: dict[str, Any] | None = None
    if task.shielded:
        shield, _ = load_policy(SHIELD_PREFIX + str(folder / _POLICY))
        assert isinstance(shield, SafetyShield)
        behind = evaluate(shield, dataset, eval_config, days=days, name=SHIELD_PREFIX + run.name)
        shielded = {
            "evaluation": behind.totals(),
            "interventions_per_day": float(shield.interventions.mean()),
            "overrides_per_day": float(shield.overrides.mean()),
            "interventions": int(shield.total_interventions),
            "rescues": int(shield.rescues.sum()),
            "stops": int(shield.stops.sum()),
        }
    config = asdict(run.config)
    result: dict[str, Any] = {
        "format": RESULT_FORMAT,
        "version": RESULT_VERSION,
        "name": run.name,
        "kind": "run",
        "key": key,
        "labels": dict(run.labels),
        "algo": run.config.algo,
        "reward": run.config.reward,
        "replay": run.config.replay,
        "seed": run.config.seed,
        "steps": run.config.steps,
        "rho": run.config.rho if run.config.algo == "simil-rem" else None,
        "config": config,
        "directory": str(folder),
        "policy": str(folder / _POLICY),
        "training": training,
        "evaluation": evaluation.totals(),
        "eval_seconds": evaluation.seconds,
        **(
            {"value_check": training.get("notes", {}).get("value_check")}
            if run.config.objective
            else _q_figures(learner, dataset, spec, days, run.config.reward)
        ),
        "shielded": shielded,
        "learning_curve": learning_curve(folder / _METRICS),
    }
    result = jsonable(result)
    _store(folder, result, evaluation)
    return TaskResult(run.name, {**result, "cached": False}, evaluation)


def _baseline(task: Task) -> TaskResult:
    assert task.baseline is not None
    spec, folder, name = task.spec, Path(task.directory), task.baseline
    dataset = read_dataset(task.data_dir)
    days = spec.day_indices(dataset)
    key = {"baseline": name, "eval": _spec_key(spec, days), "dataset_sha256": dataset.sha256}
    cached = _cached(folder, key, name)
    if cached is not None:
        return replace(cached, result={**cached.result, "cached": True})
    config = EvalConfig(split=spec.split)
    extra: dict[str, Any] = {}
    t0 = time.perf_counter()
    if name == RECORDED:
        evaluation = evaluate(RECORDED, dataset, config, days=days, name=name)
    else:
        from policies.optimum import optimum_days

        solved = optimum_days(dataset, spec.split, days)
        solve_seconds = [d.schedule.solve_seconds for d in solved]
        schedules = np.stack([d.schedule.plan.actions for d in solved]).astype(np.int64)
        evaluation = evaluate(schedules, dataset, config, days=days, name=name)
        extra["optimum"] = {
            "feasible_days": sum(d.feasible for d in solved),
            "infeasible_dates": [d.date for d in solved if not d.feasible],
            "solve_seconds_total": float(sum(solve_seconds)),
            "solve_seconds_max": float(max(solve_seconds)),
            "days": [d.as_dict() for d in solved],
        }
    result = jsonable(
        {
            "format": RESULT_FORMAT,
            "version": RESULT_VERSION,
            "name": name,
            "kind": "baseline",
            "key": key,
            "directory": str(folder),
            "evaluation": evaluation.totals(),
            "eval_seconds": evaluation.seconds,
            "seconds": time.perf_counter() - t0,
            **extra,
        }
    )
    _store(folder, result, evaluation)
    return TaskResult(name, {**result, "cached": False}, evaluation)


def run_task(task: Task) -> TaskResult:
    """Do one task (train if needed, evaluate, or a baseline) with one torch thread."""
    torch.set_num_threads(1)
    if task.run is not None:
        return _train_and_evaluate(task)
    return _baseline(task)


# ---------------------------------------------------------------------- executors
def _init_worker() -> None:
    torch.set_num_threads(1)


def _raise_failures(tasks: Sequence[Task], errors: Mapping[int, BaseException]) -> None:
    if not errors:
        return
    index, first = min(errors.items())
    names = ", ".join(tasks[i].name for i in sorted(errors))
    message = f"{len(errors)} of {len(tasks)} tasks failed ({names}); {tasks[index].name}: {first}"
    if isinstance(first, InputError):
        raise InputError(message) from first
    raise RuntimeError(message) from first


def _run_local(tasks: Sequence[Task], workers: int, bar: tqdm) -> list[TaskResult | None]:
    results: list[TaskResult | None] = [None] * len(tasks)
    errors: dict[int, BaseException] = {}
    if workers == 0:
        for i, task in enumerate(tasks):
            bar.set_postfix_str(task.name)
            try:
                results[i] = run_task(task)
            except Exception as exc:  # the others go on; reported at the end
                errors[i] = exc
            bar.update(1)
        _raise_failures(tasks, errors)
        return results
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(
        max_workers=min(workers, len(tasks)), mp_context=context, initializer=_init_worker
    ) as pool:
        futures = {pool.submit(run_task, task): i for i, task in enumerate(tasks)}
        try:
            for future in concurrent.futures.as_completed(futures):
                i = futures[future]
                try:
                    results[i] = future.result()
                except Exception as exc:  # the others go on; reported at the end
                    errors[i] = exc
                bar.set_postfix_str(tasks[i].name)
                bar.update(1)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    _raise_failures(tasks, errors)
    return results


def _run_ray(
    tasks: Sequence[Task], address: str, workers: int, bar: tqdm
) -> list[TaskResult | None]:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - ray is a dependency
        raise InputError(f"--ray {address}: Ray is not installed ({exc})") from exc
    own = not ray.is_initialized()
    if own:
        try:
            if address == "local":
                ray.init(
                    address="local", num_cpus=max(1, workers), include_dashboard=False,
                    logging_level=logging.WARNING, log_to_driver=False,
                )  # fmt: skip
            else:
                ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise InputError(f"--ray {address}: cannot connect to a Ray cluster ({exc})") from exc
    results: list[TaskResult | None] = [None] * len(tasks)
    errors: dict[int, BaseException] = {}
    try:
        remote = ray.remote(num_cpus=1)(run_task)
        refs = {remote.remote(task): i for i, task in enumerate(tasks)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                i = refs[ref]
                try:
                    results[i] = ray.get(ref)
                except Exception as exc:  # a RayTaskError is also the task's exception class
                    errors[i] = exc
                bar.set_postfix_str(tasks[i].name)
                bar.update(1)
    finally:
        if own:
            ray.shutdown()
    _raise_failures(tasks, errors)
    return results


def execute(
    tasks: Sequence[Task],
    *,
    workers: int = 2,
    ray_address: str | None = None,
    description: str = "runs",
) -> list[TaskResult]:
    """Run every task (:func:`run_task`) and return their results in the order of ``tasks``.

    ``workers`` local processes (0: in this process), or Ray tasks when ``ray_address`` is
    given (``"local"``: a new Ray instance on this machine with ``workers`` CPUs). A task
    that fails does not stop the others; the first failure is raised at the end (an
    :class:`InputError` as an InputError), naming every failed task.
    """
    if workers < 0:
        raise InputError(f"--workers {workers}: give >= 0 (0: run in this process)")
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise InputError(f"task names must be distinct: {names}")
    directories = [str(Path(t.directory).resolve()) for t in tasks]
    if len(set(directories)) != len(directories):
        raise InputError("tasks must have distinct directories")
    if not tasks:
        return []
    with tqdm(
        total=len(tasks), unit="task", desc=description, disable=None, file=sys.stderr
    ) as bar:
        if ray_address is not None:
            results = _run_ray(tasks, ray_address, workers, bar)
        else:
            results = _run_local(tasks, workers, bar)
    done = [r for r in results if r is not None]
    assert len(done) == len(tasks)
    return done
