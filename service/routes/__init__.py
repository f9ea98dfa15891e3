"""The HTTP API, one module per resource, each with its ``router``.

``health``, ``intersection``, ``vehicles``, ``plans``, ``states`` and ``ws`` go under
``/v1`` (:data:`service.api.api_router`); ``metrics`` serves ``/metrics`` at the root,
where Prometheus looks.  Routes read the RSU through :mod:`service.deps` and raise the
service's own errors; :mod:`service.app` turns those into status codes.
"""

__all__ = ["health", "intersection", "metrics", "plans", "states", "vehicles", "ws"]
