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
import dataclasses
import json
import os
import re
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

from qran_jax.run import compile_cache
from qran_jax.run import results as results_mod
from qran_jax.study import basis_cost, claim_analyses, report, switching_line, verdicts
from qran_jax.study import claims as claims_mod
from qran_jax.study import controls as controls_mod
from qran_jax.study import ladder as ladder_mod
from qran_jax.study import provenance as provenance_mod
from qran_jax.study import studies as studies_mod
from qran_jax.viz.report_figures import (
    KeptStrips,
    control_figures,
    kept_strips,
    ladder_figure,
    line_figures,
    make_figures,
    make_strips,
    study_figure,
)

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs" / "paper"
STUDY_DIR = Path(__file__).resolve().parents[1] / "configs" / "studies"
CONTROL_DIR = Path(__file__).resolve().parents[1] / "configs" / "controls"
LADDER_FILE = STUDY_DIR / "ladder.toml"
STUDIES_ALIAS = "studies"  # --only studies: every study of studies.STUDY_IDS
PART_NAME = re.compile(r"^[a-z0-9][a-z0-9-]*$")
PART_KEYS = ("name", "about", "set", "sweep")
DYNAMICS = ("kinematic", "mjx", "both")
MJX_COST = 3.0  # relative cost of an MJX step against a kinematic one (ETA only)
EVAL_COST = 0.5  # relative cost of an evaluation step against a training step (ETA only)


class ReproduceError(ValueError):
    """Bad input to ``qran reproduce``: one line, exit status 2."""


def _selection(only: str | None) -> list[str]:
    """The names ``--only`` lists, each checked against the claims and the studies."""
    names = [n.strip() for n in only.split(",")]
    allowed = (*claims_mod.CLAIM_IDS, *studies_mod.STUDY_IDS, STUDIES_ALIAS,
               *controls_mod.CONTROL_IDS, controls_mod.CONTROLS_ALIAS, ladder_mod.LADDER_ID)
    bad = [n for n in names if n not in allowed]
    if bad:
        shown = ", ".join(map(repr, bad))
        raise ReproduceError(f"--only {only!r}: unknown claim {shown}; allowed: "
                             f"{', '.join(claims_mod.CLAIM_IDS)}; studies: "
                             f"{', '.join(studies_mod.STUDY_IDS)} or {STUDIES_ALIAS} (all of "
                             f"them); controls: {', '.join(controls_mod.CONTROL_IDS)} or "
                             f"{controls_mod.CONTROLS_ALIAS} (all of them); the learnability "
                             f"ladder: {ladder_mod.LADDER_ID}")
    return names


def parse_claims(only: str | None) -> list[str]:
    """The claims ``--only`` selects (all by default), in ``claims.CLAIMS`` order.

    Raises:
      ReproduceError: an unknown or empty claim name.
    """
    if only is None:
        return list(claims_mod.CLAIM_IDS)
    names = _selection(only)
    return [c for c in claims_mod.CLAIM_IDS if c in names]


def parse_studies(only: str | None) -> list[str]:
    """The studies ``--only`` selects (none by default; ``studies`` is all of them), in
    ``studies.STUDY_IDS`` order.

    Raises:
      ReproduceError: an unknown or empty name.
    """
    if only is None:
        return []
    names = _selection(only)
    return [s for s in studies_mod.STUDY_IDS if s in names or STUDIES_ALIAS in names]


def parse_controls(only: str | None) -> list[str]:
    """The positive controls ``--only`` selects (none by default; ``controls`` is all of them),
    in ``controls.CONTROL_IDS`` order.

    Raises:
      ReproduceError: an unknown or empty name.
    """
    if only is None:
        return []
    names = _selection(only)
    return [c for c in controls_mod.CONTROL_IDS
            if c in names or controls_mod.CONTROLS_ALIAS in names]


def parse_ladder(only: str | None) -> bool:
    """Whether ``--only`` selects the learnability ladder (not run by default).

    Raises:
      ReproduceError: an unknown or empty name.
    """
    return only is not None and ladder_mod.LADDER_ID in _selection(only)


def ladder_spec() -> Any:
    """The ladder file (``LADDER_FILE``), read and checked.

    Raises:
      ReproduceError: a missing or malformed ladder file.
    """
    try:
        return ladder_mod.load_spec(LADDER_FILE)
    except ladder_mod.LadderError as err:
        raise ReproduceError(str(err)) from None


