"""The one configuration of the service, read from ``PUMPSCHED_*`` environment variables.

=============================== ============================================ =================
variable                        meaning                                      default
=============================== ============================================ =================
``PUMPSCHED_DATABASE_URL``      SQLAlchemy URL; ``postgresql://…`` uses      ``sqlite:///`` +
                                psycopg 3                                    data dir +
                                                                             ``/pumpsched.db``
``PUMPSCHED_DATA_DIR``          artifacts: ``datasets/``, ``runs/``,         ``data``
                                ``uploads/``
``PUMPSCHED_API_KEYS``          keys created at start-up if absent, comma-   (none)
                                separated ``role:key`` (key ≥ 32 characters)
``PUMPSCHED_KEY_SECRET``        secret of the keys' HMAC-SHA-256 (≥ 32       data dir +
                                characters); unset: generated on the first   ``/key_secret``
                                start and kept in the data dir (mode 0600)
``PUMPSCHED_MAX_UPLOAD_BYTES``  largest SCADA upload (``POST /v1/datasets``), 128 MiB
                                bytes
``PUMPSCHED_MAX_JSON_BYTES``    largest body of every other request, bytes   1 MiB
``PUMPSCHED_READ_TIMEOUT_SECONDS`` a body that stalls this long between two  15.0
                                parts is answered 408 and the connection
                                closed
``PUMPSCHED_WORKERS``           worker processes ``serve`` embeds            1
``PUMPSCHED_HEARTBEAT_SECONDS`` seconds between a running job's writes of    1.0
                                progress and heartbeat
``PUMPSCHED_STALE_SECONDS``     a running job whose heartbeat is older is    30.0
                                requeued (its worker died)
``PUMPSCHED_POLL_SECONDS``      an idle worker looks for work this often     1.0
``PUMPSCHED_MAX_ATTEMPTS``      a job requeued this many times fails         3
``PUMPSCHED_HOST``              address ``serve`` binds                      ``127.0.0.1``
``PUMPSCHED_PORT``              port ``serve`` binds                         8000
``PUMPSCHED_RATE_LIMITS``       per role, requests/s and burst of each key:  ``read:20/200,``
                                ``role:rate/burst`` (``role:0``: unlimited);  ``operate:5/60,``
                                a key over it gets 429 with ``Retry-After``  ``admin:20/200``
``PUMPSCHED_CORS_ORIGINS``      origins a browser may call the API from,     (none: CORS off)
                                comma-separated ``https://host[:port]``
``PUMPSCHED_SHUTDOWN_SECONDS``  on SIGTERM, requests still running this long 10
                                are cancelled; ``serve`` exits 5 s later
                                even with one stuck
=============================== ============================================ =================
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Annotated

from pydantic import Field, PrivateAttr, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from app.ratelimit import DEFAULT_RATE_LIMITS, RateLimit, parse_rate_limits
from app.security import MIN_KEY_LENGTH, ROLES

__all__ = ["Settings", "normalise_database_url"]

_MIB = 1024 * 1024


def normalise_database_url(url: str) -> str:
    """``url`` with the psycopg 3 driver named for a bare ``postgresql://`` (or ``postgres://``)."""
    for prefix in ("postgresql://", "postgres://"):
        if url.startswith(prefix):
            return "postgresql+psycopg://" + url[len(prefix) :]
    return url


