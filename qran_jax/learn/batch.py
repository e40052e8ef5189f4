"""Learners that fit one stored set of transitions: the estimators of issue 30's ladder.

Every learner here is linear in fixed features (``features.q_features``: Q(s, a) =
theta . phi(s, a)) and takes the same arrays, so that the representation, the estimator, the data
and the time scale can be varied one at a time. Transitions are option transitions
(s, a, R, s', discount): R the discounted reward sum of the k steps the action was held,
``discount`` = gamma^k, or 0 where s' is terminal (a time-out is not: it bootstraps, as
``qlearning.timeout = "bootstrap"``). Rows with ``mask`` False are padding.

- ``lstdq``: the TD fixed point of a given policy's Q (Lagoudakis and Parr, 2003):
  theta solves ``sum phi (phi - discount phi'_pi)^T theta = sum phi R`` (+ ridge), phi'_pi the
  next features under the evaluated policy (the behaviour's expectation: ``expected_next``);
- ``lspi``: LSTDQ iterated on its own greedy policy;
- ``mc_regression``: ridge regression of the Monte Carlo returns G(s, a) on phi(s, a);
- ``behaviour_cloning``: a least-squares classifier of the behaviour's action (one-hot targets
  on phi(s)), the imitation reference;
- ``online_q``: Watkins Q-learning by normalized LMS, one step per transition in order (what the
  paper's robot could afford), and ``rls_q``: its recursive least-squares form (Bradtke and
  Barto, 1996: LSTD's solution updated per transition by Sherman-Morrison), with the greedy
  next action of the current solution.

All are pure functions over arrays (one seed's data; vmap over seeds). ``cfg`` is any feature
map with ``q_features(s, a) -> [D]``, ``all_q_features(s) -> [A, D]`` and ``size`` (D): a
``features.FeatureConfig``, or a learner's own map whose basis is data (``klspi``'s
dictionary).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp


class FeatureMap(Protocol):
    """What the estimators read of a feature map (``features.FeatureConfig`` is one)."""

    def q_features(self, s: jax.Array, a: jax.Array) -> jax.Array: ...

    def all_q_features(self, s: jax.Array) -> jax.Array: ...

    @property
    def size(self) -> int: ...


class Transitions(NamedTuple):
    """T option transitions of one seed (leading axis [T]).

    Attributes:
      s: [T, m] normalized states at the decision.
      a: [T] int32 action index taken (held for the option's steps).
      reward: [T] discounted reward sum over the option's steps.
      discount: [T] gamma^k of the option's k steps; 0 where s' is terminal.
      s_next: [T, m] the next decision state.
      prior_next: [T] int32 the prior's (non-random) action at s'.
      ret: [T] the Monte Carlo return from s to the episode's end (discounted).
      mask: [T] bool, a real transition (False: padding).
    """

    s: jax.Array
    a: jax.Array
    reward: jax.Array
    discount: jax.Array
    s_next: jax.Array
    prior_next: jax.Array
    ret: jax.Array
    mask: jax.Array


CHUNK = 2048  # rows whose features are built at once while the normal equations accumulate


def phi(cfg: FeatureMap, data: Transitions) -> jax.Array:
    """[T, D] phi(s, a) of every transition."""
    return jax.vmap(lambda s, a: cfg.q_features(s, a))(data.s, data.a)


def expected_next(cfg: FeatureMap, data: Transitions, epsilon: float) -> jax.Array:
    """[T, D] E[phi(s', a')] under eq. (3)'s behaviour: the prior's action with probability
    1 - epsilon, a uniformly random one with probability epsilon."""
    every = jax.vmap(lambda s: cfg.all_q_features(s))(data.s_next)  # [T, A, D]
    prior = jnp.take_along_axis(every, data.prior_next[:, None, None], 1)[:, 0]
    return (1.0 - epsilon) * prior + epsilon * every.mean(1)


def greedy_next(cfg: FeatureMap, data: Transitions, theta: jax.Array) -> jax.Array:
    """[T, D] phi(s', argmax_a theta . phi(s', a)) (ties to the lowest index, eq. 4)."""
    every = jax.vmap(lambda s: cfg.all_q_features(s))(data.s_next)
    best = jnp.argmax(every @ theta, axis=-1)
    return jnp.take_along_axis(every, best[:, None, None], 1)[:, 0]


NextFeatures = Callable[[FeatureMap, Transitions], jax.Array]


def accumulate(data: Transitions, part: Callable[[Transitions], tuple[jax.Array, jax.Array]],
               chunk: int = CHUNK) -> tuple[jax.Array, jax.Array]:
    """Sums ``part(rows) -> (matrix, vector)`` over chunks of ``chunk`` rows (padding rows
    masked), so that no [T, D] feature array is ever held whole; the chunks after the last
    real row (a padded buffer's empty tail) are skipped."""
    t = data.mask.shape[0]
    pad = -t % chunk
    padded = jax.tree.map(lambda x: jnp.pad(x, [(0, pad)] + [(0, 0)] * (x.ndim - 1)), data)
    chunks = jax.tree.map(lambda x: x.reshape(-1, chunk, *x.shape[1:]), padded)
    first = jax.tree.map(lambda x: x[0], chunks)
    zero = jax.tree.map(jnp.zeros_like, part(first))
    rows = jnp.max(jnp.where(data.mask, jnp.arange(t) + 1, 0))  # past the last real row
    n = (rows + chunk - 1) // chunk

    def body(loop):
        i, acc = loop
        rows = jax.tree.map(lambda x: x[i], chunks)
        return i + 1, jax.tree.map(jnp.add, acc, part(rows))

    return jax.lax.while_loop(lambda loop: loop[0] < n, body, (jnp.zeros((), jnp.int32),
                                                                zero))[1]


def _solve(a: jax.Array, b: jax.Array, ridge: float) -> jax.Array:
    return jnp.linalg.solve(a + ridge * jnp.eye(a.shape[0], dtype=a.dtype), b)


def lstdq(cfg: FeatureMap, data: Transitions, ridge: float,
          next_features: NextFeatures) -> jax.Array:
    """theta of the TD fixed point: (Phi^T (Phi - discount Phi') + ridge I) theta = Phi^T R.

    Args:
      cfg: the features.
      data: the transitions (reward, discount, mask).
      ridge: the ridge term (>= 0) added to the diagonal.
      next_features: (cfg, rows) -> [rows, D] the evaluated policy's next features
        (``expected_next`` with epsilon bound, ``greedy_next`` with theta bound).
    """
    def part(rows: Transitions):
        x = phi(cfg, rows)
        w = jnp.where(rows.mask[:, None], x, 0.0)
        return w.T @ (x - rows.discount[:, None] * next_features(cfg, rows)), w.T @ rows.reward

    return _solve(*accumulate(data, part), ridge)


def behaviour_lstdq(cfg: FeatureMap, data: Transitions, ridge: float,
                    epsilon: float) -> jax.Array:
    """LSTDQ of eq. (3)'s behaviour policy (the prior, random actions at rate epsilon)."""
    return lstdq(cfg, data, ridge, lambda c, rows: expected_next(c, rows, epsilon))


def lspi(cfg: FeatureMap, data: Transitions, ridge: float, iterations: int,
         epsilon: float) -> jax.Array:
    """LSPI: LSTDQ of the behaviour's Q first, then ``iterations`` LSTDQ solves each of the
    previous solution's greedy policy."""
    theta = behaviour_lstdq(cfg, data, ridge, epsilon)
    return jax.lax.fori_loop(0, iterations, lambda _, th: lstdq(
        cfg, data, ridge, lambda c, rows: greedy_next(c, rows, th)), theta)


def mc_regression(cfg: FeatureMap, data: Transitions, ridge: float) -> jax.Array:
    """theta of ridge regression of the returns: (Phi^T Phi + ridge I) theta = Phi^T G."""
    def part(rows: Transitions):
        x = phi(cfg, rows)
        w = jnp.where(rows.mask[:, None], x, 0.0)
        return w.T @ x, w.T @ rows.ret

    return _solve(*accumulate(data, part), ridge)


def behaviour_cloning(cfg: FeatureMap, data: Transitions, ridge: float) -> jax.Array:
    """theta such that theta . phi(s, a) scores action a at s: least squares of the one-hot
    action taken on phi(s, a) of every action (per-action features: one linear score per
    action, fitted by ridge regression); its argmax is the cloned policy."""
    def part(rows: Transitions):
        every = jax.vmap(lambda s: cfg.all_q_features(s))(rows.s)  # [T, A, D]
        target = jax.nn.one_hot(rows.a, cfg.n_actions, dtype=every.dtype)
        w = jnp.where(rows.mask[:, None, None], every, 0.0)
        return jnp.einsum("tad,tae->de", w, every), jnp.einsum("tad,ta->d", w, target)

    return _solve(*accumulate(data, part), ridge)


def greedy_td(cfg: FeatureMap, theta: jax.Array, s: jax.Array, a: jax.Array, r: jax.Array,
              disc: jax.Array, s_next: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Watkins' TD error of one transition under theta: (delta, the target
    R + discount max_a' Q(s', a'), phi(s, a)), delta = target - Q(s, a)."""
    x = cfg.q_features(s, a)
    target = r + disc * jnp.max(cfg.all_q_features(s_next) @ theta)
    return target - x @ theta, target, x


def lms_update(theta: jax.Array, x: jax.Array, delta: jax.Array, lr: float | jax.Array,
               live: jax.Array | bool = True) -> jax.Array:
    """theta + lr delta x / |x|^2, the normalized LMS step (``live`` False: theta)."""
    return theta + jnp.where(live, lr * delta / jnp.maximum(x @ x, 1e-12), 0.0) * x


def lms_step(cfg: FeatureMap, theta: jax.Array, s: jax.Array, a: jax.Array,
             r: jax.Array, disc: jax.Array, s_next: jax.Array, lr: float | jax.Array,
             live: jax.Array | bool = True) -> tuple[jax.Array, jax.Array]:
    """One normalized LMS step of Watkins Q-learning on ``greedy_td``'s delta
    (``lms_update``; ``live`` False: none). Returns the new theta and delta."""
    delta, _, x = greedy_td(cfg, theta, s, a, r, disc, s_next)
    return lms_update(theta, x, delta, lr, live), delta


def online_q(cfg: FeatureMap, data: Transitions, lr: float) -> jax.Array:
    """Watkins Q-learning over the transitions in order, one normalized LMS step each
    (``lms_step``)."""
    def step(theta, row):
        return lms_step(cfg, theta, *row[:5], lr, row[5])[0], None

    theta0 = jnp.zeros(cfg.size, jnp.float32)
    rows = (data.s, data.a, data.reward, data.discount, data.s_next, data.mask)
    return jax.lax.scan(step, theta0, rows)[0]


class RLS(NamedTuple):
    """Recursive least-squares TD's running solve: theta = inv b."""

    inv: jax.Array  # [D, D] (A + ridge I)^-1
    b: jax.Array  # [D]

    @property
    def theta(self) -> jax.Array:
        """[..., D] the weights of the current solve, inv b (any leading axes)."""
        return jnp.einsum("...ij,...j->...i", self.inv, self.b)


def rls_init(d: int, ridge: float | jax.Array) -> RLS:
    """Nothing seen: inv = I / ridge, b = 0 (theta = 0)."""
    return RLS(jnp.eye(d, dtype=jnp.float32) / ridge, jnp.zeros(d, jnp.float32))


def rls_update(cfg: FeatureMap, c: RLS, s: jax.Array, a: jax.Array, r: jax.Array,
               disc: jax.Array, s_next: jax.Array, live: jax.Array | bool = True) -> RLS:
    """One transition of recursive LSTDQ of the greedy policy: Sherman-Morrison's update of
    (A + ridge I)^-1 by the rank-one term phi (phi - discount phi'_greedy)^T, phi'_greedy the
    next greedy features under the current solution theta = inv b (``live`` False: none)."""
    x = cfg.q_features(s, a)
    every = cfg.all_q_features(s_next)
    return rls_step(c, x, every[jnp.argmax(every @ (c.theta))], r, disc, live)


def rls_step(c: RLS, x: jax.Array, x_next: jax.Array, r: jax.Array, disc: jax.Array,
             live: jax.Array | bool = True) -> RLS:
    """Sherman-Morrison's update of (A + ridge I)^-1 by phi (phi - discount phi')^T and of b by
    r phi, for given features phi = ``x`` and phi' = ``x_next`` (``live`` False: none)."""
    u = x - disc * x_next
    inv_x = c.inv @ x
    denom = 1.0 + u @ inv_x
    inv = c.inv - jnp.outer(inv_x, u @ c.inv) / denom
    keep = live & (jnp.abs(denom) > 1e-8)
    return RLS(jnp.where(keep, inv, c.inv), jnp.where(live, c.b + r * x, c.b))


def rls_q(cfg: FeatureMap, data: Transitions, ridge: float) -> jax.Array:
    """Recursive LSTDQ of the greedy policy over the transitions in order (``rls_update``)."""
    def step(c: RLS, row):
        return rls_update(cfg, c, *row), None

    rows = (data.s, data.a, data.reward, data.discount, data.s_next, data.mask)
    c = jax.lax.scan(step, rls_init(cfg.size, ridge), rows)[0]
    return c.theta


def greedy(cfg: FeatureMap, theta: jax.Array, s: jax.Array) -> jax.Array:
    """argmax_a theta . phi(s, a) at one state s [m] (eq. 4)."""
    return jnp.argmax(cfg.all_q_features(s) @ theta)


class Replay(NamedTuple):
    """A fixed-capacity padded buffer of one agent's own transitions, in the order it saw
    them (the engine's, ``agent.Agent.replay``; leading axis [C]; rows from ``count`` on are
    empty). ``last`` marks the transition that ended its episode (a goal, a failure or a
    time-out), where the Monte Carlo return stops; ``count`` may exceed C (those were
    dropped: the buffer saturated)."""

    s: jax.Array
    a: jax.Array
    reward: jax.Array
    discount: jax.Array
    s_next: jax.Array
    prior_next: jax.Array
    last: jax.Array
    count: jax.Array


def replay_init(capacity: int, m: int) -> Replay:
    """An empty buffer of ``capacity`` rows of states of ``m`` components (0 rows: none)."""
    f, i = (lambda *shape: jnp.zeros(shape, jnp.float32)), (
        lambda: jnp.zeros((capacity,), jnp.int32))
    return Replay(f(capacity, m), i(), f(capacity), f(capacity), f(capacity, m), i(),
                  jnp.zeros((capacity,), bool), jnp.zeros((), jnp.int32))


def replay_write(buf: Replay, write: jax.Array, s: jax.Array, a: jax.Array, r: jax.Array,
                 disc: jax.Array, s_next: jax.Array, prior_next: jax.Array,
                 last: jax.Array) -> Replay:
    """The buffer with the transition appended at row ``count`` if ``write`` (dropped once the
    buffer is full; ``count`` still counts it)."""
    idx = jnp.where(write, buf.count, buf.a.shape[0])  # out of range: dropped

    def put(x, v):
        return x.at[idx].set(jnp.asarray(v, x.dtype), mode="drop")

    return Replay(put(buf.s, s), put(buf.a, a), put(buf.reward, r), put(buf.discount, disc),
                  put(buf.s_next, s_next), put(buf.prior_next, prior_next),
                  put(buf.last, last), buf.count + write.astype(jnp.int32))


def replay_transitions(buf: Replay) -> Transitions:
    """The buffer as ``Transitions``: its rows in order, with the Monte Carlo return of each
    (G = R + discount G' within an episode, stopping at its ``last`` transition) and the mask
    of the rows written."""
    mask = jnp.arange(buf.a.shape[0]) < buf.count

    def back(g, row):
        r, disc, last = row
        g = r + jnp.where(last, 0.0, disc) * g
        return g, g

    ret = jax.lax.scan(back, jnp.float32(0.0), (buf.reward, buf.discount, buf.last),
                       reverse=True)[1]
    return Transitions(buf.s, buf.a, buf.reward, buf.discount, buf.s_next, buf.prior_next,
                       ret, mask)
