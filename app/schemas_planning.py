"""What ``/v1/recommendations``, ``/v1/schedules`` and ``/v1/reports`` read and answer.

Units are SI and in the field names: levels in m above the tank bottom, demand in m³/h,
energy in kWh, times plant standard time: :data:`PLANT_TIME_ZONE`, UTC+01:00 all year (no
daylight saving time, the time of the SCADA logs). A time given with an offset (``Z``,
``+02:00``) is converted to plant standard time; a naive one is plant standard time
already. Answers give naive plant standard time. Every bound
is a validation rule, so a bad value is a 422 whose ``loc`` names the field, never a 500:
levels within the tank's range, demand finite in [0, 20,000] m³/h, pump names of the
plant, horizons in (0, 48] h. The request models validate strictly
(:data:`app.schemas.REQUEST_CONFIG`), as the training-run and generation requests do: a
number is a JSON number, not ``true`` nor ``"5"`` (an integer is a number where a float is
asked for; ``"days": true`` is not one day), a flag is ``true`` or ``false``, and a
tariff object's prices are numbers; a time is an ISO 8601 string (:data:`PlantTime`), not
a number.
"""

from __future__ import annotations

from datetime import datetime, timedelta, timezone
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    Field,
    field_validator,
    model_validator,
)

from app.models import Report, Schedule
from app.schemas import REQUEST_CONFIG, JobState, ProgressOut
from policies.optimum import MAX_WINDOW_DAYS
from policies.planning import MAX_DEMAND_M3H, MAX_HISTORY_STEPS, MAX_HORIZON_HOURS
from simulator.errors import InputError
from simulator.network import NOP, NetworkConfig, TankConfig
from simulator.scada import ImportConfig
from simulator.tariff import Tariff, parse_tariff

__all__ = [
    "ACTIONS",
    "BlockOut",
    "ConstraintsOut",
    "DayCheckOut",
    "HistoryIn",
    "RecommendationCreate",
    "RecommendationOut",
    "ReportCreate",
    "ReportFileOut",
    "ReportOut",
    "ScheduleCreate",
    "ScheduleOut",
    "ShieldVerdictOut",
    "SituationOut",
    "TrajectoryPoint",
]

#: The plant's actions: NOP, then the pumps (the reference network's NP1 … NP4).
ACTIONS: tuple[str, ...] = (NOP, *(pump.name for pump in NetworkConfig().pumps))
_TANK = TankConfig()
#: Most values of a demand forecast (48 h of 1-min steps).
MAX_FORECAST_VALUES = round(MAX_HORIZON_HOURS * 60)
#: Most policies compared in one report.
MAX_REPORT_POLICIES = 20
_EARLIEST = datetime(1970, 1, 1)
_LATEST = datetime(2200, 1, 1)
#: The plant's standard time: the SCADA logs' UTC offset, all year (no daylight saving).
PLANT_TIME_ZONE = timezone(timedelta(hours=ImportConfig().utc_offset_hours), "plant")
#: How the API's time fields are described in the OpenAPI document.
PLANT_TIME_RULE = (
    "ISO 8601; naive: plant standard time (UTC+01:00, no daylight saving); with an offset "
    "(Z, +02:00): converted to plant standard time"
)


def _pump(value: str) -> str:
    if value not in ACTIONS:
        raise ValueError(f"unknown pump {value!r}: expected one of {', '.join(ACTIONS)}")
    return value


def to_plant_time(value: datetime) -> datetime:
    """``value`` as naive plant standard time: converted from its offset, if it has one.

    Raises
    ------
    ValueError
        A time outside 1970–2199 (plant time).
    """
    if value.tzinfo is not None and value.utcoffset() is not None:
        try:
            value = value.astimezone(PLANT_TIME_ZONE).replace(tzinfo=None)
        except (OverflowError, ValueError):
            raise ValueError("give a date from 1970 to 2199") from None
    value = value.replace(tzinfo=None)
    if not _EARLIEST <= value < _LATEST:
        raise ValueError("give a date from 1970 to 2199")
    return value


def _plant_time(value: datetime) -> datetime:
    return to_plant_time(value)


def _time_text(value: object) -> object:
    """A time is an ISO 8601 string (or a datetime, from Python): a JSON number would be
    read as seconds since 1970 (``1717236000``) and ``true`` as one second after it."""
    if isinstance(value, bool | int | float):
        raise ValueError(
            f"{value!r}: give an ISO 8601 time (2024-06-01T10:00), not a number or a boolean"
        )
    return value


