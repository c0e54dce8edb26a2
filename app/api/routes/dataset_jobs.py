"""``/v1/dataset-jobs``: the jobs that generate data sets and train their forecasters —
list and read them (read), cancel one (admin)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query, status

from app import crud
from app.api.deps import AdminKey, Limit, Offset, ReadKey, SessionDep, WriteSessionDep
from app.api.responses import errors
from app.schemas import DataSetJobOut, JobState, Page

__all__ = ["router"]

router = APIRouter(prefix="/dataset-jobs", tags=["data sets"])

JobId = Annotated[str, Path(min_length=1, max_length=64)]


@router.get("", response_model=Page[DataSetJobOut], responses=errors(401, 403))
def list_dataset_jobs(
    session: SessionDep,
    _: ReadKey,
    state: Annotated[JobState | None, Query(description="only jobs in this state")] = None,
    limit: Limit = 100,
    offset: Offset = 0,
) -> Page[DataSetJobOut]:
    """Data-set jobs (generate, forecaster), newest first."""
    rows, total = crud.list_dataset_jobs(session, limit, offset, state)
    return Page[DataSetJobOut](items=[DataSetJobOut.of(row) for row in rows], total=total)


@router.get("/{job_id}", response_model=DataSetJobOut, responses=errors(401, 403, 404))
def get_dataset_job(job_id: JobId, session: SessionDep, _: ReadKey) -> DataSetJobOut:
    """One data-set job: state, phase, progress, log tail, result or error."""
    return DataSetJobOut.of(crud.get_dataset_job(session, job_id))


@router.post(
    "/{job_id}/cancel",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=DataSetJobOut,
    responses=errors(401, 403, 404, 409),
)
def cancel_dataset_job(job_id: JobId, session: WriteSessionDep, _: AdminKey) -> DataSetJobOut:
    """Cancel a data-set job: a queued one at once, a running one after its current day
    or forecaster model (a set generated but not yet registered is discarded)."""
    row = crud.cancel_dataset_job(session, job_id)
    session.commit()
    return DataSetJobOut.of(row)
