"""Recommendations and schedules for the API: policy references, the shipped default policy,
a cache of loaded policies, and the calls into :mod:`policies.planning`.

A *policy reference* in a request is a policy id (``GET /v1/policies``), ``optimum``,
``operator``, or ``shield:<id>`` / ``shield:operator``; none means the shipped default.
File paths are never accepted from a request: an id stands for the artifact its row
registered (and is checked against the row's SHA-256 when it is loaded).

The shipped default policy is the artifact in ``<data dir>/policies/default/``
(:data:`DEFAULT_POLICY_DIR`): a ``policy.pt`` (learner) or a ``simil.npz`` (SIMIL) and a
``provenance.json``. :func:`ensure_default_policy` registers it at start-up unless its
file (same path and hash) is registered already; it runs behind the safety shield
(``shield:…``) unless a request asks otherwise.
"""

from __future__ import annotations

import json
import queue
import sys
import threading
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
from sqlalchemy import bindparam, select, text
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from app import crud
from app.artifacts import json_safe, register_policy
from app.errors import ConflictError, FieldError
from app.models import Policy, Schedule
from app.schemas import evaluation_is_safe
from app.schemas_planning import RecommendationCreate, ScheduleCreate
from app.settings import Settings
from policies.catalog import OPERATOR, OPTIMUM, SHIELD_PREFIX
from policies.mpc import is_mpc_spec, mpc_options
from policies.planning import (
    DemandForecast,
    History,
    PlannedPolicy,
    PlanningInputError,
    PlantNow,
    Recommendation,
    load_planning_policy,
    policy_schedule,
    recommend,
)
from policies.pump_model import PumpModel, pump_model
from policies.simil import SimilPolicy
from simulator.errors import HydraulicError, InputError
from simulator.files import file_sha256
from simulator.hydraulics import HydraulicEngine
from simulator.network import build_network

if TYPE_CHECKING:
    from policies.forecast import DemandForecaster

__all__ = [
    "BUILT_IN_POLICIES",
    "DEFAULT_POLICY_DIR",
    "DEFAULT_SHIELDED",
    "PolicyCache",
    "PolicyRef",
    "ResolvedPolicy",
    "compute_recommendation",
    "compute_schedule",
    "default_artifact",
    "ensure_default_policy",
    "resolve_policy",
    "warm_up",
]

#: Where the shipped default policy lives, relative to the data dir.
DEFAULT_POLICY_DIR = Path("policies") / "default"
#: The artifacts a default policy directory may hold, in order of preference.
DEFAULT_ARTIFACTS = ("policy.pt", "simil.npz")
PROVENANCE_FILE = "provenance.json"
#: The default policy runs behind the safety shield, unless its provenance's ``spec`` names
#: it without the ``shield:`` prefix.
DEFAULT_SHIELDED = True
#: The policy references that name no table row.
BUILT_IN_POLICIES = (OPTIMUM, OPERATOR)
_CACHE_SIZE = 8


# --------------------------------------------------------------------------- default
def default_artifact(settings: Settings) -> Path | None:
    """The default policy's artifact in the data dir, if one is there."""
    folder = settings.data_dir / DEFAULT_POLICY_DIR
    for name in DEFAULT_ARTIFACTS:
        if (folder / name).is_file():
            return folder / name
    return None


def _provenance(folder: Path) -> dict[str, Any]:
    path = folder / PROVENANCE_FILE
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: unreadable provenance ({exc})") from exc
    if not isinstance(data, dict):
        raise InputError(f"{path}: provenance must be a JSON object")
    return data


def _register_simil(
    session: Session, settings: Settings, path: Path, provenance: dict[str, Any]
) -> Policy:
    """A policy row for a SIMIL artifact (no learner: its k-NN configuration instead)."""
    simil = SimilPolicy.load(path)
    meta = {**simil.meta, **provenance}
    row = Policy(
        id=crud.new_id(),
        name=str(meta.get("name") or f"default-simil-k{simil.k}"),
        algo=str(meta.get("algo", "simil")),
        reward=str(meta.get("reward", "none")),
        replay=meta.get("replay"),
        steps=int(meta.get("steps", 0)),
        seed=int(meta.get("seed", 0)),
        dataset_sha256=str(meta.get("dataset_sha256", "")),
        path=settings.stored_path(path),
        sha256=file_sha256(path),
        size_bytes=path.stat().st_size,
        learner_config=json_safe(simil.config.to_dict()),
        problem=json_safe(simil.problem.to_dict()),
        rewards=json_safe(meta.get("rewards", {})),
        evaluation=json_safe(meta.get("evaluation")),
        training=json_safe(meta.get("training")),
    )
    session.add(row)
    session.flush()
    return row


