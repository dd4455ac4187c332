"""The service's Prometheus metrics, and the middleware that counts and times every request.

    swarmvlm_http_requests_total{route, method, status, backend}
    swarmvlm_http_request_seconds{route, method, backend}        (histogram)
    swarmvlm_perceive_stage_seconds{stage, backend}              (histogram; decode ... total)
    swarmvlm_perceive_cases_total{case_id, confident, backend}
    swarmvlm_perceive_in_flight, swarmvlm_perceive_queued         (gauges)

Each app has a registry of its own (``app.state.metrics``), served by ``GET /metrics``.

Every label takes a bounded set of values, whatever a client sends: ``route`` is the matched
route's path template or ``unmatched``, ``method`` one of :data:`METHODS` or ``other``,
``status`` a status code the service answered (499 when the client left first), ``backend``
the configured backend's name, and ``case_id`` one of the first :data:`MAX_CASE_LABELS` case
ids answered, then ``other``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.vlm_rag.state import ServiceState

# the methods counted by name; any other is counted as "other"
METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "DELETE", "OPTIONS", "PATCH"})
# the route label of a request no route matched
UNMATCHED = "unmatched"
# distinct case ids counted by name (the database holds at most max_cases at once)
MAX_CASE_LABELS = 256


def method_label(method: str) -> str:
    return method if method in METHODS else "other"


def status_label(status: int) -> str:
    return str(status) if 100 <= status <= 599 else "other"


class BoundedLabel:
    """The first ``limit`` distinct values of a label, then ``other``."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._seen: set[str] = set()
        self._lock = threading.Lock()

    def __call__(self, value: str) -> str:
        with self._lock:
            if value in self._seen:
                return value
            if len(self._seen) < self.limit:
                self._seen.add(value)
                return value
        return "other"


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "swarmvlm_http_requests",
            "HTTP requests by route, method, status and backend.",
            ["route", "method", "status", "backend"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "swarmvlm_http_request_seconds",
            "HTTP request latency by route, method and backend [s].",
            ["route", "method", "backend"],
            buckets=(0.005, 0.01, 0.02, 0.04, 0.06, 0.1, 0.2, 0.5, 1.0, 2.5, 5.0, 10.0),
            registry=self.registry,
        )
        self.stage = Histogram(
            "swarmvlm_perceive_stage_seconds",
            "Time of each perceive stage [s].",
            ["stage", "backend"],
            buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.5, 2.0, 10.0),
            registry=self.registry,
        )
        self.cases = Counter(
            "swarmvlm_perceive_cases",
            "Cases returned by perceive, and whether confident.",
            ["case_id", "confident", "backend"],
            registry=self.registry,
        )
        self.case_label = BoundedLabel(MAX_CASE_LABELS)
        self.in_flight = Gauge(
            "swarmvlm_perceive_in_flight",
            "Perceive requests being decoded or computed.",
            registry=self.registry,
        )
        self.queued = Gauge(
            "swarmvlm_perceive_queued",
            "Perceive requests waiting for a slot.",
            registry=self.registry,
        )

    def watch(self, running: Callable[[], float], waiting: Callable[[], float]) -> None:
        """Read the two gauges from ``running()`` and ``waiting()`` at each scrape."""
        self.in_flight.set_function(running)
        self.queued.set_function(waiting)

    def count_case(self, case_id: str, confident: bool, backend: str) -> None:
        self.cases.labels(self.case_label(case_id), str(confident).lower(), backend).inc()


class MetricsMiddleware:
    """ASGI middleware: count each HTTP request and time it, by its route's path template.

    A request that ends in an exception no handler answered counts as 500 (the server error
    middleware outside this one answers it)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = 500

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            record(scope, status, time.perf_counter() - t0)


def record(scope: Scope, status: int, seconds: float) -> None:
    """Count one request of ``scope`` that ended with ``status`` after ``seconds``."""
    app: Any = scope["app"]
    state: ServiceState = app.state.service
    metrics: Metrics = app.state.metrics
    path = getattr(scope.get("route"), "path", None) or UNMATCHED
    method = method_label(str(scope.get("method", "")))
    p = state.perceiver
    backend = p.backend.name if p is not None else state.settings.backend
    metrics.requests.labels(path, method, status_label(status), backend).inc()
    metrics.latency.labels(path, method, backend).observe(seconds)
