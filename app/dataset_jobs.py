"""Data-set jobs: a data set generated through the API, and the demand forecaster of every
registered data set, each as a job that a worker runs.

``POST /v1/datasets/generate`` (:func:`submit_generate`) checks the request and queues a
``generate`` job; its worker (:func:`generate`) runs :func:`simulator.generate.generate_dataset`
— what ``pumpsched data generate`` runs — into ``<data dir>/datasets/<job id>/``, registers
the set (its id is the job's; the row and the job's link to it are one transaction), and
then trains the set's demand forecaster (:func:`fit_forecaster`, what ``pumpsched forecast
train`` runs) into the set's folder, where ``mpc`` finds it. An upload (``POST
/v1/datasets``) stays quick: it registers its set at once and queues a ``forecaster`` job
(:func:`queue_forecaster`). ``POST /v1/datasets/{id}/forecaster`` queues one for a set
registered otherwise.

A set whose train split holds fewer than :data:`FORECASTER_MIN_TRAIN_DAYS` days gets no
forecaster: it forecasts from the 7 days before each origin. ``GET /v1/datasets/{id}``
shows the forecaster's state (:func:`forecaster_status`).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import update
from sqlalchemy.orm import Session

from app import crud
from app.errors import ConflictError
from app.jobs import append_log
from app.models import DataSet, DataSetJob
from app.schemas import DataSetGenerate, DataSetOut, ForecasterOut, ProgressOut
from app.settings import Settings
from policies.forecast import DemandForecaster, ForecastConfig
from policies.mpc import FORECASTER_FILE
from simulator.dataset import MANIFEST_FILE, Dataset, read_dataset
from simulator.demand import SECONDS_PER_DAY
from simulator.errors import InputError
from simulator.generate import GenerateConfig, generate_dataset

__all__ = [
    "FORECASTER_MIN_TRAIN_DAYS",
    "FORECASTER_SPLITS",
    "dataset_outs",
    "fit_forecaster",
    "forecast_config",
    "forecaster_fits",
    "forecaster_status",
    "generate",
    "link_dataset",
    "queue_forecaster",
    "read_registered_dataset",
    "submit_generate",
]

#: Fewest days of a set's train split its forecaster learns from: 7 days of history
#: before each forecast origin, and at least a day of targets after them.
FORECASTER_MIN_TRAIN_DAYS = 8
#: The splits whose demand the forecaster learns (``pumpsched forecast train``'s default).
FORECASTER_SPLITS = ("train",)
_ACTIVE = ("queued", "running")


def forecast_config(settings: Settings) -> ForecastConfig:
    """The forecaster a data-set job trains: the defaults, with the settings' training rows."""
    return ForecastConfig(max_rows=settings.forecast_max_rows)


def forecaster_fits(config: ForecastConfig) -> int:
    """Model fits of one forecaster training: one per quantile, twice when the band is
    calibrated on held-out origins first (the progress of its job)."""
    return len(config.quantiles) * (2 if config.calibration_fraction > 0 else 1)


def _too_short(dataset: DataSet) -> str | None:
    """Why ``dataset`` can have no forecaster, or None."""
    days = int(dataset.rows_per_split.get("train", 0)) * dataset.step_seconds / SECONDS_PER_DAY
    if days >= FORECASTER_MIN_TRAIN_DAYS:
        return None
    return (
        f"its train split holds {days:g} days; the forecaster needs at least "
        f"{FORECASTER_MIN_TRAIN_DAYS} (7 days of demand before each forecast): mpc:perfect "
        "and mpc:flat:perfect run without one"
    )


