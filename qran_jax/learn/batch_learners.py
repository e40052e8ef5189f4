"""The batch learners of issue 30's ladder as ``learner.Learner`` values, trained by the engine.

Each is a linear Q over the fixed ``features`` (``approximators.features_of``) whose weights are
a closed-form solve over the agent's own transitions (``batch``): the engine keeps them in a
padded buffer (``batch.Replay``) and calls ``refit`` at the refit points and before every
evaluation (``learner``). Between solves, ``observe`` counts the transitions and reports the TD
error of the current solve, so the health counters see what the greedy policy would act on.

- "lstdq": LSTDQ of eq. (3)'s behaviour policy (the prior, random at ``epsilon0``: the
  behaviour's expected next features, ``batch.behaviour_lstdq``), Lagoudakis and Parr (2003);
- "lspi": that solve, then ``lspi_iterations`` LSTDQ solves of the previous greedy policy;
- "mc": ridge regression of the Monte Carlo returns (to each episode's end, time-outs included);
- "bc": behaviour cloning, a least-squares score of the action taken (its argmax is the
  imitation reference; its "Q" is a score, not a value).

All use ``rls_ridge`` as their ridge.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax

from qran_jax.learn import batch
from qran_jax.learn import features as feat
from qran_jax.learn.approximators import LinearQ, features_of, linear_init, linear_q, linear_stats
from qran_jax.learn.learner import Learner, LearnInfo, no_growth, unchanged


def _observe(ran_config: Any, config: Any, net: LinearQ, s: jax.Array, action: jax.Array,
             reward: jax.Array, s_next: jax.Array, discount: jax.Array
             ) -> tuple[LinearQ, LearnInfo]:
    """Counts the transition (the engine's buffer keeps it); the TD error is the current
    solve's against the greedy bootstrap r + discount max_u Q(s', u)."""
    error, target, _ = batch.greedy_td(features_of(config, s.shape[-1]), net.theta, s, action,
                                       reward, discount, s_next)
    return net._replace(n_updates=net.n_updates + 1), no_growth(error, target)


def _refit_of(solve: Callable[[Any, feat.FeatureConfig, batch.Transitions], jax.Array]
              ) -> Callable[..., LinearQ]:
    def refit(ran_config: Any, config: Any, net: LinearQ, data: batch.Transitions) -> LinearQ:
        fc = features_of(config, data.s.shape[-1])
        return net._replace(theta=solve(config, fc, data).astype(net.theta.dtype))
    return refit


def _learner(solve: Callable[[Any, feat.FeatureConfig, batch.Transitions], jax.Array]
             ) -> Learner:
    return Learner(init=linear_init, q=linear_q, fit=None, observe=_observe,
                   advance=unchanged, stats=linear_stats, refit=_refit_of(solve))


LEARNERS = {
    "lstdq": _learner(lambda c, fc, d: batch.behaviour_lstdq(fc, d, c.rls_ridge, c.epsilon0)),
    "lspi": _learner(lambda c, fc, d: batch.lspi(fc, d, c.rls_ridge, c.lspi_iterations,
                                                 c.epsilon0)),
    "mc": _learner(lambda c, fc, d: batch.mc_regression(fc, d, c.rls_ridge)),
    "bc": _learner(lambda c, fc, d: batch.behaviour_cloning(fc, d, c.rls_ridge)),
}
