"""One learner's whole life as pure JAX: supervised layer, Q-RAN training, greedy evaluation.

An *agent* is one (condition, seed) pair. ``init_agent`` builds it (optionally recording the linear
controller and fitting the supervised RAN controller of Section V-B), ``train_step`` is one agent
step of Q-RAN training (Section III steps 1-11, auto-reset as in Section IV-C: ``advance`` then
``reset_done``, which the engine runs apart), and ``evaluate`` runs one greedy episode of a named
controller from a start pose shared by every seed. Nothing here batches, shards or prints:
``engine`` does that.

Random streams are derived with ``fold_in`` from the seed's key, a stream tag and the step count,
so an agent's random draws depend neither on the batch it runs in, nor on the chunk size, nor on
the device count (its floats do, up to rounding: README, "Reproducibility").
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from qran_jax import tasks
from qran_jax.learn import batch, learner_health, qlearning, ran, spibb
from qran_jax.run.config import DISCRETE, FALLBACK, SPIBB, Config, SupervisedConfig
from qran_jax.tasks import protocol

# fold_in tags that separate the random streams of one seed.
TRAIN, DEMO, EVAL, POSES, FIRST_RESET, DEMO_RESET, Q_INIT = 0, 1, 2, 3, 4, 5, 6
LEARN = 7  # folded into a training step's key: the learner's own randomness (double Q's coin)


class Condition(NamedTuple):
    """The parameters of one experimental condition (the sweepable sections of a config)."""

    env: Any  # the task's parameters (``[env]``; their ``task`` names the task)
    ran: ran.RANConfig
    q: qlearning.QConfig
    supervised: SupervisedConfig
    supervised_ran: ran.RANConfig
    controller: Any  # the task's prior-controller parameters ([controller])


def condition_of(config: Config) -> Condition:
    """The ``Condition`` of a single-condition config (one element of ``config.conditions``)."""
    return Condition(env=config.env, ran=config.ran, q=config.qlearning,
                     supervised=config.supervised, supervised_ran=config.supervised_ran,
                     controller=config.controller)


class Setup(NamedTuple):
    """Per-agent constants: the condition's parameters and the agent's keys (typed keys)."""

    cond: Condition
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


class Option(NamedTuple):
    """The action held under a decision period K (``QConfig.decision_period``, the semi-MDP).

    With K = 1 (the paper) it is carried and never read.
    """

    held: jax.Array  # int32 index of the action being held
    left: jax.Array  # int32 steps it is still to be held; 0: the next step decides
    s0: jax.Array  # [m] the learner's state at the decision
    ret: jax.Array  # the reward since the decision, sum_i gamma^i r_i
    k: jax.Array  # int32 steps since the decision


def init_option(cond: Condition) -> Option:
    """No action held: the first step decides."""
    zero = jnp.zeros((), jnp.int32)
    return Option(zero, zero, jnp.zeros((state_dim(cond),), jnp.result_type(float)),
                  jnp.zeros((), jnp.result_type(float)), zero)


def option_action(c: Condition, opt: Option, a_new: jax.Array, s: jax.Array
                  ) -> tuple[jax.Array, Option]:
    """The action of this step under the decision period: the behaviour policy's new choice
    ``a_new`` at a decision (then held K steps from state ``s``), else the held one."""
    decide = opt.left <= 0
    pick = lambda new, old: jnp.where(decide, new, old)  # noqa: E731
    held = pick(a_new, opt.held)
    return held, Option(held, pick(c.q.decision_period, opt.left),
                        pick(s.astype(opt.s0.dtype), opt.s0), pick(0.0, opt.ret).astype(
                            opt.ret.dtype), pick(0, opt.k))


def option_learn(c: Condition, net: qlearning.QNet, opt: Option, reward: jax.Array,
                 obs_next: jax.Array, term: jax.Array, trunc: jax.Array, key: jax.Array):
    """One step of a held action: its reward added (discounted), and at the option's end (K
    steps, or the episode's) the transition (s0, a, sum gamma^i r_i, s') learned with gamma^k.

    Returns:
      (net, ``qlearning.LearnInfo`` (zero error and no insertion between decisions), option).
    """
    ret = opt.ret + c.q.gamma ** opt.k * reward
    k, left = opt.k + 1, opt.left - 1
    end = (left <= 0) | term | trunc
    learned, linfo = _learn(c, net, opt.s0, opt.held, ret, obs_next, term, trunc, key,
                            c.q.gamma ** k)
    net = jax.tree.map(lambda new, old: jnp.where(end, new, old), learned, net)
    linfo = linfo._replace(td_error=jnp.where(end, linfo.td_error, 0.0),
                           inserted=end & linfo.inserted, refused=end & linfo.refused)
    return net, linfo, Option(opt.held, jnp.where(end, 0, left), opt.s0, ret.astype(
        opt.ret.dtype), k)


class Agent(NamedTuple):
    """The carried state of one learner during training.

    ``net`` is the Q-network (``qlearning.QNet``: a RAN, per-action RANs or an MLP); ``health``
    counts what the health measures need (``learner_health.HealthLog``; it changes no other number);
    ``option`` is the action held under a decision period (``Option``); ``replay`` the
    agent's own transitions for a batch learner (``batch.Replay``; no rows for the others);
    ``visits`` SPIBB's counts of its transitions per grid cell and action (``spibb.init``;
    zero size unless ``behaviour_spibb`` or "qran_spibb" reads them: ``needs_visits``).
    """

    env_state: Any
    obs: jax.Array
    net: qlearning.QNet
    prior_net: ran.RANState
    steps: jax.Array
    episode: jax.Array
    ep_return: jax.Array
    ep_steps: jax.Array
    diverged: jax.Array
    log: EpisodeLog
    health: learner_health.HealthLog
    option: Option
    replay: batch.Replay
    visits: jax.Array


def task_of(cond: Condition) -> protocol.Task:
    """The task of ``cond`` (its ``[env] task``; static: a compiled program has one)."""
    return tasks.get(cond.env.task)


def return_bounds(cond: Condition) -> tuple[jax.Array, jax.Array]:
    """``learner_health.return_bounds`` of the condition's learner on its task."""
    return learner_health.return_bounds(cond.q, task_of(cond).reward_levels(cond.env))


