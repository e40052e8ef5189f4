"""cpu_tuning: tuned programs have no YNNPACK fusion or rolled threefry loop, the same draws,
and sums that round alike at any batch size."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.learn import ran
from qran_jax.run import cpu_tuning

ROOT = Path(__file__).resolve().parents[1]
CFG = ran.RANConfig(capacity=32, input_dim=3)


def _work(key: jax.Array, xs: jax.Array, ys: jax.Array):
    """Random draws, a RAN fit and a batch of predictions: the threefry and the basis sums of
    a training step (at 64 rows of two inputs jaxlib 0.10 makes the sum a YNNPACK fusion)."""
    draws = jax.random.uniform(jax.random.fold_in(key, 3), (4,))
    net, info = ran.fit(CFG, xs, ys, epochs=2)
    return draws, info.error, _predict(net, _rows(xs, 64))


def _rows(xs: jax.Array, n: int) -> jax.Array:
    return jnp.broadcast_to(xs[:2], (n, 2, 3)) * jnp.linspace(0.5, 1.0, n)[:, None, None]


def _predict(net: ran.RANState, rows: jax.Array) -> jax.Array:
    return jax.vmap(lambda x: ran.predict_batch(CFG, net, x))(rows)


def _inputs():
    k = jax.random.key(0)
    xs = jax.random.uniform(jax.random.fold_in(k, 1), (40, 3))
    return k, xs, jnp.sin(6.0 * xs[:, 0]) * xs[:, 1]


# The same computation in a process with the tuning off (plain jax.jit): printed as JSON.
PLAIN = """
import json, sys
import jax
sys.path.insert(0, sys.argv[1])
from tests.test_cpu_tuning import _inputs, _work
out = jax.jit(_work)(*_inputs())
print(json.dumps([jax.numpy.asarray(x).tolist() for x in out]))
"""

needs_cpu = pytest.mark.skipif(jax.default_backend() != "cpu", reason="CPU backend only")


@needs_cpu
def test_tuned_program_has_no_ynn_fusion_and_no_threefry_loop():
    assert cpu_tuning.compiler_options() == cpu_tuning.OPTIONS
    hlo = cpu_tuning.jit(_work).lower(*_inputs()).compile().as_text()
    assert "__ynn_fusion" not in hlo
    # fit's scan is the one while loop left: threefry's rounds are unrolled
    assert hlo.count(" while(") == 1, hlo.count(" while(")


@needs_cpu
def test_draws_and_sequential_sums_equal_plain_jit():
    """The unrolled threefry draws the same bits; the fit (one sample at a time, no YNNPACK
    fusion either way) gives the same floats."""
    env = {**os.environ, cpu_tuning.ENV_VAR: "0"}
    proc = subprocess.run([sys.executable, "-c", PLAIN, str(ROOT)], capture_output=True,
                          text=True, timeout=300, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    plain = json.loads(proc.stdout.strip().splitlines()[-1])
    draws, errors, _ = cpu_tuning.jit(_work)(*_inputs())
    np.testing.assert_array_equal(np.asarray(draws), np.asarray(plain[0], np.float32))
    np.testing.assert_array_equal(np.asarray(errors), np.asarray(plain[1], np.float32))


@needs_cpu
def test_tuned_sums_do_not_depend_on_the_batch_size():
    """Without YNNPACK a row's basis sum rounds the same in a batch of 256 as in batches of 8
    (jaxlib 0.10's YNNPACK fusion, taken at 64 rows and more, rounds it otherwise)."""
    _, xs, ys = _inputs()
    net, _ = ran.fit(CFG, xs, ys)
    predict = cpu_tuning.jit(_predict)
    rows = _rows(xs, 256)
    big = np.asarray(predict(net, rows))
    small = np.concatenate([np.asarray(predict(net, rows[i:i + 8])) for i in range(0, 256, 8)])
    np.testing.assert_array_equal(big, small)


def test_env_var_turns_it_off(monkeypatch):
    monkeypatch.setenv(cpu_tuning.ENV_VAR, "0")
    assert not cpu_tuning.enabled()


def test_nested_call_is_plain():
    """Inside another trace JAX refuses compile options: the tuned jit runs as a plain one."""
    tuned = cpu_tuning.jit(lambda x: jnp.sum(x**2))
    out = jax.eval_shape(lambda x: tuned(x) + 1.0, jnp.ones(3))
    assert out.shape == () and out.dtype == jnp.float32
