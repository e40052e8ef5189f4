"""A linear Q-function over polynomial features, trained online (issue 30's global baseline).

Q(s, u) = w_u . phi(s) with phi the monomials of x = 2 s - 1 up to a degree
(``features.poly``): degree 1 is [1, x_alpha, x_beta] per action, the prior's own policy class
(its greedy policy switches on a straight line). One normalized LMS step per transition:
``w_u += lr * error * phi / |phi|^2``, so a step of ``lr = 1`` moves Q(s, u) onto the target, as
tile coding's does (``tiles.update``). The API mirrors ``tiles``: ``init``, ``apply``, ``update``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from qran_jax.base.validate import check_int
from qran_jax.learn.features import poly, poly_exponents


class PolyState(NamedTuple):
    """The weights [n_out, F] of a polynomial linear Q and the samples seen (``n_updates``)."""

    weights: jax.Array
    n_updates: jax.Array


def init(dim: int, degree: int, n_out: int, dtype: jnp.dtype = jnp.float32) -> PolyState:
    """Zero weights: every Q is 0 (Section III's start)."""
    check_int("poly_q.init", "n_out", n_out, 1)
    check_int("poly_q.init", "degree", degree, 1, 3)
    return PolyState(jnp.zeros((n_out, len(poly_exponents(dim, degree))), dtype),
                     jnp.zeros((), jnp.int32))


def apply(state: PolyState, s: jax.Array, degree: int) -> jax.Array:
    """[n_out] the outputs at state s [dim] in [0, 1]^dim."""
    return state.weights @ poly(s, degree).astype(state.weights.dtype)


def update(state: PolyState, s: jax.Array, target: jax.Array | float,
           out_index: jax.Array | int, lr: jax.Array | float, degree: int
           ) -> tuple[PolyState, jax.Array]:
    """One normalized LMS step of output ``out_index`` toward ``target`` at s; returns the new
    state and the error before the step."""
    x = poly(s, degree).astype(state.weights.dtype)
    err = jnp.asarray(target, x.dtype) - state.weights[out_index] @ x
    step = jnp.asarray(lr, x.dtype) * err / jnp.maximum(x @ x, 1e-12)
    return PolyState(state.weights.at[out_index].add(step * x), state.n_updates + 1), err
