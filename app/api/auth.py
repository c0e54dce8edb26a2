"""The API key check, before the application reads the request's body.

:class:`ApiKeyMiddleware` finds the route a request is for; when the route needs a key
(it depends on :func:`app.api.deps.require`), the middleware looks the key of the
``Authorization: Bearer <key>`` header up in a short read-only transaction of its own and
answers 401 at once for a missing, unknown or revoked key — the body is not read then. A
known key is left in ``request.state.api_key`` for :func:`~app.api.deps.require`, which
checks its role (403). A request for no route, or for a route that needs no key, passes
unchecked (its 404 needs no key). A method a path does not have is a 405 whose ``Allow``
header lists every method of the path (Starlette's lists those of one route only).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from fastapi.dependencies.models import Dependant
from fastapi.responses import JSONResponse
from fastapi.routing import iter_route_contexts
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers
from starlette.routing import Router, compile_path
from starlette.types import ASGIApp, Receive, Scope, Send

from app import crud
from app.metrics import ROUTE_TEMPLATE_KEY
from app.models import ApiKey
from app.ratelimit import RateLimiter

__all__ = [
    "ROLE_ATTRIBUTE",
    "ApiKeyMiddleware",
    "RouteEntry",
    "RouteTable",
    "bearer_token",
    "route_path",
]

#: Attribute of the dependencies :func:`app.api.deps.require` makes: the role they need.
ROLE_ATTRIBUTE = "pumpsched_required_role"


def bearer_token(headers: Headers) -> str | None:
    """The key of an ``Authorization: Bearer <key>`` header, or ``None``."""
    scheme, _, token = headers.get("authorization", "").partition(" ")
    token = token.strip()
    if scheme.lower() != "bearer" or not token:
        return None
    return token


def _needs_key(dependant: Dependant | None) -> bool:
    if dependant is None:
        return False
    if getattr(dependant.call, ROLE_ATTRIBUTE, None) is not None:
        return True
    return any(_needs_key(sub) for sub in dependant.dependencies)


@dataclass(frozen=True)
class RouteEntry:
    """One route of the application: its path pattern, methods, and whether it needs a key."""

    path: str
    regex: re.Pattern[str]
    methods: frozenset[str]
    needs_key: bool


class RouteTable:
    """The application's routes, flattened (included routers too), built at first use."""

    def __init__(self, router: Router) -> None:
        self.router = router
        self._entries: list[RouteEntry] | None = None

    @property
    def entries(self) -> list[RouteEntry]:
        """Every HTTP route with its path pattern."""
        if self._entries is None:
            entries = []
            for context in iter_route_contexts(self.router.routes):
                path, methods = context.path_format, context.methods
                if not path or not methods:  # not an HTTP route of a path
                    continue
                regex, _, _ = compile_path(path)
                dependant = getattr(context.original_route, "dependant", None)
                entries.append(RouteEntry(path, regex, frozenset(methods), _needs_key(dependant)))
            self._entries = entries
        return self._entries

    def match(self, path: str, method: str) -> tuple[RouteEntry | None, set[str]]:
        """The route of ``method`` on ``path`` (or ``None``), and every method of the
        routes of ``path``.

        As in OpenAPI, a path without parameters wins over a templated one that also
        matches: ``/v1/datasets/generate`` has POST only, so a GET of it is a 405 (``Allow:
        POST``), not the data set ``generate`` of ``/v1/datasets/{dataset_id}``."""
        matching = [entry for entry in self.entries if entry.regex.match(path)]
        if any("{" not in entry.path for entry in matching):
            matching = [entry for entry in matching if "{" not in entry.path]
        found: RouteEntry | None = None
        allowed: set[str] = set()
        for entry in matching:
            allowed |= entry.methods
            if found is None and method in entry.methods:
                found = entry
        return found, allowed


def route_path(scope: Scope) -> str:
    """The path of ``scope`` below its root path."""
    path: str = scope["path"]
    root: str = scope.get("root_path", "")
    return path[len(root) :] if root and path.startswith(root) else path


class ApiKeyMiddleware:
    """401 for a request to a keyed route without a valid key, before its body is read.

    Parameters
    ----------
    app
        The application inside.
    router
        The application's router (to find the route of a request).
    sessions
        Read-only sessions (:func:`app.db.read_only`) for the lookup.
    write_sessions
        Sessions that write, to re-hash a key stored under a bare SHA-256 once.
    secret
        The secret of the keys' HMAC.
    limiter
        The keys' rate limits (:mod:`app.ratelimit`): a key over its role's is answered
        429 with ``Retry-After``, before the body is read. None: no limit.
    """

    def __init__(
        self,
        app: ASGIApp,
        router: Router,
        sessions: sessionmaker[Session],
        write_sessions: sessionmaker[Session],
        secret: bytes,
        limiter: RateLimiter | None = None,
    ) -> None:
        self.app = app
        self.limiter = limiter
        self.routes = RouteTable(router)
        self.sessions = sessions
        self.write_sessions = write_sessions
        self.secret = secret

    def _find(self, key: str) -> ApiKey | None:
        with self.sessions() as session:
            row = crud.find_api_key(session, key, self.secret)
            if row is not None:
                session.expunge(row)
        if row is not None and crud.needs_rehash(row, key):
            try:
                with self.write_sessions.begin() as session:
                    crud.rehash_api_key(session, row.id, key, self.secret)
            except SQLAlchemyError:  # the next lookup tries again
                pass
        return row

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, message: str) -> None:
        response = JSONResponse(
            {"detail": message}, status_code=401, headers={"WWW-Authenticate": "Bearer"}
        )
        await response(scope, receive, send)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Check the key of a keyed route's request, or pass the request on."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        route, allowed = self.routes.match(route_path(scope), scope["method"])
        if route is None and allowed:  # a path of the API, a method it has not: 405
            response = JSONResponse(
                {"detail": f"method {scope['method']} not allowed here"},
                status_code=405,
                headers={"Allow": ", ".join(sorted(allowed))},
            )
            await response(scope, receive, send)
            return
        if route is not None:
            scope[ROUTE_TEMPLATE_KEY] = route.path
        if route is None or not route.needs_key:
            await self.app(scope, receive, send)
            return
        key = bearer_token(Headers(scope=scope))
        if key is None:
            await self._refuse(
                scope, receive, send,
                "missing API key: send the header 'Authorization: Bearer <key>'",
            )  # fmt: skip
            return
        row = await run_in_threadpool(self._find, key)
        if row is None:
            await self._refuse(
                scope, receive, send, "invalid or revoked API key in the Authorization header"
            )
            return
        if self.limiter is not None:
            wait = self.limiter.take(row.id, row.role)
            if wait is not None:
                limit = self.limiter.limits[row.role]
                seconds = max(1, math.ceil(wait))
                response = JSONResponse(
                    {
                        "detail": f"rate limit of the {row.role} role reached ({limit.rate:g} "
                        f"requests/s per key, bursts of {limit.burst:g}): retry in {seconds} s"
                    },
                    status_code=429,
                    headers={"Retry-After": str(seconds)},
                )
                await response(scope, receive, send)
                return
        state: dict[str, Any] = scope.setdefault("state", {})
        state["api_key"] = row
        await self.app(scope, receive, send)
