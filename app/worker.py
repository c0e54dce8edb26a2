"""Worker processes: claim queued training runs and reports and run them, runs resumably.

A worker loops: requeue the running jobs whose heartbeat went stale (their worker died),
claim the oldest queued run (:func:`app.jobs.claim_next`), run
:func:`policies.training.train` on it, and record the outcome.

While a run trains, a monitor thread writes its progress (the last update's number),
heartbeat and log tail every ``heartbeat_seconds`` — also while training builds
transitions or evaluates, when no update happens — and reads back whether cancellation
was asked. The progress of the phases before the first update (records of the logger
``policies.training`` with ``phase``, ``done``, ``total``) joins the log, one line per
heartbeat at most. The training's progress callback only notes the step and raises when the
monitor saw a cancel (:class:`CancelRequestedError`), lost the job (:class:`JobLostError`) or the
worker is stopping (:class:`WorkerStoppingError`), so a cancel stops a run within about one
heartbeat.

A report (:mod:`app.report_jobs`) is claimed before a training run; the monitor beats for
it too, its progress is the number of policies evaluated, and a cancel or a stop takes
effect after the current evaluation. A requeued report starts again from scratch.

A data-set job (:mod:`app.dataset_jobs`) is claimed after the reports and before the
training runs: a ``generate`` job generates its days (a cancel or a stop takes effect after
the current day; nothing is registered then), registers the set and trains its demand
forecaster; a ``forecaster`` job only trains the forecaster (a cancel or a stop takes
effect before the next model fit). A requeued job generates again unless its set was
registered, and trains the forecaster from scratch.

A requeued run resumes with ``resume=True`` from its run directory's ``checkpoint.pt``
(the same result as an unbroken run); a run that died before its first checkpoint starts
afresh in an emptied directory. On success, ``policy.pt`` becomes a policy row with its
provenance and hash. A worker told to stop (SIGTERM, SIGINT) puts its run back in the
queue for another worker.

An embedded worker (``serve``) dies with the server: on Linux the kernel sends it SIGTERM
when its parent process ends (``prctl(PR_SET_PDEATHSIG)``), and a watchdog thread stops
it when the server's process is gone (it exits at most :data:`ORPHAN_EXIT_SECONDS` later,
released job or not), so that no orphan claims jobs beside a restarted server's workers.
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import secrets
import shutil
import signal
import socket
import sys
import threading
import traceback
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

import torch
from sqlalchemy import Engine
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from app import dataset_jobs, jobs
from app.artifacts import json_safe, register_policy
from app.datasets import count_days, register_dataset
from app.db import make_engine, make_sessionmaker
from app.models import DataSet, DataSetJob, Report, TrainingRun
from app.report_jobs import build_report, prepare_report
from app.runs import train_config
from app.settings import Settings
from policies.training import CHECKPOINT, METRICS, POLICY, TrainResult, train
from simulator.dataset import MANIFEST_FILE
from simulator.errors import InputError

__all__ = [
    "ORPHAN_EXIT_SECONDS",
    "REPORT_THREADS",
    "CancelRequestedError",
    "JobLostError",
    "Worker",
    "WorkerStoppingError",
    "die_with_parent",
    "install_stop_signals",
    "run_worker_process",
]


#: Torch intra-op threads while a report evaluates: its batches are a few days (episodes)
#: wide, and one thread ran them 3-6 times faster than two on a busy 2-core machine
#: (2 shielded days: 7.7 s against 26 s; 30 days: 4.9 s against 31 s). Restored after.
REPORT_THREADS = 1
#: Seconds an embedded worker whose server died gets to release its job before it exits.
ORPHAN_EXIT_SECONDS = 5.0
#: Seconds between the watchdog's looks at the server's process.
_WATCH_PARENT_SECONDS = 0.5
_PR_SET_PDEATHSIG = 1


class CancelRequestedError(Exception):
    """Raised from the progress callback: cancellation of the run was asked."""


class JobLostError(Exception):
    """Raised from the progress callback: the run is no longer this worker's."""


class WorkerStoppingError(Exception):
    """Raised from the progress callback: the worker was told to stop."""


def _metric_line(text: str) -> str | None:
    try:
        record = json.loads(text)
    except ValueError:
        return None
    if not isinstance(record, dict):
        return None
    kind, step = record.pop("kind", "metrics"), record.pop("step", "?")
    figures = ", ".join(
        f"{key} {value:.4g}" if isinstance(value, float) else f"{key} {value}"
        for key, value in record.items()
    )
    return f"{kind} at update {step}: {figures}"


