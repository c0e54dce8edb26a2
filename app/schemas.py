"""What the API reads and answers (pydantic), apart from the tables of :mod:`app.models`.

Units are in the field names or descriptions (SI, as in the simulator); every bound is a
validation rule, so a bad value is a 422 naming the field, never a 500. The request
models validate strictly (:data:`REQUEST_CONFIG`): a number is a JSON number, not
``true`` nor ``"5"`` (an integer is a number where a float is asked for); a label has no
control characters.
"""

from __future__ import annotations

from dataclasses import fields
from datetime import datetime
from typing import Any, Generic, Literal, TypeVar, get_args

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from app.models import JOB_STATES, ApiKey, DataSet, DataSetJob, Policy, TrainingRun
from app.security import ROLES
from policies.evaluation import is_safe
from policies.replay import REPLAYS
from policies.training import TRAIN_ALGORITHMS, TrainConfig
from simulator.errors import InputError
from simulator.generate import GenerateConfig
from simulator.scada import ImportConfig
from simulator.schedule import parse_timestamp
from simulator.transitions import ALL_REWARD_KINDS

__all__ = [
    "MAX_GENERATE_DAYS",
    "MAX_GENERATE_YEARS",
    "MAX_KEY_NAME",
    "MAX_PAGE",
    "MAX_STEPS",
    "NO_CONTROL",
    "OPTION_FIELDS",
    "REQUEST_CONFIG",
    "RUN_FIELDS",
    "ApiKeyCreate",
    "ApiKeyCreated",
    "ApiKeyOut",
    "ArtifactOut",
    "DataSetGenerate",
    "DataSetJobOut",
    "DataSetOut",
    "ErrorOut",
    "ForecasterOut",
    "HealthOut",
    "ImportSummary",
    "JobState",
    "Page",
    "PolicyDetail",
    "PolicyOut",
    "ProgressOut",
    "TrainingRunCreate",
    "TrainingRunOut",
]

#: Most gradient updates of one training run (about a day of CPU at 1 ms/update).
MAX_STEPS = 10_000_000
#: Most items of one page of a listing.
MAX_PAGE = 500
_MAX_SEED = 2**31 - 1
#: The TrainConfig fields a training run has as fields (and table columns) of its own.
RUN_FIELDS = (
    "algo", "reward", "replay", "steps", "seed", "checkpoint_every", "log_every",
    "eval_every", "eval_days",
)  # fmt: skip
#: The other TrainConfig fields: the algorithms' options, given in ``options``.
OPTION_FIELDS: tuple[str, ...] = tuple(
    f.name for f in fields(TrainConfig) if f.name not in RUN_FIELDS
)

#: The configuration of the request models: no field but theirs, and strict types (lax
#: pydantic reads ``true`` as 1 and ``"5"`` as 5: ``days: true`` generated one day).
REQUEST_CONFIG = ConfigDict(extra="forbid", strict=True)

JobState = Literal["queued", "running", "succeeded", "failed", "cancelled"]
assert set(get_args(JobState)) == set(JOB_STATES), "JobState and JOB_STATES differ"

T = TypeVar("T")


def _choice(field: str, value: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"{field} {value!r}: expected one of {', '.join(choices)}")
    return value


class ErrorOut(BaseModel):
    """An error that is not a validation error (401, 403, 404, 409, 413)."""

    detail: str = Field(description="what is wrong, naming the field or resource")


class Page(BaseModel, Generic[T]):
    """One page of a listing, newest first."""

    items: list[T]
    total: int = Field(description="items in the whole listing")


class HealthOut(BaseModel):
    """``GET /healthz``: the service and its database."""

    status: Literal["ok", "unavailable"]
    database: str = Field(description="'ok', or what is wrong with the database")
    revision: str | None = Field(description="migration revision of the database")


# --------------------------------------------------------------------------- data sets
class ImportSummary(BaseModel):
    """What the SCADA import read, repaired and derived (empty for other sources)."""

    repair: bool = False
    rows_read: int = 0
    rows_dropped: int = 0
    minutes_interpolated: int = 0
    minutes_bridged: int = 0
    problem_counts: dict[str, int] = Field(default_factory=dict)
    problems: list[str] = Field(
        default_factory=list, description="problems found (repaired), each naming its line"
    )
    derived: list[str] = Field(default_factory=list, description="columns made by the import")


ForecasterState = Literal[
    "ready", "queued", "running", "failed", "cancelled", "missing", "unavailable"
]


