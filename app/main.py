"""The FastAPI application: :func:`create_app` builds it from :class:`app.settings.Settings`.

``uvicorn --factory app.main:create_app`` serves it as well as ``pumpsched serve`` does
(which also migrates the database and starts the workers). OpenAPI at ``/openapi.json``,
interactive docs at ``/docs``.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import anyio
from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import HTMLResponse, JSONResponse
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.auth import ApiKeyMiddleware
from app.api.router import api_router
from app.api.routes import health
from app.apidocs import docs_page
from app.dashboard import router as dashboard_router
from app.db import head_revision, make_engine, make_sessionmaker, read_only
from app.errors import ConflictError, FieldError, NotFoundError
from app.metrics import LatencyMiddleware, ServiceMetrics
from app.plans import PolicyCache, warm_up
from app.ratelimit import RateLimiter
from app.settings import Settings
from simulator.errors import InputError

__all__ = ["BodyLimitMiddleware", "create_app"]

_DESCRIPTION = """Decision support for pump scheduling: trained policies, training runs and
operation data sets of the water works.

Authenticate with an API key: `Authorization: Bearer <key>` (`pumpsched apikey create --role
read|operate|admin`). Roles: `read` lists and reads, `operate` also asks for recommendations
and schedules, `admin` also trains, queues reports, uploads data sets and manages the API
keys. `/healthz` and `/metrics` need no key.

Errors are JSON: `{"detail": "…"}`, or for 422 a list of `{"loc": [...], "msg": "…"}` whose
`loc` names the field at fault."""


def _version() -> str:
    try:
        return version("pumpsched")
    except PackageNotFoundError:
        return "0+unknown"


#: The Content-Security-Policy of every HTML page (dashboard, report, /docs): everything
#: from the service itself; charts as data: images; inline styles (the report page's).
CONTENT_SECURITY_POLICY = (
    "default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; "
    "script-src 'self'; connect-src 'self'; object-src 'none'; base-uri 'none'; "
    "frame-ancestors 'none'; form-action 'self'"
)


class SecurityHeadersMiddleware:
    """``X-Content-Type-Options: nosniff`` on every response, and
    :data:`CONTENT_SECURITY_POLICY` on every HTML one."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Add the headers to the response's start message."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                names = {name.lower() for name, _ in headers}
                if b"x-content-type-options" not in names:
                    headers.append((b"x-content-type-options", b"nosniff"))
                kind = Headers(raw=headers).get("content-type", "")
                if kind.startswith("text/html") and b"content-security-policy" not in names:
                    headers.append((b"content-security-policy", CONTENT_SECURITY_POLICY.encode()))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, with_headers)