class _Monitor(threading.Thread):
    """Writes a running job's progress, heartbeat and log; notices cancel and loss."""

    def __init__(
        self,
        worker: Worker,
        ident: str,
        log: str,
        metrics: Path,
        model: jobs.JobModel = TrainingRun,
    ) -> None:
        super().__init__(name=f"monitor-{ident[:8]}", daemon=True)
        self.worker = worker
        self.model = model
        self.job_id = ident
        self.metrics = metrics
        self.step = 0
        self.cancel = threading.Event()
        self.lost = threading.Event()
        self._log = log
        self._phase: str | None = None
        self._phase_logged: str | None = None
        self._offset = 0
        self._lock = threading.Lock()
        self._done = threading.Event()

    def phase(self, text: str) -> None:
        """Note the progress of a phase before the first update (logged at the next beat)."""
        self._phase = text

    def add(self, line: str) -> None:
        """Append ``line`` to the job's log (written with the next heartbeat), without the
        server's absolute paths (:func:`app.jobs.path_redactor`)."""
        with self._lock:
            self._log = jobs.append_log(self._log, self.worker.redact(line))

    @property
    def log(self) -> str:
        """The log as it stands."""
        with self._lock:
            return self._log

    def _read_metrics(self) -> None:
        try:
            size = self.metrics.stat().st_size
        except OSError:
            return
        if size < self._offset:  # a resumed run cut the lines after its checkpoint
            self._offset = 0
        if size == self._offset:
            return
        with self.metrics.open("rb") as handle:
            handle.seek(self._offset)
            chunk = handle.read()
        complete = chunk[: chunk.rfind(b"\n") + 1]
        self._offset += len(complete)
        for text in complete.decode(errors="replace").splitlines():
            line = _metric_line(text)
            if line is not None:
                self.add(line)

    def beat(self) -> None:
        """One heartbeat: progress, log tail; read back cancel and ownership."""
        self._read_metrics()
        phase = self._phase
        if phase is not None and phase != self._phase_logged:
            self.add(phase)
            self._phase_logged = phase
        try:
            with self.worker.sessions.begin() as session:
                answer = jobs.beat(
                    session, self.model, self.job_id, self.worker.id, self.step, self.log
                )
        except SQLAlchemyError as exc:  # the database is away: try again next beat
            print(f"pumpsched worker {self.worker.id}: heartbeat failed: {exc}", file=sys.stderr)
            return
        if answer is None:
            self.lost.set()
        elif answer:
            self.cancel.set()

    def run(self) -> None:
        """Beat until :meth:`finish`."""
        while not self._done.wait(self.worker.settings.heartbeat_seconds):
            self.beat()

    def finish(self) -> None:
        """Stop beating; the metric lines written meanwhile join the log."""
        self._done.set()
        if self.is_alive():
            self.join()
        self._read_metrics()


class _PhaseHandler(logging.Handler):
    """Hands the training's phase records (``phase``, ``done``, ``total``) to the monitor."""

    def __init__(self, monitor: _Monitor) -> None:
        super().__init__(logging.INFO)
        self.monitor = monitor

    def emit(self, record: logging.LogRecord) -> None:
        """Note ``phase done/total``."""
        phase = getattr(record, "phase", None)
        if phase is not None:
            done, total = getattr(record, "done", "?"), getattr(record, "total", "?")
            self.monitor.phase(f"{phase}: {done}/{total}")


