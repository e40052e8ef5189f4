"""The XLA:CPU instruction-set cap and the host fingerprint (qran_jax.run.cpu_target)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from qran_jax.run import cpu_target

ROOT = cpu_target.__file__.rsplit("/qran_jax/", 1)[0]
PROBE = ("import json, os, qran_jax; from qran_jax.run import cpu_target as c; "
         "print(json.dumps([os.environ.get('XLA_FLAGS', ''), c.fingerprint()]))")


def child(**env: str) -> tuple[str, dict]:
    """(XLA_FLAGS, fingerprint) of a fresh interpreter that imported qran_jax under ``env``
    (variables set to "" are removed)."""
    full = {**os.environ, **env}
    full = {k: v for k, v in full.items() if v != ""}
    proc = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                          timeout=120, cwd=ROOT, env=full)
    assert proc.returncode == 0, proc.stderr[-2000:]
    flags, fp = json.loads(proc.stdout.strip().splitlines()[-1])
    return flags, fp


@pytest.mark.parametrize("cap, host, want", [
    ("AVX2", "AVX512_BF16", "AVX2"),   # an AVX-512 host runs the AVX2 code of every other
    ("AVX2", "AVX", "AVX"),            # a cap above the host is the host
    ("native", "AVX512", "AVX512"),
    ("AVX512", "AVX2", "AVX2"),
    ("AVX2", "aarch64", "aarch64"),    # no ISA names there: the machine is the key
    ("unknown (why)", "AVX2", "unknown"),
])
def test_codegen_is_the_lower_of_cap_and_host(cap, host, want):
    assert cpu_target.codegen(cap, host) == want


def test_host_isa_reads_the_cpuinfo_flags(monkeypatch):
    monkeypatch.setattr(cpu_target, "is_x86", lambda: True)
    assert cpu_target.host_isa(("sse4_2", "avx", "avx2")) == "AVX"  # AVX2 needs FMA too
    assert cpu_target.host_isa(("sse4_2", "avx", "avx2", "fma")) == "AVX2"
    flags = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512bw", "avx512vl")
    assert cpu_target.host_isa(flags) == "AVX512"
    assert cpu_target.host_isa(()) == "x86-64"


@pytest.mark.parametrize("value", ["avx9", "fast", "AVX-512"])
def test_requested_rejects_unknown_names(monkeypatch, value):
    monkeypatch.setenv(cpu_target.ENV_VAR, value)
    with pytest.raises(ValueError, match="allowed: native, SSE4_2, AVX, AVX2"):
        cpu_target.requested()


X86_ONLY = pytest.mark.skipif(not cpu_target.is_x86(), reason="XLA names instruction sets of "
                              "x86-64 only; elsewhere qran_jax sets no cap")


@X86_ONLY
def test_import_caps_xla_at_avx2_and_children_may_choose_another():
    # this process: conftest imported qran_jax before any JAX computation
    assert "--xla_cpu_max_isa=AVX2" in os.environ["XLA_FLAGS"].split()
    flags, fp = child(XLA_FLAGS="--xla_force_host_platform_device_count=2",
                      **{cpu_target.MARK: "", cpu_target.ENV_VAR: ""})
    assert flags.split() == ["--xla_force_host_platform_device_count=2", "--xla_cpu_max_isa=AVX2"]
    assert fp["xla_cpu_max_isa"] == "AVX2" and fp["key"].startswith("x86_64 ")
    # a child inherits this process's XLA_FLAGS, and its own QRAN_CPU_ISA still decides
    flags, fp = child(**{cpu_target.ENV_VAR: "SSE4_2"})
    assert flags.split().count("--xla_cpu_max_isa=SSE4_2") == 1 and "AVX2" not in flags
    assert fp["codegen_isa"] == "SSE4_2"
    flags, fp = child(**{cpu_target.ENV_VAR: "native"})
    assert "xla_cpu_max_isa" not in flags and fp["xla_cpu_max_isa"] == "native"


@X86_ONLY
def test_a_cap_of_the_users_own_is_kept():
    flags, fp = child(XLA_FLAGS="--xla_cpu_max_isa=AVX", **{cpu_target.MARK: "",
                                                            cpu_target.ENV_VAR: "SSE4_2"})
    assert flags == "--xla_cpu_max_isa=AVX"
    assert fp["xla_cpu_max_isa"] == "AVX"


def test_fingerprint_names_the_cpu_and_its_simd_flags():
    fp = cpu_target.fingerprint()
    assert set(fp) == {"cpu", "machine", "simd_flags", "xla_cpu_max_isa", "codegen_isa", "jaxlib",
                       "key"}
    assert fp["key"] == f"{fp['machine']} {fp['codegen_isa']}, jaxlib {fp['jaxlib']}"
    if cpu_target.is_x86() and os.path.exists("/proc/cpuinfo"):
        assert "sse4_2" in fp["simd_flags"].split()
    line = cpu_target.describe(fp)
    assert fp["cpu"] in line and fp["codegen_isa"] in line
