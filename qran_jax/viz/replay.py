"""``qran render``'s episode: one evaluation episode, chosen and replayed exactly.

An evaluation episode is fixed by its run (config), its condition, the seed K, the shared start
pose P and the controller C: the start pose comes from the root key (``agent.POSES``), the image
noise from the seed's key (``agent.EVAL``), as in ``agent.evaluate``. ``replay`` runs that episode
again with the same keys, the same ``docking.reset`` / ``docking.step`` and
``agent.controller_action``, and keeps what ``evaluate`` throws away: the head, the camera pose,
the inputs of each image and Q(s, u). For "qran" (and "ran") it needs the agent's nets: a run
saves those of its trajectory seeds (metrics.npz's ``trajnet_*``, ``results.saved_net``); for
other seeds, runs made before they were saved, or a replay that differs, the agent is trained
again: alone (``engine``: every
key is ``fold_in(root, seed)``, whatever the batch), or in the run's whole batch, whose compiled
shapes give the run's floats where an agent's floats depend on them (the CPU backend at
capacity 512). ``compare_with_run`` checks the replay against the run's metrics.npz;
``replay_checked`` falls back from the saved nets to the one agent, then to the run's batch.
``load_source`` and ``choose`` say what to replay, ``check_output`` where ``render.write`` may
write it.

Units: poses in the ``Episode`` are SI (m, rad) as the dynamics report them.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qran_jax.learn import qlearning
from qran_jax.run import agent, cpu_tuning, engine, results
from qran_jax.run import config as cfg_mod
from qran_jax.tasks import docking
from qran_jax.tasks.docking import vision
from qran_jax.viz import plots

FORMATS = (".gif", ".png", ".mp4")


class RenderError(ValueError):
    """Bad input to ``qran render`` (what to replay, where to write): one line."""


# ---------------------------------------------------------------------------------------------
# What to replay.


@dataclasses.dataclass(frozen=True)
class Source:
    """What an episode is replayed from.

    Attributes:
      config: the resolved config (all conditions of its sweep).
      name: the run's directory name, or the config's ``experiment.name``.
      run_dir: the run directory, or None for a config file (nothing to check against).
      arrays: the run's metrics.npz arrays (None for a config file).
    """

    config: cfg_mod.Config
    name: str
    run_dir: Path | None
    arrays: dict[str, np.ndarray] | None


@dataclasses.dataclass(frozen=True)
class Choice:
    """One evaluation episode: controller, seed index, shared pose index, condition index."""

    controller: str
    seed: int
    pose: int
    condition: int


def load_source(path: str | os.PathLike, overrides: Sequence[str] = ()) -> Source:
    """A run directory of ``qran run`` (config.json, metrics.npz) or a config file (.toml, .json).

    Args:
      path: the run directory or the config file.
      overrides: ``section.key=value`` settings, for a config file only (a run is replayed as it
        ran).

    Raises:
      RenderError: no such path, a directory without the run's files, --set on a run.
      ConfigError: the config is invalid (one line, as ``qran run`` reports it).
    """
    path = Path(path)
    if path.is_dir():
        if overrides:
            raise RenderError(f"--set changes a config; {path} is a run directory, replayed as it "
                              "ran (give its config.json to render a changed config)")
        try:
            arrays, _ = plots.load_arrays(path)
        except plots.PlotError as err:
            raise RenderError(str(err)) from None
        return Source(cfg_mod.load(path / "config.json"), path.name, path, arrays)
    if not path.exists():
        raise RenderError(f"{path} not found; give a run directory of `qran run` or a config file "
                          "(.toml, .json)")
    if path.suffix not in (".toml", ".json"):
        raise RenderError(f"{path} is neither a run directory nor a config file; allowed: a "
                          "directory with config.json and metrics.npz, or a .toml / .json config")
    config = cfg_mod.load(path, overrides)
    return Source(config, config.experiment.name, None, None)


def replayable(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` without "qran_spibb": it acts on the agent's SPIBB visit counts, which a run
    does not save (``choose`` says so)."""
    return tuple(c for c in names if c != cfg_mod.SPIBB)


