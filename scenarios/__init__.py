"""Runnable protocols: ``python -m scenarios.greeter`` (P5), ``scenarios.latency`` (P3), ``scenarios.regression`` (CI),
``scenarios.adaptation`` (P4), and the gymnasium environments (importing the package registers
``SocioGesture/Greeter-v0`` and ``SocioGesture/GreeterParams-v0``)."""

from scenarios import env as _env  # noqa: F401  (registers the gymnasium ids)