def learner_state(cond: Condition, obs: jax.Array) -> jax.Array:
    """The learner's state from an observation (the task's box, ``QConfig.state``'s form)."""
    return task_of(cond).learner_state(obs, cond.env, cond.q.state)


def state_dim(cond: Condition) -> int:
    """The dimension of the learner's state on the condition's task (from a reset's shape)."""
    obs = jax.eval_shape(lambda k: task_of(cond).reset(k, cond.env)[0], jax.random.key(0))
    return jax.eval_shape(lambda o: learner_state(cond, o), obs).shape[-1]


def net_shapes(cond: Condition) -> tuple[Any, Any]:
    """The shapes of a condition's (Q-network, supervised net), as ``jax.eval_shape`` gives
    (the ``like`` of ``results.saved_net``)."""
    return jax.eval_shape(lambda key: (qlearning.init_net(cond.ran, cond.q, key, state_dim(cond)),
                                       ran.init(cond.supervised_ran)), jax.random.key(0))


def needs_supervised(cond: Condition, evaluated: tuple[str, ...]) -> bool:
    """Whether the supervised RAN controller must be trained: it is the prior or is evaluated
    (as it is or discretized)."""
    return cond.q.prior == "ran" or "ran" in evaluated or "ran" + DISCRETE in evaluated


def needs_visits(cond: Condition, evaluated: tuple[str, ...]) -> bool:
    """Whether the agent counts its transitions for SPIBB: its behaviour is SPIBB's
    (``behaviour_spibb``) or "qran_spibb" is evaluated."""
    return cond.q.behaviour_spibb or SPIBB in evaluated


def prior_action_value(cond: Condition, prior_net: ran.RANState, obs: jax.Array,
                       which: str) -> jax.Array:
    """The continuous action of the task's prior controller ``which`` (docking: "linear" or the
    supervised "ran", a rotational velocity in deg/s)."""
    return task_of(cond).prior(which, cond, prior_net, obs)


