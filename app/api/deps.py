"""What a route gets by dependency injection: settings, a session, metrics and the caller.

Authentication: ``Authorization: Bearer <key>``. Without a key (or with an unknown or
revoked one) a route answers 401 — :class:`app.api.auth.ApiKeyMiddleware` checks the key
before the body is read; with a key whose role is below the route's, 403.

Sessions: :data:`SessionDep` is read-only (on SQLite a deferred transaction that never
holds the write lock); a route that writes takes :data:`WriteSessionDep` and keeps its
transaction short (computations run before it, or after a commit).

Threads: the dependencies that only read the application's state or the request (the
settings, the metrics, the caller's role) are coroutines, so FastAPI runs them on the
event loop; a plain function would cost a hop to the thread pool and back each (FastAPI
runs sync dependencies there). The sessions' generators stay functions: opening and
closing a session may wait on the database, which must not block the loop.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Query, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from app.api.auth import ROLE_ATTRIBUTE
from app.metrics import ServiceMetrics
from app.models import ApiKey
from app.schemas import MAX_PAGE
from app.security import role_allows
from app.settings import Settings

__all__ = [
    "AdminKey",
    "Limit",
    "MetricsDep",
    "Offset",
    "OperateKey",
    "ReadKey",
    "SessionDep",
    "SettingsDep",
    "WriteSessionDep",
    "get_metrics",
    "get_session",
    "get_settings",
    "require",
]

_bearer = HTTPBearer(
    auto_error=False,
    description="An API key (pumpsched apikey create --role read|operate|admin)",
)


async def get_settings(request: Request) -> Settings:
    """The application's settings."""
    settings: Settings = request.app.state.settings
    return settings


async def get_metrics(request: Request) -> ServiceMetrics:
    """The application's metrics (counters to increment)."""
    metrics: ServiceMetrics = request.app.state.metrics
    return metrics


def get_session(request: Request) -> Iterator[Session]:
    """A read-only session for the request (:func:`app.db.read_only`)."""
    with request.app.state.read_sessions() as session:
        yield session


def get_write_session(request: Request) -> Iterator[Session]:
    """A session that may write; what the route did not commit is rolled back."""
    with request.app.state.sessions() as session:
        yield session


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
WriteSessionDep = Annotated[Session, Depends(get_write_session)]
MetricsDep = Annotated[ServiceMetrics, Depends(get_metrics)]
Limit = Annotated[int, Query(ge=1, le=MAX_PAGE, description="items per page")]
Offset = Annotated[int, Query(ge=0, le=2**31 - 1, description="items to skip")]
_Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]


def require(role: str) -> Callable[..., Awaitable[ApiKey]]:
    """A dependency that lets through callers whose key has ``role`` or a higher one.

    The key itself was checked (401) by :class:`app.api.auth.ApiKeyMiddleware`, which
    recognises the routes that need one by this dependency; the bearer scheme here puts
    the key into the OpenAPI document.
    """

    async def caller(request: Request, credentials: _Credentials) -> ApiKey:
        key: ApiKey | None = getattr(request.state, "api_key", None)
        if key is None:  # the middleware lets no keyless request through to here
            raise HTTPException(
                status.HTTP_401_UNAUTHORIZED,
                "missing API key: send the header 'Authorization: Bearer <key>'",
                headers={"WWW-Authenticate": "Bearer"},
            )
        if not role_allows(key.role, role):
            raise HTTPException(
                status.HTTP_403_FORBIDDEN,
                f"{request.method} {request.url.path} needs an API key of role {role}; "
                f"this key has role {key.role}",
            )
        return key

    setattr(caller, ROLE_ATTRIBUTE, role)
    return caller


ReadKey = Annotated[ApiKey, Depends(require("read"))]
OperateKey = Annotated[ApiKey, Depends(require("operate"))]
AdminKey = Annotated[ApiKey, Depends(require("admin"))]
