"""The ``qran`` command line.

Bad input ends with one line on stderr naming the problem and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

from qran_jax import __version__
from qran_jax.run import compile_cache, cpu_devices, cpu_target

if TYPE_CHECKING:
    from pathlib import Path

    from qran_jax.run.checkpoint import Saver


class UsageError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""


def _demo_ran(args: argparse.Namespace) -> int:
    """Fits a 1-D function with a RAN and prints the neuron count and the error."""
    import jax
    import numpy as np

    from qran_jax.learn import ran

    config = ran.RANConfig(
        capacity=256, input_dim=1, eta0=0.05, tau=args.samples / 4, d_max=0.5, d_min=0.02,
        err_threshold=0.05, basis=args.basis,
    )
    rng = np.random.default_rng(args.seed)
    xs = rng.uniform(0.0, 1.0, (args.samples, 1))
    ys = np.sin(2 * np.pi * xs[:, 0]) + 0.5 * np.cos(5 * np.pi * xs[:, 0])
    state, info = jax.jit(lambda a, b: ran.fit(config, a, b, epochs=args.epochs))(xs, ys)
    grid = np.linspace(0.0, 1.0, 501)[:, None]
    truth = np.sin(2 * np.pi * grid[:, 0]) + 0.5 * np.cos(5 * np.pi * grid[:, 0])
    pred = np.asarray(ran.predict_batch(config, state, grid))
    nrmse = float(np.sqrt(np.mean((pred - truth) ** 2)) / np.std(truth))
    print(f"RAN demo: f(x) = sin(2 pi x) + 0.5 cos(5 pi x), {args.samples} samples x {args.epochs} epochs")
    print(f"  basis      {config.basis}")
    print(f"  neurons    {int(state.count)} of capacity {config.capacity}")
    print(f"  inserted   {int(info.inserted.sum())} over {int(state.n_updates)} updates")
    print(f"  NRMSE      {nrmse:.4f} (RMS error / std of f on a 501-point grid)")
    return 0


def _run(args: argparse.Namespace) -> int:
    """Runs an experiment config and writes config.json, metrics.npz and summary.json."""
    import json
    from pathlib import Path

    import jax

    from qran_jax.run import config as cfg_mod
    from qran_jax.run import engine, results, sharding

    if args.keys is None:
        sharding.maybe_initialize_distributed()
        compile_cache.from_args(args)

    overrides = list(args.set or [])
    if args.seeds is not None:
        overrides.append(f"experiment.seeds={args.seeds}")
    if args.keys and args.config is None and Path(args.keys).suffix in (".toml", ".json"):
        args.config, args.keys = args.keys, ""  # `qran run --keys x.toml`: argparse took the file
    if args.keys is not None:  # list the sections or a section's keys; run nothing
        print("\n".join(cfg_mod.keys(args.keys or None, args.config, overrides)))
        return 0
    if args.config is None:
        raise UsageError("qran run needs CONFIG (a TOML config or a run's config.json); "
                         "qran run --keys lists the config sections")
    raw = cfg_mod.read(args.config)
    if not raw:
        raise UsageError(f"config file {args.config} is empty; give at least one section "
                         "(e.g. [experiment]; configs/quickstart.toml is an example)")
    config = cfg_mod.load(args.config, overrides)
    _warn_versions(args.config, raw.get("versions"))
    _warn_host(args.config, raw.get("host"), (raw.get("versions") or {}).get("backend"))
    if isinstance(raw.get("study"), dict):
        print(f"qran: note: {_one_line(str(args.config))} is a study; `qran run` runs its base "
              "sections alone and ignores [study] (`qran reproduce --only "
              f"{_one_line(Path(args.config).stem)}` runs its parts)",
              file=sys.stderr)
    out, saver = _checkpointing(args, config.to_dict())
    waits = config.experiment.eval_at or any(c.qlearning.refit_every
                                             for _, c in cfg_mod.conditions(config))
    if waits and saver is not None:
        if args.resume:
            raise UsageError("--resume: a run with experiment.eval_at or qlearning.refit_every "
                             "writes no checkpoints (runs that wait at points are not "
                             "checkpointed yet); start it over")
        saver = None
        print("qran: note: experiment.eval_at or qlearning.refit_every: this run writes no "
              "checkpoints (runs that wait at points are not checkpointed yet)",
              file=sys.stderr)
    if out.exists() and not args.force:
        raise UsageError(f"output directory {out} exists; pass --force to replace it")
    res = engine.run(config, progress=not args.quiet, saver=saver)
    if jax.process_index() != 0:  # every host computed the gathered results; one writes them
        return 0
    summary = results.write_run(out, config.to_dict(), res, force=args.force,
                                extra={"versions": _versions()})
    if saver is not None:
        saver.finish()
    print(results.console_table(summary))
    print(f"wrote {out}/config.json, metrics.npz, summary.json")
    if args.json:
        print(json.dumps(summary))
    return _report_divergence(summary, out)


def _checkpointing(args: argparse.Namespace, config_dict: dict) -> tuple[Path, Saver | None]:
    """(output directory, ``checkpoint.Saver`` or None) for ``--checkpoint-every``/``--resume``."""
    import shutil
    from pathlib import Path

    from qran_jax.run import checkpoint

    if args.checkpoint_every < 0:
        raise UsageError(f"--checkpoint-every {args.checkpoint_every}: allowed: 0 (none) or more")
    if args.resume:
        directory, out = checkpoint.locate(args.resume, args.out)
        return out, checkpoint.Saver(directory, config_dict, args.checkpoint_every, resume=True)
    out = Path(args.out) if args.out else Path("runs") / config_dict["experiment"]["name"]
    directory = checkpoint.directory_for(out)
    if (directory / checkpoint.STATE).exists() and not args.force:
        raise UsageError(f"{directory} holds the checkpoint of an interrupted run; continue it "
                         f"with --resume {directory}, or pass --force to start over")
    shutil.rmtree(directory, ignore_errors=True)
    if not args.checkpoint_every:
        return out, None
    return out, checkpoint.Saver(directory, config_dict, args.checkpoint_every)


VERSION_KEYS = ("qran_jax", "jax", "mujoco", "backend")  # compared on a rerun of config.json


def _warn_versions(path: str, saved: object) -> None:
    """One warning line on stderr if config.json was written by other versions than these."""
    if not isinstance(saved, dict):
        return
    now = _versions()
    diff = [f"{k} {saved[k]} (now {now[k]})" for k in VERSION_KEYS
            if k in saved and str(saved[k]) != now[k]]
    if diff:
        print(f"qran: warning: {_one_line(str(path))} was written with {', '.join(diff)}; the "
              "rerun may not reproduce its numbers exactly", file=sys.stderr)


def _warn_host(path: str, saved: object, saved_backend: object) -> None:
    """One warning line on stderr if config.json's CPU run came from another ``cpu_target`` key
    (another instruction set or jaxlib): its numbers then agree in distribution only."""
    import jax

    if not isinstance(saved, dict) or saved_backend != "cpu" or jax.default_backend() != "cpu":
        return
    now = cpu_target.fingerprint()
    if saved.get("key") != now["key"]:
        print(f"qran: warning: {_one_line(str(path))} was run on {_one_line(str(saved.get('cpu')))}"
              f" ({_one_line(str(saved.get('key')))}) and this is {now['cpu']} ({now['key']}); "
              "float32 runs are bit-identical only where these agree, so expect the numbers to "
              "agree in distribution, not exactly (README, \"Reproducibility\")", file=sys.stderr)


def _one_line(text: str) -> str:
    """``text`` with every line break and other unprintable character escaped."""
    return "".join(c if c.isprintable() else ascii(c)[1:-1] for c in text)


def _report_divergence(summary: list[dict], out) -> int:
    """Exit status 3 with one line if any seed's Q-values became non-finite, else 0."""
    bad = [(c["condition"], c["train"].get("diverged_fraction") or 0.0) for c in summary]
    bad = [(c, f) for c, f in bad if f > 0]
    if not bad:
        return 0
    where = ", ".join(f"condition {c}: {100 * f:.0f}% of seeds" for c, f in bad)
    print(f"qran: error: Q-values became non-finite during training ({where}); the results are "
          f"in {out}, with train_diverged marking those seeds", file=sys.stderr)
    return 3