def _prior_action(cond: Condition, prior_net, obs, q: jax.Array | None) -> jax.Array:
    """The behaviour policy's non-random action (eq. 3), an index into the action set."""
    if cond.q.prior == "none":
        return qlearning.greedy_action(q)
    v = prior_action_value(cond, prior_net, obs, cond.q.prior)
    return task_of(cond).nearest(v, jnp.asarray(cond.q.actions))


def fallback_choice(q: jax.Array, prior: jax.Array, margin: jax.Array) -> jax.Array:
    """The greedy action on Q unless its Q exceeds the prior action's by no more than
    ``margin``: then the prior's (a conservative improvement on the prior)."""
    best = qlearning.greedy_action(q)
    return jnp.where(q[best] - q[prior] > margin, best, prior)


def spibb_choice(cond: Condition, visits: jax.Array, s: jax.Array, q: jax.Array,
                 prior: jax.Array) -> jax.Array:
    """``spibb.choice`` at learner state ``s`` on the agent's ``visits`` (at ``spibb_threshold``).

    Raises:
      ValueError: at trace time, where the agent counted nothing (``needs_visits`` was False).
    """
    if visits is None or visits.size == 0:
        raise ValueError(f"{SPIBB} reads the agent's visit counts (Agent.visits), and none were "
                         "kept or passed")
    return spibb.choice(q, prior, visits[spibb.cell(s, visits.shape[0])],
                        cond.q.spibb_threshold)


def _behaviour_choice(cond: Condition, agent: Agent, s: jax.Array, q: jax.Array) -> jax.Array:
    """Eq. (3)'s non-random action at learner state ``s``: the prior's, or after
    ``behaviour_after`` episodes (beyond the paper: learning from its own episodes) the
    learner's greedy one (with ``behaviour_fallback``, ``fallback_choice`` at
    ``fallback_margin``; with ``behaviour_spibb``, ``spibb_choice``)."""
    prior = _prior_action(cond, agent.prior_net, agent.obs, q)
    if cond.q.behaviour_after == 0:  # never: the paper (static, so nothing more is computed)
        return prior
    if cond.q.behaviour_fallback:
        own = fallback_choice(q, prior, cond.q.fallback_margin)
    elif cond.q.behaviour_spibb:
        own = spibb_choice(cond, agent.visits, s, q, prior)
    else:
        own = qlearning.greedy_action(q)
    return jnp.where(agent.episode >= cond.q.behaviour_after, own, prior)


def _log_episode(agent: Agent, done, success, stats: qlearning.NetStats,
                 n_episodes: int) -> EpisodeLog:
    """Writes the finished episode's record at index ``agent.episode`` (nothing if not done)."""
    idx = jnp.where(done, agent.episode, n_episodes)  # out of range: dropped
    values = EpisodeLog(
        success=success, steps=agent.ep_steps + 1, ret=agent.ep_return,
        neurons=stats.neurons, examples=stats.examples, saturated=stats.saturated,
        diverged=agent.diverged,
    )
    return jax.tree.map(lambda buf, v: buf.at[idx].set(v.astype(buf.dtype), mode="drop"),
                        agent.log, values)


def _learn(c: Condition, net: qlearning.QNet, s: jax.Array, a: jax.Array, reward: jax.Array,
           obs_next: jax.Array, term: jax.Array, trunc: jax.Array, key: jax.Array,
           discount: jax.Array | None = None):
    """Steps 4-10 of Section III on the transition, then the external decay tick at its end
    (``key``: double Q-learning's coin; ``discount``: gamma^k of an option, gamma if None).

    Returns:
      (net, ``qlearning.LearnInfo``).
    """
    s_next = learner_state(c, obs_next)
    terminal = term | (trunc & (c.q.timeout == "terminal"))
    net, linfo = qlearning.learn(c.ran, c.q, net, s, a, reward, s_next, terminal,
                                 return_bounds(c), key, discount)
    if c.ran.decay_unit == "external":
        net = jax.lax.cond(term | trunc, lambda n: qlearning.advance(c.ran, c.q, n),
                           lambda n: n, net)
    return net, linfo


