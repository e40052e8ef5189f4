"""Tests of ``qran_jax.learn.tiles``: tile coding (Sutton & Barto, 2nd ed., Sec. 9.5.4).

The references are written from the definition, not from ``tiles.py``: plain-Python float64 loops
over tilings and dimensions for the tile coordinates and indices, the hash re-implemented in NumPy
uint32 arithmetic, and the LMS step in float64 NumPy on an explicit feature vector.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qran_jax.learn import tiles
from qran_jax.learn.tiles import TileConfig

CONFIGS = [
    TileConfig(dim=1, n_tilings=8, tiles_per_dim=8),
    TileConfig(dim=2, n_tilings=8, tiles_per_dim=8),
    TileConfig(dim=2, n_tilings=4, tiles_per_dim=5),
    TileConfig(dim=4, n_tilings=16, tiles_per_dim=3),
    TileConfig(dim=1, n_tilings=8, tiles_per_dim=8, hash_size=97),
    TileConfig(dim=2, n_tilings=8, tiles_per_dim=8, hash_size=4096),
    TileConfig(dim=4, n_tilings=8, tiles_per_dim=6, hash_size=1000),
]
DENSE = [c for c in CONFIGS if c.hash_size == 0]
# Float32 (module) and float64 (reference) may floor differently this close to a tile edge.
EDGE = 1e-4


# ------------------------------------------------------------------------------------------------
# Independent references.
# ------------------------------------------------------------------------------------------------


def ref_offset(cfg: TileConfig, t: int, d: int) -> float:
    """o[t, d]: tiling t's shift in dim d, ``t k_d w / n`` with k_d = 2d + 1, reduced mod w."""
    w = 1.0 / cfg.tiles_per_dim
    return ((t * (2 * d + 1)) % cfg.n_tilings) * w / cfg.n_tilings


def ref_coords(cfg: TileConfig, s) -> tuple[list[list[int]], float]:
    """Tile coordinates [n][m] at s by a float64 loop, and the least distance to a tile edge."""
    w = 1.0 / cfg.tiles_per_dim
    inside = [0.0 < float(x) < 1.0 for x in s]
    s = [min(max(float(x), 0.0), 1.0) for x in s]
    coords, margin = [], math.inf
    for t in range(cfg.n_tilings):
        row = []
        for d in range(cfg.dim):
            u = (s[d] + ref_offset(cfg, t, d)) / w
            row.append(min(max(math.floor(u), 0), cfg.tiles_per_dim))
            if inside[d]:  # a clipped coordinate, on 0 or 1, is exact in float32 too
                margin = min(margin, abs(u - round(u)))
        coords.append(row)
    return coords, margin


def ref_hash(t: int, coords: list[int], hash_size: int) -> int:
    """FNV-1a over the 32-bit words (t, c_0, ...), MurmurHash3 fmix32, mod hash_size (uint32)."""
    u32 = np.uint32
    h = np.array([2166136261], u32)
    for v in [t, *coords]:
        h = (h ^ u32(v)) * u32(16777619)
    h ^= h >> u32(16)
    h *= u32(0x85EBCA6B)
    h ^= h >> u32(13)
    h *= u32(0xC2B2AE35)
    h ^= h >> u32(16)
    return int(h[0] % u32(hash_size))


def ref_active(cfg: TileConfig, s) -> tuple[list[int], float]:
    """The active feature indices at s (one per tiling) and the edge margin of ``ref_coords``."""
    coords, margin = ref_coords(cfg, s)
    radix = cfg.tiles_per_dim + 1
    out = []
    for t, row in enumerate(coords):
        if cfg.hash_size:
            out.append(ref_hash(t, row, cfg.hash_size))
        else:
            out.append(t * radix**cfg.dim + sum(c * radix**d for d, c in enumerate(row)))
    return out, margin


def ref_features(cfg: TileConfig, s) -> np.ndarray:
    """The binary (count, if hashed tiles collide) feature vector phi(s) [F], float64."""
    phi = np.zeros(tiles.n_features(cfg))
    for i in ref_active(cfg, s)[0]:
        phi[i] += 1.0
    return phi


def random_weights(cfg: TileConfig, n_out: int, seed: int) -> tiles.TileState:
    rng = np.random.default_rng(seed)
    w = rng.normal(0.0, 0.3, (n_out, tiles.n_features(cfg))).astype(np.float32)
    return tiles.TileState(jnp.asarray(w), jnp.zeros((), jnp.int32))


