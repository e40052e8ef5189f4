"""Tests of ``qran_jax.learn.ran``: the Resource Allocating Network of Section III, eqs. (1)-(13).

The core check is an independent float64 NumPy implementation of eqs. (6)-(11) (``RefRAN``, below,
written from the paper and not from ``ran.py``: a true variable-size network held in growing
arrays, not padded buffers) that the JAX implementation must follow decision for decision.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from qran_jax.learn import ran
from qran_jax.learn.ran import RANConfig


def x64():
    """A context manager enabling float64 for its body only (the rest of the suite runs float32)."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64  # older JAX

    return enable_x64()


# ------------------------------------------------------------------------------------------------
# Independent reference: eqs. (6)-(11) in float64 NumPy, one sample at a time.
# ------------------------------------------------------------------------------------------------


class RefRAN:
    """A RAN as a plain variable-size network: K neurons in arrays that grow by one per insertion.

    Follows the paper's algorithm, steps 5-10 of Section III:
      eq. (6):  K = 0 -> mu_1 = x, sigma_1 = kappa d_max, w_1 = 0, b = delta.
      eq. (8):  ell = min_k ||x - mu_k||.
      eq. (9):  |delta| > eps (or delta > eps, "signed") and ell > d -> new neuron
                mu = x, sigma = kappa ell, w = delta.
      eq. (10): else w += eta delta phi, b += eta delta, and the centres move, either along
                -eta dE/dmu_k with E = delta^2 / 2 ("gradient", derived here by hand for each
                basis), or as eq. (10) is printed: eta delta phi_k w_k (x - mu_k) / sigma_k.
      eq. (11): after each sample the decay ticks and d, eta follow the chosen schedule.
    Bases: eq. (1) exp(-r^2 / (rho sigma^2)), eq. (7) exp(-r^2 / (rho sigma)^2), eq. (13)
    (1 - r / (rho sigma^2))^2 inside its support, or Platt's (1 - r^2 / (rho sigma^2))^2.
    """

    def __init__(self, cfg: RANConfig):
        self.cfg = cfg
        self.centers = np.zeros((0, cfg.input_dim))
        self.widths = np.zeros(0)
        self.weights = np.zeros(0)
        self.bias = 0.0
        self.ticks = 0
        self.d = float(cfg.d_max)
        self.eta = float(cfg.eta0)
        self.saturated = False

    @property
    def K(self) -> int:
        return len(self.weights)

    def _scale(self, sigma):
        c = self.cfg
        if c.basis == "gaussian" and c.width_form == "eq7":
            return (c.rho * sigma) ** 2
        return c.rho * sigma**2

    def phi_and_dphi(self, x):
        """phi_k(x) [K] and d phi_k / d mu_k [K, D]."""
        c = self.cfg
        diff = x[None, :] - self.centers
        r2 = np.sum(diff**2, axis=1)
        s = self._scale(self.widths)
        if c.basis == "gaussian":
            phi = np.exp(-r2 / s)
            # d/dmu exp(-|x-mu|^2/s) = exp(.) * 2 (x - mu) / s
            dphi = (phi * 2.0 / s)[:, None] * diff
        elif c.quadratic_form == "squared":
            u = np.where(r2 < s, 1.0 - r2 / s, 0.0)
            phi = u**2
            # d/dmu (1 - |x-mu|^2/s)^2 = 2u * 2 (x - mu) / s
            dphi = (4.0 * u / s)[:, None] * diff
        else:
            r = np.sqrt(r2)
            u = np.where(r < s, 1.0 - r / s, 0.0)
            phi = u**2
            # d/dmu (1 - |x-mu|/s)^2 = 2u (x - mu) / (s r)
            dphi = (2.0 * u / (s * np.maximum(r, 1e-300)))[:, None] * diff
        return phi, dphi

    def predict(self, x):
        x = np.asarray(x, np.float64)
        if self.K == 0:
            return self.bias
        return float(self.phi_and_dphi(x)[0] @ self.weights + self.bias)

    def _tick(self):
        c = self.cfg
        self.ticks += 1
        n = self.ticks
        if c.decay == "literal":  # eq. (11) exactly as printed
            if self.d > c.d_min:
                self.d *= math.exp(-1.0 / c.tau)
            self.eta = c.eta0 * math.exp(-1.0 / c.tau)
        else:
            self.d = max(c.d_max * math.exp(-n / c.tau), c.d_min)
            self.eta = c.eta0 * math.exp(-n / c.tau) if c.decay == "exponential" else c.eta0

    def update(self, x, target):
        """One sample. Returns (inserted, refused, slot, error)."""
        c = self.cfg
        x = np.asarray(x, np.float64)
        delta = float(target) - self.predict(x)  # eq. (5), pre-update parameters
        inserted, refused, slot = False, False, -1
        if self.K == 0:  # eq. (6)
            self.centers = x[None, :].copy()
            self.widths = np.array([c.kappa * c.d_max])
            self.weights = np.array([0.0])
            self.bias += delta
            inserted, slot = True, 0
        else:
            ell = float(np.min(np.linalg.norm(x[None, :] - self.centers, axis=1)))  # eq. (8)
            big = abs(delta) > c.err_threshold if c.novelty_test == "abs" else delta > c.err_threshold
            if big and ell > self.d:  # eq. (9)
                if c.capacity > self.K:
                    self.centers = np.vstack([self.centers, x[None, :]])
                    self.widths = np.append(self.widths, c.kappa * ell)
                    self.weights = np.append(self.weights, delta)
                    inserted, slot = True, self.K - 1
                elif c.on_full == "replace_smallest":
                    slot = int(np.argmin(np.abs(self.weights)))
                    self.centers[slot] = x
                    self.widths[slot] = c.kappa * ell
                    self.weights[slot] = delta
                    inserted = True
                else:
                    refused = True
                    self.saturated = True
            if not inserted:  # eq. (10), all from the pre-update parameters
                phi, dphi = self.phi_and_dphi(x)
                step = self.eta * delta
                if c.center_update == "gradient":
                    dmu = step * self.weights[:, None] * dphi
                else:
                    dmu = (step * phi * self.weights / self.widths)[:, None] * (x[None, :] - self.centers)
                self.weights = self.weights + step * phi
                self.bias += step
                self.centers = self.centers + dmu
        if c.decay_unit == "update":
            self._tick()
        return inserted, refused, slot, delta