def _record(c: Condition, agent: Agent, option: Option, s: jax.Array, a: jax.Array,
            reward: jax.Array, obs_next: jax.Array, term: jax.Array, trunc: jax.Array,
            active: jax.Array) -> batch.Replay:
    """The agent's buffer with the step's transition for a batch learner (``batch.Replay``;
    none from a frozen agent, ``active`` False): every step's, or under a decision period the
    option's at its end (its reward sum and gamma^k, from its decision state), as
    ``qlearning.learn`` saw it (scaled reward, no bootstrap from a terminal s'), with the
    prior's action at s' (LSTDQ's behaviour)."""
    if agent.replay.a.shape[0] == 0:  # an online learner keeps no transitions (static)
        return agent.replay
    s_next = learner_state(c, obs_next)
    k = jnp.ones((), jnp.int32)
    write = active
    if c.q.decision_period > 1:
        s, a, reward, k = option.s0, option.held, option.ret, option.k
        write = active & (option.left <= 0)
    terminal = term | (trunc & (c.q.timeout == "terminal"))
    disc = jnp.where(terminal, 0.0, c.q.gamma ** k.astype(jnp.float32))
    # the greedy action at s' is the "none" prior's; the other priors read no Q
    q_next = qlearning.q_values(c.ran, agent.net, c.q, s_next) if c.q.prior == "none" else None
    prior_next = _prior_action(c, agent.prior_net, obs_next, q_next)
    return batch.replay_write(agent.replay, write, s, a, reward * c.q.reward_scale, disc,
                              s_next, prior_next, term | trunc)


def _count(c: Condition, agent: Agent, option: Option, s: jax.Array, a: jax.Array,
           active: jax.Array) -> jax.Array:
    """The agent's SPIBB visits (``spibb.update``) with the step's transition, where the learner
    learns one (as ``_record`` writes it: under a decision period the option's decision state
    and held action at its end; none from a frozen agent, ``active`` False)."""
    if agent.visits.size == 0:  # nothing reads the counts (static)
        return agent.visits
    if c.q.decision_period > 1:
        s, a, active = option.s0, option.held, active & (option.left <= 0)
    return spibb.update(agent.visits, s, a, active)


def refit(setup: Setup, agent: Agent) -> Agent:
    """The agent with its batch learner solved over its buffer (``Learner.refit``); others
    unchanged."""
    c = setup.cond
    solve = qlearning.learner_of(c.q).refit
    if solve is None:
        return agent
    return agent._replace(net=solve(c.ran, c.q, agent.net,
                                    batch.replay_transitions(agent.replay)))


class PendingReset(NamedTuple):
    """An agent step's episode end, whose reset ``advance`` leaves to ``reset_done``."""

    done: jax.Array  # the episode ended at this step (never for a frozen agent)
    key: jax.Array  # the reset's key (``protocol.split_step_key``)


def train_step(setup: Setup, agent: Agent, n_episodes: int) -> Agent:
    """One agent step of Q-RAN training (Section III steps 1-11); frozen after the last episode.

    ``advance`` then ``reset_done``: the engine runs the two apart, so that it resets only the
    agents whose episode ended (``engine.chunk_batch``); the numbers are the same.
    """
    agent, pending = advance(setup, agent, n_episodes)
    return reset_done(setup, agent, pending)


def reset_done(setup: Setup, agent: Agent, pending: PendingReset) -> Agent:
    """The agent with a fresh episode (``protocol.reset_where``) if its last step ended one."""
    obs, env_state = protocol.reset_where(task_of(setup.cond).reset, pending.done, pending.key,
                                          agent.obs, agent.env_state, setup.cond.env)
    return agent._replace(obs=obs, env_state=env_state)