def forecaster_status(
    settings: Settings, dataset: DataSet, job: DataSetJob | None
) -> ForecasterOut:
    """The state of ``dataset``'s forecaster: ready when its file is in the set's folder,
    else the state of its newest job ``job``, else missing or unavailable."""
    where = f"/v1/datasets/{dataset.id}/forecaster"
    job_id = job.id if job is not None else None
    progress = ProgressOut.of(job.step, job.steps) if job is not None else None
    error = job.error if job is not None else None
    if (settings.resolve(dataset.path) / FORECASTER_FILE).is_file():
        return ForecasterOut(
            state="ready", job_id=job_id, progress=progress, error=None,
            detail="trained: mpc forecasts the demand with it",
        )  # fmt: skip
    if job is not None and job.state in _ACTIVE:
        detail = (
            f"data-set job {job.id} trains it ({job.state}, "
            f"{100 * progress.fraction if progress else 0:.0f} %): GET /v1/dataset-jobs/{job.id}"
        )
        return ForecasterOut(
            state=job.state,  # type: ignore[arg-type]
            job_id=job_id,
            progress=progress,
            error=None,
            detail=detail,
        )
    short = _too_short(dataset)
    if short is not None:
        return ForecasterOut(
            state="unavailable", job_id=job_id, progress=progress, error=error,
            detail=f"no forecaster: {short}",
        )  # fmt: skip
    if job is not None and job.state in ("failed", "cancelled"):
        return ForecasterOut(
            state=job.state,  # type: ignore[arg-type]
            job_id=job_id,
            progress=progress,
            error=error,
            detail=f"data-set job {job.id} {job.state} before the forecaster was trained: "
            f"POST {where} trains it again",
        )
    return ForecasterOut(
        state="missing", job_id=job_id, progress=progress, error=error,
        detail=f"not trained: POST {where} trains it (or pumpsched forecast train)",
    )  # fmt: skip


def dataset_outs(session: Session, settings: Settings, rows: Sequence[DataSet]) -> list[DataSetOut]:
    """The answers for data-set rows, each with its forecaster's state."""
    latest = crud.latest_dataset_jobs(session, [row.id for row in rows])
    return [
        DataSetOut.of(row, forecaster_status(settings, row, latest.get(row.id))) for row in rows
    ]


def _new_job(
    kind: str,
    name: str,
    steps: int,
    request: dict[str, Any],
    line: str,
    dataset_id: str | None = None,
) -> DataSetJob:
    return DataSetJob(
        id=crud.new_id(), kind=kind, name=name, steps=steps, request=request,
        log=append_log("", line), dataset_id=dataset_id,
    )  # fmt: skip


def submit_generate(session: Session, settings: Settings, request: DataSetGenerate) -> DataSetJob:
    """Queue the generation of ``request`` (checked by its model before; the generator's
    own checks run here, before a row is written) and the training of its forecaster."""
    try:
        config = request.config()
        days = config.n_days()
    except InputError as exc:  # the model's bounds keep this from happening
        raise ConflictError(str(exc)) from exc
    # the train split is the set's first year: all its days when it is shorter than a year
    forecaster = days >= FORECASTER_MIN_TRAIN_DAYS
    fits = forecaster_fits(forecast_config(settings)) if forecaster else 0
    name = request.label()
    asked = request.model_dump(mode="json")
    asked.update(start=config.start, n_days=days, forecaster=forecaster)
    why = "" if forecaster else f"; no forecaster (fewer than {FORECASTER_MIN_TRAIN_DAYS} days)"
    row = _new_job(
        "generate", name, days + fits, asked,
        f"queued: generate {name}: {days} days from {config.start}, seed {config.seed}{why}",
    )  # fmt: skip
    session.add(row)
    session.flush()
    return row


