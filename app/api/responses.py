"""The error answers of the routes, for the OpenAPI document."""

from __future__ import annotations

from typing import Any

from app.schemas import ErrorOut

__all__ = ["errors"]

_MEANING = {
    400: "a body that cannot be parsed (JSON that is not UTF-8, broken multipart)",
    401: "no API key, or an unknown or revoked one",
    403: "the API key's role is too low for this route",
    404: "no such resource",
    409: "the resource's state does not allow it",
    413: "request body larger than PUMPSCHED_MAX_JSON_BYTES (an upload: _MAX_UPLOAD_BYTES)",
    429: "the key's rate limit (PUMPSCHED_RATE_LIMITS) is reached: retry after Retry-After s",
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The ``responses`` of a route that may answer ``codes``; a keyed route (401) may
    also answer 429, its key's rate limit."""
    every = (*codes, 429) if 401 in codes and 429 not in codes else codes
    return {code: {"model": ErrorOut, "description": _MEANING[code]} for code in every}
