"""Tile coding (CMAC) as a linear Q-function: the hand-engineered-features baseline.

Q-RAN's claim (Section III) is that the growing RBF network spares the engineering of the state
representation. Tile coding is the classic engineered representation it competes with: Sutton &
Barto, *Reinforcement Learning: An Introduction*, 2nd ed., Sec. 9.5.4 (tile coding), used with
8 tilings for Mountain Car in Fig. 10.2. ``n_tilings`` overlapping grids ("tilings") each cover
the unit box [0, 1]^m; each tiling is displaced from the first by a fraction of a tile, so a state
activates exactly one tile per tiling, and Q(s, u) is the sum of those ``n_tilings`` tiles'
weights for output u. The features are binary and the model is linear, so ``update`` is the LMS
(semi-gradient) step of Sec. 9.5.4 with Sutton's convention that the step size ``lr`` is divided
by the number of tilings: ``lr = 1`` moves the estimate at s all the way to the target.

Geometry (all lengths in units of the normalized state, i.e. fractions of each dimension's range):

* tile width ``w = 1 / tiles_per_dim``;
* tiling t (0..n-1) is shifted by ``o[t, d] = ((t * k_d) mod n) * w / n`` in dimension d, with the
  asymmetric displacement vector ``k_d = 2 d + 1`` (1, 3, 5, ...) of Sec. 9.5.4. A grid of period
  w shifted by ``t * k_d * w / n`` is the same partition as one shifted by that amount mod w; the
  reduction only relabels the tiles so that ``tiles_per_dim + 1`` of them per dimension cover
  [0, 1] (without it, shifts of several tile widths for d >= 1 would push tiles off the box);
* tile coordinate ``c[t, d] = floor((s_d + o[t, d]) / w)`` in ``[0, tiles_per_dim]``.

Indices (one per tiling, int32):

* dense (``hash_size = 0``): ``t * (T + 1)^m + sum_d c[t, d] * (T + 1)^d`` (T = tiles_per_dim;
  dimension 0 the least significant digit), so ``n_features = n_tilings * (T + 1)^m``;
* hashed (``hash_size > 0``): ``hash(t, c[t, 0], ..., c[t, m-1]) mod hash_size``, the hashing of
  Sutton's ``tiles3`` without its collision-free dictionary (a Python dict cannot be traced):
  32-bit FNV-1a over the words ``t, c_0, ..., c_{m-1}`` (``h = (h ^ v) * 16777619`` from
  ``h = 2166136261``), then MurmurHash3's ``fmix32`` finalizer so the low bits that the modulo
  keeps depend on every input word. All arithmetic wraps in uint32. Distinct tiles may collide.

Like ``mlp_q`` and ``ran``, the learner is a pure ``init`` / ``apply`` / ``update`` triple over a
NamedTuple state; the static ``TileConfig`` is a pytree without leaves, so every function jits
and vmaps with the config passed as an ordinary argument. The weights start at zero, so every
output is 0 before the first update, as Section III starts every Q(s, u) at 0.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from qran_jax.base.validate import check_int

MAX_DIM = 8
# Indices are int32: the dense feature count and the hash table must fit.
MAX_INDEX = 2**31 - 1

# 32-bit FNV-1a constants and MurmurHash3 fmix32 multipliers (the hash of the module docstring).
FNV_OFFSET = 2166136261
FNV_PRIME = 16777619
FMIX_1 = 0x85EBCA6B
FMIX_2 = 0xC2B2AE35


@dataclasses.dataclass(frozen=True)
class TileConfig:
    """The static shape of a tile coder (all ints, hashable; a pytree without leaves).

    Attributes:
      dim: m, the number of state dimensions, in [1, 8].
      n_tilings: n, the number of tilings (Sutton & Barto suggest a power of 2, >= 4 m; 8 in
        Fig. 10.2).
      tiles_per_dim: T, tiles per dimension across [0, 1] (tile width 1 / T); each tiling holds
        T + 1 per dimension to cover the box once shifted.
      hash_size: 0 for dense indices, else the number of hashed features.
    """

    dim: int
    n_tilings: int = 8
    tiles_per_dim: int = 8
    hash_size: int = 0

    def __post_init__(self) -> None:
        own = "TileConfig"
        check_int(own, "dim", self.dim, 1, MAX_DIM)
        check_int(own, "n_tilings", self.n_tilings, 1, MAX_INDEX)
        check_int(own, "tiles_per_dim", self.tiles_per_dim, 1, MAX_INDEX)
        check_int(own, "hash_size", self.hash_size, 0, MAX_INDEX)
        if self.hash_size == 0 and _dense_features(self) > MAX_INDEX:
            raise ValueError(
                f"{own}: dense n_tilings * (tiles_per_dim + 1)^dim = {_dense_features(self)} "
                f"exceeds int32 indices ({MAX_INDEX}); set {own}.hash_size in [1, {MAX_INDEX}]")


jax.tree_util.register_dataclass(
    TileConfig, data_fields=[], meta_fields=["dim", "n_tilings", "tiles_per_dim", "hash_size"])


class TileState(NamedTuple):
    """The carried state of one tile-coded linear Q-function.

    Attributes:
      weights: [n_out, F] one weight per (output, feature); Q(s, u) is the sum of output u's
        weights at the n_tilings active features.
      n_updates: [] int32 samples seen by ``update``.
    """

    weights: jax.Array
    n_updates: jax.Array


def _dense_features(cfg: TileConfig) -> int:
    """n * (T + 1)^m as a Python int (may exceed int32; the config check rejects that)."""
    return cfg.n_tilings * (cfg.tiles_per_dim + 1) ** cfg.dim


def n_features(cfg: TileConfig) -> int:
    """F, the number of features: ``n_tilings * (tiles_per_dim + 1)^dim`` dense, else hash_size."""
    return cfg.hash_size if cfg.hash_size > 0 else _dense_features(cfg)


def tile_coords(cfg: TileConfig, s: jax.Array) -> jax.Array:
    """The active tile's grid coordinates in each tiling.

    Args:
      cfg: the tile coder.
      s: [dim] state normalized to [0, 1]^dim; values outside are clipped into the box.

    Returns:
      [n_tilings, dim] int32 coordinates ``c[t, d]`` in [0, tiles_per_dim]; tile ``c`` of tiling
      t spans ``[c w - o[t, d], (c + 1) w - o[t, d])`` in dimension d.
    """
    n, big_t = cfg.n_tilings, cfg.tiles_per_dim
    s = jnp.clip(jnp.asarray(s, jnp.float32).reshape(cfg.dim), 0.0, 1.0)
    k = 2 * jnp.arange(cfg.dim, dtype=jnp.int32) + 1
    # Offsets in units of w / n, reduced mod n: the same partition, labels kept in [0, T].
    units = (jnp.arange(n, dtype=jnp.int32)[:, None] * k[None, :]) % n
    # (s + o) / w = s T + units / n, computed in that form to keep the float error small.
    scaled = s[None, :] * big_t + units.astype(jnp.float32) / n
    return jnp.clip(jnp.floor(scaled).astype(jnp.int32), 0, big_t)


def _fmix32(h: jax.Array) -> jax.Array:
    """MurmurHash3's 32-bit finalizer (uint32 in, uint32 out): every input bit reaches the low bits."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(FMIX_1)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(FMIX_2)
    return h ^ (h >> 16)


