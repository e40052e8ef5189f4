"""qran_jax.run.cpu_devices (the CPU device count `qran` asks for) and the per-device programs.

The headroom and the value probe split their poses or trajectories over the devices
(``sharding.per_device``); on two CPU devices (three rows padded to four) they must give the
one-device numbers to the bit. The engine's training and evaluation are checked on four devices
in tests/test_engine.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from qran_jax import cli
from qran_jax.run import cpu_devices

ROOT = Path(__file__).resolve().parents[1]


def _child(code: str, **env: str) -> list[str]:
    """stdout lines of ``code`` run in a fresh interpreter with ``env`` added."""
    full = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", cpu_devices.ENV_VAR)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600, cwd=ROOT, env={**full, **env})
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.strip().splitlines()


@pytest.mark.parametrize("value, want", [(None, "cores"), ("auto", "cores"), (" AUTO ", "cores"),
                                         ("3", 3), ("1", 1)])
def test_requested_counts(monkeypatch, value, want):
    if value is None:
        monkeypatch.delenv(cpu_devices.ENV_VAR, raising=False)
    else:
        monkeypatch.setenv(cpu_devices.ENV_VAR, value)
    assert cpu_devices.requested() == (cpu_devices.cores() if want == "cores" else want)


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_bad_count_is_one_clear_line(monkeypatch, capsys, value):
    monkeypatch.setenv(cpu_devices.ENV_VAR, value)
    with pytest.raises(ValueError, match="allowed: auto or a whole number from 1"):
        cpu_devices.requested()
    assert cli.main(["run", str(ROOT / "configs" / "quickstart.toml"), "--out", "x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and cpu_devices.ENV_VAR in err[0] and "allowed" in err[0]


def test_apply_in_a_fresh_process():
    code = ("from qran_jax.run import cpu_devices; n = cpu_devices.apply(); import jax; "
            "print(n, jax.device_count())")
    assert _child(code, QRAN_CPU_DEVICES="2") == ["2 2"]
    # XLA_FLAGS naming a count wins; after the backends started nothing changes.
    flags = "--xla_force_host_platform_device_count=3"
    assert _child(code, QRAN_CPU_DEVICES="2", XLA_FLAGS=flags) == ["None 3"]
    late = ("import jax; jax.devices(); from qran_jax.run import cpu_devices; "
            "print(cpu_devices.apply(), jax.device_count())")
    assert _child(late, QRAN_CPU_DEVICES="2") == ["None 1"]


PROBES = textwrap.dedent("""
    import dataclasses, json, sys
    from qran_jax.run import cpu_devices
    cpu_devices.apply()
    import jax, jax.numpy as jnp, numpy as np
    from qran_jax.study import headroom, value_probe
    from qran_jax.tasks import docking
    from qran_jax.tasks.docking.controllers import ControllerParams
    env = dataclasses.replace(docking.EnvParams(), t_max=90, start_distance_m=0.5)
    cp, acts, key = ControllerParams(), (-8.0, 8.0), jax.random.key(3)
    imp, base = headroom.headroom(env, cp, acts, 0.99, key, 3, period=2)
    probe = value_probe.action_gaps(env, cp, acts, 0.99, key, 3, 2)
    arrays = {"imp_steps": imp.steps, "imp_ret": imp.ret, "imp_gaps": imp.gaps,
              "base_steps": base.steps, "q": probe.q, "obs": probe.obs, "length": probe.length}
    print(jax.device_count())
    print(json.dumps({k: np.asarray(v).tolist() for k, v in arrays.items()}))
""")


# two fresh interpreters compiling two probes each (~30 s); the engine on four devices
# (tests/test_engine.py) keeps sharding in the unit suite
@pytest.mark.slow
def test_probes_on_two_devices_equal_one_device():
    n, text = _child(PROBES, QRAN_CPU_DEVICES="2")
    assert n == "2"
    two = json.loads(text)
    n, text = _child(PROBES, QRAN_CPU_DEVICES="1")
    assert n == "1" and jax.device_count() == 1
    one = json.loads(text)
    for k, v in one.items():
        np.testing.assert_array_equal(np.asarray(two[k], float), np.asarray(v, float), err_msg=k)
    assert len(one["imp_steps"]) == 3 and np.asarray(one["q"]).shape[:2] == (3, 2)
