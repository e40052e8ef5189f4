"""`qran reproduce`: the claims' configs, bad input, and one tiny end-to-end reproduction.

The end-to-end run is `--only online-2m` on a tiny config (2 seeds, 2 poses, 3 episodes, ideal
sensing, short episodes) through the hidden `--set` hook; the full reproduction is a
benchmark-like run, not a unit test (`pytest -m slow` runs every claim tiny).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from qran_jax import cli, reproduce, reproduce_plan
from qran_jax.run import config as cfg_mod
from qran_jax.run import results
from qran_jax.study import claims, provenance, verdicts
from qran_jax.tasks.docking.profiles import PROFILES
from qran_jax.viz import plots

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper"
TINY = ["--seeds", "2", "--profile", "plain", "--no-compile-cache", "--line-trajectories", "0",
        "--no-learners",
        "--set", "env.sensing=ideal", "--set", "experiment.train_episodes=3",
        "--set", "experiment.eval_poses=2", "--set", "experiment.trajectory_seeds=1",
        "--set", "ran.capacity=16", "--set", "env.t_max=120", "--set", "env.start_distance_m=0.6",
        "--set", "supervised.demo_steps=100", "--set", "experiment.chunk_steps=50"]
PNG = b"\x89PNG\r\n\x1a\n"


def test_one_config_per_claim_as_the_issue_says():
    assert sorted(p.stem for p in PAPER.glob("*.toml")) == sorted(claims.CLAIM_IDS)
    for claim in claims.CLAIM_IDS:
        raw = tomllib.loads((PAPER / f"{claim}.toml").read_text())
        assert raw["env"]["profile"] == "paper", claim
        assert raw["experiment"]["name"] == claim
        cfg = cfg_mod.load(PAPER / f"{claim}.toml", ["env.profile=plain"])
        assert cfg.experiment.seeds >= 256 and cfg.experiment.train_episodes == 23, claim
        assert cfg.env.sensing == "camera"
        # Table I: the dataclass defaults, never retuned
        assert (cfg.ran.eta0, cfg.ran.tau, cfg.ran.d_min, cfg.ran.d_max, cfg.ran.err_threshold,
                cfg.ran.rho, cfg.ran.kappa) == (0.3, 50.0, 0.07, 0.7, 0.2, 2.67, 0.87)
        assert (cfg.qlearning.gamma, cfg.qlearning.epsilon0, cfg.env.t_max) == (0.99, 0.2, 1000)
    by = {c: cfg_mod.load(PAPER / f"{c}.toml", ["env.profile=plain"]) for c in claims.CLAIM_IDS}
    assert by["online-2m"].qlearning.prior == "linear" and by["online-2m"].env.start_distance_m == 2
    assert by["online-2m"].experiment.trajectory_seeds > 0
    assert by["no-bootstrap"].qlearning.prior == "none"
    assert by["layered-4m"].qlearning.prior == "ran" and by["layered-4m"].env.start_distance_m == 4
    assert by["layered-4m"].experiment.controllers == ("linear", "ran", "ran_discrete", "qran")
    assert by["online-2m"].experiment.controllers == ("linear", "linear_discrete", "qran")
    assert dict(by["action-set"].sweep) == {"qlearning.actions": ([-8.0, 8.0],
                                                                  [-8.0, -4.0, 0.0, 4.0, 8.0])}
    assert dict(by["basis"].sweep) == {"ran.basis": ("gaussian", "quadratic")}
    if "paper" in PROFILES:  # the calibrated profile, once it exists, loads as given
        cfg = cfg_mod.load(PAPER / "online-2m.toml")
        assert cfg.env_profile == "paper"
        assert all(getattr(cfg.env, k) == v for k, v in PROFILES["paper"].items())


def test_plan_names_overrides_and_dynamics():
    exps = reproduce.plan(["action-set", "online-2m"], "both", "plain", 4, 7, ["env.t_max=99"])
    assert [e.name for e in exps] == ["action-set-kinematic", "action-set-mjx",
                                      "online-2m-kinematic", "online-2m-mjx"]
    assert [e.config.env.dynamics for e in exps] == ["kinematic", "mjx"] * 2
    for e in exps:
        assert e.config.experiment.seeds == 4 and e.config.experiment.root_seed == 7
        assert e.config.env.t_max == 99 and e.config.env_profile == "plain"
    assert exps[1].cost > exps[0].cost  # MJX weighs more in the ETA
    one = reproduce.plan(["basis"], "kinematic", None, None, None)[0]
    assert one.name == "basis" and one.config.experiment.seeds == 256
    assert reproduce.parse_claims(None) == list(claims.CLAIM_IDS)
    assert reproduce.parse_claims("basis, online-2m") == ["online-2m", "basis"]


def test_claims_share_the_conditions_they_have_in_common():
    """action-set's and basis's first conditions are online-2m's run (the same config but the
    controllers and trajectory seeds): ``qran reproduce`` cuts them from it, and only from a
    run that evaluated every controller and kept enough trajectory seeds."""
    exps = {e.claim: e for e in reproduce.plan(["online-2m", "action-set", "basis"],
                                                "kinematic", "plain", 64, None)}
    keys = {c: reproduce.condition_keys(e.config) for c, e in exps.items()}
    assert keys["action-set"][0] == keys["basis"][0] == keys["online-2m"][0]
    assert len({keys["online-2m"][0], keys["action-set"][1], keys["basis"][1]}) == 3
    online = exps["online-2m"].config.experiment
    done = reproduce.Finished(None, online.trajectory_seeds, online.controllers, {}, "online-2m")
    finished = {(keys["online-2m"][0],): done}
    for claim in ("action-set", "basis"):
        assert reproduce.finished_group(finished, (keys[claim][0],),
                                        exps[claim].config.experiment) is done
        assert reproduce.finished_group(finished, (keys[claim][1],),
                                        exps[claim].config.experiment) is None
    wider = dataclasses.replace(online, controllers=(*online.controllers, "qran_fallback"))
    more = dataclasses.replace(online, trajectory_seeds=online.trajectory_seeds + 1)
    for exp in (wider, more):
        assert reproduce.finished_group(finished, (keys["online-2m"][0],), exp) is None


@pytest.mark.parametrize("args, message", [
    (["--only", "online-2m,nope"], "unknown claim 'nope'; allowed: online-2m, no-bootstrap"),
    (["--profile", "nope"], "--profile 'nope' is not a simulation profile; allowed: plain"),
    (["--seeds", "0"], "--seeds 0: must be at least 1"),
    (["--set", "ran.eta_0=1"], "[ran] eta_0: unknown key"),
    (["--report-only"], "--report-only:"),
    (["--line-trajectories", "-1"], "--line-trajectories -1: must be at least 0"),
    (["--headroom-poses", "-2"], "--headroom-poses -2: must be at least 0"),
])
def test_bad_input_is_one_line_and_status_2(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    assert cli.main(["reproduce", "--out", str(out), "--no-compile-cache", *args]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qran: error: ") and message in lines[0]
    assert not out.exists()


def test_existing_directory_needs_force(tmp_path, capsys):
    (tmp_path / "out").mkdir()
    assert cli.main(["reproduce", "--out", str(tmp_path / "out"), "--no-compile-cache",
                     "--profile", "plain"]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert not list((tmp_path / "out").iterdir())


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("repro") / "out"
    with pytest.MonkeyPatch.context() as mp:  # one headroom program: one profile, one period
        mp.setattr(reproduce, "HEADROOM_PROFILES", ("plain",))
        mp.setattr(reproduce, "HEADROOM_PERIODS", (1,))
        assert cli.main(["reproduce", *TINY, "--only", "online-2m", "--headroom-poses", "3",
                         "--out", str(out)]) == 0
    return out


def test_reproduce_writes_report_runs_and_figures(tiny, capsys):
    text = (tiny / "REPORT.md").read_text()
    table = text.split("## Verdicts")[1].split("## The rule")[0]
    for claim in claims.CLAIM_IDS:
        assert table.count(f"| {claim}: ") == 1, claim
    assert table.count("**not run**") == len(claims.CLAIM_IDS) - 1
    assert text.count(verdicts.RULE) == 1
    run = tiny / "runs" / "online-2m"
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "metrics.npz", "summary.json"]
    config = json.loads((run / "config.json").read_text())
    meta = config["reproduce"]
    assert meta["claim"] == "online-2m" and meta["seeds"] == 2 and meta["profile"] == "plain"
    stripped = {k: v for k, v in config.items() if k not in cfg_mod.IGNORED_TABLES}
    assert meta["config_hash"] == provenance.config_hash(stripped)
    assert meta["groups"] and meta["groups"][0]["agent_steps"] > 0
    assert meta["config_hash"][:16] in text and "root_seed 0: seeds 0..1" in text
    figures = sorted(p.name for p in (tiny / "figures").iterdir())
    strips = [name for name in figures if "-strip-" in name]
    assert sorted(set(figures) - set(strips)) == [
        f"online-2m-{k}.png" for k in ("learning", "neurons", "policy", "profiles", "trajectories")]
    for name in figures:
        assert (tiny / "figures" / name).read_bytes()[:8] == PNG
        assert f"(figures/{name})" in text
    rep = json.loads((tiny / "report.json").read_text())
    assert [c["claim"] for c in rep["claims"]] == list(claims.CLAIM_IDS)
    (head,) = rep["headroom"]
    assert (head["label"], head["decision_period"], head["poses"]) == ("online-2m-plain", 1, 3)
    assert "## Headroom above the behaviour policy" in text and "| online-2m | plain |" in text
    section = text.split("## 1. ")[1].split("## 2. ")[0]
    assert ("Episode strips: linear success, linear failure, Q-RAN success, Q-RAN failure ("
            in section)
    arrays = np.load(run / "metrics.npz")
    (claim,) = [c for c in rep["claims"] if c["claim"] == "online-2m"]
    assert strips and sorted(Path(s["path"]).name for s in claim["strips"] if s["path"]) == strips
    for s in claim["strips"]:
        name = claims.NAMES[s["controller"]]
        if s["episode"] is None:  # none of that outcome among the trajectory seeds
            assert f"**{name} {s['outcome']}**: none " in section
            continue
        c, seed, pose = s["episode"]
        assert seed < 1 and s["path"]  # a trajectory seed, drawn
        assert bool(arrays[f"eval_{s['controller']}_success"][c, seed, pose]) == (
            s["outcome"] == "success")
        assert f"**{name} {s['outcome']}**: seed {seed}, pose {pose}, " in section
        with Image.open(tiny / s["path"]) as png:  # 6 frames one below the other
            assert png.height > 5.5 * png.width * 4.1 / 12.6
    assert rep["provenance"]["versions"]["scipy"] and "device_kind" in rep["provenance"]["device"]


def _no_training(monkeypatch) -> None:
    from qran_jax.run import engine
    from qran_jax.viz import replay

    def refuse(*args, **kwargs):
        raise AssertionError("trained")

    monkeypatch.setattr(replay, "trained_nets", refuse)
    monkeypatch.setattr(engine.Program, "train", refuse)


def test_report_only_redraws_the_same_tables(tiny, monkeypatch):
    _no_training(monkeypatch)  # the strips replay the saved networks
    before = (tiny / "REPORT.md").read_text()
    strips = sorted((tiny / "figures").glob("*-strip-*.png"))
    for path in strips:
        path.unlink()
    assert cli.main(["reproduce", *TINY, "--only", "online-2m", "--report-only",
                     "--out", str(tiny)]) == 0
    after = (tiny / "REPORT.md").read_text()

    def tables(text):  # everything but the wall-time line of the invocation
        return [ln for ln in text.splitlines() if not ln.startswith("- wall time:")]

    def body(text):  # everything before the provenance
        return text.split("## Provenance")[0]

    assert body(after) == body(before)
    assert strips and all(p.is_file() for p in strips)  # redrawn
    assert not [p for p in (tiny / "figures").iterdir() if p.name.startswith(".")]
    # the provenance names the invocation that made the runs, then this pass
    made, here = after.split("## Provenance")[1].split("This report-only pass:")
    first = json.loads((tiny / "report.json").read_text())["provenance"]
    assert first["report_only"] and first["runs_made_by"]["parts"]  # the earlier one's parts
    assert "The invocation that made the runs:" in made and "before this report: claims" in made
    assert tables(before.split("## Provenance")[1])[-3:] == tables(here)[-3:]  # the runs' rows


def test_a_run_without_saved_nets_gets_a_note_not_training(tiny, tmp_path, monkeypatch):
    _no_training(monkeypatch)
    old = tmp_path / "runs" / "online-2m"  # as runs were written before they saved nets
    shutil.copytree(tiny / "runs" / "online-2m", old)
    arrays = {k: v for k, v in np.load(old / "metrics.npz").items()
              if not k.startswith("trajnet_")}
    np.savez(old / "metrics.npz", **arrays)
    strips, note = reproduce.make_strips(results.load_run(old), tmp_path / "figures")
    kept = [(s.controller, s.outcome) for s in strips]
    assert kept[:2] == [("linear", "success"), ("linear", "failure")]  # no network needed
    assert len(kept) < 4 and all(s.episode is None for s in strips[2:])  # "none ...": no net
    assert note.startswith("Episode strips of Q-RAN not drawn: `runs/online-2m` has no saved "
                           "networks")
    drawn = [s.path for s in strips if s.path]
    assert drawn and all((tmp_path / p).is_file() for p in drawn)


def test_switching_line_and_ladder_learner_sections_from_the_claims_config(tiny, tmp_path,
                                                                           monkeypatch):
    # The switching-line probes on one profile and sensing (two compiles: R = 1 and the
    # exploring R), and one ladder learner beside the claim, on the tiny claim's config; one
    # --report-only then writes both sections, the learner's rows and note, and the headline.
    from qran_jax.study import switching_line

    monkeypatch.setattr(switching_line, "PROFILES", ("plain",))
    monkeypatch.setattr(switching_line, "SENSINGS", ("ideal",))
    ladder_file = tmp_path / "ladder.toml"
    ladder_file.write_text('[ladder]\nconfig = "online-2m"\nin_claims = ["p1"]\n'
                           'probe_trajectories = 2\n'
                           '[[ladder.cells]]\nname = "p1"\nestimator = "mc"\nepisodes = 2\n'
                           '[[ladder.cells]]\nname = "other"\n')
    monkeypatch.setattr(reproduce_plan, "LADDER_FILE", ladder_file)
    out = tmp_path / "out"
    shutil.copytree(tiny, out)
    sets = [TINY[i + 1] for i, a in enumerate(TINY) if a == "--set"]
    experiments = reproduce.plan(["online-2m"], "kinematic", "plain", 2, None, sets)
    reproduce.run_line(experiments, out / "runs", 2)
    reproduce.run_learners(experiments, out / "runs", reproduce.ladder_spec())
    docs = switching_line.load(out / "runs")
    assert [switching_line._setting(d) for d in docs] == switching_line.settings()
    assert all(d["config"]["env"]["t_max"] == 120 and d["label"] == "online-2m" for d in docs)
    assert {d["rollouts"] for d in docs} == {1, switching_line.ROLLOUTS}  # ideal, exploring
    (doc_path,) = (out / "runs").glob("learner-*/ladder.json")
    assert doc_path.parent.name == "learner-online-2m-p1"
    learner = json.loads(doc_path.read_text())
    assert learner["seeds"] == 2 and learner["eval_poses"] == 2  # the claim's seeds and poses
    _no_training(monkeypatch)
    assert cli.main(["reproduce", *TINY, "--only", "online-2m", "--report-only",
                     "--out", str(out)]) == 0
    text = (out / "REPORT.md").read_text()
    head = text.split("## Verdicts")[0]
    section = text.split("## Where the value signal is along the prior's switching line")[1]
    table = [ln for ln in section.split("\n\n")[3].splitlines() if ln.startswith("| plain")]
    assert len(table) == len(docs)
    assert "(figures/line-online-2m-plain-ideal.png)" in section
    assert (out / "figures" / "line-online-2m-plain-ideal.png").read_bytes()[:8] == PNG
    assert "Without noise, latency or lag (plain profile, ideal sensing)" in head
    rep = json.loads((out / "report.json").read_text())
    assert len(rep["switching_line"]) == len(docs) and "config" not in rep["switching_line"][0]
    claim = text.split("## 1. ")[1].split("## 2. ")[0]
    assert "| p1: success rate (paper: Q-RAN's) | 10/10" in claim
    assert "Beyond the paper, p1 (poly degree 1 features, mc, 2 episodes" in claim
    assert ("Beyond the paper, **p1** (poly degree 1 features" in head
            and "it departs from the paper in a linear Q on polynomial features" in head)
    assert "| p1:" not in text.split("## Verdicts")[1].split("## The rule")[0]  # not primary


@pytest.mark.parametrize("figure", [f for f in plots.FIGURES if f != "sweep"])
def test_qran_plot_redraws_a_reproduce_run(tiny, figure, tmp_path):
    out = tmp_path / f"{figure}.png"
    assert cli.main(["plot", str(tiny / "runs" / "online-2m"), "--figure", figure,
                     "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG


def test_sweep_figure_refuses_a_run_without_sweep(tiny, capsys):
    assert cli.main(["plot", str(tiny / "runs" / "online-2m"), "--figure", "sweep"]) == 2
    assert "not a sweep run" in capsys.readouterr().err


@pytest.mark.slow
def test_every_claim_tiny_then_one_claim_again(tmp_path):
    out = tmp_path / "all"
    assert cli.main(["reproduce", *TINY, "--out", str(out)]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert all(c["verdict"] in (verdicts.HOLDS, verdicts.FAILS, verdicts.INCONCLUSIVE)
               for c in rep["claims"])
    for claim in ("action-set", "basis"):
        cfg = json.loads((out / "runs" / claim / "config.json").read_text())
        assert len(cfg["reproduce"]["groups"]) == 2  # the swept field is static
    with np.load(out / "runs" / "action-set" / "metrics.npz") as npz:
        assert npz["eval_qran_success"].shape == (2, 2, 2)
    before = (out / "runs" / "online-2m" / "metrics.npz").read_bytes()
    assert cli.main(["reproduce", *TINY, "--only", "basis", "--force", "--out", str(out)]) == 0
    assert (out / "runs" / "online-2m" / "metrics.npz").read_bytes() == before  # kept
    assert "**not run**" not in (out / "REPORT.md").read_text()


def test_a_strip_whose_replay_differs_says_so(tiny, tmp_path, monkeypatch):
    _no_training(monkeypatch)
    run = tmp_path / "runs" / "online-2m"
    shutil.copytree(tiny / "runs" / "online-2m", run)
    arrays = dict(np.load(run / "metrics.npz"))
    arrays["traj_linear"] = arrays["traj_linear"] + 1.0  # 1 mm off: the path differs, not the end
    arrays["eval_qran_steps"] = arrays["eval_qran_steps"] + 3  # ends otherwise
    np.savez(run / "metrics.npz", **arrays)
    strips, note = reproduce.make_strips(results.load_run(run), tmp_path / "figures")
    assert note == "" and {s.controller for s in strips if s.episode} == {"linear", "qran"}
    for s in strips:
        if s.episode is None:
            continue
        if s.controller == "linear":
            assert s.path and "; the replay's x/y/theta differ from step 1" in s.text
        else:
            assert not s.path and "not drawn, the replay with the saved networks ends otherwise" \
                in s.text and "(run: " in s.text
    # the figure the run's own invocation drew of that episode stays, said to be its
    qran = next(s for s in strips if s.controller == "qran" and s.episode)
    path = f"figures/online-2m-strip-qran-{qran.outcome}.png"
    (tmp_path / path).write_bytes(b"png of the device that made the run")
    kept = {path: (qran.episode, "seed 0, pose 0, goal at step 9")}
    again, _ = reproduce.make_strips(results.load_run(run), tmp_path / "figures", kept)
    same = next(s for s in again if s.controller == "qran" and s.episode)
    assert same.path == path and same.text == "seed 0, pose 0, goal at step 9"
    assert same.note.startswith("drawn on ") and "ends otherwise" in same.note
    other = {path: ((9, 9, 9), "another episode")}  # not the same episode: not kept
    again, _ = reproduce.make_strips(results.load_run(run), tmp_path / "figures", other)
    assert not next(s for s in again if s.controller == "qran" and s.episode).path


def test_keep_leaves_a_claim_of_the_same_config_and_reruns_a_changed_one(tiny, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(tiny, out)
    run = out / "runs" / "online-2m"
    before = (run / "metrics.npz").read_bytes()
    args = ["reproduce", *TINY, "--only", "online-2m", "--headroom-poses", "0", "--out", str(out)]
    assert cli.main([*args, "--keep"]) == 0  # no --force needed: nothing is replaced
    assert "online-2m (kinematic): kept" in capsys.readouterr().err
    assert (run / "metrics.npz").read_bytes() == before
    # another config (a learning rate, data: the tiny run's compiled programs serve): run again
    assert cli.main([*args, "--keep", "--set", "ran.eta0=0.2"]) == 0
    assert "kept" not in capsys.readouterr().err
    assert json.loads((run / "config.json").read_text())["ran"]["eta0"] == 0.2
    assert (run / "metrics.npz").read_bytes() != before


def test_a_report_names_its_output_as_a_reader_would(tmp_path, monkeypatch):
    """No host path in a report: inside the repository relative to it, elsewhere its name."""
    repo = reproduce.provenance_mod.PACKAGE_DIR.parent
    assert reproduce.output_name(repo / "reports" / "paper") == "reports/paper"
    monkeypatch.chdir(tmp_path)
    assert reproduce.output_name(tmp_path / "runs" / "x") == "runs/x"  # the working directory
    assert reproduce.output_name(Path("/somewhere/else/cpu-64")) == "cpu-64"


def test_earlier_report_of_a_directory_without_one(tmp_path):
    assert reproduce.earlier_report(tmp_path) == (None, {})
    (tmp_path / "report.json").write_text("{not json")
    assert reproduce.earlier_report(tmp_path) == (None, {})
    made = {"source": {"commit": "abc", "checkout": True}, "parts": {}}
    doc = {"provenance": {"report_only": True, "runs_made_by": made}, "claims": [
        {"strips": [{"path": "figures/r-strip-qran-success.png", "episode": [0, 1, 2],
                     "text": "seed 1, pose 2, goal at step 9"}, {"path": "", "episode": None}]}]}
    (tmp_path / "report.json").write_text(json.dumps(doc))
    assert reproduce.earlier_report(tmp_path) == (made, {
        "figures/r-strip-qran-success.png": ((0, 1, 2), "seed 1, pose 2, goal at step 9")})