PumpName = Annotated[str, AfterValidator(_pump), Field(json_schema_extra={"enum": list(ACTIONS)})]
#: A time field: an ISO 8601 string. Lax (``strict=False``) in the strict request models,
#: which would otherwise refuse every string (the API validates the decoded JSON as Python
#: objects); a number is refused before (:func:`_time_text`).
PlantTime = Annotated[
    datetime, BeforeValidator(_time_text), Field(strict=False), AfterValidator(_plant_time)
]
LevelM = Annotated[float, Field(ge=_TANK.min_level_m, le=_TANK.max_level_m, allow_inf_nan=False)]
DemandM3h = Annotated[float, Field(ge=0, le=MAX_DEMAND_M3H, allow_inf_nan=False)]
PriceKwh = Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)]

_POLICY = (
    "a policy id (GET /v1/policies), optimum, operator, or shield:<id> / shield:operator; "
    "default: the shipped default policy (behind the shield)"
)
_FORECAST = (
    "demand ahead (m³/h) from the timestamp, one value per demand_step_minutes; value k "
    "holds over [t + k·step, t + (k + 1)·step)"
)


#: Most values of a tariff object's array (a year and a day of hourly prices).
MAX_TARIFF_VALUES = 366 * 24


#: Where a tariff object of each kind holds its prices.
_PRICES_KEY = {"flat": "eur_kwh", "tou": "table_eur_kwh", "series": "prices_eur_mwh"}


def _strict_prices(value: dict[str, Any]) -> None:
    """A tariff object's prices are JSON numbers, as the request's own numbers are
    (:meth:`Tariff.from_dict` reads ``"0.25"`` as 0.25 and a table of ``true`` as 1 €/kWh
    an hour): ``eur_kwh``, each of ``table_eur_kwh`` (24, or 7 rows of 24) and the second
    of each ``prices_eur_mwh`` pair. What is not of that shape is left to
    :meth:`Tariff.from_dict`, which names it."""
    key = _PRICES_KEY.get(str(value.get("kind")))
    if key is None or key not in value:
        return
    prices: list[tuple[str, object]] = []
    item = value[key]
    if key == "eur_kwh":
        prices.append((key, item))
    elif isinstance(item, list):
        for i, entry in enumerate(item):
            if key == "prices_eur_mwh":
                if isinstance(entry, list) and len(entry) == 2:
                    prices.append((f"{key}[{i}][1]", entry[1]))
            elif isinstance(entry, list):
                prices += [(f"{key}[{i}][{j}]", price) for j, price in enumerate(entry)]
            else:
                prices.append((f"{key}[{i}]", entry))
    for where, price in prices:
        if isinstance(price, bool) or not isinstance(price, int | float):
            raise ValueError(f"tariff.{where} {price!r}: give a number")


def _tariff_object(value: dict[str, Any] | str | None) -> dict[str, Any] | None:
    """A tariff object is what :meth:`Tariff.from_dict` reads (checked here: a 422); its
    arrays hold at most :data:`MAX_TARIFF_VALUES` values. A string is a spec as the
    command line takes it (``tou``, ``flat:0.25``, ``tou:P0,…,P23``;
    :func:`simulator.tariff.parse_tariff`), turned into its object; ``series:`` is refused
    here, since it names a file on the server."""
    if isinstance(value, str):
        if value.strip().lower().startswith("series:"):
            raise ValueError(
                "tariff 'series:…' names a file on the server: send the prices instead, as "
                '{"kind": "series", "prices_eur_mwh": [["2024-06-03T00:00", 81.2], …]}'
            )
        try:
            return parse_tariff(value).as_dict()
        except InputError as exc:
            raise ValueError(str(exc)) from None
    if value is not None:
        for name, item in value.items():
            if isinstance(item, list | dict) and len(item) > MAX_TARIFF_VALUES:
                raise ValueError(
                    f"tariff.{name}: {len(item):,} values, at most {MAX_TARIFF_VALUES:,}"
                )
        _strict_prices(value)
        try:
            Tariff.from_dict(value)
        except InputError as exc:
            raise ValueError(str(exc)) from None
    return value


#: ``tariff``: a tariff object, as :meth:`simulator.tariff.Tariff.as_dict` writes it.
TariffObject = Annotated[
    dict[str, Any] | str | None,
    AfterValidator(_tariff_object),
    Field(
        default=None,
        description='the price of electricity: {"kind": "flat", "eur_kwh": 0.25}, {"kind": '
        '"tou", "table_eur_kwh": [24 or 7×24 €/kWh, Monday first]} or {"kind": "series", '
        '"prices_eur_mwh": [["2024-06-03T00:00", 81.2], …]} (hourly €/MWh), or the '
        'command line\'s spec string: "tou" (the default day/night tariff), "flat:0.25", '
        '"tou:P0,…,P23"; instead of tariff_eur_kwh',
        examples=[{"kind": "flat", "eur_kwh": 0.25}, "tou"],
    ),
]


