"""Runnable protocols: ``python -m scenarios.greeter`` (P5), ``scenarios.latency`` (P3), ``scenarios.regression`` (CI)."""