def target_fn(xs):
    """A smooth target on the unit cube (a few bumps along x0, x1; a ramp along x2)."""
    return np.sin(2 * np.pi * xs[:, 0]) * np.cos(np.pi * xs[:, 1]) + 0.5 * xs[:, 2]


def make_stream(n: int, seed: int, dim: int = 3, noise: float = 0.05):
    rng = np.random.default_rng(seed)
    xs = rng.uniform(0.0, 1.0, (n, dim))
    ys = target_fn(xs) + noise * rng.standard_normal(n)
    return xs, ys


# Hyperparameters of the reference comparison. Table I's (eta0 = 0.3, d_min = 0.07, tau = 50) make
# the centre LMS step on this 3-D noisy stream overshoot (Gaussian slope ~ 2 / (rho sigma^2) with
# sigma ~ 0.06), the centres fly off and the run becomes chaotic, so any two correct
# implementations part ways after a few hundred steps on rounding alone. A smaller eta0 and a
# coarser d_min keep the dynamics contractive; eps = 0.15 (3x the noise) with d_min = 0.1 gives
# ~250 insertions and ~1750 LMS steps over 2000 samples.
REF_PARAMS = dict(
    capacity=512, input_dim=3, eta0=0.05, tau=100.0, d_min=0.1, d_max=0.7, err_threshold=0.15,
    dtype="float64",
)

REF_CASES = [
    pytest.param(dict(basis=b, center_update=c), id=f"{b}-{c}")
    for b in ("gaussian", "quadratic")
    for c in ("gradient", "paper_eq10")
] + [
    # eq. (7)'s (rho sigma)^2 is rho = 2.67 times eq. (1)'s rho sigma^2: neurons overlap ~4x more
    # (eta ||phi||^2 up to 1.3 at eta0 = 0.05, vs 0.5 with eq. 1) and, with the centres moving
    # too, the run turns chaotic after ~600 steps; eta0 = 0.02 brings it back to eq. (1)'s regime.
    pytest.param(dict(width_form="eq7", eta0=0.02), id="gaussian-eq7"),
    pytest.param(dict(quadratic_form="paper_eq13", basis="quadratic"), id="quadratic-paper_eq13"),
    pytest.param(dict(decay="literal"), id="decay-literal"),
    pytest.param(dict(decay="exponential", tau=300.0), id="decay-exponential"),
    pytest.param(dict(novelty_test="signed"), id="novelty-signed"),
    pytest.param(dict(capacity=32), id="saturate-32"),
    pytest.param(dict(capacity=32, on_full="replace_smallest"), id="replace_smallest-32"),
]


