"""TOML experiment configs: stdlib ``tomllib`` into frozen, validated dataclasses.

A config file (TOML, or the JSON ``config.json`` that ``qran run`` writes) has one table per
section (``[experiment]``, ``[env]``, ``[ran]``, ``[qlearning]``, ``[controller]``,
``[supervised]``, ``[supervised_ran]``) and an optional ``[sweep]`` table whose
keys are ``"section.field"`` and whose values are lists: the experiment runs the cartesian product.
Every key is checked: unknown keys, wrong types, out-of-range and non-finite values raise
``ConfigError`` with one line in one voice, ``[section] key = value: what is wrong; allowed: ...``
(an unknown key or section names at most three close ones and ``qran run --keys``, which lists
them all: ``keys``); every swept value is checked on top of the rest of its section.

``[env] task`` names the task (``qran_jax.tasks.get``; "docking" by default): its ``Task``
gives the ``[env]`` section's class, fills the table in (the docking task's profile), sets its
own defaults of other sections (a gymnax task: no prior, the whole observation as the state)
and checks the priors, controllers, state form and actions a config asks of it.
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import json
import math
import tomllib
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax

from qran_jax import tasks
from qran_jax.base.validate import check_choice, check_int, check_range, show
from qran_jax.learn import qlearning, ran
from qran_jax.tasks import protocol
from qran_jax.tasks.docking import EnvParams
from qran_jax.tasks.docking.controllers import ControllerParams
from qran_jax.tasks.docking.profiles import DEFAULT_PROFILE

# "<prior>_discrete": the prior's action mapped to the nearest of the action set, the behaviour
# policy of eq. (3) without its random actions (issue 24)
DISCRETE = "_discrete"
# "qran_fallback": greedy on Q unless the prior's action is within qlearning.fallback_margin
FALLBACK = "qran_fallback"
# "qran_spibb": greedy on Q where the agent's own data have seen the prior's action often
# enough in the state's cell, else the prior's (SPIBB, issue 43; qlearning.spibb_threshold)
SPIBB = "qran_spibb"
CONTROLLERS = ("linear", "ran", "qran", "linear" + DISCRETE, "ran" + DISCRETE, FALLBACK, SPIBB)
INT_RANGE = (-(2**31), 2**31 - 1)  # every integer field ends up in an int32 array or a shape
# A sweep with at most this many conditions is checked combination by combination when loaded;
# a larger one is checked by engine.build (which builds every condition before any JAX work).
MAX_CHECKED_CONDITIONS = 10_000


class ConfigError(ValueError):
    """A config problem, reported to the user as one line."""


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """What to run.

    Attributes:
      name: label used in progress lines and outputs.
      seeds: independent learners per condition.
      root_seed: the root of every random stream.
      train_episodes: Q-RAN training episodes per seed (each with a fresh start pose).
      eval_poses: evaluation start poses, drawn once and shared by every seed and controller.
      controllers: controllers to evaluate: any of "linear" (eq. 15), "ran" (supervised RAN,
        Section V-B), "qran" (greedy on the learned Q, eq. 4), and "linear_discrete" /
        "ran_discrete": that prior's action mapped to the nearest of ``qlearning.actions``,
        the behaviour policy of eq. (3) without its random actions; "qran_fallback": greedy
        Q-RAN that falls back on the behaviour prior's action unless another action's Q
        exceeds it by ``qlearning.fallback_margin``; "qran_spibb": SPIBB (``learn/spibb``),
        the behaviour prior's action where the agent's training transitions hold fewer than
        ``qlearning.spibb_threshold`` of it in the state's cell of a ``qlearning.spibb_bins``
        grid, else greedy on Q among the actions seen that often there.
      chunk_steps: agent steps per compiled training chunk (progress is printed between chunks).
      trajectory_seeds: seeds whose evaluation trajectories are saved (all seeds' outcomes are).
      start_capacity: the Q-RAN's padded buffers start training at this many slots and
        double between chunks as the nets grow, up to ``ran.capacity``, so the work per step
        follows the neurons in use (docs/benchmarks.md); 0 trains in buffers of ``ran.capacity``
        from the start. The numbers are those of full buffers up to float rounding: XLA rounds
        some sums differently at different buffer sizes, as it does at different batch sizes
        (README, "Reproducibility"), and the slots follow the batch's largest net.
      eval_at: training episodes after which the learner's greedy controllers (those of
        ``controllers`` that act on the learned Q: "qran", "qran_fallback", "qran_spibb") are
        also evaluated on the shared poses, for learning curves (metrics.npz ``curve_*``); each in
        1..train_episodes - 1, increasing (the end of training is always evaluated). Every agent
        waits at each point until all have reached it, which changes no number of the run.
    """

    name: str = "experiment"
    seeds: int = 64
    root_seed: int = 0
    train_episodes: int = 30
    eval_poses: int = 10
    controllers: tuple[str, ...] = ("linear", "qran")
    chunk_steps: int = 2000
    trajectory_seeds: int = 4
    start_capacity: int = 64
    eval_at: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        own = "ExperimentConfig"
        check_int(own, "seeds", self.seeds, 1)
        check_int(own, "root_seed", self.root_seed, 0, 2**31 - 1)
        check_int(own, "train_episodes", self.train_episodes, 0)
        check_int(own, "eval_poses", self.eval_poses, 1)
        check_int(own, "chunk_steps", self.chunk_steps, 1)
        check_int(own, "trajectory_seeds", self.trajectory_seeds, 0)
        check_int(own, "start_capacity", self.start_capacity, 0)
        for e in self.eval_at:
            check_int(own, "eval_at", e, 1, max(1, self.train_episodes - 1))
        if list(self.eval_at) != sorted(set(self.eval_at)):
            raise ValueError(f"eval_at = {list(self.eval_at)}: not increasing; allowed: "
                             "increasing episode counts")
        if not self.controllers:
            raise ValueError(f"controllers = []: empty; allowed: {', '.join(CONTROLLERS)}")
        for name in self.controllers:
            check_choice(own, "controllers", name, CONTROLLERS)

    @property
    def kept_seeds(self) -> int:
        """The seeds per condition whose trajectories (and nets) a run keeps: the first
        ``trajectory_seeds``, at most ``seeds``."""
        return min(self.trajectory_seeds, self.seeds)


@dataclasses.dataclass(frozen=True)
class SupervisedConfig:
    """The supervised layer of Section V-B.

    Attributes:
      demo_steps: agent steps recorded under the linear controller (with auto-reset).
      epochs: passes of ``ran.fit`` over the recorded samples.
      output_scale: v_rot (deg/s) is divided by this before fitting, so the RAN's error threshold
        reads in units of the action magnitude.
    """

    demo_steps: int = 3000
    epochs: int = 3
    output_scale: float = 8.0

    def __post_init__(self) -> None:
        check_int("SupervisedConfig", "demo_steps", self.demo_steps, 1)
        check_int("SupervisedConfig", "epochs", self.epochs, 1)
        check_range("SupervisedConfig", "output_scale", self.output_scale, 0.0, lo_open=True)


jax.tree_util.register_dataclass(
    SupervisedConfig, data_fields=["output_scale"], meta_fields=["demo_steps", "epochs"]
)


# The section classes; ``[env]``'s is the task's (``Task.params_type``; docking's here).
SECTIONS: dict[str, type] = {
    "experiment": ExperimentConfig,
    "env": EnvParams,
    "ran": ran.RANConfig,
    "qlearning": qlearning.QConfig,
    "controller": ControllerParams,
    "supervised": SupervisedConfig,
    "supervised_ran": ran.RANConfig,
}
SWEEPABLE = ("env", "ran", "qlearning", "controller", "supervised", "supervised_ran")
# What `qran run` (versions, host) and `qran reproduce` (reproduce) add to config.json, and a
# study file's parts (read by `qran reproduce`; `qran run` says it runs the base alone): not the
# config.
IGNORED_TABLES = ("versions", "reproduce", "host", "study")
# Section defaults that differ from the dataclass defaults. The supervised controller maps
# (alpha, beta) to v_rot, so its network has two inputs; the paper gives no parameters for it
# (Table I is the Q-RAN's), so it uses those of an ordinary supervised RAN fit: a finer error
# threshold (0.05 of the 8 deg/s output scale), finer novelty scales, a smaller LMS rate and a
# slower decay over its few thousand samples (docs/paper-notes.md).
SECTION_DEFAULTS: dict[str, dict[str, Any]] = {
    "supervised_ran": {"input_dim": 2, "err_threshold": 0.05, "d_max": 0.5, "d_min": 0.02,
                       "eta0": 0.05, "tau": 500.0},
}


@dataclasses.dataclass(frozen=True)
class Config:
    """A resolved experiment: one dataclass per section and the sweep axes (may be empty)."""

    experiment: ExperimentConfig
    env: EnvParams
    ran: ran.RANConfig
    qlearning: qlearning.QConfig
    controller: ControllerParams
    supervised: SupervisedConfig
    supervised_ran: ran.RANConfig
    sweep: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    env_profile: str = DEFAULT_PROFILE  # "" for a task without profiles

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every resolved value (``env.profile`` names the profile)."""
        out = {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}
        if self.env_profile:
            out["env"] = {"profile": self.env_profile, **out["env"]}
        out["sweep"] = {key: list(values) for key, values in self.sweep}
        return out