# `qran plot --figure` choices: plots.FIGURES and curves.FIGURE (tests/test_report.py checks)
FIGURES = ("learning", "neurons", "trajectories", "profiles", "policy", "sweep", "curve")
CHECKPOINT_EVERY = 20  # `qran run --checkpoint-every` default, in training chunks


def _plot(args: argparse.Namespace) -> int:
    """Draws a figure of a finished run from RUN_DIR/metrics.npz and RUN_DIR/config.json."""
    from pathlib import Path

    from qran_jax.viz import curves, plots

    run_dir = Path(args.run_dir)
    try:
        fig = (curves.draw(run_dir, args.condition) if args.figure == curves.FIGURE
               else plots.draw(run_dir, args.figure, args.condition))
    except plots.PlotError as err:
        raise UsageError(str(err)) from None
    out = plots.save(fig, args.out or run_dir / "figures" / f"{args.figure}.png")
    print(f"wrote {out}")
    return 0


def _export(args: argparse.Namespace) -> int:
    """Writes a run's evaluation outcomes (or, with --training, its training log) as one long
    table (docs/outputs.md, "A long table for plotting scripts")."""
    from pathlib import Path

    from qran_jax.run import export, results

    default = "training.csv" if args.training else "eval.csv"
    try:
        run = results.load_run(args.run_dir)
        rows = export.training_rows(run) if args.training else export.eval_rows(run)
        if args.out == "-":  # the table alone on stdout, the line on stderr
            export.write_csv(rows, sys.stdout)
            print(f"wrote - ({len(rows)} rows)", file=sys.stderr)
            return 0
        out = export.write_table(rows, args.out or Path(args.run_dir) / default)
    except (results.RunDirError, export.ExportError) as err:
        raise UsageError(str(err)) from None
    print(f"wrote {out} ({len(rows)} rows)")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    """Runs every claim of Section V (configs/paper) and writes DIR/REPORT.md and its figures."""
    from qran_jax import reproduce

    try:
        return reproduce.main(args)
    except reproduce.ReproduceError as err:
        raise UsageError(str(err)) from None