class ForecasterOut(BaseModel):
    """The data set's demand forecaster, which ``mpc`` (without ``:perfect``) plans on."""

    state: ForecasterState = Field(
        description="ready (trained: mpc may run on the set); queued or running (its job, "
        "job_id, trains it); failed or cancelled (that job's end; error says why); missing "
        "(never trained: POST /v1/datasets/{id}/forecaster); unavailable (too few training "
        "days to learn from)"
    )
    job_id: str | None = Field(description="the data-set job that trains or trained it")
    progress: ProgressOut | None = Field(description="that job's progress")
    error: str | None = Field(description="why that job failed")
    detail: str = Field(description="the state in words, with what to do next")


class DataSetOut(BaseModel):
    """An operation data set (1 row per step: level m, demand m³/h, pump, energy kWh …)."""

    id: str
    name: str
    source: str = Field(description="imported (SCADA upload), generated …")
    origin: str | None = Field(description="file name of the uploaded log")
    origin_sha256: str | None = Field(description="SHA-256 of the uploaded log")
    sha256: str = Field(description="SHA-256 of the data set's operation.parquet")
    rows: int
    step_seconds: int = Field(description="step Δt (s)")
    first_timestamp: str = Field(description="first step, plant standard time (ISO 8601)")
    last_timestamp: str = Field(description="last step, plant standard time (ISO 8601)")
    rows_per_split: dict[str, int]
    days_per_split: dict[str, int] = Field(
        description="complete operating days per split (train, eval, test)"
    )
    import_report: ImportSummary
    forecaster: ForecasterOut
    created_at: datetime

    @classmethod
    def of(cls, row: DataSet, forecaster: ForecasterOut) -> DataSetOut:
        """The answer for a data-set row and the state of its forecaster."""
        return cls(
            id=row.id, name=row.name, source=row.source, origin=row.origin,
            origin_sha256=row.origin_sha256, sha256=row.sha256, rows=row.rows,
            step_seconds=row.step_seconds, first_timestamp=row.first_timestamp,
            last_timestamp=row.last_timestamp, rows_per_split=row.rows_per_split,
            days_per_split=row.days_per_split,
            import_report=ImportSummary.model_validate(row.import_report),
            forecaster=forecaster, created_at=row.created_at,
        )  # fmt: skip


#: Longest generated data set (years; 5 years take about a minute to generate).
MAX_GENERATE_YEARS = 5
#: Longest generated data set given in days.
MAX_GENERATE_DAYS = 5 * 366
#: A label's pattern: no control character (C0, DEL), so that it stays one line of text.
NO_CONTROL = r"^[^\x00-\x1f\x7f]*$"
_START_YEARS = (1970, 2199)


class DataSetGenerate(BaseModel):
    """``POST /v1/datasets/generate``: what ``pumpsched data generate`` makes, as a job."""

    model_config = REQUEST_CONFIG

    years: int | None = Field(
        default=None, ge=1, le=MAX_GENERATE_YEARS,
        description="length in years (365 days, +1 per leap day): year 1 is the train split, "
        "2 eval, 3 and later test; default 3 unless days is given",
        examples=[3],
    )  # fmt: skip
    days: int | None = Field(
        default=None, ge=1, le=MAX_GENERATE_DAYS,
        description="length in days instead of years (not both); a forecaster needs at least "
        "8 days of the train split",
    )  # fmt: skip
    seed: int = Field(
        default=0, ge=0, le=_MAX_SEED,
        description="seed of the demand, the operators' variability and the sensor noise",
    )  # fmt: skip
    start: str = Field(
        default=GenerateConfig.start, min_length=1, max_length=64,
        description="first day, ISO 8601 (2019-01-01, 2019-01-01T00:00); plant standard time, "
        "an offset (Z, +02:00) is converted to it; the set starts at that day's 00:00",
        examples=["2019-01-01"],
    )  # fmt: skip
    initial_level_m: float = Field(
        default=GenerateConfig.initial_level_m, ge=0, le=10, allow_inf_nan=False,
        description="tank level at the start (m above the bottom)",
    )  # fmt: skip
    name: str | None = Field(
        default=None, min_length=1, max_length=200, pattern=NO_CONTROL,
        description="label (default generated-<years>y-s<seed> or generated-<days>d-s<seed>)",
    )  # fmt: skip

    @field_validator("days")
    @classmethod
    def _one_length(cls, value: int | None, info: ValidationInfo) -> int | None:
        if value is not None and info.data.get("years") is not None:
            raise ValueError("days: give years or days, not both")
        return value

    @field_validator("start")
    @classmethod
    def _start(cls, value: str) -> str:
        try:
            stamp = parse_timestamp(value, "start", ImportConfig().utc_offset_hours)
        except InputError as exc:
            raise ValueError(str(exc)) from None
        first, last = _START_YEARS
        if not first <= stamp.year <= last:
            raise ValueError(f"start {value!r}: give a day from {first} to {last}")
        return stamp.isoformat()

    def config(self) -> GenerateConfig:
        """The generator's configuration (:class:`InputError` if it refuses it)."""
        years = GenerateConfig.years if self.years is None else self.years
        return GenerateConfig(
            years=years, days=self.days, seed=self.seed, start=self.start,
            initial_level_m=self.initial_level_m,
        )  # fmt: skip

    def label(self) -> str:
        """The data set's name: ``name`` or one made from the length and the seed."""
        if self.name:
            return self.name
        if self.days is not None:
            return f"generated-{self.days}d-s{self.seed}"
        years = GenerateConfig.years if self.years is None else self.years
        return f"generated-{years}y-s{self.seed}"


