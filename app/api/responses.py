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
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The ``responses`` of a route that may answer ``codes``."""
    return {code: {"model": ErrorOut, "description": _MEANING[code]} for code in codes}
