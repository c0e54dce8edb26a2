"""``/v1/training-runs``: queue, list, read and cancel training jobs (admin to change)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query, Response, status

from app import crud, runs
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
from app.schemas import JobState, Page, TrainingRunCreate, TrainingRunOut

__all__ = ["router"]

router = APIRouter(prefix="/training-runs", tags=["training runs"])

RunId = Annotated[str, Path(min_length=1, max_length=64)]


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=TrainingRunOut,
    responses=errors(400, 401, 403, 404, 413),
)
def create_training_run(
    body: TrainingRunCreate,
    response: Response,
    session: WriteSessionDep,
    settings: SettingsDep,
    _: AdminKey,
) -> TrainingRunOut:
    """Queue a training run; a worker trains it (poll ``GET /v1/training-runs/{id}``)."""
    run = runs.submit_training_run(session, settings, body)
    session.commit()
    response.headers["Location"] = f"/v1/training-runs/{run.id}"
    return TrainingRunOut.of(run)


@router.get("", response_model=Page[TrainingRunOut], responses=errors(401, 403))
def list_training_runs(
    session: SessionDep,
    _: ReadKey,
    state: Annotated[JobState | None, Query(description="only runs in this state")] = None,
    limit: Limit = 100,
    offset: Offset = 0,
) -> Page[TrainingRunOut]:
    """Training runs, newest first."""
    rows, total = crud.list_training_runs(session, limit, offset, state)
    return Page[TrainingRunOut](items=[TrainingRunOut.of(row) for row in rows], total=total)


@router.get("/{run_id}", response_model=TrainingRunOut, responses=errors(401, 403, 404))
def get_training_run(run_id: RunId, session: SessionDep, _: ReadKey) -> TrainingRunOut:
    """One training run: state, progress, heartbeat, log tail, result or error."""
    return TrainingRunOut.of(crud.get_training_run(session, run_id))


@router.post(
    "/{run_id}/cancel",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=TrainingRunOut,
    responses=errors(401, 403, 404, 409),
)
def cancel_training_run(run_id: RunId, session: WriteSessionDep, _: AdminKey) -> TrainingRunOut:
    """Cancel a run: a queued one at once, a running one within seconds (its worker stops)."""
    run = crud.cancel_training_run(session, run_id)
    session.commit()
    return TrainingRunOut.of(run)
