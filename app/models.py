"""The tables (SQLAlchemy 2, typed). The API's shapes are in :mod:`app.schemas`.

Large artifacts (data sets, checkpoints, policy weights, reports) stay on disk under the
data dir; a row keeps their path (relative to the data dir) and their SHA-256.

A *job* (training run, report, data-set job) is a row with a :data:`JOB_STATES` state, progress
(``step`` of ``steps``), a heartbeat, a log tail, a result and an error; the queue
operations on them are in :mod:`app.jobs`.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, Boolean, ForeignKey, Index, Integer, String, Text
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from app.db import UTCDateTime, utcnow

__all__ = [
    "JOB_STATES",
    "TERMINAL_STATES",
    "ApiKey",
    "Base",
    "DataSet",
    "DataSetJob",
    "JobMixin",
    "Policy",
    "Report",
    "Schedule",
    "TrainingRun",
]

#: Life of a job: queued → running → succeeded | failed | cancelled (running → queued
#: again when its worker died or stopped).
JOB_STATES: tuple[str, ...] = ("queued", "running", "succeeded", "failed", "cancelled")
TERMINAL_STATES: tuple[str, ...] = ("succeeded", "failed", "cancelled")

_ID = 32  # uuid4 hex
_HASH = 64  # sha256 hex
_PATH = 1024


class Base(DeclarativeBase):
    """Base of every table."""


class ApiKey(Base):
    """An API key: only its HMAC-SHA-256 (under the server secret) and first characters are kept."""

    __tablename__ = "api_keys"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(100), default="")
    role: Mapped[str] = mapped_column(String(16))
    key_hash: Mapped[str] = mapped_column(String(_HASH), unique=True)
    shown: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)


class DataSet(Base):
    """An operation data set on disk (:mod:`simulator.dataset` layout)."""

    __tablename__ = "datasets"

    id: Mapped[str] = mapped_column(String(_ID), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    path: Mapped[str] = mapped_column(String(_PATH))
    sha256: Mapped[str] = mapped_column(String(_HASH), index=True)
    source: Mapped[str] = mapped_column(String(32))
    origin: Mapped[str | None] = mapped_column(String(255), default=None)
    origin_sha256: Mapped[str | None] = mapped_column(String(_HASH), default=None)
    rows: Mapped[int] = mapped_column(Integer)
    step_seconds: Mapped[int] = mapped_column(Integer)
    #: Plant standard time (naive ISO 8601), as in the manifest.
    first_timestamp: Mapped[str] = mapped_column(String(32))
    last_timestamp: Mapped[str] = mapped_column(String(32))
    rows_per_split: Mapped[dict[str, int]] = mapped_column(JSON)
    #: Complete operating days (episodes) per split.
    days_per_split: Mapped[dict[str, int]] = mapped_column(JSON)
    #: What the import found and did (rows read and dropped, problems …); {} otherwise.
    import_report: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class JobMixin:
    """The columns every job shares."""

    state: Mapped[str] = mapped_column(String(16), default="queued")
    step: Mapped[int] = mapped_column(Integer, default=0)
    steps: Mapped[int] = mapped_column(Integer, default=0)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    worker_id: Mapped[str | None] = mapped_column(String(120), default=None)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, default=None)
    #: The last lines of the job's log (events and metric lines), newline-separated.
    log: Mapped[str] = mapped_column(Text, default="")
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    error: Mapped[str | None] = mapped_column(Text, default=None)


class TrainingRun(JobMixin, Base):
    """A training job: :class:`policies.training.TrainConfig` on a data set."""

    __tablename__ = "training_runs"
    __table_args__ = (Index("ix_training_runs_state_created", "state", "created_at"),)

    id: Mapped[str] = mapped_column(String(_ID), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    dataset_id: Mapped[str] = mapped_column(ForeignKey("datasets.id", ondelete="RESTRICT"))
    algo: Mapped[str] = mapped_column(String(32))
    reward: Mapped[str] = mapped_column(String(16))
    replay: Mapped[str] = mapped_column(String(32))
    seed: Mapped[int] = mapped_column(Integer)
    checkpoint_every: Mapped[int] = mapped_column(Integer)
    log_every: Mapped[int] = mapped_column(Integer)
    eval_every: Mapped[int] = mapped_column(Integer)
    eval_days: Mapped[int] = mapped_column(Integer)
    #: The other fields of the run's TrainConfig (algorithm options: rho, k …).
    options: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    #: The run directory (relative to the data dir).
    run_dir: Mapped[str] = mapped_column(String(_PATH))

    dataset: Mapped[DataSet] = relationship(lazy="joined")
    policy: Mapped[Policy | None] = relationship(uselist=False, viewonly=True, lazy="selectin")


class Policy(Base):
    """A trained policy artifact (``policy.pt``) and its provenance."""

    __tablename__ = "policies"

    id: Mapped[str] = mapped_column(String(_ID), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    algo: Mapped[str] = mapped_column(String(32))
    reward: Mapped[str] = mapped_column(String(16))
    replay: Mapped[str | None] = mapped_column(String(32), default=None)
    steps: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(Integer)
    dataset_sha256: Mapped[str] = mapped_column(String(_HASH))
    dataset_id: Mapped[str | None] = mapped_column(
        ForeignKey("datasets.id", ondelete="SET NULL"), default=None
    )
    training_run_id: Mapped[str | None] = mapped_column(
        ForeignKey("training_runs.id", ondelete="SET NULL"), default=None, unique=True
    )
    path: Mapped[str] = mapped_column(String(_PATH))
    sha256: Mapped[str] = mapped_column(String(_HASH))
    size_bytes: Mapped[int] = mapped_column(Integer)
    learner_config: Mapped[dict[str, Any]] = mapped_column(JSON)
    problem: Mapped[dict[str, Any]] = mapped_column(JSON)
    rewards: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: Figures of the last evaluation on eval-split days (None when not evaluated).
    evaluation: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    #: Mean training figures of the last logged window (loss, q_mean …).
    training: Mapped[dict[str, Any] | None] = mapped_column(JSON, default=None)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Report(JobMixin, Base):
    """A comparison report job (served by ``/v1/reports``, added later)."""

    __tablename__ = "reports"
    __table_args__ = (Index("ix_reports_state_created", "state", "created_at"),)

    id: Mapped[str] = mapped_column(String(_ID), primary_key=True)
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: The report's files (JSON, HTML), relative to the data dir, and their hashes.
    path: Mapped[str | None] = mapped_column(String(_PATH), default=None)
    sha256: Mapped[str | None] = mapped_column(String(_HASH), default=None)
    html_path: Mapped[str | None] = mapped_column(String(_PATH), default=None)
    html_sha256: Mapped[str | None] = mapped_column(String(_HASH), default=None)


class DataSetJob(JobMixin, Base):
    """A data-set job: generate a set and train its forecaster (``generate``), or train
    the demand forecaster of a registered set (``forecaster``).

    ``dataset_id`` is the set the job made (set when a ``generate`` job registered it, in
    the same transaction) or trains the forecaster of. Progress (``step`` of ``steps``)
    counts the generated days, then the forecaster's model fits.
    """

    __tablename__ = "dataset_jobs"
    __table_args__ = (Index("ix_dataset_jobs_state_created", "state", "created_at"),)

    id: Mapped[str] = mapped_column(String(_ID), primary_key=True)
    #: ``generate`` or ``forecaster``.
    kind: Mapped[str] = mapped_column(String(16))
    name: Mapped[str] = mapped_column(String(200))
    #: What was asked (the generation's configuration; {} for a forecaster job).
    request: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    dataset_id: Mapped[str | None] = mapped_column(
        ForeignKey("datasets.id", ondelete="CASCADE"), default=None, index=True
    )


class Schedule(Base):
    """A computed schedule (served by ``/v1/schedules``, added later)."""

    __tablename__ = "schedules"

    id: Mapped[str] = mapped_column(String(_ID), primary_key=True)
    #: A policy id, ``optimum`` or ``operator``.
    policy_ref: Mapped[str] = mapped_column(String(64))
    policy_id: Mapped[str | None] = mapped_column(
        ForeignKey("policies.id", ondelete="SET NULL"), default=None
    )
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow, index=True)
