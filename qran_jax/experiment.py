"""The experiment engine: Q-RAN trained and evaluated over many seeds in one compiled program.

One *agent* is one (condition, seed) pair. Its whole life is pure JAX: optional supervised layer
(record the linear controller, fit a RAN controller: Section V-B), Q-RAN training for a fixed number
of episodes with auto-reset (Section IV-C), and greedy evaluation of each named controller on a
shared set of start poses. Agents are batched with ``vmap``; the batch axis is sharded over all
devices. Training runs in compiled chunks of agent steps, with a host loop between chunks that
prints progress: a callback inside the vmapped scan would run once per seed.

Random streams are derived with ``fold_in`` from the root seed, the seed index and the step count,
so an agent's numbers do not depend on the batch it runs in, the chunk size or the device count.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qran_jax import controllers, envs, qlearning, ran, sharding
from qran_jax.validate import check_choice, check_int

CONTROLLERS = ("linear", "ran", "qran")
# fold_in tags that separate the random streams of one seed.
_TRAIN, _DEMO, _EVAL, _POSES, _FIRST_RESET, _DEMO_RESET = 0, 1, 2, 3, 4, 5
TRAJ_FIELDS = ("x_mm", "y_mm", "theta_deg", "alpha_deg", "beta_deg", "v_rot_deg_s")


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """What to run.

    Attributes:
      name: label used in progress lines and outputs.
      seeds: independent learners per condition.
      root_seed: the root of every random stream.
      train_episodes: Q-RAN training episodes per seed (each with a fresh start pose).
      eval_poses: evaluation start poses, drawn once and shared by every seed and controller.
      controllers: controllers to evaluate: any of "linear" (eq. 15), "ran" (supervised RAN,
        Section V-B), "qran" (greedy on the learned Q, eq. 4).
      chunk_steps: agent steps per compiled training chunk (progress is printed between chunks).
      trajectory_seeds: seeds whose evaluation trajectories are saved (all seeds' outcomes are).
    """

    name: str = "experiment"
    seeds: int = 64
    root_seed: int = 0
    train_episodes: int = 30
    eval_poses: int = 10
    controllers: tuple[str, ...] = ("linear", "qran")
    chunk_steps: int = 2000
    trajectory_seeds: int = 4

    def __post_init__(self) -> None:
        own = "ExperimentConfig"
        check_int(own, "seeds", self.seeds, 1)
        check_int(own, "root_seed", self.root_seed, 0, 2**31 - 1)
        check_int(own, "train_episodes", self.train_episodes, 0)
        check_int(own, "eval_poses", self.eval_poses, 1)
        check_int(own, "chunk_steps", self.chunk_steps, 1)
        check_int(own, "trajectory_seeds", self.trajectory_seeds, 0)
        if not self.controllers:
            raise ValueError(f"{own}.controllers is empty; allowed: {', '.join(CONTROLLERS)}")
        for name in self.controllers:
            check_choice(own, "controllers", name, CONTROLLERS)


@dataclasses.dataclass(frozen=True)
class SupervisedConfig:
    """The supervised layer of Section V-B.

    Attributes:
      demo_steps: agent steps recorded under the linear controller (with auto-reset).
      epochs: passes of ``ran.fit`` over the recorded samples.
      output_scale: v_rot (deg/s) is divided by this before fitting, so the RAN's error threshold
        reads in units of the action magnitude.
    """

    demo_steps: int = 3000
    epochs: int = 3
    output_scale: float = 8.0

    def __post_init__(self) -> None:
        check_int("SupervisedConfig", "demo_steps", self.demo_steps, 1)
        check_int("SupervisedConfig", "epochs", self.epochs, 1)


jax.tree_util.register_dataclass(
    SupervisedConfig, data_fields=["output_scale"], meta_fields=["demo_steps", "epochs"]
)


class Setup(NamedTuple):
    """Per-agent constants: the condition's parameters and the agent's key."""

    env: envs.EnvParams
    ran: ran.RANConfig
    q: qlearning.QConfig
    sup: SupervisedConfig
    sup_ran: ran.RANConfig
    key: jax.Array  # this seed's key: fold_in(root, seed)
    root: jax.Array  # the root key, shared by all agents (for the shared evaluation poses)


class EpisodeLog(NamedTuple):
    """Per-episode training records, [E] each."""

    success: jax.Array
    steps: jax.Array
    ret: jax.Array
    neurons: jax.Array
    examples: jax.Array
    saturated: jax.Array
    diverged: jax.Array


class Agent(NamedTuple):
    """The carried state of one learner during training."""

    env_state: Any
    obs: jax.Array
    net: ran.RANState
    prior_net: ran.RANState
    steps: jax.Array
    episode: jax.Array
    ep_return: jax.Array
    ep_steps: jax.Array
    diverged: jax.Array
    log: EpisodeLog


def _v_rot(setup: Setup, prior_net: ran.RANState, obs: jax.Array, which: str) -> jax.Array:
    """The continuous rotational velocity (deg/s) of the linear or supervised-RAN controller."""
    if which == "ran":
        return controllers.supervised_ran(
            setup.sup_ran, prior_net, obs, setup.env, setup.sup.output_scale
        )
    return controllers.linear(obs)


def _prior_action(setup: Setup, prior_net, obs, q: jax.Array) -> jax.Array:
    """The behaviour policy's non-random action (eq. 3), an index into the action set."""
    if setup.q.prior == "none":
        return qlearning.greedy_action(q)
    v = _v_rot(setup, prior_net, obs, setup.q.prior)
    return controllers.to_discrete(v, jnp.asarray(setup.q.actions))


def _log_episode(agent: Agent, done, success, net, n_episodes: int) -> EpisodeLog:
    """Writes the finished episode's record at index ``agent.episode`` (nothing if not done)."""
    idx = jnp.where(done, agent.episode, n_episodes)  # out of range: dropped
    values = EpisodeLog(
        success=success, steps=agent.ep_steps + 1, ret=agent.ep_return,
        neurons=net.count, examples=net.n_updates, saturated=net.saturated,
        diverged=agent.diverged,
    )
    return jax.tree.map(lambda buf, v: buf.at[idx].set(v.astype(buf.dtype), mode="drop"),
                        agent.log, values)


def _train_step(setup: Setup, agent: Agent, n_episodes: int) -> Agent:
    """One agent step of Q-RAN training (Section III steps 1-11); frozen after the last episode."""
    key = jax.random.fold_in(jax.random.fold_in(setup.key, _TRAIN), agent.steps)
    k_act, k_env = jax.random.split(key)
    s = envs.learner_input(agent.obs, setup.env)
    q = qlearning.q_values(setup.ran, agent.net, setup.q, s)
    n_eps = agent.episode if setup.q.epsilon_unit == "episode" else agent.steps
    eps = qlearning.exploration_rate(setup.q, n_eps)
    a = qlearning.behaviour_action(
        k_act, _prior_action(setup, agent.prior_net, agent.obs, q), eps, len(setup.q.actions)
    )
    v_rot = jnp.asarray(setup.q.actions)[a]
    obs, env_state, reward, term, trunc, info = envs.auto_reset_step(
        k_env, agent.env_state, v_rot, setup.env
    )
    done = term | trunc
    s_next = envs.learner_input(jnp.where(done, info["final_obs"], obs), setup.env)
    terminal = term | (trunc & (setup.q.timeout == "terminal"))
    net, linfo = qlearning.learn(setup.ran, setup.q, agent.net, s, a, reward, s_next, terminal)
    if setup.ran.decay_unit == "external":
        net = jax.lax.cond(done, lambda n: ran.advance(setup.ran, n), lambda n: n, net)
    diverged = agent.diverged | ~jnp.isfinite(linfo.td_error) | ~jnp.all(jnp.isfinite(q))
    ep_return = agent.ep_return + reward
    new = Agent(
        env_state=env_state, obs=obs, net=net, prior_net=agent.prior_net,
        steps=agent.steps + 1, episode=agent.episode + done.astype(jnp.int32),
        ep_return=jnp.where(done, 0.0, ep_return), ep_steps=jnp.where(done, 0, agent.ep_steps + 1),
        diverged=diverged,
        log=_log_episode(agent._replace(ep_return=ep_return, diverged=diverged), done,
                         info["goal"], net, n_episodes),
    )
    active = agent.episode < n_episodes
    return jax.tree.map(lambda n, o: jnp.where(active, n, o), new, agent)


def _collect_demo(setup: Setup) -> tuple[jax.Array, jax.Array]:
    """Records (learner input, v_rot / scale) under the linear controller (Section V-B)."""
    key = jax.random.fold_in(setup.key, _DEMO)
    obs, state = envs.reset(jax.random.fold_in(setup.key, _DEMO_RESET), setup.env)

    def body(carry, t):
        obs, state = carry
        v = controllers.linear(obs)
        sample = (envs.learner_input(obs, setup.env), v / setup.sup.output_scale)
        obs, state, *_ = envs.auto_reset_step(jax.random.fold_in(key, t), state, v, setup.env)
        return (obs, state), sample

    _, (xs, ys) = jax.lax.scan(body, (obs, state), jnp.arange(setup.sup.demo_steps))
    return xs, ys


def _supervised_net(setup: Setup, needed: bool) -> ran.RANState:
    """The supervised RAN controller, trained on a demonstration, or an empty net if unused."""
    if not needed:
        return ran.init(setup.sup_ran)
    xs, ys = _collect_demo(setup)
    net, _ = ran.fit(setup.sup_ran, xs, ys, epochs=setup.sup.epochs)
    return net


def init_agent(setup: Setup, n_episodes: int, needs_supervised: bool) -> Agent:
    """A fresh learner: empty Q-network (K = 0, Section III) and the first start pose."""
    obs, env_state = envs.reset(jax.random.fold_in(setup.key, _FIRST_RESET), setup.env)
    zeros = lambda dt: jnp.zeros((n_episodes,), dt)  # noqa: E731
    log = EpisodeLog(zeros(bool), zeros(jnp.int32), zeros(jnp.float32), zeros(jnp.int32),
                     zeros(jnp.int32), zeros(bool), zeros(bool))
    return Agent(
        env_state=env_state, obs=obs, net=ran.init(setup.ran),
        prior_net=_supervised_net(setup, needs_supervised),
        steps=jnp.zeros((), jnp.int32), episode=jnp.zeros((), jnp.int32),
        ep_return=jnp.zeros((), jnp.float32), ep_steps=jnp.zeros((), jnp.int32),
        diverged=jnp.zeros((), bool), log=log,
    )


def train_chunk(setup: Setup, agent: Agent, n_steps: int, n_episodes: int) -> Agent:
    """``n_steps`` training steps of one agent as one ``lax.scan``."""
    def body(a, _):
        return _train_step(setup, a, n_episodes), None

    return jax.lax.scan(body, agent, None, length=n_steps)[0]


class Outcome(NamedTuple):
    """The result of one evaluation episode."""

    success: jax.Array
    steps: jax.Array
    failure: jax.Array


def evaluate(setup: Setup, net, prior_net, pose_id: jax.Array, which: str, t_max: int,
             record: bool):
    """One greedy evaluation episode of controller ``which`` from shared start pose ``pose_id``.

    Returns:
      ``Outcome`` and, if ``record``, the trajectory [t_max, len(TRAJ_FIELDS)] with a [t_max]
      mask of the steps before the episode ended.
    """
    pose_key = jax.random.fold_in(jax.random.fold_in(setup.root, _POSES), pose_id)
    noise_key = jax.random.fold_in(jax.random.fold_in(setup.key, _EVAL), pose_id)
    obs, state = envs.reset(pose_key, setup.env)

    def controller(obs):
        if which == "qran":
            s = envs.learner_input(obs, setup.env)
            q = qlearning.q_values(setup.ran, net, setup.q, s)
            return jnp.asarray(setup.q.actions)[qlearning.greedy_action(q)]
        return _v_rot(setup, prior_net, obs, which)

    def body(carry, t):
        obs, state, done, out = carry
        v = controller(obs)
        obs2, state2, _, term, trunc, info = envs.step(jax.random.fold_in(noise_key, t), state, v,
                                                       setup.env)
        row = jnp.stack([info["x"] * 1e3, info["y"] * 1e3, info["theta"], obs2[1],
                         obs2[2], v]) if record else None
        live = ~done
        out = Outcome(out.success | (live & info["goal"]), out.steps + live.astype(jnp.int32),
                      jnp.where(live & (term | trunc), info["failure_reason"], out.failure))
        keep = lambda new, old: jnp.where(live, new, old)  # noqa: E731
        carry = (keep(obs2, obs), jax.tree.map(keep, state2, state), done | term | trunc, out)
        return carry, ((row, live) if record else None)

    init = (obs, state, jnp.zeros((), bool),
            Outcome(jnp.zeros((), bool), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32)))
    if record:
        (_, _, _, out), traj = jax.lax.scan(body, init, jnp.arange(t_max))
        return out, traj
    # Outcomes only: stop when the episode ends (while it runs, its step count is the time t).
    _, _, _, out = jax.lax.while_loop(lambda c: ~c[2] & (c[3].steps < t_max),
                                      lambda c: body(c, c[3].steps)[0], init)
    return out, None