def allowed_controllers(source: Source) -> tuple[str, ...]:
    """A run's evaluated controllers; any controller for a config file (``replayable`` ones)."""
    return replayable(source.config.experiment.controllers if source.run_dir
                      else cfg_mod.CONTROLLERS)


def choose(source: Source, controller: str | None, seed: int, pose: int,
           condition: int = 0) -> Choice:
    """Checks the episode's indices against the source; the default controller is "qran" if
    evaluated, else the first evaluated one that can be replayed (``allowed_controllers``).

    Raises:
      RenderError: a controller, seed, pose or condition that the source does not have, or
        "qran_spibb" (not replayed).
    """
    exp = source.config.experiment
    n_cond = len(cfg_mod.conditions(source.config))
    allowed = allowed_controllers(source)
    if controller is None:
        controller = "qran" if "qran" in allowed else (allowed or exp.controllers)[0]
    if controller == cfg_mod.SPIBB:
        raise RenderError(f"--controller {controller!r}: not replayed (it acts on the agent's "
                          "visit counts, which runs do not save); allowed: "
                          f"{', '.join(allowed) or 'none'}")
    if controller not in allowed:
        what = f"not evaluated by {source.name}" if source.run_dir else "unknown"
        raise RenderError(f"--controller {controller!r}: {what}; allowed: {', '.join(allowed)}")
    for flag, value, n in (("--seed", seed, exp.seeds), ("--pose", pose, exp.eval_poses),
                           ("--condition", condition, n_cond)):
        if not 0 <= value < n:
            raise RenderError(f"{flag} {value}: out of range; allowed: 0 to {n - 1}")
    if source.arrays is not None:
        needed = [f"eval_{controller}_{k}" for k in ("steps", "success")]
        missing = [k for k in needed if k not in source.arrays]
        if missing:
            raise RenderError(f"{source.run_dir / 'metrics.npz'} has no {', '.join(missing)}: "
                              "nothing to check the replay against; rerun it with `qran run`")
    return Choice(controller, seed, pose, condition)


def default_output(source: Source, choice: Choice) -> Path:
    """RUN_DIR/figures/render-<ctrl>-seed<K>-pose<P>.gif, or runs/render/<name>-... for a config."""
    stem = f"render-{choice.controller}-seed{choice.seed}-pose{choice.pose}"
    if choice.condition:
        stem += f"-cond{choice.condition}"
    if source.run_dir is not None:
        return source.run_dir / "figures" / f"{stem}.gif"
    return Path("runs") / "render" / f"{source.name}-{stem}.gif"


def mp4_available() -> bool:
    """Whether imageio with its ffmpeg plugin can be imported (MP4 output)."""
    return all(importlib.util.find_spec(m) is not None for m in ("imageio", "imageio_ffmpeg"))


def check_output(path: str | os.PathLike) -> Path:
    """Checks that ``path`` has a known suffix and that its directory can be written.

    Creates the directory if needed (so a later write cannot fail for that).

    Raises:
      RenderError: another suffix, MP4 without imageio, a directory that cannot be written.
    """
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise RenderError(f"--out {path}: unknown format {path.suffix or '(none)'!r}; allowed: "
                          f"{', '.join(FORMATS)}")
    if path.suffix.lower() == ".mp4" and not mp4_available():
        raise RenderError(f"--out {path}: MP4 needs imageio with ffmpeg (pip install imageio "
                          "imageio-ffmpeg); allowed without them: .gif, .png")
    if path.is_dir():
        raise RenderError(f"--out {path} is a directory; give a file name ending in "
                          f"{', '.join(FORMATS)}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.probe-", dir=path.parent)
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise RenderError(f"--out {path}: cannot write there ({err.strerror or err})") from None
    return path