def hash_tiles(t: jax.Array, coords: jax.Array, hash_size: int) -> jax.Array:
    """The hashed index of each tile: FNV-1a over (t, c_0, ..., c_{m-1}), fmix32, mod hash_size.

    Args:
      t: [n] int tiling numbers.
      coords: [n, m] int tile coordinates.
      hash_size: the number of features (> 0).

    Returns:
      [n] int32 indices in [0, hash_size).
    """
    h = jnp.full(t.shape, FNV_OFFSET, jnp.uint32)
    words = [t.astype(jnp.uint32)] + [coords[:, d].astype(jnp.uint32)
                                      for d in range(coords.shape[1])]
    for v in words:  # m <= 8 words: a static unrolled loop
        h = (h ^ v) * jnp.uint32(FNV_PRIME)
    return (_fmix32(h) % jnp.uint32(hash_size)).astype(jnp.int32)


def active_tiles(cfg: TileConfig, s: jax.Array) -> jax.Array:
    """The indices of the active features at s, one per tiling.

    Args:
      cfg: the tile coder.
      s: [dim] state normalized to [0, 1]^dim (clipped into it).

    Returns:
      [n_tilings] int32 feature indices in [0, n_features(cfg)); dense indices of distinct tilings
      are distinct (tiling t owns block ``[t (T+1)^m, (t+1) (T+1)^m)``), hashed ones may collide.
    """
    coords = tile_coords(cfg, s)
    t = jnp.arange(cfg.n_tilings, dtype=jnp.int32)
    if cfg.hash_size > 0:
        return hash_tiles(t, coords, cfg.hash_size)
    radix = cfg.tiles_per_dim + 1
    place = jnp.asarray([radix**d for d in range(cfg.dim)], jnp.int32)
    return t * radix**cfg.dim + (coords * place).sum(axis=-1)


def init(cfg: TileConfig, n_out: int, dtype: jnp.dtype = jnp.float32) -> TileState:
    """A fresh coder with zero weights [n_out, F]: every Q is 0 (Section III's start)."""
    check_int("tiles.init", "n_out", n_out, 1)
    return TileState(jnp.zeros((n_out, n_features(cfg)), dtype), jnp.zeros((), jnp.int32))


def apply(cfg: TileConfig, state: TileState, s: jax.Array) -> jax.Array:
    """The outputs [n_out] at state s [dim]: each the sum of its weights at the active tiles."""
    return state.weights[:, active_tiles(cfg, s)].sum(axis=-1)


def update(cfg: TileConfig, state: TileState, s: jax.Array, target: jax.Array | float,
           out_index: jax.Array | int, lr: jax.Array | float) -> tuple[TileState, jax.Array]:
    """One LMS (semi-gradient) step of output ``out_index`` toward ``target`` at s (Sec. 9.5.4).

    Each active tile of that output moves by ``(lr / n_tilings) * error``; the other outputs and
    tiles are unchanged. With dense indices and ``lr = 1`` the output at s then equals the target
    (the n active tiles together move by the full error); a hash collision inside s's own tiles
    makes the step correspondingly larger.

    Args:
      cfg: the tile coder.
      state: the weights.
      s: [dim] state normalized to [0, 1]^dim (clipped into it).
      target: scalar desired output (held constant: a semi-gradient step).
      out_index: which output is fitted (the action's head, or 0 for one output).
      lr: total step size alpha, shared by the n_tilings tiles (Sutton's convention).

    Returns:
      The new state and the error ``target - apply(cfg, state, s)[out_index]`` before the step.
    """
    idx = active_tiles(cfg, s)
    dtype = state.weights.dtype
    err = jnp.asarray(target, dtype) - state.weights[out_index, idx].sum()
    step = jnp.asarray(lr, dtype) / cfg.n_tilings * err
    weights = state.weights.at[out_index, idx].add(step)
    return TileState(weights, state.n_updates + 1), err
