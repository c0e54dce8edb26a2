"""Data sets of the service: SCADA uploads imported, and data sets on disk registered.

An upload goes through :func:`simulator.scada.import_scada`, the validated importer of
``pumpsched data import``: any bad row fails the import (naming its line) unless
``repair``, and nothing is written then — neither the data set nor a row. The data set is
written atomically into ``<data dir>/datasets/<id>/``; the uploaded file itself is kept
only while it is imported. The import runs outside any database transaction (on SQLite
none holds the write lock meanwhile); only the row's insert is one, together with the
job that trains the set's demand forecaster (:func:`app.dataset_jobs.queue_forecaster`):
the upload answers at once, and ``GET /v1/datasets/{id}`` shows that job's state.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path, PurePath
from typing import Any, BinaryIO

from sqlalchemy.orm import Session, sessionmaker

from app.crud import new_id
from app.dataset_jobs import queue_forecaster
from app.errors import FieldError
from app.models import DataSet
from app.settings import Settings
from simulator.dataset import SPLITS, Dataset
from simulator.env import DayEpisodes
from simulator.errors import InputError
from simulator.problem import ProblemConfig
from simulator.scada import ImportConfig, import_scada

__all__ = ["LOG_SUFFIXES", "count_days", "import_upload", "register_dataset"]

#: File name endings of the logs the importer reads.
LOG_SUFFIXES = (".csv", ".parquet")
#: Problems of a repaired import kept in the data set's row.
_PROBLEMS_KEPT = 100
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")
_MAX_NAME = 100
_PARQUET_MAGIC = b"PAR1"


def count_days(dataset: Dataset) -> dict[str, int]:
    """Complete operating days (episodes of the decision problem) in each split."""
    problem = ProblemConfig()
    days = {}
    for split in SPLITS:
        try:
            days[split] = len(DayEpisodes(dataset.frame, split, problem))
        except InputError:  # no complete day in that split
            days[split] = 0
    return days


def register_dataset(
    session: Session,
    settings: Settings,
    dataset: Dataset,
    *,
    name: str | None = None,
    ident: str | None = None,
    import_report: dict[str, Any] | None = None,
    days_per_split: dict[str, int] | None = None,
) -> DataSet:
    """Add a row for ``dataset`` (written by :func:`simulator.dataset.write_dataset`);
    ``days_per_split`` is counted here unless given."""
    if dataset.path is None or not dataset.sha256:
        raise InputError("only a data set written to disk can be registered")
    manifest = dataset.manifest
    row = DataSet(
        id=ident or new_id(),
        name=name or dataset.path.name,
        path=settings.stored_path(dataset.path),
        sha256=dataset.sha256,
        source=str(manifest.get("source", "unknown")),
        origin=manifest.get("origin"),
        origin_sha256=manifest.get("origin_sha256"),
        rows=len(dataset.frame),
        step_seconds=int(manifest.get("step_seconds", 60)),
        first_timestamp=str(manifest.get("first_timestamp")),
        last_timestamp=str(manifest.get("last_timestamp")),
        rows_per_split={k: int(v) for k, v in dict(manifest.get("rows_per_split", {})).items()},
        days_per_split=days_per_split if days_per_split is not None else count_days(dataset),
        import_report=import_report or {},
    )
    session.add(row)
    session.flush()
    return row


def _upload_name(filename: str | None, head: bytes) -> str:
    """The upload's file name, safe on disk: its last part, plain characters, ≤ 100 long,
    ending in .csv or .parquet. Any name is accepted (the OpenAPI document constrains
    none): a name without either ending is read as Parquet when the file starts with
    Parquet's magic bytes ``PAR1`` (``head``), as CSV otherwise."""
    name = PurePath((filename or "").replace("\\", "/")).name
    suffix = next((s for s in LOG_SUFFIXES if name.lower().endswith(s)), None)
    stem = name if suffix is None else name[: -len(suffix)]
    if suffix is None:
        suffix = ".parquet" if head.startswith(_PARQUET_MAGIC) else ".csv"
    stem = _UNSAFE.sub("_", stem)[: _MAX_NAME - len(suffix)]
    return f"{stem or 'log'}{suffix}"


def import_upload(
    sessions: sessionmaker[Session],
    settings: Settings,
    upload: BinaryIO,
    filename: str | None,
    *,
    name: str | None = None,
    repair: bool = False,
    config: ImportConfig | None = None,
) -> DataSet:
    """Import the SCADA log ``upload`` (named ``filename``) as a new data set and row.

    The log is imported with no transaction open; the row is then added and committed
    in a session of ``sessions`` of its own, so that the data set on disk and its row
    come together: when the commit fails, the data set is removed again.

    A set long enough for a demand forecaster gets a job that trains one, queued in the
    same transaction.

    Raises
    ------
    FieldError
        On the field ``file`` for any problem the importer finds (its message names the
        lines); nothing is written then.
    """
    head = upload.read(len(_PARQUET_MAGIC))
    upload.seek(0)
    log_name = _upload_name(filename, head)
    ident = new_id()
    scratch = settings.uploads_dir / ident
    target = settings.datasets_dir / ident
    scratch.mkdir(parents=True, exist_ok=True)
    try:
        source = scratch / log_name
        with source.open("wb") as handle:
            shutil.copyfileobj(upload, handle, length=1024 * 1024)
        try:
            report = import_scada(source, target, repair=repair, config=config)
        except InputError as exc:
            raise FieldError("file", str(exc).replace(str(source), log_name), "scada") from exc
        summary = {
            "repair": repair,
            "rows_read": report.rows_read,
            "rows_dropped": report.rows_dropped,
            "minutes_interpolated": report.minutes_interpolated,
            "minutes_bridged": report.minutes_bridged,
            "problem_counts": dict(report.problem_counts),
            "problems": list(report.problems[:_PROBLEMS_KEPT]),
            "derived": list(report.derived),
        }
        try:
            days = count_days(report.dataset)
            with sessions() as session:
                row = register_dataset(
                    session, settings, report.dataset, name=name or Path(log_name).stem,
                    ident=ident, import_report=summary, days_per_split=days,
                )  # fmt: skip
                queue_forecaster(session, settings, row)
                session.commit()
        except BaseException:
            shutil.rmtree(target, ignore_errors=True)
            raise
        return row
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
