"""What ``qran reproduce`` runs: the claims, studies, positive controls and the ladder that
``--only`` selects, each planned into ``Experiment`` values (a config with the command's
overrides and where its run goes), before anything runs.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from qran_jax.study import claims as claims_mod
from qran_jax.study import controls as controls_mod
from qran_jax.study import ladder as ladder_mod
from qran_jax.study import studies as studies_mod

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


HEADROOM_STUDY = "action-gap"  # the study whose report rows include the rollout improvement
# the studies whose faithful base gets the rollout improvement, labelled by the study's id
HEADROOM_STUDIES = (HEADROOM_STUDY, "beyond")


def learner_claims() -> dict[str, Any]:
    """The claims beside which the ladder's ``in_claims`` learners run, with the paper's Q-RAN
    numbers their rows are judged against."""
    return {"online-2m": claims_mod.PAPER_QRAN_2M, "layered-4m": claims_mod.PAPER_QRAN_4M}
