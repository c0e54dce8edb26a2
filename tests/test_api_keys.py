"""API-key management: ``/v1/api-keys`` (admin only) and ``pumpsched apikey list|revoke``.

A key is shown once, when created; a revoked key is refused (401) by every route at once;
the last active admin key cannot be revoked."""

import hashlib
import hmac
import json
import re
import threading
from datetime import UTC, datetime

import pytest
from service_support import api_for, settings_for
from sqlalchemy import select

from app import crud
from app.cli import main
from app.db import make_engine, make_sessionmaker
from app.errors import ConflictError
from app.models import ApiKey
from app.security import SHOWN_CHARACTERS
from app.settings import Settings

pytest_plugins = ["service_fixtures"]

ITEM_FIELDS = {"id", "name", "role", "shown", "created_at", "revoked_at"}
INVALID = "invalid or revoked API key in the Authorization header"
ROUTES = [
    ("GET", "/v1/api-keys"),
    ("POST", "/v1/api-keys"),
    ("POST", "/v1/api-keys/1/revoke"),
]


@pytest.fixture
def api(tmp_path, database_url):
    """The application with a key of each role: ids 1 (read), 2 (operate), 3 (admin)."""
    with api_for(settings_for(tmp_path, database_url)) as api:
        yield api


def bearer(key):
    return {"Authorization": f"Bearer {key}"}


def errors_of(response, status=422):
    assert response.status_code == status, response.text
    return [(tuple(e["loc"]), e["msg"]) for e in response.json()["detail"]]


def when(text):
    """A time stamp of an answer, aware UTC."""
    moment = datetime.fromisoformat(text)
    assert moment.utcoffset().total_seconds() == 0, text
    return moment


def last_admin(ident):
    return (
        f"API key {ident} is the last active admin key: revoking it would leave nobody able "
        "to manage keys, training and data sets; create another admin key first "
        "(POST /v1/api-keys or pumpsched apikey create --role admin)"
    )


def revoked_already(ident, revoked_at):
    return (
        f"API key {ident} was revoked already, at {revoked_at:%Y-%m-%d %H:%M:%S} UTC; "
        "a revoked key stays revoked"
    )


def test_a_key_is_created_listed_without_its_secret_used_and_revoked(api):
    before = datetime.now(UTC)
    created = api.post("/v1/api-keys", json={"role": "operate", "name": "scada gateway"})
    assert created.status_code == 201, created.text
    assert created.headers["cache-control"] == "no-store"
    new = created.json()
    key = new.pop("key")
    assert set(new) == ITEM_FIELDS
    assert (new["id"], new["name"], new["role"], new["revoked_at"]) == (
        4, "scada gateway", "operate", None,
    )  # fmt: skip
    assert key.startswith("psk_") and len(key) == 47
    assert new["shown"] == key[:SHOWN_CHARACTERS] and len(new["shown"]) == 10
    assert before <= when(new["created_at"]) <= datetime.now(UTC)

    listing = api.get("/v1/api-keys", "admin")
    assert listing.status_code == 200
    page = listing.json()
    assert page["total"] == 4 and page["items"][0] == new
    assert [item["id"] for item in page["items"]] == [4, 3, 2, 1]  # newest first
    assert [(item["role"], item["name"]) for item in page["items"][1:]] == [
        ("admin", "test admin"), ("operate", "test operate"), ("read", "test read"),
    ]  # fmt: skip
    assert all(set(item) == ITEM_FIELDS for item in page["items"])
    assert key not in listing.text and key[SHOWN_CHARACTERS:] not in listing.text
    engine = make_engine(api.settings.database_url)
    with make_sessionmaker(engine)() as session:
        stored = crud.find_api_key(session, key, api.settings.api_key_secret())
        assert stored is not None and stored.key_hash not in listing.text
    engine.dispose()
    paged = api.get("/v1/api-keys", "admin", params={"limit": 2, "offset": 1}).json()
    assert paged == {"items": page["items"][1:3], "total": 4}
    assert errors_of(api.get("/v1/api-keys", "admin", params={"limit": 0})) == [
        (("query", "limit"), "Input should be greater than or equal to 1")
    ]

    # the new key works at once, as what its role allows
    assert api.client.get("/v1/policies", headers=bearer(key)).status_code == 200
    refused = api.client.get("/v1/api-keys", headers=bearer(key))
    assert refused.status_code == 403 and refused.json() == {
        "detail": "GET /v1/api-keys needs an API key of role admin; this key has role operate"
    }

    revoked = api.post("/v1/api-keys/4/revoke")
    assert revoked.status_code == 200, revoked.text
    item = revoked.json()
    assert {k: v for k, v in item.items() if k != "revoked_at"} == {
        k: v for k, v in new.items() if k != "revoked_at"
    }
    revoked_at = when(item["revoked_at"])
    assert when(new["created_at"]) <= revoked_at <= datetime.now(UTC)
    assert api.get("/v1/api-keys", "admin").json()["items"][0] == item

    # refused at once
    answer = api.client.get("/v1/policies", headers=bearer(key))
    assert answer.status_code == 401 and answer.json() == {"detail": INVALID}
    assert answer.headers["www-authenticate"] == "Bearer"

    again = api.post("/v1/api-keys/4/revoke")
    assert again.status_code == 409
    assert again.json() == {"detail": revoked_already(4, revoked_at)}
    assert api.get("/v1/api-keys", "admin").json()["items"][0] == item  # time unchanged

    unknown = api.post("/v1/api-keys/999/revoke")
    assert unknown.status_code == 404 and unknown.json() == {"detail": "API key 999 not found"}
    assert api.get("/v1/api-keys", "admin").json()["total"] == 4


