"""Training runs: a request checked against its data set and queued for a worker.

Everything that would make the run fail in the worker is refused here, before a row is
written, as a 422 naming the field (``options.k_candidates``; docs/service.md, "What is
checked at submission"):

the request
    an unknown data set (404); whatever :class:`policies.training.TrainConfig` refuses; an
    option of the wrong type (a boolean for a number, ``sets`` not a list of names); an
    option the run would not use (:func:`_check_used`: the table
    :data:`policies.training.OPTION_USERS` of the algorithms and rewards that use each,
    and what another option turns off, :func:`policies.training.unused_option`); the
    upper bounds TrainConfig leaves open (:func:`_check_ranges`: ``k``/``k_candidates`` at
    most :data:`MAX_K`, ``k_days``/``select_days`` at most the training days, …); whatever
    the learner's configuration refuses (:func:`_check_learner`, given the very overrides
    the worker gives it: a learning rate of 0 …);
the data set
    no complete training day, fewer evaluation days than ``eval_days``, its files changed
    or unreadable since it was registered;
``simil-rem`` (Π1, Π2)
    ``k``, or the largest of ``k_candidates``, above the demonstrations the k-NN policy
    votes among, and an automatic k on fewer than 2 training days (:func:`_check_simil`,
    with :mod:`policies.simil`'s own functions on the set's rows);
``fbc``
    a quantile that keeps none of the training days;
the objective rewards (``energy``, ``cost``)
    the decision transitions the worker will learn from — those saved beside the data
    set, else the default sets it builds — must hold ``sets`` (and ``fill``
    among those learned from, for ``fill_from``) and decide every ``decision_minutes``;
    the worker builds them without a tariff, which ``cost`` needs (:func:`_check_objective`).

The checks that read the data set's files run after the session's transaction has ended
(nothing is written before them), so that SQLite's write lock is not held meanwhile:
:func:`submit_training_run` takes a session with no transaction open, and the caller
commits the row it adds (the route does; see its docstring).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy.orm import Session

from app import crud
from app.errors import FieldError, NotFoundError
from app.models import DataSet, TrainingRun
from app.schemas import MAX_STEPS, OPTION_FIELDS, RUN_FIELDS, TrainingRunCreate
from app.settings import Settings
from policies.collection import SETS, CollectionConfig, eta_path, objective_config
from policies.learners import LEARNERS
from policies.simil import Demonstrations, validation_days
from policies.training import SIMIL_REM, TrainConfig, learner_overrides, unused_option
from simulator.dataset import DATA_FILE, MANIFEST_FILE
from simulator.decisions import DecisionConfig
from simulator.env import complete_day_starts
from simulator.errors import InputError
from simulator.network import TankConfig
from simulator.problem import ProblemConfig
from simulator.transitions import TRANSITIONS_FORMAT, TRANSITIONS_VERSION, transitions_path

__all__ = ["MAX_K", "MAX_K_CANDIDATES", "submit_training_run", "train_config"]

_OPTION = re.compile(r"--([a-z][a-z-]*)")
_LEARNER_FIELD = re.compile(r"^learner ([a-z_]+) ")
_NS_PER_DAY = 86_400 * 10**9
#: The columns of ``operation.parquet`` the SIMIL check reads (its demonstrations and days).
_SIMIL_COLUMNS = ("timestamp", "split", "tank_level_m", "demand_m3h", "pump")


def train_config(run: TrainingRun) -> TrainConfig:
    """The :class:`TrainConfig` of a training-run row."""
    return TrainConfig(**{name: getattr(run, name) for name in RUN_FIELDS}, **run.options)


def _check_types(options: dict[str, Any]) -> None:
    """What TrainConfig would take for another type: a boolean (JSON ``true`` is a number
    to Python's ``isinstance``: ``learning_rate: true`` would train at 1.0), and ``sets``
    that is not a list of names (``null`` would be a TypeError naming no field)."""
    for name, value in options.items():
        if isinstance(value, bool):
            raise FieldError(
                f"options.{name}", f"options.{name} {value!r}: give a number, not a boolean"
            )
    sets = options.get("sets", [])
    if not (isinstance(sets, list) and all(isinstance(s, str) for s in sets)):
        raise FieldError(
            "options.sets", f"options.sets {sets!r}: give a list of set names ({', '.join(SETS)})"
        )


def _option(name: str) -> str:
    return f"options.{name}"


def _check_used(
    config: TrainConfig, given: set[str], sources: tuple[str, ...] | None = None
) -> None:
    """An option ``given`` that the run would not use, a valid value it would silently
    ignore (:func:`policies.training.unused_option`): 422 naming it and the runs that use
    it. ``sources``: the sets of the decision transitions the run learns from, once known."""
    found = unused_option(config, sorted(given), sources, label=_option)
    if found is not None:
        name, message = found
        raise FieldError(_option(name), message)


def _config(request: TrainingRunCreate) -> TrainConfig:
    unknown = sorted(set(request.options) - set(OPTION_FIELDS))
    if unknown:
        raise FieldError(
            "options",
            f"options: unknown {', '.join(map(repr, unknown))}; known: "
            f"{', '.join(OPTION_FIELDS) or 'none'}",
        )
    _check_types(request.options)
    try:
        return TrainConfig(**request.model_dump(include=set(RUN_FIELDS)), **request.options)
    except InputError as exc:
        # TrainConfig names the command-line option (--eval-every): the field it stands for.
        option = _OPTION.search(str(exc))
        name = option.group(1).replace("-", "_") if option else ""
        field = name if name in RUN_FIELDS else f"options.{name}" if name else "options"
        raise FieldError(field, str(exc)) from exc
    except (TypeError, ValueError) as exc:  # an option of a type TrainConfig cannot compare
        raise FieldError("options", f"options: {exc}") from exc


#: The most neighbours SIMIL may vote with (``k``, ``k_candidates``).
MAX_K = 1000
#: The most k values one selection compares.
MAX_K_CANDIDATES = 50
#: Upper bounds of the options TrainConfig checks only from below (None: unset is fine).
_UPPER: dict[str, float] = {
    "rho": 1000.0,
    "behaviour_steps": MAX_STEPS,
    "select_every": MAX_STEPS,
    "target_update_interval": MAX_STEPS,
    "batch_size": 65_536,
    "learning_rate": 1.0,
    "target_tau": 1.0,
    "huber_delta": 1e6,
    "cql_alpha": 1000.0,
    "n_step": 1440,
    # a level above the tank's top: no fill decision would be learned from
    "fill_from": TankConfig().max_level_m,
}


def _too_large(name: str, value: object, high: float, why: str = "") -> FieldError:
    return FieldError(f"options.{name}", f"options.{name} {value!r}: give at most {high:g}{why}")


def _check_ranges(dataset: DataSet, config: TrainConfig, given: set[str]) -> None:
    """The bounds TrainConfig leaves open, some relative to ``dataset``, of the options
    ``given`` (the defaults suit any data set): 422 naming the option."""
    train_days = int(dataset.days_per_split.get("train", 0))
    for name, high in _UPPER.items():
        value = getattr(config, name, None) if name in given else None
        if isinstance(value, int | float) and not isinstance(value, bool) and value > high:
            raise _too_large(name, value, high)
    if "k" in given and config.k is not None and config.k > MAX_K:
        raise _too_large("k", config.k, MAX_K)
    if len(config.k_candidates) > MAX_K_CANDIDATES:
        raise FieldError(
            "options.k_candidates",
            f"options.k_candidates: {len(config.k_candidates)} values, at most {MAX_K_CANDIDATES}",
        )
    if "k_candidates" in given and max(config.k_candidates) > MAX_K:
        raise _too_large("k_candidates", list(config.k_candidates), MAX_K)
    for name in ("k_days", "select_days"):
        value = getattr(config, name, None) if name in given else None
        if value is not None and value > train_days:
            raise _too_large(name, value, train_days, " (the data set's complete training days)")
    if config.algo == "fbc":  # policies.learners.imitation.top_days keeps ⌈q/100 · D⌉ days
        kept = math.ceil(config.fbc_quantile / 100.0 * train_days - 1e-9)
        if kept < 1:
            raise FieldError(
                "options.fbc_quantile",
                f"options.fbc_quantile {config.fbc_quantile!r}: it keeps {kept} of the data "
                f"set's {train_days} complete training days (the top q %); give a larger q",
            )


def _check_learner(config: TrainConfig) -> None:
    """The learner's configuration with the overrides the worker gives it
    (``policies.training.learner_overrides``: the run's learning rate, batch, τ …, and the
    objective problem's own), built as :func:`policies.learners.make_learner` builds it,
    so that its checks (a learning rate > 0 …) run now instead of in the worker. The
    worker gives ``simil-rem``, ``fbc`` and ``topr`` on the paper's rewards none of these
    options (their learners keep their defaults): :func:`_check_used` refused them
    before."""
    algo = "rem" if config.algo == SIMIL_REM else config.algo
    try:
        replace(LEARNERS[algo].config_class(), **learner_overrides(config))
    except InputError as exc:
        found = _LEARNER_FIELD.match(str(exc))
        name = found.group(1) if found else ""
        field = f"options.{name}" if name in OPTION_FIELDS else "options"
        raise FieldError(field, f"{field}: {exc}") from exc


def _check_dataset(dataset: DataSet, config: TrainConfig) -> None:
    train_days = dataset.days_per_split.get("train", 0)
    if train_days < 1:
        raise FieldError(
            "dataset_id",
            f"dataset_id {dataset.id!r}: the data set has no complete operating day in its "
            "train split (year 1); a training run needs at least one",
        )
    eval_days = dataset.days_per_split.get("eval", 0)
    if config.eval_days > eval_days:
        raise FieldError(
            "eval_days",
            f"eval_days {config.eval_days}: data set {dataset.id!r} holds {eval_days} complete "
            f"days in its eval split (year 2); give at most {eval_days}",
        )


def _check_files(dataset: DataSet, folder: Path) -> None:
    """The data set's manifest as the worker checks it first: readable, with the
    registered hash."""
    try:
        sha256 = json.loads((folder / MANIFEST_FILE).read_text()).get("sha256")
    except (OSError, ValueError, AttributeError) as exc:
        raise FieldError(
            "dataset_id", f"dataset_id {dataset.id!r}: the data set's files are unreadable ({exc})"
        ) from exc
    if sha256 != dataset.sha256:
        raise FieldError(
            "dataset_id",
            f"dataset_id {dataset.id!r}: the data set's files changed since it was registered",
        )


def _check_simil(folder: Path, config: TrainConfig) -> None:
    """``simil-rem`` on the paper's rewards: k (or the largest candidate) at most the
    demonstrations the k-NN policy votes among — those left after the automatic choice
    holds out its days — and that choice possible at all (2 training days or more).
    Built with the worker's own functions (:meth:`Demonstrations.from_frame`,
    :func:`validation_days`) on the rows of the data set's file."""
    if config.algo != SIMIL_REM or config.objective:
        return
    try:
        frame = pd.read_parquet(folder / DATA_FILE, columns=list(_SIMIL_COLUMNS))
    except (OSError, ValueError) as exc:
        raise FieldError("dataset_id", f"dataset_id: the data set's {DATA_FILE}: {exc}") from exc
    problem = ProblemConfig()
    demonstrations = Demonstrations.from_frame(frame, problem.actions, "train", config.subsample)
    every = f"one every {config.subsample} min of the train split: options.subsample"
    if config.k is not None:
        if config.k > len(demonstrations):
            raise FieldError(
                "options.k",
                f"options.k {config.k}: the k-NN policy votes among {len(demonstrations)} "
                f"demonstrations ({every}); give at most "
                f"{len(demonstrations)}",
            )
        return
    starts = complete_day_starts(frame, "train", problem)
    try:
        held = validation_days(len(starts), config.k_days)
    except InputError as exc:
        raise FieldError(
            "options.k",
            f"options.k: {exc}: choosing k holds training days out; give options.k",
        ) from exc
    times = pd.DatetimeIndex(frame["timestamp"])
    days = np.array([times[starts[int(i)]].value // _NS_PER_DAY for i in held], dtype=np.int64)
    left = len(demonstrations.without_days(days))
    largest = max(config.k_candidates)
    if largest > left:
        raise FieldError(
            "options.k_candidates",
            f"options.k_candidates {list(config.k_candidates)}: k {largest} exceeds the {left} "
            f"demonstrations ({every}) left after holding out {len(held)} "
            f"training days (options.k_days {config.k_days}); give candidates of at most "
            f"{left}, or options.k",
        )


def _stored_decisions(
    folder: Path, kind: str, sha256: str
) -> tuple[DecisionConfig, tuple[str, ...]] | None:
    """The decision interval and sets of the ``kind`` transitions saved beside the data
    set, from the header :meth:`simulator.transitions.Transitions.load` checks (the arrays
    are not read); None where the worker builds them anew: none saved, unreadable, of
    another format, reward or data-set hash, or minute transitions."""
    path = transitions_path(folder, kind)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
        header = (meta["format"], meta["version"], meta["kind"], meta["dataset_sha256"])
        if header != (TRANSITIONS_FORMAT, TRANSITIONS_VERSION, kind, sha256):
            return None
        if not meta.get("decision"):
            return None
        return DecisionConfig.from_dict(meta["problem_config"]), tuple(meta.get("sources", ()))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def _check_objective(folder: Path, sha256: str, config: TrainConfig, given: set[str]) -> None:
    """The objective rewards: what ``policies.training._decision_transitions`` will find.

    With decision transitions of the reward saved beside the set, they must decide every
    ``decision_minutes`` (when given) and hold ``sets`` (and ``simil-rem``'s density bonus
    η beside them); without, the worker builds the default sets
    (:class:`~policies.collection.CollectionConfig`) with
    :func:`~policies.collection.objective_config` of the reward, no tariff given (so not
    ``cost``), and ``sets`` must be among those. ``fill_from`` (in ``given``) needs
    ``fill`` among the sets learned from (``sets``, else all those)."""
    if not config.objective:
        return
    reward = config.reward
    build = f"pumpsched data transitions DIR --reward {reward}"
    stored = _stored_decisions(folder, reward, sha256)
    if stored is None:
        try:
            objective_config(reward)
        except InputError as exc:
            raise FieldError(
                "reward",
                f"reward {reward!r}: {exc}: the data set has no {reward} decision transitions, "
                f"and a training run builds them without one; build them first with `{build} "
                "--tariff SPEC`",
            ) from exc
        sources, whose = CollectionConfig().sets, f"the {reward} decision sets a run builds"
    else:
        decision, sources = stored
        whose = f"the data set's {reward} decision transitions"
        minutes = decision.decision_minutes
        if config.decision_minutes is not None and config.decision_minutes != minutes:
            raise FieldError(
                "options.decision_minutes",
                f"options.decision_minutes {config.decision_minutes}: {whose} decide every "
                f"{minutes} min; give {minutes} (or leave it out), or rebuild them with "
                f"`{build} --decision-minutes {config.decision_minutes}`",
            )
        if config.algo == SIMIL_REM and not eta_path(folder, reward).is_file():
            raise FieldError(
                "algo",
                f"algo {SIMIL_REM!r}: {whose} have no density bonus η beside them "
                f"({eta_path(folder, reward).name}); rebuild them with `{build}`",
            )
    missing = [name for name in config.sets if name not in sources]
    if missing:
        raise FieldError(
            "options.sets",
            f"options.sets {list(config.sets)}: {whose} hold the sets "
            f"{', '.join(sources) or 'none'}, not {', '.join(missing)}; build them with "
            f"`{build} --sets {','.join(dict.fromkeys([*sources, *config.sets]))}`",
        )
    _check_used(config, given, tuple(sources))


def submit_training_run(
    session: Session, settings: Settings, request: TrainingRunCreate
) -> TrainingRun:
    """Check ``request`` and queue it; :class:`FieldError` names the field at fault.

    The contract on ``session``: it has no transaction open (a fresh session, or one just
    committed; not one inside ``Session.begin()``), because this function ends its own:
    it reads the data set's row in one transaction, commits it (nothing has been written)
    so that SQLite's write lock (``BEGIN IMMEDIATE``, :mod:`app.db`) is not held while
    the data set's files are read, then adds the run's row in a new transaction, which
    the caller commits (or rolls back)::

        with sessions() as session:
            run = submit_training_run(session, settings, request)
            session.commit()

    A session with a transaction open is refused (:class:`RuntimeError`) before anything
    is read: the commit would end the caller's transaction, and with it whatever the
    caller had written in it.
    """
    if session.in_transaction():
        raise RuntimeError(
            "submit_training_run: the session has a transaction open; give one with none "
            "(not inside session.begin()): it commits its reading transaction before the "
            "data set's files are read, and the caller commits the run's row"
        )
    dataset = session.get(DataSet, request.dataset_id)
    if dataset is None:  # the data set the path names, as the OpenAPI document says: 404
        raise NotFoundError(
            f"dataset_id {request.dataset_id!r}: no such data set (GET /v1/datasets lists them)"
        )
    config = _config(request)
    given = set(request.options)
    _check_used(config, given)
    _check_dataset(dataset, config)
    _check_ranges(dataset, config, given)
    _check_learner(config)
    folder = settings.resolve(dataset.path)
    session.commit()  # the files are read with no transaction open (SQLite's write lock)
    _check_files(dataset, folder)
    _check_simil(folder, config)
    _check_objective(folder, dataset.sha256, config, given)
    ident = crud.new_id()
    run_dir = settings.stored_path(settings.runs_dir / ident)
    return crud.add_training_run(session, ident, config, dataset, run_dir, request.name)