def plan_ladder(profile: str | None, root_seed: int | None, extra: Sequence[str],
                cells: str | None = None, config_dir: Path = CONFIG_DIR) -> tuple[Any, Any]:
    """The ladder file (``configs/studies/ladder.toml``; only the ``cells`` named, if given)
    and its claim's config with the command's overrides, both checked before anything runs.

    Raises:
      ReproduceError: a malformed ladder file or an unknown cell. ConfigError: a bad override.
    """
    from qran_jax.run import config as cfg_mod

    spec = ladder_spec()
    if cells is not None:
        names = [n.strip() for n in cells.split(",")]
        known = [c.name for c in spec.cells]
        bad = [n for n in names if n not in known]
        if bad:
            raise ReproduceError(f"--ladder-cells: unknown cell {bad[0]!r}; allowed: "
                                 f"{', '.join(known)}")
        spec = dataclasses.replace(spec, cells=tuple(c for c in spec.cells if c.name in names))
    path = Path(config_dir) / f"{spec.config}.toml"
    if not path.is_file():
        raise ReproduceError(f"ladder: config {spec.config!r} ({path}) not found; allowed: "
                             f"{', '.join(claims_mod.CLAIM_IDS)}")
    return spec, cfg_mod.load(path, command_overrides(None, profile, None, root_seed, extra))


def check_profile(profile: str | None) -> None:
    """Raises ReproduceError unless ``profile`` (if given) is a simulation profile."""
    from qran_jax.tasks.docking.profiles import PROFILES

    if profile is not None and profile not in PROFILES:
        raise ReproduceError(f"--profile {profile!r} is not a simulation profile; allowed: "
                             f"{', '.join(PROFILES)}")


def dynamics_list(dynamics: str) -> list[str]:
    return ["kinematic", "mjx"] if dynamics == "both" else [dynamics]


def run_name(claim: str, dynamics: str, both: bool) -> str:
    """The run directory's name under DIR/runs."""
    return f"{claim}-{dynamics}" if both else claim


@dataclasses.dataclass
class Experiment:
    """One claim on one dynamics: its resolved config and where it goes."""

    claim: str
    dynamics: str
    name: str
    config: Any  # config.Config
    overrides: list[str]
    study: dict[str, Any] | None = None  # a study part: study, part, index, about, reference

    @property
    def cost(self) -> float:
        """A relative cost for the ETA: agents x (training + evaluation episodes) x distance."""
        from qran_jax.run import config as cfg_mod

        exp, env = self.config.experiment, self.config.env
        n_cond = len(cfg_mod.conditions(self.config))
        per_agent = exp.train_episodes + EVAL_COST * exp.eval_poses * len(exp.controllers)
        # docking: episodes grow with the start distance; another task: with its time limit
        length = getattr(env, "start_distance_m", env.t_max / 500)
        return (n_cond * exp.seeds * per_agent * length
                * (MJX_COST if getattr(env, "dynamics", "") == "mjx" else 1.0))


def command_overrides(dynamics: str | None, profile: str | None, seeds: int | None,
                      root_seed: int | None, extra: Sequence[str]) -> list[str]:
    """The ``--set`` overrides that the command's options put on every config it runs (no
    dynamics where it is None: a positive control's task has none)."""
    overrides = [f"env.dynamics={dynamics}"] if dynamics is not None else []
    if profile is not None:
        overrides.append(f"env.profile={profile}")
    if seeds is not None:
        overrides.append(f"experiment.seeds={seeds}")
    if root_seed is not None:
        overrides.append(f"experiment.root_seed={root_seed}")
    return overrides + list(extra)


def plan(claims: Sequence[str], dynamics: str, profile: str | None, seeds: int | None,
         root_seed: int | None, extra: Sequence[str] = (), config_dir: Path = CONFIG_DIR
         ) -> list[Experiment]:
    """Every experiment to run, configs loaded and validated before anything runs.

    Raises:
      ConfigError: a config or an override is invalid.
    """
    from qran_jax.run import config as cfg_mod

    both = dynamics == "both"
    out = []
    for claim in claims:
        for dyn in dynamics_list(dynamics):
            overrides = command_overrides(dyn, profile, seeds, root_seed, extra)
            path = Path(config_dir) / f"{claim}.toml"
            out.append(Experiment(claim, dyn, run_name(claim, dyn, both),
                                  cfg_mod.load(path, overrides), overrides))
    return out