# ---------------------------------------------------------------------------------------------
# Replay.


class Episode(NamedTuple):
    """One replayed evaluation episode as host arrays. Frame t is the state after t steps (frame
    0: the start); n = ``steps``.

    Attributes:
      env: the condition's ``EnvParams``.
      controller: "linear", "ran" or "qran".
      actions: the action set, deg/s (``qlearning.actions``).
      steps: n, the episode's length in steps.
      success: it ended at the goal.
      failure: the ``docking.FAIL_*`` code it ended on (0: goal, time-out or not ended).
      truncated: it ended by the time-out (``t_max``).
      pose: [n+1, 5] true (x m, y m, theta rad, pan rad, tilt rad).
      obs: [n+1, 3] (P_hat, alpha_hat, beta_hat) deg, the observation the controller acts on.
      v_rot: [n] deg/s, the action taken at frame t.
      q: [n, A] Q(s_t, u) of every action u ("qran"), else None.
      cam_pos: [n+1, 3] camera optical centre, m. cam_R: [n+1, 3, 3] world-from-camera.
      image_key: [n+1, ...] raw key data of each frame's image noise.
      prev_px: [n+1, 2] blob centre of the image before, px (the D-term of eqs. 18-19).
      prev_beta: [n+1] beta_hat before the image, deg (kept if fewer than 2 red pixels).
      px: [n+1, 2] the blob centre the environment keeps after the image, px.
    """

    env: docking.EnvParams
    controller: str
    actions: tuple[float, ...]
    steps: int
    success: bool
    failure: int
    truncated: bool
    pose: np.ndarray
    obs: np.ndarray
    v_rot: np.ndarray
    q: np.ndarray | None
    cam_pos: np.ndarray
    cam_R: np.ndarray
    image_key: np.ndarray
    prev_px: np.ndarray
    prev_beta: np.ndarray
    px: np.ndarray


