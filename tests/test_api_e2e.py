"""End to end: ``pumpsched serve`` as a process with its embedded worker; a SCADA upload,
a training run whose worker is killed (SIGKILL) mid-run; serve replaces the worker, which
requeues the run and resumes it from its last checkpoint to the end.

(That a resumed run equals an unbroken one, weight for weight, is tested in test_jobs.py.)"""

import json
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx2 as httpx
import torch
from service_support import free_port, scada_csv, stop_process

from policies.learners import Learner
from simulator.files import file_sha256

ROOT = Path(__file__).resolve().parents[1]
RUN = {"algo": "rem", "replay": "per", "steps": 300, "checkpoint_every": 50, "log_every": 50,
       "eval_days": 0}  # fmt: skip

pytest_plugins = ["service_fixtures"]


class Service:
    """``python -m app.service_cli serve`` (what ``pumpsched serve`` runs) in the background."""

    def __init__(self, env, log_path):
        self.log_path = log_path
        self.log = log_path.open("a")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.service_cli", "serve"],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=self.log, text=True,
        )  # fmt: skip
        self.lines = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.process.stdout:
            self.lines.put(line.rstrip("\n"))

    def key_line(self):
        """The line announcing a new admin key, among what serve printed so far."""
        while not self.lines.empty():
            line = self.lines.get()
            if "API key" in line:
                return line
        return None

    def stop(self):
        code = stop_process(self.process)
        self.log.close()
        return code

    def errors(self):
        return self.log_path.read_text()[-3000:]


def wait_for(predicate, what, service, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert service.process.poll() is None, f"serve exited:\n{service.errors()}"
        try:
            value = predicate()
        except httpx.TransportError:
            value = None
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"{what}: not within {timeout} s\n{service.errors()}")


def parent_of(pid):
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    return int(next(line.split()[1] for line in status.splitlines() if line.startswith("PPid:")))


def descends_from(pid, ancestor):
    while pid not in (None, 0, 1):
        if pid == ancestor:
            return True
        pid = parent_of(pid)
    return False


def test_a_killed_worker_is_replaced_and_its_run_resumes_from_the_checkpoint(tmp_path, train_set):
    data_dir = tmp_path / "data"
    port = free_port()
    env = {
        **os.environ,
        "PUMPSCHED_DATA_DIR": str(data_dir),
        "PUMPSCHED_PORT": str(port),
        "PUMPSCHED_WORKERS": "1",
        "PUMPSCHED_HEARTBEAT_SECONDS": "0.1",
        "PUMPSCHED_POLL_SECONDS": "0.1",
        "PUMPSCHED_STALE_SECONDS": "2",
    }
    env.pop("PUMPSCHED_DATABASE_URL", None)
    service = Service(env, tmp_path / "serve.log")
    try:
        line = wait_for(service.key_line, "admin key", service)
        assert line.startswith("admin API key 1 (shown only now): psk_"), line
        headers = {"Authorization": f"Bearer {line.rsplit(' ', 1)[1]}"}
        client = httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=headers, timeout=30)
        wait_for(lambda: client.get("/healthz").status_code == 200, "healthz", service)

        upload = client.post(
            "/v1/datasets", files={"file": ("two-days.csv", scada_csv(train_set, 2), "text/csv")}
        )
        assert upload.status_code == 201, upload.text
        dataset = upload.json()
        created = client.post("/v1/training-runs", json={"dataset_id": dataset["id"], **RUN})
        assert created.status_code == 202, created.text
        url = f"/v1/training-runs/{created.json()['id']}"

        def past_first_checkpoint():
            run = client.get(url).json()
            return run["state"] == "running" and run["progress"]["step"] >= 75 and run

        running = wait_for(past_first_checkpoint, "update 75", service)
        assert running["progress"]["step"] < 300, "the run ended before it could be killed"
        killed = running["worker_id"]
        pid = int(killed.rsplit("-", 2)[1])
        assert pid != service.process.pid and descends_from(pid, service.process.pid)
        os.kill(pid, signal.SIGKILL)
        done = wait_for(
            lambda: (run := client.get(url).json())["state"] in ("succeeded", "failed") and run,
            "the resumed run's end", service,
        )  # fmt: skip
        assert done["state"] == "succeeded", done
        assert (done["attempts"], done["progress"]["step"], done["error"]) == (2, 300, None)
        replacement = int(done["worker_id"].rsplit("-", 2)[1])
        assert replacement != pid and descends_from(replacement, service.process.pid)
        log = "\n".join(done["log"])
        assert f"requeued: worker {killed} silent for" in log
        resumed_at = int(log.split("resuming from checkpoint at update ")[1].split()[0])
        assert 50 <= resumed_at < 300 and resumed_at % 50 == 0
        policy = client.get(f"/v1/policies/{done['policy_id']}").json()
        assert (policy["algo"], policy["replay"], policy["steps"]) == ("rem", "per", 300)
        assert policy["training_run_id"] == done["id"]
        assert policy["dataset_sha256"] == dataset["sha256"]
        metrics = client.get("/metrics").text.splitlines()
        assert 'pumpsched_jobs{kind="training_run",state="succeeded"} 1.0' in metrics
        client.close()
        assert service.stop() == 0  # SIGTERM: a clean stop, its worker stopped too
        assert parent_of(replacement) is None
    finally:
        service.stop()
    assert f"worker process {pid} ended (exit code -9); starting another" in service.errors()

    out = data_dir / "runs" / done["id"]  # the checkpoints are intact
    assert torch.load(out / "checkpoint.pt", weights_only=True)["step"] == 300
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in records if r["kind"] == "train"]
    assert [r["step"] for r in train] == [50, 100, 150, 200, 250, 300]
    assert all(math.isfinite(r["loss"]) for r in train)
    # the run's last line: Q of the logged actions against their Monte Carlo return
    assert records[-1]["kind"] == "value_check" and records[-1]["step"] == 300
    assert math.isfinite(records[-1]["relative_gap"])
    assert file_sha256(out / "policy.pt") == policy["artifact"]["sha256"]
    assert Learner.load(out / "policy.pt").n_updates == 300
