"""The one per-frame loop and the backend registries that build it from configuration."""
