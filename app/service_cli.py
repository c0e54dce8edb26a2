"""The service's commands: ``serve``, ``worker``, ``db upgrade``, ``apikey create|list|revoke``.

:func:`add_service_commands` adds them to a parser: the ``pumpsched`` parser of
:mod:`app.cli` (:mod:`app.cli.service`), and this module's own (``python -m
app.service_cli serve``); this module never imports :mod:`app.cli`. Each reads
:class:`app.settings.Settings` (``PUMPSCHED_*``), migrates the database first and raises
:class:`~simulator.errors.InputError` for bad input (settings, database URL), which the
command line prints as one line with exit status 2.

``serve`` prints a new admin key (once, to stdout) when asked with ``--print-admin-key``
or when the database holds no active key yet — on the first start, say. It runs
``PUMPSCHED_WORKERS`` worker processes beside the API and replaces one that dies. With
``--processes N`` (``PUMPSCHED_PROCESSES``) above 1 it serves the API from N processes on
one port (:class:`ServerProcesses`: each its own interpreter, so that the API is no longer
bound to one core by one interpreter lock), on PostgreSQL only.

Importing this module loads neither SQLAlchemy nor pydantic nor the service (the command
line builds its parser from it): the handlers import them.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import multiprocessing
import os
import shutil
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from datetime import datetime
from multiprocessing.process import BaseProcess
from types import FrameType
from typing import TYPE_CHECKING

from app.errors import EXIT_INPUT
from app.security import ROLES
from simulator.errors import InputError

if TYPE_CHECKING:  # the CLI starts without the service's heavy imports
    import uvicorn
    from sqlalchemy import Engine
    from sqlalchemy.orm import Session

    from app.models import ApiKey
    from app.settings import Settings

__all__ = [
    "EmbeddedWorkers",
    "ServerProcesses",
    "add_service_commands",
    "admin_key_for_serve",
    "prepare_database",
    "settings_from_env",
]

#: Seconds a stopping worker process gets to release its job before it is killed.
WORKER_STOP_SECONDS = 30.0
#: Seconds between the checks that ``serve``'s worker processes are alive.
WATCH_SECONDS = 1.0
#: Seconds after ``PUMPSCHED_SHUTDOWN_SECONDS`` that ``serve`` exits even with a request
#: stuck in a thread.
SHUTDOWN_GRACE_SECONDS = 5.0
#: prctl(2)'s option that has the kernel signal a process when its parent dies.
_PR_SET_PDEATHSIG = 1


def settings_from_env(**overrides: object) -> Settings:
    """The settings from ``PUMPSCHED_*``, with the options given on the command line."""
    from pydantic import ValidationError

    from app.settings import Settings

    try:
        return Settings(**{k: v for k, v in overrides.items() if v is not None})  # type: ignore[arg-type]
    except ValidationError as exc:
        problems = "; ".join(
            f"PUMPSCHED_{'_'.join(str(p) for p in error['loc'][:1]).upper()}: {error['msg']}"
            for error in exc.errors()
        )
        raise InputError(f"settings: {problems}") from None


def _safe_url(url: str) -> str:
    from sqlalchemy import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        return make_url(url).render_as_string(hide_password=True)
    except ArgumentError:
        return "(unparsable URL)"


def prepare_database(settings: Settings) -> Engine:
    """An engine on the settings' database, migrated to the head revision, with the keys of
    ``PUMPSCHED_API_KEYS`` added (hashed) if missing."""
    from sqlalchemy.exc import ArgumentError, SQLAlchemyError

    from app import crud
    from app.db import make_engine, make_sessionmaker, upgrade

    try:
        engine = make_engine(settings.database_url)
    except (ArgumentError, ImportError) as exc:
        raise InputError(
            f"PUMPSCHED_DATABASE_URL {_safe_url(settings.database_url)!r}: {exc}"
        ) from None
    try:
        upgrade(engine)
        with make_sessionmaker(engine).begin() as session:
            for role, key in settings.api_keys:
                crud.add_api_key(
                    session, role, key, name="PUMPSCHED_API_KEYS", secret=settings.api_key_secret()
                )
    except SQLAlchemyError as exc:
        engine.dispose()
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        raise InputError(f"database {_safe_url(settings.database_url)}: {reason}") from None
    return engine


# --------------------------------------------------------------------------- handlers
def _db_upgrade(args: argparse.Namespace) -> None:
    from app.db import current_revision

    settings = settings_from_env()
    engine = prepare_database(settings)
    print(f"database {_safe_url(settings.database_url)} at revision {current_revision(engine)}")
    engine.dispose()


def _apikey_create(args: argparse.Namespace) -> None:
    from pydantic import ValidationError

    from app import crud
    from app.db import make_sessionmaker
    from app.schemas import ApiKeyCreate

    if args.name:  # the API's own rules for a label (length, no control characters)
        try:
            ApiKeyCreate(role=args.role, name=args.name)
        except ValidationError as exc:
            problem = exc.errors()[0]["msg"]
            raise InputError(f"--name: {problem}") from None
    settings = settings_from_env()
    engine = prepare_database(settings)
    with make_sessionmaker(engine).begin() as session:
        row, key = crud.create_api_key(
            session, args.role, args.name, secret=settings.api_key_secret()
        )
    engine.dispose()
    if args.json:
        print(json.dumps({"id": row.id, "role": row.role, "name": row.name, "key": key}))
        return
    print(key)
    print(f"API key {row.id} ({row.role}) created; it is shown only now", file=sys.stderr)


def _key_fields(row: ApiKey) -> dict[str, object]:
    """What ``apikey list`` and ``revoke`` tell of a key, as ``GET /v1/api-keys`` does
    (never the key nor its hash)."""
    from app.schemas import ApiKeyOut

    return ApiKeyOut.of(row).model_dump(mode="json")


def _utc(moment: datetime | None) -> str:
    return "-" if moment is None else f"{moment:%Y-%m-%d %H:%M:%S}"


def _apikey_list(args: argparse.Namespace) -> None:
    from app import crud
    from app.db import make_sessionmaker
    from app.schemas import MAX_PAGE

    engine = prepare_database(settings_from_env())
    rows: list[ApiKey] = []
    with make_sessionmaker(engine).begin() as session:
        while True:
            page, total = crud.list_api_keys(session, MAX_PAGE, len(rows))
            rows += page
            if not page or len(rows) >= total:
                break
    engine.dispose()
    if args.json:
        print(json.dumps([_key_fields(row) for row in rows]))
        return
    header = ("id", "name", "role", "shown", "created (UTC)", "revoked (UTC)")
    table = [header] + [
        (str(r.id), r.name, r.role, r.shown, _utc(r.created_at), _utc(r.revoked_at)) for r in rows
    ]
    widths = [max(len(line[column]) for line in table) for column in range(len(header))]
    for ident, *cells in table:  # the id right-aligned, the other columns left-aligned
        padded = [cell.ljust(width) for cell, width in zip(cells, widths[1:], strict=True)]
        print("  ".join([ident.rjust(widths[0]), *padded]).rstrip())
    active = sum(row.revoked_at is None for row in rows)
    print(f"{len(rows)} API key(s), {active} active", file=sys.stderr)


def _apikey_revoke(args: argparse.Namespace) -> None:
    from app import crud
    from app.db import make_sessionmaker
    from app.errors import ConflictError, NotFoundError

    engine = prepare_database(settings_from_env())
    try:
        with make_sessionmaker(engine).begin() as session:
            row = crud.revoke_api_key(session, args.id)
    except (NotFoundError, ConflictError) as exc:
        raise InputError(str(exc)) from None
    finally:
        engine.dispose()
    if args.json:
        print(json.dumps(_key_fields(row)))
        return
    print(
        f"API key {row.id} ({row.role}, {row.name!r}, {row.shown}…) revoked at "
        f"{_utc(row.revoked_at)} UTC; the service refuses it from now on"
    )


class _ProcessPool:
    """Processes of ``serve`` that a watcher thread replaces within a second when one dies
    (the subclass says what a process runs, how many there are and how long each may take
    to stop after SIGTERM before it is killed)."""

    #: What the processes are, in the watcher's name and its messages.
    kind = "process"

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.processes: list[BaseProcess] = []
        self._stopping = threading.Event()
        self._watcher = threading.Thread(
            target=self._watch, name=f"{self.kind}-watcher", daemon=True
        )

    def _spawn(self, number: int) -> BaseProcess:
        raise NotImplementedError

    def _count(self) -> int:
        raise NotImplementedError

    def _join_seconds(self, terminated: float) -> float:
        """How long to wait for a process after SIGTERM (``terminated``: time.monotonic()
        once every process was sent it)."""
        raise NotImplementedError

    def start(self) -> None:
        """Start the processes and the watcher that replaces dead ones."""
        self.processes = [self._spawn(number) for number in range(self._count())]
        if self.processes:
            self._watcher.start()

    def _watch(self) -> None:
        while not self._stopping.wait(WATCH_SECONDS):
            for number, process in enumerate(self.processes):
                if not process.is_alive() and not self._stopping.is_set():
                    process.join()
                    print(
                        f"pumpsched: {self.kind} process {process.pid} ended (exit code "
                        f"{process.exitcode}); starting another",
                        file=sys.stderr,
                        flush=True,
                    )
                    self.processes[number] = self._spawn(number)

    def stop(self) -> None:
        """SIGTERM each process, and kill the ones still running after their time."""
        self._stopping.set()
        if self._watcher.is_alive():
            self._watcher.join()
        for process in self.processes:
            if process.is_alive():
                process.terminate()
        terminated = time.monotonic()
        for process in self.processes:
            process.join(self._join_seconds(terminated))
            if process.is_alive():
                process.kill()
                process.join()


class EmbeddedWorkers(_ProcessPool):
    """The worker processes of ``serve``; one that dies is replaced within a second.

    The run a dead worker held is requeued by a worker once its heartbeat is stale, and
    resumed from its last checkpoint. On stop each worker gets SIGTERM (it puts its run
    back in the queue) and ``WORKER_STOP_SECONDS`` before it is killed.
    """

    kind = "worker"

    def __init__(self, settings: Settings) -> None:
        super().__init__(settings)
        # A fork server that has imported the worker's modules once: a new worker (a
        # replacement too) starts at once, and nothing of the API process is inherited.
        self._context = multiprocessing.get_context("forkserver")
        self._context.set_forkserver_preload(["app.worker"])

    def _spawn(self, number: int) -> BaseProcess:
        from app.worker import run_worker_process

        process = self._context.Process(
            target=run_worker_process,
            args=(self.settings.model_dump(mode="json"), os.getpid()),
            name=f"pumpsched-worker-{number}",
        )
        process.start()
        return process

    def _count(self) -> int:
        return self.settings.workers

    def _join_seconds(self, terminated: float) -> float:
        return WORKER_STOP_SECONDS


def refuse_sqlite_processes(settings: Settings) -> None:
    """:class:`InputError` for several server processes on SQLite (before any work)."""
    if settings.processes > 1 and settings.database_url.startswith("sqlite"):
        raise InputError(
            f"--processes {settings.processes} (PUMPSCHED_PROCESSES) needs PostgreSQL "
            "(PUMPSCHED_DATABASE_URL=postgresql://…); the database is SQLite "
            f"({_safe_url(settings.database_url)}), which lets one process write at a time: "
            "the processes' writes (schedules, uploads, job heartbeats) would queue behind "
            "each other's; serve one process on SQLite, or several on PostgreSQL"
        )


def run_server_process(settings_data: dict[str, object], sock: socket.socket) -> None:
    """Entry point of one of ``serve --processes N``'s server processes: the application on
    the settings ``settings_data`` served on the listening socket ``sock`` (shared by all of
    them) until SIGTERM or SIGINT, then shut down as ``serve`` does; on Linux it is sent
    SIGTERM when ``serve`` dies."""
    import uvicorn

    from app.main import create_app
    from app.settings import Settings

    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        except (OSError, AttributeError):  # no prctl: serve terminates it when it stops
            pass
    settings = Settings(**settings_data)  # type: ignore[arg-type]
    signal.signal(signal.SIGTERM, _exit_on_signal)
    signal.signal(signal.SIGINT, _exit_on_signal)
    config = uvicorn.Config(
        create_app(settings, clean_uploads=False),  # serve emptied it before the processes
        log_level="info",
        timeout_graceful_shutdown=settings.shutdown_seconds,
    )
    server = _DeadlineServer(
        config, settings.shutdown_seconds + SHUTDOWN_GRACE_SECONDS, lambda: os._exit(0)
    )
    server.run(sockets=[sock])


class ServerProcesses(_ProcessPool):
    """The HTTP server processes of ``serve --processes N`` on one listening socket; one that
    dies is replaced within a second.

    Each is started fresh (``spawn``: nothing of this process is inherited but the socket),
    runs the whole application (its own policy cache, metrics and rate limits) and takes
    connections from the shared socket as the kernel hands them out. On stop each gets
    SIGTERM (it finishes its requests, as ``serve`` does), and those still running after
    ``shutdown_seconds`` and twice the grace are killed.
    """

    kind = "server"

    def __init__(self, settings: Settings, sock: socket.socket) -> None:
        super().__init__(settings)
        self.sock = sock
        self._context = multiprocessing.get_context("spawn")

    def _spawn(self, number: int) -> BaseProcess:
        process = self._context.Process(
            target=run_server_process,
            args=(self.settings.model_dump(mode="json"), self.sock),
            name=f"pumpsched-server-{number}",
        )
        process.start()
        return process

    def _count(self) -> int:
        return self.settings.processes

    def _join_seconds(self, terminated: float) -> float:
        deadline = terminated + self.settings.shutdown_seconds + 2 * SHUTDOWN_GRACE_SECONDS
        return max(0.0, deadline - time.monotonic())

    def wait(self) -> None:
        """Block until :meth:`stop` (or a signal that ends this process)."""
        while not self._stopping.wait(WATCH_SECONDS):
            pass


def admin_key_for_serve(session: Session, asked: bool, secret: bytes) -> tuple[ApiKey, str] | None:
    """A new admin key (row, key) when ``asked`` or when no active key exists yet."""
    from app import crud

    if asked or crud.count_api_keys(session) == 0:
        return crud.create_api_key(session, "admin", "serve", secret=secret)
    return None


def _exit_on_signal(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(0 if signum == signal.SIGTERM else 128 + signum)


class _DeadlineServer:
    """uvicorn's server whose shutdown has a deadline: a request still running
    ``shutdown_seconds`` after SIGTERM/SIGINT is cancelled by uvicorn; one stuck in a thread
    (which nothing can cancel) would still hold the process, so ``grace`` seconds later the
    process stops its workers and exits anyway."""

    def __init__(
        self, config: uvicorn.Config, grace: float, on_deadline: Callable[[], None]
    ) -> None:
        import uvicorn

        outer = self

        class Server(uvicorn.Server):
            def handle_exit(self, sig: int, frame: FrameType | None) -> None:
                super().handle_exit(sig, frame)
                outer._arm()

        self.server = Server(config)
        self.grace = grace
        self.on_deadline = on_deadline
        self._timer: threading.Timer | None = None
        self._lock = threading.Lock()

    def _arm(self) -> None:
        with self._lock:
            if self._timer is None:
                self._timer = threading.Timer(self.grace, self.on_deadline)
                self._timer.daemon = True
                self._timer.start()

    def run(self, sockets: list[socket.socket] | None = None) -> None:
        """Serve (on ``sockets`` if given, else on the configured host and port) until told
        to stop; the deadline is disarmed once the server returned."""
        try:
            self.server.run(sockets=sockets)
        finally:
            with self._lock:
                if self._timer is not None:
                    self._timer.cancel()
                self._timer = threading.Timer(0, lambda: None)  # no new deadline


def _serve(args: argparse.Namespace) -> None:
    import uvicorn

    from app.db import make_sessionmaker

    settings = settings_from_env(
        host=args.host, port=args.port, workers=args.workers, processes=args.processes
    )
    refuse_sqlite_processes(settings)
    engine = prepare_database(settings)
    with make_sessionmaker(engine).begin() as session:
        created = admin_key_for_serve(session, args.print_admin_key, settings.api_key_secret())
    engine.dispose()
    if created is not None:
        print(f"admin API key {created[0].id} (shown only now): {created[1]}", flush=True)
    if settings.processes > 1:  # this process only supervises: no application, no torch
        _serve_processes(settings)
        return
    from app.main import create_app

    application = create_app(settings)
    # uvicorn shuts down gracefully on SIGTERM/SIGINT, then raises the signal again under
    # the handlers it found: these end the command through the `finally` below, which
    # stops the workers (the default SIGTERM action would kill this process at once).
    signal.signal(signal.SIGTERM, _exit_on_signal)
    signal.signal(signal.SIGINT, _exit_on_signal)
    workers = EmbeddedWorkers(settings)

    def past_deadline() -> None:
        print(
            f"pumpsched: requests still running {settings.shutdown_seconds} s after the stop "
            "signal: exiting without them",
            file=sys.stderr,
            flush=True,
        )
        workers.stop()
        os._exit(0)

    config = uvicorn.Config(
        application,
        host=settings.host,
        port=settings.port,
        log_level="info",
        timeout_graceful_shutdown=settings.shutdown_seconds,
    )
    server = _DeadlineServer(
        config, settings.shutdown_seconds + SHUTDOWN_GRACE_SECONDS, past_deadline
    )
    try:
        workers.start()
        print(
            f"pumpsched: serving http://{settings.host}:{settings.port} (docs /docs) with "
            f"{settings.workers} worker process(es), database "
            f"{_safe_url(settings.database_url)}",
            file=sys.stderr,
            flush=True,
        )
        server.run()
    finally:
        workers.stop()


def _serve_processes(settings: Settings) -> None:
    """``serve`` with ``settings.processes`` server processes on one socket, and the
    embedded workers; until SIGTERM or SIGINT."""
    import uvicorn

    sock = uvicorn.Config(
        "app.main:create_app", host=settings.host, port=settings.port
    ).bind_socket()
    shutil.rmtree(settings.uploads_dir, ignore_errors=True)  # what a killed import left
    signal.signal(signal.SIGTERM, _exit_on_signal)
    signal.signal(signal.SIGINT, _exit_on_signal)
    servers = ServerProcesses(settings, sock)
    workers = EmbeddedWorkers(settings)
    try:
        servers.start()
        workers.start()
        print(
            f"pumpsched: serving http://{settings.host}:{settings.port} (docs /docs) with "
            f"{settings.processes} server processes and {settings.workers} worker "
            f"process(es), database {_safe_url(settings.database_url)}",
            file=sys.stderr,
            flush=True,
        )
        servers.wait()
    finally:
        servers.stop()
        workers.stop()
        sock.close()


def _worker(args: argparse.Namespace) -> None:
    from app.worker import Worker, install_stop_signals

    settings = settings_from_env()
    engine = prepare_database(settings)
    stop = threading.Event()
    install_stop_signals(stop)
    worker = Worker(settings, engine=engine, stop=stop)
    print(f"pumpsched worker {worker.id}: started", file=sys.stderr, flush=True)
    taken = worker.run(exit_when_idle=args.exit_when_idle)
    print(f"pumpsched worker {worker.id}: stopped after {taken} run(s)", file=sys.stderr)
    engine.dispose()


# --------------------------------------------------------------------------- parser
def _key_id(text: str) -> int:
    """An API key's id on the command line (argparse reports a bad one, exit status 2)."""
    if not (text.isascii() and text.isdigit()) or not 1 <= int(text) <= 2**31 - 1:
        raise argparse.ArgumentTypeError(f"{text!r}: an API key id is a positive whole number")
    return int(text)


