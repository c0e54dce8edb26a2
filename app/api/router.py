"""All ``/v1`` routers. A new resource is a module in :mod:`app.api.routes` with a
``router`` and one line here."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.routes import (
    api_keys,
    dataset_jobs,
    datasets,
    me,
    policies,
    recommendations,
    reports,
    schedules,
    training_runs,
)

__all__ = ["api_router"]

api_router = APIRouter(prefix="/v1")
# The router matches a request against its routes in this order, each nested router's
# routes one after the other (FastAPI 0.168 scans them twice per level): the operators'
# routes, the service's hot path, come first.
api_router.include_router(recommendations.router)
api_router.include_router(schedules.router)
api_router.include_router(policies.router)
api_router.include_router(training_runs.router)
api_router.include_router(datasets.router)
api_router.include_router(dataset_jobs.router)
api_router.include_router(reports.router)
api_router.include_router(api_keys.router)
api_router.include_router(me.router)