def _headroom(args: argparse.Namespace, config, out, seed: int) -> int:
    """``qran probe --improve``: rollout policy improvement over the behaviour policy
    (``study.headroom``, docs/probes.md): improve.json and improve.npz."""
    import json
    import time

    import jax
    import numpy as np

    from qran_jax.run.atomic import atomic_dir
    from qran_jax.study import headroom

    start = time.perf_counter()
    improved, base = jax.block_until_ready(headroom.headroom(
        config.env, config.controller, config.qlearning.actions, config.qlearning.gamma,
        jax.random.key(seed), args.trajectories, args.decision_period, args.rollouts))
    summary = headroom.summarize(improved, base)
    settings = {"poses": args.trajectories, "seed": seed, "decision_period": args.decision_period,
                "rollouts": args.rollouts, "base": "linear_discrete (eq. 15 on "
                "qlearning.actions, no exploration)",
                "wall_s": round(time.perf_counter() - start, 2), "versions": _versions()}
    with atomic_dir(out, args.force) as tmp:
        (tmp / "improve.json").write_text(json.dumps(
            {"summary": summary, "config": config.to_dict(), "improve": settings}, indent=2,
            allow_nan=False, default=float))
        np.savez_compressed(tmp / "improve.npz", **{
            f"{name}_{k}": np.asarray(v) for name, e in (("improved", improved), ("base", base))
            for k, v in e._asdict().items()})
    print(headroom.console_table(summary, args.decision_period, args.rollouts))
    print(f"wrote {out}/improve.json, improve.npz ({settings['wall_s']:.1f} s)")
    return 0


