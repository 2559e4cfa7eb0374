"""Greeter controller parameter files (``params/*.json``, loaded by ``sg.control.conservative.ConservativeParams``)."""

from pathlib import Path

PARAMS_DIR = Path(__file__).resolve().parent / "params"