class _TariffIn(BaseModel):
    """The tariff fields of a request: ``tariff_eur_kwh`` (24 hourly prices) or ``tariff``."""

    tariff_eur_kwh: list[PriceKwh] | None = Field(
        default=None,
        min_length=24,
        max_length=24,
        description="24 prices per kWh, one per clock hour, every day (a time-of-use tariff)",
    )
    tariff: TariffObject

    @field_validator("tariff_eur_kwh")
    @classmethod
    def _prices(cls, value: list[float] | None) -> list[float] | None:
        """The prices as :meth:`Tariff.time_of_use` takes them (a 422 now, not a failed job)."""
        if value is not None:
            try:
                Tariff.time_of_use(value)
            except InputError as exc:
                raise ValueError(str(exc)) from None
        return value

    @model_validator(mode="after")
    def _one_tariff(self) -> _TariffIn:
        if self.tariff is not None and self.tariff_eur_kwh is not None:
            raise ValueError("give tariff or tariff_eur_kwh, not both")
        return self

    def checked_tariff(self) -> Tariff | None:
        """The request's tariff, or ``None``."""
        if isinstance(self.tariff, dict):  # a spec string was turned into its object
            return Tariff.from_dict(self.tariff)
        if self.tariff_eur_kwh is not None:
            return Tariff.time_of_use(self.tariff_eur_kwh)
        return None


class HistoryIn(BaseModel):
    """The 1-min steps just before the timestamp, oldest first (at most 24 h)."""

    model_config = REQUEST_CONFIG

    pumps: list[PumpName] = Field(
        max_length=MAX_HISTORY_STEPS,
        description="the action of each step: NOP or a pump",
        examples=[["NP2", "NP2", "NP2"]],
    )
    tank_level_m: list[LevelM] | None = Field(
        default=None,
        max_length=MAX_HISTORY_STEPS,
        description="the level at each step's start (m); default the current level",
    )
    demand_m3h: list[DemandM3h] | None = Field(
        default=None,
        max_length=MAX_HISTORY_STEPS,
        description="the demand of each step (m³/h); default the current demand",
    )

    @model_validator(mode="after")
    def _lengths(self) -> HistoryIn:
        for name in ("tank_level_m", "demand_m3h"):
            values = getattr(self, name)
            if values is not None and len(values) != len(self.pumps):
                raise ValueError(
                    f"history.{name} has {len(values)} values for {len(self.pumps)} steps of "
                    "history.pumps"
                )
        return self


class _PlantIn(BaseModel):
    """Fields shared by a recommendation and a schedule request."""

    model_config = REQUEST_CONFIG

    policy: str | None = Field(
        default=None, min_length=1, max_length=100, description=_POLICY, examples=["operator"]
    )
    running_pump: PumpName | None = Field(
        default=None,
        description="the action running until now (default: the history's last, else NOP)",
    )
    history: HistoryIn | None = Field(
        default=None,
        description="the steps before now; without it the running pump is assumed to have run "
        "since 00:00 at the current level and demand",
    )
    demand_forecast_m3h: list[DemandM3h] | None = Field(
        default=None, min_length=1, max_length=MAX_FORECAST_VALUES, description=_FORECAST
    )
    demand_step_minutes: int = Field(
        default=60, ge=1, le=60, description="spacing of demand_forecast_m3h (min)"
    )


class RecommendationCreate(_PlantIn):
    """``POST /v1/recommendations``: the plant now."""

    timestamp: PlantTime = Field(
        description=f"now (floored to the minute); {PLANT_TIME_RULE}",
        examples=["2024-06-01T10:00:00"],
    )
    tank_level_m: LevelM = Field(description="tank level now (m)", examples=[5.2])
    demand_m3h: DemandM3h = Field(description="demand now (m³/h)", examples=[950.0])
    nearest: int = Field(
        default=5, ge=0, le=25, description="SIMIL: nearest historical situations to list"
    )
    shield: bool = Field(
        default=True,
        description="recommend the shield's verdict (the policy's action, or the safe "
        "substitute when it is unsafe); false: the bare proposal (the verdict is still shown)",
    )