def queue_forecaster(
    session: Session, settings: Settings, dataset: DataSet, *, asked: bool = False
) -> DataSetJob | None:
    """Queue the training of ``dataset``'s forecaster; None (or, when ``asked`` for,
    :class:`ConflictError`) for a set too short, one that has it or one being trained."""
    short = _too_short(dataset)
    if short is not None:
        if asked:
            raise ConflictError(f"data set {dataset.id!r} can have no forecaster: {short}")
        return None
    status = forecaster_status(
        settings, dataset, crud.latest_dataset_jobs(session, [dataset.id]).get(dataset.id)
    )
    if status.state in ("ready", *_ACTIVE):
        if asked:
            raise ConflictError(f"data set {dataset.id!r}: its forecaster is {status.detail}")
        return None
    row = _new_job(
        "forecaster", f"forecaster of {dataset.name}",
        forecaster_fits(forecast_config(settings)), {},
        f"queued: the demand forecaster of data set {dataset.id}", dataset_id=dataset.id,
    )  # fmt: skip
    session.add(row)
    session.flush()
    return row


# --------------------------------------------------------------------------- the worker's steps
def generate(settings: Settings, job: DataSetJob, progress: Callable[[int], object]) -> Dataset:
    """Generate ``job``'s data set into ``<data dir>/datasets/<job id>`` (a set left there
    by an earlier attempt is replaced); ``progress(1)`` after each day (it may raise)."""
    asked = job.request
    config = GenerateConfig(
        years=GenerateConfig.years if asked.get("years") is None else int(asked["years"]),
        days=asked.get("days"), seed=int(asked["seed"]), start=str(asked["start"]),
        initial_level_m=float(asked["initial_level_m"]),
    )  # fmt: skip
    return generate_dataset(
        settings.datasets_dir / job.id, config, overwrite=True, progress=progress
    )


def discard(settings: Settings, job: DataSetJob) -> None:
    """Remove what ``job`` generated and did not register."""
    shutil.rmtree(settings.datasets_dir / job.id, ignore_errors=True)


def link_dataset(session: Session, job_id: str, worker_id: str, dataset_id: str) -> bool:
    """Record that the job made ``dataset_id``; False, writing nothing, when the job is no
    longer ``worker_id``'s (the caller rolls the registration back then)."""
    result = session.execute(
        update(DataSetJob)
        .where(
            DataSetJob.id == job_id,
            DataSetJob.worker_id == worker_id,
            DataSetJob.state == "running",
        )
        .values(dataset_id=dataset_id)
        .execution_options(synchronize_session=False)
    )
    return bool(result.rowcount == 1)  # type: ignore[attr-defined]


def read_registered_dataset(ident: str, folder: Path, sha256: str) -> Dataset:
    """The registered data set ``ident`` in ``folder``; :class:`InputError` when its
    manifest is unreadable or no longer has the registered ``sha256``."""
    try:
        manifest = json.loads((folder / MANIFEST_FILE).read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"data set {ident} at {folder}: unreadable ({exc})") from exc
    if manifest.get("sha256") != sha256:
        raise InputError(f"data set {ident} at {folder} changed since it was registered")
    return read_dataset(folder)


def fit_forecaster(
    settings: Settings, folder: Path, ident: str, sha256: str, progress: Callable[[int], None]
) -> dict[str, Any]:
    """Train the demand forecaster of the data set ``ident`` in ``folder`` on its train
    split and save it there (``forecaster.joblib`` and its manifest, atomically);
    ``progress(fits done)`` before each model fit and at the end (it may raise to stop).
    Returns the figures of the job's result."""
    dataset = read_registered_dataset(ident, folder, sha256)
    config = forecast_config(settings)
    calls = 0
    total = forecaster_fits(config)

    def check() -> None:
        nonlocal calls
        progress(min(calls, total))
        calls += 1

    forecaster = DemandForecaster.fit_dataset(dataset, FORECASTER_SPLITS, config, check=check)
    forecaster.save(folder / FORECASTER_FILE)
    progress(total)
    meta = forecaster.meta
    return {
        "file": settings.stored_path(folder / FORECASTER_FILE),
        "splits": list(FORECASTER_SPLITS),
        "rows": meta.get("rows"),
        "fit_seconds": meta.get("fit_seconds"),
    }
