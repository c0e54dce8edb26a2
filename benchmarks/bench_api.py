"""Latency of the REST API over loopback: recommendations at a steady rate, 24 h schedules.

Starts ``python -m app.service_cli serve`` (what ``pumpsched serve`` runs: uvicorn, the
migrated SQLite database) as a subprocess on a free port with a data dir in a temporary
directory and no embedded worker, then measures, from a thread pool of keep-alive
``http.client`` connections, open loop (request i is sent at t0 + i / rate whatever the
answers before it did):

* ``healthz``: ``GET /healthz`` (no key, one database query): the baseline of the server,
  the network stack and the client, at the same rate;
* ``recommendations``: ``POST /v1/recommendations`` with the default policy (behind the
  shield) at ``--rate`` (50) requests/s for ``--seconds`` (20) on varied plant states —
  goal p99 ≤ 20 ms;
* ``schedules``: ``POST /v1/schedules`` over 24 h, one request at a time, at most
  ``--schedule-requests`` (10) or ``--schedule-seconds`` (60 s) per policy: the default
  policy shielded (as it is served), unshielded, the operator emulation and the optimum —
  goal p50 ≤ 300 ms;
* ``concurrent``: ``--clients`` (16) closed-loop clients of ``POST /v1/recommendations``
  (each its own keep-alive connection; the next request as soon as the answer is in; varied
  plant states) for ``--concurrent-seconds`` (30 s), twice: ``idle`` (the embedded worker
  has nothing to do) and ``training`` (while the embedded worker runs a REM training run,
  submitted through the API on a 7-day set generated through ``POST /v1/datasets/generate``)
  — requests/s, p50, p99; goal ≥ 150 req/s and p99 ≤ 100 ms while a training job runs.
  ``--servers N`` runs these two cases on N server processes (the others without job
  workers, on the same database and data dir), the clients spread over them.
* ``cpu_per_request``: the server processes' CPU time (user + system, all their threads,
  from ``/proc/<pid>/stat``; job workers are processes of their own and not counted) per
  answered recommendation: one client sending ``--cpu-requests`` (500) requests one after
  the other (``sequential``), and in each concurrent case (``server_cpu_ms_per_request``).
  Unlike requests/s it hardly depends on what else runs on the machine, so it compares two
  versions measured on a loaded machine: ``--root DIR`` serves the source tree ``DIR``
  (e.g. an older commit's ``git archive``) instead of this repository.

``--database-url postgresql://…`` runs the server on a PostgreSQL server (in a schema of
its own, dropped at the end) instead of a SQLite file; ``--processes N`` (PostgreSQL only)
starts it as ``serve --processes N``: N server processes on one port, whose CPU time is
counted together.

The server runs one embedded worker (``PUMPSCHED_WORKERS=1``, idle until the training case)
and no rate limit for the benchmark's keys (``PUMPSCHED_RATE_LIMITS=operate:0,admin:0``).
Latency is measured from the scheduled send time to the end of the answer (so a server
that falls behind shows it), and also from the actual send (``service_ms``). The default
policy is ``--policy DIR`` (a directory with ``policy.pt`` or ``simil.npz``), else the
shipped ``data/policies/default/`` if the repository has one, else an untrained REM made
here (inference costs the same). One JSON object is printed.

Run: ``.venv/bin/python benchmarks/bench_api.py [--rate 50] [--seconds 20] [--clients 16]
[--concurrent-seconds 30] [--servers 1] [--processes 1] [--database-url URL]
[--only-concurrent] [--cpu-requests 500] [--root DIR]``.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import platform
import secrets
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "data" / "policies" / "default"
ACTIONS = ("NOP", "NP1", "NP2", "NP3", "NP4")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_default(folder: Path, source: Path | None) -> str:
    """The default policy artifact in ``folder``; where it came from."""
    folder.mkdir(parents=True)
    if source is None and any((SHIPPED / n).is_file() for n in ("policy.pt", "simil.npz")):
        source = SHIPPED
    if source is not None:
        for item in source.iterdir():
            if item.is_file():
                shutil.copy2(item, folder / item.name)
        return str(source)
    from policies.learners import make_learner
    from simulator.problem import ProblemConfig
    from simulator.rewards import RewardConfig

    meta = {
        "algo": "rem", "reward": "pi1", "seed": 0, "dataset_sha256": "0" * 64,
        "problem": ProblemConfig().to_dict(), "rewards": RewardConfig().to_dict(),
    }  # fmt: skip
    make_learner("rem", seed=0).save(folder / "policy.pt", meta)
    (folder / "provenance.json").write_text(json.dumps({"name": "bench-untrained-rem"}))
    return "untrained REM (no shipped artifact)"


class Client:
    """Keep-alive connections, one per thread."""

    def __init__(self, port: int, key: str) -> None:
        self.port = port
        self.key = key
        self.local = threading.local()

    def _connection(self) -> http.client.HTTPConnection:
        connection = getattr(self.local, "connection", None)
        if connection is None:
            connection = http.client.HTTPConnection("127.0.0.1", self.port, timeout=120)
            self.local.connection = connection
        return connection

    def request(self, method: str, path: str, body: Any = None) -> tuple[int, float, bytes]:
        """Status, seconds from send to the end of the answer, and the body."""
        headers = {"Authorization": f"Bearer {self.key}"}
        data = None
        if body is not None:
            data = json.dumps(body).encode()
            headers["Content-Type"] = "application/json"
        for attempt in range(2):
            connection = self._connection()
            start = time.perf_counter()
            try:
                connection.request(method, path, body=data, headers=headers)
                response = connection.getresponse()
                payload = response.read()
                return response.status, time.perf_counter() - start, payload
            except (ConnectionError, http.client.HTTPException):
                connection.close()
                self.local.connection = None
                if attempt:
                    raise
        raise AssertionError("unreachable")


def process_cpu_seconds(pids: list[int]) -> float | None:
    """CPU time (s, user + system of every thread) the processes ``pids`` have used so far;
    ``None`` where ``/proc`` is missing (not Linux)."""
    total = 0.0
    ticks = os.sysconf("SC_CLK_TCK")
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return None
        total += (int(fields[11]) + int(fields[12])) / ticks  # utime, stime
    return total


def server_pids(pid: int) -> list[int]:
    """``serve``'s process ``pid`` and its server processes (``--processes N``: its children
    started by multiprocessing's spawn), not its job workers (children of its fork server)."""
    pids = [pid]
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            command = (entry / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if parent == pid and b"spawn_main" in command:
            pids.append(int(entry.name))
    return pids


@contextmanager
def database(url: str | None, folder: Path) -> Iterator[str]:
    """The server's database URL: a SQLite file in ``folder``, or a new schema of the
    PostgreSQL server ``url`` (dropped afterwards)."""
    if url is None:
        yield f"sqlite:///{folder / 'bench.db'}"
        return
    from app.db import scratch_schema

    with scratch_schema(url, "pumpsched_bench") as scoped:
        yield scoped


def cpu_ms_per_request(before: float | None, after: float | None, requests: int) -> float | None:
    """Milliseconds of CPU per request between two :func:`process_cpu_seconds` readings."""
    if before is None or after is None or requests == 0:
        return None
    return round(1000.0 * (after - before) / requests, 2)


def percentiles(values: list[float]) -> dict[str, float]:
    ms = np.asarray(values) * 1000.0
    return {
        "p50_ms": round(float(np.percentile(ms, 50)), 2),
        "p90_ms": round(float(np.percentile(ms, 90)), 2),
        "p99_ms": round(float(np.percentile(ms, 99)), 2),
        "max_ms": round(float(ms.max()), 2),
        "mean_ms": round(float(ms.mean()), 2),
    }


def paced(
    client: Client, method: str, path: str, bodies: list[Any], rate: float, threads: int
) -> dict[str, Any]:
    """Send ``bodies`` open loop at ``rate`` per second; latency figures."""
    interval = 1.0 / rate
    results: list[tuple[int, float, float]] = []
    lock = threading.Lock()

    def one(scheduled: float, body: Any) -> None:
        status, service, _ = client.request(method, path, body)
        total = time.perf_counter() - scheduled
        with lock:
            results.append((status, service, total))

    futures: list[Future[None]] = []
    with ThreadPoolExecutor(threads) as pool:
        t0 = time.perf_counter() + 0.05
        for i, body in enumerate(bodies):
            scheduled = t0 + i * interval
            delay = scheduled - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            futures.append(pool.submit(one, scheduled, body))
        for future in futures:
            future.result()
        elapsed = time.perf_counter() - t0
    statuses: dict[str, int] = {}
    for status, _, _ in results:
        statuses[str(status)] = statuses.get(str(status), 0) + 1
    return {
        "requests": len(results),
        "rate_asked_per_s": rate,
        "rate_achieved_per_s": round(len(results) / elapsed, 2),
        "statuses": statuses,
        **percentiles([r[2] for r in results]),
        "service_ms": percentiles([r[1] for r in results]),
    }


def sequential(
    client: Client, path: str, body: dict[str, Any], count: int, budget_s: float
) -> dict[str, Any]:
    """Up to ``count`` requests one after the other within ``budget_s``; latency figures."""
    latencies, statuses, computed = [], {}, []
    deadline = time.perf_counter() + budget_s
    answer: dict[str, Any] = {}
    while len(latencies) < count and time.perf_counter() < deadline:
        status, seconds, payload = client.request("POST", path, body)
        statuses[str(status)] = statuses.get(str(status), 0) + 1
        latencies.append(seconds)
        if status == 201:
            answer = json.loads(payload)
            computed.append(answer["compute_seconds"])
    result: dict[str, Any] = {"requests": len(latencies), "statuses": statuses}
    result.update(percentiles(latencies))
    if computed:
        result["compute_p50_ms"] = round(1000 * statistics.median(computed), 2)
        result["energy_kwh"] = round(answer["energy_kwh"], 1)
        result["feasible"] = answer["constraints"]["feasible"]
        result["blocks"] = len(answer["blocks"])
        result["shield_interventions"] = answer["shield_interventions"]
    return result


def recommendation_bodies(n: int, seed: int = 0) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    bodies = []
    for i in range(n):
        minute = int(rng.integers(0, 1440))
        bodies.append(
            {
                "timestamp": f"2024-{1 + i % 12:02d}-15T{minute // 60:02d}:{minute % 60:02d}:00",
                "tank_level_m": round(float(rng.uniform(3.0, 9.5)), 3),
                "demand_m3h": round(float(rng.uniform(300.0, 1900.0)), 1),
                "running_pump": ACTIONS[int(rng.integers(0, 5))],
            }
        )
    return bodies


def closed_loop(
    servers: list[Client],
    path: str,
    bodies: list[Any],
    clients: int,
    seconds: float,
    pids: list[int] | None = None,
) -> dict[str, Any]:
    """``clients`` threads, each sending ``bodies`` in turn (from its own offset) over its own
    keep-alive connection, the next as soon as the last is answered, for ``seconds``; client
    i talks to ``servers[i % len(servers)]``; with ``pids`` (the servers' processes) also
    their CPU time per request."""
    results: list[list[tuple[int, float]]] = [[] for _ in range(clients)]
    start = threading.Barrier(clients + 1)
    deadline = [0.0]

    def loop(index: int) -> None:
        mine = results[index]
        server = servers[index % len(servers)]
        i = index * (len(bodies) // clients)
        start.wait()
        while time.perf_counter() < deadline[0]:
            status, seconds_taken, _ = server.request("POST", path, bodies[i % len(bodies)])
            mine.append((status, seconds_taken))
            i += 1

    threads = [threading.Thread(target=loop, args=(i,), daemon=True) for i in range(clients)]
    for thread in threads:
        thread.start()
    load_before = os.getloadavg()[0]
    cpu_before = process_cpu_seconds(pids or [])
    t0 = time.perf_counter()
    deadline[0] = t0 + seconds
    start.wait()
    for thread in threads:
        thread.join()
    elapsed = time.perf_counter() - t0
    cpu_after = process_cpu_seconds(pids or [])
    flat = [item for mine in results for item in mine]
    statuses: dict[str, int] = {}
    for status, _ in flat:
        statuses[str(status)] = statuses.get(str(status), 0) + 1
    figures = percentiles([latency for _, latency in flat])
    rate = len(flat) / elapsed
    return {
        "clients": clients,
        "ports": len(servers),
        "seconds": round(elapsed, 2),
        "requests": len(flat),
        "requests_per_s": round(rate, 1),
        "statuses": statuses,
        **figures,
        "server_cpu_ms_per_request": cpu_ms_per_request(cpu_before, cpu_after, len(flat)),
        "load_average_1m": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "goal": "≥ 150 req/s and p99 ≤ 100 ms while a training job runs",
        "goal_met": rate >= 150.0 and figures["p99_ms"] <= 100.0,
    }


def wait_job(client: Client, path: str, states: tuple[str, ...], timeout: float) -> dict[str, Any]:
    """Poll ``GET path`` until its ``state`` is one of ``states``; the job."""
    deadline = time.perf_counter() + timeout
    while True:
        status, _, payload = client.request("GET", path)
        job: dict[str, Any] = json.loads(payload)
        if status != 200:
            raise SystemExit(f"GET {path} answered {status}: {payload[:300]!r}")
        if job["state"] in states:
            return job
        if job["state"] in ("failed", "cancelled", "succeeded"):
            raise SystemExit(f"{path} ended {job['state']}: {job.get('error')}")
        if time.perf_counter() > deadline:
            raise SystemExit(f"{path} still {job['state']} after {timeout} s")
        time.sleep(0.5)


def start_training(admin: Client, steps: int) -> tuple[str, dict[str, Any]]:
    """A 7-day set generated through the API, then a REM training run on it (``steps``
    updates, no evaluation), running: its path and what it took to get there."""
    t0 = time.perf_counter()
    status, _, payload = admin.request(
        "POST", "/v1/datasets/generate", {"days": 7, "seed": 0, "name": "bench-7d"}
    )
    if status != 202:
        raise SystemExit(f"POST /v1/datasets/generate answered {status}: {payload[:300]!r}")
    job = wait_job(admin, f"/v1/dataset-jobs/{json.loads(payload)['id']}", ("succeeded",), 300)
    generated = time.perf_counter() - t0
    run = {
        "dataset_id": job["dataset_id"], "algo": "rem", "reward": "pi1", "replay": "uniform",
        "steps": steps, "seed": 0, "eval_days": 0, "checkpoint_every": steps,
        "name": "bench-training",
    }  # fmt: skip
    status, _, payload = admin.request("POST", "/v1/training-runs", run)
    if status != 202:
        raise SystemExit(f"POST /v1/training-runs answered {status}: {payload[:300]!r}")
    path = f"/v1/training-runs/{json.loads(payload)['id']}"
    deadline = time.perf_counter() + 300
    while True:  # running, and past its transitions: updating
        job = wait_job(admin, path, ("running",), 300)
        if job["progress"]["step"] > 0:
            break
        if time.perf_counter() > deadline:
            raise SystemExit(f"{path} made no update within 300 s")
        time.sleep(0.5)
    return path, {
        "dataset_generate_s": round(generated, 2),
        "until_updating_s": round(time.perf_counter() - t0, 2),
        "step_at_start": job["progress"]["step"],
    }


def sequential_cpu(client: Client, pids: list[int], count: int) -> dict[str, Any]:
    """``count`` recommendations one after the other (one client, no concurrency): the
    server's CPU time per request and the latency."""
    bodies = recommendation_bodies(count, seed=3)
    latencies, statuses = [], {}
    before = process_cpu_seconds(pids)
    for body in bodies:
        status, seconds, _ = client.request("POST", "/v1/recommendations", body)
        statuses[str(status)] = statuses.get(str(status), 0) + 1
        latencies.append(seconds)
    after = process_cpu_seconds(pids)
    return {
        "requests": count,
        "statuses": statuses,
        "server_cpu_ms_per_request": cpu_ms_per_request(before, after, count),
        **percentiles(latencies),
        "load_average_1m": round(os.getloadavg()[0], 2),
    }


def concurrent_cases(
    servers: list[Client],
    admin: Client,
    clients: int,
    seconds: float,
    steps: int,
    pids: list[int] | None = None,
) -> dict[str, Any]:
    """The closed-loop case idle, then while a training run updates (cancelled after)."""
    bodies = recommendation_bodies(4000, seed=2)
    closed_loop(servers, "/v1/recommendations", bodies[:400], clients, 3.0)  # warm-up
    result: dict[str, Any] = {
        "idle": closed_loop(servers, "/v1/recommendations", bodies, clients, seconds, pids)
    }
    path, training = start_training(admin, steps)
    busy = closed_loop(servers, "/v1/recommendations", bodies, clients, seconds, pids)
    _, _, payload = admin.request("GET", path)
    job = json.loads(payload)
    training["state_at_end"] = job["state"]
    training["step_at_end"] = job["progress"]["step"]
    training["updates_per_s"] = round(
        (training["step_at_end"] - training["step_at_start"]) / busy["seconds"], 1
    )
    busy["training_run"] = training
    result["training"] = busy
    admin.request("POST", f"{path}/cancel")
    return result


def open_loop_cases(client: Client, args: argparse.Namespace) -> dict[str, Any]:
    """``/healthz`` and recommendations at a steady rate; 24 h schedules one at a time."""
    figures: dict[str, Any] = {}
    n_base = int(args.rate * args.baseline_seconds)
    figures["healthz"] = paced(client, "GET", "/healthz", [None] * n_base, args.rate, args.threads)
    n = int(args.rate * args.seconds)
    recommendations = paced(
        client, "POST", "/v1/recommendations", recommendation_bodies(n), args.rate,
        args.threads,
    )  # fmt: skip
    recommendations["goal_p99_ms"] = 20.0
    recommendations["goal_met"] = recommendations["p99_ms"] <= 20.0
    figures["recommendations"] = recommendations
    plan = {"start": "2024-06-01T00:00:00", "initial_level_m": 5.0, "horizon_hours": 24}
    schedules = {}
    for label, extra in (
        ("default_shielded", {}),
        ("default_unshielded", {"shield": False}),
        ("operator", {"policy": "operator"}),
        ("optimum", {"policy": "optimum"}),
    ):
        result = sequential(
            client, "/v1/schedules", {**plan, **extra}, args.schedule_requests,
            args.schedule_seconds,
        )  # fmt: skip
        result["goal_p50_ms"] = 300.0
        result["goal_met"] = result["p50_ms"] <= 300.0
        schedules[label] = result
    figures["schedules_24h"] = schedules
    return figures


def wait_healthy(client: Client, process: subprocess.Popen[bytes], timeout: float) -> float:
    start = time.perf_counter()
    while time.perf_counter() - start < timeout:
        if process.poll() is not None:
            raise SystemExit(f"serve exited with {process.returncode}")
        try:
            status, _, _ = client.request("GET", "/healthz")
            if status == 200:
                return time.perf_counter() - start
        except OSError:
            pass
        time.sleep(0.2)
    raise SystemExit("serve did not become healthy")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=50.0, help="requests/s (50)")
    parser.add_argument("--seconds", type=float, default=20.0, help="recommendations (20 s)")
    parser.add_argument("--baseline-seconds", type=float, default=10.0, help="/healthz (10 s)")
    parser.add_argument("--threads", type=int, default=8, help="client threads (8)")
    parser.add_argument("--schedule-requests", type=int, default=10, help="per policy (10)")
    parser.add_argument("--schedule-seconds", type=float, default=60.0, help="per policy (60)")
    parser.add_argument("--policy", type=Path, help="directory of the default policy")
    parser.add_argument("--clients", type=int, default=16, help="closed-loop clients (16)")
    parser.add_argument(
        "--concurrent-seconds",
        type=float,
        default=30.0,
        help="per concurrent case (30 s; 0: skip the concurrent cases)",
    )
    parser.add_argument(
        "--training-steps", type=int, default=2_000_000, help="the busy case's run (cancelled)"
    )
    parser.add_argument(
        "--only-concurrent", action="store_true", help="skip the open-loop and schedule cases"
    )
    parser.add_argument(
        "--cpu-requests",
        type=int,
        default=500,
        help="sequential recommendations of the CPU-per-request case (500; 0: skip it)",
    )
    parser.add_argument(
        "--root",
        type=Path,
        default=ROOT,
        help="the source tree to serve (default: this repository)",
    )
    parser.add_argument(
        "--database-url",
        help="a PostgreSQL server to run on, in a schema of its own (default: a SQLite file)",
    )
    parser.add_argument(
        "--processes",
        type=int,
        default=1,
        help="serve --processes N: server processes on the one port (1; PostgreSQL only)",
    )
    parser.add_argument(
        "--servers",
        type=int,
        default=1,
        help="serve processes of the concurrent cases (1; the others without job workers, "
        "on the same database and data dir, the clients spread over them)",
    )
    args = parser.parse_args()
    if args.processes > 1 and not (args.database_url or "").startswith("postgres"):
        parser.error("--processes above 1 needs --database-url postgresql://…")
    tmp = Path(tempfile.mkdtemp(prefix="pumpsched-bench-api-"))
    try:
        with database(args.database_url, tmp) as url:
            output = run(args, tmp, url)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(output, indent=2))


