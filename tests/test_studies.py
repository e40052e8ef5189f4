"""The studies beyond Section V (configs/studies, docs/studies.md): their configs, cell counts and
labels, the departures and the "What it takes" selection on constructed cells, the report's
section and figure on synthetic runs. Fast: no engine run (the tiny end-to-end run is slow)."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from qran_jax import cli, reproduce
from qran_jax.base import stats
from qran_jax.run import config as cfg_mod
from qran_jax.run.config import ConfigError
from qran_jax.study import report, studies, verdicts
from qran_jax.viz import plots, study_plots

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "configs" / "studies"
PAPER = ROOT / "configs" / "paper"
PNG = b"\x89PNG\r\n\x1a\n"
LITERAL = {"ran.width_form": "eq7", "ran.novelty_test": "signed",
           "ran.center_update": "paper_eq10", "ran.decay": "literal",
           "qlearning.epsilon_decay": "literal", "qlearning.timeout": "terminal"}


@pytest.fixture(scope="module")
def plans():
    exps = reproduce.plan_studies(studies.STUDY_IDS, "kinematic", None, None, None)
    return {s: [e for e in exps if e.claim == s] for s in studies.STUDY_IDS}


def _cells(exps):
    return [(e.study["part"], labels, cfg) for e in exps
            for labels, cfg in cfg_mod.conditions(e.config)]


def _deps(exp):
    ref = exp.study["reference"]
    return [studies.departures(exp.config.to_dict(), c, ref)
            for c in range(len(cfg_mod.conditions(exp.config)))]


def test_one_study_file_per_study_on_the_faithful_base(plans):
    # and the learnability ladder's file (study/ladder.py), which is not a study of parts
    assert sorted(p.stem for p in STUDIES.glob("*.toml")) == sorted([*studies.STUDY_IDS,
                                                                     "ladder"])
    online = cfg_mod.load(PAPER / "online-2m.toml").to_dict()
    for study, exps in plans.items():
        raw = tomllib.loads((STUDIES / f"{study}.toml").read_text())
        assert raw["env"]["profile"] == "paper" and "sweep" not in raw, study
        assert exps[0].study["part"] == "faithful" and _deps(exps[0]) == [{}], study
        ref = exps[0].study["reference"]
        # the base is claim 1's run: every compared section and the training length
        assert ref == reproduce.reference_of(online), study
        for e in exps:
            ex = e.config.experiment
            assert ex.seeds >= 256 and ex.eval_poses == 16 and e.config.env.sensing == "camera"
            assert e.config.env.start_distance_m == 2.0 and e.config.env_profile == "paper"
            assert e.name == f"{study}-{e.study['part']}" and ex.name == e.name
            assert ("linear" in ex.controllers) == (e.study["part"] == "faithful")
            assert "qran" in ex.controllers


def test_readings_one_at_a_time_plus_all_literal(plans):
    exps = plans["readings"]
    deps = [d for e in exps for d in _deps(e)]
    assert len(deps) == 10  # the comment: 10 cells, 10 compile groups
    assert sum(len(reproduce_groups(e)) for e in exps) == 10
    singles = [d for d in deps if len(d) == 1]
    # every literal option alone (eq. 11 is one reading of two fields; eq. 13 with its basis)
    assert {k for d in singles for k in d} == {"ran.width_form", "ran.novelty_test",
                                               "ran.center_update", "qlearning.timeout",
                                               "ran.basis"}
    assert {"ran.decay": "literal", "qlearning.epsilon_decay": "literal"} in deps
    assert {"ran.basis": "quadratic", "ran.quadratic_form": "paper_eq13"} in deps
    assert LITERAL in deps  # all literal, Gaussian
    quad = {k: v for k, v in LITERAL.items() if k != "ran.width_form"}
    assert {**quad, "ran.basis": "quadratic", "ran.quadratic_form": "paper_eq13"} in deps
    for d in deps:
        assert all(studies.departure_kind(k) == "reading" for k in d)


def reproduce_groups(exp):
    from qran_jax.run import engine

    return engine.build(exp.config).groups


def test_sensitivity_one_factor_at_a_time(plans):
    exps = plans["sensitivity"]
    deps = [d for e in exps for d in _deps(e)]
    assert len(deps) == 36 and sum(len(reproduce_groups(e)) for e in exps) == 15
    factors = {}
    for d in deps[1:]:
        assert len(d) == 1, d
        (k, v), = d.items()
        factors.setdefault(k, []).append(v)
    assert set(factors) == {"ran.rho", "ran.kappa", "ran.eta0", "ran.err_threshold", "ran.d_min",
                            "ran.tau", "qlearning.epsilon0", "qlearning.gamma",
                            "experiment.train_episodes"}
    assert sorted(factors["experiment.train_episodes"]) == [50, 100, 300]
    ref = exps[0].study["reference"]
    for key, values in factors.items():
        sec, _, field = key.partition(".")
        default = ref[sec][field]
        assert default not in values, key
        if key != "experiment.train_episodes":  # around Table I; the length from 23 up
            assert len(values) == 4 and min(values) < default < max(values), key
    # the traced factors (every part of 4 x seeds agents) share one compiled structure
    import jax

    traced = [e for e in exps if e.study["part"] in ("rho", "kappa", "eta0", "err-threshold",
                                                      "d-min", "epsilon0", "gamma")]
    shapes = {jax.tree.structure(g.conditions[0]) for e in traced for g in reproduce_groups(e)}
    assert len(traced) == 7 and len(shapes) == 1
    assert all(len(reproduce_groups(e)) == 1 for e in traced)


def test_variants_one_at_a_time_combined_and_baselines(plans):
    exps = plans["variants"]
    deps = [d for e in exps for d in _deps(e)]
    assert len(deps) == 10 and sum(len(reproduce_groups(e)) for e in exps) == 9
    assert {"qlearning.q_form": "per_action"} in deps and {"qlearning.state": "alpha_beta_p"} in deps
    assert {"ran.center_step": "clipped"} in deps and {"ran.center_step": "none"} in deps
    assert {"qlearning.reward_scale": 10.0} in deps and {"ran.growth": "fixed_grid"} in deps
    assert {"qlearning.approximator": "mlp"} in deps
    assert {"qlearning.q_form": "per_action", "qlearning.state": "alpha_beta_p",
            "ran.center_step": "clipped", "qlearning.reward_scale": 10.0} in deps
    assert all(studies.departure_kind(k) == "beyond" for d in deps for k in d)


def test_overrides_apply_to_every_part_and_the_reference():
    exps = reproduce.plan_studies(["variants"], "both", "plain", 4, 7,
                                  ["experiment.train_episodes=3"])
    assert [e.name for e in exps[:2]] == ["variants-faithful-kinematic",
                                          "variants-per-action-kinematic"]
    assert {e.config.env.dynamics for e in exps} == {"kinematic", "mjx"}
    for e in exps:
        assert e.config.experiment.seeds == 4 and e.config.experiment.root_seed == 7
        assert e.config.env_profile == "plain" and e.config.experiment.train_episodes == 3
        assert e.study["reference"]["experiment"]["train_episodes"] == 3  # not a departure


def test_selection_names_studies_and_rejects_unknown():
    assert reproduce.parse_studies(None) == []
    assert reproduce.parse_claims("readings,variants") == []
    assert reproduce.parse_studies("variants, readings") == ["readings", "variants"]
    assert reproduce.parse_studies("studies") == list(studies.STUDY_IDS)
    assert reproduce.parse_claims("online-2m,sensitivity") == ["online-2m"]
    with pytest.raises(reproduce.ReproduceError, match="studies: readings, sensitivity"):
        reproduce.parse_studies("readings,nope")


def test_bad_study_files_are_one_line(tmp_path):
    good = (STUDIES / "variants.toml").read_text()
    cases = {
        "dup": good + '\n[[study.parts]]\nname = "mlp"\n',
        "key": good + '\n[[study.parts]]\nname = "x"\nsett = {}\n',
        "sweepset": good + '\n[[study.parts]]\nname = "x"\nset = { "sweep.ran.rho" = [1] }\n',
        "field": good + '\n[[study.parts]]\nname = "x"\nset = { "ran.rhoo" = 1.0 }\n',
        "none": good.split("[study]")[0],
    }
    for name, text in cases.items():
        (tmp_path / "variants.toml").write_text(text)
        with pytest.raises(ConfigError) as err:
            reproduce.plan_studies(["variants"], "kinematic", None, None, None,
                                   config_dir=tmp_path)
        assert "\n" not in str(err.value), name
    assert "part 'x'" in str(_raises(tmp_path, cases["field"])) and "rhoo" in str(
        _raises(tmp_path, cases["field"]))


def _raises(tmp_path, text):
    (tmp_path / "variants.toml").write_text(text)
    try:
        reproduce.plan_studies(["variants"], "kinematic", None, None, None, config_dir=tmp_path)
    except ConfigError as err:
        return err
    raise AssertionError("no error")


# ---------------------------------------------------------------------------------------------
# Departures and "What it takes" on constructed cells.

def test_departures_follow_the_condition_labels():
    ref = {"ran": {"rho": 2.67, "basis": "gaussian"}, "experiment": {"train_episodes": 23}}
    cfg = {"ran": {"rho": 2.67, "basis": "gaussian"}, "experiment": {"train_episodes": 23},
           "sweep": {"ran.rho": [1.0, 2.67]}}
    assert studies.departures(cfg, 0, ref) == {"ran.rho": 1.0}
    assert studies.departures(cfg, 1, ref) == {}
    cfg = {**cfg, "sweep": {}, "experiment": {"train_episodes": 50}, "ran": {"rho": 2.67,
                                                                              "basis": "quadratic"}}
    assert studies.departures(cfg, 0, ref) == {"ran.basis": "quadratic",
                                              "experiment.train_episodes": 50}
    assert studies.departures({**cfg, "ran": {"rho": 2.67, "basis": "gaussian"},
                              "experiment": {"train_episodes": 23.0}}, 0, ref) == {}


def cell(name, n_dep, k, n=1000, steps=420.0, study="x"):
    deps = {f"ran.f{i}": i for i in range(n_dep)}
    rate = stats.rate_stats(np.arange(n) < k)  # a real interval: CP and bootstrap union
    return studies.StudyCell(study, name, name, 0, name, "", deps, rate,
                            {"n": k, "mean": steps, "std": 1.0, "ci": [steps - 1, steps + 1]})


def test_what_it_takes_picks_the_fewest_departures():
    two = cell("two", 2, 1000)
    one = cell("one", 1, 985)
    fail = cell("fails", 0, 900)
    assert one.lower >= 0.95 and two.lower > one.lower and fail.lower < 0.95
    chosen, passing = studies.select_smallest([two, fail, one])
    assert chosen is one and passing == [one, two]


def test_what_it_takes_ties_go_to_the_higher_lower_bound():
    a, b = cell("a", 1, 990), cell("b", 1, 1000)
    c = cell("c", 2, 1000)
    chosen, passing = studies.select_smallest([a, c, b])
    assert chosen is b and passing == [b, a, c]
    # exactly at the bar passes, just below does not
    edge = cell("edge", 0, 0)
    edge.rate = {**edge.rate, "ci": [0.95, 1.0], "rate": 0.97}
    below = cell("below", 0, 0)
    below.rate = {**below.rate, "ci": [0.9499, 1.0], "rate": 0.99}
    assert studies.select_smallest([below, edge])[0] is edge
    nan = cell("nan", 0, 0, n=0)
    assert math.isnan(nan.lower) and studies.select_smallest([nan]) == (None, [])


def test_what_it_takes_without_a_passing_cell_says_so():
    cells = [cell("a", 1, 400), cell("b", 0, 300), cell("c", 3, 800)]
    spec = studies.STUDY_BY_ID["readings"]
    res = studies.StudyResult(spec, "", ["r"], cells=cells)
    takes = studies.analyze_what_it_takes([res])
    assert takes.chosen is None and takes.passing == []
    assert [c.name for c in takes.best] == ["c", "a", "b"]
    text = "\n".join(report.render_studies([res], [takes]))
    assert "No tested cell reaches the bar" in text and "highest lower bounds" in text
    assert text.index("| c (x) |") < text.index("| a (x) |")


def test_what_it_takes_compares_the_chosen_cell_with_the_linear_prior():
    rng = np.random.default_rng(0)
    s_lin = rng.random((40, 8)) < 0.8
    t_lin = rng.normal(460, 10, (40, 8))
    good = cell("good", 1, 320, n=320)
    good.success = np.ones((40, 8), bool)
    good.steps_array = rng.normal(400, 10, (40, 8))
    good.rate = stats.rate_stats(good.success)
    good.steps = stats.steps_stats(good.success, good.steps_array)
    res = studies.StudyResult(studies.STUDY_BY_ID["variants"], "", ["r"], cells=[good],
                             linear={"rate": stats.rate_stats(s_lin),
                                     "steps": stats.steps_stats(s_lin, t_lin)},
                             linear_run="variants-faithful", _linear_arrays=(s_lin, t_lin))
    good.study = "variants"
    takes = studies.analyze_what_it_takes([res])
    assert takes.chosen is good
    steps_row = next(r for r in takes.rows if r.what == "Q-RAN − linear: steps to the goal")
    assert steps_row.verdict == verdicts.HOLDS and "Mann-Whitney" in steps_row.test
    assert "Q-RAN **beats**" in " ".join(takes.lines)


# ---------------------------------------------------------------------------------------------
# The report's section and figure from synthetic study runs.

def make_study_run(path: Path, study: str, part: str, index: int, deps: list[dict],
                   rate: float, reference: dict, controllers=("qran",), seeds=8, poses=4):
    rng = np.random.default_rng(index)
    c_ = len(deps)
    sweep = {}
    if deps[0] and c_ > 1 or len(deps[0]) == 1:  # one swept field: labelled conditions
        (key,) = deps[0]
        sweep = {key: [d[key] for d in deps]}
    config = json.loads(json.dumps(reference))
    if not sweep:
        for k, v in deps[0].items():
            sec, _, field = k.partition(".")
            config[sec][field] = v
    config["sweep"] = sweep
    config["experiment"].update({"seeds": seeds, "eval_poses": poses, "root_seed": 0})
    config["reproduce"] = {"study": study, "part": part, "part_index": index, "about": part,
                           "reference": reference, "dynamics": "kinematic", "seeds": seeds,
                           "root_seed": 0, "config_hash": "0" * 64}
    arrays = {"train_success": np.zeros((c_, seeds, 3), bool),
              "train_neurons": np.full((c_, seeds, 3), 40, np.int32)}
    for ctrl in controllers:
        arrays[f"eval_{ctrl}_success"] = rng.random((c_, seeds, poses)) < rate
        arrays[f"eval_{ctrl}_steps"] = rng.integers(400, 480, (c_, seeds, poses)).astype(np.int32)
        arrays[f"eval_{ctrl}_failure"] = np.zeros((c_, seeds, poses), np.int32)
    for flag in studies.HEALTH_FLAG_WORDS:
        arrays[f"health_flag_{flag}"] = np.zeros((c_, seeds), bool)
    arrays["health_flag_centres_outside"][:, : seeds // 2] = True
    path.mkdir(parents=True)
    np.savez(path / "metrics.npz", **arrays)
    (path / "config.json").write_text(json.dumps(config))
    return path


def test_study_section_and_figure_from_runs(tmp_path):
    ref = {"ran": {"rho": 2.67, "capacity": 512}, "qlearning": {"gamma": 0.99},
           "experiment": {"train_episodes": 23}}
    runs = tmp_path / "runs"
    make_study_run(runs / "sensitivity-faithful", "sensitivity", "faithful", 0, [{}], 0.1, ref,
                   ("linear", "qran"))
    make_study_run(runs / "sensitivity-rho", "sensitivity", "rho", 1,
                   [{"ran.rho": 1.0}, {"ran.rho": 4.0}], 0.2, ref)
    make_study_run(runs / "sensitivity-gamma", "sensitivity", "gamma", 2,
                   [{"qlearning.gamma": 0.9}], 0.3, ref)
    found = reproduce.study_runs(runs)
    assert list(found) == [("sensitivity", "kinematic")]
    assert [r.name for r in found[("sensitivity", "kinematic")]] == [
        "sensitivity-faithful", "sensitivity-rho", "sensitivity-gamma"]  # part order
    res = studies.analyze_study("sensitivity", found[("sensitivity", "kinematic")])
    assert [c.name for c in res.cells] == ["faithful", "rho: rho=1", "rho: rho=4",
                                           "gamma: gamma=0.9"]
    assert res.linear_run == "sensitivity-faithful" and res.cells[0].health["any"] == 0.5
    panels = {p["title"]: p for p in studies.factor_panels(res)}
    assert panels["ran.rho"]["x"] == [1.0, 2.67, 4.0] and panels["ran.rho"]["default"] == 1
    assert panels["qlearning.gamma"]["x"] == [0.9, 0.99] and panels["qlearning.gamma"][
        "default"] == 1
    fig = study_plots.study_figure(studies.factor_panels(res), res.linear["rate"], "t")
    assert len([a for a in fig.axes if a.get_visible()]) == 2
    path = plots.save(fig, tmp_path / "f.png")
    assert path.read_bytes()[:8] == PNG
    takes = studies.analyze_what_it_takes([res])
    text = report.render([], {"profile": "paper"}, [], "", [res], [takes])
    assert "### S1. Sensitivity" in text and "## What it takes" in text
    assert "| faithful | 0: none (faithful) |" in text
    assert "linear controller (eq. 15)" in text and "centres 0.50" in text
    assert "No tested cell reaches the bar" in text


def test_default_report_says_no_study_was_run():
    text = report.render([], {"profile": "paper"}, [], "", [], [])
    assert "No study was run" in text and "**not run**" not in text


@pytest.mark.slow
def test_tiny_readings_end_to_end(tmp_path):
    """`qran reproduce --only readings` on a two-part copy of readings.toml, tiny."""
    text = (STUDIES / "readings.toml").read_text()
    head, _, rest = text.partition("[[study.parts]]")
    parts = rest.split("[[study.parts]]")
    (tmp_path / "readings.toml").write_text(head + "[[study.parts]]" + parts[0]
                                            + "[[study.parts]]" + parts[1])
    out = tmp_path / "out"
    args = ["reproduce", "--only", "readings", "--seeds", "2", "--profile", "plain",
            "--no-compile-cache", "--config-dir", str(tmp_path),
            "--set", "env.sensing=ideal", "--set", "experiment.train_episodes=2",
            "--set", "experiment.eval_poses=2", "--set", "ran.capacity=16",
            "--set", "env.t_max=100", "--set", "env.start_distance_m=0.6",
            "--set", "experiment.chunk_steps=50", "--out", str(out)]
    assert cli.main(args) == 0
    rep = json.loads((out / "report.json").read_text())
    assert [s["study"] for s in rep["studies"]] == ["readings"]
    assert [c["name"] for c in rep["studies"][0]["cells"]] == ["faithful", "width-eq7"]
    assert rep["studies"][0]["cells"][1]["departures"] == {"ran.width_form": "eq7"}
    assert len(rep["what_it_takes"]) == 1
    md = (out / "REPORT.md").read_text()
    assert "## What it takes" in md and "(figures/study-readings.png)" in md
    assert (out / "figures" / "study-readings.png").read_bytes()[:8] == PNG


def test_cells_identical_to_the_faithful_one_are_named_and_tau_explained():
    from qran_jax.base.stats import rate_stats, steps_stats

    ok = np.zeros((4, 3), bool)
    ok[0] = True
    steps = np.where(ok, 400, 1000)

    def cell(name, deps, s=steps):
        return studies.StudyCell("sensitivity", name, name, 0, name, "", deps, rate_stats(ok),
                                 steps_stats(ok, s), success=ok, steps_array=s,
                                 reference={"ran": {"d_max": 0.7, "d_min": 0.07}})

    res = studies.StudyResult(studies.STUDY_BY_ID["sensitivity"], "", [])
    res.cells = [cell("faithful", {}), cell("tau=10", {"ran.tau": 10.0}),
                 cell("tau=100", {"ran.tau": 100.0}), cell("rho=4", {"ran.rho": 4.0}, steps + 1)]
    note = studies._identical_note(res)
    assert note.startswith("Identical to the faithful cell in every seed's and pose's outcome "
                           "and steps: tau=10, tau=100.")
    assert "23 to 230 here" in note  # tau ln(10)
    res.cells = res.cells[:1] + res.cells[3:]
    assert studies._identical_note(res) is None


def test_the_rollout_step_runs_over_the_faithful_base_of_action_gap_and_beyond(plans):
    """``reproduce.headroom_targets``: the base of each of ``HEADROOM_STUDIES`` that runs,
    labelled by its id, and no other part of theirs (the claims' own targets aside)."""
    exps = [e for s in ("action-gap", "beyond", "readings") for e in plans[s]]
    targets = reproduce.headroom_targets(exps)
    assert [label for label, _ in targets] == ["action-gap", "beyond"]
    faithful = {e.claim: e.config for e in exps if e.study["part"] == "faithful"}
    assert all(cfg is faithful[label] for label, cfg in targets)
