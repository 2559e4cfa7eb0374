"""This machine in one line, for every run folder and benchmark: CPU model, cores, load, OS, Python."""

from __future__ import annotations

import os
import platform
from pathlib import Path


# Instruction sets that decide which precision and kernels pay off (bf16 training needs AMX or AVX512-BF16).
_ISA_FLAGS = (("amx_bf16", "AMX"), ("avx512_bf16", "AVX512-BF16"), ("avx512f", "AVX-512"), ("avx2", "AVX2"))


def _cpuinfo() -> list[str]:
    try:
        return Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return []


def _first(lines: list[str], key: str) -> str | None:
    for line in lines:
        name, sep, value = line.partition(":")
        if sep and name.strip() == key:
            return value.strip()
    return None


def cpu_model() -> str:
    """The CPU's marketing name, family and the vector units that matter here, e.g. 'AMD EPYC (family 23, AVX2)'."""
    lines = _cpuinfo()
    name = _first(lines, "model name")
    if name is None:
        return platform.processor() or platform.machine()
    flags = set((_first(lines, "flags") or "").split())
    isa = [label for flag, label in _ISA_FLAGS if flag in flags]
    if "AVX-512" in isa and "AVX2" in isa:
        isa.remove("AVX2")
    family = _first(lines, "cpu family")
    detail = ", ".join(([f"family {family}"] if family else []) + isa)
    return f"{name} ({detail})" if detail else name


def describe_machine() -> str:
    """CPU model, logical cores, load average, OS and Python, as one line."""
    load = f", load average {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else ""
    return (f"{cpu_model()}, {os.cpu_count()} logical cores{load}, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}")
