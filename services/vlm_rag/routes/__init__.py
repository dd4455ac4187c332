"""The service's routes, one module per resource, each an ``APIRouter`` named ``router``:

- :mod:`.perceive`: ``POST /v1/perceive`` (frames in, a case out);
- :mod:`.cases`: ``GET /v1/cases``, ``GET``, ``PUT`` and ``DELETE /v1/cases/{case_id}``;
- :mod:`.health`: ``GET /healthz``, ``GET /readyz``, ``GET /metrics``.

:func:`services.vlm_rag.app.create_app` includes them in that order.
"""
