"""Comparison reports as jobs: a request checked and queued, then built by a worker.

:func:`submit_report` refuses, before a row is written, what would make the job fail at
once: an unknown data set, a period without a complete day, more days than it holds, an
unknown policy (or one whose file is missing or not a policy), two policies of one name,
an ``mpc`` whose forecaster is not ready or whose period has no demand history, a price
series that does not cover the days the report prices (:func:`_check_tariff_covers`),
a multi-day optimum whose window is longer than the days evaluated; and a title with a
control character (the page's heading is one line of text).
:func:`build_report` is what a worker runs:
:func:`policies.catalog.evaluate_spec` for each policy, the optimum if asked
(:func:`policies.catalog.evaluate_optimum`) and the multi-day optimum if asked
(``multiday_optimum``: :func:`policies.catalog.evaluate_optimum_windows`), then
:func:`app.reports.write_report` into
``<data dir>/reports/<id>/`` (``report.json``, ``report.html``, ``charts/``), written
atomically; the row keeps both files' paths and hashes and the summary.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sqlalchemy.orm import Session

from app import crud
from app.artifacts import json_safe
from app.dataset_jobs import forecaster_status, read_registered_dataset
from app.errors import ConflictError, FieldError, NotFoundError
from app.jobs import append_log, path_redactor
from app.models import DataSet, Report
from app.reports import PolicyResult, write_report
from app.schemas import NO_CONTROL
from app.schemas_planning import ReportCreate
from app.settings import Settings
from policies.catalog import (
    OPERATOR,
    OPTIMUM,
    SHIELD_PREFIX,
    describe_policy,
    evaluate_optimum,
    evaluate_optimum_windows,
    evaluate_spec,
)
from policies.evaluation import RECORDED, EvalConfig
from policies.mpc import MPCConfig, is_mpc_spec, mpc_options
from simulator.dataset import DATA_FILE
from simulator.env import complete_day_starts
from simulator.errors import InputError
from simulator.files import file_sha256
from simulator.problem import ProblemConfig

__all__ = [
    "REPORTS_DIR",
    "BuiltReport",
    "PreparedReport",
    "build_report",
    "prepare_report",
    "read_html",
    "submit_report",
]

#: Where reports are written, relative to the data dir (one directory per report id).
REPORTS_DIR = Path("reports")
_BUILT_IN = (RECORDED, OPERATOR)


def _spec(session: Session, settings: Settings, ref: str, field: str) -> str:
    """The catalog spec of a report's policy reference (ids become artifact paths)."""
    text = ref.strip()
    prefix = ""
    if text.startswith(SHIELD_PREFIX):
        prefix, text = SHIELD_PREFIX, text.removeprefix(SHIELD_PREFIX).strip()
        if text == RECORDED:
            raise FieldError(field, f"{field} {ref!r}: the shield wraps a deciding policy")
    if text == OPTIMUM:
        raise FieldError(
            field, f"{field} {ref!r}: the optimum is the report's reference: set optimum: true"
        )
    if text in _BUILT_IN:
        return prefix + text
    if is_mpc_spec(text):
        try:
            mpc_options(text)
        except InputError as exc:
            raise FieldError(field, f"{field}: {exc}") from None
        return prefix + text
    try:
        row = crud.get_policy(session, text)
    except NotFoundError:
        raise FieldError(
            field,
            f"{field} {ref!r}: no such policy (GET /v1/policies lists them), and not one of "
            f"{', '.join(_BUILT_IN)}, shield:<id>",
        ) from None
    return prefix + str(settings.resolve(row.path))


def _specs(session: Session, settings: Settings, request: ReportCreate) -> list[str]:
    return [
        _spec(session, settings, ref, f"policies.{i}") for i, ref in enumerate(request.policies)
    ]


def _check_prerequisites(
    session: Session, settings: Settings, dataset: DataSet, period: str, specs: list[str]
) -> None:
    """What a report's policies need beside their spec: an ``mpc`` that forecasts needs the
    data set's forecaster, ready (:func:`app.dataset_jobs.forecaster_status`), and 7 days of
    demand before the first day it plans (so not the train split, which starts the set);
    422 on ``policies.<i>`` or ``period``."""
    status = None
    for i, spec in enumerate(specs):
        text = spec.removeprefix(SHIELD_PREFIX).strip()
        if not is_mpc_spec(text) or "perfect" in mpc_options(text):
            continue
        field = f"policies.{i}"
        if status is None:
            job = crud.latest_dataset_jobs(session, [dataset.id]).get(dataset.id)
            status = forecaster_status(settings, dataset, job)
        if status.state != "ready":
            raise FieldError(
                field,
                f"{field} {text!r}: the demand forecaster of data set {dataset.id!r} is "
                f"{status.state}: {status.detail}; or use mpc:perfect",
            )
        if period in ("train", "all"):
            raise FieldError(
                "period",
                f"period {period!r}: {field} {text!r} forecasts each day from the 7 days of "
                "demand before it, and this period starts on the data set's first day; "
                "evaluate on eval or test (a set of 2 or 3 years), or use mpc:perfect",
            )


