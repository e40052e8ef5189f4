"""``qran reproduce``: runs every claim of Section V, then writes REPORT.md and its figures.

For each selected claim (``claims.CLAIMS``; the config ``configs/paper/<claim>.toml``) and each
dynamics, the config is loaded with the command's overrides (``env.profile``, ``env.dynamics``,
``experiment.seeds``, ``experiment.root_seed``), run through the engine group by group (timing
each group's training phase), and written by ``results.write_run`` into
``DIR/runs/<claim>[-<dynamics>]`` (``-<dynamics>`` only with ``--dynamics both``), with what
``qran reproduce`` measured in config.json's ``reproduce`` entry (docs/outputs.md). One progress
line per experiment gives its time and an overall ETA. Then ``claim_analyses.analyze`` tests
each claim and ``report.render`` writes ``DIR/REPORT.md``, ``DIR/report.json`` and
``DIR/figures/*.png``, with each claim's episode strips (``make_strips``: ``replay`` replays
evaluation episodes of the trajectory seeds with the networks the run saved, ``render`` draws
them; nothing is trained
again).

The studies beyond Section V (``studies.STUDIES``: ``configs/studies/<study>.toml``, a base
config plus a ``[study]`` table of parts; docs/studies.md) run only when ``--only`` names them
(``--only studies``: all): each part into ``DIR/runs/<study>-<part>``, with the study, the part
and the reference of its departures in config.json's ``reproduce`` entry. The report then has a
section per study found under ``DIR/runs`` and "What it takes" (``studies.analyze_what_it_takes``).

The positive controls (``controls.CONTROLS``: ``configs/controls/<id>.toml``, study files on
gymnax tasks; docs/controls.md) run likewise when ``--only`` names them (``--only controls``:
all), each part into ``DIR/runs/<control>-<part>``, without the docking options (``--profile``,
``--dynamics``); the report's "Does the learner learn?" analyses them
(``controls.analyze_control``).

JAX's persistent compilation cache is on by default (``jax_compilation_cache_dir``, in
``$QRAN_COMPILE_CACHE`` or ``$XDG_CACHE_HOME/qran_jax/jax-cache``, else
``~/.cache/qran_jax/jax-cache``), so a second reproduction (or ``qran run`` after it, in the same
process) skips the XLA compilations of the first. ``--compile-cache DIR`` moves it and
``--no-compile-cache`` turns it off.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

from qran_jax.reproduce_plan import (
    CONFIG_DIR,
    HEADROOM_STUDIES,
    Experiment,
    ReproduceError,
    check_profile,
    ladder_spec,
    learner_claims,
    parse_claims,
    parse_controls,
    parse_ladder,
    parse_studies,
    plan,
    plan_controls,
    plan_ladder,
    plan_studies,
    reference_of,
)
from qran_jax.reproduce_report import (
    Beside,
    earlier_report,
    fmt_s,
    part_clock,
    study_runs,
    write_atomic,
    write_report,
)
from qran_jax.run import compile_cache
from qran_jax.run import results as results_mod
from qran_jax.study import basis_cost, switching_line
from qran_jax.study import ladder as ladder_mod
from qran_jax.study import provenance as provenance_mod
from qran_jax.viz.report_figures import (
    make_strips,
)

# What ``qran reproduce``'s callers and tests name here: the planning and the report live in
# ``reproduce_plan`` and ``reproduce_report`` (one concern a module).
__all__ = ["CONFIG_DIR", "Experiment", "ReproduceError",
           "earlier_report", "ladder_spec", "main", "make_strips", "output_name",
           "parse_claims", "parse_controls", "parse_studies", "plan", "plan_controls",
           "plan_studies", "reference_of", "run_headroom", "run_learners", "run_line",
           "study_runs"]


class Finished(NamedTuple):
    """A compile group an earlier experiment of the process trained and evaluated."""

    result: Any  # engine.GroupResult
    trajectory_seeds: int  # kept per condition
    controllers: tuple[str, ...]  # evaluated
    timing: dict[str, Any]  # its entry of the run's "groups"
    run: str  # the experiment's name


# What ``engine.Program.reuse`` cuts to the asking experiment: not part of a condition's key.
CUT_FIELDS = ("name", "controllers", "trajectory_seeds")


def condition_keys(config: Any) -> list[str]:
    """Per condition of ``config``, the hash of everything that decides its training and
    evaluation: its resolved config less ``CUT_FIELDS`` of the experiment section."""
    from qran_jax.run import config as cfg_mod

    keys = []
    for _, cfg in cfg_mod.conditions(config):
        d = cfg.to_dict()
        d["experiment"] = {k: v for k, v in d["experiment"].items() if k not in CUT_FIELDS}
        keys.append(provenance_mod.config_hash(d))
    return keys


def finished_group(finished: dict[tuple[str, ...], Finished], key: tuple[str, ...],
                   exp: Any) -> Finished | None:
    """The finished group of the conditions ``key`` if it evaluated every controller of the
    experiment config ``exp`` and kept at least its trajectory seeds, else None."""
    done = finished.get(key)
    if done is None or not set(exp.controllers) <= set(done.controllers):
        return None
    return done if exp.kept_seeds <= done.trajectory_seeds else None


def run_experiment(exp: Experiment, verbose: bool = False,
                   finished: dict[tuple[str, ...], Finished] | None = None):
    """``_run_experiment`` inside the program's precision (``Program.run`` does the same)."""

    from qran_jax.run import engine

    program = engine.build(exp.config)
    with getattr(program, "precision", contextlib.nullcontext)():
        return _run_experiment(program, exp, verbose, finished)