def test_a_revoked_key_is_refused_by_every_route(api):
    created = api.post("/v1/api-keys", json={"role": "admin", "name": "leaked"}).json()
    key = created["key"]
    assert api.client.get("/v1/datasets", headers=bearer(key)).status_code == 200
    assert api.post(f"/v1/api-keys/{created['id']}/revoke").status_code == 200
    schema = api.get("/openapi.json", None).json()
    operations = [
        (method.upper(), re.sub(r"\{[a-z_]+\}", "1", path))  # any id: refused before looked up
        for path, methods in schema["paths"].items()
        if path.startswith("/v1/")
        for method in methods
    ]
    assert len(operations) >= 17 and ("POST", "/v1/api-keys/1/revoke") in operations
    for method, path in operations:
        answer = api.client.request(method, path, headers=bearer(key))
        assert answer.status_code == 401, (method, path, answer.text)
        assert answer.json() == {"detail": INVALID}, (method, path)
    for unauthenticated in ("/healthz", "/metrics"):  # need no key: unaffected
        assert api.client.get(unauthenticated, headers=bearer(key)).status_code == 200


def test_the_last_active_admin_key_cannot_be_revoked(api):
    refused = api.post("/v1/api-keys/3/revoke")
    assert refused.status_code == 409 and refused.json() == {"detail": last_admin(3)}
    assert api.get("/v1/api-keys", "admin").json()["items"][0]["revoked_at"] is None
    assert api.get("/v1/policies", "admin").status_code == 200  # still works

    second = api.post("/v1/api-keys", json={"role": "admin", "name": "second admin"}).json()
    assert second["id"] == 4
    own = api.post("/v1/api-keys/3/revoke")  # with key 3 itself: another admin remains
    assert own.status_code == 200 and own.json()["revoked_at"] is not None
    assert api.get("/v1/api-keys", "admin").status_code == 401
    as_second = bearer(second["key"])
    refused = api.client.post("/v1/api-keys/4/revoke", headers=as_second)
    assert refused.status_code == 409 and refused.json() == {"detail": last_admin(4)}
    # read and operate keys can still be revoked, the last of their role too
    assert api.client.post("/v1/api-keys/1/revoke", headers=as_second).status_code == 200
    assert api.client.post("/v1/api-keys/2/revoke", headers=as_second).status_code == 200
    page = api.client.get("/v1/api-keys", headers=as_second).json()
    assert [(item["id"], item["revoked_at"] is None) for item in page["items"]] == [
        (4, True), (3, False), (2, False), (1, False),
    ]  # fmt: skip