# ------------------------------------------------------------------------------------------------
# 1. Indices against the reference.
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cfg", CONFIGS, ids=str)
def test_active_tiles_match_reference(cfg):
    rng = np.random.default_rng(cfg.dim * 100 + cfg.n_tilings + cfg.hash_size)
    # Some states outside the box, to exercise the clipping.
    states = rng.uniform(-0.2, 1.2, (200, cfg.dim)).astype(np.float32)
    got = np.asarray(jax.jit(jax.vmap(tiles.active_tiles, in_axes=(None, 0)))(cfg, states))
    assert got.shape == (200, cfg.n_tilings) and got.dtype == np.int32
    checked = 0
    for s, row in zip(states, got, strict=True):
        want, margin = ref_active(cfg, s)
        if margin < EDGE:
            continue
        checked += 1
        assert row.tolist() == want, s
    assert checked > 150
    assert np.all((got >= 0) & (got < tiles.n_features(cfg)))


def test_n_features():
    assert tiles.n_features(TileConfig(dim=2, n_tilings=8, tiles_per_dim=8)) == 8 * 81
    assert tiles.n_features(TileConfig(dim=4, n_tilings=16, tiles_per_dim=3)) == 16 * 4**4
    assert tiles.n_features(TileConfig(dim=8, hash_size=4096)) == 4096


def test_hash_spreads_features():
    # The hash must use the table: many distinct tiles, mapped to many distinct slots.
    cfg = TileConfig(dim=2, n_tilings=8, tiles_per_dim=8, hash_size=4096)
    states = np.random.default_rng(3).uniform(0, 1, (2000, 2)).astype(np.float32)
    idx = np.asarray(jax.vmap(tiles.active_tiles, in_axes=(None, 0))(cfg, states))
    assert len(np.unique(idx)) > 0.5 * 8 * 81


# ------------------------------------------------------------------------------------------------
# 2. The active tile of each tiling contains the state.
# ------------------------------------------------------------------------------------------------


def decode(cfg: TileConfig, index: int) -> tuple[int, list[int]]:
    """(tiling, coordinates) of a dense index: the mixed radix read back."""
    radix = cfg.tiles_per_dim + 1
    t, rest = divmod(index, radix**cfg.dim)
    coords = []
    for _ in range(cfg.dim):
        rest, c = divmod(rest, radix)
        coords.append(c)
    return t, coords


