"""The one-line machine description names the CPU kind the figures depend on."""

from sg.core import machine

CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 26
model\t\t: 2
model name\t: AMD EPYC
flags\t\t: fpu sse2 avx avx2 avx512f avx512_bf16 avx512vl
"""


def test_the_cpu_is_named_with_its_family_and_the_vector_units_that_decide_precision(monkeypatch):
    monkeypatch.setattr(machine, "_cpuinfo", lambda: CPUINFO.splitlines())
    assert machine.cpu_model() == "AMD EPYC (family 26, AVX512-BF16, AVX-512)"
    monkeypatch.setattr(machine, "_cpuinfo", lambda: CPUINFO.replace(" avx512f avx512_bf16 avx512vl", "").splitlines())
    assert machine.cpu_model() == "AMD EPYC (family 26, AVX2)"
    assert machine.describe_machine().startswith("AMD EPYC (family 26, AVX2), ")


def test_without_cpuinfo_the_platform_names_the_processor(monkeypatch):
    monkeypatch.setattr(machine, "_cpuinfo", lambda: [])
    monkeypatch.setattr(machine.platform, "processor", lambda: "Zen 2")
    assert machine.cpu_model() == "Zen 2"
    monkeypatch.setattr(machine.platform, "processor", lambda: "")
    monkeypatch.setattr(machine.platform, "machine", lambda: "x86_64")
    assert machine.cpu_model() == "x86_64"