#: The PostgreSQL advisory lock under which the default policy is looked up and registered.
_REGISTER_LOCK = 0x70756D70_64656661  # "pumpdefa"


def ensure_default_policy(session: Session, settings: Settings) -> Policy | None:
    """The policy row of the shipped default artifact, registered now if it is not yet.

    ``None`` when ``<data dir>/policies/default/`` holds no artifact. The provenance
    (``provenance.json``: ``name``, ``evaluation``, ``training``, and for SIMIL ``reward``,
    ``dataset_sha256`` …) fills the row. Raises :class:`InputError` for a broken artifact.
    The caller commits. On PostgreSQL the lookup and the registration hold an advisory lock
    until the caller's transaction ends, so that server processes starting side by side
    (``serve --processes N``, several ``serve``) register it once.
    """
    path = default_artifact(settings)
    if path is None:
        return None
    stored, digest = settings.stored_path(path), file_sha256(path)
    bind = session.get_bind()
    if bind.dialect.name == "postgresql":  # several server processes start side by side:
        # one registers while the others wait here, then find its row
        session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _REGISTER_LOCK})
    row = session.scalar(
        select(Policy)
        .where(Policy.path == stored, Policy.sha256 == digest)
        .order_by(Policy.created_at)
        .limit(1)
    )
    if row is not None:
        return row
    provenance = _provenance(path.parent)
    if path.suffix == ".npz":
        return _register_simil(session, settings, path, provenance)
    row = register_policy(
        session,
        settings,
        path,
        name=str(provenance["name"]) if provenance.get("name") else None,
        evaluation=provenance.get("evaluation"),
        training=provenance.get("training"),
    )
    if not provenance.get("name"):
        row.name = f"default-{row.name}"
    return row


# --------------------------------------------------------------------------- references
@dataclass(frozen=True)
class ResolvedPolicy:
    """A request's policy reference, resolved.

    ``ref`` is what the answer reports (a policy id or a built-in name), ``spec`` what
    :mod:`policies.planning` loads (with ``shield:`` when shielded), ``row`` its table row.
    """

    ref: str
    spec: str
    shielded: bool
    policy_id: str | None
    sha256: str | None
    default: bool
    #: The policy's registered evaluation broke the tank's limits: served only shielded.
    unsafe: bool = False


def _unsafe_refusal(ref: str) -> FieldError:
    return FieldError(
        "shield",
        f"policy {ref!r} is unsafe: its own evaluation, unshielded, broke the tank's limits "
        "(GET /v1/policies: safe false); it is served only behind the safety shield (leave "
        "shield out, or set it true)",
    )


class PolicyCache:
    """Loaded policies by spec and file state (thread-safe, least recently used first out).

    An artifact is loaded once; when its file changes (size or mtime) it is loaded again
    and its SHA-256 checked against the row's (:class:`ConflictError` if it differs).
    """

    def __init__(self, size: int = _CACHE_SIZE) -> None:
        self.size = size
        self._items: OrderedDict[tuple[object, ...], PlannedPolicy] = OrderedDict()
        self._lock = threading.Lock()
        self.default_id: str | None = None
        self.default_shielded = DEFAULT_SHIELDED
        self._model: PumpModel | None = None
        self._engines: queue.SimpleQueue[HydraulicEngine] = queue.SimpleQueue()
        self._forecaster: tuple[tuple[object, ...], DemandForecaster] | None = None

    @contextmanager
    def engine(self) -> Iterator[HydraulicEngine]:
        """A step-wise engine of the reference network for one computation (engines are
        not shared between threads; one is built only when none is free)."""
        try:
            engine = self._engines.get_nowait()
        except queue.Empty:
            engine = HydraulicEngine(build_network())
        yield engine  # an engine whose run raised is dropped, not reused
        self._engines.put(engine)

    def forecaster(self, settings: Settings) -> DemandForecaster | None:
        """The demand forecaster schedules use without a forecast (``settings.forecaster_file``),
        loaded once per file state; ``None`` if there is none. A broken file is a
        :class:`ConflictError` (the service's configuration, not the request, is at fault)."""
        path = settings.forecaster_file
        if not path.is_file():
            return None
        stat = path.stat()
        key = (str(path), stat.st_size, stat.st_mtime_ns)
        with self._lock:
            if self._forecaster is not None and self._forecaster[0] == key:
                return self._forecaster[1]
        from policies.forecast import DemandForecaster

        try:
            loaded = DemandForecaster.load(path)
        except InputError as exc:
            raise ConflictError(f"the service's demand forecaster cannot be used: {exc}") from exc
        with self._lock:
            self._forecaster = (key, loaded)
        return loaded

    @property
    def model(self) -> PumpModel:
        """The reference network's pump table, looked up once (a lookup costs ~1 ms)."""
        if self._model is None:
            self._model = pump_model()
        return self._model

    def get(self, resolved: ResolvedPolicy, settings: Settings) -> PlannedPolicy:
        """The loaded policy of ``resolved``."""
        inner = resolved.spec.removeprefix(SHIELD_PREFIX)
        key: tuple[object, ...] = (resolved.spec,)
        path = Path(inner)
        if resolved.sha256 is not None:
            try:
                stat = path.stat()
            except OSError:
                raise ConflictError(
                    f"policy {resolved.ref}: its artifact {settings.stored_path(path)} is missing"
                ) from None
            key = (resolved.spec, stat.st_size, stat.st_mtime_ns, resolved.sha256)
        with self._lock:
            found = self._items.get(key)
            if found is not None:
                self._items.move_to_end(key)
                return found
        if resolved.sha256 is not None and file_sha256(path) != resolved.sha256:
            raise ConflictError(
                f"policy {resolved.ref}: its artifact changed since it was registered "
                f"(sha256 differs from {resolved.sha256[:12]}…)"
            )
        try:
            loaded = load_planning_policy(resolved.spec)
        except PlanningInputError as exc:
            if resolved.sha256 is None:
                raise
            raise ConflictError(
                f"policy {resolved.ref}: its artifact cannot be used: {exc}"
            ) from exc
        with self._lock:
            self._items[key] = loaded
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return loaded