def advance(setup: Setup, agent: Agent, n_episodes: int, limit: jax.Array | None = None
            ) -> tuple[Agent, PendingReset]:
    """Steps 1-11 of Section III for one agent step, the env left where the episode ended;
    frozen after ``limit`` episodes (``n_episodes``, the log's length, if None: a learning
    curve's evaluation point makes every agent wait there).

    Returns:
      The agent after the step (its ``obs`` and ``env_state`` those the step ended on) and the
      ``PendingReset`` that ``reset_done`` applies.
    """
    c = setup.cond
    key = jax.random.fold_in(jax.random.fold_in(setup.key, TRAIN), agent.steps)
    k_act, k_env = jax.random.split(key)
    task = task_of(c)
    s = learner_state(c, agent.obs)
    q = qlearning.q_values(c.ran, agent.net, c.q, s)
    n_eps = agent.episode if c.q.epsilon_unit == "episode" else agent.steps
    eps = qlearning.exploration_rate(c.q, n_eps)
    a = qlearning.behaviour_action(k_act, _behaviour_choice(c, agent, s, q), eps,
                                   len(c.q.actions))
    option = agent.option
    if c.q.decision_period > 1:
        a, option = option_action(c, option, a, s)
    k_step, k_reset = protocol.split_step_key(k_env)
    obs, env_state, reward, term, trunc, info = task.step(k_step, agent.env_state,
                                                          task.action(c.q.actions, a), c.env)
    done = term | trunc
    k_learn = jax.random.fold_in(key, LEARN)
    if c.q.decision_period > 1:
        net, linfo, option = option_learn(c, agent.net, option, reward, obs, term, trunc,
                                          k_learn)
    else:
        net, linfo = _learn(c, agent.net, s, a, reward, obs, term, trunc, k_learn)
    active = agent.episode < (n_episodes if limit is None else limit)
    replay = _record(c, agent, option, s, a, reward, obs, term, trunc, active)
    visits = _count(c, agent, option, s, a, active)
    health = learner_health.update_health(agent.health, q, info["failure"], linfo.inserted,
                                     return_bounds(c))
    diverged = agent.diverged | ~jnp.isfinite(linfo.td_error) | ~jnp.all(jnp.isfinite(q))
    ep_return = agent.ep_return + reward
    new = Agent(
        env_state=env_state, obs=obs, net=net, prior_net=agent.prior_net,
        steps=agent.steps + 1, episode=agent.episode + done.astype(jnp.int32),
        ep_return=jnp.where(done, 0.0, ep_return), ep_steps=jnp.where(done, 0, agent.ep_steps + 1),
        diverged=diverged,
        log=_log_episode(agent._replace(ep_return=ep_return, diverged=diverged), done,
                         info["goal"], qlearning.net_stats(c.q, net), n_episodes),
        health=health, option=option, replay=replay, visits=visits,
    )
    # A frozen agent's episode index is out of range, so its log write was dropped already,
    # and it writes no transition and counts no visit: selecting the [n_episodes] and [C]
    # buffers and the grid too would cost O(n_episodes + C + cells) per step.
    skip = dict(log=None, replay=None, visits=None)
    kept = jax.tree.map(lambda n, o: jnp.where(active, n, o),
                        new._replace(**skip), agent._replace(**skip))
    return (kept._replace(log=new.log, replay=replay, visits=visits),
            PendingReset(done & active, k_reset))


def collect_demo(setup: Setup) -> tuple[jax.Array, jax.Array]:
    """The supervised prior's (input, target) samples: the task's ``demonstration`` (docking:
    under the linear controller, Section V-B) from this seed's DEMO streams."""
    return task_of(setup.cond).demonstration(jax.random.fold_in(setup.key, DEMO),
                                             jax.random.fold_in(setup.key, DEMO_RESET),
                                             setup.cond)


def supervised_net(setup: Setup, needed: bool) -> ran.RANState:
    """The supervised RAN controller, trained on a demonstration, or an empty net if unused."""
    cfg = setup.cond.supervised_ran
    if not needed:
        return ran.init(cfg)
    xs, ys = collect_demo(setup)
    net, _ = ran.fit(cfg, xs, ys, epochs=setup.cond.supervised.epochs)
    return net


