"""The service's Prometheus metrics, and the middleware that counts and times every request.

    swarmvlm_http_requests_total{route, method, status, backend}
    swarmvlm_http_request_seconds{route, method, backend}        (histogram)
    swarmvlm_perceive_stage_seconds{stage, backend}              (histogram; decode ... total)
    swarmvlm_perceive_cases_total{case_id, confident, backend}

Each app has a registry of its own (``app.state.metrics``), served by ``GET /metrics``.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable
from typing import Any

from fastapi import Request, Response
from prometheus_client import CollectorRegistry, Counter, Histogram

from services.vlm_rag.state import ServiceState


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


async def record_request(
    request: Request, call_next: Callable[[Request], Awaitable[Response]]
) -> Any:
    """HTTP middleware: count the request and time it, by its route's path template."""
    t0 = time.perf_counter()
    status = 500
    try:
        response = await call_next(request)
        status = response.status_code
        return response
    finally:
        state: ServiceState = request.app.state.service
        metrics: Metrics = request.app.state.metrics
        route = request.scope.get("route")
        path = getattr(route, "path", "unmatched")
        p = state.perceiver
        backend = p.backend.name if p is not None else state.settings.backend
        metrics.requests.labels(path, request.method, str(status), backend).inc()
        metrics.latency.labels(path, request.method, backend).observe(time.perf_counter() - t0)