@dataclass(frozen=True)
class PolicyRef:
    """What a recommendation or schedule needs of a policy's row: its id, its artifact (the
    stored path and SHA-256) and its registered evaluation (whether it is unsafe)."""

    id: str
    path: str
    sha256: str
    evaluation: Any


#: The columns of :class:`PolicyRef` by primary key: a row's large JSON columns (its
#: learner configuration, rewards, problem, training) are not read and decoded per request.
_POLICY_REF = select(Policy.id, Policy.path, Policy.sha256, Policy.evaluation).where(
    Policy.id == bindparam("ident")
)


def _policy_ref(session: Session, ident: str) -> PolicyRef | None:
    """The :class:`PolicyRef` of the policy ``ident`` (one primary-key read), or ``None``."""
    found = session.execute(_POLICY_REF, {"ident": ident}).one_or_none()
    return None if found is None else PolicyRef(*found)


def _default_row(session: Session, settings: Settings, cache: PolicyCache) -> PolicyRef:
    """The default policy's row (one primary-key read once it is known: the row is looked
    up in each request, so that one removed from the database is registered again)."""
    if cache.default_id is not None:
        known = _policy_ref(session, cache.default_id)
        if known is not None:
            return known
    try:
        row = ensure_default_policy(session, settings)
    except InputError as exc:
        raise ConflictError(f"the default policy cannot be used: {exc}") from exc
    if row is None:
        raise FieldError(
            "policy",
            f"policy: no default policy is installed ({settings.data_dir / DEFAULT_POLICY_DIR} "
            "holds no policy.pt or simil.npz); give a policy id (GET /v1/policies), optimum or "
            "operator",
        )
    ref = PolicyRef(row.id, row.path, row.sha256, row.evaluation)
    session.commit()
    spec = _provenance(settings.resolve(ref.path).parent).get("spec")
    cache.default_shielded = (
        spec.startswith(SHIELD_PREFIX) if isinstance(spec, str) else (DEFAULT_SHIELDED)
    )
    cache.default_id = ref.id
    return ref


def resolve_policy(
    session: Session,
    settings: Settings,
    cache: PolicyCache,
    ref: str | None,
    shield: bool | None,
) -> ResolvedPolicy:
    """The policy a request names (see the module docstring); :class:`FieldError` on
    ``policy`` for an unknown one. ``shield`` None keeps the reference's own choice."""
    text = None if ref is None else ref.strip()
    default = text is None
    shielded = False
    if text is not None and text.startswith(SHIELD_PREFIX):
        text, shielded = text.removeprefix(SHIELD_PREFIX).strip(), True
    if text is not None and is_mpc_spec(text):
        try:
            mpc_options(text)
        except InputError as exc:
            raise FieldError("policy", str(exc)) from None
        if shield is not None:
            shielded = shield
        spec = (SHIELD_PREFIX if shielded else "") + text
        return ResolvedPolicy(text, spec, shielded, None, None, False)
    if text in BUILT_IN_POLICIES:
        if shield is not None:
            shielded = shield
        if text == OPTIMUM:
            shielded = False  # the optimum is a plan: it keeps the limits by construction
        spec = (SHIELD_PREFIX if shielded else "") + text
        return ResolvedPolicy(text, spec, shielded, None, None, False)
    if text is None:
        row = _default_row(session, settings, cache)
        shielded = cache.default_shielded
    else:
        found = _policy_ref(session, text)
        if found is None:
            raise FieldError(
                "policy",
                f"policy {ref!r}: no such policy (GET /v1/policies lists them), and not one of "
                f"{', '.join(BUILT_IN_POLICIES)}, mpc, shield:<id>",
            )
        row = found
    if shield is not None:
        shielded = shield
    unsafe = evaluation_is_safe(row.evaluation) is False
    if unsafe and shield is False:
        raise _unsafe_refusal(row.id)
    shielded = shielded or unsafe  # an unsafe policy runs behind the shield, always
    path = str(settings.resolve(row.path))
    spec = (SHIELD_PREFIX if shielded else "") + path
    return ResolvedPolicy(row.id, spec, shielded, row.id, row.sha256, default, unsafe)