def _run_experiment(program, exp: Experiment, verbose: bool = False,
                    finished: dict[tuple[str, ...], Finished] | None = None):
    """Runs one experiment group by group, timing each group's training phase.

    A group whose conditions an earlier experiment of the process ran (``finished``, which
    gets this experiment's groups) is cut from that run (``engine.Program.reuse``): the same
    training and evaluation, to the bit. Its timing entry is that run's, with ``reused_from``.

    Returns:
      (engine.Results, timing): ``timing`` has ``wall_s``, ``compile_s`` (compiling programs or
      loading them from the persistent cache) and ``programs_compiled``, and per compile group
      ``conditions`` (indices), ``train_s`` (training phase, compilation included),
      ``agent_steps``, ``chunk_s`` (each compiled chunk after the first, less what compiled
      during it: a growing buffer compiles the chunk of its next size mid-training) and
      ``steady_s_per_step`` (their sum over the agent steps they ran).
    """
    from qran_jax.run import compile_cache, engine

    ex = program.experiment
    finished = {} if finished is None else finished
    keys = condition_keys(exp.config)
    bar = engine.Progress(exp.name, program.n_agents * ex.train_episodes) if verbose else None
    start = time.perf_counter()
    per_cond: dict[int, tuple] = {}
    groups = []
    done_before = steps_before = 0
    with compile_cache.CompileClock() as clock:
        for group in program.groups:
            key = tuple(keys[i] for i in group.indices)
            done = finished_group(finished, key, ex)
            if done is not None:
                res = program.reuse(group, done.result, done.trajectory_seeds)
                groups.append({**done.timing, "conditions": list(group.indices),
                               "reused_from": done.run})
            else:
                res, timing = _run_group(program, group, clock, bar, done_before, steps_before)
                groups.append(timing)
                finished[key] = Finished(res, ex.kept_seeds,
                                         tuple(ex.controllers), timing, exp.name)
            done_before += len(group.indices) * ex.seeds * ex.train_episodes
            steps_before += int(res.log.steps.sum())
            per_cond.update(engine.split_group(res, group, ex))  # the assembly Program.run uses
    results = engine.assemble(per_cond, program.labels, ex.controllers, program.traj_fields)
    return results, {"wall_s": time.perf_counter() - start, "groups": groups,
                     "compile_s": clock.seconds, "programs_compiled": clock.programs}


