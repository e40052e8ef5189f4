"""A small MLP trained online with optax: the non-growing neural baseline of the Q-function.

Q-RAN's claim (Section III) is that the growing RBF network spares the engineering of the state
representation. This module is the baseline that tests it: a fixed multilayer perceptron (tanh
hidden layers, linear output), trained by one optax step (Adam or SGD) per sample on
``0.5 * (target - y)^2``, where the target is held constant (a semi-gradient step, as the RAN's
LMS of eq. 10 treats its target). Like the RAN it is a pure optax-style pair ``init`` /
``update`` over a pytree state, so the engine vmaps and jits it the same way.

The output layer starts at zero, so every output is 0 before the first update, as Section III
starts every Q(s, u) at 0.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

OPTIMIZERS = ("adam", "sgd")


class MLPState(NamedTuple):
    """The carried state of one MLP.

    Attributes:
      params: tuple of (w [in, out], b [out]) per layer, hidden layers first.
      opt_state: the optimizer's state (its structure depends on the optimizer, static).
      n_updates: [] int32 samples seen by ``update``.
    """

    params: tuple
    opt_state: optax.OptState
    n_updates: jax.Array


def optimizer(name: str, learning_rate: jax.Array | float) -> optax.GradientTransformation:
    """The optax optimizer ``name`` ("adam" or "sgd") with step size ``learning_rate``."""
    if name == "adam":
        return optax.adam(learning_rate)
    if name == "sgd":
        return optax.sgd(learning_rate)
    raise ValueError(f"mlp optimizer {name!r} is not allowed; allowed: {', '.join(OPTIMIZERS)}")


def init_params(key: jax.Array, in_dim: int, hidden: tuple[int, ...], out_dim: int) -> tuple:
    """Layer parameters: LeCun-uniform hidden layers, zero biases, a zero output layer."""
    sizes = (in_dim, *hidden)
    layers = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        bound = jnp.sqrt(3.0 / n_in)
        w = jax.random.uniform(jax.random.fold_in(key, i), (n_in, n_out), jnp.float32, -bound,
                               bound)
        layers.append((w, jnp.zeros((n_out,), jnp.float32)))
    layers.append((jnp.zeros((sizes[-1], out_dim), jnp.float32),
                   jnp.zeros((out_dim,), jnp.float32)))
    return tuple(layers)


def init(key: jax.Array, in_dim: int, hidden: tuple[int, ...], out_dim: int,
         optimizer_name: str = "adam") -> MLPState:
    """A fresh MLP ``in_dim -> hidden... -> out_dim`` and its optimizer state (step size unused)."""
    params = init_params(key, in_dim, hidden, out_dim)
    opt_state = optimizer(optimizer_name, 0.0).init(params)
    return MLPState(params, opt_state, jnp.zeros((), jnp.int32))


def apply(params: tuple, x: jax.Array) -> jax.Array:
    """The network's outputs [out_dim] at input x [in_dim] (tanh hidden layers, linear output)."""
    h = jnp.asarray(x, jnp.float32)
    for w, b in params[:-1]:
        h = jnp.tanh(h @ w + b)
    w, b = params[-1]
    return h @ w + b


def update(state: MLPState, x: jax.Array, target: jax.Array, index: jax.Array | int,
           optimizer_name: str, learning_rate: jax.Array | float
           ) -> tuple[MLPState, jax.Array]:
    """One optimizer step on ``0.5 * (target - y[index])^2``, the target held constant.

    Args:
      state: the network.
      x: [in_dim] input.
      target: scalar desired output (no gradient flows into it).
      index: which output is fitted (the action's head, or 0 for a one-output net).
      optimizer_name, learning_rate: the optax optimizer and its step size.

    Returns:
      The new state and the error ``target - y[index]`` before the step.
    """
    target = jax.lax.stop_gradient(jnp.asarray(target, jnp.float32))

    def loss(params):
        err = target - apply(params, x)[index]
        return 0.5 * err**2, err

    grads, err = jax.grad(loss, has_aux=True)(state.params)
    updates, opt_state = optimizer(optimizer_name, learning_rate).update(
        grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    return MLPState(params, opt_state, state.n_updates + 1), err