class Settings(BaseSettings):
    """Database, artifact directory, keys, limits and the job timings of the service."""

    model_config = SettingsConfigDict(env_prefix="PUMPSCHED_", extra="ignore")

    database_url: str = Field(
        default="",
        description="SQLAlchemy URL (empty: a SQLite file pumpsched.db in the data dir)",
    )
    data_dir: Path = Field(default=Path("data"), description="directory of the artifacts")
    api_keys: Annotated[list[tuple[str, str]], NoDecode] = Field(
        default_factory=list,
        description="keys created at start-up if absent: comma-separated role:key",
    )
    key_secret: SecretStr | None = Field(
        default=None,
        exclude=True,
        description="secret of the API keys' HMAC (default: DATA_DIR/key_secret, generated)",
    )
    max_upload_bytes: int = Field(
        default=128 * _MIB, ge=1, description="largest request body (bytes)"
    )
    max_json_bytes: int = Field(
        default=_MIB, ge=1, description="largest request body of every other route (bytes)"
    )
    read_timeout_seconds: float = Field(
        default=15.0,
        gt=0,
        le=3600,
        description="a request body that stalls this long (s) between two parts gets a 408",
    )
    workers: int = Field(default=1, ge=0, le=64, description="worker processes `serve` embeds")
    processes: int = Field(
        default=1,
        ge=1,
        le=64,
        description="HTTP server processes `serve` runs on its one port (more than 1 needs "
        "PostgreSQL)",
    )
    heartbeat_seconds: float = Field(
        default=1.0, gt=0, le=60, description="s between a running job's progress writes"
    )
    stale_seconds: float = Field(
        default=30.0, gt=0, description="a running job silent this long (s) is requeued"
    )
    poll_seconds: float = Field(default=1.0, gt=0, le=60, description="idle worker's poll (s)")
    max_attempts: int = Field(default=3, ge=1, description="claims of a job before it fails")
    host: str = Field(default="127.0.0.1", description="address `serve` binds")
    port: int = Field(default=8000, ge=0, le=65535, description="port `serve` binds")
    shutdown_seconds: int = Field(
        default=10,
        ge=0,
        le=600,
        description="on SIGTERM, requests still running this long (s) are cancelled; `serve` "
        "exits 5 s later even if one is stuck",
    )
    rate_limits: Annotated[dict[str, RateLimit], NoDecode] = Field(
        default_factory=lambda: dict(DEFAULT_RATE_LIMITS),
        description="per role, requests per second and burst of each key: comma-separated "
        "role:rate/burst (role:0: unlimited); default read:20/200, operate:5/60, admin:20/200",
    )
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="origins allowed to call the API from a browser (CORS), comma-separated, "
        "e.g. https://ops.example.org; empty (the default): CORS off",
    )
    forecaster: Path | None = Field(
        default=None,
        description="demand forecaster (pumpsched forecast train) for schedules without a "
        "forecast; default DATA_DIR/forecaster.joblib when it exists",
    )
    forecast_max_rows: int = Field(
        default=300_000,
        ge=1_000,
        le=10_000_000,
        description="training rows of a data set's demand forecaster (the jobs that register "
        "a data set train one; policies.forecast.ForecastConfig.max_rows): fewer fit faster",
    )

    _secret: bytes | None = PrivateAttr(default=None)

    @field_validator("key_secret")
    @classmethod
    def _check_key_secret(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None and len(value.get_secret_value()) < MIN_KEY_LENGTH:
            raise ValueError(f"the key secret needs at least {MIN_KEY_LENGTH} characters")
        return value

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _parse_origins(cls, value: object) -> object:
        """``"https://a.example,https://b.example"`` → the list; each a scheme://host[:port]."""
        if not isinstance(value, str):
            return value
        origins = [item.strip().rstrip("/") for item in value.split(",") if item.strip()]
        for origin in origins:
            scheme, sep, host = origin.partition("://")
            if scheme not in ("http", "https") or not sep or not host or "/" in host:
                raise ValueError(
                    f"CORS origin {origin!r}: expected scheme://host[:port], e.g. "
                    "https://ops.example.org"
                )
        return origins

    @field_validator("rate_limits", mode="before")
    @classmethod
    def _parse_rate_limits(cls, value: object) -> object:
        """``"operate:5/60,read:0"`` → the limits (the roles left out keep the defaults)."""
        if isinstance(value, str):
            return parse_rate_limits(value, ROLES)
        return value

    @field_validator("api_keys", mode="before")
    @classmethod
    def _parse_api_keys(cls, value: object) -> object:
        """``"admin:k1,read:k2"`` → ``[("admin", "k1"), ("read", "k2")]``."""
        if not isinstance(value, str):
            return value
        pairs = []
        for item in (part.strip() for part in value.split(",")):
            if not item:
                continue
            role, sep, key = item.partition(":")
            if not sep:
                raise ValueError(f"PUMPSCHED_API_KEYS item {item[:8]!r}…: expected role:key")
            pairs.append((role.strip(), key.strip()))
        return pairs

    @field_validator("api_keys")
    @classmethod
    def _check_api_keys(cls, value: list[tuple[str, str]]) -> list[tuple[str, str]]:
        for role, key in value:
            if role not in ROLES:
                raise ValueError(f"API key role {role!r}: expected one of {', '.join(ROLES)}")
            if len(key) < MIN_KEY_LENGTH:
                raise ValueError(
                    f"API key of role {role}: {len(key)} characters, at least "
                    f"{MIN_KEY_LENGTH} needed"
                )
        return value

    @model_validator(mode="after")
    def _default_database(self) -> Settings:
        if not self.database_url:
            self.database_url = f"sqlite:///{self.data_dir / 'pumpsched.db'}"
        self.database_url = normalise_database_url(self.database_url)
        return self

    @property
    def key_secret_file(self) -> Path:
        """Where the generated key secret is kept when ``PUMPSCHED_KEY_SECRET`` is unset."""
        return self.data_dir / "key_secret"

    def api_key_secret(self) -> bytes:
        """The secret of the API keys' HMAC: ``key_secret``, else the content of
        :attr:`key_secret_file`, which the first call creates (64 random hex digits, mode
        0600). Every process of a deployment must see the same secret."""
        if self._secret is not None:
            return self._secret
        if self.key_secret is not None:
            self._secret = self.key_secret.get_secret_value().encode()
            return self._secret
        path = self.key_secret_file
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            handle = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            pass
        else:
            with os.fdopen(handle, "w") as out:
                out.write(secrets.token_hex(32) + "\n")
        text = path.read_text().strip()
        if len(text) < MIN_KEY_LENGTH:
            raise ValueError(f"key secret {path}: shorter than {MIN_KEY_LENGTH} characters")
        self._secret = text.encode()
        return self._secret

    @property
    def forecaster_file(self) -> Path:
        """The demand forecaster schedules use when a request carries no forecast:
        ``forecaster`` if set, else ``DATA_DIR/forecaster.joblib`` (used if it exists)."""
        from policies.mpc import FORECASTER_FILE

        return self.forecaster or self.data_dir / FORECASTER_FILE

    @property
    def datasets_dir(self) -> Path:
        """Where imported data sets live, one directory per data-set id."""
        return self.data_dir / "datasets"

    @property
    def runs_dir(self) -> Path:
        """Where training runs write, one directory per run id."""
        return self.data_dir / "runs"

    @property
    def uploads_dir(self) -> Path:
        """Scratch space of uploads being imported (emptied after each)."""
        return self.data_dir / "uploads"

    def stored_path(self, path: Path) -> str:
        """``path`` as the database keeps it: relative to the data dir when inside it."""
        try:
            return str(path.resolve().relative_to(self.data_dir.resolve()))
        except ValueError:
            return str(path.resolve())

    def resolve(self, stored: str) -> Path:
        """The file or directory of a path the database keeps (see :meth:`stored_path`)."""
        path = Path(stored)
        return path if path.is_absolute() else self.data_dir / path
