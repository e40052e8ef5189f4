"""Sharding the agent (seed) axis over every device, and over hosts with ``jax.distributed``.

The engine keeps one leading batch axis on every array it carries. Here that axis is padded to a
multiple of the device count and placed with ``NamedSharding(mesh, P("seed"))``; jit then runs
each device's slice of agents and no agent ever talks to another, so results do not depend on the
device count.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec

AXIS = "seed"
_CLUSTER_VARS = ("JAX_COORDINATOR_ADDRESS", "SLURM_JOB_ID", "OMPI_COMM_WORLD_SIZE")


def maybe_initialize_distributed() -> bool:
    """Calls ``jax.distributed.initialize()`` when a cluster environment is detected.

    Returns:
      True if this process joined a multi-host run.
    """
    if not any(v in os.environ for v in _CLUSTER_VARS):
        return False
    if jax.distributed.is_initialized():
        return True
    jax.distributed.initialize()
    return True


def seed_mesh() -> Mesh:
    """A one-axis mesh named "seed" over all devices (of all hosts).

    The axis is "Auto": jit propagates the input sharding through the program. (Recent JAX makes
    ``make_mesh`` axes Explicit by default, which would demand sharding annotations on every
    array the env builds, e.g. in ``jnp.stack`` of a batched and an unbatched value.)
    """
    return jax.make_mesh((jax.device_count(),), (AXIS,), axis_types=(AxisType.Auto,))


def per_device(fun: Callable, replicated: tuple[int, ...] = ()) -> Callable:
    """``fun`` over each device's rows of its arguments, with no communication between devices:
    ``jax.shard_map`` over ``seed_mesh`` when there are several devices, else ``fun`` itself.

    Every leaf of every argument has the seed axis first, except the arguments at positions
    ``replicated``, which every device gets whole; every output leaf is the devices' rows
    concatenated. Whatever ``fun`` computes across rows (a loop until every episode has ended, a
    count of the agents to reset) it computes over the device's own rows. Under plain ``jit``
    such a step needs every device's rows each time (a cross-device reduction per loop
    iteration), which made two CPU devices slower than one.
    """
    if jax.device_count() == 1:
        return fun

    def call(*args: Any) -> Any:
        specs = tuple(PartitionSpec() if i in replicated else PartitionSpec(AXIS)
                      for i in range(len(args)))
        return jax.shard_map(fun, mesh=seed_mesh(), in_specs=specs,
                             out_specs=PartitionSpec(AXIS), check_vma=False)(*args)

    return call


def row_offset(n_local: int) -> jax.Array | int:
    """The global index of this device's first row inside ``per_device`` (0 on one device)."""
    if jax.device_count() == 1:
        return 0
    return jax.lax.axis_index(AXIS) * n_local


def padded_size(n: int, n_devices: int | None = None) -> int:
    """``n`` rounded up to a multiple of the device count."""
    d = jax.device_count() if n_devices is None else n_devices
    return -(-n // d) * d


def pad(tree, n_total: int):
    """Pads every leaf's leading axis to ``n_total`` by repeating the last row (host arrays)."""
    def grow(x):
        x = np.asarray(x)
        extra = n_total - x.shape[0]
        return x if extra == 0 else np.concatenate([x, np.repeat(x[-1:], extra, axis=0)])

    return jax.tree.map(grow, tree)


def shard(tree, mesh: Mesh):
    """Places every leaf with its leading axis split over the mesh's "seed" axis."""
    spec = NamedSharding(mesh, PartitionSpec(AXIS))

    def place(x):
        # Every host holds the whole (small) host array; each device takes its own slice, which
        # works the same on one host and on many.
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, spec, lambda idx: x[idx])

    return jax.tree.map(place, tree)


def spread(tree):
    """Host arrays with one leading row axis, padded to the device count (``pad``) and placed
    over the mesh's "seed" axis (``shard``): the rows ``per_device`` programs take."""
    n = jax.tree.leaves(tree)[0].shape[0]
    return shard(pad(tree, padded_size(n)), seed_mesh())


def first_rows(tree, n: int):
    """The first ``n`` rows of every leaf of a ``per_device`` program's output (the padding of
    ``spread`` dropped), gathered from the devices, as arrays on the default device."""
    return jax.tree.map(lambda x: jnp.asarray(x[:n]), gather(tree))


def gather(tree):
    """Brings a (possibly sharded, possibly multi-host) tree back as host NumPy arrays."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        tree = multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(np.asarray, tree)