# --------------------------------------------------------------------------- computing
def _end_reads(session: Session) -> None:
    """End the request's read transaction before computing: on SQLite every transaction
    holds the database's write lock (``BEGIN IMMEDIATE``, :mod:`app.db`), which would stall
    every other request and the workers' heartbeats for the computation's length."""
    session.commit()


def _field_error(exc: PlanningInputError) -> FieldError:
    return FieldError(exc.field, str(exc))


def _history(request: RecommendationCreate | ScheduleCreate) -> History | None:
    h = request.history
    if h is None:
        return None
    return History(
        tuple(h.pumps),
        None if h.tank_level_m is None else tuple(h.tank_level_m),
        None if h.demand_m3h is None else tuple(h.demand_m3h),
    )


def _forecast(request: RecommendationCreate | ScheduleCreate) -> DemandForecast | None:
    if request.demand_forecast_m3h is None:
        return None
    return DemandForecast(tuple(request.demand_forecast_m3h), request.demand_step_minutes)


def compute_recommendation(
    session: Session, settings: Settings, cache: PolicyCache, request: RecommendationCreate
) -> tuple[ResolvedPolicy, Recommendation]:
    """The recommendation for ``request``; :class:`FieldError` naming the field at fault."""
    resolved = resolve_policy(session, settings, cache, request.policy, None)
    if resolved.unsafe and not request.shield:
        raise _unsafe_refusal(resolved.ref)
    planned = cache.get(resolved, settings)
    _end_reads(session)
    state = PlantNow(
        pd.Timestamp(request.timestamp), request.tank_level_m, request.demand_m3h,
        request.running_pump, _history(request),
    )  # fmt: skip
    try:
        result = recommend(
            planned, state, _forecast(request), nearest=request.nearest,
            apply_shield=request.shield, model=cache.model,
        )  # fmt: skip
    except PlanningInputError as exc:
        raise _field_error(exc) from exc
    except HydraulicError as exc:
        raise FieldError("body", f"the simulation cannot run this state: {exc}") from exc
    return resolved, result


def compute_schedule(
    session: Session, settings: Settings, cache: PolicyCache, request: ScheduleCreate
) -> Schedule:
    """Plan and simulate ``request``, and add the schedule row (the caller commits)."""
    resolved = resolve_policy(session, settings, cache, request.policy, request.shield)
    planned = cache.get(resolved, settings)
    _end_reads(session)
    try:
        with cache.engine() as engine:
            result = policy_schedule(
                planned,
                pd.Timestamp(request.start),
                request.initial_level_m,
                request.horizon_hours,
                _forecast(request),
                _history(request),
                request.checked_tariff(),
                shield=False,  # the spec says it: shield:… when shielded
                running_pump=request.running_pump,
                terminal_level_m=request.terminal_level_m,
                model=cache.model,
                engine=engine,
                forecaster=cache.forecaster(settings),
            )
    except PlanningInputError as exc:
        raise _field_error(exc) from exc
    except HydraulicError as exc:
        raise FieldError("body", f"the simulation cannot run this schedule: {exc}") from exc
    summary = json_safe(result.summary(request.trajectory_minutes))
    row = Schedule(
        id=crud.new_id(),
        policy_ref=resolved.ref,
        policy_id=resolved.policy_id,
        request=request.model_dump(mode="json"),
        result=summary,
    )
    session.add(row)
    session.flush()
    return row


def warm_up(session: Session, settings: Settings, cache: PolicyCache) -> None:
    """Register and load the default policy and the pump model before the first request."""
    cache.model  # noqa: B018 - looked up now rather than at the first request
    if default_artifact(settings) is None:
        return
    try:
        resolved = resolve_policy(session, settings, cache, None, None)
        cache.get(resolved, settings)
    except (FieldError, ConflictError, InputError, SQLAlchemyError) as exc:
        print(f"pumpsched: default policy not loaded: {exc}", file=sys.stderr)
        session.rollback()