def wait_processes(log: Path, count: int, timeout: float) -> None:
    """Wait until ``count`` server processes logged their start-up's end."""
    deadline = time.perf_counter() + timeout
    while log.read_text(errors="replace").count("Application startup complete") < count:
        if time.perf_counter() > deadline:
            raise SystemExit(f"{count} server processes not up within {timeout} s")
        time.sleep(0.2)


def run(args: argparse.Namespace, tmp: Path, database_url: str) -> dict[str, Any]:
    """Start the server(s) on ``database_url`` and measure; the figures."""
    root = args.root.resolve()
    source = make_default(tmp / "data" / "policies" / "default", args.policy)
    key = "bench-" + secrets.token_hex(16)
    admin_key = "bench-admin-" + secrets.token_hex(16)
    port = free_port()
    env = {
        **os.environ,
        "PUMPSCHED_DATA_DIR": str(tmp / "data"),
        "PUMPSCHED_DATABASE_URL": database_url,
        "PUMPSCHED_PROCESSES": str(args.processes),
        "PUMPSCHED_API_KEYS": f"operate:{key},admin:{admin_key}",
        "PUMPSCHED_RATE_LIMITS": "operate:0,admin:0",  # the benchmark measures the service
        "PUMPSCHED_WORKERS": "1",  # idle until the concurrent case's training run
        "PUMPSCHED_PORT": str(port),
    }
    logs = [(tmp / "serve.log").open("wb")]
    process = subprocess.Popen(
        [sys.executable, "-m", "app.service_cli", "serve"],
        cwd=root, env=env, stdout=logs[0], stderr=subprocess.STDOUT,
    )  # fmt: skip
    processes = [process]
    client = Client(port, key)
    admin = Client(port, admin_key)
    output: dict[str, Any] = {
        "machine": {
            "cpus": os.cpu_count(),
            "load_average_1m": round(os.getloadavg()[0], 2),
            "python": platform.python_version(),
        },
        "default_policy": source,
        "source_tree": str(root),
        "database": database_url.split(":", 1)[0],
        "server_processes": args.processes,
    }
    try:
        output["startup_s"] = round(wait_healthy(client, process, 120.0), 2)
        wait_processes(tmp / "serve.log", args.processes, 120.0)
        pids = server_pids(process.pid)
        first = recommendation_bodies(1, seed=99)[0]
        status, seconds, payload = client.request("POST", "/v1/recommendations", first)
        if status != 200:
            raise SystemExit(f"recommendation answered {status}: {payload[:300]!r}")
        output["first_recommendation_ms"] = round(seconds * 1000, 2)
        output["default_policy_name"] = json.loads(payload)["policy_name"]
        for body in recommendation_bodies(50, seed=1):  # warm the server's threads
            client.request("POST", "/v1/recommendations", body)
            client.request("GET", "/healthz")
        if args.cpu_requests > 0:
            output["cpu_per_request"] = sequential_cpu(client, pids, args.cpu_requests)
        if not args.only_concurrent:
            output.update(open_loop_cases(client, args))
        servers = [client]
        extra_servers = args.servers - 1 if args.concurrent_seconds > 0 else 0
        for i in range(1, 1 + extra_servers):  # more server processes, no job worker
            other = free_port()
            logs.append((tmp / f"serve-{i}.log").open("wb"))
            extra = {
                **env, "PUMPSCHED_WORKERS": "0", "PUMPSCHED_PORT": str(other),
                "PUMPSCHED_PROCESSES": "1",
            }  # fmt: skip
            processes.append(
                subprocess.Popen(
                    [sys.executable, "-m", "app.service_cli", "serve"],
                    cwd=root,
                    env=extra,
                    stdout=logs[-1],
                    stderr=subprocess.STDOUT,
                )
            )
            servers.append(Client(other, key))
            wait_healthy(servers[-1], processes[-1], 120.0)
            pids.append(processes[-1].pid)
        if args.concurrent_seconds > 0:
            output["concurrent"] = concurrent_cases(
                servers, admin, args.clients, args.concurrent_seconds, args.training_steps, pids
            )
    finally:
        for running in processes:
            running.send_signal(signal.SIGTERM)
        for running in processes:
            try:
                running.wait(30)
            except subprocess.TimeoutExpired:
                running.kill()
                running.wait()
        for handle in logs:
            handle.close()
        output["machine"]["load_average_1m_end"] = round(os.getloadavg()[0], 2)
        if process.returncode not in (0, -signal.SIGTERM):
            output["serve_log_tail"] = (tmp / "serve.log").read_text()[-2000:]
    return output


if __name__ == "__main__":
    main()