@pytest.mark.parametrize("overrides", REF_CASES)
def test_matches_numpy_reference(overrides):
    cfg = RANConfig(**{**REF_PARAMS, **overrides})
    n = 2000
    xs, ys = make_stream(n, seed=0)

    ref = RefRAN(cfg)
    steps = [ref.update(x, y) for x, y in zip(xs, ys, strict=True)]
    r_ins = np.array([s[0] for s in steps])
    r_ref = np.array([s[1] for s in steps])
    r_slot = np.array([s[2] for s in steps])
    r_err = np.array([s[3] for s in steps])

    with x64():
        state, info = ran.fit(cfg, jnp.asarray(xs), jnp.asarray(ys))
        state, info = jax.device_get((state, info))
    assert state.centers.dtype == np.float64

    # The comparison is only meaningful while the dynamics are tame (see REF_PARAMS).
    assert np.abs(ref.weights).max() < 5 and np.abs(ref.centers).max() < 2, "reference diverged"
    mismatch = np.flatnonzero(r_ins != info.inserted)
    assert mismatch.size == 0, f"insertion decisions differ first at step {mismatch[:1]}"
    np.testing.assert_array_equal(r_ref, info.refused)
    np.testing.assert_array_equal(r_slot, info.slot)
    n_ins = int(r_ins.sum())
    assert n_ins >= min(100, cfg.capacity) and n - n_ins >= 1000, f"{n_ins} insertions: too few"
    if overrides.get("capacity") == 32:
        assert ref.K == 32
        if cfg.on_full == "saturate":
            assert r_ref.sum() > 50 and bool(state.saturated)
        else:
            assert n_ins > 60 and not r_ref.any()  # replacements beyond the 32 slots

    np.testing.assert_allclose(info.error, r_err, rtol=0, atol=1e-6)
    k = ref.K
    assert int(state.count) == k and int(state.n_inserted) == n_ins
    assert int(state.n_updates) == n and int(state.n_decay) == n
    np.testing.assert_allclose(state.centers[:k], ref.centers, rtol=0, atol=1e-6)
    np.testing.assert_allclose(state.widths[:k], ref.widths, rtol=0, atol=1e-6)
    np.testing.assert_allclose(state.weights[:k], ref.weights, rtol=0, atol=1e-6)
    np.testing.assert_allclose(state.bias, ref.bias, rtol=0, atol=1e-6)
    np.testing.assert_allclose(state.d, ref.d, rtol=1e-9)
    np.testing.assert_allclose(state.eta, ref.eta, rtol=1e-9)
    assert not state.centers[k:].any() and not state.weights[k:].any()  # padding untouched


def test_first_update_is_eq6():
    cfg = RANConfig(capacity=4, input_dim=2)
    state, info = ran.update(cfg, ran.init(cfg), jnp.array([0.25, 0.5]), 0.8)
    assert bool(info.inserted) and int(info.slot) == 0 and int(state.count) == 1
    np.testing.assert_allclose(state.centers[0], [0.25, 0.5])
    np.testing.assert_allclose(state.widths[0], cfg.kappa * cfg.d_max, rtol=1e-6)
    assert float(state.weights[0]) == 0.0
    np.testing.assert_allclose(state.bias, 0.8, rtol=1e-6)
    np.testing.assert_allclose(info.error, 0.8, rtol=1e-6)