def episode_keys(setup: agent.Setup, pose_id: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(pose key, noise key) of evaluation episode ``pose_id``, as ``agent.evaluate`` folds them:
    the pose from the root key (tag ``POSES``), the image noise from the seed's key (``EVAL``);
    step t's image uses ``fold_in(noise key, t)``."""
    pose_key = jax.random.fold_in(jax.random.fold_in(setup.root, agent.POSES), pose_id)
    noise_key = jax.random.fold_in(jax.random.fold_in(setup.key, agent.EVAL), pose_id)
    return pose_key, noise_key


def _frame_state(env: docking.EnvParams, state: docking.EnvState, obs: jax.Array,
                 key: jax.Array) -> dict[str, jax.Array]:
    """What a frame draws of an env state: pose, camera pose, blob centre, obs, image key."""
    dynm = docking.dynamics_module(env)
    pos, rot = dynm.camera_pose(env, state.dyn)
    return dict(pose=dynm.pose(env, state.dyn), cam_pos=pos, cam_R=rot, px=state.prev_px,
                obs=obs, image_key=jax.random.key_data(key))


def _newest_beta(env: docking.EnvParams, state: docking.EnvState) -> jax.Array:
    """The sensor's last beta_hat, deg: what a frame without two red pixels keeps (core.step)."""
    return state.pending[-1][2] if env.latency_steps else state.obs[2]


@cpu_tuning.jit(static_argnames=("names", "t_max"))
def _replay_arrays(setup: agent.Setup, net: Any, prior_net: Any, pose_id: jax.Array,
                   names: tuple[str, ...], index: jax.Array, t_max: int) -> tuple[dict, dict]:
    """``agent.evaluate``'s episode (record mode: a scan of ``t_max`` steps), keeping more.

    Args:
      setup: one agent's setup row with raw keys (``engine.make_setups``).
      net, prior_net: the trained Q-network and supervised net (zeros where unused:
        ``placeholder_nets``).
      names, index: the controller replayed is ``names[index]`` (traced: the replays of a
        run's controllers share one compiled program, ``replay_names``).

    Returns:
      (frame 0's arrays, per-step arrays [t_max, ...]: the frame after the step, the action, Q
      (of the Q-network, whichever controller acts), the image inputs and the step's outcome).
    """
    setup = engine.with_keys(setup)
    c = setup.cond
    env = c.env
    pose_key, noise_key = episode_keys(setup, pose_id)
    obs, state = docking.reset(pose_key, env)
    # docking.reset draws the start pose and the first image from split(pose key) (core.reset).
    first = dict(_frame_state(env, state, obs, jax.random.split(pose_key)[1]),
                 prev_px=vision.image_center(env), prev_beta=jnp.zeros((), obs.dtype))

    def body(carry, t):
        obs, state, done, held, left = carry
        v = agent.chosen_action(setup, net, prior_net, obs, names, index)
        v, held, left = agent.held_action(v, held, left, names, index, c.q.decision_period)
        q = qlearning.q_values(c.ran, net, c.q, agent.learner_state(c, obs))
        key = jax.random.fold_in(noise_key, t)
        obs2, state2, _, term, trunc, info = docking.step(key, state, v, env)
        live = ~done
        row = dict(_frame_state(env, state2, obs2, key), prev_px=state.prev_px,
                   prev_beta=_newest_beta(env, state), v_rot=v, q=q, goal=info["goal"],
                   failure=info["failure_reason"], truncated=trunc, live=live)
        keep = lambda new, old: jnp.where(live, new, old)  # noqa: E731
        return (keep(obs2, obs), jax.tree.map(keep, state2, state), done | term | trunc, held,
                left), row

    start = (obs, state, jnp.zeros((), bool), jnp.zeros((), jnp.result_type(float)),
             jnp.zeros((), jnp.int32))
    _, rows = jax.lax.scan(body, start, jnp.arange(t_max))
    return first, rows


# ``replay(batch=...)``: the run's saved nets, or train the one agent, or the run's whole batch.
BATCHES = ("saved", "seed", "run")
BATCH_CHOICES = ("auto", *BATCHES)  # ``replay_checked``: auto = saved, seed, run while they differ
HOW = {"saved": "with the run's saved networks", "seed": "with the agent trained alone",
       "run": "with the run's batch trained again"}


class Training(NamedTuple):
    """How the chosen agent is (re)built: the program, the compile group trained, its ``Setup``
    rows (host arrays, raw keys), the chosen agent's row among them, its condition, and the
    batch kind ("saved", "seed" or "run")."""

    program: engine.Program
    group: engine.Group
    setups: agent.Setup
    row: int
    cond: agent.Condition
    batch: str


def training_plan(config: cfg_mod.Config, choice: Choice, batch: str = "seed") -> Training:
    """The batch in which the chosen (condition, seed) agent is built again.

    ``batch = "seed"`` (and ``"saved"``, which trains nothing): a one-agent batch [1] holding
    that seed's keys (``engine.make_setups``: ``fold_in(root, seed)``). ``"run"``: the run's
    whole compile group (its conditions x seeds, condition-major, as ``engine.Program.setups``
    lays them), so the compiled programs have the run's shapes. The group trains the supervised
    RAN controller when the run's did (it is the prior or is evaluated) and also when the chosen
    controller is "ran".
    """
    if batch not in BATCHES:
        raise RenderError(f"batch {batch!r}; allowed: {', '.join(BATCHES)}")
    program = engine.build(config)
    exp = program.experiment
    group = next(g for g in program.groups if choice.condition in g.indices)
    pos = group.indices.index(choice.condition)
    extra = (choice.controller,)
    needs_sup = agent.needs_supervised(group.conditions[pos], tuple(exp.controllers) + extra)
    if batch == "run":
        group = dataclasses.replace(group, needs_supervised=needs_sup)
        rows = engine.make_setups(list(group.conditions), exp.seeds, exp.root_seed)
        return Training(program, group, rows, pos * exp.seeds + choice.seed, group.conditions[pos],
                        batch)
    cond = group.conditions[pos]
    rows = engine.make_setups([cond], choice.seed + 1, exp.root_seed)
    one = jax.tree.map(lambda x: x[choice.seed:choice.seed + 1], rows)
    return Training(program, engine.Group((choice.condition,), (cond,), needs_sup,
                                          group.needs_visits), one, 0, cond, batch)


def missing_nets(source: Source, choice: Choice) -> str:
    """Why the run has no saved nets for the chosen episode, or "" if it has them (or needs
    none: "linear"). Nets are saved for the first ``experiment.trajectory_seeds`` seeds."""
    if choice.controller == "linear":
        return ""
    if source.arrays is None:
        return f"{source.name} is a config: no saved networks"
    shape = next((v.shape for k, v in source.arrays.items() if k.startswith("trajnet_q_")), None)
    if shape is None:
        return (f"{source.run_dir / 'metrics.npz'} has no saved networks (a run made before "
                "runs saved them)")
    if choice.seed >= shape[1]:
        return (f"seed {choice.seed} has no saved networks (the run saved those of its "
                f"{shape[1]} trajectory seeds)")
    return ""


def check_saved(source: Source, choice: Choice) -> None:
    """Raises RenderError where the run has no saved nets for the chosen episode
    (``missing_nets``): ``--batch saved`` has nothing to replay with."""
    why = missing_nets(source, choice)
    if why:
        raise RenderError(f"--batch saved: {why}; allowed: auto, seed, run")


def saved_nets(source: Source, plan: Training, choice: Choice) -> tuple[Any, Any]:
    """(Q-network, supervised net) of the chosen agent as the run saved them (full slots), or
    (None, None) for "linear"; call it inside the program's precision (float64 nets).

    Raises:
      RenderError: the run saved none for it (``missing_nets``), or none that fit its config.
    """
    check_saved(source, choice)
    if choice.controller == "linear":
        return None, None
    nets = tuple(results.saved_net(source.arrays, prefix, shapes, choice.condition, choice.seed)
                 for prefix, shapes in zip(results.NET_PREFIXES, agent.net_shapes(plan.cond),
                                           strict=True))
    if any(net is None for net in nets):
        raise RenderError(f"--batch saved: the networks in {source.run_dir / 'metrics.npz'} do "
                          "not fit its config.json; allowed: auto, seed, run")
    return nets


def trained_nets(plan: Training, which: str, log: Callable[[str], None] = lambda _: None,
                 again: bool = True) -> tuple[Any, Any]:
    """(Q-network, supervised net) of the chosen agent, unbatched.

    "linear" needs neither (None, None); "ran" the supervised net fitted when the agent is built
    (``engine.Program.init``); "qran" trains the batch through all its episodes
    (``engine.Program.train``), as the run did. ``log`` takes a progress line ("again" for a
    run's agent).
    """
    if which == "linear":
        return None, None
    program, group = plan.program, plan.group
    n_agents = int(jax.tree.leaves(plan.setups)[0].shape[0])
    if which == "ran":
        agents = program.init(group, program_rows(plan))
    else:
        what = "the agent" if plan.batch == "seed" else f"the run's batch of {n_agents} agents"
        episodes = f"{program.experiment.train_episodes} episodes"
        log(f"qran: training {what} {'again ' if again else ''}({episodes}) ...")
        agents = program.train(group, program_rows(plan))
    pick = lambda x: np.asarray(x)[plan.row]  # noqa: E731
    return jax.tree.map(pick, agents.net), jax.tree.map(pick, agents.prior_net)


def program_rows(plan: Training) -> agent.Setup:
    """The plan's setups as the engine runs them: a one-agent batch as is; the run's batch padded
    to the device count and sharded over the seed axis (``engine.Program.setups``)."""
    return plan.setups if plan.batch == "seed" else plan.program.setups(plan.group)


def replay_names(config: cfg_mod.Config, cond: agent.Condition, controller: str
                 ) -> tuple[str, ...]:
    """The controllers whose replays share a compiled program with ``controller``'s, those of
    the evaluation's program (``agent.program_names`` of the condition's prior, as the engine
    takes it) with ``controller`` among them: the replays of a claim and of a sweep of its
    config are one program (``replayable`` ones)."""
    return replayable(agent.program_names((*config.experiment.controllers, controller),
                                          cond.q.prior))


def placeholder_nets(cond: agent.Condition, net: Any, prior_net: Any) -> tuple[Any, Any]:
    """The nets with zeros of their shapes for the unused ones (None), so that every
    controller's replay has one signature."""
    if net is not None and prior_net is not None:
        return net, prior_net
    return tuple(jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), like) if n is None else n
                 for n, like in zip((net, prior_net), agent.net_shapes(cond), strict=True))