_show = show  # repr(value), shortened (base.validate.show)
# What a wrong type is expected to be, by type hint.
EXPECTED = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}


def _or(names: Sequence[str]) -> str:
    """``a``, ``a or b``, ``a, b or c``."""
    return " or ".join(filter(None, (", ".join(names[:-1]), names[-1])))


def _name(key: str, limit: int = 40) -> str:
    """A key or section name as written, shortened to ``limit`` characters."""
    return key if len(key) <= limit else key[: limit - 3] + "..."


def unknown(what: str, where: str, key: str, allowed: Sequence[str], listing: str) -> str:
    """The message of an unknown key or section: at most three close names and where the whole
    list is, e.g. ``[experiment] seeds_count: unknown key; did you mean seeds? (all keys: qran
    run --keys experiment)``."""
    close = difflib.get_close_matches(key, list(allowed), n=3)
    hint = f"; did you mean {_or(close)}?" if close else ""
    return f"{where}: unknown {what}{hint} (all {what}s: {listing})"


def _unknown_section(section: str) -> str:
    return unknown("section", f"[{_name(section)}]", section, [*SECTIONS, "sweep"],
                   "qran run --keys")


def _finite(where: str, value: int | float) -> float:
    """``value`` as a finite float, or ConfigError."""
    try:
        number = float(value)
    except OverflowError:  # an int beyond the float range
        number = math.inf
    if not math.isfinite(number):
        raise ConfigError(f"{where} = {_show(value)}: expected a finite number")
    return number