def _run_group(program: Any, group: Any, clock: Any, bar: Any, done_before: int,
               steps_before: int) -> tuple[Any, dict[str, Any]]:
    """Trains, evaluates and probes one group (``Program.run_group``): its
    ``engine.GroupResult`` and its entry of the run's "groups" timing."""
    marks: list[tuple[float, int, float]] = []

    def progress(eps, steps):
        marks.append((time.perf_counter(), steps, clock.seconds))
        if bar is not None:
            bar.update(done_before + eps, steps_before + steps)

    t0 = time.perf_counter()
    res = program.run_group(group, progress)
    chunk_s = [(b[0] - a[0]) - (b[2] - a[2]) for a, b in zip(marks, marks[1:], strict=False)]
    steady_steps = marks[-1][1] - marks[0][1] if len(marks) > 1 else 0
    return res, {
        "conditions": list(group.indices),
        "train_s": (marks[-1][0] - t0) if marks else 0.0,
        "agent_steps": int(marks[-1][1]) if marks else 0,
        "chunk_s": chunk_s,
        "steady_s_per_step": (sum(chunk_s) / steady_steps) if steady_steps else float("nan"),
        "group_s": time.perf_counter() - t0,
    }


def _versions() -> dict[str, str]:
    import jax

    return {**{k: v or "-" for k, v in provenance_mod.package_versions().items()},
            "backend": jax.default_backend(), "devices": str(jax.device_count())}


CLEAR_EVERY = 8  # experiments between two clears of JAX's in-memory caches on the CPU
def kept_run(exp: Experiment, runs_dir: Path) -> bool:
    """Whether ``runs_dir`` holds a finished run of exactly ``exp``'s config (``--keep``)."""
    path = runs_dir / exp.name
    if not all((path / f).is_file() for f in ("summary.json", "metrics.npz", "config.json")):
        return False
    meta = json.loads((path / "config.json").read_text()).get("reproduce") or {}  # as RunData.meta
    return meta.get("config_hash") == provenance_mod.config_hash(exp.config.to_dict())


def run_all(experiments: Sequence[Experiment], runs_dir: Path, profile_label: str,
            verbose: bool = False, stream=None, keep: bool = False
            ) -> list[tuple[Experiment, str]]:
    """Runs and writes every experiment, one progress line each; returns (experiment, line) of
    every condition whose Q-values went non-finite on some seed. ``keep`` leaves the
    experiments whose run of the same config is already in ``runs_dir`` as they are. Progress
    lines go to ``stream`` (None: ``sys.stderr`` at the call)."""
    import jax

    stream = stream or sys.stderr
    device = provenance_mod.device_info()
    source = provenance_mod.source_info()
    total = sum(e.cost for e in experiments)
    done = kept = 0.0
    start = time.perf_counter()
    diverged = []
    finished: dict[tuple[str, ...], Finished] = {}  # groups the experiments share
    for i, exp in enumerate(experiments, 1):
        if keep and kept_run(exp, runs_dir):
            print(f"[{i}/{len(experiments)}] {exp.name} ({exp.dynamics}): kept, "
                  f"{runs_dir / exp.name} has its run of the same config", file=stream, flush=True)
            done += exp.cost
            kept += exp.cost
            continue
        res, timing = run_experiment(exp, verbose, finished)
        if exp.study is None and exp.claim == "basis":  # what Section III claims: the basis alone
            timing["basis_cost"] = basis_cost.measure(exp.config.ran, exp.config.experiment.seeds)
        if jax.default_backend() == "cpu" and i % CLEAR_EVERY == 0:
            # XLA:CPU's JIT code of every compiled program stays mapped while the program is
            # cached: a 31-part study in one process died at part 29 ("LLVM compilation error:
            # Cannot allocate memory", then a segfault) with vm.max_map_count at 65530. The
            # persistent compilation cache brings back any program needed again; between
            # clears, experiments of the same shapes share their programs (the claims do).
            jax.clear_caches()
        cfg = exp.config.to_dict()
        meta = {
            "claim": exp.claim, "dynamics": exp.dynamics, "run": exp.name,
            "profile": exp.config.env_profile, "profile_requested": profile_label,
            "config_hash": provenance_mod.config_hash(cfg), "seeds": exp.config.experiment.seeds,
            "root_seed": exp.config.experiment.root_seed,
            "eval_poses": exp.config.experiment.eval_poses, "overrides": exp.overrides,
            "device_kind": device["device_kind"], "xla_flags": device["xla_flags"],
            "source": source, **timing, **(exp.study or {}),
        }
        if jax.process_index() == 0:  # every host computed the gathered results; one writes
            summary = results_mod.write_run(runs_dir / exp.name, cfg, res, force=True,
                                            extra={"versions": _versions(), "reproduce": meta})
        else:
            summary = results_mod.summarize(res)
        bad = [(c["condition"], c["train"].get("diverged_fraction") or 0.0) for c in summary]
        bad = [f"{exp.name} condition {c}: {100 * f:.0f}% of seeds" for c, f in bad if f > 0]
        diverged += [(exp, line) for line in bad]
        done += exp.cost
        elapsed = time.perf_counter() - start
        ran = done - kept
        eta = elapsed * (total - done) / ran if ran else float("nan")
        train_s = sum(g["train_s"] for g in timing["groups"] if "reused_from" not in g)
        reused = sorted({g["reused_from"] for g in timing["groups"] if "reused_from" in g})
        n_cond = len(summary)
        print(f"[{i}/{len(experiments)}] {exp.name} ({exp.dynamics}): "
              f"{exp.config.experiment.seeds} seeds x {n_cond} condition"
              f"{'s' if n_cond > 1 else ''} in {fmt_s(timing['wall_s'])} (training "
              f"{fmt_s(train_s)}; compiling {fmt_s(timing['compile_s'])}"
              f"{'; conditions taken from ' + ', '.join(reused) if reused else ''}) | elapsed "
              f"{fmt_s(elapsed)} | ETA {fmt_s(eta)}",
              file=stream, flush=True)
    return diverged