class ScheduleCreate(_PlantIn, _TariffIn):
    """``POST /v1/schedules``: a plan from a start state over a horizon."""

    start: PlantTime = Field(
        description=f"start (floored to the minute); {PLANT_TIME_RULE}",
        examples=["2024-06-01T00:00:00"],
    )
    initial_level_m: LevelM = Field(description="tank level at the start (m)", examples=[5.0])
    horizon_hours: float = Field(
        default=24.0,
        gt=0,
        le=MAX_HORIZON_HOURS,
        allow_inf_nan=False,
        description="length (h), a whole number of minutes",
        examples=[24.0],
    )
    terminal_level_m: LevelM | None = Field(
        default=None, description="optimum only: end at least at this level (m); default start"
    )
    shield: bool | None = Field(
        default=None,
        description="run the policy behind the safety shield; default: as its reference says "
        "(the default policy and shield:… are shielded); the optimum is never shielded",
    )
    trajectory_minutes: int = Field(
        default=15, ge=1, le=60, description="spacing of the predicted trajectory (min)"
    )

    @field_validator("horizon_hours")
    @classmethod
    def _whole_minutes(cls, value: float) -> float:
        minutes = value * 60
        if abs(minutes - round(minutes)) > 1e-6 or round(minutes) < 1:
            raise ValueError(
                f"horizon_hours {value:g}: it must be a whole number of minutes, at least one"
            )
        return value


# --------------------------------------------------------------------------- answers
class ShieldVerdictOut(BaseModel):
    """The safety shield's view of the proposed action (45 min look-ahead)."""

    proposed: str
    action: str = Field(description="the action the shield lets run")
    safe: bool
    intervened: bool = Field(description="the shield substitutes another action")
    reason: str = Field(description="why, when it is unsafe")
    proposed_min_level_m: float
    proposed_max_level_m: float
    action_min_level_m: float
    action_max_level_m: float
    lookahead_minutes: int


class SituationOut(BaseModel):
    """A historical situation near the state (SIMIL): what the operators saw and did."""

    timestamp: str
    tank_level_m: float
    demand_m3h: float
    time_of_day: str
    month: int
    action: str
    distance: float = Field(description="Manhattan distance of the normalised features (0–4)")


class RecommendationOut(BaseModel):
    """The next action, the alternatives' scores, the shield's verdict, the level ahead."""

    policy: str = Field(description="the policy reference used (id or built-in name)")
    policy_id: str | None = Field(description="its row in GET /v1/policies, if any")
    policy_name: str = Field(description="its label (rem-pi1-s0, simil-k5, operator …)")
    kind: str = Field(description="learner, simil, operator or optimum")
    time: str = Field(description="the decision time (floored to the minute)")
    action: str = Field(description="the action to run now")
    policy_action: str = Field(description="what the policy proposed")
    scores: dict[str, float] = Field(description="each action's score, NOP first")
    score_kind: str = Field(
        description="q_value (learner), vote_share (SIMIL: share of the k nearest), or "
        "choice (1 for the chosen action: operator, optimum)"
    )
    shield: ShieldVerdictOut
    shield_applied: bool = Field(description="action is the shield's verdict")
    predicted_level_m: float = Field(description="level after horizon_minutes of action (m)")
    predicted_levels_m: dict[str, float] = Field(description="the same for each action (m)")
    horizon_minutes: int
    demand_source: str = Field(description="forecast, or current demand held")
    nearest: list[SituationOut] | None = Field(description="SIMIL only, nearest first")
    compute_seconds: float


class BlockOut(BaseModel):
    """A run of one action over [start, end)."""

    start: str
    end: str
    pump: str
    energy_kwh: float
    start_level_m: float
    end_level_m: float


class TrajectoryPoint(BaseModel):
    """The predicted level at a time."""

    time: str
    tank_level_m: float


class DayCheckOut(BaseModel):
    """The constraint check of one operating day touched by the horizon."""

    date: str
    minutes: float = Field(description="minutes of the day in the horizon")
    minutes_below_safety: float
    minutes_overflow: float
    quality_met: bool = Field(description="the level fell below 5 m within the horizon")
    min_level_m: float
    max_level_m: float
    switches: int
    pump_starts: dict[str, int]
    simultaneous_pump_minutes: float
    violating: bool


class ConstraintsOut(BaseModel):
    """Whether the plan keeps the limits, and what it breaks."""

    feasible: bool
    violations: list[str]
    days: list[DayCheckOut]