# ----------------------------------------------------------------------------------------------
# Host side: batching, sharding, the chunk loop with progress, and evaluation.


class GroupResult(NamedTuple):
    """Host arrays for the agents of one compile group, leading axis = agent."""

    log: EpisodeLog
    outcomes: dict[str, Outcome]
    trajectories: dict[str, tuple[np.ndarray, np.ndarray]]


def _stack(trees: list) -> Any:
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def make_setups(parts: list, seeds: int, root_seed: int) -> Setup:
    """Per-agent ``Setup`` rows for conditions ``parts`` (all of one compile group) x seeds."""
    cond_ids = np.repeat(np.arange(len(parts)), seeds)
    seed_ids = np.tile(np.arange(seeds), len(parts))
    stacked = _stack([tuple(p) for p in parts])
    per_agent = jax.tree.map(lambda x: x[cond_ids], stacked)
    root = jax.random.key_data(jax.random.key(root_seed))
    keys = np.asarray(jax.vmap(lambda s: jax.random.key_data(
        jax.random.fold_in(jax.random.key(root_seed), s)))(jnp.asarray(seed_ids)))
    roots = np.broadcast_to(np.asarray(root), (len(cond_ids),) + np.shape(root))
    return Setup(*per_agent, key=keys, root=roots)


def _with_keys(setup: Setup) -> Setup:
    """Turns raw key data back into typed keys inside the compiled program."""
    return setup._replace(key=jax.random.wrap_key_data(setup.key),
                          root=jax.random.wrap_key_data(setup.root))


