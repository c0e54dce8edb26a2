"""``/v1/api-keys``: create, list and revoke the service's API keys (admin only).

A key is shown in clear once, in the answer that creates it; listings show only its first
characters (``shown``). A revoked key is refused (401) by every route from the moment the
revocation is committed.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Response, status

from app import crud
from app.api.deps import AdminKey, Limit, Offset, SessionDep, SettingsDep, WriteSessionDep
from app.api.responses import errors
from app.schemas import ApiKeyCreate, ApiKeyCreated, ApiKeyOut, Page

__all__ = ["router"]

router = APIRouter(prefix="/api-keys", tags=["api keys"])

KeyId = Annotated[int, Path(ge=1, le=2**31 - 1, description="the key's id")]


@router.get("", response_model=Page[ApiKeyOut], responses=errors(401, 403))
def list_api_keys(
    session: SessionDep, _: AdminKey, limit: Limit = 100, offset: Offset = 0
) -> Page[ApiKeyOut]:
    """API keys, revoked ones too, newest first: never the key nor its hash."""
    rows, total = crud.list_api_keys(session, limit, offset)
    return Page[ApiKeyOut](items=[ApiKeyOut.of(row) for row in rows], total=total)


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=ApiKeyCreated,
    responses=errors(400, 401, 403, 413),
)
def create_api_key(
    body: ApiKeyCreate,
    response: Response,
    session: WriteSessionDep,
    settings: SettingsDep,
    _: AdminKey,
) -> ApiKeyCreated:
    """Create a random key of ``role``; the answer holds the key in clear, the only time it
    is shown (the service keeps its HMAC-SHA-256 under the server's secret)."""
    row, key = crud.create_api_key(session, body.role, body.name, secret=settings.api_key_secret())
    session.commit()
    response.headers["Cache-Control"] = "no-store"
    return ApiKeyCreated.of_new(row, key)


@router.post("/{key_id}/revoke", response_model=ApiKeyOut, responses=errors(401, 403, 404, 409))
def revoke_api_key(key_id: KeyId, session: WriteSessionDep, _: AdminKey) -> ApiKeyOut:
    """Revoke a key at once: every route answers it 401 from now on.

    Not idempotent: revoking a revoked key is a 409 (its revocation time stays). Revoking
    the last active admin key is a 409 as well, so that the service keeps an
    administrator; create another admin key first. An admin may revoke the key it calls
    with while another admin key is active.
    """
    row = crud.revoke_api_key(session, key_id)
    session.commit()
    return ApiKeyOut.of(row)
