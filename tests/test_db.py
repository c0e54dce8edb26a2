"""The service database on SQLite and PostgreSQL: migrations match the models, time stamps
are UTC, keys are stored hashed, settings, and the API on each database."""

import hashlib
import hmac
import json
import os
from datetime import UTC, datetime, timedelta, timezone

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from pydantic import ValidationError
from service_support import PG_ENV, add_dataset, api_for, pg_schema, settings_for
from sqlalchemy import inspect, select
from sqlalchemy.exc import StatementError

from app import crud
from app.db import alembic_config, current_revision, head_revision, make_engine, make_sessionmaker
from app.models import ApiKey, Base
from app.service_cli import _main, admin_key_for_serve, prepare_database, settings_from_env
from app.settings import Settings
from simulator.errors import InputError

pytest_plugins = ["service_fixtures"]


@pytest.fixture(params=["sqlite", "postgresql"])
def empty_url(request, tmp_path):
    """A database without any table."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'fresh.db'}"
        return
    url = os.environ.get(PG_ENV)
    if not url:
        pytest.skip(f"{PG_ENV} is not set: the PostgreSQL persistence tests need a server")
    with pg_schema(url) as scoped:
        yield scoped


#: The key secret of the tests that use app.crud directly.
SECRET = b"test-secret-" * 3
#: Keys as PUMPSCHED_API_KEYS gives them (at least 32 characters).
KEY = "0123456789abcdefghijklmnopqrstuvXYZ"
OTHER_KEY = "abcdefghijklmnopqrstuvwxyz0123456789"


def tables(engine):
    return set(inspect(engine).get_table_names())


def test_migrations_build_the_models_tables_and_go_back(empty_url, monkeypatch, capsys):
    engine = make_engine(empty_url)
    assert current_revision(engine) is None and tables(engine) == set()
    monkeypatch.setenv("PUMPSCHED_DATABASE_URL", empty_url)
    assert _main(["db", "upgrade"]) == 0
    assert capsys.readouterr().out.strip().endswith("at revision 0002")
    assert head_revision() == "0002" and current_revision(engine) == "0002"
    assert tables(engine) == set(Base.metadata.tables) | {"alembic_version"}
    with engine.connect() as connection:  # the migration and the models agree
        assert compare_metadata(MigrationContext.configure(connection), Base.metadata) == []
    assert _main(["db", "upgrade"]) == 0  # a second upgrade changes nothing
    config = alembic_config(engine)
    command.downgrade(config, "base")
    assert tables(engine) == {"alembic_version"} and current_revision(engine) is None
    command.upgrade(config, "head")
    assert current_revision(engine) == "0002"
    engine.dispose()


def test_time_stamps_are_aware_utc(database_url):
    engine = make_engine(database_url)
    sessions = make_sessionmaker(engine)
    plus_two = timezone(timedelta(hours=2))
    with sessions.begin() as session:
        key, _ = crud.create_api_key(session, "read", secret=SECRET)
        key.created_at = datetime(2026, 6, 1, 12, 30, 15, 250_000, tzinfo=plus_two)
    with sessions() as session:
        stored = session.scalar(select(ApiKey.created_at))
    assert stored == datetime(2026, 6, 1, 10, 30, 15, 250_000, tzinfo=UTC)
    assert stored.utcoffset() == timedelta(0)
    with sessions() as session, pytest.raises(StatementError, match="timezone-aware"):
        session.add(
            ApiKey(role="read", key_hash="0" * 64, shown="x", created_at=datetime(2026, 1, 1))
        )
        session.flush()
    engine.dispose()


def test_api_keys_are_stored_hashed(database_url):
    engine = make_engine(database_url)
    sessions = make_sessionmaker(engine)
    with sessions.begin() as session:
        row, key = crud.create_api_key(session, "operate", "plant", secret=SECRET)
        assert crud.add_api_key(session, "admin", key, secret=SECRET) is None  # the same key twice
    assert key.startswith("psk_") and len(key) == 47
    with sessions.begin() as session:
        stored = session.get(ApiKey, row.id)
        assert stored.key_hash == hmac.new(SECRET, key.encode(), hashlib.sha256).hexdigest()
        assert stored.key_hash != hashlib.sha256(key.encode()).hexdigest()
        assert stored.shown == key[:10] and key not in (stored.key_hash, stored.name)
        assert crud.find_api_key(session, key, SECRET).role == "operate"
        assert crud.find_api_key(session, key + "x", SECRET) is None
        assert crud.find_api_key(session, key, b"another secret" * 3) is None
        assert crud.count_api_keys(session) == 1
        stored.revoked_at = datetime.now(UTC)
    with sessions() as session:
        assert crud.find_api_key(session, key, SECRET) is None
        assert crud.count_api_keys(session) == 0
    engine.dispose()


def test_apikey_create_prints_a_new_key_once(tmp_path, monkeypatch, capsys):
    url = f"sqlite:///{tmp_path / 'keys.db'}"
    monkeypatch.setenv("PUMPSCHED_DATABASE_URL", url)
    monkeypatch.setenv("PUMPSCHED_DATA_DIR", str(tmp_path / "data"))
    assert _main(["apikey", "create", "--role", "admin", "--name", "ops"]) == 0
    out, err = capsys.readouterr()
    key = out.strip()
    assert key.startswith("psk_") and "created; it is shown only now" in err
    assert _main(["apikey", "create", "--role", "read", "--json"]) == 0
    created = json.loads(capsys.readouterr().out)
    assert created["role"] == "read" and created["key"].startswith("psk_")
    engine = make_engine(url)
    secret = Settings(data_dir=tmp_path / "data").api_key_secret()
    assert (tmp_path / "data" / "key_secret").stat().st_mode & 0o777 == 0o600
    with make_sessionmaker(engine)() as session:
        assert crud.find_api_key(session, key, secret).name == "ops"
        assert crud.find_api_key(session, created["key"], secret).id == created["id"]
    engine.dispose()
    with pytest.raises(SystemExit) as exit_info:  # argparse refuses an unknown role
        _main(["apikey", "create", "--role", "root"])
    assert exit_info.value.code == 2
    assert "invalid choice: 'root'" in capsys.readouterr().err


def test_serve_prints_an_admin_key_on_the_first_start_or_when_asked(database_url):
    engine = make_engine(database_url)
    sessions = make_sessionmaker(engine)
    with sessions.begin() as session:
        first = admin_key_for_serve(session, asked=False, secret=SECRET)
    assert first is not None and first[0].role == "admin" and first[0].name == "serve"
    with sessions.begin() as session:
        assert admin_key_for_serve(session, asked=False, secret=SECRET) is None  # the next starts
        again = admin_key_for_serve(session, asked=True, secret=SECRET)  # --print-admin-key
    assert again is not None and again[1] != first[1]
    with sessions() as session:
        assert crud.count_api_keys(session) == 2
    engine.dispose()


def test_settings_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("PUMPSCHED_DATA_DIR", str(tmp_path / "store"))
    monkeypatch.setenv(
        "PUMPSCHED_API_KEYS",
        f"admin:{KEY}, read:{OTHER_KEY},",
    )
    monkeypatch.setenv("PUMPSCHED_WORKERS", "3")
    settings = Settings()
    assert settings.database_url == f"sqlite:///{tmp_path / 'store' / 'pumpsched.db'}"
    assert settings.api_keys == [
        ("admin", "0123456789abcdefghijklmnopqrstuvXYZ"),
        ("read", "abcdefghijklmnopqrstuvwxyz0123456789"),
    ]
    assert (settings.workers, settings.host, settings.port) == (3, "127.0.0.1", 8000)
    assert settings.max_upload_bytes == 128 * 1024 * 1024
    assert settings.datasets_dir == tmp_path / "store" / "datasets"
    pg = Settings(database_url="postgresql://postgres@127.0.0.1:5432/test")
    assert pg.database_url == "postgresql+psycopg://postgres@127.0.0.1:5432/test"
    monkeypatch.setenv("PUMPSCHED_API_KEYS", f"root:{KEY}")
    with pytest.raises(ValidationError, match="API key role 'root': expected one of read"):
        Settings()
    monkeypatch.setenv("PUMPSCHED_API_KEYS", "admin:short")
    with pytest.raises(ValidationError, match="5 characters, at least 32 needed"):
        Settings()
    monkeypatch.setenv("PUMPSCHED_API_KEYS", "admin:0123456789abcdefXYZ")  # 19: too short now
    with pytest.raises(ValidationError, match="19 characters, at least 32 needed"):
        Settings()
    monkeypatch.delenv("PUMPSCHED_API_KEYS")
    with pytest.raises(InputError, match="settings: PUMPSCHED_WORKERS: Input should be greater"):
        settings_from_env(workers=-1)


def test_bootstrap_keys_and_an_unreachable_database(tmp_path):
    settings = settings_for(
        tmp_path,
        f"sqlite:///{tmp_path / 'boot.db'}",
        api_keys=f"admin:{KEY}",
    )
    for _ in range(2):  # at every start; added once
        engine = prepare_database(settings)
        with make_sessionmaker(engine)() as session:
            found = crud.find_api_key(
                session, "0123456789abcdefghijklmnopqrstuvXYZ", settings.api_key_secret()
            )
            assert found is not None and found.role == "admin"
            assert crud.count_api_keys(session) == 1
        engine.dispose()
    away = settings_for(tmp_path, "postgresql://nobody@127.0.0.1:1/none")
    with pytest.raises(InputError, match=r"database postgresql\+psycopg://nobody@127.0.0.1:1/none"):
        prepare_database(away)


def test_the_api_on_each_database(database_url, tmp_path, train_set):
    settings = settings_for(tmp_path, database_url)
    dataset_id = add_dataset(settings, train_set, "spring")
    with api_for(settings) as api:
        assert api.get("/healthz", None).json() == {
            "status": "ok", "database": "ok", "revision": "0002"
        }  # fmt: skip
        sets = api.get("/v1/datasets").json()
        assert sets["total"] == 1 and sets["items"][0]["days_per_split"] == {
            "train": 21, "eval": 7, "test": 0
        }  # fmt: skip
        body = {"dataset_id": dataset_id, "algo": "bcq", "steps": 50, "eval_days": 2}
        created = api.post("/v1/training-runs", json=body)
        assert created.status_code == 202, created.text
        run = created.json()
        assert run["state"] == "queued" and run["progress"] == {
            "step": 0, "steps": 50, "fraction": 0.0
        }  # fmt: skip
        listed = api.get("/v1/training-runs", params={"state": "queued"}).json()
        assert [item["id"] for item in listed["items"]] == [run["id"]]
        cancelled = api.post(f"/v1/training-runs/{run['id']}/cancel").json()
        assert cancelled["state"] == "cancelled" and cancelled["finished_at"] is not None
        assert api.get("/v1/training-runs", params={"state": "queued"}).json()["total"] == 0