def replay(source: Source, choice: Choice, batch: str = "seed",
           log: Callable[[str], None] = lambda _: None) -> Episode:
    """Replays the chosen evaluation episode (with the nets it needs: saved or trained).

    Args:
      source: the run or config (``load_source``).
      choice: the episode (``choose``).
      batch: "saved" replays with the run's saved nets (``saved_nets``; nothing is trained);
        "seed" trains the one agent; "run" the run's whole batch (``training_plan``).
      log: takes progress lines (training).
    """
    plan = training_plan(source.config, choice, batch)
    cond = plan.cond
    with plan.program.precision():
        net, prior = (saved_nets(source, plan, choice) if batch == "saved" else
                      trained_nets(plan, choice.controller, log, again=source.run_dir is not None))
        row = jax.tree.map(lambda x: x[plan.row], plan.setups)
        names = replay_names(source.config, cond, choice.controller)
        first, rows = jax.device_get(_replay_arrays(
            row, *placeholder_nets(cond, net, prior), jnp.int32(choice.pose), names,
            jnp.int32(names.index(choice.controller)), cond.env.t_max))
    live = np.asarray(rows["live"], bool)
    n = int(live.sum())
    frames = {k: np.concatenate([np.asarray(first[k])[None], np.asarray(rows[k])[:n]])
              for k in first}
    last = n - 1
    return Episode(
        env=cond.env, controller=choice.controller, actions=tuple(cond.q.actions), steps=n,
        success=bool(np.any(live & np.asarray(rows["goal"], bool))),
        failure=int(rows["failure"][last]) if n else 0,
        truncated=bool(rows["truncated"][last]) if n else False,
        pose=frames["pose"], obs=frames["obs"], v_rot=np.asarray(rows["v_rot"])[:n],
        q=np.asarray(rows["q"])[:n] if choice.controller == "qran" else None,
        cam_pos=frames["cam_pos"], cam_R=frames["cam_R"], image_key=frames["image_key"],
        prev_px=frames["prev_px"], prev_beta=frames["prev_beta"], px=frames["px"])