# ------------------------------------------------------------------------------------------------
# "gradient" centre update == -eta * grad of 0.5 * error^2.
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "overrides",
    [
        dict(basis="gaussian", width_form="eq1"),
        dict(basis="gaussian", width_form="eq7"),
        dict(basis="quadratic", quadratic_form="squared"),
        dict(basis="quadratic", quadratic_form="paper_eq13"),
    ],
    ids=lambda o: "-".join(o.values()),
)
def test_gradient_update_is_minus_eta_grad(overrides):
    cfg = RANConfig(**{**REF_PARAMS, "capacity": 64, "d_max": 0.5, **overrides})
    xs, ys = make_stream(60, seed=3)
    with x64():
        state, _ = ran.fit(cfg, jnp.asarray(xs), jnp.asarray(ys))
        assert int(state.count) >= 5
        x = jnp.asarray(xs[:4].mean(axis=0))  # inside the cloud: several neurons respond
        assert int(jnp.sum(ran.features(cfg, state, x) > 1e-3)) >= 3
        target = ran.predict(cfg, state, x) + 0.5 * cfg.err_threshold  # small error: LMS step

        def loss(params):
            w, b, c = params
            s = state._replace(weights=w, bias=b, centers=c)
            return 0.5 * (target - ran.predict(cfg, s, x)) ** 2

        params = (state.weights, state.bias, state.centers)
        grads = jax.grad(loss)(params)
        new, info = ran.update(cfg, state, x, target)
        assert not bool(info.inserted) and not bool(info.refused)
        for got, p, g in zip((new.weights, new.bias, new.centers), params, grads, strict=True):
            np.testing.assert_allclose(got, p - state.eta * g, rtol=1e-10, atol=1e-13)
        assert float(jnp.max(jnp.abs(new.centers - state.centers))) > 1e-6  # centres did move


# ------------------------------------------------------------------------------------------------
# vmap and compile-once.
# ------------------------------------------------------------------------------------------------

SMALL = RANConfig(capacity=128, input_dim=3, eta0=0.05, tau=100.0, d_min=0.1, err_threshold=0.15)


