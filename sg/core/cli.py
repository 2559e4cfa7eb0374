"""The command lines' shared conventions: one parser style, name lists, automatic threads.

Every CLI of the project builds its parser with ``make_parser`` (help shows each default), takes
names space- or comma-separated through ``NameList``, and resolves ``--threads 0`` with
``auto_threads``; ``tests/test_cli_conventions.py`` checks that the shared flags mean the same.
"""

from __future__ import annotations

import argparse
import os


def make_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """An argument parser whose help shows every option's default."""
    return argparse.ArgumentParser(prog=prog, description=description,
                                   formatter_class=argparse.ArgumentDefaultsHelpFormatter)


class NameList(argparse.Action):
    """Names given space- or comma-separated (``stop wave`` or ``stop,wave``), kept as one flat list."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, [n.strip() for v in values for n in v.split(",") if n.strip()])


def auto_threads() -> int:
    """CPU threads for ``--threads 0``: 1 when other processes already fill the cores, else every core.

    OpenMP threads that compete with other processes spin and run several times slower.
    """
    cores = os.cpu_count() or 1
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    return 1 if load >= cores - 0.5 else cores