def init_agent(setup: Setup, n_episodes: int, needs_sup: bool, needs_count: bool = False
               ) -> Agent:
    """A fresh learner: Q = 0 everywhere (an empty RAN, K = 0, Section III), first start pose;
    with ``needs_count`` (``needs_visits``) SPIBB's grid of no visits, else a zero-size one."""
    obs, env_state = task_of(setup.cond).reset(jax.random.fold_in(setup.key, FIRST_RESET),
                                               setup.cond.env)
    zeros = lambda dt: jnp.zeros((n_episodes,), dt)  # noqa: E731
    log = EpisodeLog(zeros(bool), zeros(jnp.int32), zeros(jnp.float32), zeros(jnp.int32),
                     zeros(jnp.int32), zeros(bool), zeros(bool))
    c = setup.cond
    return Agent(
        env_state=env_state, obs=obs,
        net=qlearning.init_net(c.ran, c.q, jax.random.fold_in(setup.key, Q_INIT),
                               state_dim(c)),
        prior_net=supervised_net(setup, needs_sup),
        steps=jnp.zeros((), jnp.int32), episode=jnp.zeros((), jnp.int32),
        ep_return=jnp.zeros((), jnp.result_type(float)), ep_steps=jnp.zeros((), jnp.int32),
        diverged=jnp.zeros((), bool), log=log, health=learner_health.init_health(),
        option=init_option(c),
        replay=batch.replay_init(qlearning.replay_rows(c.q, n_episodes, c.env.t_max),
                                 state_dim(c)),
        visits=spibb.init(c.q.spibb_bins if needs_count else 0, state_dim(c),
                          len(c.q.actions)),
    )


LEARNED = ("qran", FALLBACK, SPIBB)  # the controllers that act on the learned Q


class Outcome(NamedTuple):
    """The result of one evaluation episode."""

    success: jax.Array
    steps: jax.Array
    failure: jax.Array


def controller_action(setup: Setup, net, prior_net, obs: jax.Array, which: str,
                      visits: jax.Array | None = None) -> jax.Array:
    """The task's action of evaluated controller ``which``: "qran" (greedy on Q), one of the
    task's priors (docking: "linear", "ran"; a rotational velocity in deg/s) or a prior's
    "<prior>_discrete" (its action mapped to the nearest of the action set: the behaviour
    policy of eq. (3) with epsilon = 0); "qran_fallback" (greedy on Q, but the behaviour
    prior's action unless another's Q exceeds it by ``q.fallback_margin``); "qran_spibb"
    (``spibb_choice`` on the agent's ``visits``, which only it reads)."""
    c = setup.cond
    if which in LEARNED:
        s = learner_state(c, obs)
        q = qlearning.q_values(c.ran, net, c.q, s)
        best = qlearning.greedy_action(q)
        if which == FALLBACK:
            best = fallback_choice(q, _prior_action(c, prior_net, obs, q), c.q.fallback_margin)
        if which == SPIBB:
            best = spibb_choice(c, visits, s, q, _prior_action(c, prior_net, obs, q))
        return task_of(c).action(c.q.actions, best)
    if which.endswith(DISCRETE):
        v = prior_action_value(c, prior_net, obs, which.removesuffix(DISCRETE))
        task = task_of(c)
        return task.action(c.q.actions, task.nearest(v, jnp.asarray(c.q.actions)))
    return prior_action_value(c, prior_net, obs, which)


def curve_controllers(controllers: Sequence[str]) -> tuple[str, ...]:
    """The controllers of ``controllers`` a learning curve follows: those that act on the
    learned Q (``LEARNED``); the others do not change with training."""
    return tuple(c for c in controllers if c in LEARNED)


def program_names(controllers: Sequence[str], prior: str) -> tuple[str, ...]:
    """The controllers an evaluation program switches over (``chosen_action``'s ``names``):
    ``controllers`` and those every run of ``prior`` has ("qran", the prior and its
    "<prior>_discrete"), sorted, so that runs evaluating different subsets of them (a claim
    and a sweep of its config) share one compiled program."""
    own = (prior, prior + DISCRETE) if prior != "none" else ()
    return tuple(sorted({*controllers, "qran", *own}))