def test_vmap_256_streams_equals_each_alone():
    b, n = 256, 300
    streams = [make_stream(n, seed=100 + i) for i in range(b)]
    xs = jnp.asarray(np.stack([s[0] for s in streams]), jnp.float32)
    ys = jnp.asarray(np.stack([s[1] for s in streams]), jnp.float32)
    batched = jax.jit(jax.vmap(lambda x, y: ran.fit(SMALL, x, y)))
    alone = jax.jit(lambda x, y: ran.fit(SMALL, x, y))
    bstate, binfo = batched(xs, ys)
    assert bstate.centers.shape == (b, 128, 3)
    counts = np.asarray(bstate.count)
    assert counts.min() > 10 and len(set(counts.tolist())) > 1  # independent, different growth
    for i in (0, 1, 77, 200, 255):
        state, info = alone(xs[i], ys[i])
        np.testing.assert_array_equal(info.inserted, binfo.inserted[i])
        for got, want in zip(jax.tree.leaves(state), jax.tree.leaves(bstate), strict=True):
            np.testing.assert_allclose(got, want[i], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(info.error, binfo.error[i], rtol=1e-5, atol=1e-5)


def test_single_compile_while_growing():
    xs, ys = make_stream(1000, seed=7)
    xs, ys = xs.astype(np.float32), ys.astype(np.float32)
    traces = {"one": 0, "vmap": 0}

    def step(state, x, y):
        traces["one"] += 1  # runs only while tracing
        return ran.update(SMALL, state, x, y)

    def vstep(states, x, y):
        traces["vmap"] += 1
        return jax.vmap(lambda s, xi, yi: ran.update(SMALL, s, xi, yi))(states, x, y)

    jstep, jvstep = jax.jit(step), jax.jit(vstep)
    state = ran.init(SMALL)
    nb = 8
    states = jax.tree.map(lambda a: jnp.broadcast_to(a, (nb,) + a.shape), state)
    rng = np.random.default_rng(0)
    perms = np.stack([rng.permutation(1000) for _ in range(nb)])
    for t in range(1000):
        state, _ = jstep(state, xs[t], ys[t])
        states, _ = jvstep(states, xs[perms[:, t]], ys[perms[:, t]])
    assert traces == {"one": 1, "vmap": 1}
    assert int(state.count) > 10
    assert int(jnp.min(states.count)) > 10


# ------------------------------------------------------------------------------------------------
# Capacity.
# ------------------------------------------------------------------------------------------------

# eps = 0 and a tiny d: every sample is novel, so the network wants a neuron per sample.
GREEDY = dict(capacity=4, input_dim=3, eta0=0.05, d_min=0.01, d_max=0.02, err_threshold=0.0)


def test_saturation_refuses_and_keeps_buffers():
    cfg = RANConfig(**GREEDY)
    xs, ys = make_stream(200, seed=11)
    step = jax.jit(lambda s, x, y: ran.update(cfg, s, x, y))
    state = ran.init(cfg)
    refused = 0
    for t in range(200):
        x = jnp.asarray(xs[t], jnp.float32)
        new, info = step(state, x, ys[t])
        if t < 4:
            assert bool(info.inserted) and int(info.slot) == t and int(new.count) == t + 1
        else:
            assert int(new.count) == 4 and not bool(info.inserted) and int(info.slot) == -1
            refused += bool(info.refused)
            # Only LMS touched the buffers: widths never change, no row became x, and the change
            # is exactly eq. (10)'s (the weight step is eta * err * phi).
            np.testing.assert_array_equal(new.widths, state.widths)
            assert not np.any(np.all(np.isclose(np.asarray(new.centers), np.asarray(x)), axis=1))
            phi = ran.features(cfg, state, x)
            np.testing.assert_allclose(
                new.weights, state.weights + state.eta * info.error * phi, rtol=1e-5, atol=1e-6
            )
            np.testing.assert_allclose(new.centers, state.centers, atol=0.05)  # small LMS moves
            assert bool(new.saturated)
        state = new
    assert refused > 150


def test_replace_smallest_overwrites_smallest_weight():
    cfg = RANConfig(**GREEDY, on_full="replace_smallest")
    xs, ys = make_stream(100, seed=12)
    step = jax.jit(lambda s, x, y: ran.update(cfg, s, x, y))
    state = ran.init(cfg)
    replaced = 0
    for t in range(100):
        x = jnp.asarray(xs[t], jnp.float32)
        new, info = step(state, x, ys[t])
        assert not bool(info.refused) and not bool(new.saturated)
        if t >= 4 and bool(info.inserted):
            replaced += 1
            victim = int(np.argmin(np.abs(np.asarray(state.weights))))
            assert int(info.slot) == victim and int(new.count) == 4
            np.testing.assert_array_equal(new.centers[victim], x)
            np.testing.assert_allclose(new.widths[victim], cfg.kappa * info.distance, rtol=1e-6)
            np.testing.assert_allclose(new.weights[victim], info.error, rtol=1e-6)
            keep = np.arange(4) != victim
            np.testing.assert_array_equal(new.centers[keep], state.centers[keep])
            np.testing.assert_array_equal(new.widths[keep], state.widths[keep])
            np.testing.assert_array_equal(new.weights[keep], state.weights[keep])
            assert float(new.bias) == float(state.bias)
        state = new
    assert replaced > 50


# ------------------------------------------------------------------------------------------------
# Config validation.
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field, value",
    [
        ("capacity", 0),
        ("capacity", 2.5),
        ("capacity", True),
        ("input_dim", 0),
        ("eta0", -0.1),
        ("eta0", math.inf),
        ("tau", 0.0),
        ("d_min", 0.0),
        ("d_min", 0.9),  # > d_max = 0.7
        ("d_max", -1.0),
        ("err_threshold", -0.2),
        ("rho", math.nan),
        ("kappa", 0.0),
        ("basis", "cubic"),
        ("width_form", "eq8"),
        ("quadratic_form", "cubed"),
        ("center_update", "adam"),
        ("novelty_test", "both"),
        ("decay", "linear"),
        ("decay_unit", "episode"),
        ("on_full", "grow"),
        ("dtype", "float16"),
    ],
)
def test_invalid_config_names_field(field, value):
    with pytest.raises(ValueError, match=rf"^{field} = "):
        RANConfig(**{field: value})


def test_config_is_pytree_and_survives_jit():
    cfg = RANConfig(capacity=8, input_dim=2)
    leaves, treedef = jax.tree.flatten(cfg)
    assert len(leaves) == 7  # eta0, d_min, d_max, err_threshold, rho, kappa, center_clip
    assert jax.tree.unflatten(treedef, leaves) == cfg
    s, _ = jax.jit(ran.update)(cfg, ran.init(cfg), jnp.array([0.1, 0.2]), 1.0)
    assert int(s.count) == 1


