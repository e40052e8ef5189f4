"""The host engine: conditions grouped by compile structure, batched, sharded, trained, evaluated.

``build(config)`` resolves a config into a ``Program``: its conditions (the sweep's cartesian
product) grouped so that conditions differing only in traced fields share one compiled program
(``Group``). For each group the program builds the per-agent ``Setup`` rows (condition x seed),
pads and shards them over every device, initializes the agents, trains them in compiled chunks
with a progress line between chunks (a callback inside the vmapped scan would run once per seed),
and evaluates every named controller from the shared start poses, then probes the trained
Q-functions (``policy_probe``). ``run(config)`` does all of it.

The jitted batch functions (``init_batch``, ``chunk_batch``, ``eval_batch``, ``outside_batch``,
``probe_batch``, ``health_batch``) are module-level, so each static shape compiles once per
process whatever the number of programs built.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from qran_jax.learn import qlearning, ran
from qran_jax.run import cpu_tuning, policy_probe, sharding
from qran_jax.run.agent import (
    Agent,
    Condition,
    Outcome,
    PendingReset,
    Setup,
    advance,
    condition_of,
    curve_controllers,
    eval_start,
    eval_step,
    init_agent,
    needs_supervised,
    needs_visits,
    program_names,
    refit,
    reset_done,
    return_bounds,
    task_of,
)
from qran_jax.run.assembly import (
    HEALTH_NAMES,
    PROBE_AXES,
    GroupResult,
    Results,
    assemble,
    split_group,
    stack_trees,
)
from qran_jax.run.config import Config, ConfigError, ExperimentConfig, conditions
from qran_jax.run.progress import Progress
from qran_jax.run.slots import max_count, slots_of, with_slots, working_slots

if TYPE_CHECKING:
    from qran_jax.run.checkpoint import Saver


def make_setups(conds: list[Condition], seeds: int, root_seed: int) -> Setup:
    """Host ``Setup`` rows for ``conds`` (all of one compile group) x seeds, condition-major.

    Keys are raw key data (``jax.random.key_data``) so that the rows can be padded and sharded
    like any array; ``with_keys`` turns them back into typed keys inside the compiled program.
    """
    cond_ids = np.repeat(np.arange(len(conds)), seeds)
    seed_ids = np.tile(np.arange(seeds), len(conds))
    per_agent = jax.tree.map(lambda x: x[cond_ids], stack_trees(list(conds)))
    root = jax.random.key_data(jax.random.key(root_seed))
    keys = np.asarray(jax.vmap(lambda s: jax.random.key_data(
        jax.random.fold_in(jax.random.key(root_seed), s)))(jnp.asarray(seed_ids)))
    roots = np.broadcast_to(np.asarray(root), (len(cond_ids),) + np.shape(root))
    return Setup(cond=per_agent, key=keys, root=roots)


def with_keys(setup: Setup) -> Setup:
    """Turns raw key data back into typed keys inside the compiled program."""
    return setup._replace(key=jax.random.wrap_key_data(setup.key),
                          root=jax.random.wrap_key_data(setup.root))


@cpu_tuning.jit(static_argnames=("n_episodes", "needs_sup", "needs_count"))
def init_batch(setups: Setup, n_episodes: int, needs_sup: bool, needs_count: bool = False
               ) -> Agent:
    """``init_agent`` for every row of ``setups`` (raw keys)."""
    return sharding.per_device(jax.vmap(lambda s: init_agent(with_keys(s), n_episodes,
                                                             needs_sup, needs_count)))(setups)


def reset_slots(batch: int) -> int:
    """Agents reset per step at most without the full-batch fallback (``reset_batch``): an
    episode lasts hundreds of steps, so a step ends about batch / 450 of them."""
    return min(batch, max(8, batch // 32))


def reset_batch(setups: Setup, agents: Agent, pending: PendingReset) -> Agent:
    """``agent.reset_done`` for every agent, computing the resets of the ended episodes only.

    Up to ``reset_slots`` agents are gathered, reset and scattered back; a step that ends more
    episodes resets the whole batch (``lax.cond``). A reset costs about a step of the env (it
    renders the first image, or builds the MJX data), and about one agent in 450 needs one.
    """
    n, slots = pending.done.shape[0], reset_slots(pending.done.shape[0])
    every = lambda a: jax.vmap(reset_done)(setups, a, pending)  # noqa: E731
    if slots >= n:
        return every(agents)

    def some(a: Agent) -> Agent:
        idx = jnp.nonzero(pending.done, size=slots, fill_value=n)[0]  # n: no agent (dropped)
        take = lambda x: x.at[idx].get(mode="clip")  # noqa: E731
        rows = jax.vmap(reset_done)(jax.tree.map(take, setups), jax.tree.map(take, a),
                                    jax.tree.map(take, pending))
        put = lambda x, r: x.at[idx].set(r, mode="drop")  # noqa: E731
        return a._replace(obs=put(a.obs, rows.obs),
                          env_state=jax.tree.map(put, a.env_state, rows.env_state))

    return jax.lax.cond(jnp.sum(pending.done) <= slots, some, every, agents)


@cpu_tuning.jit(static_argnames=("n_steps", "n_episodes"), donate_argnames="agents")
def chunk_batch(setups: Setup, agents: Agent, n_steps: int, n_episodes: int,
                limit: jax.Array | None = None) -> Agent:
    """``n_steps`` of ``agent.train_step`` for every agent; ``agents`` is donated. ``limit``:
    the episodes after which an agent waits (a learning curve's point; None: ``n_episodes``).

    The step is ``agent.advance`` over the batch, then ``reset_batch``: ``agent.train_step``
    scanned per agent (up to XLA's rounding: it fuses the two programs differently), with resets
    only where an episode ended.
    """
    def local(setups: Setup, agents: Agent) -> Agent:
        keyed = with_keys(setups)

        def body(a: Agent, _) -> tuple[Agent, None]:
            a, pending = jax.vmap(lambda s, x: advance(s, x, n_episodes, limit))(keyed, a)
            return reset_batch(keyed, a, pending), None

        return jax.lax.scan(body, agents, None, length=n_steps)[0]

    return sharding.per_device(local)(setups, agents)


@cpu_tuning.jit(donate_argnames="agents")
def refit_batch(setups: Setup, agents: Agent) -> Agent:
    """``agent.refit`` for every agent (a batch learner's solve over its own transitions);
    ``agents`` is donated. On a CPU the agents of a device are solved one after another
    (``lax.map``): a batched LU solve hands its batch to the CPU's thread pool, which two CPU
    devices running at once deadlock on (jaxlib 0.10); elsewhere they are solved as a batch."""
    one = lambda row: refit(with_keys(row[0]), row[1])  # noqa: E731

    def local(setups: Setup, agents: Agent) -> Agent:
        if jax.default_backend() == "cpu":
            return jax.lax.map(one, (setups, agents))
        return jax.vmap(lambda s, a: one((s, a)))(setups, agents)

    return sharding.per_device(local)(setups, agents)


@cpu_tuning.jit(static_argnames=("n_poses", "names"))
def eval_batch(setups: Setup, nets, priors, index: jax.Array, rows: jax.Array, n_poses: int,
               names: tuple[str, ...], visits: jax.Array | None = None):
    """Greedy evaluation of controller ``names[index]`` for every agent from every shared pose
    (``visits``: the agents' SPIBB counts, ``Agent.visits``, which "qran_spibb" reads).

    One program for all controllers (``index`` is traced) and for outcomes and trajectories:
    the steps run for all episodes at once until every one has ended (or ``t_max``), and the
    rows of agents ``rows`` are kept at each step. Each device runs its own agents
    (``sharding.per_device``) and keeps the k rows of ``rows`` as its own: those of its agents
    carry their steps, the others an empty mask (``trajectory_slots`` picks the right ones).

    Returns:
      (``Outcome`` of [agents, P], trajectories [D k, P, t_max, F] (the task's
      ``trajectory_fields``) and their [D k, P, t_max] mask of the steps before each episode
      ended), k = ``len(rows)``, D the device count.
    """
    local = functools.partial(_eval_local, n_poses=n_poses, names=names)
    return sharding.per_device(local, replicated=(3, 4))(setups, nets, priors, index, rows,
                                                         visits)


def _eval_local(setups: Setup, nets, priors, index: jax.Array, rows: jax.Array, visits,
                n_poses: int, names: tuple[str, ...]):
    """``eval_batch`` on one device's agents."""
    keyed = jax.vmap(with_keys)(setups)
    t_max = setups.cond.env.t_max
    n_local = jax.tree.leaves(setups)[0].shape[0]
    own = rows - sharding.row_offset(n_local)
    mine = ((own >= 0) & (own < n_local))[:, None]
    own = jnp.clip(own, 0, n_local - 1)
    start = jax.vmap(lambda s: jax.vmap(lambda p: eval_start(s, p))(jnp.arange(n_poses)))(keyed)
    step = jax.vmap(jax.vmap(lambda s, n, pr, v, c, t: eval_step(s, n, pr, c, t, names, index,
                                                                  v),
                             in_axes=(None, None, None, None, 0, None)),
                    in_axes=(0, 0, 0, 0, 0, None))
    k = rows.shape[0]
    fields = task_of(setups.cond).trajectory_fields
    traj = jnp.zeros((t_max, k, n_poses, len(fields)), jnp.result_type(float))
    mask = jnp.zeros((t_max, k, n_poses), bool)

    def body(loop):
        t, carry, traj, mask = loop
        live = ~carry.done[own] & mine
        carry, row = step(keyed, nets, priors, visits, carry, t)
        return (t + 1, carry, traj.at[t].set(row[own]), mask.at[t].set(live))

    _, carry, traj, mask = jax.lax.while_loop(
        lambda loop: (loop[0] < t_max) & jnp.any(~loop[1].done), body,
        (jnp.zeros((), jnp.int32), start, traj, mask))
    return carry.out, (jnp.moveaxis(traj, 0, 2), jnp.moveaxis(mask, 0, 2))


def trajectory_slots(rows: np.ndarray, n_agents: int) -> np.ndarray:
    """Where ``eval_batch``'s trajectories hold each of ``rows`` (of ``n_agents`` padded
    agents): device d's k rows come d-th, and agent r is on device r // (n_agents / D)."""
    n_local = n_agents // jax.device_count()
    return (np.asarray(rows) // n_local) * len(rows) + np.arange(len(rows))


@cpu_tuning.jit
def outside_batch(setups: Setup, nets) -> jax.Array:
    """[rows] share of each agent's active neurons centred outside the input box."""
    return sharding.per_device(jax.vmap(
        lambda s, n: policy_probe.centres_outside_box(s.cond.ran, n, s.cond.q)))(setups, nets)


@cpu_tuning.jit(static_argnames=("n_grid",))
def health_batch(setups: Setup, nets, health, n_grid: int) -> dict[str, jax.Array]:
    """``policy_probe.health`` of every row: [rows] measures and flags (``HEALTH_NAMES``)."""
    task = task_of(setups.cond)
    return sharding.per_device(jax.vmap(lambda s, n, h: policy_probe.health(
        task, s.cond.ran, n, s.cond.q, s.cond.env, h, n_grid)))(setups, nets, health)


@cpu_tuning.jit(static_argnames=("n_grid",))
def probe_batch(setups: Setup, nets, alpha_deg, beta_deg, mask, n_grid: int):
    """Q grid and greedy/prior agreement over visited states for every row.

    Args:
      setups, nets: [rows] setups and trained Q-networks.
      alpha_deg, beta_deg, mask: [rows, N] visited alpha_hat, beta_hat (deg) and their mask.
      n_grid: grid nodes per axis.

    Returns:
      (q [rows, G, G, A], agreement [rows], NaN where a row has no visited state).
    """
    def one(s, net, a, b, m):
        c = s.cond
        q, _, _ = policy_probe.q_grid(c.ran, net, c.q, c.env, n_grid)
        return q, policy_probe.agreement(c.ran, net, c.q, c.env, c.controller, a, b, m)

    return jax.vmap(one)(setups, nets, alpha_deg, beta_deg, mask)



@dataclasses.dataclass(frozen=True)
class Group:
    """Conditions that share one compiled program (they differ only in traced fields).

    Attributes:
      indices: the conditions' positions in ``Program.labels``.
      conditions: their parameters.
      needs_supervised: the supervised RAN controller is trained (prior "ran" or evaluated).
      needs_visits: the agents count their transitions for SPIBB (``agent.needs_visits``).
    """

    indices: tuple[int, ...]
    conditions: tuple[Condition, ...]
    needs_supervised: bool
    needs_visits: bool = False


@dataclasses.dataclass(frozen=True)
class Program:
    """A resolved experiment: what to run and the compile groups to run it in (see ``build``)."""

    experiment: ExperimentConfig
    labels: tuple[dict[str, Any], ...]
    groups: tuple[Group, ...]

    @property
    def traj_fields(self) -> tuple[str, ...]:
        """The columns of the evaluation trajectories (the task's ``trajectory_fields``)."""
        return task_of(self.groups[0].conditions[0]).trajectory_fields

    @property
    def n_agents(self) -> int:
        """Agents over all conditions: conditions x seeds."""
        return len(self.labels) * self.experiment.seeds

    def setups(self, group: Group) -> Setup:
        """The group's ``Setup`` rows, padded to the device count and sharded over the seed axis."""
        return sharding.spread(make_setups(list(group.conditions), self.experiment.seeds,
                                           self.experiment.root_seed))

    def init(self, group: Group, setups: Setup) -> Agent:
        """Fresh agents for the group's (sharded) ``setups``."""
        return init_batch(setups, self.experiment.train_episodes, group.needs_supervised,
                          group.needs_visits)

    def chunk(self, setups: Setup, agents: Agent, until: int | None = None) -> Agent:
        """One compiled training chunk of ``experiment.chunk_steps`` (``agents`` is donated);
        the agents wait after ``until`` episodes (all of them if None; a traced limit: one
        program for every point of ``waits``)."""
        exp = self.experiment
        limit = jnp.int32(exp.train_episodes if until is None else until)
        return chunk_batch(setups, agents, exp.chunk_steps, exp.train_episodes, limit)

    def waits(self, group: Group) -> tuple[int, ...]:
        """The training episodes at which every agent of the group waits for the others: the
        learning curve's points (``experiment.eval_at``) and a batch learner's refit points
        (``qlearning.refit_every``)."""
        exp, every = self.experiment, group.conditions[0].q.refit_every
        return tuple(sorted({*exp.eval_at, *(range(every, exp.train_episodes, every)
                                             if every else ())}))

    def refit(self, group: Group, setups: Setup, agents: Agent) -> Agent:
        """The agents with a batch learner solved over its transitions (``refit_batch``;
        ``agents`` is donated); the others as they are (nothing compiled)."""
        if group.conditions[0].q.approximator not in qlearning.BATCH_LEARNERS:
            return agents
        return refit_batch(setups, agents)

    @property
    def needs_x64(self) -> bool:
        """Some condition asks for float64 RAN buffers (``ran.dtype`` or ``supervised_ran.dtype``)."""
        return any("float64" in (c.ran.dtype, c.supervised_ran.dtype)
                   for g in self.groups for c in g.conditions)

    def precision(self) -> contextlib.AbstractContextManager:
        """JAX's 64-bit mode for the run if ``needs_x64``, else nothing (``run`` enters it)."""
        return jax.enable_x64(True) if self.needs_x64 else contextlib.nullcontext()

    def _check_x64(self) -> None:
        """Float64 buffers without 64-bit mode would silently be float32: refuse."""
        if self.needs_x64 and jax.dtypes.canonicalize_dtype(np.float64) != np.float64:
            raise ConfigError("ran.dtype = 'float64' needs JAX's 64-bit mode: train inside "
                              "`with program.precision():` (Program.run and qran run do)")

    def max_chunks(self, group: Group) -> int:
        """An upper bound on the chunks the group's training takes (every episode at t_max)."""
        exp = self.experiment
        steps = exp.train_episodes * (group.conditions[0].env.t_max + 1)
        return -(-steps // exp.chunk_steps) + 1

    def train(self, group: Group, setups: Setup,
              progress: Callable[[int, int], None] | None = None,
              start: tuple[int, Agent] | None = None,
              on_chunk: Callable[[int, Agent], None] | None = None,
              until: int | None = None) -> Agent:
        """Initializes and trains the group's agents until every one has finished its episodes.

        With ``experiment.start_capacity`` > 0 the Q-RANs train in padded buffers of that many
        slots that double between chunks as the nets grow (``grow_chunk``), and the frozen
        supervised net is cut to the slots it uses; the agents returned (and passed to
        ``on_chunk``) then have the working slots, and ``full_slots`` pads them back.

        Args:
          group, setups: the compile group and its (sharded) setups.
          progress: called with (episodes done, agent steps) after every chunk.
          start: (chunks already run, the agents after them) to continue from, e.g. a
            checkpoint (``restore``), instead of fresh agents.
          on_chunk: called with (chunks run, agents) after every chunk (checkpoints).
          until: train only until every agent has finished this many episodes (a learning
            curve's point, ``experiment.eval_at``); None: all of them.
        """
        self._check_x64()
        exp, n_real = self.experiment, len(group.conditions) * self.experiment.seeds
        n_ep = exp.train_episodes if until is None else until
        first, agents = start if start is not None else (0, self.init(group, setups))
        agents = self._fit_slots(group, agents)
        for i in range(first, self.max_chunks(group)):
            if n_ep == 0 or np.asarray(agents.episode)[:n_real].min() >= n_ep:
                break
            agents = self.grow_chunk(group, setups, agents, until)
            if progress is not None:
                progress(int(np.minimum(np.asarray(agents.episode)[:n_real], n_ep).sum()),
                         int(np.asarray(agents.steps)[:n_real].sum()))
            if on_chunk is not None:
                on_chunk(i + 1, agents)
        return agents

    def grow_chunk(self, group: Group, setups: Setup, agents: Agent,
                   until: int | None = None) -> Agent:
        """``chunk`` in working slots for the agents' counts (``working_slots``).

        A chunk in which some net would grow past its slots (its ``count`` exceeds them: the
        insertion was dropped) is run again from its start in twice the slots, so no insertion is
        ever lost and ``ran.capacity`` alone bounds the nets (saturation as in full buffers). The
        slots are a function of the carry alone, so a resumed run computes as the first did.
        Without ``experiment.start_capacity`` it is ``chunk``.
        """
        cap = group.conditions[0].ran.capacity
        agents = self._fit_slots(group, agents)
        slots = slots_of(agents.net)
        while slots is not None and slots < cap:
            trained = self.chunk(setups, jax.tree.map(jnp.copy, agents), until)  # no donation
            if max_count(trained.net) <= slots:
                return trained
            slots = min(2 * slots, cap)
            agents = agents._replace(net=ran.resize(agents.net, slots))
        return self.chunk(setups, agents, until)

    def _fit_slots(self, group: Group, agents: Agent) -> Agent:
        """The agents with every RAN in the working slots for its counts (``working_slots``)."""
        start = self.experiment.start_capacity
        if not start:
            return agents
        return with_slots(group.conditions[0], agents,
                           lambda net, cap: working_slots(max_count(net), start, cap))

    def full_slots(self, group: Group, agents: Agent) -> Agent:
        """The agents with every RAN back in buffers of its configured capacity (checkpoints)."""
        if not self.experiment.start_capacity:
            return agents
        return with_slots(group.conditions[0], agents, lambda net, cap: cap)

    def restore(self, group: Group, setups: Setup, leaves: list[np.ndarray]) -> Agent:
        """The group's agents from a checkpoint's flattened carry of the real agents' rows.

        Raises:
          CheckpointError: the leaves do not fit this program's agents (count, shape, dtype).
        """
        from qran_jax.run.checkpoint import CheckpointError

        shapes = jax.eval_shape(lambda s: self.init(group, s), setups)
        expected = jax.tree.leaves(shapes)
        n_real = len(group.conditions) * self.experiment.seeds
        fits = len(leaves) == len(expected) and all(
            x.shape == (n_real, *e.shape[1:]) and x.dtype == e.dtype
            for x, e in zip(leaves, expected, strict=True))
        if not fits:
            raise CheckpointError("the checkpoint's agents do not fit this program (another "
                                  "version of qran_jax?); start over with --force")
        tree = jax.tree.unflatten(jax.tree.structure(shapes), leaves)
        return sharding.shard(sharding.pad(tree, expected[0].shape[0]), sharding.seed_mesh())

    def _train_saved(self, index: int, group: Group, setups: Setup,
                     progress: Callable[[int, int], None] | None, saver: Saver) -> Agent:
        """``train`` from the checkpoint's carry of group ``index`` (if any), saving as it goes."""
        n_real = len(group.conditions) * self.experiment.seeds

        def real_rows(agents: Agent) -> Callable[[], Agent]:
            return lambda: jax.tree.map(lambda x: x[:n_real],
                                        sharding.gather(self.full_slots(group, agents)))

        stored = saver.restored(index)
        start = None if stored is None else (stored[0], self.restore(group, setups, stored[1]))
        ran = [0 if start is None else start[0]]

        def on_chunk(chunk: int, agents: Agent) -> None:
            ran[0] = chunk
            saver.after_chunk(index, chunk, real_rows(agents))

        agents = self.train(group, setups, progress, start, on_chunk)
        saver.group_trained(index, ran[0], real_rows(agents))
        return agents

    def evaluate(self, group: Group, setups: Setup, agents: Agent,
                 controllers: Sequence[str] | None = None):
        """Greedy evaluation of each named controller (``controllers``, by default the
        experiment's) on the shared poses, for every agent.

        Outcomes are kept for all agents; trajectories only for the first ``trajectory_seeds``
        seeds of each condition (they are [t_max] long per pose).

        Returns:
          (outcomes, trajectories): controller -> ``Outcome`` of [agents, P] host arrays, and
          controller -> ([rows, P, t_max, F], [rows, P, t_max]) for the trajectory rows.
        """
        exp, n_real = self.experiment, len(group.conditions) * self.experiment.seeds
        rows = jnp.asarray(self._trajectory_row_ids(group))
        names = program_names(exp.controllers, group.conditions[0].q.prior)
        outcomes, trajectories = {}, {}
        for which in exp.controllers if controllers is None else controllers:
            out, (traj, mask) = eval_batch(setups, agents.net, agents.prior_net,
                                           jnp.int32(names.index(which)), rows, exp.eval_poses,
                                           names, agents.visits)
            outcomes[which] = jax.tree.map(lambda x: x[:n_real], sharding.gather(out))
            if len(rows):
                slots = trajectory_slots(rows, jax.tree.leaves(setups)[0].shape[0])
                traj, mask = sharding.gather((traj, mask))  # each device holds its k rows
                trajectories[which] = (traj[slots], mask[slots])
        return outcomes, trajectories

    def _trajectory_row_ids(self, group: Group) -> np.ndarray:
        """The rows of the first ``trajectory_seeds`` seeds of each condition."""
        exp = self.experiment
        k = exp.kept_seeds
        return np.concatenate([np.arange(c * exp.seeds, c * exp.seeds + k)
                               for c in range(len(group.conditions))]).astype(np.int32)

    def _trajectory_rows(self, group: Group, tree):
        """``tree``'s rows of the trajectory seeds (``_trajectory_row_ids``), as device arrays."""
        rows = self._trajectory_row_ids(group)
        return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[rows]), sharding.gather(tree))

    def probe(self, group: Group, setups: Setup, agents: Agent,
              trajectories: dict[str, tuple[np.ndarray, np.ndarray]],
              n_grid: int = policy_probe.GRID) -> dict[str, np.ndarray]:
        """Probes the trained Q-functions of the group (``policy_probe``).

        Visited states are the alpha_hat, beta_hat columns of the recorded evaluation
        trajectories of "linear" if it was evaluated, else of "qran" (none: agreement is NaN).
        A task without the docking task's policy grid (``Task.policy_grid``) gets the
        centres and health measures alone.

        Returns:
          ``centres_outside`` [agents] float32; ``q_grid`` [rows, G, G, A] and ``agreement``
          [rows] float32 for the trajectory rows (as ``evaluate``); ``grid_alpha_deg`` and
          ``grid_beta_deg`` [conditions, G]; ``_health``'s (see ``PROBE_AXES``).
        """
        n_real = len(group.conditions) * self.experiment.seeds
        outside = sharding.gather(outside_batch(setups, agents.net))[:n_real]
        out = {"centres_outside": outside.astype(np.float32),
               **self._health(group, setups, agents, n_grid)}
        if not task_of(group.conditions[0]).policy_grid:  # a task without docking's angles
            return out
        axes = [policy_probe.grid_axes(c.env, n_grid) for c in group.conditions]
        out["grid_alpha_deg"] = np.stack([np.asarray(a) for a, _ in axes])
        out["grid_beta_deg"] = np.stack([np.asarray(b) for _, b in axes])
        out.update(self._probe_rows(group, *self._trajectory_rows(group, (setups, agents.net)),
                                    trajectories, n_grid))
        return out

    def _probe_rows(self, group: Group, setups: Setup, nets: Any,
                    trajectories: dict[str, tuple[np.ndarray, np.ndarray]],
                    n_grid: int = policy_probe.GRID) -> dict[str, np.ndarray]:
        """``q_grid`` and ``agreement`` (``probe``) of the trajectory rows, whose ``setups`` and
        Q-networks ``nets`` are given."""
        exp = self.experiment
        k = exp.kept_seeds
        n_actions = len(group.conditions[0].q.actions)
        if not k:
            return {"q_grid": np.zeros((0, n_grid, n_grid, n_actions), np.float32),
                    "agreement": np.zeros((0,), np.float32)}
        n_rows, fields = k * len(group.conditions), task_of(group.conditions[0]).trajectory_fields
        which = next((c for c in ("linear", "qran") if c in trajectories), None)
        if which is None:
            states = np.zeros((n_rows, 1, len(fields)), np.float32)
            mask = np.zeros((n_rows, 1), bool)
        else:
            traj, mask = trajectories[which]
            states, mask = traj.reshape(n_rows, -1, traj.shape[-1]), mask.reshape(n_rows, -1)
        alpha = states[..., fields.index("alpha_deg")]
        beta = states[..., fields.index("beta_deg")]
        q, agree = probe_batch(setups, nets, alpha, beta, mask, n_grid)
        return {"q_grid": np.asarray(q, np.float32), "agreement": np.asarray(agree, np.float32)}

    def _health(self, group: Group, setups: Setup, agents: Agent,
                n_grid: int) -> dict[str, np.ndarray]:
        """The health measures: ``health_<name>`` [agents] (``HEALTH_NAMES``) and
        ``return_bounds`` [conditions, 2] (lo, hi of ``learner_health.return_bounds``)."""
        n_real = len(group.conditions) * self.experiment.seeds
        measures = sharding.gather(health_batch(setups, agents.net, agents.health, n_grid))
        out = {f"health_{name}": np.asarray(measures[name])[:n_real] for name in HEALTH_NAMES}
        out["return_bounds"] = np.stack([np.asarray(return_bounds(c), np.float32)
                                         for c in group.conditions])
        return out

    def run_group(self, group: Group,
                  progress: Callable[[int, int], None] | None = None,
                  saver: Saver | None = None, index: int = 0) -> GroupResult:
        """Trains, evaluates and probes all agents of one compile group.

        With a ``saver`` (``checkpoint.Saver``), training starts from its stored carry of group
        ``index`` (the group's position in ``groups``) and writes checkpoints as it goes.
        """
        setups = self.setups(group)
        curves = None
        if self.waits(group):
            if saver is not None:
                raise ConfigError("[experiment] eval_at, [qlearning] refit_every: runs that "
                                  "wait at points are not checkpointed yet; allowed with them: "
                                  "--checkpoint-every 0, no --resume")
            agents, curves = self.train_curve(group, setups, progress)
        else:
            agents = (self.train(group, setups, progress) if saver is None
                      else self._train_saved(index, group, setups, progress, saver))
        agents = self.refit(group, setups, agents)
        outcomes, trajectories = self.evaluate(group, setups, agents)
        # In full buffers the probe's grids are the numbers of a fixed capacity (``full_slots``),
        # and the saved nets have one shape per config, whatever the slots training grew to.
        full = self.full_slots(group, agents)
        probe = self.probe(group, setups, full, trajectories)
        nets = jax.device_get(self._trajectory_rows(group, (full.net, full.prior_net)))
        n_real = len(group.conditions) * self.experiment.seeds
        log = jax.tree.map(lambda x: x[:n_real], sharding.gather(agents.log))
        return GroupResult(log, outcomes, trajectories, probe, nets, curves)

    def train_curve(self, group: Group, setups: Setup,
                    progress: Callable[[int, int], None] | None = None
                    ) -> tuple[Agent, dict[str, Outcome]]:
        """``train`` with a stop at each of ``waits``: the agents wait there (``chunk``'s limit)
        until every one has reached it; a batch learner is solved (``refit``) and, at a point
        of ``experiment.eval_at``, the learned controllers (``curve_controllers``) are
        evaluated; then they go on from where they were. Returns the trained agents (not
        solved after the last episode) and controller -> ``Outcome`` of [agents, K, P] host
        arrays (None without ``eval_at``)."""
        agents, points = None, []
        for until in self.waits(group):
            agents = self.train(group, setups, progress, None if agents is None else (0, agents),
                                until=until)
            agents = self.refit(group, setups, agents)
            if until in self.experiment.eval_at:
                points.append(self.evaluate(group, setups, agents,
                                            curve_controllers(self.experiment.controllers))[0])
        agents = self.train(group, setups, progress, None if agents is None else (0, agents))
        curves = {c: jax.tree.map(lambda *xs: np.stack(xs, axis=1), *(p[c] for p in points))
                  for c in points[0]} if points else None
        return agents, curves

    def reuse(self, group: Group, done: GroupResult, done_k: int) -> GroupResult:
        """The group's results cut from ``done``, a finished group of the same conditions,
        seeds and keys (the same training and evaluation to the bit) that evaluated at least
        this program's controllers and kept ``done_k`` trajectory seeds per condition, at
        least as many as this program keeps.

        Outcomes, trajectories and saved nets are cut to this program's controllers and
        trajectory seeds. The Q grid and the agreement are probed again on the saved nets: the
        agreement's states are "linear"'s trajectories where it is evaluated (``probe``).
        """
        exp, n_cond = self.experiment, len(group.conditions)
        k = exp.kept_seeds

        def cut(x: np.ndarray) -> np.ndarray:  # the first k of each condition's done_k rows
            x = np.asarray(x)
            return x.reshape(n_cond, done_k, *x.shape[1:])[:, :k].reshape(-1, *x.shape[1:])

        trajectories = {c: (cut(t), cut(m)) for c, (t, m) in done.trajectories.items()
                        if c in exp.controllers}
        nets = jax.tree.map(cut, done.nets)
        probe = {n: v for n, v in done.probe.items() if PROBE_AXES[n] != "trajectory_seeds"}
        if "q_grid" in done.probe:
            setups = self._trajectory_rows(group, self.setups(group))
            probe.update(self._probe_rows(group, setups, nets[0], trajectories))
        return GroupResult(done.log, {c: done.outcomes[c] for c in exp.controllers},
                           trajectories, probe, nets, done.curves)

    def run(self, progress: bool = True, saver: Saver | None = None) -> Results:
        """Runs every group and returns ``Results`` in the order of ``labels``.

        The whole run is in JAX's 64-bit mode if some condition asks for float64 (``precision``).
        With a ``saver`` (``checkpoint.Saver``) it resumes from and writes checkpoints.
        """
        with self.precision():
            return self._run(progress, saver)

    def _run(self, progress: bool, saver: Saver | None) -> Results:
        """``run``'s body: every group in order, with one progress line per chunk."""
        exp = self.experiment
        bar = Progress(exp.name, self.n_agents * exp.train_episodes) if progress else None
        per_cond: dict[int, tuple] = {}
        done_before, steps_before = 0, 0
        for index, group in enumerate(self.groups):
            def report(eps, steps, _d=done_before, _s=steps_before):
                bar.update(_d + eps, _s + steps)

            res = self.run_group(group, report if bar else None, saver, index)
            done_before += len(group.indices) * exp.seeds * exp.train_episodes
            steps_before += int(res.log.steps.sum())
            per_cond.update(split_group(res, group, exp))
        return assemble(per_cond, self.labels, exp.controllers, self.traj_fields)


def build(config: Config) -> Program:
    """Resolves ``config`` into a ``Program``: its conditions and their compile groups.

    Conditions that share their static fields (pytree structure) are batched into one compiled
    program; the others (e.g. a different ``capacity`` or action set) form groups of their own.
    """
    exp = config.experiment
    conds = conditions(config)
    by_structure: dict[Any, list[int]] = {}
    parts = [condition_of(cfg) for _, cfg in conds]
    for i, cond in enumerate(parts):
        by_structure.setdefault(jax.tree.structure(cond), []).append(i)
    groups = tuple(
        Group(tuple(members), tuple(parts[i] for i in members),
              needs_supervised(parts[members[0]], exp.controllers),
              needs_visits(parts[members[0]], exp.controllers))
        for members in by_structure.values()
    )
    return Program(exp, tuple(labels for labels, _ in conds), groups)


def run(config: Config, progress: bool = True, saver: Saver | None = None) -> Results:
    """Runs every condition of ``config`` and returns ``Results`` (``build(config).run()``)."""
    return build(config).run(progress, saver)