class ScheduleOut(BaseModel):
    """A computed schedule, simulated step by step in EPANET (persisted)."""

    id: str
    policy: str = Field(description="the policy reference used (id, optimum, operator …)")
    policy_id: str | None
    policy_name: str
    kind: str
    shielded: bool
    created_at: datetime
    start: str
    end: str
    horizon_hours: float
    step_seconds: int
    demand_source: str = Field(description="forecast, or demand model (its expectation)")
    initial_level_m: float
    end_level_m: float
    min_level_m: float
    max_level_m: float
    energy_kwh: float = Field(description="the engine's energy over the horizon (kWh)")
    cost: float | None = Field(description="under the request's tariff (€), if given")
    pumped_m3: float
    demand_m3: float
    blocks: list[BlockOut] = Field(description="consecutive, tiling the horizon")
    trajectory: list[TrajectoryPoint]
    constraints: ConstraintsOut
    shield_interventions: int | None
    compute_seconds: float
    terminal_level_m: float | None = Field(default=None, description="optimum only (m)")
    model_energy_kwh: float | None = Field(default=None, description="optimum only (kWh)")
    solve_seconds: float | None = Field(default=None, description="optimum only (s)")
    attempts: int | None = Field(default=None, description="optimum only")
    request: dict[str, Any] = Field(description="the request as received")

    @classmethod
    def of(cls, row: Schedule) -> ScheduleOut:
        """The answer for a schedule row."""
        result = {k: v for k, v in row.result.items() if k not in ("policy", "kind")}
        return cls(
            id=row.id,
            policy=row.policy_ref,
            policy_id=row.policy_id,
            policy_name=row.result["policy"],
            kind=row.result["kind"],
            created_at=row.created_at,
            request=row.request,
            **result,
        )


# --------------------------------------------------------------------------- reports
class ReportCreate(_TariffIn):
    """``POST /v1/reports``: compare policies on a period of a data set (a job)."""

    model_config = REQUEST_CONFIG

    dataset_id: str = Field(min_length=1, max_length=64, description="GET /v1/datasets")
    policies: list[Annotated[str, Field(min_length=1, max_length=100)]] = Field(
        min_length=1,
        max_length=MAX_REPORT_POLICIES,
        description="policy ids, recorded, operator, shield:<id> or shield:operator "
        "(the optimum is the reference: see optimum)",
        examples=[["recorded", "operator"]],
    )
    period: Literal["eval", "test", "train", "all"] = Field(
        default="eval", description="the data set's split to evaluate on"
    )
    days: int | None = Field(
        default=None, ge=1, le=3660, description="the first N days of the period (default all)"
    )
    optimum: bool = Field(default=True, description="include the perfect-foresight optimum")
    multiday_optimum: int | None = Field(
        default=None,
        ge=1,
        le=MAX_WINDOW_DAYS,
        description="also the multi-day optimum over windows of this many days (optimum:Nd), "
        "the bound of plans that cross midnight: each policy's gap to it in percentage "
        "points; at most the days evaluated (default: left out, it costs minutes on a year)",
    )
    title: str | None = Field(default=None, max_length=200)


class ReportFileOut(BaseModel):
    """A file of a finished report."""

    sha256: str
    url: str | None = Field(description="where the API serves it")


class ReportOut(BaseModel):
    """A comparison report job and, once it succeeded, its summary."""

    id: str
    state: JobState
    request: dict[str, Any]
    progress: ProgressOut = Field(description="policies evaluated of those asked")
    attempts: int
    worker_id: str | None
    cancel_requested: bool
    created_at: datetime
    started_at: datetime | None
    heartbeat_at: datetime | None
    finished_at: datetime | None
    log: list[str]
    result: dict[str, Any] | None = Field(
        description="on success: report.json (totals per policy, gap to optimum, tables)"
    )
    error: str | None
    report_json: ReportFileOut | None
    report_html: ReportFileOut | None

    @classmethod
    def of(cls, row: Report) -> ReportOut:
        """The answer for a report row."""
        html = None
        if row.html_sha256 is not None:
            html = ReportFileOut(sha256=row.html_sha256, url=f"/v1/reports/{row.id}/html")
        return cls(
            id=row.id, state=row.state,  # type: ignore[arg-type]
            request=row.request,
            progress=ProgressOut(
                step=row.step, steps=row.steps, fraction=min(1.0, row.step / max(row.steps, 1))
            ),
            attempts=row.attempts, worker_id=row.worker_id,
            cancel_requested=row.cancel_requested, created_at=row.created_at,
            started_at=row.started_at, heartbeat_at=row.heartbeat_at,
            finished_at=row.finished_at, log=row.log.splitlines(), result=row.result,
            error=row.error,
            report_json=None if row.sha256 is None else ReportFileOut(sha256=row.sha256, url=None),
            report_html=html,
        )  # fmt: skip
