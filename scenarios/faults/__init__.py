"""The fault campaign (``python -m scenarios.faults``): random combined faults, invariants on ground truth."""
