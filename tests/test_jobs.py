"""The job queue and the workers, on SQLite and PostgreSQL: atomic claims, stale heartbeats
requeued and resumed from the checkpoint, cancel, release on stop, a run through a worker."""

import json
import threading
import time
from datetime import timedelta

import pytest
import torch
from service_support import add_dataset, copy_dataset, settings_for
from sqlalchemy import select, update

from app import crud, jobs
from app.db import make_engine, make_sessionmaker, utcnow
from app.errors import ConflictError, FieldError, NotFoundError
from app.models import Policy, TrainingRun
from app.runs import submit_training_run, train_config
from app.schemas import TrainingRunCreate
from app.service_cli import _main
from app.worker import Worker
from policies.training import train
from simulator.dataset import write_dataset
from simulator.files import file_sha256

SMALL = {"algo": "rem", "steps": 20, "checkpoint_every": 10, "log_every": 10, "eval_days": 0}

pytest_plugins = ["service_fixtures"]


@pytest.fixture(scope="module")
def shared_set(train_set, tmp_path_factory):
    """One copy for the module: the transitions a first run builds serve the later ones."""
    return copy_dataset(train_set, tmp_path_factory.mktemp("jobs") / "set")


@pytest.fixture
def service(database_url, tmp_path, shared_set):
    settings = settings_for(tmp_path, database_url)
    engine = make_engine(settings.database_url)
    yield settings, make_sessionmaker(engine), add_dataset(settings, shared_set)
    engine.dispose()


def submit(service, **fields):
    """Queue a run as the route does: submit_training_run ends its reading transaction
    itself (no ``sessions.begin()`` around it), the caller commits the row."""
    settings, sessions, dataset_id = service
    with sessions() as session:
        body = TrainingRunCreate(dataset_id=dataset_id, **{**SMALL, **fields})
        ident = submit_training_run(session, settings, body).id
        session.commit()
    return ident


def test_submission_refuses_a_session_with_a_transaction_open(service):
    """Its commit would end the caller's transaction (SQLAlchemy's error "Can't operate on
    closed transaction" otherwise): a clear error before anything is read, no row."""
    settings, sessions, dataset_id = service
    body = TrainingRunCreate(dataset_id=dataset_id, **SMALL)
    with pytest.raises(RuntimeError, match="has a transaction open"), sessions.begin() as s:
        submit_training_run(s, settings, body)
    with sessions() as session:
        assert session.scalars(select(TrainingRun)).all() == []
    assert submit(service)  # the same request, in a session with none open


def row(service, ident):
    with service[1]() as session:
        return session.get(TrainingRun, ident)


def wait_for(predicate, timeout=90.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"not reached within {timeout} s")


def make_stale(service, ident, seconds=60.0):
    with service[1].begin() as session:
        session.execute(
            update(TrainingRun)
            .where(TrainingRun.id == ident)
            .values(heartbeat_at=utcnow() - timedelta(seconds=seconds))
        )


def test_claims_take_the_oldest_queued_run_once(service):
    first, second = submit(service), submit(service)
    sessions = service[1]
    claimed = []
    for worker in ("w1", "w2", "w3"):
        with sessions.begin() as session:
            claimed.append(jobs.claim_next(session, TrainingRun, worker))
    assert claimed == [first, second, None]
    run = row(service, first)
    assert (run.state, run.worker_id, run.attempts) == ("running", "w1", 1)
    assert run.started_at is not None and run.heartbeat_at is not None