def test_two_admins_revoking_each_other_at_once_leave_one(database_url):
    engine = make_engine(database_url)
    sessions = make_sessionmaker(engine)
    with sessions.begin() as session:
        first = crud.create_api_key(session, "admin", "first", secret=b"s" * 32)[0].id
        second = crud.create_api_key(session, "admin", "second", secret=b"s" * 32)[0].id
    outcome = {}

    def revoke_second():
        try:
            with sessions.begin() as other:
                crud.revoke_api_key(other, second)
            outcome["second"] = "revoked"
        except ConflictError as exc:
            outcome["second"] = str(exc)

    with sessions.begin() as session:
        crud.revoke_api_key(session, first)  # not committed yet: the other waits for it
        thread = threading.Thread(target=revoke_second)
        thread.start()
        thread.join(0.5)
        assert thread.is_alive()  # blocked on the lock (SQLite: on BEGIN IMMEDIATE)
    thread.join(10)
    assert outcome == {"second": last_admin(second)}
    with sessions() as session:
        assert crud.count_api_keys(session) == 1
        assert session.get(ApiKey, second).revoked_at is None
    engine.dispose()


@pytest.mark.parametrize(("method", "path"), ROUTES)
def test_the_key_routes_need_an_admin_key(api, method, path):
    body = {"json": {"role": "read", "name": "x"}} if path == "/v1/api-keys" else {}
    answer = api.client.request(method, path, **body)
    assert answer.status_code == 401 and answer.json() == {
        "detail": "missing API key: send the header 'Authorization: Bearer <key>'"
    }
    answer = api.client.request(method, path, headers=bearer("psk_not-a-key"), **body)
    assert answer.status_code == 401 and answer.json() == {"detail": INVALID}
    for low in ("read", "operate"):
        answer = api.client.request(method, path, headers=api.headers[low], **body)
        assert answer.status_code == 403
        assert answer.json() == {
            "detail": f"{method} {path} needs an API key of role admin; this key has role {low}"
        }
    assert api.get("/v1/api-keys", "admin").json()["total"] == 3  # nothing created
    assert all(
        item["revoked_at"] is None for item in api.get("/v1/api-keys", "admin").json()["items"]
    )


CHOICES = "expected one of read, operate, admin"
CONTROL = "String should match pattern '^[^\\x00-\\x1f\\x7f]*$'"
NOT_AN_INTEGER = "Input should be a valid integer, unable to parse string as an integer"
BAD_KEYS = [
    ({"role": "root"}, ("body", "role"), f"Value error, role 'root': {CHOICES}"),
    ({"role": "Admin"}, ("body", "role"), f"Value error, role 'Admin': {CHOICES}"),
    ({"role": 3}, ("body", "role"), "Input should be a valid string"),
    ({"role": None}, ("body", "role"), "Input should be a valid string"),
    ({"name": ""}, ("body", "name"), "String should have at least 1 character"),
    ({"name": "x" * 101}, ("body", "name"), "String should have at most 100 characters"),
    ({"name": "two\nlines"}, ("body", "name"), CONTROL),
    ({"name": "nul\x00"}, ("body", "name"), CONTROL),
    ({"key": "psk_my-own-key-1234"}, ("body", "key"), "Extra inputs are not permitted"),
]  # fmt: skip


@pytest.mark.parametrize(("change", "loc", "message"), BAD_KEYS)
def test_a_bad_key_request_is_422_naming_the_field_and_creates_nothing(api, change, loc, message):
    body = {"role": "read", "name": "ok", **change}
    assert errors_of(api.post("/v1/api-keys", json=body)) == [(loc, message)]
    assert api.get("/v1/api-keys", "admin").json()["total"] == 3


def test_missing_fields_and_bad_ids_are_422(api):
    missing = errors_of(api.post("/v1/api-keys", json={}))
    assert missing == [(("body", "role"), "Field required"), (("body", "name"), "Field required")]
    assert errors_of(api.post("/v1/api-keys", json={"role": "read"})) == [
        (("body", "name"), "Field required")
    ]
    assert errors_of(api.post("/v1/api-keys/abc/revoke")) == [(("path", "key_id"), NOT_AN_INTEGER)]
    assert errors_of(api.post("/v1/api-keys/0/revoke")) == [
        (("path", "key_id"), "Input should be greater than or equal to 1")
    ]
    assert errors_of(api.post(f"/v1/api-keys/{2**31}/revoke")) == [
        (("path", "key_id"), "Input should be less than or equal to 2147483647")
    ]


