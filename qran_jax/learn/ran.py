"""Platt's Resource Allocating Network (RAN), as Q-RAN uses it (paper Section III, eqs. (1)-(13)).

A RAN is a one-output RBF network that grows: a sample whose error is large *and* that lies far
from every existing centre becomes a new neuron (eq. 9); every other sample makes an LMS step on the
weights, the bias and the centres (eq. 10). The novelty distance ``d`` shrinks from ``d_max`` to
``d_min`` (eq. 11), so the network resolves coarse structure first and fine structure later.

Growth is jit-compatible: the neurons live in fixed-capacity padded buffers and ``count`` says how
many slots are active. Inserting writes slot ``count``; inactive slots are masked out of every sum.
Nothing here resizes an array, so one compiled ``update`` serves the whole life of a network.

The API follows optax: ``init(config) -> RANState`` and ``update(config, state, x, target) ->
(state, info)`` are pure functions; ``config`` is a frozen dataclass that is also a pytree (its
numeric fields are leaves, so hyperparameter sweeps can ``vmap`` over them; its string and size
fields are static).

Where the paper is ambiguous (see ``docs/paper-notes.md``) the canonical RAN is the default and the
paper's literal form is a config option.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from qran_jax.base.validate import check_choice, check_int, check_range

BASES = ("gaussian", "quadratic")
WIDTH_FORMS = ("eq1", "eq7")
QUADRATIC_FORMS = ("squared", "paper_eq13")
CENTER_UPDATES = ("gradient", "paper_eq10")
CENTER_STEPS = ("unbounded", "clipped", "none")
GROWTHS = ("ran", "fixed_grid")
NOVELTY_TESTS = ("abs", "signed")
DECAYS = ("canonical", "literal", "exponential")
DECAY_UNITS = ("update", "external")
ON_FULL = ("saturate", "replace_smallest")
DTYPES = ("float32", "float64")


@dataclasses.dataclass(frozen=True)
class RANConfig:
    """Hyperparameters of one RAN. Defaults are the paper's Table I.

    Attributes:
      capacity: maximum number of neurons (static: the size of the padded buffers).
      input_dim: dimension D of the input vector x (static).
      eta0: initial LMS learning rate eta_0.
      tau: decay constant of eq. (11), in decay ticks (static, so optax builds the schedule).
      d_min: smallest novelty distance, in normalized input units.
      d_max: initial novelty distance; the first neuron's width is ``kappa * d_max`` (eq. 6).
      err_threshold: error threshold epsilon of eq. (9) (the RAN's, not the exploration rate).
      rho: receptive-field factor of eqs. (1), (7) and (13) (Platt's q = 2.67).
      kappa: overlap factor: a new neuron's width is ``kappa`` times its nearest-centre distance.
      basis: "gaussian" (eqs. 1/7) or "quadratic" (eq. 13, Platt's cheap basis).
      width_form: Gaussian exponent ``r^2 / (rho sigma^2)`` ("eq1", default, the same scale as the
        quadratic basis) or ``r^2 / (rho sigma)^2`` ("eq7").
      quadratic_form: "squared" uses ``(1 - r^2/(rho sigma^2))^2`` (Platt); "paper_eq13" uses the
        distance r in place of r^2, as eq. (13) is printed.
      center_update: "gradient" (LMS on 0.5 * error^2, consistent with the basis) or "paper_eq10"
        (eq. 10 as printed: ``eta * err * phi_k * w_k * (x - mu_k) / sigma_k``).
      center_step: a variant beyond the paper, the bound on each centre's move of eq. (10):
        "unbounded" (the paper: the step as computed), "clipped" (each move's Euclidean length
        is cut to ``center_clip * sigma_k``, direction kept) or "none" (centres never move).
      center_clip: the bound of ``center_step = "clipped"``, in widths sigma_k (normalized input
        units per width).
      growth: "ran" (the paper: neurons are inserted by eqs. 6/9) or "fixed_grid" (a non-growing
        baseline: the neurons are given at ``init_fixed``, never inserted, and only the weights
        and the bias learn by LMS; centres and widths stay fixed).
      grid_per_dim: nodes per state dimension of the fixed grid (static; used by
        ``qlearning.init_net`` when ``growth = "fixed_grid"``).
      novelty_test: "abs" inserts when ``|err| > err_threshold`` (Platt); "signed" when
        ``err > err_threshold`` (eq. 9 as printed).
      decay: "canonical": ``d = max(d_max e^{-n/tau}, d_min)`` and constant ``eta = eta0`` (Platt);
        "literal": eq. (11) as printed (``d <- d e^{-1/tau}`` while ``d > d_min``, and
        ``eta = eta0 e^{-1/tau}`` after the first tick); "exponential": canonical ``d`` and
        ``eta = eta0 e^{-n/tau}``.
      decay_unit: "update" ticks the decay on every ``update``; "external" leaves it to
        ``advance`` (e.g. once per episode).
      on_full: "saturate" (at capacity, no insertion: the LMS branch runs and ``saturated`` is set)
        or "replace_smallest" (the active neuron with the smallest ``|w|`` is overwritten).
      dtype: floating dtype of the buffers.
    """

    capacity: int = 512
    input_dim: int = 3
    eta0: float = 0.3
    tau: float = 50.0
    d_min: float = 0.07
    d_max: float = 0.7
    err_threshold: float = 0.2
    rho: float = 2.67
    kappa: float = 0.87
    basis: str = "gaussian"
    width_form: str = "eq1"
    quadratic_form: str = "squared"
    center_update: str = "gradient"
    center_step: str = "unbounded"
    center_clip: float = 1.0
    growth: str = "ran"
    grid_per_dim: int = 5
    novelty_test: str = "abs"
    decay: str = "canonical"
    decay_unit: str = "update"
    on_full: str = "saturate"
    dtype: str = "float32"

    def __post_init__(self) -> None:
        own = "RANConfig"
        check_int(own, "capacity", self.capacity, 1)
        check_int(own, "input_dim", self.input_dim, 1)
        check_range(own, "eta0", self.eta0, 0.0, 1e3)
        check_range(own, "tau", self.tau, 0.0, lo_open=True)
        check_range(own, "d_min", self.d_min, 0.0, lo_open=True)
        check_range(own, "d_max", self.d_max, 0.0, lo_open=True)
        check_range(own, "err_threshold", self.err_threshold, 0.0)
        check_range(own, "rho", self.rho, 0.0, lo_open=True)
        check_range(own, "kappa", self.kappa, 0.0, lo_open=True)
        check_range(own, "center_clip", self.center_clip, 0.0, lo_open=True)
        check_int(own, "grid_per_dim", self.grid_per_dim, 2)
        for name, choices in (
            ("basis", BASES),
            ("width_form", WIDTH_FORMS),
            ("quadratic_form", QUADRATIC_FORMS),
            ("center_update", CENTER_UPDATES),
            ("center_step", CENTER_STEPS),
            ("growth", GROWTHS),
            ("novelty_test", NOVELTY_TESTS),
            ("decay", DECAYS),
            ("decay_unit", DECAY_UNITS),
            ("on_full", ON_FULL),
            ("dtype", DTYPES),
        ):
            check_choice(own, name, getattr(self, name), choices)
        if (isinstance(self.d_min, int | float) and isinstance(self.d_max, int | float)
                and self.d_min > self.d_max):
            raise ValueError(
                f"d_min = {self.d_min!r}: exceeds d_max = {self.d_max!r}; allowed: d_min <= d_max"
            )


jax.tree_util.register_dataclass(
    RANConfig,
    data_fields=["eta0", "d_min", "d_max", "err_threshold", "rho", "kappa", "center_clip"],
    meta_fields=[
        "capacity", "input_dim", "tau", "basis", "width_form", "quadratic_form", "center_update",
        "center_step", "growth", "grid_per_dim", "novelty_test", "decay", "decay_unit",
        "on_full", "dtype",
    ],
)


class RANState(NamedTuple):
    """The carried state of a RAN: padded neuron buffers plus schedules and counters.

    Attributes:
      centers: [K, D] centre positions mu_k; rows at and past ``count`` are unused (zeros).
      widths: [K] receptive-field widths sigma_k.
      weights: [K] output weights w_k.
      bias: [] output bias b.
      count: [] int32 number of active neurons.
      d: [] current novelty distance (eq. 11).
      eta: [] current learning rate (eq. 11).
      n_updates: [] int32 samples seen by ``update``.
      n_decay: [] int32 decay ticks so far (equals ``n_updates`` when ``decay_unit == "update"``).
      n_inserted: [] int32 neurons inserted (replacements included).
      saturated: [] bool: an insertion was due but the network was full (``on_full="saturate"``).
    """

    centers: jax.Array
    widths: jax.Array
    weights: jax.Array
    bias: jax.Array
    count: jax.Array
    d: jax.Array
    eta: jax.Array
    n_updates: jax.Array
    n_decay: jax.Array
    n_inserted: jax.Array
    saturated: jax.Array


class UpdateInfo(NamedTuple):
    """What one ``update`` did.

    Attributes:
      error: target minus the prediction before the update (the TD error delta in Q-RAN).
      distance: distance ell to the nearest active centre (eq. 8); +inf when none is active.
      inserted: a neuron was written (first neuron, novelty insertion, or replacement).
      refused: an insertion was due but the network was full and ``on_full == "saturate"``.
      slot: index of the written slot, or -1.
    """

    error: jax.Array
    distance: jax.Array
    inserted: jax.Array
    refused: jax.Array
    slot: jax.Array


def novelty_distance(config: RANConfig, n: jax.Array) -> jax.Array:
    """Novelty threshold d after ``n`` decay ticks (eq. 11), in normalized input units."""
    if config.decay == "literal":
        # d <- d e^{-1/tau} runs while d > d_min, so it stops one tick below d_min, never clips.
        n_stop = jnp.ceil(config.tau * jnp.log(config.d_max / config.d_min))
        schedule = optax.exponential_decay(config.d_max, config.tau, math.exp(-1.0))
        return schedule(jnp.minimum(n, n_stop))
    schedule = optax.exponential_decay(
        config.d_max, config.tau, math.exp(-1.0), end_value=config.d_min
    )
    return schedule(n)


def decayed_rate(mode: str, value0: jax.Array, tau: float, n: jax.Array) -> jax.Array:
    """A rate of eq. (11) after ``n`` ticks, as an optax schedule.

    Args:
      mode: "constant" (``value0``), "literal" (eq. 11 as printed: ``value0 e^{-1/tau}`` from the
        first tick on) or "exponential" (``value0 e^{-n/tau}``).
      value0: the initial value (eta_0 or epsilon_0).
      tau: decay constant, in ticks.
      n: ticks so far.
    """
    if mode == "exponential":
        return optax.exponential_decay(value0, tau, math.exp(-1.0))(n)
    if mode == "literal":
        return jnp.where(n > 0, value0 * math.exp(-1.0 / tau), value0)
    return optax.constant_schedule(value0)(n)


_ETA_MODE = {"canonical": "constant", "literal": "literal", "exponential": "exponential"}


def learning_rate(config: RANConfig, n: jax.Array) -> jax.Array:
    """LMS learning rate eta after ``n`` decay ticks (eq. 11); constant in the canonical mode."""
    return decayed_rate(_ETA_MODE[config.decay], config.eta0, config.tau, n)


def init(config: RANConfig) -> RANState:
    """An empty network (K = 0): all Q-values are zero before the first update (Section III)."""
    dt = jnp.dtype(config.dtype)
    k, dim = config.capacity, config.input_dim
    zero = jnp.zeros((), jnp.int32)
    return RANState(
        centers=jnp.zeros((k, dim), dt),
        widths=jnp.ones((k,), dt),
        weights=jnp.zeros((k,), dt),
        bias=jnp.zeros((), dt),
        count=zero,
        d=jnp.asarray(novelty_distance(config, zero), dt),
        eta=jnp.asarray(learning_rate(config, zero), dt),
        n_updates=zero,
        n_decay=zero,
        n_inserted=zero,
        saturated=jnp.zeros((), bool),
    )


def init_fixed(config: RANConfig, centers: jax.Array, widths: jax.Array) -> RANState:
    """A network with given neurons (the fixed-grid baseline): N active slots, weights 0, b = 0.

    Args:
      config: hyperparameters; ``capacity`` must hold the N neurons (static shapes).
      centers: [N, D] centres in normalized input units.
      widths: [N] (or a scalar) widths sigma_k, normalized input units.

    Raises:
      ValueError: N exceeds ``capacity`` or the centres' dimension is not ``input_dim``.
    """
    state = init(config)
    centers = jnp.asarray(centers, state.centers.dtype)
    n, dim = centers.shape
    if n > config.capacity or dim != config.input_dim:
        raise ValueError(f"RANConfig: a fixed net of {n} neurons in {dim} dimensions needs "
                         f"capacity >= {n} and input_dim = {dim}; got capacity = "
                         f"{config.capacity}, input_dim = {config.input_dim}")
    widths = jnp.broadcast_to(jnp.asarray(widths, state.widths.dtype), (n,))
    return state._replace(centers=state.centers.at[:n].set(centers),
                          widths=state.widths.at[:n].set(widths), count=jnp.int32(n))


def resize(state: RANState, capacity: int) -> RANState:
    """The same network in padded buffers of ``capacity`` slots (cut or padded as ``init`` pads).

    Every function here masks the slots at and past ``count`` out of its sums, so a network gives
    the same numbers at any buffer size that holds its neurons, up to float rounding (XLA may
    order and fuse a sum differently for another length). ``engine.Program.train`` uses it to
    grow small buffers (``experiment.start_capacity``). Works on batched states (leading axes
    before the slot axis); ``config.capacity`` stays the bound on growth.

    Args:
      state: a network (or a batch of them).
      capacity: the new number of slots; at least ``count`` of every network.
    """
    k = state.weights.shape[-1]
    if capacity <= k:
        return state._replace(centers=state.centers[..., :capacity, :],
                              widths=state.widths[..., :capacity],
                              weights=state.weights[..., :capacity])
    extra = capacity - k
    pad = lambda x, v, tail: jnp.concatenate(  # noqa: E731
        [x, jnp.full((*x.shape[:-1 - tail], extra, *x.shape[x.ndim - tail:]), v, x.dtype)],
        axis=-1 - tail)
    return state._replace(centers=pad(state.centers, 0, 1), widths=pad(state.widths, 1, 0),
                          weights=pad(state.weights, 0, 0))


def slots(state: RANState) -> int:
    """The number of slots the padded buffers have now (``config.capacity`` or fewer)."""
    return state.weights.shape[-1]


def active_mask(state: RANState) -> jax.Array:
    """[K] bool: which slots hold a neuron."""
    return jnp.arange(state.weights.shape[0]) < state.count


def width_scale(config: RANConfig, widths: jax.Array) -> jax.Array:
    """The denominator s_k of the basis: rho sigma_k^2 (eqs. 1, 13), or (rho sigma_k)^2 (eq. 7)."""
    if config.basis == "gaussian" and config.width_form == "eq7":
        return (config.rho * widths) ** 2
    return config.rho * widths**2


def _basis_and_slope(config: RANConfig, state: RANState, x: jax.Array):
    """Basis values phi_k(x) and d phi_k / d mu_k for every slot (inactive slots give zeros).

    Returns:
      phi: [K] masked basis values.
      dphi_dmu: [K, D] gradient of each phi_k with respect to its own centre.
    """
    diff = x - state.centers  # [K, D]
    r2 = jnp.sum(diff**2, axis=-1)
    s = width_scale(config, state.widths)
    mask = active_mask(state)
    if config.basis == "gaussian":  # eqs. (1)/(7)
        phi = jnp.exp(-r2 / s)
        slope = phi * 2.0 / s  # d phi / d mu = slope * (x - mu)
    elif config.quadratic_form == "squared":  # eq. (13) with r^2, Platt's form
        inside = r2 < s
        base = jnp.where(inside, 1.0 - r2 / s, 0.0)
        phi = base**2
        slope = 4.0 * base / s
    else:  # eq. (13) as printed, with the distance r
        r = jnp.sqrt(jnp.maximum(r2, jnp.finfo(r2.dtype).tiny))
        inside = r < s
        base = jnp.where(inside, 1.0 - r / s, 0.0)
        phi = base**2
        slope = 2.0 * base / (s * r)
    phi = jnp.where(mask, phi, 0.0)
    slope = jnp.where(mask, slope, 0.0)
    return phi, slope[:, None] * diff


def features(config: RANConfig, state: RANState, x: jax.Array) -> jax.Array:
    """The K basis activations phi(x) (eqs. 1, 7 or 13); inactive slots give 0. x: [D]."""
    return _basis_and_slope(config, state, x)[0]


def predict(config: RANConfig, state: RANState, x: jax.Array) -> jax.Array:
    """The network output w^T phi(x) + b (eq. 2). x: [D]; returns a scalar."""
    return features(config, state, x) @ state.weights + state.bias


def nearest_distance(state: RANState, x: jax.Array) -> jax.Array:
    """Distance ell from x to the nearest active centre (eq. 8); +inf when the network is empty."""
    r2 = jnp.sum((x - state.centers) ** 2, axis=-1)
    r2 = jnp.where(active_mask(state), r2, jnp.inf)
    return jnp.sqrt(jnp.min(r2))


def novel(config: RANConfig, state: RANState, err: jax.Array, ell: jax.Array) -> jax.Array:
    """Eq. (9)'s novelty criterion: the error exceeds epsilon (in size, or signed with
    ``novelty_test = "signed"``) and the nearest centre is farther than the distance d."""
    big_error = jnp.abs(err) > config.err_threshold if config.novelty_test == "abs" else (
        err > config.err_threshold
    )
    return big_error & (ell > state.d)


def _insertion(config, state, x, err, ell):
    """Decides eqs. (6)/(9): whether to write a neuron, where, and with what width and weight.

    Never with ``growth = "fixed_grid"``.
    """
    first = state.count == 0
    is_novel = novel(config, state, err, ell)
    full = state.count >= config.capacity
    if config.on_full == "replace_smallest":
        victim = jnp.argmin(jnp.where(active_mask(state), jnp.abs(state.weights), jnp.inf))
        slot = jnp.where(full, victim, state.count)
        refused = jnp.zeros((), bool)
        insert = first | is_novel
    else:
        slot = state.count
        refused = is_novel & full & ~first
        insert = first | (is_novel & ~full)
    width = jnp.where(first, config.kappa * config.d_max, config.kappa * ell)
    weight = jnp.where(first, 0.0, err)  # eq. (6) puts the first error into the bias
    if config.growth == "fixed_grid":  # the non-growing baseline never writes a neuron
        insert = refused = jnp.zeros((), bool)
    return insert, refused, slot, width, weight


def bounded_center_step(config: RANConfig, delta_mu: jax.Array, widths: jax.Array) -> jax.Array:
    """The centre moves of eq. (10) under ``center_step`` (a variant beyond the paper).

    Args:
      config: ``center_step`` and ``center_clip`` (in widths).
      delta_mu: [K, D] the moves as eq. (10) computes them, normalized input units.
      widths: [K] the neurons' widths sigma_k, normalized input units.

    Returns:
      [K, D]: ``delta_mu`` itself ("unbounded"), each row cut to Euclidean length
      ``center_clip * sigma_k`` with its direction kept ("clipped"), or zeros ("none").
    """
    if config.center_step == "unbounded":
        return delta_mu
    if config.center_step == "none":
        return jnp.zeros_like(delta_mu)
    norm = jnp.sqrt(jnp.sum(delta_mu**2, axis=-1))
    bound = config.center_clip * widths
    scale = jnp.where(norm > bound, bound / jnp.maximum(norm, jnp.finfo(norm.dtype).tiny), 1.0)
    return delta_mu * scale[:, None]


def _lms_step(config, state, x, err, phi, dphi_dmu):
    """Eq. (10): LMS on weights, bias and centres, all from the pre-update parameters.

    The fixed-grid baseline (``growth = "fixed_grid"``) keeps its centres: LMS on w and b only.
    """
    step = state.eta * err
    weights = state.weights + step * phi
    bias = state.bias + step
    if config.growth == "fixed_grid":
        return weights, bias, state.centers
    if config.center_update == "gradient":
        delta_mu = step * state.weights[:, None] * dphi_dmu
    else:  # eq. (10) as printed
        delta_mu = (step * phi * state.weights / state.widths)[:, None] * (x - state.centers)
        delta_mu = jnp.where(active_mask(state)[:, None], delta_mu, 0.0)
    return weights, bias, state.centers + bounded_center_step(config, delta_mu, state.widths)


def write_neuron(insert, slot, buffers, values):
    """The buffers with one neuron's ``values`` in row ``slot`` if ``insert`` (else unchanged).

    A one-row write into each buffer, not a written copy selected against the buffer: XLA then
    updates the row in place instead of copying every slot (a slot past the buffers is dropped).
    """
    return tuple(b.at[slot].set(jnp.where(insert, v, b[slot]))
                 for b, v in zip(buffers, values, strict=True))


def advance(config: RANConfig, state: RANState, ticks: int | jax.Array = 1) -> RANState:
    """Advances the decay schedules of eq. (11) by ``ticks`` (for ``decay_unit="external"``)."""
    n = state.n_decay + jnp.asarray(ticks, jnp.int32)
    dt = state.d.dtype
    return state._replace(
        n_decay=n,
        d=jnp.asarray(novelty_distance(config, n), dt),
        eta=jnp.asarray(learning_rate(config, n), dt),
    )


def update(
    config: RANConfig, state: RANState, x: jax.Array, target: jax.Array
) -> tuple[RANState, UpdateInfo]:
    """One RAN learning step on the sample (x, target): eqs. (6)-(11).

    The error is ``target - predict(x)`` (in Q-RAN, the TD error delta of eq. 5). With no neuron
    the sample becomes the first one (eq. 6); a large error far from every centre inserts a neuron
    (eq. 9); anything else is an LMS step (eq. 10). Then the schedules tick (eq. 11).

    Args:
      config: the network's hyperparameters.
      state: the current network.
      x: [D] input, normalized to the unit cube.
      target: scalar desired output.

    Returns:
      The new state and an ``UpdateInfo``.
    """
    x = jnp.asarray(x, state.centers.dtype)
    # Cast the target too: a float64 target under x64 would otherwise promote the float32 buffers
    # (and break the scan carry of ``fit``).
    target = jnp.asarray(target, state.centers.dtype)
    phi, dphi_dmu = _basis_and_slope(config, state, x)
    err = target - (phi @ state.weights + state.bias)
    ell = nearest_distance(state, x)
    insert, refused, slot, width, weight = _insertion(config, state, x, err, ell)

    weights_l, bias_l, centers_l = _lms_step(config, state, x, err, phi, dphi_dmu)
    # An insertion leaves the other neurons as they were (no LMS step, eqs. 6 and 9).
    centers, widths, weights = write_neuron(
        insert, slot, (jnp.where(insert, state.centers, centers_l), state.widths,
                       jnp.where(insert, state.weights, weights_l)), (x, width, weight))
    first = state.count == 0
    new = state._replace(
        centers=centers, widths=widths, weights=weights,
        bias=jnp.where(insert, jnp.where(first, state.bias + err, state.bias), bias_l),
        count=jnp.where(insert, jnp.minimum(state.count + 1, config.capacity), state.count),
        n_updates=state.n_updates + 1,
        n_inserted=state.n_inserted + insert.astype(jnp.int32),
        saturated=state.saturated | refused,
    )
    if config.decay_unit == "update":
        new = advance(config, new)
    info = UpdateInfo(
        error=err, distance=ell, inserted=insert, refused=refused,
        slot=jnp.where(insert, slot, -1),
    )
    return new, info


def fit(
    config: RANConfig,
    xs: jax.Array,
    ys: jax.Array,
    epochs: int = 1,
    state: RANState | None = None,
) -> tuple[RANState, UpdateInfo]:
    """Supervised training: ``epochs`` passes of ``update`` over (xs, ys) in one ``lax.scan``.

    This is the supervised layer of the layered architecture (Section V-B): the samples are
    (state, v_rot) pairs recorded under a prior controller.

    Args:
      config: hyperparameters.
      xs: [N, D] inputs in the unit cube.
      ys: [N] targets.
      epochs: number of passes (static).
      state: a network to continue from; a fresh one by default.

    Returns:
      The trained state and the per-sample ``UpdateInfo`` stacked over [epochs * N].
    """
    state = init(config) if state is None else state
    xs = jnp.tile(jnp.asarray(xs), (epochs, 1))
    ys = jnp.tile(jnp.asarray(ys), (epochs,))

    def body(s, xy):
        return update(config, s, xy[0], xy[1])

    return jax.lax.scan(body, state, (xs, ys))


def predict_batch(config: RANConfig, state: RANState, xs: jax.Array) -> jax.Array:
    """``predict`` over a batch of inputs. xs: [N, D]; returns [N]."""
    return jax.vmap(lambda x: predict(config, state, x))(xs)