def compare_with_run(episode: Episode, arrays: dict[str, np.ndarray], choice: Choice,
                     tol_mm: float = 1e-2, tol_deg: float = 1e-3) -> tuple[list[str], str]:
    """Checks the replay against the run's metrics.npz.

    Steps and success against ``eval_<ctrl>_steps`` / ``_success`` (and the failure code where
    saved); where the seed's trajectory was saved (``traj_<ctrl>``), x, y (mm) and heading (deg)
    of every step, to ``tol_mm`` / ``tol_deg``.

    Returns:
      (the differences found, empty if none; a phrase saying what was checked).
    """
    ctrl, c, s, p = choice.controller, choice.condition, choice.seed, choice.pose
    problems = []
    steps = int(arrays[f"eval_{ctrl}_steps"][c, s, p])
    success = bool(arrays[f"eval_{ctrl}_success"][c, s, p])
    if steps != episode.steps:
        problems.append(f"steps {episode.steps} (run: {steps})")
    if success != episode.success:
        problems.append(f"success {episode.success} (run: {success})")
    fail_key = f"eval_{ctrl}_failure"
    if fail_key in arrays and int(arrays[fail_key][c, s, p]) != episode.failure:
        problems.append(f"failure code {episode.failure} (run: {int(arrays[fail_key][c, s, p])})")
    traj = arrays.get(f"traj_{ctrl}")
    if traj is None or s >= traj.shape[1]:
        n_saved = 0 if traj is None else traj.shape[1]
        return problems, (f"steps, success and failure code (seed {s} has no saved trajectory: "
                          f"the run saved {n_saved} trajectory seeds)")
    saved = np.asarray(traj[c, s, p], float)
    n = min(int(np.asarray(arrays[f"traj_{ctrl}_mask"][c, s, p]).sum()), episode.steps)
    mine = np.stack([1e3 * episode.pose[1:n + 1, 0], 1e3 * episode.pose[1:n + 1, 1],
                     np.rad2deg(episode.pose[1:n + 1, 2])], axis=1)
    diff = np.abs(mine - saved[:n, :3])
    bad = (diff[:, :2] > tol_mm).any(axis=1) | (diff[:, 2] > tol_deg)
    if bad.any():
        first = int(np.argmax(bad))
        problems.append(f"x/y/theta differ from step {first + 1} (by up to "
                        f"{diff[:, :2].max():.3g} mm, {diff[:, 2].max():.3g} deg)")
    worst = float(diff[:, :2].max()) if n else 0.0
    return problems, (f"steps, success, failure code and x/y/theta of all {n} steps (max |dx|, "
                      f"|dy| {worst:.2g} mm)")


