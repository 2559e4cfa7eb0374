"""Where the repository's shipped data lives, resolved from the package, never from the working folder."""

from __future__ import annotations

from pathlib import Path

ASSETS = Path(__file__).resolve().parents[2] / "assets"
DEFAULT_CHECKPOINT = str(ASSETS / "models" / "default.safetensors")   # the 10-class greeter model
BASE7_CHECKPOINT = str(ASSETS / "models" / "base7.safetensors")       # the 7-class deployment model (P4)
DEFAULT_TRACES = str(ASSETS / "traces" / "lab01.npz")                # small sg-traces/2 set: gym.make(id) replays it