def test_the_schema_documents_the_key_routes(api):
    schema = api.get("/openapi.json", None).json()
    assert {"/v1/api-keys", "/v1/api-keys/{key_id}/revoke"} <= set(schema["paths"])
    create = schema["paths"]["/v1/api-keys"]["post"]
    assert set(create["responses"]) == {"201", "400", "401", "403", "413", "422", "429"}
    revoke = schema["paths"]["/v1/api-keys/{key_id}/revoke"]["post"]
    assert set(revoke["responses"]) == {"200", "401", "403", "404", "409", "422", "429"}
    body = schema["components"]["schemas"]["ApiKeyCreate"]["properties"]
    assert body["role"]["enum"] == ["read", "operate", "admin"]
    assert (body["name"]["minLength"], body["name"]["maxLength"]) == (1, 100)
    listed = schema["components"]["schemas"]["ApiKeyOut"]["properties"]
    assert set(listed) == ITEM_FIELDS
    assert set(schema["components"]["schemas"]["ApiKeyCreated"]["properties"]) == {
        *ITEM_FIELDS, "key",
    }  # fmt: skip


# --------------------------------------------------------------------------- command line
@pytest.fixture
def cli(tmp_path, database_url, monkeypatch):
    """``pumpsched`` (its in-process entry point) on the test's database."""
    monkeypatch.setenv("PUMPSCHED_DATABASE_URL", database_url)
    monkeypatch.setenv("PUMPSCHED_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.delenv("PUMPSCHED_API_KEYS", raising=False)
    return main


def stored_keys(database_url):
    engine = make_engine(database_url)
    with make_sessionmaker(engine)() as session:
        rows, _ = crud.list_api_keys(session, 100, 0)
    engine.dispose()
    return {row.id: row for row in rows}


def test_apikey_list_prints_a_table_without_secrets(cli, database_url, capsys):
    assert cli(["apikey", "create", "--role", "admin", "--name", "ops"]) == 0
    admin_key = capsys.readouterr().out.strip()
    assert cli(["apikey", "create", "--role", "read", "--name", "dashboard", "--json"]) == 0
    read_key = json.loads(capsys.readouterr().out)["key"]
    rows = stored_keys(database_url)

    assert cli(["apikey", "list"]) == 0
    out, err = capsys.readouterr()
    created = {i: f"{rows[i].created_at:%Y-%m-%d %H:%M:%S}" for i in rows}
    assert out.splitlines() == [
        "id  name       role   shown       created (UTC)        revoked (UTC)",
        f" 2  dashboard  read   {read_key[:10]}  {created[2]}  -",
        f" 1  ops        admin  {admin_key[:10]}  {created[1]}  -",
    ]
    assert err == "2 API key(s), 2 active\n"
    assert admin_key[10:] not in out and read_key[10:] not in out

    assert cli(["apikey", "list", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [sorted(item) for item in listed] == [sorted(ITEM_FIELDS)] * 2
    assert [(item["id"], item["name"], item["shown"]) for item in listed] == [
        (2, "dashboard", read_key[:10]), (1, "ops", admin_key[:10]),
    ]  # fmt: skip
    assert when(listed[0]["created_at"]) == rows[2].created_at
    assert listed[0]["created_at"].endswith("Z")  # as the API writes it


def test_apikey_revoke_refuses_the_key_and_reports_bad_ids(cli, database_url, capsys, tmp_path):
    assert cli(["apikey", "create", "--role", "admin", "--name", "ops"]) == 0
    assert cli(["apikey", "create", "--role", "operate", "--name", "gateway"]) == 0
    operate_key = capsys.readouterr().out.split()[-1]

    assert cli(["apikey", "revoke", "2"]) == 0
    out, err = capsys.readouterr()
    revoked = stored_keys(database_url)[2]
    assert revoked.revoked_at is not None
    stamp = f"{revoked.revoked_at:%Y-%m-%d %H:%M:%S}"
    assert out == (
        f"API key 2 (operate, 'gateway', {operate_key[:10]}…) revoked at {stamp} UTC; the "
        "service refuses it from now on\n"
    )
    assert err == ""
    assert cli(["apikey", "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].startswith(" 2  gateway  operate") and lines[1].endswith(f"  {stamp}")
    assert lines[2].endswith("  -")

    assert cli(["apikey", "revoke", "2"]) == 2  # exit status of bad input
    assert capsys.readouterr().err == (
        f"pumpsched: error: {revoked_already(2, revoked.revoked_at)}\n"
    )
    assert cli(["apikey", "revoke", "99"]) == 2
    assert capsys.readouterr().err == "pumpsched: error: API key 99 not found\n"
    assert cli(["apikey", "revoke", "1"]) == 2
    assert capsys.readouterr().err == f"pumpsched: error: {last_admin(1)}\n"
    assert stored_keys(database_url)[1].revoked_at is None
    for bad in ("abc", "0", "-3", "1.5", "²"):
        with pytest.raises(SystemExit) as exit_info:  # argparse refuses it: exit status 2
            cli(["apikey", "revoke", bad])
        assert exit_info.value.code == 2
        assert (
            f"argument ID: {bad!r}: an API key id is a positive whole number"
            in capsys.readouterr().err
        )

    assert cli(["apikey", "create", "--role", "read", "--name", "r"]) == 0
    capsys.readouterr()
    assert cli(["apikey", "revoke", "3", "--json"]) == 0
    item = json.loads(capsys.readouterr().out)
    assert sorted(item) == sorted(ITEM_FIELDS)
    assert (item["id"], item["role"], item["name"]) == (3, "read", "r")
    assert when(item["revoked_at"]) == stored_keys(database_url)[3].revoked_at
    with api_for(settings_for(tmp_path, database_url)) as api:  # the service refuses key 2
        answer = api.client.get("/v1/policies", headers=bearer(operate_key))
        assert answer.status_code == 401 and answer.json() == {"detail": INVALID}


def test_a_revoked_bootstrap_key_stays_revoked(cli, database_url, monkeypatch, capsys, tmp_path):
    monkeypatch.setenv(
        "PUMPSCHED_API_KEYS",
        "admin:0123456789abcdefghijklmnopqrstuvXYZ,read:read-key-0123456789abcdefghijklmnop",
    )
    assert cli(["apikey", "list", "--json"]) == 0  # adds the keys
    listed = json.loads(capsys.readouterr().out)
    assert [(item["id"], item["role"], item["name"]) for item in listed] == [
        (2, "read", "PUMPSCHED_API_KEYS"), (1, "admin", "PUMPSCHED_API_KEYS"),
    ]  # fmt: skip
    assert cli(["apikey", "revoke", "2"]) == 0
    capsys.readouterr()
    assert cli(["apikey", "list", "--json"]) == 0  # the start-up keys again: not re-added
    listed = json.loads(capsys.readouterr().out)
    assert len(listed) == 2 and listed[0]["revoked_at"] is not None
    engine = make_engine(database_url)
    with make_sessionmaker(engine)() as session:
        secret = Settings(data_dir=tmp_path / "data").api_key_secret()
        assert crud.find_api_key(session, "read-key-0123456789abcdefghijklmnop", secret) is None
        assert crud.count_api_keys(session) == 1
    engine.dispose()


def test_apikey_create_checks_the_name_as_the_api_does(cli, database_url, capsys):
    for name, problem in [("x" * 101, "at most 100 characters"), ("bad\x00name", "pattern")]:
        assert cli(["apikey", "create", "--role", "read", "--name", name]) == 2
        err = capsys.readouterr().err
        assert err.startswith("pumpsched: error: --name: ") and problem in err
    assert stored_keys(database_url) == {}  # nothing written


def test_a_key_stored_by_an_earlier_version_works_and_is_rehashed(api):
    key = "psk_" + "legacy-key-" * 4
    engine = make_engine(api.settings.database_url)
    sessions = make_sessionmaker(engine)
    with sessions.begin() as session:  # as versions before the HMAC stored keys
        session.add(ApiKey(name="old", role="read", shown=key[:10],
                           key_hash=hashlib.sha256(key.encode()).hexdigest()))  # fmt: skip
    headers = {"Authorization": f"Bearer {key}"}
    for _ in range(2):  # re-hashed at the first use; found under the HMAC afterwards
        assert api.get("/v1/policies", None, headers=headers).status_code == 200
        with sessions() as session:
            stored = session.scalar(select(ApiKey).where(ApiKey.name == "old"))
        secret = api.settings.api_key_secret()
        assert stored.key_hash == hmac.new(secret, key.encode(), hashlib.sha256).hexdigest()
    engine.dispose()
    assert len(secret) == 64 and api.settings.key_secret_file.stat().st_mode & 0o777 == 0o600