class Checked(NamedTuple):
    """A replay and its check against the run: the differences (empty: none, or nothing to
    check), what was checked ("" for a config), and the batch whose nets it replayed."""

    episode: Episode
    problems: list[str]
    checked: str
    batch: str


def attempts(source: Source, choice: Choice, batch: str) -> tuple[str, ...]:
    """The batches ``replay_checked`` tries in turn: ``batch`` alone, or for "auto" the run's
    saved nets where it has them, then the one agent trained, then the run's batch ("linear"
    needs no net: its one replay)."""
    if batch != "auto":
        return (batch,)
    if choice.controller == "linear":
        return ("seed",)
    return (*(() if missing_nets(source, choice) else ("saved",)), "seed", "run")


def replay_checked(source: Source, choice: Choice, batch: str = "auto",
                   log: Callable[[str], None] = lambda _: None) -> Checked:
    """``replay``, then ``compare_with_run`` where the source is a run.

    ``batch = "auto"`` replays with the run's saved nets where it has them; while a replay
    differs from the run it trains the one agent, then the run's whole batch again (``attempts``;
    a replay in a batch of one can round differently from the run's batch, and on the CPU
    backend an agent's training floats can depend on the shapes of the program it was compiled
    in, docs/render.md).
    """
    if batch not in BATCH_CHOICES:
        raise RenderError(f"--batch {batch!r}; allowed: {', '.join(BATCH_CHOICES)}")
    why = missing_nets(source, choice) if source.arrays is not None else ""
    if batch == "auto" and why:
        log(f"qran: note: {why}; training the agent")
    tries = attempts(source, choice, batch)
    for i, kind in enumerate(tries):
        episode = replay(source, choice, kind, log)
        if source.arrays is None:
            return Checked(episode, [], "", kind)
        problems, checked = compare_with_run(episode, source.arrays, choice)
        if problems and i + 1 < len(tries):
            log(f"qran: the replay {HOW[kind]} differs from the run ({problems[0]}); trying "
                f"--batch {tries[i + 1]} ({HOW[tries[i + 1]]}) ...")
            continue
        return Checked(episode, problems, checked, kind)