class BodyLimitMiddleware:
    """413, before the application runs, for a request body larger than its limit, and 408
    for a body that stalls.

    The limit is ``max_upload_bytes`` on the upload paths (``POST /v1/datasets``) and
    ``max_json_bytes`` everywhere else. A body with a ``Content-Length`` is judged by it,
    unread; a chunked one is read (up to the limit, in memory) before the application
    sees it. Each part of a body must arrive within ``read_timeout`` seconds of the last:
    else the answer is 408 and the connection is closed (uvicorn itself waits forever).
    """

    def __init__(
        self,
        app: ASGIApp,
        max_bytes: int,
        max_json_bytes: int | None = None,
        upload_paths: tuple[str, ...] = ("/v1/datasets",),
        read_timeout: float | None = None,
    ) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.max_json_bytes = max_json_bytes if max_json_bytes is not None else max_bytes
        self.upload_paths = upload_paths
        self.read_timeout = read_timeout

    def _limit(self, scope: Scope) -> tuple[int, str]:
        if scope.get("path", "") in self.upload_paths:
            return self.max_bytes, "upload"
        return self.max_json_bytes, "json"

    async def _refuse(
        self, scope: Scope, receive: Receive, send: Send, size: str, limit: tuple[int, str]
    ) -> None:
        if limit[1] == "upload":
            detail = (
                f"request body (the uploaded file) of {size} bytes is larger than the limit "
                f"of {limit[0]:,} bytes (PUMPSCHED_MAX_UPLOAD_BYTES); split the log"
            )
        else:
            detail = (
                f"request body of {size} bytes is larger than the limit of {limit[0]:,} "
                "bytes (PUMPSCHED_MAX_JSON_BYTES)"
            )
        response = JSONResponse({"detail": detail}, status_code=413)
        await response(scope, receive, send)

    def _timed(self, receive: Receive, send: Send) -> tuple[Receive, Send]:
        """``receive`` with the read timeout (a 408 sent, then a disconnect), and a
        ``send`` that drops what the application sends after that 408."""
        if self.read_timeout is None:
            return receive, send
        timeout = self.read_timeout
        answered = False

        async def timed_receive() -> Message:
            nonlocal answered
            if answered:
                return {"type": "http.disconnect"}
            with anyio.move_on_after(timeout) as scope:
                message = await receive()
            if not scope.cancelled_caught:
                return message
            answered = True
            await send(
                {
                    "type": "http.response.start",
                    "status": 408,
                    "headers": [(b"content-type", b"application/json"), (b"connection", b"close")],
                }
            )
            detail = f'{{"detail": "request body not received within {timeout:g} s"}}'
            await send({"type": "http.response.body", "body": detail.encode()})
            return {"type": "http.disconnect"}

        async def guarded_send(message: Message) -> None:
            if not answered:
                await send(message)

        return timed_receive, guarded_send

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Refuse a too-large request, or pass it on."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self._limit(scope)
        receive, send = self._timed(receive, send)
        headers = Headers(scope=scope)
        length = headers.get("content-length", "")
        if length.isdigit():
            if int(length) > limit[0]:
                await self._refuse(scope, receive, send, f"{int(length):,}", limit)
                return
            await self.app(scope, receive, send)
            return
        if "transfer-encoding" not in headers:  # no body
            await self.app(scope, receive, send)
            return
        chunks: list[bytes] = []
        total = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away (or timed out)
                return
            chunks.append(message.get("body", b""))
            total += len(chunks[-1])
            if total > limit[0]:
                await self._refuse(scope, receive, send, f"more than {limit[0]:,}", limit)
                return
            if not message.get("more_body", False):
                break
        body: list[Message] = [{"type": "http.request", "body": b"".join(chunks)}]

        async def replay() -> Message:
            return body.pop() if body else await receive()

        await self.app(scope, replay, send)


#: Characters of a request's input a 422 echoes back at most (per error).
ECHO_CHARACTERS = 200