def _coerce(where: str, value: Any, hint: Any) -> Any:
    """Checks a TOML value against a dataclass field's type hint; ints are accepted as floats.

    Floats must be finite (TOML has ``nan`` and ``inf``) and ints must fit in 32 bits.
    """
    if typing.get_origin(hint) is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} = {_show(value)}: expected a list")
        (item,) = {a for a in typing.get_args(hint) if a is not Ellipsis}
        return tuple(_coerce(where, v, item) for v in value)
    is_int = isinstance(value, int) and not isinstance(value, bool)
    if hint is int and is_int and not INT_RANGE[0] <= value <= INT_RANGE[1]:
        raise ConfigError(f"{where} = {_show(value)}: out of range; allowed: a 32-bit integer")
    if hint is float and (is_int or isinstance(value, float)):
        return _finite(where, value)
    if (hint is bool and isinstance(value, bool)) or (hint is int and is_int):
        return value
    if hint is str and isinstance(value, str):
        return value
    name = EXPECTED.get(hint, getattr(hint, "__name__", str(hint)))
    raise ConfigError(f"{where} = {_show(value)}: expected {name}")


def build_section(section: str, table: Mapping[str, Any], cls: type | None = None) -> Any:
    """Builds one section's dataclass (``cls``, by default ``SECTIONS[section]``) from a TOML
    table, checking keys, types and ranges."""
    cls = cls or SECTIONS[section]
    hints = typing.get_type_hints(cls)
    allowed = [f.name for f in dataclasses.fields(cls)]
    kwargs = dict(SECTION_DEFAULTS.get(section, {}))
    for key, value in table.items():
        if key not in hints:
            task = table.get("task", "docking") if section == "env" else "docking"
            listing = f"qran run --keys {section}" + (
                f" --set env.task={_name(str(task))}" if task != "docking" else "")
            raise ConfigError(unknown("key", f"[{section}] {_name(key)}", key,
                                      [*allowed, *(("profile",) if task == "docking" else ())],
                                      listing))
        kwargs[key] = _coerce(f"[{section}] {key}", value, hints[key])
    try:
        return cls(**kwargs)
    except ValueError as err:
        raise ConfigError(f"[{section}] {err}") from None


def _parse_value(text: str) -> Any:
    """A ``--set`` value: TOML syntax if it parses (numbers, true, lists, quoted strings), else str."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(raw: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Applies ``section.key=value`` overrides to a raw TOML dict (returns a new dict)."""
    raw = {k: dict(v) if isinstance(v, dict) else v for k, v in raw.items()}
    for item in overrides:
        path, sep, text = item.partition("=")
        section, dot, key = path.strip().partition(".")
        if not sep or not dot or not key:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        if section not in SECTIONS and section != "sweep":
            raise ConfigError(_unknown_section(section))
        table = raw.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{section} = {_show(table)}: expected a table ([{section}]) "
                              f"for --set {item!r}")
        table[key] = _parse_value(text.strip())
    return raw