# --------------------------------------------------------------------------- policies
class ArtifactOut(BaseModel):
    """A file of the service, identified by its hash."""

    sha256: str
    size_bytes: int


def evaluation_is_safe(evaluation: dict[str, Any] | None) -> bool | None:
    """A registered evaluation's verdict (:func:`policies.evaluation.is_safe`: a year's
    totals or a training run's evaluation days); None without one."""
    if not evaluation or not (
        "violating_days" in evaluation
        or {"minutes_below_safety", "minutes_overflow"} <= evaluation.keys()
    ):
        return None
    return is_safe(evaluation)


class PolicyOut(BaseModel):
    """A trained policy and where it came from."""

    id: str
    name: str
    algo: str = Field(description="learner: dqn, ddqn, rem, bcq …")
    reward: str = Field(
        description="reward it was trained on: pi1 (efficiency), pi2 (electricity), energy or "
        "cost (the objective decision problem)"
    )
    replay: str | None = Field(description="replay strategy: uniform, per")
    steps: int = Field(description="gradient updates")
    seed: int
    dataset_sha256: str = Field(description="SHA-256 of the training data set's Parquet file")
    dataset_id: str | None
    training_run_id: str | None
    artifact: ArtifactOut = Field(description="the policy.pt artifact")
    evaluation: dict[str, Any] | None = Field(
        description="last evaluation on eval-split days: energy_kwh, minutes_below_safety …"
    )
    training: dict[str, Any] | None = Field(description="last training figures: loss, q_mean")
    safe: bool | None = Field(
        description="whether the policy's own evaluation (unshielded) kept the tank's limits "
        "on every day: no minute below the safety level, none overflowing; null without an "
        "evaluation. An unsafe policy is served only behind the shield"
    )
    created_at: datetime

    @classmethod
    def fields_of(cls, row: Policy) -> dict[str, Any]:
        """The fields of this model for a policy row."""
        return {
            "id": row.id, "name": row.name, "algo": row.algo, "reward": row.reward,
            "replay": row.replay, "steps": row.steps, "seed": row.seed,
            "dataset_sha256": row.dataset_sha256, "dataset_id": row.dataset_id,
            "training_run_id": row.training_run_id,
            "artifact": ArtifactOut(sha256=row.sha256, size_bytes=row.size_bytes),
            "evaluation": row.evaluation, "training": row.training,
            "safe": evaluation_is_safe(row.evaluation), "created_at": row.created_at,
        }  # fmt: skip

    @classmethod
    def of(cls, row: Policy) -> PolicyOut:
        """The summary of a policy row."""
        return cls(**cls.fields_of(row))


class PolicyDetail(PolicyOut):
    """A policy with its full provenance: learner, problem and reward configurations."""

    learner_config: dict[str, Any] = Field(description="the learner's configuration")
    problem: dict[str, Any] = Field(description="the decision problem: stack, bounds, actions")
    rewards: dict[str, Any] = Field(description="the reward configuration it was trained on")

    @classmethod
    def of(cls, row: Policy) -> PolicyDetail:
        """The detail of a policy row."""
        return cls(
            **cls.fields_of(row),
            learner_config=row.learner_config,
            problem=row.problem,
            rewards=row.rewards,
        )