def tile_box(cfg: TileConfig, t: int, coords: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """[lo, hi) of tile ``coords`` of tiling t, per dimension, in float64."""
    w = 1.0 / cfg.tiles_per_dim
    lo = np.array([c * w - ref_offset(cfg, t, d) for d, c in enumerate(coords)])
    return lo, lo + w


@pytest.mark.parametrize("cfg", DENSE, ids=str)
def test_active_tile_contains_state(cfg):
    states = np.random.default_rng(7).uniform(0, 1, (200, cfg.dim)).astype(np.float32)
    idx = np.asarray(jax.vmap(tiles.active_tiles, in_axes=(None, 0))(cfg, states))
    for s, row in zip(states.astype(np.float64), idx, strict=True):
        for t_want, i in enumerate(row.tolist()):
            t, coords = decode(cfg, i)
            assert t == t_want
            lo, hi = tile_box(cfg, t, coords)
            assert np.all(lo - 1e-6 <= s) and np.all(s < hi + 1e-6), (s, t, coords)


# ------------------------------------------------------------------------------------------------
# 3. Generalization.
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cfg", DENSE, ids=str)
def test_same_tiles_same_q_and_far_states_share_none(cfg):
    rng = np.random.default_rng(11)
    state = random_weights(cfg, 3, seed=1)
    q = jax.jit(tiles.apply)
    w = 1.0 / cfg.tiles_per_dim
    for s in rng.uniform(0, 1, (50, cfg.dim)):
        idx = np.asarray(tiles.active_tiles(cfg, jnp.asarray(s, jnp.float32))).tolist()
        # The intersection of s's tiles over all tilings, shrunk away from its edges.
        lo, hi = np.zeros(cfg.dim), np.ones(cfg.dim)
        for i in idx:
            t_lo, t_hi = tile_box(cfg, *decode(cfg, i))
            lo, hi = np.maximum(lo, t_lo), np.minimum(hi, t_hi)
        pad = 0.05 * (hi - lo)
        s2 = rng.uniform(lo + pad, hi - pad)
        assert np.asarray(tiles.active_tiles(cfg, jnp.asarray(s2, jnp.float32))).tolist() == idx
        np.testing.assert_array_equal(q(cfg, state, s), q(cfg, state, s2))
        # Moved by more than one tile width in one dimension: no tile in common (dense).
        d = rng.integers(cfg.dim)
        s3 = s.copy()
        s3[d] = s[d] + 1.05 * w if s[d] + 1.05 * w <= 1.0 else s[d] - 1.05 * w
        if not 0.0 <= s3[d] <= 1.0:
            continue
        idx3 = np.asarray(tiles.active_tiles(cfg, jnp.asarray(s3, jnp.float32))).tolist()
        assert not set(idx) & set(idx3), (s, s3)


@pytest.mark.parametrize("cfg", DENSE, ids=str)
def test_partition_is_the_unreduced_shifted_grid(cfg):
    # Two states share tiling t's tile iff they share a cell of the grid shifted by the
    # unreduced Sec. 9.5.4 offset t * k_d * w / n (the mod-w reduction only relabels tiles).
    rng = np.random.default_rng(5)
    w = 1.0 / cfg.tiles_per_dim
    a = rng.uniform(0, 1, (300, cfg.dim))
    b = np.clip(a + rng.uniform(-w, w, a.shape), 0, 1)
    act = jax.vmap(tiles.active_tiles, in_axes=(None, 0))
    ia = np.asarray(act(cfg, a.astype(np.float32)))
    ib = np.asarray(act(cfg, b.astype(np.float32)))
    same_seen = diff_seen = 0
    for n in range(len(a)):
        for t in range(cfg.n_tilings):
            raw = [t * (2 * d + 1) * w / cfg.n_tilings for d in range(cfg.dim)]
            ua = [(a[n, d] + raw[d]) / w for d in range(cfg.dim)]
            ub = [(b[n, d] + raw[d]) / w for d in range(cfg.dim)]
            if min(abs(u - round(u)) for u in ua + ub) < EDGE:
                continue
            same = all(math.floor(x) == math.floor(y) for x, y in zip(ua, ub, strict=True))
            assert (ia[n, t] == ib[n, t]) == same
            same_seen += same
            diff_seen += not same
    assert same_seen > 100 and diff_seen > 100


# ------------------------------------------------------------------------------------------------
# 4. The LMS step.
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("cfg", [DENSE[1], DENSE[3], TileConfig(dim=2, hash_size=64)], ids=str)
def test_update_matches_float64_lms(cfg):
    rng = np.random.default_rng(13)
    n_out = 3
    state = random_weights(cfg, n_out, seed=2)
    w_ref = np.asarray(state.weights, np.float64)
    step = jax.jit(tiles.update)
    for k in range(20):
        s = rng.uniform(0, 1, cfg.dim)
        target, out, lr = rng.normal(), int(rng.integers(n_out)), rng.uniform(0.05, 1.0)
        phi = ref_features(cfg, s)
        err_ref = target - w_ref[out] @ phi
        w_ref[out] += lr / cfg.n_tilings * err_ref * phi
        state, err = step(cfg, state, jnp.asarray(s, jnp.float32), target, out, lr)
        assert abs(float(err) - err_ref) < 1e-5
        np.testing.assert_allclose(np.asarray(state.weights), w_ref, atol=1e-6, rtol=0)
        assert int(state.n_updates) == k + 1


@pytest.mark.parametrize("cfg", DENSE, ids=str)
def test_unit_step_reaches_target_other_outputs_unchanged(cfg):
    s = jnp.asarray(np.random.default_rng(17).uniform(0, 1, cfg.dim), jnp.float32)
    state = random_weights(cfg, 3, seed=4)
    new, err = tiles.update(cfg, state, s, 2.5, 1, 1.0)
    assert abs(float(err) - (2.5 - float(tiles.apply(cfg, state, s)[1]))) < 1e-6
    after = tiles.apply(cfg, new, s)
    assert abs(float(after[1]) - 2.5) < 1e-5
    for u in (0, 2):
        np.testing.assert_array_equal(new.weights[u], state.weights[u])
    # From zero weights the arithmetic is exact: 8 tiles of 2.5 / 8.
    zero = tiles.init(cfg, 3)
    assert float(jnp.abs(tiles.apply(cfg, zero, s)).max()) == 0.0
    new, _ = tiles.update(cfg, zero, s, 2.5, 1, 1.0)
    assert float(tiles.apply(cfg, new, s)[1]) == 2.5
    _, err = tiles.update(cfg, new, s, 2.5, 1, 1.0)
    assert float(err) == 0.0


def test_init_shape_and_dtype():
    cfg = TileConfig(dim=2, n_tilings=4, tiles_per_dim=5)
    st = tiles.init(cfg, 3, dtype=jnp.bfloat16)
    assert st.weights.shape == (3, 4 * 36) and st.weights.dtype == jnp.bfloat16
    assert st.n_updates.dtype == jnp.int32 and int(st.n_updates) == 0


# ------------------------------------------------------------------------------------------------
# 5. Learning, jit and vmap.
# ------------------------------------------------------------------------------------------------


def target_fn(s: np.ndarray) -> np.ndarray:
    return np.sin(3 * s[..., 0]) + np.cos(2 * s[..., 1])


def test_learns_smooth_2d_function():
    cfg = TileConfig(dim=2, n_tilings=8, tiles_per_dim=8)
    rng = np.random.default_rng(19)
    xs = rng.uniform(0, 1, (2000, 2)).astype(np.float32)
    ys = target_fn(xs).astype(np.float32)
    test_x = rng.uniform(0, 1, (500, 2)).astype(np.float32)

    @jax.jit
    def fit(state):
        def epoch(st, _):
            def one(st, xy):
                return tiles.update(cfg, st, xy[0], xy[1], 0, 0.1)[0], None
            return jax.lax.scan(one, st, (jnp.asarray(xs), jnp.asarray(ys)))[0], None
        return jax.lax.scan(epoch, state, None, length=10)[0]

    state = fit(tiles.init(cfg, 1))
    pred = np.asarray(jax.vmap(tiles.apply, in_axes=(None, None, 0))(cfg, state, test_x))[:, 0]
    rms = float(np.sqrt(np.mean((pred - target_fn(test_x)) ** 2)))
    assert rms < 0.1, rms
    assert int(state.n_updates) == 20000


@pytest.mark.parametrize("cfg", [DENSE[1], CONFIGS[-1]], ids=str)
def test_jit_vmap_over_agents_matches_loop(cfg):
    rng = np.random.default_rng(23)
    agents = [random_weights(cfg, 2, seed=10 + i) for i in range(4)]
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *agents)
    s = jnp.asarray(rng.uniform(0, 1, (4, cfg.dim)), jnp.float32)
    target = jnp.asarray(rng.normal(size=4), jnp.float32)
    out = jnp.asarray([0, 1, 1, 0])
    lr = jnp.asarray([0.1, 0.5, 1.0, 0.3], jnp.float32)
    v_apply = jax.jit(jax.vmap(tiles.apply, in_axes=(None, 0, 0)))
    v_update = jax.jit(jax.vmap(tiles.update, in_axes=(None, 0, 0, 0, 0, 0)))
    q_b = v_apply(cfg, batch, s)
    new_b, err_b = v_update(cfg, batch, s, target, out, lr)
    for i, st in enumerate(agents):
        np.testing.assert_allclose(q_b[i], tiles.apply(cfg, st, s[i]), rtol=0, atol=1e-6)
        new, err = tiles.update(cfg, st, s[i], target[i], out[i], lr[i])
        np.testing.assert_allclose(err_b[i], err, rtol=0, atol=1e-6)
        np.testing.assert_allclose(new_b.weights[i], new.weights, rtol=0, atol=1e-6)
        assert int(new_b.n_updates[i]) == 1