def test_external_decay_unit_only_ticks_on_advance():
    cfg = RANConfig(capacity=8, input_dim=2, decay_unit="external", decay="exponential")
    state = ran.init(cfg)
    for _ in range(5):
        state, _ = ran.update(cfg, state, jnp.array([0.3, 0.3]), 0.5)
    assert int(state.n_decay) == 0 and int(state.n_updates) == 5
    np.testing.assert_allclose(state.d, cfg.d_max, rtol=1e-6)
    state = ran.advance(cfg, state, 25)
    np.testing.assert_allclose(state.d, cfg.d_max * math.exp(-25 / cfg.tau), rtol=1e-5)
    np.testing.assert_allclose(state.eta, cfg.eta0 * math.exp(-25 / cfg.tau), rtol=1e-5)


def test_float64_target_under_x64_keeps_float32_buffers():
    # Regression: a float64 target used to promote the float32 buffers and break fit's scan.
    cfg = RANConfig(capacity=16, input_dim=3)
    xs, ys = make_stream(50, seed=5)
    with x64():
        state, _ = ran.fit(cfg, xs, ys)  # float64 NumPy inputs
        for leaf in (state.centers, state.widths, state.weights, state.bias, state.d, state.eta):
            assert leaf.dtype == jnp.float32


# ------------------------------------------------------------------------------------------------
# Supervised fits (Section V-B's supervised layer).
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [1, 2])
def test_supervised_fit_smooth_function(dim):
    # f1 = sin(2 pi x) has 2 bumps on [0, 1]; f2 = sin(2 pi x) cos(pi y) has 4 half-bumps.
    # Hyperparameters, and why:
    #   d_max = 0.5: the first neurons are broad (width kappa d_max) and catch the coarse shape.
    #   d_min = 0.05 (1-D) / 0.1 (2-D): about a tenth / a fifth of a bump's width, fine enough for
    #     a smooth function, coarse enough that growth stops at O(20) / O(100) neurons.
    #   tau = N / 4: d reaches d_min during the first epoch; later epochs only refine by LMS.
    #   err_threshold = 0.1: 5x the target noise (std 0.02), so noise alone never inserts.
    #   eta0 = 0.02: constant-rate LMS keeps a noise floor ~ eta; 0.02 keeps it small and the
    #     centre LMS (slope ~ 2 / (rho sigma^2)) stable (at 0.05 the 2-D error stays ~ 0.13).
    #   10 epochs: the first pass is mostly growth; the rest are LMS refinement.
    rng = np.random.default_rng(dim)
    n = 400 if dim == 1 else 2000

    def f(x):
        y = np.sin(2 * np.pi * x[:, 0])
        return y * np.cos(np.pi * x[:, 1]) if dim == 2 else y

    xs = rng.uniform(0, 1, (n, dim)).astype(np.float32)
    ys = (f(xs) + 0.02 * rng.standard_normal(n)).astype(np.float32)
    xt = rng.uniform(0, 1, (1000, dim)).astype(np.float32)
    cfg = RANConfig(
        capacity=256, input_dim=dim, eta0=0.02, d_max=0.5, d_min=0.05 if dim == 1 else 0.1,
        tau=n / 4, err_threshold=0.1,
    )
    state, _ = jax.jit(lambda x, y: ran.fit(cfg, x, y, epochs=10))(xs, ys)
    pred = np.asarray(ran.predict_batch(cfg, state, xt))
    nrmse = np.sqrt(np.mean((pred - f(xt)) ** 2)) / np.std(f(xt))
    assert nrmse < 0.1, nrmse
    assert 2 <= int(state.count) < 0.1 * n, int(state.count)
    assert not bool(state.saturated)


# ------------------------------------------------------------------------------------------------
# Hypothesis properties.
# ------------------------------------------------------------------------------------------------

CAP, DIM = 8, 2
floats = dict(allow_nan=False, allow_infinity=False, width=32)


