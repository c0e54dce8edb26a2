"""Service hardening, against ``pumpsched serve`` as a process: a slow upload does not stall
the reads, the stop signal does not wait for a stuck request, the workers die with the
server.

The only wall-clock limits are the ones the service promises (reads within 1 s during an
upload, workers gone within 10 s of the server's death); each is polled with a generous
deadline around it.
"""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from service_support import SCADA_COLUMNS, Served

from simulator.dataset import Dataset

pytest_plugins = ["service_fixtures"]


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """The service (no workers) on a fresh SQLite data dir."""
    folder = tmp_path_factory.mktemp("hardening")
    service = Served(folder / "data", folder / "serve.log")
    try:
        service.wait_ready()
        yield service
    finally:
        service.stop()


def wide_csv(dataset: Dataset, columns: int, days: float) -> bytes:
    """The first ``days`` of ``dataset`` as a SCADA log padded to ``columns`` columns."""
    frame = dataset.frame.iloc[: round(days * 1440)][SCADA_COLUMNS].copy()
    extra = columns - len(SCADA_COLUMNS)
    text = frame.to_csv(index=False, date_format="%Y-%m-%dT%H:%M").splitlines()
    padding_head = "," + ",".join(f"tag_{i}" for i in range(extra))
    padding_row = "," * extra
    lines = [text[0] + padding_head] + [line + padding_row for line in text[1:]]
    return ("\n".join(lines) + "\n").encode()


def test_reads_answer_within_a_second_while_a_wide_upload_imports(
    served: Served, train_set: Dataset
) -> None:
    body = wide_csv(train_set, 2000, 1.0)
    outcome: dict[str, Any] = {}

    def upload() -> None:
        with served.client("admin", timeout=600) as client:
            files = {"file": ("wide.csv", body, "text/csv")}
            outcome["response"] = client.post("/v1/datasets", files=files)

    thread = threading.Thread(target=upload)
    probes: list[tuple[str, int, float]] = []
    with served.client("read", timeout=60) as client:
        client.get("/v1/policies")  # a warm connection
        thread.start()
        while thread.is_alive():
            for url in ("/v1/policies", "/healthz"):
                start = time.monotonic()
                status = client.get(url).status_code
                elapsed = time.monotonic() - start
                if thread.is_alive():  # only what ran while the upload did
                    probes.append((url, status, elapsed))
            time.sleep(0.05)
    thread.join()
    response = outcome["response"]
    assert response.status_code == 201, response.text
    assert len(probes) >= 4, "the upload ended before the reads could be timed"
    slow = [probe for probe in probes if probe[1] != 200 or probe[2] >= 1.0]
    assert not slow, f"{len(slow)} of {len(probes)} reads slow or failed: {slow[:5]}"


def test_a_log_of_too_many_columns_is_refused_at_once(served: Served, train_set: Dataset) -> None:
    header = "timestamp,tank_level_m,demand_m3h,pump," + ",".join(
        f"tag_{i}" for i in range(100_000)
    )
    body = (header + "\n2019-04-01T00:00,5,800,NOP" + "," * 100_000 + "\n").encode()
    with served.client("admin", timeout=120) as client:
        response = client.post("/v1/datasets", files={"file": ("wide.csv", body, "text/csv")})
    assert response.status_code == 422, response.text
    assert "100,004 columns in the header, at most 4,096" in response.json()["detail"][0]["msg"]


def test_a_stop_signal_does_not_wait_for_a_stuck_request(tmp_path: Path) -> None:
    service = Served(
        tmp_path / "data", tmp_path / "serve.log", shutdown_seconds="1", read_timeout_seconds="600"
    )
    try:
        service.wait_ready()
        stuck = socket.create_connection(("127.0.0.1", service.port))
        key = service.keys["admin"]
        stuck.sendall(
            (
                "POST /v1/api-keys HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                f"Authorization: Bearer {key}\r\nContent-Length: 1000\r\n\r\n{{"
            ).encode()
        )  # a body declared and never sent
        time.sleep(1.0)  # the request reached the application
        service.process.terminate()
        deadline = time.monotonic() + 60
        while service.process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert service.process.poll() is not None, "serve still runs 60 s after SIGTERM"
        assert service.process.returncode == 0, service.output()
        stuck.close()
    finally:
        service.stop()


def _gone(pid: int) -> bool:
    """Whether process ``pid`` ended (a zombie nobody reaped counts as ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[-1].split()[0] in ("Z", "X")


def test_the_workers_die_with_a_killed_server(tmp_path: Path) -> None:
    service = Served(tmp_path / "data", tmp_path / "serve.log", workers="2")
    try:
        service.wait_ready()
        deadline = time.monotonic() + 120
        pids: list[int] = []
        while len(pids) < 2 and time.monotonic() < deadline:
            pids = [
                int(line.rsplit("(pid ", 1)[1].rstrip(")"))
                for line in service.output().splitlines()
                if line.startswith("pumpsched worker ") and ": started (pid " in line
            ]
            time.sleep(0.2)
        assert len(pids) == 2, service.output()
        assert not any(_gone(pid) for pid in pids)
        service.process.kill()  # SIGKILL: the server alone, no chance to stop its workers
        service.process.wait()
        killed = time.monotonic()
        while not all(_gone(pid) for pid in pids) and time.monotonic() < killed + 60:
            time.sleep(0.1)
        took = time.monotonic() - killed
        alive = [pid for pid in pids if not _gone(pid)]
        assert not alive, f"workers {alive} still run 60 s after the server's SIGKILL"
        assert took < 10.0, f"the workers took {took:.1f} s to end"
    finally:
        service.stop()
        for pid in pids if "pids" in locals() else []:
            if not _gone(pid):
                os.kill(pid, signal.SIGKILL)
