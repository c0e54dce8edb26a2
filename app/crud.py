"""Data access: every read and write of the tables that is not a job-queue operation.

Functions take a :class:`~sqlalchemy.orm.Session` and leave the commit to the caller
(a route commits once at its end, so that an error writes nothing).
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any, TypeVar

from sqlalchemy import ColumnElement, bindparam, func, select, update
from sqlalchemy.orm import Session

from app.db import utcnow
from app.errors import ConflictError, NotFoundError
from app.jobs import JobModel, append_log
from app.models import ApiKey, Base, DataSet, DataSetJob, Policy, Report, Schedule, TrainingRun
from app.schemas import RUN_FIELDS
from app.security import SHOWN_CHARACTERS, hash_key, legacy_hash, new_key
from policies.training import TrainConfig

__all__ = [
    "JOB_KINDS",
    "add_api_key",
    "add_training_run",
    "cancel_dataset_job",
    "cancel_job",
    "cancel_training_run",
    "count_api_keys",
    "create_api_key",
    "find_api_key",
    "get_dataset",
    "get_dataset_job",
    "get_policy",
    "get_report",
    "get_schedule",
    "get_training_run",
    "latest_dataset_jobs",
    "list_api_keys",
    "list_dataset_jobs",
    "list_datasets",
    "list_policies",
    "list_reports",
    "list_schedules",
    "list_training_runs",
    "needs_rehash",
    "new_id",
    "rehash_api_key",
    "revoke_api_key",
]

M = TypeVar("M", bound=Base)


def new_id() -> str:
    """A new random row id (32 hex digits)."""
    return uuid.uuid4().hex


def _page(
    session: Session,
    model: type[M],
    limit: int,
    offset: int,
    where: Sequence[ColumnElement[bool]] = (),
) -> tuple[list[M], int]:
    created: Any = getattr(model, "created_at")  # noqa: B009 (every listed table has it)
    ident: Any = getattr(model, "id")  # noqa: B009
    query = select(model).where(*where).order_by(created.desc(), ident.desc())
    rows = list(session.scalars(query.limit(limit).offset(offset)))
    total = session.scalar(select(func.count()).select_from(model).where(*where)) or 0
    return rows, int(total)


def _get(session: Session, model: type[M], ident: str, what: str) -> M:
    row = session.get(model, ident)
    if row is None:
        raise NotFoundError(f"{what} {ident!r} not found")
    return row


# --------------------------------------------------------------------------- API keys
def add_api_key(
    session: Session, role: str, key: str, name: str = "", *, secret: bytes
) -> ApiKey | None:
    """Store ``key`` (its HMAC under ``secret``) with ``role``; ``None`` when that key is
    stored already (under either hash)."""
    digest = hash_key(key, secret)
    known = ApiKey.key_hash.in_([digest, legacy_hash(key)])
    if session.scalar(select(ApiKey.id).where(known)) is not None:
        return None
    row = ApiKey(name=name, role=role, key_hash=digest, shown=key[:SHOWN_CHARACTERS])
    session.add(row)
    session.flush()
    return row


def create_api_key(
    session: Session, role: str, name: str = "", *, secret: bytes
) -> tuple[ApiKey, str]:
    """A new random key of ``role``: its row and the key itself (shown once, never stored)."""
    key = new_key()
    row = add_api_key(session, role, key, name, secret=secret)
    assert row is not None  # 256 random bits do not collide
    return row, key


def find_api_key(session: Session, key: str, secret: bytes) -> ApiKey | None:
    """The active (not revoked) row of ``key``: stored under its HMAC, or under the bare
    SHA-256 of earlier versions (:func:`needs_rehash` tells; :func:`rehash_api_key`
    re-hashes it)."""
    digests = [hash_key(key, secret), legacy_hash(key)]
    return session.scalar(_ACTIVE_KEY, {"digests": digests})


#: The lookup of :func:`find_api_key`, built once (it runs before every keyed request).
_ACTIVE_KEY = select(ApiKey).where(
    ApiKey.key_hash.in_(bindparam("digests", expanding=True)), ApiKey.revoked_at.is_(None)
)


def needs_rehash(row: ApiKey, key: str) -> bool:
    """Whether ``row`` keeps ``key`` under the bare SHA-256 of earlier versions."""
    return row.key_hash == legacy_hash(key)


def rehash_api_key(session: Session, ident: int, key: str, secret: bytes) -> None:
    """Store key ``ident`` (whose clear text is ``key``) under its HMAC instead of its bare
    SHA-256; nothing happens when it is stored so already."""
    session.execute(
        update(ApiKey)
        .where(ApiKey.id == ident, ApiKey.key_hash == legacy_hash(key))
        .values(key_hash=hash_key(key, secret))
    )


def count_api_keys(session: Session) -> int:
    """Active keys."""
    return int(
        session.scalar(select(func.count()).select_from(ApiKey).where(ApiKey.revoked_at.is_(None)))
        or 0
    )


def list_api_keys(session: Session, limit: int, offset: int) -> tuple[list[ApiKey], int]:
    """A page of API keys (revoked ones too), newest first, and their total."""
    return _page(session, ApiKey, limit, offset)


def revoke_api_key(session: Session, ident: int) -> ApiKey:
    """Revoke the key ``ident``: from the commit on, :func:`find_api_key` no longer finds
    it, so every route answers it 401. A revoked key stays revoked (also when it is still
    in ``PUMPSCHED_API_KEYS``: a stored key is never added again).

    Raises :class:`NotFoundError` for an unknown key and :class:`ConflictError` for a key
    revoked already (not idempotent: its first revocation time stays) or for the last
    active admin key, which would leave nobody to manage keys, training and data sets.
    """
    # The active admin keys first, locked in id order (PostgreSQL; a SQLite transaction
    # holds the write lock from its start): two admins revoking each other's keys at the
    # same time cannot both see the other's key still active.
    admins = list(
        session.scalars(
            select(ApiKey.id)
            .where(ApiKey.role == "admin", ApiKey.revoked_at.is_(None))
            .order_by(ApiKey.id)
            .with_for_update()
        )
    )
    row = session.scalar(
        select(ApiKey)
        .where(ApiKey.id == ident)
        .with_for_update()
        .execution_options(populate_existing=True)
    )
    if row is None:
        raise NotFoundError(f"API key {ident} not found")
    if row.revoked_at is not None:
        raise ConflictError(
            f"API key {ident} was revoked already, at {row.revoked_at:%Y-%m-%d %H:%M:%S} UTC; "
            "a revoked key stays revoked"
        )
    if row.role == "admin" and admins == [row.id]:
        raise ConflictError(
            f"API key {ident} is the last active admin key: revoking it would leave nobody "
            "able to manage keys, training and data sets; create another admin key first "
            "(POST /v1/api-keys or pumpsched apikey create --role admin)"
        )
    row.revoked_at = utcnow()
    session.flush()
    return row


# --------------------------------------------------------------------------- data sets
def get_dataset(session: Session, ident: str) -> DataSet:
    """The data set ``ident``; :class:`NotFoundError` otherwise."""
    return _get(session, DataSet, ident, "data set")


def list_datasets(session: Session, limit: int, offset: int) -> tuple[list[DataSet], int]:
    """A page of data sets, newest first, and their total."""
    return _page(session, DataSet, limit, offset)


# --------------------------------------------------------------------------- policies
def get_policy(session: Session, ident: str) -> Policy:
    """The policy ``ident``; :class:`NotFoundError` otherwise."""
    return _get(session, Policy, ident, "policy")


def list_policies(session: Session, limit: int, offset: int) -> tuple[list[Policy], int]:
    """A page of policies, newest first, and their total."""
    return _page(session, Policy, limit, offset)


# --------------------------------------------------------------------------- training runs
def get_training_run(session: Session, ident: str) -> TrainingRun:
    """The training run ``ident``; :class:`NotFoundError` otherwise."""
    return _get(session, TrainingRun, ident, "training run")


def list_training_runs(
    session: Session, limit: int, offset: int, state: str | None = None
) -> tuple[list[TrainingRun], int]:
    """A page of training runs (of ``state``, if given), newest first, and their total."""
    where = [TrainingRun.state == state] if state is not None else []
    return _page(session, TrainingRun, limit, offset, where)


def add_training_run(
    session: Session,
    ident: str,
    config: TrainConfig,
    dataset: DataSet,
    run_dir: str,
    name: str | None = None,
) -> TrainingRun:
    """Queue the training run ``ident`` of ``config`` on ``dataset``, writing into ``run_dir``."""
    label = name or f"{config.algo}-{config.reward}-{config.replay}-{config.steps}"
    values = json.loads(json.dumps(asdict(config)))  # tuples as lists, as JSON keeps them
    row = TrainingRun(
        id=ident,
        name=label,
        dataset_id=dataset.id,
        run_dir=run_dir,
        log=append_log("", f"queued: {label} on data set {dataset.id}"),
        options={k: v for k, v in values.items() if k not in RUN_FIELDS},
        **{k: v for k, v in values.items() if k in RUN_FIELDS},
    )
    session.add(row)
    session.flush()
    return row


def _cancel(
    session: Session, model: JobModel, ident: str, what: str, short: str
) -> TrainingRun | Report | DataSetJob:
    """Cancel the job ``ident`` of ``model``: a queued one at once, a running one by asking
    its worker; :class:`NotFoundError` / :class:`ConflictError` otherwise."""
    job = _get(session, model, ident, what)
    now = utcnow()
    queued = session.execute(
        update(model)
        .where(model.id == ident, model.state == "queued")
        .values(
            state="cancelled",
            finished_at=now,
            log=append_log(job.log, "cancelled before it started"),
        )
    )
    if queued.rowcount == 0:  # type: ignore[attr-defined]
        running = session.execute(
            update(model)
            .where(model.id == ident, model.state == "running")
            .values(cancel_requested=True)
        )
        if running.rowcount == 0:  # type: ignore[attr-defined]
            session.refresh(job)
            raise ConflictError(
                f"{what} {ident!r} is {job.state}: only a queued or running {short} can be "
                "cancelled"
            )
    session.refresh(job)
    return job


def cancel_training_run(session: Session, ident: str) -> TrainingRun:
    """Cancel a queued run at once, or ask the worker of a running one to stop.

    Raises :class:`NotFoundError` for an unknown run and :class:`ConflictError` for a finished one.
    """
    run = _cancel(session, TrainingRun, ident, "training run", "run")
    assert isinstance(run, TrainingRun)
    return run


#: The job tables by kind, with the words their messages use.
JOB_KINDS: dict[str, tuple[JobModel, str, str]] = {
    "training_run": (TrainingRun, "training run", "run"),
    "report": (Report, "report", "report"),
    "dataset_job": (DataSetJob, "data-set job", "job"),
}


def cancel_job(session: Session, kind: str, ident: str) -> Report:
    """Cancel the report ``ident`` (``kind`` ``report``); see :func:`cancel_training_run`."""
    model, what, short = JOB_KINDS[kind]
    job = _cancel(session, model, ident, what, short)
    assert isinstance(job, Report)
    return job


def cancel_dataset_job(session: Session, ident: str) -> DataSetJob:
    """Cancel a queued data-set job at once, or ask the worker of a running one to stop
    (at its next generated day or forecaster model); see :func:`cancel_training_run`."""
    job = _cancel(session, DataSetJob, ident, "data-set job", "job")
    assert isinstance(job, DataSetJob)
    return job


# --------------------------------------------------------------------------- data-set jobs
def get_dataset_job(session: Session, ident: str) -> DataSetJob:
    """The data-set job ``ident``; :class:`NotFoundError` otherwise."""
    return _get(session, DataSetJob, ident, "data-set job")


def list_dataset_jobs(
    session: Session, limit: int, offset: int, state: str | None = None
) -> tuple[list[DataSetJob], int]:
    """A page of data-set jobs (of ``state``, if given), newest first, and their total."""
    where = [DataSetJob.state == state] if state is not None else []
    return _page(session, DataSetJob, limit, offset, where)


def latest_dataset_jobs(session: Session, dataset_ids: Sequence[str]) -> dict[str, DataSetJob]:
    """The newest job of each of ``dataset_ids`` that has one (what its forecaster is)."""
    if not dataset_ids:
        return {}
    rows = session.scalars(
        select(DataSetJob)
        .where(DataSetJob.dataset_id.in_(list(dataset_ids)))
        .order_by(DataSetJob.created_at, DataSetJob.id)
    )
    return {row.dataset_id: row for row in rows if row.dataset_id is not None}


# --------------------------------------------------------------------------- reports
def get_report(session: Session, ident: str) -> Report:
    """The report ``ident``; :class:`NotFoundError` otherwise."""
    return _get(session, Report, ident, "report")


def list_reports(
    session: Session, limit: int, offset: int, state: str | None = None
) -> tuple[list[Report], int]:
    """A page of reports (of ``state``, if given), newest first, and their total."""
    where = [Report.state == state] if state is not None else []
    return _page(session, Report, limit, offset, where)


# --------------------------------------------------------------------------- schedules
def get_schedule(session: Session, ident: str) -> Schedule:
    """The schedule ``ident``; :class:`NotFoundError` otherwise."""
    return _get(session, Schedule, ident, "schedule")


def list_schedules(session: Session, limit: int, offset: int) -> tuple[list[Schedule], int]:
    """A page of schedules, newest first, and their total."""
    return _page(session, Schedule, limit, offset)
