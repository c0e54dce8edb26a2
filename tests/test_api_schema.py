"""Schemathesis over the whole OpenAPI document: generated requests (valid and not) to every
operation, with an admin key, never get a server error, and every answer has a documented
status code, content type and shape.

``PUMPSCHED_SCHEMATHESIS_EXAMPLES`` sets the examples per operation (default 5: the same
document, with the same checks, gets 20 per operation against a served process on each
database in ``tests/test_api_fuzz_served.py``; this quick in-process pass stays for
development).
"""

import os
import tempfile
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)
from service_support import settings_for

from app import crud
from app.db import make_engine, make_sessionmaker, upgrade
from app.main import create_app

EXAMPLES = int(os.environ.get("PUMPSCHED_SCHEMATHESIS_EXAMPLES", "5"))
CHECKS = [
    not_a_server_error, status_code_conformance, content_type_conformance,
    response_schema_conformance,
]  # fmt: skip


def _application():
    folder = Path(tempfile.mkdtemp(prefix="pumpsched-schemathesis-"))
    # unlimited: generated requests come in bursts, and a 429 would stop them at the door
    app_settings = settings_for(
        folder, f"sqlite:///{folder / 'api.db'}", max_upload_bytes=100_000, rate_limits="admin:0"
    )
    engine = make_engine(app_settings.database_url)
    upgrade(engine)
    with make_sessionmaker(engine).begin() as session:
        _, key = crud.create_api_key(session, "admin", secret=app_settings.api_key_secret())
    engine.dispose()
    return create_app(app_settings), key


APP, KEY = _application()
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@schema.parametrize()
@settings(
    max_examples=EXAMPLES, deadline=None, database=None,
    suppress_health_check=list(HealthCheck),
)  # fmt: skip
def test_no_server_error_and_documented_answers(case):
    case.call_and_validate(headers={"Authorization": f"Bearer {KEY}"}, checks=CHECKS)
