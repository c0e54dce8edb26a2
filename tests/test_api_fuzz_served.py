"""Schemathesis over the whole OpenAPI document against a real ``pumpsched serve`` process:
generated requests (valid and not) to every operation, over HTTP, with an admin key, never
get a server error, and every answer has a documented status code, content type, headers
and shape; a method a path lacks is a 405 with a true ``Allow``; a keyed route refuses a
request without the key.

The service (:class:`service_support.Served`: uvicorn, Alembic's migrations, the shipped
default policy, no job worker) runs on a fresh SQLite file and, when
``PUMPSCHED_TEST_DATABASE_URL`` is set, on a fresh schema of that PostgreSQL server. The
run is bounded and reproducible: ``PUMPSCHED_FUZZ_EXAMPLES`` generated examples per
operation (default 20) besides Schemathesis' explicit and coverage cases, with a fixed seed
(derandomized). The fuzzer's admin key is unlimited (``PUMPSCHED_RATE_LIMITS=admin:0``), so
that its bursts reach the routes instead of a 429; the other roles keep their limits.

``tests/test_api_schema.py`` runs the first four checks in process (the ASGI application,
5 examples per operation: a quick pass); this test adds what only a served process has:
the HTTP server (uvicorn's parsing, body limits and read timeout, keep-alive), the
migrated database as ``serve`` prepares it, the default policy registered at start-up,
and PostgreSQL.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import requests
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    allow_header_conformance,
    content_type_conformance,
    ensure_resource_availability,
    ignored_auth,
    missing_required_header,
    object_level_authorization,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
    unsupported_method,
    use_after_free,
)
from service_support import PG_ENV, ROOT, Served, pg_schema

from app.main import create_app
from app.settings import Settings

EXAMPLES = int(os.environ.get("PUMPSCHED_FUZZ_EXAMPLES", "20"))
SEED = 19
#: Those of tests/test_api_schema.py, and what only HTTP shows: headers, 405 with a true
#: Allow, auth not ignored. Left out: negative_data_rejection (an unknown query parameter is
#: ignored, as FastAPI does) and positive_data_acceptance (rules across fields, such as
#: "tariff or tariff_eur_kwh, not both", which the document cannot state, give a 422).
CHECKS = [
    not_a_server_error, status_code_conformance, content_type_conformance,
    response_schema_conformance, response_headers_conformance, missing_required_header,
    unsupported_method, allow_header_conformance, ignored_auth, use_after_free,
    ensure_resource_availability, object_level_authorization,
]  # fmt: skip
SHIPPED = ROOT / "data" / "policies" / "default"
#: Seconds a generated request may take before the test fails (a stalled server).
REQUEST_TIMEOUT = 60.0


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def service(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Served]:
    """``pumpsched serve`` on a fresh SQLite data dir, or on a fresh PostgreSQL schema."""
    env: dict[str, str] = {"rate_limits": "admin:0", "max_upload_bytes": "100000"}
    with _database(request.param) as url:
        if url is not None:
            env["database_url"] = url
        folder = tmp_path_factory.mktemp(f"fuzz-{request.param}")
        shutil.copytree(SHIPPED, folder / "data" / "policies" / "default")
        served = Served(folder / "data", folder / "serve.log", **env)
        try:
            served.wait_ready()
            with served.client(None) as client:
                published = client.get("/openapi.json").json()
            assert published == DOCUMENT, "the served OpenAPI document differs from the app's"
            yield served
        finally:
            code = served.stop()
            assert code == 0, f"serve exited with {code}:\n{served.output()}"


@contextmanager
def _database(kind: str) -> Iterator[str | None]:
    """None for SQLite (the data dir's file); a fresh schema's URL for PostgreSQL."""
    if kind == "sqlite":
        yield None
        return
    url = os.environ.get(PG_ENV)
    if not url:
        pytest.skip(f"{PG_ENV} is not set: the served fuzz test on PostgreSQL needs a server")
    with pg_schema(url) as scoped:
        yield scoped


def _document() -> dict[str, Any]:
    """The application's OpenAPI document, built in process (no database is opened): the
    operations are collected from it, and :func:`service` checks that the served process
    publishes the same."""
    folder = Path(tempfile.mkdtemp(prefix="pumpsched-fuzz-schema-"))
    try:
        app = create_app(Settings(data_dir=folder, database_url=f"sqlite:///{folder / 'x.db'}"))
        document: dict[str, Any] = app.openapi()
        app.state.engine.dispose()
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return document


DOCUMENT = _document()
# Schemathesis' lazy loader (schemathesis.pytest.from_fixture) breaks on pytest 9 (it sets
# Function._nodeid): the operations are parametrized from the document at collection, and
# every generated request goes to the served process's base URL.
schema = schemathesis.openapi.from_dict(DOCUMENT)
schema.config.seed = SEED


@pytest.fixture(scope="module")
def session(service: Served) -> Iterator[requests.Session]:
    """One keep-alive HTTP session for the generated requests."""
    with requests.Session() as http:
        yield http


@pytest.fixture(scope="module")
def admin_key_id(service: Served) -> int:
    """The id of the fuzzer's admin key (its revocation is left out)."""
    with service.client("admin") as client:
        answer = client.get("/v1/me")
    assert answer.status_code == 200, answer.text
    ident: int = answer.json()["id"]
    return ident


@schema.parametrize()
@settings(
    max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
    suppress_health_check=list(HealthCheck),
)  # fmt: skip
def test_served_no_server_error_and_documented_answers(
    case: Any, service: Served, session: requests.Session, admin_key_id: int
) -> None:
    if case.path_parameters and case.path_parameters.get("key_id") == admin_key_id:
        # revoking the fuzzer's own key would turn every later request into a 401
        case.path_parameters["key_id"] = admin_key_id + 10_000
    case.call_and_validate(
        base_url=service.base,
        session=session,
        headers=service.headers("admin"),
        checks=CHECKS,
        timeout=REQUEST_TIMEOUT,
    )
