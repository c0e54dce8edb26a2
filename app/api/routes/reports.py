"""``/v1/reports``: queue comparison reports (admin), read them and their HTML page (read)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, Response, status
from fastapi.responses import HTMLResponse

from app import crud, report_jobs
from app.api.deps import (
    AdminKey,
    Limit,
    Offset,
    ReadKey,
    SessionDep,
    SettingsDep,
    WriteSessionDep,
)
from app.api.responses import errors
from app.errors import ConflictError
from app.schemas import JobState, Page
from app.schemas_planning import ReportCreate, ReportOut

__all__ = ["router"]

router = APIRouter(prefix="/reports", tags=["reports"])

ReportId = Annotated[str, Path(min_length=1, max_length=64)]


def _json_errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """:func:`errors` as JSON on a route whose own answer is HTML (FastAPI would document
    the error model under the route's media type)."""
    schema = {"$ref": "#/components/schemas/ErrorOut"}
    return {
        code: {
            "description": answer["description"],
            "content": {"application/json": {"schema": schema}},
        }
        for code, answer in errors(*codes).items()
    }


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=ReportOut,
    responses=errors(400, 401, 403, 404, 413),
)
def create_report(
    body: ReportCreate, response: Response, session: WriteSessionDep, settings: SettingsDep,
    _: AdminKey,
) -> ReportOut:  # fmt: skip
    """Queue a report; a worker evaluates each policy (and the optimum) on the period and
    writes report.json and report.html (poll ``GET /v1/reports/{id}``)."""
    row = report_jobs.submit_report(session, settings, body)
    session.commit()
    response.headers["Location"] = f"/v1/reports/{row.id}"
    return ReportOut.of(row)


@router.get("", response_model=Page[ReportOut], responses=errors(401, 403))
def list_reports(
    session: SessionDep,
    _: ReadKey,
    state: Annotated[JobState | None, Query(description="only reports in this state")] = None,
    limit: Limit = 100,
    offset: Offset = 0,
) -> Page[ReportOut]:
    """Reports, newest first."""
    rows, total = crud.list_reports(session, limit, offset, state)
    return Page[ReportOut](items=[ReportOut.of(row) for row in rows], total=total)


@router.get("/{report_id}", response_model=ReportOut, responses=errors(401, 403, 404))
def get_report(report_id: ReportId, session: SessionDep, _: ReadKey) -> ReportOut:
    """One report: state, progress, log and, once done, its summary (report.json)."""
    return ReportOut.of(crud.get_report(session, report_id))


@router.get(
    "/{report_id}/html",
    response_class=HTMLResponse,
    responses={
        200: {"content": {"text/html": {}}, "description": "the self-contained report page"},
        **_json_errors(401, 403, 404, 409),
    },
)
def get_report_html(
    report_id: ReportId, session: SessionDep, settings: SettingsDep, _: ReadKey
) -> HTMLResponse:
    """The report's HTML page (charts embedded); 409 until the report has succeeded."""
    row = crud.get_report(session, report_id)
    if row.state != "succeeded" or row.html_path is None or row.html_sha256 is None:
        raise ConflictError(f"report {report_id!r} is {row.state}: it has no HTML page yet")
    text = report_jobs.read_html(settings, row)
    return HTMLResponse(text, headers={"ETag": f'"{row.html_sha256}"'})


@router.post(
    "/{report_id}/cancel",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=ReportOut,
    responses=errors(401, 403, 404, 409),
)
def cancel_report(report_id: ReportId, session: WriteSessionDep, _: AdminKey) -> ReportOut:
    """Cancel a report: a queued one at once, a running one after its current policy."""
    row = crud.cancel_job(session, "report", report_id)
    session.commit()
    return ReportOut.of(row)
