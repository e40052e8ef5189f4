"""The basis's own cost, what Section III claims for the quadratic basis (eq. 13) against eq. (7).

The basis claim's primary row times whole training steps, in which the quadratic basis's
Q-RAN grows about twice the neurons and so computes about twice the slots. This module times
the basis alone: ``ran.update`` of a batch of networks at one capacity, every slot computed
whatever the count (docs/benchmarks.md), for both bases with the same inputs. The repeats
alternate between the bases, so a change of load on a shared machine falls on both.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import numpy as np

from qran_jax.learn import ran
from qran_jax.run import cpu_tuning

BASES = ("gaussian", "quadratic")
# A stable LMS on the synthetic stream below (Table I's rates let the centres drift off on it);
# the cost of an update does not depend on these values: every update computes every slot.
STABLE = dict(eta0=0.05, tau=100.0, d_min=0.1, d_max=0.7, err_threshold=0.15)


def _stream(batch: int, samples: int, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Inputs [samples, batch, dim] in the unit box and a smooth noisy target [samples, batch]."""
    rng = np.random.default_rng(0)
    xs = rng.uniform(0.0, 1.0, (samples, batch, dim)).astype(np.float32)
    ys = np.sin(2 * np.pi * xs[..., 0]) + 0.5 * xs[..., -1] + 0.05 * rng.standard_normal(
        (samples, batch))
    return xs, ys.astype(np.float32)


def _program(cfg: ran.RANConfig, batch: int, xs: np.ndarray, ys: np.ndarray):
    """The compiled scan of ``ran.update`` over the stream for ``batch`` networks, and its state."""
    state = jax.vmap(lambda _: ran.init(cfg))(np.arange(batch))
    update = jax.vmap(lambda s, x, y: ran.update(cfg, s, x, y)[0])

    def run(s, xs, ys):
        return jax.lax.scan(lambda s, xy: (update(s, *xy), None), s, (xs, ys))[0]
    return cpu_tuning.jit(run).lower(state, xs, ys).compile(), state


def measure(ran_cfg: ran.RANConfig, batch: int, capacity: int = 256, samples: int = 200,
            repeats: int = 5) -> dict[str, Any]:
    """ns per slot of one RAN update, each basis, ``repeats`` alternating timings.

    Args:
      ran_cfg: the claim's RAN config (its input dimension and everything but the rates).
      batch: networks updated together (the claim's seeds).
      capacity: slots per network, the same for both bases.
      samples: updates per timed call.
      repeats: timed calls per basis.

    Returns:
      ``{"capacity", "batch", "samples", "ns_per_slot": {basis: [repeats]}}``.
    """
    xs, ys = _stream(batch, samples, ran_cfg.input_dim)
    programs = {b: _program(dataclasses.replace(ran_cfg, capacity=capacity, basis=b, **STABLE),
                            batch, xs, ys) for b in BASES}
    for fn, state in programs.values():
        jax.block_until_ready(fn(state, xs, ys))  # warm-up
    times: dict[str, list[float]] = {b: [] for b in BASES}
    for _ in range(repeats):
        for b, (fn, state) in programs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(state, xs, ys))
            times[b].append(1e9 * (time.perf_counter() - t0) / (samples * batch * capacity))
    return {"capacity": capacity, "batch": batch, "samples": samples, "ns_per_slot": times}