def _check_tariff_covers(folder: Path, request: ReportCreate, specs: list[str]) -> None:
    """A price series must price every minute the report's evaluations price: each
    evaluated day (the period's first ``days`` complete days, as
    :class:`~simulator.env.DayEpisodes` finds them in the set's file ``folder``) and, for
    an ``mpc`` that minimises the tariff, what the day's last plan looks ahead to
    (:meth:`policies.mpc.MPCPolicy.horizon_steps`: ``horizon_hours``, then on to the next
    midnight); 422 on ``tariff``. A flat or time-of-use tariff prices every hour."""
    tariff = request.checked_tariff()
    if tariff is None or tariff.week_eur_kwh is not None:
        return
    problem = ProblemConfig()
    try:
        frame = pd.read_parquet(folder / DATA_FILE, columns=["timestamp", "split"])
    except (OSError, ValueError) as exc:
        raise FieldError("dataset_id", f"dataset_id: the data set's {DATA_FILE}: {exc}") from exc
    split = None if request.period == "all" else request.period
    starts = complete_day_starts(frame, split, problem)[: request.days]
    times = pd.DatetimeIndex(frame["timestamp"])
    days = pd.DatetimeIndex([times[k] for k in starts])
    if days.empty:  # refused before as a period without a complete day
        return
    unshielded = [spec.removeprefix(SHIELD_PREFIX).strip() for spec in specs]
    planning = any(is_mpc_spec(s) and "flat" not in mpc_options(s) for s in unshielded)
    span = pd.Timedelta(days=1)
    if planning:  # a plan made at the day's last step, as MPCPolicy.horizon_steps ends it
        last = days[0] + span - pd.Timedelta(seconds=problem.step_seconds)
        end = (last + pd.Timedelta(hours=MPCConfig().horizon_hours)).normalize() + span
        span = end - days[0]
    offsets = pd.to_timedelta(np.arange(int(span / pd.Timedelta(hours=1))), unit="h")
    hours = pd.DatetimeIndex(np.unique((days.values[:, None] + offsets.values).ravel()))
    try:
        tariff.prices_eur_kwh(hours)
    except InputError as exc:
        first, last_day = f"{days[0]:%Y-%m-%d}", f"{days[-1]:%Y-%m-%d}"
        what = f"the {request.period} period's evaluated days, {first} … {last_day}"
        if planning:
            what += f", and the {span.days - 1} day(s) after each that mpc plans over"
        raise FieldError("tariff", f"tariff: {exc}; the report prices {what}") from exc


def _available_days(dataset: DataSet, period: str) -> int:
    counts = dataset.days_per_split
    return int(sum(counts.values())) if period == "all" else int(counts.get(period, 0))


def _check_title(title: str | None) -> None:
    """A title is a label (:data:`app.schemas.NO_CONTROL`): one line of text, the report
    page's title and heading, without a control character (a line break, a NUL …); 422
    on ``title``."""
    if title is not None and re.fullmatch(NO_CONTROL, title) is None:
        found = next(c for c in title if re.fullmatch(NO_CONTROL, c) is None)
        raise FieldError(
            "title",
            f"title {title!r}: give one line of text, without control characters "
            f"(U+{ord(found):04X})",
        )


def submit_report(session: Session, settings: Settings, request: ReportCreate) -> Report:
    """Check ``request`` and queue it; :class:`FieldError` names the field at fault."""
    _check_title(request.title)
    dataset = session.get(DataSet, request.dataset_id)
    if dataset is None:  # 404, as the OpenAPI document says
        raise NotFoundError(
            f"dataset_id {request.dataset_id!r}: no such data set (GET /v1/datasets lists them)"
        )
    available = _available_days(dataset, request.period)
    if available < 1:
        raise FieldError(
            "period",
            f"period {request.period!r}: data set {dataset.id!r} has no complete day in it",
        )
    if request.days is not None and request.days > available:
        raise FieldError(
            "days",
            f"days {request.days}: the {request.period} period of data set {dataset.id!r} "
            f"holds {available} complete days; give at most {available}",
        )
    evaluated = available if request.days is None else request.days
    window = request.multiday_optimum
    if window is not None and window > evaluated:
        raise FieldError(
            "multiday_optimum",
            f"multiday_optimum {window}: the multi-day optimum plans windows of {window} "
            f"days and the report evaluates {evaluated} days of the {request.period} "
            f"period: give days {window} or more, or a window of at most {evaluated}",
        )
    specs = _specs(session, settings, request)
    _check_prerequisites(session, settings, dataset, request.period, specs)
    folder = settings.resolve(dataset.path)
    session.commit()  # loading the artifacts takes a while: not under SQLite's write lock
    redact = path_redactor(settings.data_dir)  # the server's paths, as a job's log has them
    names: dict[str, int] = {}
    for i, spec in enumerate(specs):
        field = f"policies.{i}"
        try:
            name = describe_policy(spec).name
        except InputError as exc:
            raise FieldError(field, redact(f"{field}: {exc}")) from exc
        if name in names:
            raise FieldError(
                field,
                f"{field}: policy {request.policies[i]!r} has the name {name!r} of "
                f"policies.{names[name]}: a report compares policies of distinct names",
            )
        names[name] = i
    _check_tariff_covers(folder, request, specs)
    steps = len(request.policies) + (1 if request.optimum else 0) + (1 if window else 0)
    row = Report(
        id=crud.new_id(),
        request=request.model_dump(mode="json"),
        steps=steps,
        log=append_log("", f"queued: {len(request.policies)} policies on data set {dataset.id}"),
    )
    session.add(row)
    session.flush()
    return row


