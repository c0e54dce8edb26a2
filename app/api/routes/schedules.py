"""``/v1/schedules``: plan the next hours (role operate) and read a stored plan (read).

A schedule is computed within the request (a learned policy over 24 h takes well under a
second, the optimum a second or two, a shielded policy a few seconds: the shield looks 45
min ahead at each of the 1,440 steps) and stored.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request, Response, status

from app import crud, plans
from app.api.deps import (
    Limit,
    Offset,
    OperateKey,
    ReadKey,
    SessionDep,
    SettingsDep,
    WriteSessionDep,
)
from app.api.responses import errors
from app.schemas import Page
from app.schemas_planning import ScheduleCreate, ScheduleOut

__all__ = ["router"]

router = APIRouter(prefix="/schedules", tags=["schedules"])

ScheduleId = Annotated[str, Path(min_length=1, max_length=64)]


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=ScheduleOut,
    responses=errors(400, 401, 403, 409, 413),
)
def create_schedule(
    body: ScheduleCreate,
    request: Request,
    response: Response,
    session: WriteSessionDep,
    settings: SettingsDep,
    _: OperateKey,
) -> ScheduleOut:
    """Roll the policy (or the optimum, or the operator emulation) out from the start state
    in the step-wise EPANET simulation: blocks, trajectory, energy, cost, constraint check."""
    cache: plans.PolicyCache = request.app.state.policy_cache
    row = plans.compute_schedule(session, settings, cache, body)
    session.commit()
    response.headers["Location"] = f"/v1/schedules/{row.id}"
    return ScheduleOut.of(row)


@router.get("", response_model=Page[ScheduleOut], responses=errors(401, 403))
def list_schedules(
    session: SessionDep, _: ReadKey, limit: Limit = 20, offset: Offset = 0
) -> Page[ScheduleOut]:
    """Stored schedules, newest first."""
    rows, total = crud.list_schedules(session, limit, offset)
    return Page[ScheduleOut](items=[ScheduleOut.of(row) for row in rows], total=total)


@router.get("/{schedule_id}", response_model=ScheduleOut, responses=errors(401, 403, 404))
def get_schedule(schedule_id: ScheduleId, session: SessionDep, _: ReadKey) -> ScheduleOut:
    """One stored schedule."""
    return ScheduleOut.of(crud.get_schedule(session, schedule_id))