def _json_safe_errors(value: Any) -> Any:  # noqa: ANN401 - any JSON-like data
    """Validation errors with the non-finite numbers they echo (a NaN sent in a body) as
    text: JSON has no NaN, and rendering one would turn a 422 into a 500."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _json_safe_errors(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe_errors(v) for v in value]
    return value


def _short_input(value: Any) -> Any:  # noqa: ANN401 - any JSON-like data
    """The input an error echoes, or the start of its JSON text (cut with …) when long."""
    text = json.dumps(value, ensure_ascii=False, default=str)
    if len(text) <= ECHO_CHARACTERS:
        return value
    return text[:ECHO_CHARACTERS] + "…"


def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = []
    for error in exc.errors():
        error = dict(error)
        if "input" in error:
            error["input"] = _short_input(_json_safe_errors(jsonable_encoder(error["input"])))
        if isinstance(error.get("msg"), str) and len(error["msg"]) > 2 * ECHO_CHARACTERS:
            error["msg"] = error["msg"][: 2 * ECHO_CHARACTERS] + "…"
        if len(str(error.get("ctx", ""))) > ECHO_CHARACTERS:
            error.pop("ctx")
        errors.append(_json_safe_errors(jsonable_encoder(error)))
    return JSONResponse({"detail": errors}, status_code=422)


def _field_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, FieldError)
    loc = ["body"] if exc.field == "body" else ["body", *exc.field.split(".")]
    return JSONResponse(
        {"detail": [{"type": exc.kind, "loc": loc, "msg": str(exc)}]}, status_code=422
    )


def _input_error(request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse(
        {"detail": [{"type": "input_error", "loc": ["body"], "msg": str(exc)}]}, status_code=422
    )


def _not_found(request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse({"detail": str(exc)}, status_code=404)


def _conflict(request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse({"detail": str(exc)}, status_code=409)


def _start_up(
    sessions: sessionmaker[Session],
    settings: Settings,
    cache: PolicyCache,
    clean_uploads: bool = True,
) -> None:
    """Empty the uploads' scratch folder (what an import killed mid-way left) unless
    ``clean_uploads`` is false, register the shipped default policy
    (:func:`app.plans.ensure_default_policy`) and load it, with the pump model, before the
    first request; a database not migrated yet or a broken artifact only leaves the
    default unloaded (said on stderr)."""
    if clean_uploads:
        shutil.rmtree(settings.uploads_dir, ignore_errors=True)
    try:
        with sessions() as session:
            warm_up(session, settings, cache)
            session.commit()
    except SQLAlchemyError as exc:
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        print(f"pumpsched: default policy not registered: {reason}", file=sys.stderr)


def create_app(settings: Settings | None = None, *, clean_uploads: bool = True) -> FastAPI:
    """The application on ``settings`` (default: read from the environment).

    The database must be migrated already (``pumpsched db upgrade``, or
    :func:`app.db.upgrade`); ``/healthz`` answers 503 otherwise. ``clean_uploads`` false
    leaves the uploads' scratch folder alone at start-up: one of several server processes
    on a data dir (``serve --processes N``) would delete the uploads the others are
    importing.
    """
    settings = settings if settings is not None else Settings()
    engine = make_engine(settings.database_url)
    sessions = make_sessionmaker(engine)
    read_sessions = make_sessionmaker(read_only(engine))
    metrics = ServiceMetrics(read_sessions)

    cache = PolicyCache()

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        # Leave torch's threads alone: routes run in the server's thread pool, where a
        # batch-1 query takes ~0.3 ms; torch.set_num_threads(1) here (the main thread)
        # made those threads 3-4 times slower on a busy 2-core machine (measured).
        _start_up(sessions, settings, cache, clean_uploads)
        yield
        engine.dispose()

    app = FastAPI(
        title="pumpsched",
        version=_version(),
        description=_DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # Swagger UI loads from a CDN: /docs is app.apidocs' page instead
        redoc_url=None,
    )

    @app.get("/docs", include_in_schema=False)
    def api_docs() -> HTMLResponse:
        """The API's operations, from its OpenAPI document (no script, nothing fetched)."""
        return HTMLResponse(docs_page(app.openapi()))

    app.state.settings = settings
    app.state.engine = engine
    app.state.sessions = sessions
    app.state.read_sessions = read_sessions
    app.state.metrics = metrics
    app.state.head_revision = head_revision()
    app.state.policy_cache = cache
    app.include_router(api_router)  # first: the router tries the routes in this order
    app.include_router(health.router)
    app.include_router(dashboard_router)  # the operator page at / (app/dashboard/)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(FieldError, _field_error)
    app.add_exception_handler(InputError, _input_error)
    app.add_exception_handler(NotFoundError, _not_found)
    app.add_exception_handler(ConflictError, _conflict)
    app.add_middleware(
        BodyLimitMiddleware,
        max_bytes=settings.max_upload_bytes,
        max_json_bytes=settings.max_json_bytes,
        read_timeout=settings.read_timeout_seconds,
    )
    # The key is checked before anything reads the body (BodyLimitMiddleware reads a
    # chunked one).
    app.add_middleware(
        ApiKeyMiddleware,
        router=app.router,
        sessions=read_sessions,
        write_sessions=sessions,
        secret=settings.api_key_secret(),
        limiter=RateLimiter(settings.rate_limits),
    )
    if settings.cors_origins:  # off by default: the dashboard is served from the same origin
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(settings.cors_origins),
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type"],
        )
    app.add_middleware(SecurityHeadersMiddleware)
    app.add_middleware(LatencyMiddleware, metrics=metrics)  # outermost: times everything
    return app
