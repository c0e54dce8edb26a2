"""``POST /v1/recommendations``: the next action for the plant now (role operate)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from app import plans
from app.api.deps import MetricsDep, OperateKey, SettingsDep
from app.api.responses import errors
from app.metrics import ServiceMetrics
from app.schemas_planning import RecommendationCreate, RecommendationOut
from app.settings import Settings

__all__ = ["router"]

router = APIRouter(prefix="/recommendations", tags=["recommendations"])


def _recommendation(
    sessions: sessionmaker[Session],
    settings: Settings,
    cache: plans.PolicyCache,
    metrics: ServiceMetrics,
    body: RecommendationCreate,
) -> RecommendationOut:
    """The answer to ``body``, computed in one of the server's threads (it reads the
    database and runs the policy)."""
    with sessions() as session:
        resolved, result = plans.compute_recommendation(session, settings, cache, body)
    metrics.recommendations_served.labels(resolved.ref).inc()
    if result.intervened:
        metrics.shield_interventions.labels(resolved.ref).inc()
    return RecommendationOut(
        policy=resolved.ref, policy_id=resolved.policy_id, policy_name=result.policy,
        **{k: v for k, v in result.as_dict().items() if k != "policy"},
    )  # fmt: skip


@router.post("", response_model=RecommendationOut, responses=errors(400, 401, 403, 409, 413))
async def create_recommendation(
    body: RecommendationCreate,
    request: Request,
    settings: SettingsDep,
    metrics: MetricsDep,
    _: OperateKey,
) -> RecommendationOut:
    """The action to run now, each action's score, the shield's verdict, the level an hour
    ahead and, for SIMIL, the nearest historical situations. Nothing is stored."""
    # One hop to the thread pool for the whole computation, the read-only session opened
    # there: as a plain function with a session dependency FastAPI would take four (the
    # session's generator in and out, the route, and the answer's validation).
    state = request.app.state
    return await run_in_threadpool(
        _recommendation, state.read_sessions, settings, state.policy_cache, metrics, body
    )