class Progress:
    """Prints one line per training chunk: episodes done, agent steps/s, elapsed, ETA."""

    def __init__(self, name: str, total_episodes: int, stream=sys.stderr):
        self.name, self.total, self.stream = name, total_episodes, stream
        self.start = time.perf_counter()

    def update(self, episodes_done: int, agent_steps: int) -> None:
        elapsed = time.perf_counter() - self.start
        frac = episodes_done / max(self.total, 1)
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        print(f"[{self.name}] train episodes {episodes_done}/{self.total} ({100 * frac:5.1f}%) "
              f"| {agent_steps / max(elapsed, 1e-9):,.0f} agent-steps/s | {elapsed:6.1f}s elapsed "
              f"| ETA {eta:6.1f}s", file=self.stream, flush=True)


@functools.partial(jax.jit, static_argnames=("n_episodes", "needs_sup"))
def _init_batch(setups: Setup, n_episodes: int, needs_sup: bool) -> Agent:
    return jax.vmap(lambda s: init_agent(_with_keys(s), n_episodes, needs_sup))(setups)


@functools.partial(jax.jit, static_argnames=("n_steps", "n_episodes"), donate_argnames="agents")
def _chunk_batch(setups: Setup, agents: Agent, n_steps: int, n_episodes: int) -> Agent:
    return jax.vmap(lambda s, a: train_chunk(_with_keys(s), a, n_steps, n_episodes))(setups, agents)


