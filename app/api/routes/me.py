"""``GET /v1/me``: the caller's own API key (its role: what the dashboard offers)."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import ReadKey
from app.api.responses import errors
from app.schemas import ApiKeyOut

__all__ = ["router"]

router = APIRouter(tags=["api keys"])


@router.get("/me", response_model=ApiKeyOut, responses=errors(401, 403))
def who_am_i(key: ReadKey) -> ApiKeyOut:
    """The API key of the request (never the key itself nor its hash): its id, name and
    role (read < operate < admin)."""
    return ApiKeyOut.of(key)