HEADROOM_PERIODS = (1, 10)
# The claims whose start distance and prior the headroom table covers, on both profiles.
HEADROOM_CLAIMS = ("online-2m", "layered-4m")


HEADROOM_PROFILES = ("plain", "paper")
def headroom_targets(experiments: Sequence[Experiment], config_dir: Path = CONFIG_DIR
                     ) -> list[tuple[str, Any]]:
    """(label, config) of every rollout improvement to run: each of ``HEADROOM_CLAIMS`` among
    the experiments on each of ``HEADROOM_PROFILES`` (its config with that profile), and the
    base of each ``HEADROOM_STUDIES`` study that runs (labelled by its id)."""
    from qran_jax.run import config as cfg_mod

    out = []
    for e in experiments:
        if e.study is None and e.claim in HEADROOM_CLAIMS:
            base = [o for o in e.overrides if not o.startswith("env.profile=")]
            for profile in HEADROOM_PROFILES:
                cfg = cfg_mod.load(Path(config_dir) / f"{e.claim}.toml",
                                   [*base, f"env.profile={profile}"])
                out.append((f"{e.name}-{profile}", cfg))
        elif e.study and e.study["study"] in HEADROOM_STUDIES and e.study["part"] == "faithful":
            out.append((e.study["study"], e.config))
    return out


def run_headroom(targets: Sequence[tuple[str, Any]], runs_dir: Path, poses: int,
                 stream=sys.stderr) -> None:
    """The rollout improvement over the behaviour policy (``study.headroom``) of each target,
    for each of ``HEADROOM_PERIODS``: ``runs_dir/headroom-<label>-h<H>/improve.json``."""
    import jax

    from qran_jax.study import headroom

    for (label, cfg), h in ((t, h) for t in targets for h in HEADROOM_PERIODS):
        t0 = time.perf_counter()
        improved, behaviour = jax.block_until_ready(headroom.headroom(
            cfg.env, cfg.controller, cfg.qlearning.actions, cfg.qlearning.gamma,
            jax.random.key(cfg.experiment.root_seed), poses, period=h))
        summary = headroom.summarize(improved, behaviour)
        name = f"headroom-{label}-h{h}"
        doc = {"run": name, "label": label, "decision_period": h, "poses": poses,
               "profile": cfg.env_profile, "start_distance_m": cfg.env.start_distance_m,
               **summary, "wall_s": time.perf_counter() - t0, "config": cfg.to_dict()}
        (runs_dir / name).mkdir(parents=True, exist_ok=True)
        write_atomic(runs_dir / name / "improve.json", json.dumps(doc, indent=2, default=float))
        print(f"[headroom {label}, H = {h}] {poses} poses: improved "
              f"{summary['improved']['rate']['rate']:.3f} in "
              f"{summary['improved']['steps']['mean']:.0f} steps, behaviour "
              f"{summary['base']['rate']['rate']:.3f} in {summary['base']['steps']['mean']:.0f}"
              f" ({fmt_s(doc['wall_s'])})", file=stream, flush=True)