@functools.partial(jax.jit, static_argnames=("n_poses", "which", "record"))
def _eval_batch(setups: Setup, nets, priors, n_poses: int, which: str, record: bool):
    """Evaluation of every agent (rows) from every shared pose (columns)."""
    def one(s, net, prior):
        s = _with_keys(s)
        return jax.vmap(lambda p: evaluate(s, net, prior, p, which, s.env.t_max, record))(
            jnp.arange(n_poses))

    return jax.vmap(one)(setups, nets, priors)


def run_group(parts: list, exp: ExperimentConfig, progress: Callable[[int, int], None] | None):
    """Trains and evaluates all agents of one compile group; returns a ``GroupResult``."""
    n_agents = len(parts) * exp.seeds
    setups = make_setups(parts, exp.seeds, exp.root_seed)
    n_pad = sharding.padded_size(n_agents)
    setups = sharding.shard(sharding.pad(setups, n_pad), sharding.seed_mesh())
    q_cfg: qlearning.QConfig = parts[0][2]
    needs_sup = q_cfg.prior == "ran" or "ran" in exp.controllers
    n_ep = exp.train_episodes

    agents = _init_batch(setups, n_ep, needs_sup)
    t_max = setups.env.t_max
    max_chunks = -(-n_ep * (t_max + 1) // exp.chunk_steps) + 1
    for _ in range(max_chunks):
        if n_ep == 0 or np.asarray(agents.episode)[:n_agents].min() >= n_ep:
            break
        agents = _chunk_batch(setups, agents, exp.chunk_steps, n_ep)
        if progress is not None:
            progress(int(np.minimum(np.asarray(agents.episode)[:n_agents], n_ep).sum()),
                     int(np.asarray(agents.steps)[:n_agents].sum()))
    outcomes, trajectories = _evaluate_all(setups, agents, exp, n_agents, len(parts))
    log = jax.tree.map(lambda x: x[:n_agents], sharding.gather(agents.log))
    return GroupResult(log, outcomes, trajectories)


def _evaluate_all(setups, agents, exp, n_agents, n_conds):
    """Greedy evaluation of each named controller on the shared poses, for every agent.

    Outcomes are kept for all agents; trajectories only for the first ``trajectory_seeds`` seeds
    of each condition (they are [t_max] long per pose).
    """
    outcomes, trajectories = {}, {}
    k = min(exp.trajectory_seeds, exp.seeds)
    rows = np.concatenate([np.arange(c * exp.seeds, c * exp.seeds + k) for c in range(n_conds)])
    # The trajectory seeds' rows, gathered once for all controllers.
    picked = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[rows]),
                          sharding.gather((setups, agents.net, agents.prior_net))) if k else None
    for which in exp.controllers:
        out, _ = _eval_batch(setups, agents.net, agents.prior_net, exp.eval_poses, which, False)
        outcomes[which] = jax.tree.map(lambda x: x[:n_agents], sharding.gather(out))
        if k:
            _, (traj, mask) = _eval_batch(*picked, exp.eval_poses, which, True)
            trajectories[which] = (np.asarray(traj), np.asarray(mask))
    return outcomes, trajectories