def task_of_table(table: Mapping[str, Any]) -> protocol.Task:
    """The task an ``[env]`` table names (``task``, "docking" if absent), or ConfigError."""
    name = table.get("task", "docking")
    if not isinstance(name, str):
        raise ConfigError(f"[env] task = {_show(name)}: expected a string")
    try:
        return tasks.get(name)
    except ValueError as err:
        raise ConfigError(f"[env] {err}" if "[env]" not in str(err) else str(err)) from None


def _with_task(raw: Mapping[str, Any]) -> tuple[dict[str, Any], protocol.Task, str]:
    """``raw`` with the task's section defaults under its tables and its ``[env]`` table
    resolved (``Task.resolve_env``), the task, and the profile's name ("" if none)."""
    task = task_of_table(raw.get("env", {}))
    try:
        env_table, profile = task.resolve_env(raw.get("env", {}))
    except ValueError as err:
        raise ConfigError(str(err)) from None
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in raw.items()}
    for key, value in task.defaults:
        section, _, field = key.partition(".")
        out.setdefault(section, {}).setdefault(field, value)
    out["env"] = env_table
    return out, task, profile


def check_task(config: Config) -> None:
    """Raises ConfigError if a single condition asks its task for what it has not: a prior or
    an evaluated controller it lacks, a state form it does not read, or actions not its own."""
    task = tasks.get(config.env.task)
    q, named = config.qlearning, f"task {config.env.task!r}"
    if q.prior not in (*task.priors, "none"):
        raise ConfigError(f"[qlearning] prior = {q.prior!r}: not a prior of {named}; "
                          f"allowed: {', '.join((*task.priors, 'none'))}")
    allowed = (*task.priors, *(p + DISCRETE for p in task.priors), "qran",
               *((FALLBACK, SPIBB) if task.priors else ()))
    for name in (FALLBACK, SPIBB):
        if name in config.experiment.controllers and q.prior == "none":
            raise ConfigError(f"[experiment] controllers = {name!r}: falls back on the prior, "
                              "and qlearning.prior = 'none'; allowed with qlearning.prior = "
                              f"{_or([repr(p) for p in task.priors])}")
    for name in config.experiment.controllers:
        if name not in allowed:
            raise ConfigError(f"[experiment] controllers = {name!r}: not a controller of "
                              f"{named}; allowed: {', '.join(allowed)}")
    if q.state not in task.states:
        raise ConfigError(f"[qlearning] state = {q.state!r}: not a state of {named}; "
                          f"allowed: {', '.join(task.states)}")
    try:
        task.check_actions(q.actions, config.env)
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _check_sweep(table: Mapping[str, Any], parts: Mapping[str, Any]
                 ) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    """The sweep axes; every value is checked on top of the rest of its (resolved) section."""
    axes = []
    for key, values in table.items():
        if key == "env.profile":
            raise ConfigError("[sweep] env.profile: not swept (the [env] keys would override the "
                              "profile); run each with --set env.profile=NAME")
        if key == "env.task":
            raise ConfigError("[sweep] env.task: not swept (each task has its own [env] "
                              "section); run each with --set env.task=NAME")
        section, _, field = key.partition(".")
        if section not in SECTIONS and section != "sweep" and field:
            raise ConfigError(unknown("section", f"[sweep] {_name(key)}", section,
                                      SWEEPABLE, "qran run --keys"))
        if section not in SWEEPABLE or not field:
            raise ConfigError(f"[sweep] {_name(key)}: not a sweep key; allowed: section.key with "
                              f"section one of {', '.join(SWEEPABLE)}")
        if not isinstance(values, list) or not values:
            raise ConfigError(f"[sweep] {_name(key)} = {_show(values)}: expected a non-empty list")
        base = dataclasses.asdict(parts[section])
        for value in values:  # each value must be valid with the rest of its section
            build_section(section, {**base, field: value}, type(parts[section]))
        axes.append((key, tuple(values)))
    return tuple(axes)


