"""Fixed features of a learner's state for linear Q-functions (issue 30's learnability ladder).

Q(s, a) = theta . phi(s, a) with phi built from a feature map of the normalized state s in
[0, 1]^m (the learner's input, Section IV-C):

- ``poly``: every monomial of x = 2 s - 1 (in [-1, 1]^m) up to ``degree``; degree 1 is
  [1, x_alpha, x_beta], whose greedy policy switches on a straight line: the prior's own class
  (eq. 15 discretized is bang-bang on the sign of a linear function of alpha, beta);
- ``grid``: Gaussian bumps on a ``grid`` x ``grid`` lattice of the box (width: the spacing), a
  fixed RBF grid, local like the RAN's neurons;
- ``tiles``: Sutton's tile coding (``tiles.active_tiles``) as dense binary features, local too;
- ``dueling`` (after Wang et al., 2016): a rich value part V(s) on the grid shared by every
  action plus a simple advantage part A(s, a) on the poly features, centred over the actions
  (``(e_a - 1/A) x phi_poly(s)``), so the ranking of actions comes from the poly part alone.

Every kind but dueling has one weight vector per action: ``phi(s, a) = e_a x phi(s)``.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from qran_jax.base.validate import check_choice, check_int
from qran_jax.learn import tiles

KINDS = ("poly", "grid", "tiles", "dueling")


@dataclasses.dataclass(frozen=True)
class FeatureConfig:
    """The static shape of a feature map (hashable; a pytree without leaves).

    Attributes:
      kind: one of ``KINDS``.
      dim: m, the state's dimension.
      n_actions: A, the size of the action set.
      degree: the poly features' (and dueling's advantage part's) highest total degree, 1 to 3.
      grid: points per dimension of the RBF grid (and dueling's value part).
      tile_tilings, tile_per_dim: the tile coder's tilings and tiles per dimension.
    """

    kind: str = "poly"
    dim: int = 2
    n_actions: int = 2
    degree: int = 1
    grid: int = 15
    tile_tilings: int = 8
    tile_per_dim: int = 8

    def __post_init__(self) -> None:
        own = "FeatureConfig"
        check_choice(own, "kind", self.kind, KINDS)
        check_int(own, "dim", self.dim, 1, tiles.MAX_DIM)
        check_int(own, "n_actions", self.n_actions, 2)
        check_int(own, "degree", self.degree, 1, 3)
        check_int(own, "grid", self.grid, 2, 64)
        check_int(own, "tile_tilings", self.tile_tilings, 1, 64)
        check_int(own, "tile_per_dim", self.tile_per_dim, 1, 64)

    # The feature-map interface of ``batch``'s estimators (any object with these three).
    def q_features(self, s: jax.Array, a: jax.Array) -> jax.Array:
        """[D] phi(s, a) (``q_features``)."""
        return q_features(self, s, a)

    def all_q_features(self, s: jax.Array) -> jax.Array:
        """[A, D] phi(s, a) of every action (``all_q_features``)."""
        return all_q_features(self, s)

    @property
    def size(self) -> int:
        """D (``n_features``)."""
        return n_features(self)


jax.tree_util.register_dataclass(FeatureConfig, data_fields=[],
                                 meta_fields=[f.name for f in dataclasses.fields(FeatureConfig)])


def poly_exponents(dim: int, degree: int) -> np.ndarray:
    """[F, dim] the exponents of every monomial of total degree <= ``degree``, by degree, then
    lexicographically descending (dim 2, degree 2: 1, x0, x1, x0^2, x0 x1, x1^2)."""
    rows = [e for d in range(degree + 1)
            for e in sorted((e for e in itertools.product(range(d + 1), repeat=dim)
                             if sum(e) == d), reverse=True)]
    return np.asarray(rows, np.int32).reshape(-1, dim)


def poly(s: jax.Array, degree: int) -> jax.Array:
    """[F] the monomials of x = 2 s - 1 up to ``degree`` (``poly_exponents`` order)."""
    x = 2.0 * jnp.asarray(s, jnp.float32) - 1.0
    e = jnp.asarray(poly_exponents(x.shape[-1], degree))
    return jnp.prod(x[None, :] ** e, axis=-1)


def grid_rbf(s: jax.Array, n: int) -> jax.Array:
    """[n^m] Gaussian bumps exp(-|s - c|^2 / (2 w^2)) at the lattice points c of [0, 1]^m,
    w = 1 / (n - 1) their spacing (the first dimension varies slowest)."""
    s = jnp.asarray(s, jnp.float32)
    axis = jnp.linspace(0.0, 1.0, n)
    centres = jnp.stack(jnp.meshgrid(*([axis] * s.shape[-1]), indexing="ij"), -1).reshape(
        -1, s.shape[-1])
    width = 1.0 / (n - 1)
    return jnp.exp(-jnp.sum((s[None, :] - centres) ** 2, -1) / (2.0 * width**2))


def _tile_config(cfg: FeatureConfig) -> tiles.TileConfig:
    return tiles.TileConfig(dim=cfg.dim, n_tilings=cfg.tile_tilings,
                            tiles_per_dim=cfg.tile_per_dim)


def state_features(cfg: FeatureConfig, s: jax.Array) -> jax.Array:
    """[F] phi(s) of a poly, grid or tiles map (dueling has two parts: ``q_features``)."""
    if cfg.kind == "poly":
        return poly(s, cfg.degree)
    if cfg.kind == "grid":
        return grid_rbf(s, cfg.grid)
    if cfg.kind == "tiles":
        tc = _tile_config(cfg)
        return jnp.zeros(tiles.n_features(tc), jnp.float32).at[tiles.active_tiles(tc, s)].add(1.0)
    raise ValueError(f"state_features: {cfg.kind!r} has no single state map; use q_features")


def n_features(cfg: FeatureConfig) -> int:
    """D, the length of ``q_features``."""
    n_poly = len(poly_exponents(cfg.dim, cfg.degree))
    if cfg.kind == "dueling":
        return cfg.grid**cfg.dim + cfg.n_actions * n_poly
    per_state = {"poly": n_poly, "grid": cfg.grid**cfg.dim,
                 "tiles": tiles.n_features(_tile_config(cfg))}[cfg.kind]
    return cfg.n_actions * per_state


def q_features(cfg: FeatureConfig, s: jax.Array, a: jax.Array) -> jax.Array:
    """[D] phi(s, a): ``e_a x phi(s)``; dueling ``[phi_grid(s), (e_a - 1/A) x phi_poly(s)]``."""
    onehot = jax.nn.one_hot(a, cfg.n_actions, dtype=jnp.float32)
    if cfg.kind == "dueling":
        centred = onehot - 1.0 / cfg.n_actions
        return jnp.concatenate([grid_rbf(s, cfg.grid),
                                (centred[:, None] * poly(s, cfg.degree)[None, :]).ravel()])
    return (onehot[:, None] * state_features(cfg, s)[None, :]).ravel()


def all_q_features(cfg: FeatureConfig, s: jax.Array) -> jax.Array:
    """[A, D] phi(s, a) of every action."""
    return jax.vmap(lambda a: q_features(cfg, s, a))(jnp.arange(cfg.n_actions))