class Results(NamedTuple):
    """Everything a run produced, as host arrays with a leading condition axis.

    Layout (C conditions, S seeds, E training episodes, K controllers, P poses, T seeds with
    trajectories, L = t_max steps, F = len(TRAJ_FIELDS)):
      ``train``: ``EpisodeLog`` of [C, S, E] arrays;
      ``eval``: controller name -> ``Outcome`` of [C, S, P] arrays;
      ``trajectories``: controller name -> ([C, T, P, L, F] float32, [C, T, P, L] bool mask);
      ``labels``: one dict per condition with its sweep values.
    """

    train: EpisodeLog
    eval: dict[str, Outcome]
    trajectories: dict[str, tuple[np.ndarray, np.ndarray]]
    labels: list[dict[str, Any]]


def _condition_parts(cfg) -> tuple:
    return (cfg.env, cfg.ran, cfg.qlearning, cfg.supervised, cfg.supervised_ran)


def run(config, progress: bool = True) -> Results:
    """Runs every condition of ``config`` (a ``qran_jax.config.Config``) and returns ``Results``.

    Conditions that share their static fields are batched into one compiled program; the others
    (e.g. a different ``capacity`` or action set) compile separately.
    """
    from qran_jax.config import conditions

    exp: ExperimentConfig = config.experiment
    conds = conditions(config)
    groups: dict[Any, list[int]] = {}
    for i, (_, cfg) in enumerate(conds):
        groups.setdefault(jax.tree.structure(_condition_parts(cfg)), []).append(i)
    total = len(conds) * exp.seeds * exp.train_episodes
    bar = Progress(exp.name, total) if progress else None
    per_cond: dict[int, tuple] = {}
    done_before, steps_before = 0, 0
    for members in groups.values():
        def report(eps, steps, _d=done_before, _s=steps_before):
            bar.update(_d + eps, _s + steps)

        res = run_group([_condition_parts(conds[i][1]) for i in members], exp,
                        report if bar else None)
        done_before += len(members) * exp.seeds * exp.train_episodes
        steps_before += int(res.log.steps.sum())
        for j, i in enumerate(members):
            rows = slice(j * exp.seeds, (j + 1) * exp.seeds)
            k = min(exp.trajectory_seeds, exp.seeds)
            per_cond[i] = (
                jax.tree.map(lambda x: x[rows], res.log),
                {c: jax.tree.map(lambda x: x[rows], o) for c, o in res.outcomes.items()},
                {c: (t[j * k:(j + 1) * k], m[j * k:(j + 1) * k])
                 for c, (t, m) in res.trajectories.items()},
            )
    order = [per_cond[i] for i in range(len(conds))]
    train = _stack([o[0] for o in order])
    evals = {c: _stack([o[1][c] for o in order]) for c in exp.controllers}
    trajs = {c: (np.stack([o[2][c][0] for o in order]), np.stack([o[2][c][1] for o in order]))
             for c in order[0][2]}
    return Results(train, evals, trajs, [labels for labels, _ in conds])