def explicit_basis(cfg, x, centers, widths):
    """The basis of eqs. (1), (7), (13), neuron by neuron, in float64."""
    out = []
    for mu, sigma in zip(centers.astype(np.float64), widths.astype(np.float64), strict=True):
        r2 = float(np.sum((x.astype(np.float64) - mu) ** 2))
        if cfg.basis == "gaussian":
            s = (cfg.rho * sigma) ** 2 if cfg.width_form == "eq7" else cfg.rho * sigma**2
            out.append(math.exp(-r2 / s))
        else:
            s = cfg.rho * sigma**2
            r = r2 if cfg.quadratic_form == "squared" else math.sqrt(r2)
            out.append((1 - r / s) ** 2 if r < s else 0.0)
    return np.array(out)


@st.composite
def padded_states(draw):
    count = draw(st.integers(0, CAP))

    def arr(shape, lo, hi):
        return draw(hnp.arrays(np.float32, shape, elements=st.floats(lo, hi, **floats)))

    centers = arr((CAP, DIM), -0.5, 1.5)
    widths = arr((CAP,), 0.0625, 1.0)
    weights = arr((CAP,), -3.0, 3.0)
    bias = draw(st.floats(-2, 2, **floats))
    # Garbage that inactive slots may hold (e.g. after a replacement): any finite value.
    junk_c = arr((CAP, DIM), -1e6, 1e6)
    junk_w = arr((CAP,), -1e6, 1e6)
    junk_s = arr((CAP,), -1e3, 1e3)
    x = arr((DIM,), 0.0, 1.0)
    return count, centers, widths, weights, bias, junk_c, junk_w, junk_s, x


PROP_CONFIGS = [
    RANConfig(capacity=CAP, input_dim=DIM),
    RANConfig(capacity=CAP, input_dim=DIM, width_form="eq7"),
    RANConfig(capacity=CAP, input_dim=DIM, basis="quadratic"),
    RANConfig(capacity=CAP, input_dim=DIM, basis="quadratic", quadratic_form="paper_eq13"),
]


@pytest.mark.parametrize("cfg", PROP_CONFIGS, ids=["g-eq1", "g-eq7", "q-squared", "q-eq13"])
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=padded_states())
def test_predict_is_sum_over_active_and_ignores_inactive(cfg, data):
    count, centers, widths, weights, bias, junk_c, junk_w, junk_s, x = data
    active = np.arange(CAP) < count
    base = ran.init(cfg)._replace(
        centers=jnp.asarray(np.where(active[:, None], centers, 0.0)),
        widths=jnp.asarray(np.where(active, widths, 1.0)),
        weights=jnp.asarray(np.where(active, weights, 0.0)),
        bias=jnp.float32(bias),
        count=jnp.int32(count),
    )
    dirty = base._replace(
        centers=jnp.asarray(np.where(active[:, None], centers, junk_c)),
        widths=jnp.asarray(np.where(active, widths, junk_s)),
        weights=jnp.asarray(np.where(active, weights, junk_w)),
    )
    phi_ref = explicit_basis(cfg, x, centers[:count], widths[:count])
    want = float(phi_ref @ weights[:count].astype(np.float64) + bias)
    got = float(_predict(cfg, base, x))
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    assert float(_predict(cfg, dirty, x)) == got  # inactive slots never reach the output
    phi = np.asarray(_features(cfg, dirty, x))
    assert np.all(phi[~active] == 0.0) and np.all((phi >= 0) & (phi <= 1))
    np.testing.assert_allclose(phi[active], phi_ref, rtol=1e-4, atol=1e-5)


_predict = jax.jit(ran.predict, static_argnums=0)
_features = jax.jit(ran.features, static_argnums=0)

STREAM_LEN = 40


def _trace_counts(cfg, xs, ys):
    def body(s, xy):
        s, info = ran.update(cfg, s, xy[0], xy[1])
        return s, (s.count, info)

    return jax.lax.scan(body, ran.init(cfg), (xs, ys))


_trace_counts_jit = jax.jit(_trace_counts, static_argnums=0)


