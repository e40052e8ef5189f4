"""Watkins' one-step Q-learning with a RAN as the Q-function (paper Section III, steps 1-12).

Q(s, u) is one RAN with one output over the input x = [s, u] (eq. 2), evaluated for every action of
the discrete set A. The behaviour policy (eq. 3) is the prior controller's action, or a random one
with probability epsilon; the target (eqs. 4-5) is greedy, so learning is off-policy and the prior
only decides which samples are seen. All functions are pure and act on one agent; the experiment
engine vmaps them over seeds.

Variants beyond the paper (``QConfig``; each default is the paper's reading, docs/paper-notes.md):
one network per action (``q_form``), P in the state (``state``), scaled rewards
(``reward_scale``), and the non-growing baselines: a fixed RBF grid (``ran.growth``) and an MLP
trained online with optax and tile coding (``approximator``). The Q-network ("net") is then a ``ran.RANState``
(joint), a ``ran.RANState`` whose leaves have a leading [A] axis (one RAN per action), an
``mlp_q.MLPState`` or a ``tiles.TileState`` (Sutton's tile coding, linear in its binary
features); ``init_net``, ``q_values``, ``learn``, ``advance`` and ``net_stats`` take any of them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from qran_jax.base.validate import check_choice, check_int, check_range
from qran_jax.learn import (
    approximators,
    batch_learners,
    bebf,
    klspi,
    learner,
    mlp_q,
    poly_q,
    ran,
    ran_rls,
    tiles,
)
from qran_jax.learn import features as feat
from qran_jax.learn.learner import LearnInfo, NetStats

PRIORS = ("linear", "ran", "none")
EPSILON_DECAYS = ("constant", "literal", "exponential")
EPSILON_UNITS = ("episode", "step")
TIMEOUTS = ("bootstrap", "terminal")
Q_FORMS = ("joint", "per_action")
# the docking task's forms (Section IV-C; with P_hat) and any other task's whole observation
STATES = ("alpha_beta", "alpha_beta_p", "observation")
APPROXIMATORS = ("ran", *approximators.LEARNERS, *batch_learners.LEARNERS, "ran_rls", "klspi",
                 "bebf")
# (the learners of ``LEARNERS``)


@dataclasses.dataclass(frozen=True)
class QConfig:
    """Q-learning hyperparameters. Defaults are the paper's Table I.

    Attributes:
      actions: the discrete action set A (static: it sets the Q-vector size): the docking
        task's rotational velocities, deg/s; a gymnax task's action indices.
      gamma: discount factor of eq. (5).
      epsilon0: exploration rate epsilon_0 of eq. (3).
      epsilon_decay: "constant" (epsilon = epsilon0), "literal" (eq. 11 as printed:
        epsilon0 e^{-1/tau} after the first tick) or "exponential" (epsilon0 e^{-n/tau}).
      epsilon_tau: decay constant of the exploration schedule, in ``epsilon_unit`` ticks (static).
      epsilon_unit: whether n counts episodes or agent steps.
      prior: the behaviour controller of eq. (3): "linear" (eq. 15), "ran" (the supervised RAN
        controller of Section V-B) or "none" (greedy on Q: the "without bootstrapping" run).
      timeout: at t = t_max, "bootstrap" from the last state (a time limit is not a state of the
        task) or treat it as "terminal" (Table I lists it as a failure state).
      q_form: "joint" (the paper: one network over x = [s, u], eq. 2) or "per_action" (one
        network per action u over x = s; a sample of action u only ever changes u's network).
      state: the learner's state s: "alpha_beta" (the paper, Section IV-C: [alpha, beta]) or
        "alpha_beta_p" ([alpha, beta, P_hat], P_hat normalized by its range, 0..60 deg) on the
        docking task; "observation" (the whole observation in its box) on other tasks. The
        network's input dimension follows (``input_dim``); ``ran.input_dim`` is not read.
      reward_scale: multiplies every reward the learner sees (its targets, eq. 5), not the env's
        rewards or returns; 1.0 is the paper.
      approximator: "ran" (the paper's Q-RAN; ``ran.growth = "fixed_grid"`` gives the fixed-grid
        baseline) or "mlp" (the baseline MLP of ``mlp_q``, trained by one optimizer step per
        transition on the TD error, with the target from the same net) or "tiles" (tile
        coding, ``tiles``: a linear Q over ``tile_tilings`` offset grids of ``tile_per_dim``
        tiles per state dimension, one LMS step of ``tile_lr`` per transition; per action,
        a weight vector of each action's; joint, the action feature u tiled as one more
        dimension) or "poly" (beyond the paper, issue 30: a linear Q over the monomials of
        x = 2 s - 1 up to ``poly_degree``, ``poly_q``; degree 1 per action is the prior's own
        policy class; one normalized LMS step of ``poly_lr`` per transition) or "rls" (beyond
        the paper: a linear Q over the fixed ``features``, learned by recursive least-squares
        TD with ridge ``rls_ridge``, ``approximators.RLS``; features "poly" of degree 1 are the
        ladder's poly1-rls; one weight vector per action, so ``q_form = "per_action"``; the
        target's variants (``double``, ``advantage``, ``clip_targets``) do not apply) or
        "ran_rls" (beyond the paper, issue 43: Q-RAN with a global part, ``ran_rls``: per
        action a linear part on [1, alpha, beta] plus Gaussian units grown by eqs. 8-9 on the
        TD error, every output weight by recursive least-squares TD, or with
        ``ran_rls_weights = "lms"`` by one normalized LMS step of ``lms_lr``; ``ran.capacity``
        units per action; the same restrictions as "rls") or "lms" (beyond the paper: a linear Q over
        ``features`` by one normalized LMS step of ``lms_lr`` per transition: the ladder's
        online estimator) or a batch learner of ``batch_learners`` over ``features`` ("lstdq",
        "lspi", "mc", "bc": the ladder's estimators, solved over the agent's own transitions
        at the refit points, ``refit_every``, and before every evaluation; ridge
        ``rls_ridge``); the same restrictions as "rls"; or "klspi" (beyond the paper, issue
        43: ``klspi``, a linear part on [1, alpha, beta] plus Gaussian kernels of width
        ``kernel_width`` on a dictionary of up to ``ran.capacity`` states grown by ALD at
        ``ald_threshold``, the kernel weights penalized by ``kernel_ridge``, solved by LSPI
        as "lspi"; the same restrictions); or "bebf" (beyond the paper, issue 43: ``bebf``,
        poly-1 grown at each solve by the Gaussian unit of width ``kernel_width`` that best
        fits the TD residual, kept while a held-out TD error falls, up to ``ran.capacity``
        units; weights as "klspi"'s).
      mlp_hidden: hidden layer sizes of the MLP (static).
      mlp_lr: the MLP optimizer's step size.
      mlp_optimizer: "adam" or "sgd" (optax).
      tile_tilings: the tilings of the tile coder (static; 8 in Sutton & Barto's Fig. 10.2).
      tile_per_dim: tiles per state dimension across the unit box (static).
      tile_hash: 0 for dense features, else the size of the hashed table (static).
      tile_lr: the tile coder's total step size alpha, shared by its tilings (0.5: 0.5 / 8 per
        tiling, Fig. 10.2's best).
      poly_degree: the poly features' highest total degree, 1 to 3 (static).
      poly_lr: the poly features' normalized LMS step (1 moves Q(s, a) onto the target).
      features: the "rls" learner's fixed features (``features.KINDS``: "poly" of
        ``poly_degree``, "grid", "tiles" of ``tile_tilings`` x ``tile_per_dim``, "dueling";
        static).
      rls_ridge: the least-squares learners' ridge ("rls": its solve starts from
        (ridge I)^-1; "lstdq", "lspi", "mc", "bc": added to the normal equations' diagonal;
        > 0).
      lms_lr: the "lms" learner's normalized LMS step (1 moves Q(s, a) onto the target), and
        "ran_rls"'s with ``ran_rls_weights = "lms"``.
      ran_rls_weights: how "ran_rls" fits its output weights: "rls" (recursive least-squares
        TD, the default) or "lms" (a normalized LMS step of the TD error per transition: the
        RAN's own kind of update, eq. 10's weight step, normalized and without eq. 11's decay).
      kernel_width: "klspi"'s Gaussian kernel width sigma, in normalized state units (> 0).
      ald_threshold: "klspi"'s ALD threshold nu: a state enters the dictionary when its
        kernel's squared distance from the dictionary's span exceeds it (0 to 1).
      kernel_ridge: "klspi"'s ridge on the kernel weights (> 0).
      lspi_iterations: "lspi"'s LSTDQ solves of its own greedy policy after the behaviour's
        (static).
      replay_capacity: rows of a batch learner's transition buffer (static); 0: every
        transition its training can make (``replay_rows``). More are dropped, and the net
        counts as saturated.
      refit_every: a batch learner's solve also after every this many training episodes (every
        agent waits there: ``engine``), as ``behaviour_after`` needs; 0: only before each
        evaluation (static).
      advantage: beyond the paper (issue 24): Baird's advantage learning, the action-gap
        increasing operator of Bellemare et al. (2016): the target of eq. (5) minus
        ``advantage * (max_u Q(s, u) - Q(s, a))``; 0 is Q-learning (the paper). Static: 0
        computes nothing more, so the paper's runs stay as they were.
      clip_targets: beyond the paper: the target clipped to the reachable return range
        (``learner_health.return_bounds``), so no target can overshoot what a return can be.
      double: beyond the paper: double Q-learning (van Hasselt, 2010): two networks, a fair
        coin picks the one a transition updates, its target is the other's value of its own
        greedy action at s'; both act through their mean. False is the paper.
      decision_period: beyond the paper: K, steps each chosen action is held (the semi-MDP
        reading: an option "hold a for K steps"); its transition is learned from the decision
        state with the discounted reward sum of its steps and gamma^k in the target (k steps
        taken, fewer if the episode ends), and the greedy controllers hold their choice K
        steps too. 1 is the paper (static).
      behaviour_after: beyond the paper (learning from its own episodes): after this many
        training episodes the behaviour of eq. (3) takes the learner's greedy action instead of
        the prior's (still random at rate epsilon): epsilon-greedy on the learned Q. 0 never
        switches (the paper; static).
      behaviour_fallback: with ``behaviour_after``, the learner's action only where its Q
        exceeds the prior action's by more than ``fallback_margin``, else the prior's (the
        evaluated "qran_fallback" as the behaviour: it keeps the prior where the learned gap is
        small; static).
      fallback_margin: the margin of the evaluated controller "qran_fallback" (a conservative
        greedy that falls back on the prior: the prior's action unless another action's Q
        exceeds the prior action's by more than this), in units of Q.
      behaviour_spibb: beyond the paper (issue 43): with ``behaviour_after``, SPIBB's action
        (``spibb.choice``, Laroche et al., 2019): the prior's where the agent's own data hold
        fewer than ``spibb_threshold`` visits of the prior's action in the state's cell of the
        ``spibb_bins`` grid, else the greedy action among the actions visited at least that
        often there (the evaluated "qran_spibb" as the behaviour; exclusive with
        ``behaviour_fallback``; static).
      spibb_threshold: N_wedge of SPIBB ("qran_spibb" and ``behaviour_spibb``): the visits of
        a (cell, action) pair, in transitions, at which it counts as seen; 0 sees every pair.
      spibb_bins: cells per state dimension of SPIBB's grid of visit counts over the
        normalized state box [0, 1]^m (bins^m cells of A counts; static).
    """

    actions: tuple[float, ...] = (-8.0, 8.0)
    gamma: float = 0.99
    epsilon0: float = 0.2
    epsilon_decay: str = "constant"
    epsilon_tau: float = 50.0
    epsilon_unit: str = "episode"
    prior: str = "linear"
    timeout: str = "bootstrap"
    q_form: str = "joint"
    state: str = "alpha_beta"
    reward_scale: float = 1.0
    approximator: str = "ran"
    mlp_hidden: tuple[int, ...] = (64, 64)
    mlp_lr: float = 1e-3
    mlp_optimizer: str = "adam"
    tile_tilings: int = 8
    tile_per_dim: int = 8
    tile_hash: int = 0
    tile_lr: float = 0.5
    poly_degree: int = 1
    poly_lr: float = 0.1
    features: str = "poly"
    rls_ridge: float = 1e-3
    lms_lr: float = 0.1
    ran_rls_weights: str = "rls"
    kernel_width: float = 0.1
    ald_threshold: float = 0.5
    kernel_ridge: float = 1.0
    lspi_iterations: int = 5
    replay_capacity: int = 0
    refit_every: int = 0
    advantage: float = 0.0
    clip_targets: bool = False
    double: bool = False
    decision_period: int = 1
    behaviour_after: int = 0
    behaviour_fallback: bool = False
    fallback_margin: float = 0.01
    behaviour_spibb: bool = False
    spibb_threshold: float = 10.0
    spibb_bins: int = 8

    def __post_init__(self) -> None:
        own = "QConfig"
        if len(self.actions) < 2 or len(set(self.actions)) != len(self.actions):
            raise ValueError(
                f"actions = {list(self.actions)!r}: fewer than two distinct actions; allowed: "
                "two or more distinct velocities (deg/s)"
            )
        for a in self.actions:
            check_range(own, "actions", a, -180.0, 180.0)
        check_range(own, "gamma", self.gamma, 0.0, 1.0)
        check_range(own, "epsilon0", self.epsilon0, 0.0, 1.0)
        check_range(own, "epsilon_tau", self.epsilon_tau, 0.0, lo_open=True)
        check_choice(own, "epsilon_decay", self.epsilon_decay, EPSILON_DECAYS)
        check_choice(own, "epsilon_unit", self.epsilon_unit, EPSILON_UNITS)
        check_choice(own, "prior", self.prior, PRIORS)
        check_choice(own, "timeout", self.timeout, TIMEOUTS)
        check_choice(own, "q_form", self.q_form, Q_FORMS)
        check_choice(own, "state", self.state, STATES)
        check_choice(own, "approximator", self.approximator, APPROXIMATORS)
        check_choice(own, "mlp_optimizer", self.mlp_optimizer, mlp_q.OPTIMIZERS)
        check_range(own, "reward_scale", self.reward_scale, 0.0, 1e6, lo_open=True)
        check_range(own, "mlp_lr", self.mlp_lr, 0.0, 10.0, lo_open=True)
        for size in self.mlp_hidden:
            check_int(own, "mlp_hidden", size, 1, 4096)
        check_int(own, "tile_tilings", self.tile_tilings, 1, 1024)
        check_int(own, "tile_per_dim", self.tile_per_dim, 1, 1024)
        check_int(own, "tile_hash", self.tile_hash, 0, 2**26)
        check_range(own, "tile_lr", self.tile_lr, 0.0, 2.0, lo_open=True)
        check_int(own, "poly_degree", self.poly_degree, 1, 3)
        check_range(own, "poly_lr", self.poly_lr, 0.0, 2.0, lo_open=True)
        check_choice(own, "features", self.features, feat.KINDS)
        check_range(own, "rls_ridge", self.rls_ridge, 0.0, 1e6, lo_open=True)
        check_range(own, "lms_lr", self.lms_lr, 0.0, 2.0, lo_open=True)
        check_choice(own, "ran_rls_weights", self.ran_rls_weights, ("rls", "lms"))
        check_range(own, "kernel_width", self.kernel_width, 0.0, 100.0, lo_open=True)
        check_range(own, "ald_threshold", self.ald_threshold, 0.0, 1.0)
        check_range(own, "kernel_ridge", self.kernel_ridge, 0.0, 1e6, lo_open=True)
        check_int(own, "lspi_iterations", self.lspi_iterations, 0, 100)
        check_int(own, "replay_capacity", self.replay_capacity, 0, 2**26)
        check_int(own, "refit_every", self.refit_every, 0)
        self._check_batch_learner()
        self._check_transition_learner()
        check_range(own, "advantage", self.advantage, 0.0, 1.0)
        check_range(own, "fallback_margin", self.fallback_margin, 0.0, 1e6)
        check_int(own, "decision_period", self.decision_period, 1, 1000)
        check_int(own, "behaviour_after", self.behaviour_after, 0)
        check_range(own, "spibb_threshold", self.spibb_threshold, 0.0, 1e9)
        check_int(own, "spibb_bins", self.spibb_bins, 1, 64)
        for rule, on in (("behaviour_fallback", self.behaviour_fallback),
                         ("behaviour_spibb", self.behaviour_spibb)):
            if on and not self.behaviour_after:
                raise ValueError(f"{rule} = True: a rule for the learner's own action, taken "
                                 "after behaviour_after episodes; allowed with it: "
                                 "behaviour_after >= 1")
        if self.behaviour_fallback and self.behaviour_spibb:
            raise ValueError("behaviour_fallback = True, behaviour_spibb = True: two rules for "
                             "the behaviour's own action; allowed: one of them")

    def _check_transition_learner(self) -> None:
        """A learner of whole transitions (``Learner.observe``) forms its own bootstrap: the
        target's variants do not apply, and "rls" has one weight vector per action."""
        if self.approximator not in TRANSITION_LEARNERS:
            return
        name = repr(self.approximator)
        if self.q_form != "per_action":
            raise ValueError(f"q_form = {self.q_form!r}: approximator = {name} has one weight "
                             "vector per action; allowed with it: 'per_action'")
        for variant, on in (("double", self.double), ("advantage", self.advantage > 0.0),
                            ("clip_targets", self.clip_targets)):
            if on:
                raise ValueError(f"{variant} = {getattr(self, variant)!r}: a variant of eq. "
                                 f"(5)'s target, and approximator = {name} learns whole "
                                 "transitions; allowed with it: the default (off)")

    def _check_batch_learner(self) -> None:
        """A batch learner's solve needs refit points to act on what it learned as it goes;
        LSTDQ evaluates eq. (3)'s behaviour at one epsilon."""
        name = repr(self.approximator)
        batch_one = self.approximator in BATCH_LEARNERS
        if self.refit_every and not batch_one:
            raise ValueError(f"refit_every = {self.refit_every}: approximator = {name} learns "
                             f"online; allowed with it: 0 (refits are for "
                             f"{', '.join(BATCH_LEARNERS)})")
        if batch_one and self.behaviour_after and not self.refit_every:
            raise ValueError(f"behaviour_after = {self.behaviour_after} with approximator = "
                             f"{name}: its Q changes only at refits; allowed with it: "
                             "refit_every >= 1")
        if self.approximator in ("lstdq", "lspi", "klspi", "bebf") and self.epsilon_decay != "constant":
            raise ValueError(f"epsilon_decay = {self.epsilon_decay!r}: approximator = {name} "
                             "evaluates eq. (3)'s behaviour at epsilon0; allowed with it: "
                             "'constant'")


jax.tree_util.register_dataclass(
    QConfig,
    data_fields=["gamma", "epsilon0", "reward_scale", "mlp_lr", "tile_lr", "poly_lr",
                 "rls_ridge", "lms_lr", "kernel_width", "ald_threshold", "kernel_ridge",
                 "fallback_margin", "spibb_threshold"],
    meta_fields=["actions", "epsilon_decay", "epsilon_tau", "epsilon_unit", "prior", "timeout",
                 "q_form", "state", "approximator", "mlp_hidden", "mlp_optimizer",
                 "tile_tilings", "tile_per_dim", "tile_hash", "poly_degree", "features",
                 "lspi_iterations", "replay_capacity", "refit_every", "ran_rls_weights",
                 "advantage",
                 "clip_targets",
                 "double", "decision_period", "behaviour_after", "behaviour_fallback",
                 "behaviour_spibb", "spibb_bins"],
)


QNet = (ran.RANState | mlp_q.MLPState | tiles.TileState | poly_q.PolyState
        | approximators.RLSState | ran_rls.RANRLSState)


def exploration_rate(config: QConfig, n: jax.Array) -> jax.Array:
    """Epsilon after ``n`` ticks of its schedule (eq. 11)."""
    return ran.decayed_rate(config.epsilon_decay, config.epsilon0, config.epsilon_tau, n)


def action_features(config: QConfig) -> jax.Array:
    """[A] the actions normalized to [0, 1] by the set's range (Section IV-C normalizes x)."""
    return learner.action_features(config.actions)


def state_dim(config: QConfig, m: int | None = None) -> int:
    """Dimension m of the learner's state s: ``m`` if given (the task's, as the agent knows it
    from an observation), else 2 ([alpha, beta], the paper) or 3 (with P_hat).

    Raises:
      ValueError: ``state = "observation"`` without ``m`` (only the task knows its size).
    """
    if m is not None:
        return m
    if config.state == "observation":
        raise ValueError("qlearning.state = 'observation': the state's size is the task's; "
                         "pass m")
    return 3 if config.state == "alpha_beta_p" else 2


def input_dim(config: QConfig, m: int | None = None) -> int:
    """Input dimension of one Q-network: m + 1 for x = [s, u] ("joint"), m per action."""
    return state_dim(config, m) + (1 if config.q_form == "joint" else 0)


def grid_centres(ran_config: ran.RANConfig, config: QConfig, m: int | None = None
                 ) -> tuple[jax.Array, jax.Array]:
    """The fixed-grid baseline's neurons: a uniform grid over the state box [0, 1]^m.

    ``ran.grid_per_dim`` nodes per state dimension (spacing h = 1 / (g - 1)); in the joint form
    each node is repeated at every action's feature u. The width is ``kappa * h``, as eq. (9)
    sets a new neuron's width to kappa times its distance to the nearest centre.

    Returns:
      (centres [N, input_dim], width []): N = g^m (per action) or A g^m (joint).
    """
    g, m = ran_config.grid_per_dim, state_dim(config, m)
    axis = jnp.linspace(0.0, 1.0, g)
    pts = jnp.stack(jnp.meshgrid(*([axis] * m), indexing="ij"), axis=-1).reshape(-1, m)
    width = ran_config.kappa / (g - 1)
    if config.q_form == "per_action":
        return pts, width
    u = action_features(config)
    return jnp.concatenate(
        [jnp.concatenate([pts, jnp.full((pts.shape[0], 1), ui)], axis=-1) for ui in u]), width


def grid_size(ran_config: ran.RANConfig, config: QConfig, m: int | None = None) -> int:
    """Neurons of one fixed-grid net: g^m per action net, A g^m for the joint net."""
    per_net = ran_config.grid_per_dim ** state_dim(config, m)
    return per_net * (len(config.actions) if config.q_form == "joint" else 1)


def check_net(ran_config: ran.RANConfig, config: QConfig, m: int | None = None) -> None:
    """Raises ValueError, naming the fields, if the fixed grid does not fit ``ran.capacity``.

    A check across the [ran] and [qlearning] sections, so no single config class can make it;
    ``init_net`` calls it (at trace time, before any step runs).
    """
    if config.approximator == "ran" and ran_config.growth == "fixed_grid" and (
            grid_size(ran_config, config, m) > ran_config.capacity):
        raise ValueError(
            f"ran.growth = 'fixed_grid' with ran.grid_per_dim = {ran_config.grid_per_dim} needs "
            f"{grid_size(ran_config, config, m)} neurons per net (qlearning.state = "
            f"{config.state!r}, q_form = {config.q_form!r}); ran.capacity = "
            f"{ran_config.capacity} is too small")


def _init_ran(ran_config: ran.RANConfig, config: QConfig, m: int | None) -> ran.RANState:
    """One RAN of the Q-function with the input dimension the state and form give."""
    check_net(ran_config, config, m)
    if ran_config.input_dim != input_dim(config, m):
        ran_config = dataclasses.replace(ran_config, input_dim=input_dim(config, m))
    if ran_config.growth == "fixed_grid":
        centres, width = grid_centres(ran_config, config, m)
        return ran.init_fixed(ran_config, centres, width)
    return ran.init(ran_config)


def _single(config: QConfig) -> QConfig:
    """The config of one net of a double Q-learner (``double``)."""
    return dataclasses.replace(config, double=False)


tile_config = approximators.tile_config


def _ran_init(ran_config: ran.RANConfig, config: QConfig, key: jax.Array, m: int
              ) -> ran.RANState:
    """The Q-RAN: one RAN over x = [s, u] (eq. 2), or one per action (leaves [A, ...])."""
    net = _init_ran(ran_config, config, m)
    if config.q_form == "joint":
        return net
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (len(config.actions), *jnp.shape(x))), net)


def _ran_q(ran_config: ran.RANConfig, config: QConfig, net: ran.RANState, s: jax.Array
           ) -> jax.Array:
    if config.q_form == "per_action":
        s = s.astype(net.centers.dtype)
        return jax.vmap(lambda n: ran.predict(ran_config, n, s))(net)
    return ran.predict_batch(ran_config, net,
                             learner.joint_inputs(config.actions, s, net.centers.dtype))


def _ran_fit(ran_config: ran.RANConfig, config: QConfig, net: ran.RANState, s: jax.Array,
             action: jax.Array, target: jax.Array) -> tuple[ran.RANState, LearnInfo]:
    """The RAN's step toward Q^t(s, a): it grows or makes an LMS step (eqs. 6-10)."""
    if config.q_form == "per_action":  # only action a's network sees the sample
        one = jax.tree.map(lambda leaf: leaf[action], net)
        one, info = ran.update(ran_config, one, s.astype(one.centers.dtype), target)
        net = jax.tree.map(lambda leaf, new: leaf.at[action].set(new), net, one)
    else:
        u = action_features(config)[action].astype(net.centers.dtype)
        x = jnp.concatenate([s.astype(net.centers.dtype), u[None]])
        net, info = ran.update(ran_config, net, x, target)
    return net, LearnInfo(
        td_error=info.error, target=target, inserted=info.inserted, refused=info.refused
    )


def _ran_advance(ran_config: ran.RANConfig, config: QConfig, net: ran.RANState
                 ) -> ran.RANState:
    if config.q_form == "per_action":
        return jax.vmap(lambda n: ran.advance(ran_config, n))(net)
    return ran.advance(ran_config, net)


def _ran_stats(config: QConfig, net: ran.RANState) -> NetStats:
    if config.q_form == "joint":
        return NetStats(net.count, net.n_updates, net.saturated)
    return NetStats(jnp.sum(net.count).astype(jnp.int32),
                    jnp.sum(net.n_updates).astype(jnp.int32), jnp.any(net.saturated))


# Every learner of ``approximator``: the paper's Q-RAN first (docs/architecture.md, "A new
# learner": one module of its functions and one line here).
LEARNERS: dict[str, learner.Learner] = {
    "ran": learner.Learner(init=_ran_init, q=_ran_q, fit=_ran_fit, observe=None,
                           advance=_ran_advance, stats=_ran_stats),
    **approximators.LEARNERS,
    **batch_learners.LEARNERS,
    "ran_rls": ran_rls.LEARNER,  # Q-RAN with a global part (issue 43)
    "klspi": klspi.LEARNER,  # kernel LSPI with a global part (issue 43)
    "bebf": bebf.LEARNER,  # Bellman-error basis functions from poly-1 (issue 43)
}


# The learners of whole transitions (``Learner.observe``): they bootstrap themselves.
TRANSITION_LEARNERS = tuple(n for n, lrn in LEARNERS.items() if lrn.observe is not None)
# The learners solved over the agent's own transitions (``Learner.refit``).
BATCH_LEARNERS = tuple(n for n, lrn in LEARNERS.items() if lrn.refit is not None)


def replay_rows(config: QConfig, n_episodes: int, t_max: int) -> int:
    """Rows of the agent's transition buffer: 0 for an online learner; a batch learner's
    ``replay_capacity``, or (0) every transition ``n_episodes`` episodes of at most ``t_max``
    steps can give, one per decision (``decision_period``)."""
    if config.approximator not in BATCH_LEARNERS:
        return 0
    if config.replay_capacity:
        return config.replay_capacity
    return n_episodes * -(-(t_max + 1) // config.decision_period)


def learner_of(config: QConfig) -> learner.Learner:
    """The ``Learner`` of ``config.approximator``."""
    return LEARNERS[config.approximator]


def init_net(ran_config: ran.RANConfig, config: QConfig, key: jax.Array,
             m: int | None = None) -> QNet:
    """A fresh Q-network: all Q(s, u) = 0 (Section III; the empty RAN has K = 0 neurons).

    Args:
      ran_config: the RAN's hyperparameters (``capacity`` is per network).
      config: form, state and approximator.
      key: initializes the MLP's hidden layers (unused by the RAN).
      m: the learner's state dimension (``state_dim``; needed for ``state = "observation"``).
    """
    if config.double:  # two nets stacked on a leading axis [2]
        k0, k1 = jax.random.split(key)
        one = _single(config)
        return jax.tree.map(lambda a, b: jnp.stack([a, b]), init_net(ran_config, one, k0, m),
                            init_net(ran_config, one, k1, m))
    return learner_of(config).init(ran_config, config, key, state_dim(config, m))


def q_values(ran_config: ran.RANConfig, net: QNet, config: QConfig, s: jax.Array) -> jax.Array:
    """Q(s, u) for every u in A (eq. 2). s: normalized state [m]; returns [A]. A double
    Q-learner's is the mean of its two nets'."""
    if config.double:
        one = _single(config)
        return jnp.mean(jax.vmap(lambda n: q_values(ran_config, n, one, s))(net), axis=0)
    return learner_of(config).q(ran_config, config, net, s)


def greedy_action(q: jax.Array) -> jax.Array:
    """a' = argmax_u Q(s, u) (eq. 4); ties go to the lowest index."""
    return jnp.argmax(q)


def behaviour_action(
    key: jax.Array, prior_action: jax.Array, epsilon: jax.Array, n_actions: int
) -> jax.Array:
    """Eq. (3): a uniformly random action with probability epsilon, else the prior's action."""
    k_explore, k_action = jax.random.split(key)
    random_action = jax.random.randint(k_action, (), 0, n_actions)
    return jnp.where(jax.random.uniform(k_explore) < epsilon, random_action, prior_action)


def td_target(
    reward: jax.Array, q_next: jax.Array, gamma: jax.Array, terminal: jax.Array
) -> jax.Array:
    """Q^t(s, a) = r + gamma max_u Q(s', u) (eqs. 4-5), with no bootstrap from a terminal s'."""
    return reward + jnp.where(terminal, 0.0, gamma * jnp.max(q_next))


def _fit_sample(ran_config: ran.RANConfig, config: QConfig, net: QNet, s: jax.Array,
                action: jax.Array, target: jax.Array) -> tuple[QNet, LearnInfo]:
    """The network's step toward Q^t(s, a) (eqs. 6-10 for a RAN; one optax step for an MLP;
    one LMS step of the tiles or the poly features)."""
    return learner_of(config).fit(ran_config, config, net, s, action, target)


def learn(
    ran_config: ran.RANConfig,
    config: QConfig,
    net: QNet,
    s: jax.Array,
    action: jax.Array,
    reward: jax.Array,
    s_next: jax.Array,
    terminal: jax.Array,
    bounds: tuple[jax.Array, jax.Array] | None = None,
    key: jax.Array | None = None,
    discount: jax.Array | None = None,
) -> tuple[QNet, LearnInfo]:
    """Steps 4-10 of Section III for one transition (s, a, r, s').

    The TD error of eq. (5) is the RAN's error on the sample (x = [s, a], Q^t(s, a)), so the RAN
    grows or makes an LMS step on it (eqs. 6-10). Q(s', .) is evaluated before the update, with
    the same parameters as Q(s, a).

    Args:
      ran_config, config: hyperparameters.
      net: the Q-network.
      s, s_next: normalized states [m].
      action: index into ``config.actions``.
      reward: the env's reward of the transition; the learner sees ``reward_scale * reward``.
      terminal: s' is a goal or failure state (or a time-out with ``timeout="terminal"``).
      bounds: (lo, hi) of ``learner_health.return_bounds``, for ``clip_targets``.
      key: the coin of double Q-learning (``double``; unused otherwise).
      discount: the target's discount of Q(s', .), gamma by default (gamma^k for an option of
        k steps, ``decision_period``).
    """
    discount = config.gamma if discount is None else discount
    observe = learner_of(config).observe
    if observe is not None:  # a learner of whole transitions bootstraps itself
        return observe(ran_config, config, net, s, action, reward * config.reward_scale,
                       s_next, jnp.where(terminal, 0.0, discount))
    if config.double:
        return _learn_double(ran_config, config, net, s, action, reward, s_next, terminal,
                             bounds, key, discount)
    reward = reward * config.reward_scale
    target = td_target(reward, q_values(ran_config, net, config, s_next), discount, terminal)
    target = shaped_target(config, target, lambda: q_values(ran_config, net, config, s), action,
                           bounds)
    return _fit_sample(ran_config, config, net, s, action, target)


def shaped_target(config: QConfig, target: jax.Array, q_s: Callable[[], jax.Array],
                  action: jax.Array, bounds: tuple[jax.Array, jax.Array] | None) -> jax.Array:
    """The variants' changes to eq. (5)'s target (none by default, the paper's).

    Advantage learning (``advantage`` = alpha; Bellemare et al., 2016, after Baird):
    ``target - alpha (max_u Q(s, u) - Q(s, a))``, which widens the gap between the greedy action
    and the others; then, with ``clip_targets``, the target clipped to ``bounds``. ``q_s``
    gives Q(s, .) before the update, computed only if advantage learning is on.
    """
    if config.advantage > 0.0:
        q = q_s()
        target = target - config.advantage * (jnp.max(q) - q[action])
    if config.clip_targets:
        if bounds is None:
            raise ValueError("qlearning.clip_targets needs the return bounds (pass bounds)")
        target = jnp.clip(target, bounds[0], bounds[1])
    return target


def _learn_double(ran_config: ran.RANConfig, config: QConfig, net: QNet, s: jax.Array,
                  action: jax.Array, reward: jax.Array, s_next: jax.Array, terminal: jax.Array,
                  bounds, key, discount) -> tuple[QNet, LearnInfo]:
    """``learn`` for double Q-learning: a fair coin picks net i; its target is r + gamma
    Q_j(s', argmax_u Q_i(s', u)), j the other net (van Hasselt, 2010)."""
    if key is None:
        raise ValueError("qlearning.double needs a key for its coin (pass key)")
    one = _single(config)
    i = jax.random.bernoulli(key).astype(jnp.int32)
    pick = lambda k: jax.tree.map(lambda leaf: leaf[k], net)  # noqa: E731
    mine, other = pick(i), pick(1 - i)
    q_next = q_values(ran_config, mine, one, s_next)
    value = q_values(ran_config, other, one, s_next)[jnp.argmax(q_next)]
    target = td_target(reward * config.reward_scale, value, discount, terminal)
    target = shaped_target(one, target, lambda: q_values(ran_config, mine, one, s), action,
                           bounds)
    mine, info = _fit_sample(ran_config, one, mine, s, action, target)
    return jax.tree.map(lambda leaf, new: leaf.at[i].set(new), net, mine), info


def advance(ran_config: ran.RANConfig, config: QConfig, net: QNet) -> QNet:
    """Ticks the RAN decay schedules of eq. (11) once (``decay_unit="external"``); every net."""
    if config.double:
        return jax.vmap(lambda n: advance(ran_config, _single(config), n))(net)
    return learner_of(config).advance(ran_config, config, net)


def net_stats(config: QConfig, net: QNet) -> NetStats:
    """Neurons, training examples (updates) and saturation, summed over the per-action nets.

    The MLP and the tiles have no neurons to count and never saturate: they report 0 and False.
    A double Q-learner's counts are those of its two nets together.
    """
    if config.double:
        both = jax.vmap(lambda n: net_stats(_single(config), n))(net)
        return NetStats(jnp.sum(both.neurons).astype(jnp.int32),
                        jnp.sum(both.examples).astype(jnp.int32), jnp.any(both.saturated))
    return learner_of(config).stats(config, net)