def chosen_action(setup: Setup, net, prior_net, obs: jax.Array, names: tuple[str, ...],
                  index: jax.Array, visits: jax.Array | None = None) -> jax.Array:
    """``controller_action`` of ``names[index]`` with ``index`` traced: one compiled program
    serves every controller of ``names`` (only the chosen branch runs)."""
    return jax.lax.switch(index, [functools.partial(controller_action, which=n, visits=visits)
                                  for n in names], setup, net, prior_net, obs)


def held_action(v: jax.Array, held: jax.Array, left: jax.Array, names: tuple[str, ...],
                index: jax.Array, period: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Under a decision period K > 1 the Q-based controllers (``LEARNED``) of
    ``names[index]`` hold each choice K steps, as the learner did: (the command ``v`` or the
    held one, the command held, the steps it is held for yet). Others act every step."""
    if period <= 1:
        return v, held, left
    holds = jnp.asarray([n in LEARNED for n in names])[index]
    keep_held = holds & (left > 0)
    v = jnp.where(keep_held, held.astype(v.dtype), v)
    left = jnp.where(holds, jnp.where(keep_held, left - 1, period - 1), 0)
    return v, v.astype(held.dtype), left


class EvalCarry(NamedTuple):
    """One evaluation episode in progress (``held``, ``left``: the greedy controllers' action
    held under a decision period, and for how many more steps)."""

    obs: jax.Array
    state: Any
    done: jax.Array
    out: Outcome
    noise_key: jax.Array
    held: jax.Array
    left: jax.Array


def eval_start(setup: Setup, pose_id: jax.Array) -> EvalCarry:
    """The start of a greedy evaluation episode from shared start pose ``pose_id``: the pose
    depends on the root key alone (every seed sees the same poses), the noise on the seed's."""
    pose_key = jax.random.fold_in(jax.random.fold_in(setup.root, POSES), pose_id)
    obs, state = task_of(setup.cond).reset(pose_key, setup.cond.env)
    zero = jnp.zeros((), jnp.int32)
    return EvalCarry(obs, state, jnp.zeros((), bool), Outcome(jnp.zeros((), bool), zero, zero),
                     jax.random.fold_in(jax.random.fold_in(setup.key, EVAL), pose_id),
                     jnp.zeros((), jnp.result_type(float)), zero)


def eval_step(setup: Setup, net, prior_net, carry: EvalCarry, t: jax.Array,
              names: tuple[str, ...], index: jax.Array, visits: jax.Array | None = None
              ) -> tuple[EvalCarry, jax.Array]:
    """Step ``t`` of an evaluation episode under controller ``names[index]`` (``visits``: the
    agent's SPIBB counts, which "qran_spibb" reads).

    ``index`` is traced, so one compiled program evaluates every controller; an episode that
    has ended keeps its state. Under a decision period K > 1 the Q-based controllers
    (``LEARNED``) hold each choice K steps, as the learner did.

    Returns:
      (carry, row): the task's trajectory row after the step (``Task.trajectory_fields``;
      docking: mm, mm, deg, deg, deg, deg/s).
    """
    obs, state, done, out, noise_key, held, left = carry
    task = task_of(setup.cond)
    v = chosen_action(setup, net, prior_net, obs, names, index, visits)
    v, held, left = held_action(v, held, left, names, index, setup.cond.q.decision_period)
    obs2, state2, _, term, trunc, info = task.step(jax.random.fold_in(noise_key, t), state, v,
                                                   setup.cond.env)
    row = task.trajectory_row(info, obs2, v)
    live = ~done
    out = Outcome(out.success | (live & info["goal"]), out.steps + live.astype(jnp.int32),
                  jnp.where(live & (term | trunc), info["failure_reason"], out.failure))
    keep = lambda new, old: jnp.where(live, new, old)  # noqa: E731
    return EvalCarry(keep(obs2, obs), jax.tree.map(keep, state2, state), done | term | trunc,
                     out, noise_key, held, left), row
