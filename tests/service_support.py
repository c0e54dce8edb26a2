"""Helpers of the service tests (test_api*.py, test_db.py, test_jobs.py); their fixtures
are in service_fixtures.py."""

from __future__ import annotations

import secrets
import shutil
import socket
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from app import crud
from app.datasets import register_dataset
from app.db import make_engine, make_sessionmaker, scratch_schema, upgrade
from app.main import create_app
from app.settings import Settings
from policies.learners import make_learner
from simulator.dataset import Dataset, read_dataset
from simulator.problem import ProblemConfig
from simulator.rewards import RewardConfig

PG_ENV = "PUMPSCHED_TEST_DATABASE_URL"
ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")
ROLES = ("read", "operate", "admin")
SCADA_COLUMNS = ["timestamp", "tank_level_m", "demand_m3h", "flow_m3h", "pump", "power_kw"]


def stop_process(process: subprocess.Popen[Any]) -> int:
    """SIGTERM a service started as a process, wait up to 60 s, else kill it; its code."""
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(60)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (for a server started as a process)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@contextmanager
def pg_schema(url: str) -> Iterator[str]:
    """A URL on a new, empty schema of the PostgreSQL server at ``url``; dropped afterwards."""
    with scratch_schema(url, "pumpsched_test") as scoped:
        yield scoped


def settings_for(tmp_path: Path, database_url: str, **overrides: object) -> Settings:
    """Settings of a test: its own data dir, quick heartbeats and polls."""
    values: dict[str, object] = {
        "data_dir": tmp_path / "data",
        "database_url": database_url,
        "heartbeat_seconds": 0.05,
        "poll_seconds": 0.05,
        "stale_seconds": 5.0,
        **overrides,
    }
    return Settings(**values)


def migrated_settings(tmp_path: Path, **overrides: object) -> Settings:
    """:func:`settings_for` on a SQLite file in ``tmp_path``, migrated to the head."""
    settings = settings_for(tmp_path, f"sqlite:///{tmp_path / 'api.db'}", **overrides)
    engine = make_engine(settings.database_url)
    upgrade(engine)
    engine.dispose()
    return settings


def copy_dataset(dataset: Dataset, target: Path) -> Dataset:
    """A copy of ``dataset`` at ``target`` (a run may write transitions next to it)."""
    assert dataset.path is not None
    shutil.copytree(dataset.path, target)
    return read_dataset(target)


def add_dataset(settings: Settings, dataset: Dataset, name: str | None = None) -> str:
    """Register ``dataset`` in the settings' database; its id."""
    engine = make_engine(settings.database_url)
    with make_sessionmaker(engine).begin() as session:
        ident = register_dataset(session, settings, dataset, name=name).id
    engine.dispose()
    return ident


def scada_csv(dataset: Dataset, days: float) -> bytes:
    """The first ``days`` of ``dataset`` as a SCADA log (CSV, one row per minute)."""
    frame = dataset.frame.iloc[: round(days * 1440)][SCADA_COLUMNS]
    return frame.to_csv(index=False, date_format="%Y-%m-%dT%H:%M").encode()


def save_policy(path: Path, dataset_sha256: str, steps: int = 0) -> Path:
    """An untrained REM artifact with the metadata a training run writes."""
    meta = {
        "algo": "rem", "reward": "pi1", "replay": "uniform", "steps": steps, "seed": 0,
        "dataset_sha256": dataset_sha256, "problem": ProblemConfig().to_dict(),
        "rewards": RewardConfig().to_dict(),
    }  # fmt: skip
    make_learner("rem", seed=0).save(path, meta)
    return path


@dataclass
class Api:
    """A test client of the application and a header of each role."""

    client: TestClient
    settings: Settings
    headers: dict[str, dict[str, str]]

    def _headers(self, role, extra):
        return {**self.headers.get(role or "", {}), **(extra or {})}

    def get(self, url, role="read", headers=None, **kwargs):
        """GET ``url`` with a key of ``role`` (None: without a key)."""
        return self.client.get(url, headers=self._headers(role, headers), **kwargs)

    def post(self, url, role="admin", headers=None, **kwargs):
        """POST ``url`` with a key of ``role`` (None: without a key)."""
        return self.client.post(url, headers=self._headers(role, headers), **kwargs)


@contextmanager
def api_for(settings: Settings) -> Iterator[Api]:
    """The application on ``settings`` (migrated database) with a key of each role."""
    engine = make_engine(settings.database_url)
    headers = {}
    with make_sessionmaker(engine).begin() as session:
        for role in ("read", "operate", "admin"):
            _, key = crud.create_api_key(
                session, role, f"test {role}", secret=settings.api_key_secret()
            )
            headers[role] = {"Authorization": f"Bearer {key}"}
    engine.dispose()
    with TestClient(create_app(settings)) as client:
        yield Api(client, settings, headers)


ROOT = Path(__file__).resolve().parents[1]


class Served:
    """``pumpsched serve`` (``python -m app.service_cli serve``) as a process on a fresh data
    dir, with a key of each role (``PUMPSCHED_API_KEYS``) and ``PUMPSCHED_*`` ``env``."""

    def __init__(self, data_dir: Path, log_path: Path, **env: str) -> None:
        import os
        import sys

        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.keys = {role: f"psk_test_{role}_{secrets.token_urlsafe(24)}" for role in ROLES}
        self.log_path = log_path
        variables = {
            **os.environ,
            "PUMPSCHED_DATA_DIR": str(data_dir),
            "PUMPSCHED_PORT": str(self.port),
            "PUMPSCHED_WORKERS": "0",
            "PUMPSCHED_HEARTBEAT_SECONDS": "0.2",
            "PUMPSCHED_POLL_SECONDS": "0.2",
            "PUMPSCHED_API_KEYS": ",".join(f"{role}:{key}" for role, key in self.keys.items()),
        }
        variables.pop("PUMPSCHED_DATABASE_URL", None)
        variables.update({f"PUMPSCHED_{name.upper()}": value for name, value in env.items()})
        self.log = log_path.open("w")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.service_cli", "serve"],
            cwd=ROOT, env=variables, stdout=self.log, stderr=subprocess.STDOUT,
        )  # fmt: skip

    def headers(self, role: str) -> dict[str, str]:
        """The ``Authorization`` header of the key of ``role``."""
        return {"Authorization": f"Bearer {self.keys[role]}"}

    def client(self, role: str | None = "admin", timeout: float = 60.0) -> Any:
        """An HTTP client of the service with the key of ``role`` (None: no key)."""
        import httpx2 as httpx

        headers = {} if role is None else self.headers(role)
        return httpx.Client(base_url=self.base, headers=headers, timeout=timeout)

    def wait_ready(self, timeout: float = 180.0) -> None:
        """Wait until ``/healthz`` answers 200."""
        import time

        import httpx2 as httpx

        deadline = time.monotonic() + timeout
        with httpx.Client(base_url=self.base, timeout=5) as client:
            while time.monotonic() < deadline:
                assert self.process.poll() is None, f"serve exited:\n{self.output()}"
                try:
                    if client.get("/healthz").status_code == 200:
                        return
                except httpx.TransportError:
                    pass
                time.sleep(0.2)
        raise AssertionError(f"serve not ready within {timeout} s:\n{self.output()}")

    def output(self) -> str:
        """The end of what the service printed."""
        self.log.flush()
        return self.log_path.read_text()[-4000:]

    def stop(self) -> int:
        """SIGTERM the service (kill it after 60 s); its exit code."""
        code = stop_process(self.process)
        self.log.close()
        return code