@pytest.mark.parametrize(("queued", "claimers"), [(1, 6), (4, 8)])
def test_concurrent_claimers_never_share_a_run(service, queued, claimers):
    idents = {submit(service) for _ in range(queued)}
    settings = service[0]
    barrier = threading.Barrier(claimers)
    results = []

    def claim(number):
        engine = make_engine(settings.database_url)
        barrier.wait()
        with make_sessionmaker(engine).begin() as session:
            results.append(jobs.claim_next(session, TrainingRun, f"claimer-{number}"))
        engine.dispose()

    threads = [threading.Thread(target=claim, args=(n,)) for n in range(claimers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    won = [ident for ident in results if ident is not None]
    assert len(results) == claimers and sorted(won) == sorted(idents)
    assert results.count(None) == claimers - queued


def test_a_stale_heartbeat_requeues_cancels_or_fails_the_run(service):
    sessions = service[1]
    plain, cancelled, tired, fresh = (submit(service) for _ in range(4))
    for ident in (plain, cancelled, tired, fresh):
        with sessions.begin() as session:
            assert jobs.claim_next(session, TrainingRun, "dead") == ident
    with sessions.begin() as session:
        session.execute(
            update(TrainingRun).where(TrainingRun.id == cancelled).values(cancel_requested=True)
        )
        session.execute(update(TrainingRun).where(TrainingRun.id == tired).values(attempts=3))
    for ident in (plain, cancelled, tired):
        make_stale(service, ident, 60.0)
    with sessions.begin() as session:
        changed = jobs.requeue_stale(session, TrainingRun, stale_seconds=5.0, max_attempts=3)
    assert {(c.id, c.state, c.worker_id) for c in changed} == {
        (plain, "queued", "dead"), (cancelled, "cancelled", "dead"), (tired, "failed", "dead"),
    }  # fmt: skip
    assert all(59.0 < c.silent_seconds < 70.0 for c in changed)
    requeued = row(service, plain)
    assert (requeued.state, requeued.worker_id, requeued.attempts) == ("queued", None, 1)
    assert "requeued: worker dead silent for 6" in requeued.log
    assert "resumes from its checkpoint" in requeued.log.splitlines()[-1]
    assert row(service, cancelled).finished_at is not None
    assert row(service, tired).error.endswith("on attempt 3 of 3: giving up")
    assert row(service, fresh).state == "running"  # its heartbeat is recent
    with sessions.begin() as session:  # the dead worker's next heartbeat is refused
        assert jobs.beat(session, TrainingRun, plain, "dead", 5, "") is None
        assert jobs.beat(session, TrainingRun, fresh, "dead", 5, "") is False


def test_a_run_trains_through_a_worker_and_becomes_a_policy(service):
    settings, sessions, dataset_id = service
    ident = submit(service, eval_days=1, name="spring rem")
    assert Worker(settings, worker_id="w-1").run(exit_when_idle=True) == 1
    run = row(service, ident)
    assert (run.state, run.step, run.attempts, run.error) == ("succeeded", 20, 1, None)
    out = settings.resolve(run.run_dir)
    assert out == settings.runs_dir / ident
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    # two train lines, the final evaluation, the value check
    assert [(r["kind"], r["step"]) for r in records] == [
        ("train", 10),
        ("train", 20),
        ("eval", 20),
        ("value_check", 20),
    ]
    with sessions() as session:
        policy = session.scalars(select(Policy)).one()
    assert policy.id == run.result["policy_id"] and policy.training_run_id == ident
    assert (policy.name, policy.algo, policy.reward, policy.replay) == (
        "spring rem",
        "rem",
        "pi1",
        "uniform",
    )
    assert (policy.steps, policy.seed, policy.dataset_id) == (20, 0, dataset_id)
    assert policy.sha256 == file_sha256(out / "policy.pt") == run.result["policy_sha256"]
    assert policy.size_bytes == (out / "policy.pt").stat().st_size
    assert policy.dataset_sha256 == crud.get_dataset(sessions(), dataset_id).sha256
    assert policy.evaluation["days"] == 1 and policy.evaluation["energy_kwh"] > 0
    assert policy.training["loss"] >= 0 and policy.problem["episode_steps"] == 1440
    assert run.result["steps"] == 20 and run.result["eval"]["days"] == 1
    log = run.log.splitlines()
    assert "claimed by worker w-1 (attempt 1)" in log[1]
    assert any("train at update 10: loss" in line for line in log)
    assert log[-1].endswith(f"succeeded: policy {policy.id} (runs/{ident}/policy.pt)")


def test_a_run_whose_worker_died_resumes_from_its_checkpoint(service, tmp_path):
    settings, sessions, _ = service
    ident = submit(service, replay="per", steps=40, checkpoint_every=20)
    with sessions.begin() as session:
        assert jobs.claim_next(session, TrainingRun, "dead") == ident
    run = row(service, ident)
    data_dir = settings.resolve(run.dataset.path)

    def die_at_25(step, figures):  # the first worker trains to update 25, then dies
        if step == 25:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(data_dir, settings.resolve(run.run_dir), train_config(run), progress=die_at_25)
    make_stale(service, ident, 30.0)
    assert Worker(settings, worker_id="w-2").run_once() == ident
    run = row(service, ident)
    assert (run.state, run.step, run.attempts, run.worker_id) == ("succeeded", 40, 2, "w-2")
    log = run.log
    assert "requeued: worker dead silent for 3" in log
    assert "claimed by worker w-2 (attempt 2)" in log
    assert "resuming from checkpoint at update 20" in log
    whole = tmp_path / "whole"
    train(data_dir, whole, train_config(run))  # the same run, unbroken
    out = settings.resolve(run.run_dir)
    resumed = torch.load(out / "policy.pt", weights_only=True)["weights"]
    for key, tensor in torch.load(whole / "policy.pt", weights_only=True)["weights"].items():
        assert torch.equal(tensor, resumed[key]), key
    assert (out / "metrics.jsonl").read_text() == (whole / "metrics.jsonl").read_text()


def start_worker(settings, name):
    worker = Worker(settings, worker_id=name)
    thread = threading.Thread(target=worker.run, daemon=True)
    thread.start()
    return worker, thread


def test_cancel_stops_a_running_run_within_seconds(service):
    settings, sessions, _ = service
    ident = submit(service, steps=1_000_000, checkpoint_every=1_000_000)
    worker, thread = start_worker(settings, "w-cancel")
    wait_for(lambda: row(service, ident).step >= 5)
    with sessions.begin() as session:
        asked = crud.cancel_training_run(session, ident)
    assert (asked.state, asked.cancel_requested) == ("running", True)
    run = wait_for(lambda: (r := row(service, ident)).state == "cancelled" and r)
    assert 5 <= run.step < 1_000_000 and run.finished_at is not None and run.result is None
    assert f"cancelled at update {run.step}" in run.log.splitlines()[-1]
    assert thread.is_alive()  # the worker goes on with the next run
    worker.stop.set()
    thread.join()
    with sessions() as session:
        assert session.scalars(select(Policy)).all() == []
        with pytest.raises(ConflictError, match="is cancelled: only a queued or running run"):
            crud.cancel_training_run(session, ident)
        with pytest.raises(NotFoundError, match="training run 'nope' not found"):
            crud.cancel_training_run(session, "nope")


def test_a_queued_run_cancelled_is_never_claimed(service):
    settings, sessions, _ = service
    ident = submit(service)
    with sessions.begin() as session:
        run = crud.cancel_training_run(session, ident)
    assert (run.state, run.cancel_requested) == ("cancelled", False)
    assert run.log.splitlines()[-1].endswith("cancelled before it started")
    assert Worker(settings).run(exit_when_idle=True) == 0


def test_a_stopping_worker_puts_its_run_back_in_the_queue(service):
    settings = service[0]
    ident = submit(service, steps=1_000_000, checkpoint_every=1_000_000)
    worker, thread = start_worker(settings, "w-stop")
    wait_for(lambda: row(service, ident).step >= 5)
    worker.stop.set()
    thread.join()
    run = row(service, ident)
    assert (run.state, run.worker_id, run.attempts) == ("queued", None, 1)
    assert 5 <= run.step < 1_000_000
    assert run.log.splitlines()[-1].endswith(
        f"released at update {run.step}: worker w-stop is stopping"
    )


def test_a_run_on_a_data_set_changed_on_disk_fails(service, tmp_path, shared_set):
    """Changed after the run was queued: the worker finds it (a submission after the
    change is refused at once, naming dataset_id)."""
    settings, sessions, _ = service
    changed = copy_dataset(shared_set, tmp_path / "changed")
    with sessions.begin() as session:
        from app.datasets import register_dataset

        dataset_id = register_dataset(session, settings, changed).id
    ident = submit((settings, sessions, dataset_id))
    frame = changed.frame.copy()
    frame.loc[0, "tank_level_m"] += 0.01
    write_dataset(changed.path, frame, {"source": "edited"}, ("NOP", "NP1", "NP2", "NP3", "NP4"),
                  10.0, overwrite=True)  # fmt: skip
    with pytest.raises(FieldError, match="changed since it was registered") as refused:
        submit((settings, sessions, dataset_id))
    assert refused.value.field == "dataset_id"
    assert Worker(settings).run(exit_when_idle=True) == 1
    run = row(service, ident)
    assert run.state == "failed" and "changed since it was registered" in run.error
    assert run.log.splitlines()[-1].endswith(run.error)
    # what a read key sees holds no absolute path of the server
    assert str(tmp_path) not in run.error and str(tmp_path) not in run.log
    assert str(settings.data_dir.resolve()) not in run.log
    assert "at …/changed changed since" in run.error


def test_the_worker_command_takes_the_queued_runs(service, monkeypatch, capsys):
    settings = service[0]
    ident = submit(service, steps=5, checkpoint_every=5, log_every=5)
    monkeypatch.setenv("PUMPSCHED_DATABASE_URL", settings.database_url)
    monkeypatch.setenv("PUMPSCHED_DATA_DIR", str(settings.data_dir))
    monkeypatch.setattr("app.worker.install_stop_signals", lambda stop: None)  # keep pytest's
    assert _main(["worker", "--exit-when-idle"]) == 0
    err = capsys.readouterr().err
    assert ": started" in err and "stopped after 1 run(s)" in err
    assert row(service, ident).state == "succeeded"