def study_file(study: str, config_dir: Path = CONFIG_DIR) -> Path:
    """A study's file: ``<study>.toml`` in ``config_dir`` if there, else in ``STUDY_DIR``."""
    own = Path(config_dir) / f"{study}.toml"
    return own if own.is_file() else STUDY_DIR / f"{study}.toml"


def read_study(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """A study file: (the base config's raw TOML, the ``[study]`` table), checked.

    The ``[study]`` table has ``title`` and ``parts``, each with ``name`` (lowercase, digits,
    dashes; unique), ``about``, ``set`` ("section.key" = value) and ``sweep`` ("section.field" =
    [values]).

    Raises:
      ConfigError: the file or its ``[study]`` table is malformed.
    """
    from qran_jax.run import config as cfg_mod

    raw = dict(cfg_mod.read(path))
    study = raw.pop("study", None)
    where = f"{path.name}: [study]"
    if not isinstance(study, dict) or not isinstance(study.get("parts"), list) \
            or not study["parts"]:
        raise cfg_mod.ConfigError(f"{where} must be a table with a non-empty list of parts")
    seen = set()
    for part in study["parts"]:
        if not isinstance(part, dict):
            raise cfg_mod.ConfigError(f"{where} parts: each part must be a table")
        name = part.get("name")
        if not isinstance(name, str) or not PART_NAME.match(name) or name in seen:
            raise cfg_mod.ConfigError(f"{where} part name {name!r}: expected a unique name of "
                                      "lowercase letters, digits and dashes")
        seen.add(name)
        extra = [k for k in part if k not in PART_KEYS]
        if extra:
            raise cfg_mod.ConfigError(f"{where} part {name!r}: unknown key {extra[0]!r}; "
                                      f"allowed: {', '.join(PART_KEYS)}")
        for key in ("set", "sweep"):
            if not isinstance(part.get(key, {}), dict):
                raise cfg_mod.ConfigError(f"{where} part {name!r}: {key} must be a table")
        for key in part.get("set", {}):
            section, _, field = key.partition(".")
            if section == "sweep" or not field:
                raise cfg_mod.ConfigError(f"{where} part {name!r}: set key {key!r}: expected "
                                          "section.key (sweeps go in the part's sweep table)")
    return raw, study


def part_raw(base: dict[str, Any], study: str, part: dict[str, Any]) -> dict[str, Any]:
    """A part's raw config: the study's base with the part's ``set`` and ``sweep`` applied."""
    import copy

    raw = copy.deepcopy(base)
    for key, value in part.get("set", {}).items():
        section, _, field = key.partition(".")
        table = raw.setdefault(section, {})
        if isinstance(table, dict):  # else config.from_dict names the bad section
            table[field] = value
    if part.get("sweep"):
        raw["sweep"] = {**(raw.get("sweep") or {}), **part["sweep"]}
    raw.setdefault("experiment", {})["name"] = f"{study}-{part['name']}"
    return raw


REFERENCE_SECTIONS = ("env", "ran", "qlearning", "controller", "supervised", "supervised_ran")


def reference_of(config_dict: dict[str, Any]) -> dict[str, Any]:
    """What a study cell's departures are counted against (``studies.departures``): the sections
    that define the learner and the task, and the training length."""
    ref = {name: config_dict[name] for name in REFERENCE_SECTIONS}
    ref["experiment"] = {k: config_dict["experiment"][k] for k in studies_mod.REFERENCE_EXPERIMENT}
    return ref


def plan_studies(studies: Sequence[str], dynamics: str, profile: str | None, seeds: int | None,
                 root_seed: int | None, extra: Sequence[str] = (),
                 config_dir: Path = CONFIG_DIR) -> list[Experiment]:
    """Every part of every study (``configs/studies/<study>.toml``), loaded and validated.

    Each part is the study's base config with the part's ``set`` and ``sweep`` applied, then the
    command's overrides (as for the claims). The reference of its departures is the base with
    the command's overrides (the faithful cell).

    Raises:
      ConfigError: a study file, a part or an override is invalid.
    """
    both = dynamics == "both"
    out = []
    for study in studies:
        for dyn in dynamics_list(dynamics):
            out += plan_parts(study, study_file(study, config_dir),
                              command_overrides(dyn, profile, seeds, root_seed, extra),
                              dyn, lambda part, s=study, d=dyn: run_name(f"{s}-{part}", d, both))
    return out


def plan_controls(controls: Sequence[str], seeds: int | None, root_seed: int | None,
                  extra: Sequence[str] = ()) -> list[Experiment]:
    """Every part of every positive control (``configs/controls/<id>.toml``), as
    ``plan_studies`` but with the seed options alone (a gymnax task has no profile or dynamics).

    Raises:
      ConfigError: a control file, a part or an override is invalid.
    """
    overrides = command_overrides(None, None, seeds, root_seed, extra)
    return [e for c in controls for e in plan_parts(
        c, CONTROL_DIR / f"{c}.toml", overrides, "", lambda part, c=c: f"{c}-{part}")]


def plan_parts(study: str, path: Path, overrides: list[str], dyn: str,
               name_of) -> list[Experiment]:
    """The parts of one study file under ``overrides``, each an ``Experiment`` named
    ``name_of(part)``, with the study, part and reference in its ``study`` entry."""
    from qran_jax.run import config as cfg_mod

    base, table = read_study(path)
    ref_raw = {k: v for k, v in base.items() if k != "sweep"}
    reference = reference_of(cfg_mod.from_dict(cfg_mod.apply_overrides(ref_raw, overrides))
                             .to_dict())
    out = []
    for i, part in enumerate(table["parts"]):
        raw = part_raw(base, study, part)
        try:
            cfg = cfg_mod.from_dict(cfg_mod.apply_overrides(raw, overrides))
        except cfg_mod.ConfigError as err:
            raise cfg_mod.ConfigError(f"{study}.toml part {part['name']!r}: {err}") from None
        out.append(Experiment(study, dyn or "-", name_of(part["name"]), cfg, overrides, study={
            "study": study, "part": part["name"], "part_index": i,
            "about": part.get("about", ""), "title": table.get("title", study),
            "reference": reference}))
    return out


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
    import contextlib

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


def _fmt_s(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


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
              f"{'s' if n_cond > 1 else ''} in {_fmt_s(timing['wall_s'])} (training "
              f"{_fmt_s(train_s)}; compiling {_fmt_s(timing['compile_s'])}"
              f"{'; conditions taken from ' + ', '.join(reused) if reused else ''}) | elapsed "
              f"{_fmt_s(elapsed)} | ETA {_fmt_s(eta)}",
              file=stream, flush=True)
    return diverged


def _run_meta(run: results_mod.RunData, claim: str, dyn: str) -> dict[str, Any]:
    from qran_jax.run import config as cfg_mod

    m = run.meta
    return {
        "run": run.name, "claim": claim, "dynamics": m.get("dynamics", dyn),
        "profile": m.get("profile", (run.config.get("env") or {}).get("profile")),
        "config_hash": m.get("config_hash") or provenance_mod.config_hash(
            {k: v for k, v in run.config.items() if k not in cfg_mod.IGNORED_TABLES}),
        "seeds": run.seeds, "root_seed": int(run.experiment.get("root_seed", 0)),
        "eval_poses": run.experiment.get("eval_poses"), "wall_s": m.get("wall_s"),
        "compile_s": m.get("compile_s"), "device_kind": m.get("device_kind", "?"),
        "jaxlib": (run.config.get("versions") or {}).get("jaxlib"), "source": m.get("source"),
        "groups": m.get("groups", []),
    }


def study_runs(runs_dir: Path, ids: Sequence[str] = studies_mod.STUDY_IDS
               ) -> dict[tuple[str, str], list[results_mod.RunData]]:
    """The runs under ``runs_dir`` of the studies (or controls) ``ids`` (config.json's
    ``reproduce.study``), by (study, dynamics), each list in part order."""
    found: dict[tuple[str, str], list[tuple[int, results_mod.RunData]]] = {}
    if not runs_dir.is_dir():
        return {}
    for path in sorted(runs_dir.iterdir()):
        if not (path / "metrics.npz").is_file() or not (path / "config.json").is_file():
            continue
        meta = json.loads((path / "config.json").read_text()).get("reproduce") or {}
        if meta.get("study") not in ids:
            continue
        run = results_mod.load_run(path)
        key = (meta["study"], meta.get("dynamics", "kinematic"))
        found.setdefault(key, []).append((int(meta.get("part_index", 0)), run))
    return {k: [r for _, r in sorted(v, key=lambda p: p[0])] for k, v in found.items()}


HEADROOM_STUDY = "action-gap"  # the study whose report rows include the rollout improvement
HEADROOM_PERIODS = (1, 10)
# The claims whose start distance and prior the headroom table covers, on both profiles.
HEADROOM_CLAIMS = ("online-2m", "layered-4m")
HEADROOM_PROFILES = ("plain", "paper")


def headroom_targets(experiments: Sequence[Experiment], config_dir: Path = CONFIG_DIR
                     ) -> list[tuple[str, Any]]:
    """(label, config) of every rollout improvement to run: each of ``HEADROOM_CLAIMS`` among
    the experiments on each of ``HEADROOM_PROFILES`` (its config with that profile), and the
    ``HEADROOM_STUDY`` study's base if it runs."""
    from qran_jax.run import config as cfg_mod

    out = []
    for e in experiments:
        if e.study is None and e.claim in HEADROOM_CLAIMS:
            base = [o for o in e.overrides if not o.startswith("env.profile=")]
            for profile in HEADROOM_PROFILES:
                cfg = cfg_mod.load(Path(config_dir) / f"{e.claim}.toml",
                                   [*base, f"env.profile={profile}"])
                out.append((f"{e.name}-{profile}", cfg))
        elif e.study and e.study["study"] == HEADROOM_STUDY and e.study["part"] == "faithful":
            out.append((HEADROOM_STUDY, e.config))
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
        _write_atomic(runs_dir / name / "improve.json", json.dumps(doc, indent=2, default=float))
        print(f"[headroom {label}, H = {h}] {poses} poses: improved "
              f"{summary['improved']['rate']['rate']:.3f} in "
              f"{summary['improved']['steps']['mean']:.0f} steps, behaviour "
              f"{summary['base']['rate']['rate']:.3f} in {summary['base']['steps']['mean']:.0f}"
              f" ({_fmt_s(doc['wall_s'])})", file=stream, flush=True)


LINE_CLAIM = "online-2m"  # the claim whose config the switching-line probes take
LINE_STATES = 9  # states recorded per episode of the switching-line probes


def run_line(experiments: Sequence[Experiment], runs_dir: Path, trajectories: int,
             config_dir: Path = CONFIG_DIR) -> None:
    """The switching-line probes (``study.switching_line``) of ``LINE_CLAIM``'s config on every
    profile and sensing, if the claim is among the experiments."""
    from qran_jax.run import config as cfg_mod
    from qran_jax.study import switching_line

    for e in experiments:
        if e.study is None and e.claim == LINE_CLAIM:
            base = [o for o in e.overrides if not o.startswith(("env.profile=", "env.sensing="))]
            def config_of(profile: str, sensing: str, e: Experiment = e, base=base) -> Any:
                return cfg_mod.load(Path(config_dir) / f"{e.claim}.toml",
                                    [*base, f"env.profile={profile}", f"env.sensing={sensing}"])

            switching_line.run(e.name, config_of, runs_dir, trajectories, LINE_STATES)


def learner_claims() -> dict[str, Any]:
    """The claims beside which the ladder's ``in_claims`` learners run, with the paper's Q-RAN
    numbers their rows are judged against."""
    return {"online-2m": claims_mod.PAPER_QRAN_2M, "layered-4m": claims_mod.PAPER_QRAN_4M}


def run_learners(experiments: Sequence[Experiment], runs_dir: Path, spec: Any) -> None:
    """The ladder file's (``spec``'s) ``in_claims`` cells on each of ``learner_claims()``'s
    configs (its seeds, root seed and shared poses): ``runs_dir/learner-<run>-<cell>/
    ladder.json``."""
    for e in experiments:
        if e.study is None and e.claim in learner_claims() and spec.in_claims:
            cfg = e.config
            ladder_mod.run(ladder_mod.claim_spec(spec, cfg.experiment.eval_poses), cfg,
                           runs_dir, cfg.experiment.seeds, prefix=f"learner-{e.name}-")


def headroom_docs(runs_dir: Path, label: str | None = None) -> list[dict[str, Any]]:
    """The ``improve.json`` documents ``run_headroom`` wrote (those of ``label`` if given),
    sorted by label and decision period."""
    docs = [json.loads(p.read_text()) for p in sorted(runs_dir.glob("headroom-*/improve.json"))]
    docs = [d for d in docs if label is None or d.get("label") == label]
    return sorted(docs, key=lambda d: (d.get("label", ""), d.get("decision_period", 0)))


def claim_runs(runs_dir: Path, dyn: str, both: bool) -> dict[str, results_mod.RunData | None]:
    """Every claim's run of dynamics ``dyn`` under ``runs_dir`` (None where it has none)."""
    runs: dict[str, results_mod.RunData | None] = {}
    for claim in claims_mod.CLAIM_IDS:
        path = runs_dir / run_name(claim, dyn, both)
        runs[claim] = results_mod.load_run(path) if (path / "metrics.npz").is_file() else None
    return runs


Drawn = tuple[list[str], list[claims_mod.Strip], str]  # a claim's figures, strips, strip note


def draw_claim(claim: str, run: results_mod.RunData,
               runs: dict[str, results_mod.RunData | None], fig_dir: Path,
               kept: KeptStrips | None = None) -> Drawn:
    """A claim's figures and episode strips, drawn into ``fig_dir`` (REPORT.md's links);
    ``kept``: an earlier report's strips over the same runs (``make_strips``)."""
    figures = make_figures(claim, run, runs, fig_dir)
    return (figures, *make_strips(run, fig_dir, kept))


def draw_claims(out: Path, dynamics: str) -> dict[tuple[str, str], Drawn]:
    """``draw_claim`` of every claim run under ``out/runs``, by (dynamics, claim)."""
    drawn = {}
    for dyn in dynamics_list(dynamics):
        runs = claim_runs(out / "runs", dyn, dynamics == "both")
        for claim, run in runs.items():
            if run is not None:
                drawn[(dyn, claim)] = draw_claim(claim, run, runs, out / "figures")
    return drawn


class Beside(threading.Thread):
    """``draw_claims`` in a thread of its own, while the later parts run.

    The claims' figures and strips need only the claims' runs. Drawn in the main thread after
    every part, they kept one core busy while the other waited; beside the headroom they use
    what its two devices leave. ``result()`` waits for them and raises what the drawing
    raised; the thread's wall and compile seconds are a part of ``parts`` (``part_clock``).
    """

    NAME = "claims' figures and strips (beside the later parts)"

    def __init__(self, out: Path, dynamics: str, parts: dict[str, dict[str, float]]) -> None:
        super().__init__(daemon=True, name="draw-claims")  # an interrupt need not wait for it
        self._args, self._parts = (out, dynamics), parts
        self._drawn: dict[tuple[str, str], Drawn] = {}
        self._error: BaseException | None = None

    def run(self) -> None:
        try:
            with part_clock(self.NAME, self._parts):
                self._drawn = draw_claims(*self._args)
        except BaseException as err:  # noqa: BLE001 (re-raised in the main thread)
            self._error = err

    def result(self) -> dict[tuple[str, str], Drawn]:
        self.join()
        if self._error is not None:
            raise self._error
        return self._drawn


def write_report(out: Path, claims_run: Sequence[str], dynamics: str, provenance: dict[str, Any],
                 command: str, drawn: dict[tuple[str, str], Drawn] | None = None,
                 kept: KeptStrips | None = None) -> tuple[Path, int]:
    """Analyses every claim from the run directories under ``out/runs`` and writes REPORT.md,
    report.json and the figures; then every study run found there and "What it takes".
    ``drawn``: claims' figures and strips drawn already (``draw_claims``), by (dynamics, claim);
    ``kept``: the strips an earlier report over these runs drew (``kept_strips``).
    Returns (REPORT.md's path, the number of figures)."""
    drawn = drawn or {}
    runs_dir, fig_dir = out / "runs", out / "figures"
    both = dynamics == "both"
    results, metas, n_fig = [], [], 0
    for dyn in dynamics_list(dynamics):
        runs = claim_runs(runs_dir, dyn, both)
        for claim in claims_mod.CLAIM_IDS:
            res = claim_analyses.analyze(claim, runs, dyn)
            if res.run and claim in learner_claims():
                docs = ladder_mod.load(runs_dir, prefix=f"learner-{res.run}-")
                rows, notes = claim_analyses.learner_rows(docs, learner_claims()[claim])
                res.rows += rows
                res.notes += notes
                if docs:
                    res.measured["learner"] = docs[0]
            run = runs[claim]
            if run is not None:
                res.figures, res.strips, res.strip_note = (
                    drawn[(dyn, claim)] if (dyn, claim) in drawn
                    else draw_claim(claim, run, runs, fig_dir, kept))
                n_fig += len(res.figures) + sum(1 for s in res.strips if s.path)
                metas.append(_run_meta(run, claim, dyn))
            results.append(res)
    found = study_runs(runs_dir)
    studies, takes = [], []
    for dyn in dynamics_list(dynamics):
        of_dyn = []
        for study in studies_mod.STUDY_IDS:
            runs_of = found.get((study, dyn))
            if not runs_of:
                continue
            res = studies_mod.analyze_study(study, runs_of, dyn if both else "")
            if study == HEADROOM_STUDY:
                res.headroom = headroom_docs(runs_dir, HEADROOM_STUDY)
            if res.cells:
                res.figures = [study_figure(res, fig_dir)]
                n_fig += 1
            metas += [_run_meta(r, study, dyn) for r in runs_of]
            of_dyn.append(res)
        if of_dyn:
            takes.append(studies_mod.analyze_what_it_takes(of_dyn, dyn if both else ""))
        studies += of_dyn
    controls = []
    for cid, runs_of in sorted(study_runs(runs_dir, controls_mod.CONTROL_IDS).items(),
                               key=lambda kv: controls_mod.CONTROL_IDS.index(kv[0][0])):
        res = controls_mod.analyze_control(cid[0], runs_of)
        res.figures = control_figures(res, fig_dir)
        n_fig += len(res.figures)
        metas += [_run_meta(r, cid[0], "-") for r in runs_of]
        controls.append(res)
    headroom = [d for d in headroom_docs(runs_dir) if d.get("label") != HEADROOM_STUDY]
    ladder = ladder_mod.analyze(ladder_mod.load(runs_dir, _ladder_order()))
    ladder_fig = ladder_figure(ladder.docs, fig_dir) if ladder.docs else None
    n_fig += ladder_fig is not None
    line_docs = switching_line.load(runs_dir)
    line = report.LineSection(switching_line.analyze(line_docs),
                              line_figures(line_docs, fig_dir))
    n_fig += len(line.figures)
    text = report.render(results, provenance, metas, command, studies, takes, controls,
                         headroom, line, report.LadderSection(ladder, ladder_fig))
    _write_atomic(out / "REPORT.md", text)
    _write_atomic(out / "report.json", json.dumps(
        {"provenance": provenance, "runs": metas, "claims": [r.to_dict() for r in results],
         "studies": [s.to_dict() for s in studies],
         "what_it_takes": [t.to_dict() for t in takes],
         "controls": [c.to_dict() for c in controls],
         "headroom": [{k: v for k, v in d.items() if k != "config"} for d in headroom],
         "switching_line": [{k: v for k, v in d.items() if k != "config"} for d in line_docs],
         "ladder": ladder.docs,
         "rule": verdicts.RULE, "claims_run_now": list(claims_run)}, indent=2, default=str))
    return out / "REPORT.md", n_fig


def _ladder_order() -> list[str]:
    """The cells' names in the ladder file's order (none if it cannot be read)."""
    try:
        return [c.name for c in ladder_spec().cells]
    except ReproduceError:
        return []


def earlier_report(out: Path) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """What the report.json already in ``out`` says of the runs under ``out/runs``, read before
    a ``--report-only`` pass replaces it: the provenance of the invocation that made them (its
    own, or the one it carried if it was a report-only pass too; None where there is none),
    and the episode strips it drew (``kept_strips``)."""
    try:
        doc = json.loads((out / "report.json").read_text())
        prov = doc["provenance"]
    except (OSError, ValueError, KeyError, TypeError):
        return None, {}
    if not isinstance(prov, dict):
        return None, {}
    return (prov.get("runs_made_by") if prov.get("report_only") else prov), kept_strips(doc)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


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
          f"({_fmt_s(now - start)}; the report {_fmt_s(now - t_report)})")
    return _divergence_status(diverged, out, args.strict)


@contextlib.contextmanager
def part_clock(name: str, parts: dict[str, dict[str, float]]):
    """Times one part of the reproduction into ``parts[name]`` (wall and compile seconds) and
    prints a line when it ends."""
    t0 = time.perf_counter()
    with compile_cache.CompileClock() as clock:
        yield
    wall = time.perf_counter() - t0
    parts[name] = {"wall_s": round(wall, 1), "compile_s": round(clock.seconds, 1)}
    print(f"[{name}] done in {_fmt_s(wall)} ({_fmt_s(clock.seconds)} of it compiling)",
          file=sys.stderr, flush=True)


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