class Worker:
    """Runs queued training runs one after the other.

    Parameters
    ----------
    settings
        Database, data dir and the job timings.
    engine
        The database engine (default: a new one for ``settings.database_url``).
    worker_id
        Name of this worker in the jobs it claims (default ``host-pid-random``).
    stop
        Set it to stop the worker (:meth:`run` returns; a running job is released).
    """

    def __init__(
        self,
        settings: Settings,
        engine: Engine | None = None,
        worker_id: str | None = None,
        stop: threading.Event | None = None,
    ) -> None:
        self.settings = settings
        self.engine = engine if engine is not None else make_engine(settings.database_url)
        self.sessions: sessionmaker[Session] = make_sessionmaker(self.engine)
        self.id = worker_id or f"{socket.gethostname()}-{os.getpid()}-{secrets.token_hex(3)}"
        self.stop = stop if stop is not None else threading.Event()
        #: Takes the server's absolute paths out of what a job's readers see.
        self.redact = jobs.path_redactor(settings.data_dir)

    # ------------------------------------------------------------------ loop
    def requeue_stale(self) -> list[jobs.Requeued]:
        """Take back the jobs (runs and reports) whose worker died (see
        :func:`app.jobs.requeue_stale`)."""
        taken: list[jobs.Requeued] = []
        for model in (TrainingRun, Report, DataSetJob):
            with self.sessions.begin() as session:
                taken += jobs.requeue_stale(
                    session, model, self.settings.stale_seconds, self.settings.max_attempts
                )
        return taken

    def claim(self) -> str | None:
        """Claim the oldest queued run; its id, or ``None`` when none is queued."""
        with self.sessions.begin() as session:
            return jobs.claim_next(session, TrainingRun, self.id)

    def claim_report(self) -> str | None:
        """Claim the oldest queued report; its id, or ``None`` when none is queued."""
        with self.sessions.begin() as session:
            return jobs.claim_next(session, Report, self.id)

    def claim_dataset_job(self) -> str | None:
        """Claim the oldest queued data-set job; its id, or ``None`` when none is queued."""
        with self.sessions.begin() as session:
            return jobs.claim_next(session, DataSetJob, self.id)

    def run_once(self) -> str | None:
        """Requeue stale jobs, then claim one job — a report, else a data-set job, else a
        training run (the shorter kinds first) — and run it to its end; its id."""
        for job in self.requeue_stale():
            print(
                f"pumpsched worker {self.id}: job {job.id} of {job.worker_id} "
                f"(silent {job.silent_seconds:.1f} s) → {job.state}",
                file=sys.stderr,
            )
        report = self.claim_report()
        if report is not None:
            self.execute_report(report)
            return report
        dataset_job = self.claim_dataset_job()
        if dataset_job is not None:
            self.execute_dataset_job(dataset_job)
            return dataset_job
        ident = self.claim()
        if ident is not None:
            self.execute(ident)
        return ident

    def run(self, exit_when_idle: bool = False) -> int:
        """Work until :attr:`stop` is set (or, with ``exit_when_idle``, the queue is empty).

        Returns the number of jobs (runs and reports) this worker took.
        """
        taken = 0
        while not self.stop.is_set():
            try:
                ident = self.run_once()
            except SQLAlchemyError as exc:  # the database is away: wait and try again
                print(f"pumpsched worker {self.id}: database error: {exc}", file=sys.stderr)
                ident = None
            if ident is not None:
                taken += 1
                continue
            if exit_when_idle:
                break
            self.stop.wait(self.settings.poll_seconds)
        return taken

    # ------------------------------------------------------------------ one run
    def _prepare(self, run: TrainingRun, out: Path, monitor: _Monitor) -> bool:
        """Whether to resume; a run directory without a checkpoint is emptied."""
        checkpoint = out / CHECKPOINT
        if checkpoint.is_file():
            state = torch.load(checkpoint, weights_only=True, map_location="cpu")
            monitor.add(f"resuming from checkpoint at update {int(state['step'])}")
            return True
        if out.exists():
            shutil.rmtree(out)
            monitor.add("no checkpoint yet: starting afresh")
        return False

    def _check_dataset(self, run: TrainingRun, data_dir: Path) -> None:
        try:
            manifest = json.loads((data_dir / MANIFEST_FILE).read_text())
        except (OSError, ValueError) as exc:
            raise InputError(
                f"data set {run.dataset_id} at {data_dir}: unreadable ({exc})"
            ) from exc
        if manifest.get("sha256") != run.dataset.sha256:
            raise InputError(
                f"data set {run.dataset_id} at {data_dir} changed since it was registered "
                f"(sha256 {str(manifest.get('sha256'))[:12]}…, registered "
                f"{run.dataset.sha256[:12]}…)"
            )

    def _check(self, monitor: _Monitor) -> Callable[[], None]:
        """Raises what should stop the job now: its claim lost, a cancel, the worker's stop."""

        def check() -> None:
            if monitor.lost.is_set():
                raise JobLostError
            if monitor.cancel.is_set():
                raise CancelRequestedError
            if self.stop.is_set():
                raise WorkerStoppingError

        return check

    def _progress(self, monitor: _Monitor) -> Callable[[int, dict[str, float]], None]:
        check = self._check(monitor)

        def progress(step: int, figures: dict[str, float]) -> None:
            monitor.step = step
            check()

        return progress

    def _end(
        self, model: jobs.JobModel, ident: str, monitor: _Monitor, state: str, **values: object
    ) -> None:
        if isinstance(values.get("error"), str):
            values["error"] = self.redact(str(values["error"]))
        with self.sessions.begin() as session:
            done = jobs.finish(
                session, model, ident, self.id, state, step=monitor.step, log=monitor.log,
                **values,
            )  # fmt: skip
        if not done:
            noun = {TrainingRun: "run", Report: "report"}.get(model, "data-set job")
            lost = f"pumpsched worker {self.id}: lost {noun} {ident} before it ended"
            print(lost, file=sys.stderr)

    def _settle(
        self,
        model: jobs.JobModel,
        ident: str,
        monitor: _Monitor,
        work: Callable[[], str],
        cancelled: Callable[[], str],
        released: Callable[[], tuple[int, str]],
    ) -> str:
        """Run ``work`` (it returns the job's final state) and end the job as whatever
        stopped it says: a cancel (log line ``cancelled()``), a lost claim, the worker's
        stop (the job is released at the step and with the line ``released()`` gives), bad
        input or an internal error (failed, with the message). Returns the final state."""
        try:
            return work()
        except CancelRequestedError:
            monitor.finish()
            monitor.add(cancelled())
            self._end(model, ident, monitor, "cancelled")
            return "cancelled"
        except JobLostError:
            monitor.finish()
            return "lost"
        except WorkerStoppingError:
            monitor.finish()
            step, line = released()
            monitor.add(line)
            with self.sessions.begin() as session:
                jobs.release(session, model, ident, self.id, step, monitor.log)
            return "queued"
        except InputError as exc:
            monitor.finish()
            monitor.add(f"failed: {exc}")
            self._end(model, ident, monitor, "failed", error=str(exc))
        except Exception as exc:
            monitor.finish()
            for line in traceback.format_exc().strip().splitlines()[-8:]:
                monitor.add(line)
            error = f"internal error: {type(exc).__name__}: {exc}"
            self._end(model, ident, monitor, "failed", error=error)
        return "failed"

    def _succeed(self, run: TrainingRun, out: Path, monitor: _Monitor, result: TrainResult) -> None:
        with self.sessions.begin() as session:
            policy = register_policy(
                session, self.settings, out / POLICY, name=run.name,
                dataset_id=run.dataset_id, training_run_id=run.id,
                evaluation=result.last_eval, training=result.last_train,
            )  # fmt: skip
            where = self.settings.stored_path(out / POLICY)
            monitor.add(f"succeeded: policy {policy.id} ({where})")
            summary = {
                "steps": result.steps,
                "seconds": round(result.seconds, 3),
                "train": result.last_train,
                "eval": result.last_eval,
                "policy_id": policy.id,
                "policy_sha256": policy.sha256,
            }
            done = jobs.finish(
                session, TrainingRun, run.id, self.id, "succeeded", step=result.steps,
                log=monitor.log, result=json_safe(summary),
            )  # fmt: skip
            if not done:  # someone else owns the run now: keep nothing of this attempt
                session.rollback()

    def execute(self, ident: str) -> str:
        """Run the claimed training run ``ident`` to its end; returns its final state."""
        with self.sessions() as session:
            run = session.get(TrainingRun, ident)
            assert run is not None and run.worker_id == self.id
            session.expunge(run)
        out = self.settings.resolve(run.run_dir)
        data_dir = self.settings.resolve(run.dataset.path)
        monitor = _Monitor(self, ident, run.log, out / METRICS)
        monitor.step = run.step
        monitor.add(f"claimed by worker {self.id} (attempt {run.attempts})")
        monitor.start()
        phases = _PhaseHandler(monitor)
        training_log = logging.getLogger(train.__module__)
        training_log.addHandler(phases)
        if training_log.getEffectiveLevel() > logging.INFO:
            training_log.setLevel(logging.INFO)

        def work() -> str:
            self._check_dataset(run, data_dir)
            resume = self._prepare(run, out, monitor)
            result = train(
                data_dir, out, train_config(run), resume, self._progress(monitor),
                check=self._check(monitor),
            )  # fmt: skip
            monitor.finish()
            self._succeed(run, out, monitor, result)
            return "succeeded"

        return self._settle(
            TrainingRun, ident, monitor, work,
            cancelled=lambda: f"cancelled at update {monitor.step}",
            released=lambda: (
                monitor.step, f"released at update {monitor.step}: worker {self.id} is stopping"
            ),
        )  # fmt: skip

    # ------------------------------------------------------------------ one report
    def _report_progress(self, monitor: _Monitor) -> Callable[[int, str], None]:
        check = self._check(monitor)

        def progress(done: int, line: str) -> None:
            monitor.step = done
            monitor.add(line)
            check()

        return progress

    def execute_report(self, ident: str) -> str:
        """Build the claimed report ``ident`` (from scratch: a requeued report starts again);
        returns its final state. A cancel or a stop takes effect after the current
        policy's evaluation."""
        with self.sessions() as session:
            report = session.get(Report, ident)
            assert report is not None and report.worker_id == self.id
            session.expunge(report)
        monitor = _Monitor(self, ident, report.log, Path(os.devnull), model=Report)
        monitor.add(f"claimed by worker {self.id} (attempt {report.attempts})")
        monitor.start()
        threads = torch.get_num_threads()
        torch.set_num_threads(REPORT_THREADS)

        def work() -> str:
            with self.sessions() as session:
                prepared = prepare_report(session, self.settings, report)
            built = build_report(self.settings, prepared, self._report_progress(monitor))
            monitor.finish()
            monitor.add(f"succeeded: {built.html_path}")
            with self.sessions.begin() as session:
                done = jobs.finish(
                    session, Report, ident, self.id, "succeeded", step=report.steps,
                    log=monitor.log, result=built.summary, path=built.json_path,
                    sha256=built.json_sha256, html_path=built.html_path,
                    html_sha256=built.html_sha256,
                )  # fmt: skip
            return "succeeded" if done else "lost"

        try:
            return self._settle(
                Report, ident, monitor, work,
                cancelled=lambda: f"cancelled after {monitor.step} of {report.steps} evaluations",
                released=lambda: (
                    0, f"released: worker {self.id} is stopping (the report starts again)"
                ),
            )  # fmt: skip
        finally:
            torch.set_num_threads(threads)

    # ------------------------------------------------------------------ one data-set job
    def _generate(self, job: DataSetJob, monitor: _Monitor) -> str:
        """Generate ``job``'s set and register it (linked to the job in the same
        transaction); the set's id."""
        check = self._check(monitor)

        def day(done: int) -> None:
            monitor.step += done
            check()

        monitor.step = 0
        asked = job.request
        monitor.add(
            f"generating {asked['n_days']} days from {asked['start']}, seed {asked['seed']}"
        )
        dataset = dataset_jobs.generate(self.settings, job, day)
        seconds = dataset.manifest.get("generation_seconds")
        monitor.add(f"generated {len(dataset.frame):,} rows in {seconds} s")
        try:
            days = count_days(dataset)
            check()
            with self.sessions.begin() as session:
                row = register_dataset(
                    session, self.settings, dataset, name=job.name, ident=job.id,
                    days_per_split=days,
                )  # fmt: skip
                if not dataset_jobs.link_dataset(session, job.id, self.id, row.id):
                    raise JobLostError
        except JobLostError:
            raise  # another worker owns the job (and the folder) now
        except BaseException:
            dataset_jobs.discard(self.settings, job)
            raise
        where = self.settings.stored_path(self.settings.datasets_dir / job.id)
        counts = ", ".join(f"{n} {split}" for split, n in days.items())
        monitor.add(f"registered data set {job.id} ({where}): complete days {counts}")
        return job.id

    def _forecaster(self, dataset_id: str, base: int, monitor: _Monitor) -> dict[str, Any]:
        """Train the forecaster of ``dataset_id``; progress ``base`` + the fits done."""
        check = self._check(monitor)
        with self.sessions() as session:
            row = session.get(DataSet, dataset_id)
            if row is None:
                raise InputError(f"data set {dataset_id} is no longer registered")
            folder, sha256 = self.settings.resolve(row.path), row.sha256
        total = dataset_jobs.forecaster_fits(dataset_jobs.forecast_config(self.settings))

        def fits(done: int) -> None:
            if done > monitor.step - base:
                monitor.add(f"forecaster: {done} of {total} model fits done")
            monitor.step = base + done
            check()

        monitor.add(f"training the demand forecaster of data set {dataset_id} on its train split")
        figures = dataset_jobs.fit_forecaster(self.settings, folder, dataset_id, sha256, fits)
        monitor.add(f"forecaster trained in {figures['fit_seconds']} s → {figures['file']}")
        return figures

    def execute_dataset_job(self, ident: str) -> str:
        """Run the claimed data-set job ``ident`` to its end; returns its final state."""
        with self.sessions() as session:
            job = session.get(DataSetJob, ident)
            assert job is not None and job.worker_id == self.id
            session.expunge(job)
        monitor = _Monitor(self, ident, job.log, Path(os.devnull), model=DataSetJob)
        monitor.add(f"claimed by worker {self.id} (attempt {job.attempts})")
        monitor.start()

        def work() -> str:
            dataset_id, base = job.dataset_id, 0
            result: dict[str, Any] = {}
            wanted = job.kind == "forecaster" or bool(job.request.get("forecaster"))
            if job.kind == "generate":
                base = int(job.request["n_days"])
                if dataset_id is None:
                    dataset_id = self._generate(job, monitor)
                else:
                    monitor.add(f"data set {dataset_id} was registered already: the forecaster")
                monitor.step = base
                result["dataset_id"] = dataset_id
            if wanted:
                assert dataset_id is not None
                result["forecaster"] = self._forecaster(dataset_id, base, monitor)
            elif job.kind == "generate":
                monitor.add("no forecaster: the set is too short to learn one from")
            monitor.finish()
            monitor.add("succeeded")
            with self.sessions.begin() as session:
                done = jobs.finish(
                    session, DataSetJob, ident, self.id, "succeeded", step=job.steps,
                    log=monitor.log, result=json_safe(result),
                )  # fmt: skip
            return "succeeded" if done else "lost"

        return self._settle(
            DataSetJob, ident, monitor, work,
            cancelled=lambda: f"cancelled at step {monitor.step} of {job.steps}",
            released=lambda: (
                0, f"released: worker {self.id} is stopping (the job starts its phase again)"
            ),
        )  # fmt: skip


