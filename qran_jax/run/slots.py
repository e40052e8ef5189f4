"""Padded slots that follow the neurons in use (``experiment.start_capacity``): the engine's
Q-RANs train in buffers of ``working_slots`` for their largest count, doubled between chunks as
the nets grow, and go back to full buffers for checkpoints and probes (docs/benchmarks.md,
"Work that follows the active neurons").
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from qran_jax.learn import ran
from qran_jax.run.agent import Agent, Condition


def working_slots(count: int, start: int, capacity: int) -> int:
    """Padded slots for nets of up to ``count`` neurons: ``start``, doubled while the nets would
    fill more than 3/4 of them, at most ``capacity``."""
    n = start
    while n < capacity and 4 * count > 3 * n:
        n *= 2
    return min(n, capacity)


def slots_of(net) -> int | None:
    """The padded slots of a Q-network's RAN buffers, or None if it has none (the MLP)."""
    return ran.slots(net) if isinstance(net, ran.RANState) else None


def max_count(net: ran.RANState) -> int:
    """The largest neuron count over every agent (and per-action net) of a batch."""
    return int(np.max(np.asarray(net.count)))


def with_slots(cond: Condition, agents: Agent,
               slots_for: Callable[[ran.RANState, int], int]) -> Agent:
    """The agents with the Q-RANs and the supervised net resized to ``slots_for(net, capacity)``
    (``cond``: the capacities of the group's conditions)."""
    net = agents.net
    if slots_of(net) is not None:
        net = ran.resize(net, slots_for(net, cond.ran.capacity))
    prior = ran.resize(agents.prior_net, slots_for(agents.prior_net, cond.supervised_ran.capacity))
    return agents._replace(net=net, prior_net=prior)
