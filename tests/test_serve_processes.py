"""``pumpsched serve --processes N``: N HTTP server processes on one port, on PostgreSQL only.

SQLite with N > 1 is refused before anything is written; on PostgreSQL (when
``PUMPSCHED_TEST_DATABASE_URL`` is set) two processes start, the default policy is
registered once, both take connections, and SIGTERM stops them all."""

from __future__ import annotations

import os
import re
import shutil
import time

import pytest
from service_support import PG_ENV, ROOT, Served, pg_schema

from app.service_cli import _main


@pytest.fixture
def pg_url_env() -> str:
    """The PostgreSQL server of the tests (skip without it)."""
    url = os.environ.get(PG_ENV)
    if not url:
        pytest.skip(f"{PG_ENV} is not set: serving several processes needs PostgreSQL")
    return url


def test_several_processes_on_sqlite_are_refused_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PUMPSCHED_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.delenv("PUMPSCHED_DATABASE_URL", raising=False)
    assert _main(["serve", "--processes", "2", "--port", "0"]) == 2
    message = capsys.readouterr().err
    assert message.startswith("pumpsched: error: --processes 2 (PUMPSCHED_PROCESSES) needs ")
    assert "PostgreSQL" in message and "SQLite" in message
    assert not (tmp_path / "data").exists()  # no database, no key secret, nothing
    monkeypatch.setenv("PUMPSCHED_PROCESSES", "3")
    assert _main(["serve", "--port", "0"]) == 2
    assert "--processes 3 (PUMPSCHED_PROCESSES) needs PostgreSQL" in capsys.readouterr().err


def test_two_processes_on_postgresql_share_the_port(tmp_path, pg_url_env):
    data = tmp_path / "data"
    shutil.copytree(ROOT / "data" / "policies" / "default", data / "policies" / "default")
    with pg_schema(pg_url_env) as url:
        served = Served(data, tmp_path / "serve.log", database_url=url, processes="2")
        try:
            served.wait_ready()
            deadline = time.monotonic() + 120
            while served.output().count("Application startup complete") < 2:
                assert time.monotonic() < deadline, served.output()
                time.sleep(0.2)
            body = {"timestamp": "2024-07-15T10:07", "tank_level_m": 5.0, "demand_m3h": 900.0}
            answers = set()
            for _ in range(12):  # a new connection each: the kernel hands them out
                with served.client("operate") as client:
                    answer = client.post("/v1/recommendations", json=body)
                assert answer.status_code == 200, answer.text
                answers.add(answer.json()["action"])
            assert len(answers) == 1
            with served.client("read") as client:
                policies = client.get("/v1/policies").json()
            assert policies["total"] == 1  # registered once, before the processes started
        finally:
            code = served.stop()
        log = served.log_path.read_text()
        started = set(re.findall(r"Started server process \[(\d+)\]", log))
        finished = set(re.findall(r"Finished server process \[(\d+)\]", log))
        assert len(started) == 2 and finished == started, log[-3000:]
        assert "with 2 server processes and 0 worker process(es), database postgresql" in log
        assert code == 0, log[-3000:]