def _probe(args: argparse.Namespace) -> int:
    """Measures the action gap under the prior (docs/probes.md): probe.json and probe.npz."""
    import time
    from pathlib import Path

    import jax

    from qran_jax.run import config as cfg_mod
    from qran_jax.study import value_probe

    for flag, value in (("--trajectories", args.trajectories),
                        ("--states-per-trajectory", args.states_per_trajectory),
                        ("--decision-period", args.decision_period),
                        ("--rollouts", args.rollouts)):
        if value < 1:
            raise UsageError(f"{flag} {value}: must be at least 1")
    if not 0.0 <= args.epsilon <= 1.0:
        raise UsageError(f"--epsilon {args.epsilon}: allowed: 0 to 1")
    if args.improve and args.epsilon:
        raise UsageError("--epsilon: not with --improve (the improvement is over the prior alone)")
    if args.seed is not None and not 0 <= args.seed < 2**31:
        raise UsageError(f"--seed {args.seed}: allowed: 0 to {2**31 - 1}")
    config = cfg_mod.load(args.config, list(args.set or []))
    if config.sweep:
        raise UsageError("probe measures one condition; remove the [sweep] table (use --set)")
    out = Path(args.out) if args.out else Path("runs") / f"probe-{config.experiment.name}"
    if out.exists() and not args.force:
        raise UsageError(f"output directory {out} exists; pass --force to replace it")
    seed = config.experiment.root_seed if args.seed is None else args.seed
    if args.improve:
        return _headroom(args, config, out, seed)
    start = time.perf_counter()
    probe = jax.block_until_ready(value_probe.action_gaps(
        config.env, config.controller, config.qlearning.actions, config.qlearning.gamma,
        jax.random.key(seed), args.trajectories, args.states_per_trajectory,
        args.decision_period, args.epsilon, args.rollouts))
    summary = value_probe.summarize(probe, config.ran.err_threshold)
    settings = {"trajectories": args.trajectories, "seed": seed,
                "states_per_trajectory": args.states_per_trajectory,
                "decision_period": args.decision_period, "epsilon": args.epsilon,
                "rollouts": args.rollouts,
                "policy": "linear (eq. 15) on qlearning.actions, eq. (3) exploration at epsilon",
                "wall_s": round(time.perf_counter() - start, 2), "versions": _versions()}
    value_probe.write_probe(out, {"summary": summary, "config": config.to_dict(),
                                  "probe": settings}, probe, force=args.force)
    print(value_probe.console_table(summary))
    print(f"wrote {out}/probe.json, probe.npz ({settings['wall_s']:.1f} s)")
    return 0


def _render(args: argparse.Namespace) -> int:
    """Replays one evaluation episode and writes it as an animation (docs/render.md)."""
    import time

    from qran_jax.viz import render, replay

    if args.every is not None and args.every < 1:
        raise UsageError(f"--every {args.every}: allowed: 1 or more steps between frames")
    if not args.fps > 0:
        raise UsageError(f"--fps {args.fps}: allowed: more than 0 frames per second")
    try:
        if args.batch not in replay.BATCH_CHOICES:
            raise replay.RenderError(f"--batch {args.batch!r}; allowed: "
                                     f"{', '.join(replay.BATCH_CHOICES)}")
        source = replay.load_source(args.source, list(args.set or []))
        choice = replay.choose(source, args.controller, args.seed, args.pose, args.condition)
        if args.batch == "saved":
            replay.check_saved(source, choice)
        out = replay.check_output(args.out or replay.default_output(source, choice))
    except replay.RenderError as err:
        raise UsageError(str(err)) from None
    handle = None
    if args.mujoco:
        handle, why = render.mujoco_renderer()
        if handle is None:
            print(f"qran: note: no MuJoCo panel ({_one_line(why)}); {render.MUJOCO_HINT}; the "
                  "other panels are written", file=sys.stderr)
    start = time.perf_counter()
    result = replay.replay_checked(source, choice, args.batch,
                                   log=lambda line: print(line, file=sys.stderr))
    episode = result.episode
    if result.problems:
        print(f"qran: warning: the replay differs from {source.run_dir} (replayed "
              f"{replay.HOW[result.batch]}): {'; '.join(result.problems)}; the animation shows "
              "the replay", file=sys.stderr)
    elif result.checked:
        how = f" ({replay.HOW[result.batch]})" if result.batch != "seed" else ""
        print(f"replay matches {source.run_dir}{how}: {result.checked}")
    try:
        written = render.write(episode, out, args.every, args.fps,
                               render.describe(source, choice, episode), handle)
    finally:
        render.close_mujoco(handle)
    print(f"wrote {written.path} ({len(written.frames)} frames of a {episode.steps}-step episode, "
          f"{written.size / 1e6:.2f} MB, {render.outcome_text(episode)}; "
          f"{time.perf_counter() - start:.1f} s)")
    return 0