@pytest.mark.parametrize("on_full", ran.ON_FULL)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    xs=hnp.arrays(np.float32, (STREAM_LEN, DIM), elements=st.floats(0, 1, **floats)),
    ys=hnp.arrays(np.float32, (STREAM_LEN,), elements=st.floats(-2, 2, **floats)),
)
def test_growth_invariants(on_full, xs, ys):
    cfg = RANConfig(capacity=6, input_dim=DIM, d_max=0.3, d_min=0.05, tau=10.0, on_full=on_full)
    state, (counts, info) = jax.device_get(_trace_counts_jit(cfg, xs, ys))
    prev = np.concatenate([[0], counts[:-1]])
    assert np.all(counts >= prev) and np.all(counts <= cfg.capacity)
    grew = counts - prev
    # Count grows by one exactly when a neuron is written into a free slot.
    np.testing.assert_array_equal(grew, info.inserted & (prev < cfg.capacity))
    assert bool(info.inserted[0]) and counts[0] == 1  # eq. (6)
    assert not np.any(info.inserted & info.refused)
    assert np.all(prev[info.refused] == cfg.capacity)
    assert np.all((info.slot == -1) == ~info.inserted)
    assert np.all(info.slot[info.inserted] < cfg.capacity)
    assert int(state.n_inserted) == int(info.inserted.sum())
    assert bool(state.saturated) == bool(info.refused.any())
    assert int(state.n_updates) == STREAM_LEN
    if on_full == "replace_smallest":
        assert not info.refused.any()


# ------------------------------------------------------------------------------------------------
# The fixed-grid baseline (growth = "fixed_grid"): given neurons, never an insertion.
# ------------------------------------------------------------------------------------------------


def test_init_fixed_writes_the_given_neurons_and_update_never_inserts():
    cfg = RANConfig(capacity=8, input_dim=2, growth="fixed_grid")
    centres = jnp.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]])
    state = ran.init_fixed(cfg, centres, 0.5)
    assert int(state.count) == 4
    np.testing.assert_array_equal(state.centers[:4], centres)
    np.testing.assert_array_equal(state.widths[:4], 0.5)
    np.testing.assert_array_equal(state.weights, 0.0)
    new, info = ran.update(cfg, state, jnp.array([0.5, 0.5]), 5.0)  # a huge error, far away
    assert not bool(info.inserted) and not bool(info.refused) and int(new.count) == 4
    np.testing.assert_array_equal(new.centers, state.centers)
    phi = ran.features(cfg, state, jnp.array([0.5, 0.5]))
    np.testing.assert_allclose(new.weights, state.eta * 5.0 * phi, rtol=1e-6)  # LMS, eq. (10)
    assert float(new.bias) == pytest.approx(float(state.eta) * 5.0)
    with pytest.raises(ValueError, match="capacity >= 9"):
        ran.init_fixed(cfg, jnp.zeros((9, 2)), 0.5)


def test_resize_keeps_the_network_on_batched_states():
    """Cut to fewer slots and padded back, a [A]-batched net predicts and updates as before."""
    cfg = RANConfig(capacity=64, input_dim=3)
    rng = np.random.default_rng(3)
    xs = jnp.asarray(rng.uniform(size=(2, 30, 3)), jnp.float32)
    ys = jnp.asarray(rng.uniform(-1, 1, size=(2, 30)), jnp.float32)
    nets = jax.vmap(lambda x, y: ran.fit(cfg, x, y)[0])(xs, ys)
    assert 3 < int(nets.count.max()) <= 32
    small = ran.resize(nets, 32)
    assert ran.slots(small) == 32 and small.centers.shape == (2, 32, 3)
    back = ran.resize(small, 64)
    for name in ("centers", "widths", "weights"):
        np.testing.assert_array_equal(getattr(back, name), getattr(nets, name))
    x = jnp.asarray(rng.uniform(size=3), jnp.float32)
    np.testing.assert_allclose(jax.vmap(lambda n: ran.predict(cfg, n, x))(small),
                               jax.vmap(lambda n: ran.predict(cfg, n, x))(nets), rtol=1e-6)
    after_small = jax.vmap(lambda n: ran.update(cfg, n, x, 0.5)[0])(small)
    after_full = jax.vmap(lambda n: ran.update(cfg, n, x, 0.5)[0])(nets)
    np.testing.assert_allclose(ran.resize(after_small, 64).weights, after_full.weights,
                               rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(after_small.count, after_full.count)