def test_outside_box_is_clipped():
    cfg = TileConfig(dim=2)
    act = jax.jit(tiles.active_tiles)
    np.testing.assert_array_equal(act(cfg, jnp.asarray([-3.0, 7.0])),
                                  act(cfg, jnp.asarray([0.0, 1.0])))


# ------------------------------------------------------------------------------------------------
# 6. Validation.
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, field, allowed", [
    ({"dim": 2, "n_tilings": 0}, "n_tilings", "1.."),
    ({"dim": 2, "tiles_per_dim": 0}, "tiles_per_dim", "1.."),
    ({"dim": 2, "hash_size": -1}, "hash_size", "0.."),
    ({"dim": 0}, "dim", "1..8"),
    ({"dim": 9}, "dim", "1..8"),
])
def test_bad_static_value_raises(kwargs, field, allowed):
    with pytest.raises(ValueError, match=rf"^{field} = -?\d+: out of range") as exc:
        TileConfig(**kwargs)
    assert f"allowed: {allowed}" in str(exc.value)


def test_non_int_and_oversized_dense_raise():
    with pytest.raises(ValueError, match=r"^n_tilings = 8\.0: expected an integer"):
        TileConfig(dim=2, n_tilings=8.0)
    with pytest.raises(ValueError, match=r"hash_size"):
        TileConfig(dim=8, tiles_per_dim=20)
    assert tiles.n_features(TileConfig(dim=8, tiles_per_dim=20, hash_size=1 << 20)) == 1 << 20
