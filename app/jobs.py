"""The job queue in the database: claim, heartbeat, finish, release and requeue.

Every state change is one conditional ``UPDATE`` (``WHERE state = … AND worker_id = …``),
so two processes never both win: a worker that lost its job (requeued because its
heartbeat went stale) finds its next heartbeat refused and stops without writing.

Claiming takes the oldest queued job: on PostgreSQL with ``SELECT … FOR UPDATE SKIP
LOCKED`` (concurrent claimers take different rows without waiting), elsewhere (SQLite)
with one ``UPDATE … WHERE id = (oldest queued) AND state = 'queued' RETURNING id``,
atomic because SQLite runs one writer at a time.

The functions take the caller's session and leave the commit to it.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import func, literal, select, update
from sqlalchemy.orm import Session

from app.db import UTCDateTime, utcnow
from app.models import DataSetJob, Report, TrainingRun

__all__ = [
    "LOG_LINES",
    "JobModel",
    "Requeued",
    "append_log",
    "beat",
    "claim_next",
    "finish",
    "path_redactor",
    "release",
    "requeue_stale",
]

#: Lines of a job's log that are kept (the oldest go first).
LOG_LINES = 200
#: The tables that are jobs.
JobModel = type[TrainingRun] | type[Report] | type[DataSetJob]
_NO_SYNC = {"synchronize_session": False}


def path_redactor(data_dir: Path) -> Callable[[str], str]:
    """A function that takes the server's absolute paths out of a job's log line or error
    (a read key sees both): the data dir becomes ``DATA_DIR``, the project's and Python's
    installation folders (in tracebacks) go, and any other absolute path keeps only its
    last part."""
    import app as package

    prefixes = {str(data_dir.resolve()): "DATA_DIR", str(data_dir.absolute()): "DATA_DIR"}
    for folder in (
        Path(package.__file__).resolve().parents[1],
        *(Path(p) for p in {sys.prefix, sys.base_prefix, sys.exec_prefix}),
    ):
        prefixes.setdefault(str(folder), "")
    ordered = sorted(prefixes.items(), key=lambda item: -len(item[0]))
    known = re.compile("|".join(re.escape(prefix) + r"(?=/|\b)" for prefix, _ in ordered))
    names = dict(ordered)

    def redact(text: str) -> str:
        text = known.sub(lambda m: names[m.group(0)] or ".", text)
        return _ABSOLUTE.sub(lambda m: f"…/{m.group(2)}", text)

    return redact


#: An absolute POSIX path of at least two parts (not an API path like /v1/datasets).
_ABSOLUTE = re.compile(r"(?<![\w.:/~-])(/(?!v1/|dashboard/)(?:[^\s/'\"():,;]+/)+)([^\s/'\"():,;]*)")


def append_log(log: str, *lines: str, now: datetime | None = None) -> str:
    """``log`` with ``lines`` appended, each stamped with the UTC time, cut to :data:`LOG_LINES`."""
    stamp = (now or utcnow()).strftime("%Y-%m-%dT%H:%M:%SZ")
    kept = log.splitlines() + [f"{stamp} {line}" for line in lines]
    return "\n".join(kept[-LOG_LINES:])


def _is_postgresql(session: Session) -> bool:
    return session.get_bind().dialect.name == "postgresql"


def claim_next(session: Session, model: JobModel, worker_id: str) -> str | None:
    """Mark the oldest queued job of ``model`` running for ``worker_id``; its id, or ``None``."""
    now = utcnow()
    values: dict[str, Any] = {
        "state": "running",
        "worker_id": worker_id,
        "attempts": model.attempts + 1,
        "heartbeat_at": now,
        "started_at": func.coalesce(model.started_at, literal(now, UTCDateTime())),
    }
    oldest = (
        select(model.id)
        .where(model.state == "queued")
        .order_by(model.created_at, model.id)
        .limit(1)
    )
    if _is_postgresql(session):
        ident = session.scalar(oldest.with_for_update(skip_locked=True))
        if ident is None:
            return None
        session.execute(
            update(model).where(model.id == ident).values(**values).execution_options(**_NO_SYNC)
        )
        return ident
    claimed = session.scalar(
        update(model)
        .where(model.id == oldest.scalar_subquery(), model.state == "queued")
        .values(**values)
        .returning(model.id)
        .execution_options(**_NO_SYNC)
    )
    return claimed


def beat(
    session: Session, model: JobModel, ident: str, worker_id: str, step: int, log: str
) -> bool | None:
    """Record progress and heartbeat of a job ``worker_id`` runs.

    Returns whether cancellation was requested, or ``None`` when the job is no longer this
    worker's (requeued or finished by someone else): the worker must stop without writing.
    """
    row = session.execute(
        update(model)
        .where(model.id == ident, model.worker_id == worker_id, model.state == "running")
        .values(step=step, heartbeat_at=utcnow(), log=log)
        .returning(model.cancel_requested)
        .execution_options(**_NO_SYNC)
    ).first()
    return None if row is None else bool(row[0])


def finish(
    session: Session,
    model: JobModel,
    ident: str,
    worker_id: str,
    state: str,
    **values: object,
) -> bool:
    """End a job ``worker_id`` runs in ``state`` (succeeded, failed, cancelled) with ``values``.

    Returns False, writing nothing, when the job is no longer this worker's.
    """
    now = utcnow()
    result = session.execute(
        update(model)
        .where(model.id == ident, model.worker_id == worker_id, model.state == "running")
        .values(state=state, finished_at=now, heartbeat_at=now, **values)
        .execution_options(**_NO_SYNC)
    )
    return bool(result.rowcount == 1)  # type: ignore[attr-defined]


def release(
    session: Session, model: JobModel, ident: str, worker_id: str, step: int, log: str
) -> bool:
    """Put a job ``worker_id`` runs back in the queue (the worker is stopping)."""
    result = session.execute(
        update(model)
        .where(model.id == ident, model.worker_id == worker_id, model.state == "running")
        .values(state="queued", worker_id=None, step=step, log=log)
        .execution_options(**_NO_SYNC)
    )
    return bool(result.rowcount == 1)  # type: ignore[attr-defined]


@dataclass(frozen=True)
class Requeued:
    """A running job whose heartbeat went stale, and what became of it."""

    id: str
    worker_id: str | None
    silent_seconds: float
    state: str


def requeue_stale(
    session: Session,
    model: JobModel,
    stale_seconds: float,
    max_attempts: int,
    now: datetime | None = None,
) -> list[Requeued]:
    """Take back the running jobs of ``model`` not heard of for ``stale_seconds``.

    Each goes back to the queue (its next worker resumes it from its last checkpoint);
    one whose cancellation was asked is cancelled instead, and one claimed
    ``max_attempts`` times already fails (it keeps killing its workers).
    """
    now = now or utcnow()
    cutoff = now - timedelta(seconds=stale_seconds)
    stale = (
        select(
            model.id,
            model.worker_id,
            model.heartbeat_at,
            model.attempts,
            model.cancel_requested,
            model.log,
        )
        .where(model.state == "running", model.heartbeat_at < cutoff)
        .order_by(model.created_at)
    )
    if _is_postgresql(session):
        stale = stale.with_for_update(skip_locked=True)
    changed = []
    for ident, worker, heartbeat, attempts, cancel, log in session.execute(stale).all():
        if heartbeat is None:  # excluded by the query; for the type checker
            continue
        silent = (now - heartbeat).total_seconds()
        why = f"worker {worker} silent for {silent:.1f} s (more than {stale_seconds:g} s)"
        values: dict[str, Any]
        if cancel:
            state = "cancelled"
            values = {"finished_at": now, "log": append_log(log, f"cancelled: {why}", now=now)}
        elif attempts >= max_attempts:
            state = "failed"
            error = f"{why}, on attempt {attempts} of {max_attempts}: giving up"
            values = {"finished_at": now, "error": error, "log": append_log(log, error, now=now)}
        else:
            state = "queued"
            values = {
                "worker_id": None,
                "log": append_log(log, f"requeued: {why}; resumes from its checkpoint", now=now),
            }
        result = session.execute(
            update(model)
            .where(model.id == ident, model.state == "running", model.heartbeat_at < cutoff)
            .values(state=state, **values)
            .execution_options(**_NO_SYNC)
        )
        if result.rowcount == 1:  # type: ignore[attr-defined]
            changed.append(Requeued(ident, worker, silent, state))
    return changed