# --------------------------------------------------------------------------- training
class TrainingRunCreate(BaseModel):
    """``POST /v1/training-runs``: a :class:`policies.training.TrainConfig` on a data set."""

    model_config = REQUEST_CONFIG

    dataset_id: str = Field(
        min_length=1, max_length=64, description="data set to train on (GET /v1/datasets)"
    )
    algo: str = Field(
        description="algorithm (learner)",
        json_schema_extra={"enum": list(TRAIN_ALGORITHMS)},
        examples=["rem"],
    )
    reward: str = Field(
        default=TrainConfig.reward,
        description="pi1 (efficiency) or pi2 (electricity), the paper's; energy or cost, the "
        "objective decision problem (its decision sets are built first if the data set has "
        "none)",
        json_schema_extra={"enum": list(ALL_REWARD_KINDS)},
    )
    replay: str = Field(
        default=TrainConfig.replay,
        description="uniform or per (prioritised)",
        json_schema_extra={"enum": list(REPLAYS)},
    )
    steps: int = Field(ge=1, le=MAX_STEPS, description="gradient updates", examples=[1000])
    seed: int = Field(default=TrainConfig.seed, ge=0, le=_MAX_SEED)
    checkpoint_every: int = Field(
        default=TrainConfig.checkpoint_every, ge=1, le=MAX_STEPS,
        description="updates between checkpoints (a restarted run resumes from the last)",
    )  # fmt: skip
    log_every: int = Field(
        default=TrainConfig.log_every, ge=1, le=MAX_STEPS, description="updates between log lines"
    )
    eval_every: int = Field(
        default=TrainConfig.eval_every, ge=0, le=MAX_STEPS,
        description="updates between evaluations (0: only at the end)",
    )  # fmt: skip
    eval_days: int = Field(
        default=TrainConfig.eval_days, ge=0, le=3660,
        description="eval-split days of each evaluation (0: none); at most the data set's",
    )  # fmt: skip
    options: dict[str, Any] = Field(
        default_factory=dict,
        description="options of some algorithms (policies.training.TrainConfig): "
        + (", ".join(OPTION_FIELDS) or "none")
        + "; one the algorithm and reward do not use is refused (docs/service.md)",
        examples=[{}],
    )
    name: str | None = Field(
        default=None, max_length=200, pattern=NO_CONTROL,
        description="label (default algo-reward-replay-steps; no control characters)",
    )  # fmt: skip

    @field_validator("algo")
    @classmethod
    def _algo(cls, value: str) -> str:
        return _choice("algo", value, TRAIN_ALGORITHMS)

    @field_validator("reward")
    @classmethod
    def _reward(cls, value: str) -> str:
        return _choice("reward", value, ALL_REWARD_KINDS)

    @field_validator("replay")
    @classmethod
    def _replay(cls, value: str) -> str:
        return _choice("replay", value, REPLAYS)


class ProgressOut(BaseModel):
    """How far a job is."""

    step: int = Field(description="updates done")
    steps: int = Field(description="updates in all")
    fraction: float = Field(ge=0, le=1)

    @classmethod
    def of(cls, step: int, steps: int) -> ProgressOut:
        """``step`` of ``steps`` done."""
        return cls(step=step, steps=steps, fraction=min(1.0, step / max(steps, 1)))


class TrainingRunOut(BaseModel):
    """A training job and its state."""

    id: str
    name: str
    state: JobState
    dataset_id: str
    algo: str
    reward: str
    replay: str
    steps: int
    seed: int
    checkpoint_every: int
    log_every: int
    eval_every: int
    eval_days: int
    options: dict[str, Any] = Field(description="the algorithm's options")
    progress: ProgressOut
    attempts: int = Field(description="times a worker claimed it (> 1: resumed after a restart)")
    worker_id: str | None
    cancel_requested: bool
    created_at: datetime
    started_at: datetime | None
    heartbeat_at: datetime | None
    finished_at: datetime | None
    log: list[str] = Field(description="last lines of the job's log")
    result: dict[str, Any] | None = Field(
        description="on success: steps, seconds, last train and eval figures"
    )
    error: str | None
    policy_id: str | None = Field(description="the policy it produced (GET /v1/policies/{id})")

    @classmethod
    def of(cls, row: TrainingRun) -> TrainingRunOut:
        """The answer for a training-run row."""
        return cls(
            id=row.id, name=row.name, state=row.state,  # type: ignore[arg-type]
            dataset_id=row.dataset_id, algo=row.algo, reward=row.reward, replay=row.replay,
            steps=row.steps, seed=row.seed, checkpoint_every=row.checkpoint_every,
            log_every=row.log_every, eval_every=row.eval_every, eval_days=row.eval_days,
            options=row.options,
            progress=ProgressOut(
                step=row.step, steps=row.steps, fraction=min(1.0, row.step / max(row.steps, 1))
            ),
            attempts=row.attempts, worker_id=row.worker_id,
            cancel_requested=row.cancel_requested, created_at=row.created_at,
            started_at=row.started_at, heartbeat_at=row.heartbeat_at,
            finished_at=row.finished_at, log=row.log.splitlines(), result=row.result,
            error=row.error, policy_id=row.policy.id if row.policy is not None else None,
        )  # fmt: skip