def add_service_commands(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``serve``, ``worker``, ``db`` and ``apikey`` to the subcommands ``commands``."""
    env = "Settings come from PUMPSCHED_* environment variables (see app/settings.py)."
    serve = commands.add_parser(
        "serve",
        help="run the REST API with embedded worker processes",
        description=(
            "Migrate the database, start the worker processes and serve the REST API "
            "(OpenAPI at /openapi.json, docs at /docs). Prints a new admin API key when "
            f"the database has none yet, or with --print-admin-key. {env}"
        ),
    )
    serve.add_argument("--host", metavar="ADDR", help="address to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=int, metavar="N", help="port (default 8000)")
    serve.add_argument(
        "--workers", type=int, metavar="N", help="embedded worker processes (default 1; 0: none)"
    )
    serve.add_argument(
        "--processes",
        type=int,
        metavar="N",
        help="HTTP server processes on the one port (default 1; more than 1 needs PostgreSQL)",
    )
    serve.add_argument(
        "--print-admin-key", action="store_true", help="create and print a new admin API key"
    )
    serve.set_defaults(handler=_serve)

    worker = commands.add_parser(
        "worker",
        help="run queued jobs (training runs) until stopped",
        description=(
            "Claim queued training runs one after the other and run them; a run whose "
            "worker died is requeued and resumed from its last checkpoint. SIGTERM or "
            f"Ctrl-C puts the running job back in the queue. {env}"
        ),
    )
    worker.add_argument("--exit-when-idle", action="store_true", help="exit once no job is queued")
    worker.set_defaults(handler=_worker)

    db = commands.add_parser("db", help="the service database")
    db_commands = db.add_subparsers(dest="db_command", required=True, metavar="ACTION")
    up = db_commands.add_parser(
        "upgrade", help="apply the migrations", description=f"Apply the migrations. {env}"
    )
    up.set_defaults(handler=_db_upgrade)

    key = commands.add_parser("apikey", help="API keys of the service")
    key_commands = key.add_subparsers(dest="apikey_command", required=True, metavar="ACTION")
    create = key_commands.add_parser(
        "create",
        help="create an API key and print it (shown only once)",
        description=(
            "Create a random API key of a role and print it; the database keeps only its "
            f"HMAC-SHA-256 under the server's secret. Roles: read < operate < admin. {env}"
        ),
    )
    create.add_argument("--role", required=True, choices=ROLES, help="what the key may do")
    create.add_argument("--name", default="", metavar="TEXT", help="label of the key")
    create.add_argument("--json", action="store_true", help="print id, role, name, key as JSON")
    create.set_defaults(handler=_apikey_create)

    listing = key_commands.add_parser(
        "list",
        help="list the API keys (revoked ones too), newest first",
        description=(
            "List the API keys: id, name, role, the first characters of the key, when it was "
            f"created and revoked (UTC). Never the key nor its hash. {env}"
        ),
    )
    listing.add_argument("--json", action="store_true", help="print the keys as JSON")
    listing.set_defaults(handler=_apikey_list)
    revoke = key_commands.add_parser(
        "revoke",
        help="revoke an API key at once",
        description=(
            "Revoke the API key ID (see apikey list): the service refuses it from now on. "
            "A revoked key stays revoked; the last active admin key cannot be revoked "
            f"(create another one first). {env}"
        ),
    )
    revoke.add_argument("id", type=_key_id, metavar="ID", help="the key's id (apikey list)")
    revoke.add_argument("--json", action="store_true", help="print the revoked key as JSON")
    revoke.set_defaults(handler=_apikey_revoke)


def _main(argv: Sequence[str] | None = None) -> int:
    """``python -m app.service_cli COMMAND …``: these commands alone, as ``pumpsched`` runs them."""
    parser = argparse.ArgumentParser(prog="pumpsched")
    add_service_commands(parser.add_subparsers(dest="command", required=True, metavar="COMMAND"))
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], None] = args.handler
    try:
        handler(args)
    except InputError as exc:
        print(f"pumpsched: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    return 0


if __name__ == "__main__":
    sys.exit(_main())