def install_stop_signals(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop`` (the running job is released, then the worker exits)."""

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True  # no /proc: trust the signal
    return stat.rsplit(")", 1)[-1].split()[0] not in ("Z", "X")


def _watch_parent(server_pid: int, parent_pid: int, stop: threading.Event) -> None:
    while True:
        if os.getppid() != parent_pid or not _alive(server_pid):
            break
        threading.Event().wait(_WATCH_PARENT_SECONDS)
    print(
        f"pumpsched worker (pid {os.getpid()}): the server (pid {server_pid}) is gone; stopping",
        file=sys.stderr,
        flush=True,
    )
    stop.set()
    threading.Event().wait(ORPHAN_EXIT_SECONDS)
    os._exit(1)  # the job was not released in time: its heartbeat goes stale


def die_with_parent(server_pid: int, stop: threading.Event) -> None:
    """Stop this process when its parent or the server ``server_pid`` ends.

    On Linux the kernel sends SIGTERM when the parent (the fork server of ``serve``, which
    ends with it) dies (``prctl(PR_SET_PDEATHSIG)``, through ctypes); everywhere a daemon
    thread watches the parent and the server and sets ``stop`` when either is gone, then
    ends the process :data:`ORPHAN_EXIT_SECONDS` later if it still runs.
    """
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        except (OSError, AttributeError):  # no prctl: the watchdog alone
            pass
    watchdog = threading.Thread(
        target=_watch_parent, args=(server_pid, parent, stop), name="parent-watch", daemon=True
    )
    watchdog.start()


def run_worker_process(settings_data: dict[str, Any], server_pid: int | None = None) -> None:
    """Entry point of an embedded worker process (``serve``): work until signalled, or
    until the server ``server_pid`` is gone (:func:`die_with_parent`)."""
    settings = Settings(**settings_data)
    stop = threading.Event()
    install_stop_signals(stop)
    if server_pid is not None:
        die_with_parent(server_pid, stop)
    worker = Worker(settings, stop=stop)
    print(f"pumpsched worker {worker.id}: started (pid {os.getpid()})", file=sys.stderr)
    worker.run()
    worker.engine.dispose()
