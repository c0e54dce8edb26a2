"""Training runs: a request checked against its data set and queued for a worker.

Everything that would make the run fail at once is refused here, before a row is
written: an unknown data set (404), one without a complete training day, more evaluation days
than the data set holds, whatever :class:`policies.training.TrainConfig` refuses, and the
upper bounds it leaves open (:func:`_check_ranges`: ``k``/``k_candidates`` at most
:data:`MAX_K` and the training rows, ``k_days``/``select_days`` at most the training days,
…): a 422 naming the field.
"""

from __future__ import annotations

import re

from sqlalchemy.orm import Session

from app import crud
from app.errors import FieldError, NotFoundError
from app.models import DataSet, TrainingRun
from app.schemas import MAX_STEPS, OPTION_FIELDS, RUN_FIELDS, TrainingRunCreate
from app.settings import Settings
from policies.training import TrainConfig
from simulator.errors import InputError

__all__ = ["submit_training_run", "train_config"]

_OPTION = re.compile(r"--([a-z][a-z-]*)")


def train_config(run: TrainingRun) -> TrainConfig:
    """The :class:`TrainConfig` of a training-run row."""
    return TrainConfig(**{name: getattr(run, name) for name in RUN_FIELDS}, **run.options)


def _config(request: TrainingRunCreate) -> TrainConfig:
    unknown = sorted(set(request.options) - set(OPTION_FIELDS))
    if unknown:
        raise FieldError(
            "options",
            f"options: unknown {', '.join(map(repr, unknown))}; known: "
            f"{', '.join(OPTION_FIELDS) or 'none'}",
        )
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
    most_k = min(MAX_K, train_days * 1440)
    why = f" (neighbours among the data set's {train_days} training days, at most {MAX_K})"
    if "k" in given and config.k is not None and config.k > most_k:
        raise _too_large("k", config.k, most_k, why)
    if len(config.k_candidates) > MAX_K_CANDIDATES:
        raise FieldError(
            "options.k_candidates",
            f"options.k_candidates: {len(config.k_candidates)} values, at most {MAX_K_CANDIDATES}",
        )
    if "k_candidates" in given and max(config.k_candidates) > most_k:
        raise _too_large("k_candidates", list(config.k_candidates), most_k, why)
    for name in ("k_days", "select_days"):
        value = getattr(config, name, None) if name in given else None
        if value is not None and value > train_days:
            raise _too_large(name, value, train_days, " (the data set's complete training days)")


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


def submit_training_run(
    session: Session, settings: Settings, request: TrainingRunCreate
) -> TrainingRun:
    """Check ``request`` and queue it; :class:`FieldError` names the field at fault."""
    dataset = session.get(DataSet, request.dataset_id)
    if dataset is None:  # the data set the path names, as the OpenAPI document says: 404
        raise NotFoundError(
            f"dataset_id {request.dataset_id!r}: no such data set (GET /v1/datasets lists them)"
        )
    config = _config(request)
    _check_dataset(dataset, config)
    _check_ranges(dataset, config, set(request.options))
    ident = crud.new_id()
    run_dir = settings.stored_path(settings.runs_dir / ident)
    return crud.add_training_run(session, ident, config, dataset, run_dir, request.name)