# --------------------------------------------------------------------------- data-set jobs
class DataSetJobOut(BaseModel):
    """A data-set job: generating a set (``generate``) and training its forecaster, or
    training the forecaster of a registered set (``forecaster``)."""

    id: str
    kind: Literal["generate", "forecaster"]
    name: str
    state: JobState
    phase: Literal["generating", "forecaster"] = Field(
        description="generating (the days of the set; it is registered at the end of this "
        "phase) or forecaster (its model fits)"
    )
    dataset_id: str | None = Field(
        description="the data set (GET /v1/datasets/{id}): for a generate job, set once the "
        "generated set is registered"
    )
    request: dict[str, Any] = Field(description="the generation asked for ({} for forecaster)")
    progress: ProgressOut = Field(
        description="generated days, then the forecaster's model fits (6 of the P10/P50/P90 "
        "forecaster: calibration, then the final fit)"
    )
    attempts: int
    worker_id: str | None
    cancel_requested: bool
    created_at: datetime
    started_at: datetime | None
    heartbeat_at: datetime | None
    finished_at: datetime | None
    log: list[str] = Field(description="last lines of the job's log")
    result: dict[str, Any] | None = Field(
        description="on success: the data set's id, rows and days, the generation's and the "
        "forecaster's seconds"
    )
    error: str | None

    @classmethod
    def of(cls, row: DataSetJob) -> DataSetJobOut:
        """The answer for a data-set job's row."""
        generating = row.kind == "generate" and row.dataset_id is None
        return cls(
            id=row.id, kind=row.kind, name=row.name,  # type: ignore[arg-type]
            state=row.state,  # type: ignore[arg-type]
            phase="generating" if generating else "forecaster", dataset_id=row.dataset_id,
            request=row.request, progress=ProgressOut.of(row.step, row.steps),
            attempts=row.attempts, worker_id=row.worker_id,
            cancel_requested=row.cancel_requested, created_at=row.created_at,
            started_at=row.started_at, heartbeat_at=row.heartbeat_at,
            finished_at=row.finished_at, log=row.log.splitlines(), result=row.result,
            error=row.error,
        )  # fmt: skip


# --------------------------------------------------------------------------- API keys
#: Longest label of an API key (the ``api_keys.name`` column).
MAX_KEY_NAME = 100


class ApiKeyCreate(BaseModel):
    """``POST /v1/api-keys``: a new random key of a role."""

    model_config = REQUEST_CONFIG

    role: str = Field(
        description="what the key may do: read < operate < admin",
        json_schema_extra={"enum": list(ROLES)},
        examples=["operate"],
    )
    name: str = Field(
        min_length=1,
        max_length=MAX_KEY_NAME,
        pattern=NO_CONTROL,
        description="label: who or what uses the key (no control characters)",
        examples=["scada gateway"],
    )

    @field_validator("role")
    @classmethod
    def _role(cls, value: str) -> str:
        return _choice("role", value, ROLES)


class ApiKeyOut(BaseModel):
    """An API key as listed: never the key itself nor its hash."""

    id: int
    name: str
    role: str = Field(description="read, operate or admin")
    shown: str = Field(description="the key's first characters, to recognise it")
    created_at: datetime
    revoked_at: datetime | None = Field(description="when it was revoked (null: active)")

    @classmethod
    def fields_of(cls, row: ApiKey) -> dict[str, Any]:
        """The fields of this model for an API-key row."""
        return {
            "id": row.id, "name": row.name, "role": row.role, "shown": row.shown,
            "created_at": row.created_at, "revoked_at": row.revoked_at,
        }  # fmt: skip

    @classmethod
    def of(cls, row: ApiKey) -> ApiKeyOut:
        """The answer for an API-key row."""
        return cls(**cls.fields_of(row))


class ApiKeyCreated(ApiKeyOut):
    """A new API key, with the key in clear: this answer is the only time it is shown."""

    key: str = Field(description="the key (Authorization: Bearer <key>); shown only once")

    @classmethod
    def of_new(cls, row: ApiKey, key: str) -> ApiKeyCreated:
        """The answer for a row just created with ``key``."""
        return cls(**cls.fields_of(row), key=key)
