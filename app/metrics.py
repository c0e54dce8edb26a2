"""Prometheus metrics of the service (``GET /metrics``), one registry per application.

=========================================== ========= ==========================================
metric                                      type      labels
=========================================== ========= ==========================================
``pumpsched_http_request_duration_seconds`` histogram ``method``, ``route`` (the path template),
                                                      ``status``
``pumpsched_jobs``                          gauge     ``kind`` (training_run, report), ``state``;
                                                      counted in the database at each scrape, so
                                                      it covers every worker process
``pumpsched_recommendations_served_total``  counter   ``policy`` (policy id, ``optimum``,
                                                      ``operator``)
``pumpsched_shield_interventions_total``    counter   ``policy``
=========================================== ========= ==========================================

A route reaches the counters through :func:`app.api.deps.get_metrics`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily, Metric
from sqlalchemy import func, select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.jobs import JobModel
from app.models import JOB_STATES, DataSetJob, Report, TrainingRun

__all__ = [
    "LATENCY_BUCKETS_S",
    "ROUTE_TEMPLATE_KEY",
    "JobsCollector",
    "LatencyMiddleware",
    "ServiceMetrics",
    "route_template",
]

#: Histogram buckets of the request latency (s): fine below 20 ms, the recommendation goal.
LATENCY_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0)
_JOB_KINDS: dict[str, JobModel] = {
    "training_run": TrainingRun,
    "report": Report,
    "dataset_job": DataSetJob,
}


class JobsCollector:
    """``pumpsched_jobs{kind, state}``: jobs per state, read from the database."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    def describe(self) -> Iterable[Metric]:
        """The metric without samples (registration does not touch the database)."""
        return [self._family()]

    @staticmethod
    def _family() -> GaugeMetricFamily:
        return GaugeMetricFamily(
            "pumpsched_jobs", "Jobs by kind and state", labels=["kind", "state"]
        )

    def collect(self) -> Iterable[Metric]:
        """One sample per kind and state (0 included); none when the database is away."""
        family = self._family()
        try:
            with self.sessions() as session:
                for kind, model in _JOB_KINDS.items():
                    counts = dict(
                        session.execute(
                            select(model.state, func.count()).group_by(model.state)
                        ).all()
                    )
                    for state in JOB_STATES:
                        family.add_metric([kind, state], float(counts.get(state, 0)))
        except SQLAlchemyError as exc:
            print(f"pumpsched metrics: jobs not counted: {exc}", file=sys.stderr)
            return []
        return [family]


class ServiceMetrics:
    """The metrics of one application and their registry."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.registry = CollectorRegistry()
        self.request_seconds = Histogram(
            "pumpsched_http_request_duration_seconds",
            "Time from request to response (s)",
            ["method", "route", "status"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.recommendations_served = Counter(
            "pumpsched_recommendations_served",
            "Recommendations answered",
            ["policy"],
            registry=self.registry,
        )
        self.shield_interventions = Counter(
            "pumpsched_shield_interventions",
            "Recommendations in which the safety shield replaced the policy's action",
            ["policy"],
            registry=self.registry,
        )
        self.registry.register(JobsCollector(sessions))

    def exposition(self) -> bytes:
        """The Prometheus text format of every metric."""
        return generate_latest(self.registry)


class LatencyMiddleware:
    """Observes every HTTP request's duration in ``pumpsched_http_request_duration_seconds``.

    The ``route`` label is the matched path template (``/v1/policies/{policy_id}``), or
    ``unmatched``, so that the label set stays small.
    """

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Time the request."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            self.metrics.request_seconds.labels(
                scope["method"], route_template(scope), str(status)
            ).observe(time.perf_counter() - start)


#: Scope key of a route's full path template, set by a middleware that answered for the
#: route before the routing (:class:`app.api.auth.ApiKeyMiddleware`'s 401).
ROUTE_TEMPLATE_KEY = "pumpsched.route_template"


def route_template(scope: Scope) -> str:
    """The full path template of the route that answered (``/v1/policies/{policy_id}``).

    An included router's route knows only its own part of the path (``/policies/{…}``):
    the prefix is what the request path holds before that part, filled in.
    """
    known = scope.get(ROUTE_TEMPLATE_KEY)
    if isinstance(known, str):
        return known
    route = scope.get("route")
    template = getattr(route, "path_format", None) or getattr(route, "path", None)
    if not isinstance(template, str):
        return "unmatched"
    path: str = scope.get("path", "")
    try:
        filled = template.format(**scope.get("path_params", {}))
    except (KeyError, IndexError, ValueError):
        return template
    return path[: len(path) - len(filled)] + template if path.endswith(filled) else template