LINE_CLAIM = "online-2m"  # the claim whose config the switching-line probes take
LINE_STATES = 9  # states recorded per episode of the switching-line probes
def run_line(experiments: Sequence[Experiment], runs_dir: Path, trajectories: int,
             config_dir: Path = CONFIG_DIR) -> None:
    """The switching-line probes (``study.switching_line``) of ``LINE_CLAIM``'s config on every
    profile and sensing, if the claim is among the experiments."""
    from qran_jax.run import config as cfg_mod

    for e in experiments:
        if e.study is None and e.claim == LINE_CLAIM:
            base = [o for o in e.overrides if not o.startswith(("env.profile=", "env.sensing="))]
            def config_of(profile: str, sensing: str, e: Experiment = e, base=base) -> Any:
                return cfg_mod.load(Path(config_dir) / f"{e.claim}.toml",
                                    [*base, f"env.profile={profile}", f"env.sensing={sensing}"])

            switching_line.run(e.name, config_of, runs_dir, trajectories, LINE_STATES)


def run_learners(experiments: Sequence[Experiment], runs_dir: Path, spec: Any) -> None:
    """The ladder file's (``spec``'s) ``in_claims`` cells on each of ``learner_claims()``'s
    configs (its seeds, root seed and shared poses): ``runs_dir/learner-<run>-<cell>/
    ladder.json``."""
    for e in experiments:
        if e.study is None and e.claim in learner_claims() and spec.in_claims:
            cfg = e.config
            ladder_mod.run(ladder_mod.claim_spec(spec, cfg.experiment.eval_poses), cfg,
                           runs_dir, cfg.experiment.seeds, prefix=f"learner-{e.name}-")


def command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this report (hidden test options included)."""
    parts = ["qran", "reproduce"]
    if args.seeds is not None:
        parts += ["--seeds", str(args.seeds)]
    parts += ["--dynamics", args.dynamics]
    if args.profile is not None:
        parts += ["--profile", args.profile]
    if args.root_seed is not None:
        parts += ["--root-seed", str(args.root_seed)]
    if args.only:
        parts += ["--only", args.only]
    if getattr(args, "ladder_cells", None):
        parts += ["--ladder-cells", args.ladder_cells]
    for item in args.set or []:
        parts += ["--set", item]
    parts += ["--out", output_name(Path(args.out))]
    return " ".join(parts)


def output_name(out: Path) -> str:
    """``out`` as a reader of the report would name it: relative to the repository (or the
    working directory) where it lies inside, else its name alone, never a host's path."""
    resolved = out.resolve()
    for base in (provenance_mod.PACKAGE_DIR.parent, Path.cwd().resolve()):
        if resolved.is_relative_to(base) and resolved != base:
            return resolved.relative_to(base).as_posix()
    return out.name or str(out)