def _check_tables(raw: Mapping[str, Any]) -> None:
    """Every top-level key is a known section (or ``sweep`` or one of ``IGNORED_TABLES``)
    holding a table."""
    if not isinstance(raw, Mapping):
        raise ConfigError(f"a config is a table of sections, not {type(raw).__name__}")
    for section in raw:
        if section not in SECTIONS and section not in ("sweep", *IGNORED_TABLES):
            raise ConfigError(_unknown_section(section))
        if not isinstance(raw[section], dict):
            raise ConfigError(f"{_name(section)} = {_show(raw[section])}: expected a table "
                              f"([{_name(section)}])")


def from_dict(raw: Mapping[str, Any]) -> Config:
    """Builds and validates a ``Config`` from a parsed TOML document or ``Config.to_dict()``.

    The ``IGNORED_TABLES`` (what ``qran run`` and ``qran reproduce`` add to config.json, and a
    study file's ``[study]``) are ignored here.
    """
    _check_tables(raw)
    raw, task, profile = _with_task(raw)
    parts = {name: build_section(name, raw.get(name, {}),
                                 task.params_type if name == "env" else None)
             for name in SECTIONS}
    config = Config(**parts, sweep=_check_sweep(raw.get("sweep", {}), parts),
                    env_profile=profile)
    check_task(config)
    _check_combinations(config)
    return config


def _check_combinations(config: Config) -> None:
    """Builds every condition of a sweep of at most ``MAX_CHECKED_CONDITIONS``, so that values
    valid alone but not together (e.g. swept d_min and d_max) fail when the config is loaded."""
    if math.prod(len(values) for _, values in config.sweep) > MAX_CHECKED_CONDITIONS:
        return  # engine.build builds (and so checks) every condition before any JAX work
    keys = [key for key, _ in config.sweep]
    for combo in itertools.product(*(values for _, values in config.sweep)):
        try:
            conditions(dataclasses.replace(config, sweep=tuple(
                (k, (v,)) for k, v in zip(keys, combo, strict=True))))
        except ConfigError as err:
            labels = ", ".join(f"{k} = {_show(v, 20)}" for k, v in zip(keys, combo, strict=True))
            raise ConfigError(f"[sweep] {labels}: {err}") from None


def read(path: str | Path) -> dict[str, Any]:
    """The parsed document of a config file: TOML, or JSON if the name ends in ``.json``."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"config file {path} is a directory; expected a .toml or .json file")
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (not valid UTF-8)") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot be read ({err.strerror})") from None
    kind = "JSON" if path.suffix == ".json" else "TOML"
    try:
        return json.loads(text) if kind == "JSON" else tomllib.loads(text)
    except (ValueError, RecursionError) as err:  # TOMLDecodeError and JSONDecodeError included
        raise ConfigError(f"{path}: not valid {kind}: {err}") from None


def load(path: str | Path, overrides: Sequence[str] = ()) -> Config:
    """Reads a TOML (or config.json) file, applies ``--set`` overrides and validates everything."""
    raw = read(path)
    _check_tables(raw)
    return from_dict(apply_overrides(raw, overrides))


def keys(section: str | None = None, path: str | Path | None = None,
         overrides: Sequence[str] = ()) -> list[str]:
    """What ``qran run [CONFIG] --keys [SECTION]`` prints: the sections, or ``section``'s keys
    as ``key = value`` lines (TOML), with the defaults or, given ``path`` and ``overrides``,
    that config's values (``--set env.task=NAME`` lists another task's ``[env]`` keys)."""
    if section is None:
        return [*SECTIONS, "sweep"]
    if section not in SECTIONS and section != "sweep":
        raise ConfigError(_unknown_section(section))
    raw = read(path) if path is not None else {}
    _check_tables(raw)
    config = from_dict(apply_overrides(raw, overrides))
    if section == "sweep":
        return [f'"{name}.KEY" = [VALUE, ...]' for name in SWEEPABLE]
    return [f"{key} = {json.dumps(value)}" for key, value in config.to_dict()[section].items()]


def conditions(config: Config) -> list[tuple[dict[str, Any], Config]]:
    """The cartesian product of the sweep: a list of (labels, single-condition Config)."""
    if not config.sweep:
        return [({}, config)]
    keys = [key for key, _ in config.sweep]
    out = []
    for combo in itertools.product(*(values for _, values in config.sweep)):
        labels = dict(zip(keys, combo, strict=True))
        parts = {}
        for name in SWEEPABLE:
            changes = {k.partition(".")[2]: v for k, v in labels.items() if k.startswith(name + ".")}
            if changes:
                current = dataclasses.asdict(getattr(config, name))
                parts[name] = build_section(name, {**current, **changes},
                                            type(getattr(config, name)))
        single = dataclasses.replace(config, sweep=(), **parts)
        check_task(single)
        out.append((labels, single))
    return out