@dataclass(frozen=True)
class BuiltReport:
    """A written report: its summary and files (paths as the database keeps them)."""

    summary: dict[str, Any]
    json_path: str
    json_sha256: str
    html_path: str
    html_sha256: str


@dataclass(frozen=True)
class PreparedReport:
    """What a report job evaluates, read from the database (which it no longer needs)."""

    id: str
    request: ReportCreate
    specs: list[str]
    dataset_folder: Path
    dataset_sha256: str
    config: EvalConfig
    days: range | None


def prepare_report(session: Session, settings: Settings, report: Report) -> PreparedReport:
    """The report's policies as specs, its data set read and checked, its configuration.

    Keep the session short: SQLite holds its write lock for a transaction's length.
    """
    request = ReportCreate.model_validate(report.request)
    try:
        specs = _specs(session, settings, request)
    except FieldError as exc:  # a policy row vanished since the request was queued
        raise InputError(str(exc)) from exc
    row = session.get(DataSet, request.dataset_id)
    if row is None:
        raise InputError(f"data set {request.dataset_id} is no longer registered")
    config = EvalConfig(split=None if request.period == "all" else request.period,
                        tariff=request.checked_tariff())  # fmt: skip
    days = None if request.days is None else range(request.days)
    folder = settings.resolve(row.path)
    return PreparedReport(report.id, request, specs, folder, row.sha256, config, days)


def build_report(
    settings: Settings, prepared: PreparedReport, progress: Callable[[int, str], None]
) -> BuiltReport:
    """Evaluate the report's policies and write it; ``progress(done, line)`` after each
    evaluation (it may raise to stop the job). :class:`InputError` on unusable input."""
    request, config, days = prepared.request, prepared.config, prepared.days
    dataset = read_registered_dataset(
        request.dataset_id, prepared.dataset_folder, prepared.dataset_sha256
    )
    results = []
    for i, (ref, spec) in enumerate(zip(request.policies, prepared.specs, strict=True)):
        evaluation, info = evaluate_spec(spec, dataset, config, days)
        source = info.source if info.source == "built-in" else f"policy {ref}"
        results.append(PolicyResult(evaluation, source, info.algo, info.reward, info.seed))
        totals = evaluation.totals()
        progress(
            i + 1,
            f"evaluated {info.name} ({ref}): {totals['days']} days, "
            f"{totals['corrected_energy_kwh']:,.0f} kWh corrected",
        )
    optimum = None
    if request.optimum:
        optimum = evaluate_optimum(dataset, config, days)
        energy = optimum.totals()["energy_kwh"]
        progress(len(prepared.specs) + 1, f"evaluated the optimum: {energy:,.0f} kWh")
    multiday = None
    if request.multiday_optimum is not None:
        multiday = evaluate_optimum_windows(dataset, config, days, request.multiday_optimum)
        energy = multiday.totals()["corrected_energy_kwh"]
        done = len(prepared.specs) + (2 if optimum is not None else 1)
        progress(done, f"evaluated the multi-day optimum {multiday.name}: {energy:,.0f} kWh")
    out = settings.data_dir / REPORTS_DIR / prepared.id
    title = request.title or f"pumpsched comparison report {prepared.id[:8]}"
    summary = write_report(
        results, out, optimum, title=title, overwrite=True, multiday_optimum=multiday
    )
    json_file, html_file = out / "report.json", out / "report.html"
    return BuiltReport(
        summary=json_safe(summary),
        json_path=settings.stored_path(json_file),
        json_sha256=file_sha256(json_file),
        html_path=settings.stored_path(html_file),
        html_sha256=file_sha256(html_file),
    )


def read_html(settings: Settings, report: Report) -> str:
    """The report's HTML page, checked against its hash (:class:`ConflictError` if not)."""
    assert report.html_path is not None
    path = settings.resolve(report.html_path)
    try:
        data = path.read_bytes()
    except OSError:
        raise ConflictError(
            f"report {report.id!r}: its page {report.html_path} is missing"
        ) from None
    if hashlib.sha256(data).hexdigest() != report.html_sha256:
        raise ConflictError(f"report {report.id!r}: its page changed since it was written")
    return data.decode()