def main(args: argparse.Namespace) -> int:
    """``qran reproduce`` (arguments in ``cli._parser``). Returns the exit status.

    Raises:
      ReproduceError, ConfigError, FileExistsError: bad input (before anything runs).
    """
    start = time.perf_counter()
    claims = parse_claims(args.only)
    studies = parse_studies(args.only)
    controls = parse_controls(args.only)
    check_profile(args.profile)
    if args.seeds is not None and args.seeds < 1:
        raise ReproduceError(f"--seeds {args.seeds}: must be at least 1")
    for flag, n in (("--headroom-poses", args.headroom_poses),
                    ("--line-trajectories", args.line_trajectories)):
        if n < 0:
            raise ReproduceError(f"{flag} {n}: must be at least 0 (0: none)")
    out = Path(args.out)
    config_dir = Path(args.config_dir) if args.config_dir else CONFIG_DIR
    experiments = plan(claims, args.dynamics, args.profile, args.seeds, args.root_seed,
                       args.set or [], config_dir)
    experiments += plan_studies(studies, args.dynamics, args.profile, args.seeds,
                                args.root_seed, args.set or [], config_dir)
    experiments += plan_controls(controls, args.seeds, args.root_seed, args.set or [])
    ladder = (plan_ladder(args.profile, args.root_seed, args.set or [], args.ladder_cells,
                          config_dir) if parse_ladder(args.only) else None)
    learners = ladder_spec() if args.learners and not args.report_only else None
    if args.ladder_cells is not None and ladder is None:
        raise ReproduceError("--ladder-cells: only with --only ladder")
    runs_made_by, kept = None, {}
    if args.report_only:
        if not (out / "runs").is_dir():
            raise ReproduceError(f"--report-only: {out / 'runs'} not found")
        runs_made_by, kept = earlier_report(out)
    elif out.exists() and not (args.force or args.keep):
        raise FileExistsError(f"output directory {out} exists; pass --force to rerun into it")
    cache = None if args.report_only else compile_cache.from_args(args)
    import jax

    profile_label = args.profile or "as in configs/paper (paper)"
    diverged: list[tuple[Experiment, str]] = []
    beside: Beside | None = None
    parts: dict[str, dict[str, float]] = {}
    if not args.report_only:
        print(f"qran reproduce: {len(experiments)} experiment{'s' if len(experiments) != 1 else ''} "
              f"({', '.join(e.name for e in experiments)}) on {jax.devices()[0].device_kind}, "
              f"compilation cache {cache or 'off'}", file=sys.stderr, flush=True)
        with part_clock("claims", parts):
            diverged = run_all(experiments, out / "runs", profile_label, args.verbose,
                               keep=args.keep)
        if claims and jax.process_index() == 0:
            beside = Beside(out, args.dynamics, parts)
            beside.start()
        if args.headroom_poses > 0:
            with part_clock("headroom", parts):
                run_headroom(headroom_targets(experiments, config_dir), out / "runs",
                             args.headroom_poses)
        if args.line_trajectories > 0:
            with part_clock("switching-line probes", parts):
                run_line(experiments, out / "runs", args.line_trajectories, config_dir)
        if learners is not None:
            with part_clock("learners beside the claims", parts):
                run_learners(experiments, out / "runs", learners)
        if ladder is not None:
            (out / "runs").mkdir(parents=True, exist_ok=True)
            with part_clock("ladder", parts):
                ladder_mod.run(*ladder, out / "runs", args.seeds or ladder_mod.SEEDS)
    if jax.process_index() != 0:
        return 0
    drawn = beside.result() if beside else None
    provenance = {
        "source": provenance_mod.source_info(),
        "versions": provenance_mod.package_versions(), "device": provenance_mod.device_info(),
        "wall_s": time.perf_counter() - start, "compile_cache": "used" if cache else None,
        "profile": args.profile or "paper (configs/paper)", "dynamics": args.dynamics,
        "claims": claims, "studies": studies, "controls": controls,
        "ladder": ladder is not None, "parts": parts,
    }
    if args.report_only:
        provenance["report_only"] = True
        provenance["runs_made_by"] = runs_made_by
    t_report = time.perf_counter()
    path, n_fig = write_report(out, [*claims, *studies, *controls,
                                     *([ladder_mod.LADDER_ID] if ladder else [])],
                               args.dynamics, provenance, command_line(args), drawn, kept)
    now = time.perf_counter()
    print(f"wrote {path}, {out / 'report.json'} and {n_fig} figures in {out / 'figures'} "
          f"({fmt_s(now - start)}; the report {fmt_s(now - t_report)})")
    return _divergence_status(diverged, out, args.strict)


def _divergence_status(diverged: Sequence[tuple[Experiment, str]], out: Path,
                       strict: bool) -> int:
    """The exit status after the report: 3 if a claim's run diverged (as ``qran run``), or a
    study or control part's and ``--strict``; else 0, with a warning naming the parts."""
    claims = [line for e, line in diverged if e.study is None]
    parts = [line for e, line in diverged if e.study is not None]
    if parts:
        word = "error" if strict else "warning"
        print(f"qran: {word}: Q-values became non-finite in study parts ({'; '.join(parts)}); "
              f"the report's health column shows it (non-finite Q), the results are in "
              f"{out / 'runs'}", file=sys.stderr)
    if claims:
        print(f"qran: error: Q-values became non-finite during training ({'; '.join(claims)});"
              f" the results are in {out / 'runs'}", file=sys.stderr)
    return 3 if claims or (parts and strict) else 0