def _versions() -> dict[str, str]:
    import jax
    import mujoco

    return {"qran_jax": __version__, "jax": jax.__version__, "mujoco": mujoco.__version__,
            "backend": jax.default_backend(), "devices": str(jax.device_count())}


# What `qran reproduce` costs, every part, empty compilation cache (docs/benchmarks.md).
REPRODUCE_TIMES = """\
time it takes (every part, an empty compilation cache; docs/benchmarks.md):
  --seeds 64    2-core CPU: 9.3 min (reports/cpu-64)
  --seeds 256   the default: on a 2-core CPU several times the 64-seed run (not measured); use a GPU
  --seeds 1024  one NVIDIA H100: 4.8 min (reports/paper; 6.1 on an H200); MJX claims 12.3 min
  --dynamics mjx is about 6x slower than kinematic on a CPU

examples:
  qran reproduce --seeds 64 --out reports/cpu-64
  qran reproduce --only online-2m --seeds 16 --out runs/quick
  qran reproduce --report-only --seeds 64 --out reports/cpu-64   (redraw from DIR/runs)
"""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="qran", description="Q-RAN docking experiments in JAX (see README.md)."
    )
    parser.add_argument("--version", action="version", version=f"qran_jax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = sub.add_parser("run", help="train and evaluate Q-RAN as a TOML config says")
    run.add_argument("config", nargs="?",
                     help="path to a TOML config (see configs/) or a run's config.json")
    run.add_argument("--keys", nargs="?", const="", metavar="SECTION",
                     help="list the config sections, or SECTION's keys with their defaults "
                     "(CONFIG's values if given), one per line, and exit")
    run.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="override one config value (repeatable), e.g. --set ran.eta0=0.1")
    run.add_argument("--seeds", type=int, help="shorthand for --set experiment.seeds=N")
    run.add_argument("--out", help="output directory (default runs/<experiment.name>)")
    run.add_argument("--force", action="store_true", help="replace an existing output directory")
    run.add_argument("--quiet", action="store_true", help="no progress lines")
    run.add_argument("--json", action="store_true", help="also print summary.json to stdout")
    run.add_argument("--checkpoint-every", type=int, default=CHECKPOINT_EVERY, metavar="N",
                     help="write OUT.ckpt/ after every N training chunks of a compile group and "
                     f"when its training ends (default {CHECKPOINT_EVERY}; 0: no checkpoints)")
    run.add_argument("--resume", metavar="DIR",
                     help="continue the interrupted run of checkpoint DIR (OUT.ckpt, or OUT); "
                     "the same CONFIG and --set options; output OUT unless --out")
    compile_cache.add_arguments(run)
    run.set_defaults(func=_run)

    plot = sub.add_parser("plot", help="draw a figure of a finished run (RUN_DIR of `qran run`)")
    plot.add_argument("run_dir", metavar="RUN_DIR", help="output directory of `qran run`")
    plot.add_argument("--figure", choices=FIGURES, default="learning",
                      help="(default learning) learning: curves per episode; neurons: neurons and examples; "
                      "trajectories: x, y of the evaluations; profiles: alpha, beta, v_rot and "
                      "chattering; policy: greedy action and Q difference over (alpha_hat, "
                      "beta_hat); sweep: success against each swept field; curve: greedy "
                      "success and steps against training episodes (experiment.eval_at)")
    plot.add_argument("--condition", type=int, default=0, help="condition index (default 0)")
    plot.add_argument("--out", help="image file (default RUN_DIR/figures/<figure>.png)")
    plot.set_defaults(func=_plot)

    exp = sub.add_parser("export", help="write a run's evaluation outcomes (or, with "
                         "--training, its training log) as one long table")
    exp.add_argument("run_dir", metavar="RUN_DIR", help="output directory of `qran run`")
    exp.add_argument("--out", metavar="FILE", help="FILE.csv or FILE.parquet (needs pyarrow); "
                     "- writes CSV to stdout (default RUN_DIR/eval.csv, with --training "
                     "RUN_DIR/training.csv)")
    exp.add_argument("--training", action="store_true",
                     help="one row per condition x seed x training episode instead of one per "
                     "condition x seed x controller x evaluation pose")
    exp.set_defaults(func=_export)

    probe = sub.add_parser("probe", help="action gap Q(s,a) - Q(s,a') under the prior "
                           "controller (docs/probes.md)")
    probe.add_argument("config", help="path to a TOML config (see configs/)")
    probe.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                       help="override one config value (repeatable), e.g. --set env.sensing=ideal")
    probe.add_argument("--trajectories", type=int, default=32, metavar="N",
                       help="start poses rolled out under the prior (default 32)")
    probe.add_argument("--states-per-trajectory", type=int, default=9, metavar="S",
                       help="states recorded along each episode (default 9)")
    probe.add_argument("--seed", type=int, help="PRNG seed (default experiment.root_seed)")
    probe.add_argument("--out", help="output directory (default runs/probe-<experiment.name>)")
    probe.add_argument("--force", action="store_true", help="replace an existing output directory")
    probe.add_argument("--improve", action="store_true",
                       help="instead: one step of policy iteration by simulation on top of the "
                       "behaviour policy (the linear prior discretized), against it on the same "
                       "--trajectories start poses (docs/probes.md, 'Headroom')")
    probe.add_argument("--decision-period", type=int, default=1, metavar="H",
                       help="steps each first action is held before the prior takes over "
                       "(with --improve: steps between decisions; default 1)")
    probe.add_argument("--rollouts", type=int, default=1, metavar="R",
                       help="rollouts per action (and decision, with --improve), common random "
                       "numbers across actions (default 1)")
    probe.add_argument("--epsilon", type=float, default=0.0, metavar="E",
                       help="eq. (3)'s exploration rate of the behaviour the gap is measured "
                       "under, in its episodes and after the held action (0 to 1; default 0: "
                       "the prior alone); not with --improve")
    probe.set_defaults(func=_probe)

    ren = sub.add_parser("render", help="replay one evaluation episode and write it as an "
                         "animation: world, camera image, traces (docs/render.md)")
    ren.add_argument("source", metavar="RUN_DIR|CONFIG",
                     help="output directory of `qran run` (replayed and checked against its "
                     "metrics.npz), or a config file (.toml, .json) to run one episode from")
    ren.add_argument("--controller", metavar="NAME", help="linear, ran or qran, one the run "
                     "evaluated (default qran if evaluated, else the first)")
    ren.add_argument("--seed", type=int, default=0, help="seed index (default 0)")
    ren.add_argument("--pose", type=int, default=0, help="shared evaluation pose (default 0)")
    ren.add_argument("--condition", type=int, default=0, help="condition index (default 0)")
    ren.add_argument("--out", help="FILE.gif (animation), FILE.png (a strip of frames) or "
                     "FILE.mp4 (needs imageio-ffmpeg); default RUN_DIR/figures/render-...gif")
    ren.add_argument("--every", type=int, metavar="N",
                     help="steps between frames (default: at most 100 frames)")
    ren.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    ren.add_argument("--batch", default="auto", metavar="auto|saved|seed|run",
                     help="where the nets of qran/ran come from: saved (the run's, saved for its "
                     "trajectory seeds: nothing is trained), seed (the one agent trained again), "
                     "run (the run's whole batch: its compiled shapes, so its numbers), auto "
                     "(default: saved where the run has them, then seed, then run while the "
                     "replay differs from the run)")
    ren.add_argument("--mujoco", action="store_true",
                     help="add MuJoCo's own render of the scene (needs MUJOCO_GL=egl or osmesa)")
    ren.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="override one value of a CONFIG (repeatable)")
    ren.set_defaults(func=_render)

    rep = sub.add_parser(
        "reproduce", help="run every claim of Section V (configs/paper) and write "
        "DIR/REPORT.md with figures and verdicts",
        description="Runs every claim of the paper's Section V (configs/paper/*.toml) over many\n"
        "seeds, with the behaviour policy, the rollout headroom, the switching-line probes\n"
        "and the learners beside the claims; writes DIR/REPORT.md (verdicts, tables,\n"
        "figures) and DIR/report.json (configs/paper/README.md).", epilog=REPRODUCE_TIMES,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    rep_required = rep.add_argument_group("required")
    rep_required.add_argument("--out", required=True, metavar="DIR", help="output directory")
    rep.add_argument("--seeds", type=int, help="seeds per condition (default: the configs', 256; "
                     "the time each count takes is below)")
    rep.add_argument("--dynamics", choices=("kinematic", "mjx", "both"), default="kinematic",
                     help="robot base (default kinematic; both: each claim on each)")
    rep.add_argument("--profile", metavar="NAME",
                     help="simulation profile for every claim (default: the configs', paper)")
    rep.add_argument("--only", metavar="CLAIM[,CLAIM]",
                     help="run only these claims (online-2m, no-bootstrap, layered-4m, "
                     "action-set, basis), studies (readings, sensitivity, variants, "
                     "action-gap; studies: all four; docs/studies.md) or positive controls "
                     "(mountaincar, cartpole; controls: both; docs/controls.md) or the "
                     "learnability ladder (ladder); studies, controls and the ladder are not run "
                     "by default; the report still lists every claim")
    rep.add_argument("--root-seed", type=int, help="experiment.root_seed for every claim")
    rep.add_argument("--force", action="store_true",
                     help="rerun into an existing DIR (replacing the selected claims' runs)")
    rep.add_argument("--keep", action="store_true",
                     help="rerun into DIR but keep the claims whose run of the same config is "
                     "already in DIR/runs (an interrupted reproduction goes on; the headroom, "
                     "probes and learners run again)")
    rep.add_argument("--report-only", action="store_true",
                     help="only redraw REPORT.md and the figures from DIR/runs")
    rep.add_argument("--headroom-poses", type=int, default=32, metavar="N",
                     help="start poses of the rollout improvement over the behaviour policy "
                     "(docs/probes.md, 'Headroom'), run beside claims online-2m and layered-4m "
                     "(both profiles) and the action-gap study (default 32; 0: none)")
    rep.add_argument("--line-trajectories", type=int, default=32, metavar="N",
                     help="start poses of the switching-line probes (the true gap's sign and "
                     "ties by |v| bin; docs/probes.md, 'Along the switching line'), run beside "
                     "claim online-2m on both profiles and sensings (default 32; 0: none)")
    rep.add_argument("--no-learners", dest="learners", action="store_false",
                     help="skip the ladder's in_claims learners (configs/studies/ladder.toml) "
                     "beside claims online-2m and layered-4m")
    rep.add_argument("--ladder-cells", metavar="CELL[,CELL]",
                     help="with --only ladder: run only these cells of "
                     "configs/studies/ladder.toml (docs/studies.md, 'The ladder')")
    rep.add_argument("--strict", action="store_true",
                     help="exit 3 if a study or control part's Q-values became non-finite "
                     "(default: the report's health column says so and the exit is 0; a claim's "
                     "run always exits 3)")
    compile_cache.add_arguments(rep)
    rep.add_argument("--verbose", action="store_true", help="also a line per training chunk")
    # Test hooks, not part of the interface: overrides applied to every claim's config, and
    # another directory of claim configs.
    rep.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="override one config value of every experiment (repeatable), e.g. "
                          "--set env.start_distance_m=4.0")
    rep.add_argument("--config-dir", help=argparse.SUPPRESS)
    rep.set_defaults(func=_reproduce)

    demo = sub.add_parser("demo", help="small self-contained demonstrations")
    demo_sub = demo.add_subparsers(dest="demo", metavar="DEMO", required=True)
    demo_ran = demo_sub.add_parser("ran", help="fit a 1-D function with a growing RAN")
    demo_ran.add_argument("--samples", type=int, default=2000)
    demo_ran.add_argument("--epochs", type=int, default=3)
    demo_ran.add_argument("--basis", choices=("gaussian", "quadratic"), default="gaussian")
    demo_ran.add_argument("--seed", type=int, default=0)
    demo_ran.set_defaults(func=_demo_ran)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qran`` console script."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    from qran_jax.run.config import ConfigError

    try:
        try:
            cpu_target.apply()
            cpu_devices.apply()
        except ValueError as err:  # a bad QRAN_CPU_ISA or QRAN_CPU_DEVICES
            raise UsageError(str(err)) from None
        return args.func(args)
    except (UsageError, ConfigError, FileNotFoundError, FileExistsError) as err:
        print(f"qran: error: {_one_line(str(err))}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
