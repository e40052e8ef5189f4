"""Config loading: TOML into validated frozen dataclasses, overrides, sweeps."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from qran_jax.run import config as C

ROOT = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("path", sorted((ROOT / "configs").glob("*.toml")), ids=lambda p: p.name)
def test_shipped_configs_load(path):
    cfg = C.load(path)
    assert cfg.experiment.seeds >= 1
    assert C.conditions(cfg)


def test_defaults_are_table_one(tmp_path):
    cfg = C.load(write(tmp_path, ""))
    assert (cfg.ran.eta0, cfg.ran.tau, cfg.ran.d_min, cfg.ran.d_max) == (0.3, 50.0, 0.07, 0.7)
    assert (cfg.ran.err_threshold, cfg.ran.rho, cfg.ran.kappa) == (0.2, 2.67, 0.87)
    assert (cfg.qlearning.gamma, cfg.qlearning.epsilon0) == (0.99, 0.2)
    assert cfg.qlearning.actions == (-8.0, 8.0)
    assert cfg.supervised_ran.input_dim == 2


def test_unknown_key_suggests(tmp_path):
    with pytest.raises(C.ConfigError, match=r"\[ran\] eta_0: unknown key; did you mean eta0\?"):
        C.load(write(tmp_path, "[ran]\neta_0 = 0.1\n"))


def test_unknown_section(tmp_path):
    with pytest.raises(C.ConfigError, match=r"\[rann\]: unknown section; did you mean ran\?"):
        C.load(write(tmp_path, "[rann]\neta0 = 0.1\n"))


def test_wrong_type(tmp_path):
    with pytest.raises(C.ConfigError, match=r"\[ran\] capacity = '512': expected an integer"):
        C.load(write(tmp_path, "[ran]\ncapacity = '512'\n"))


def test_out_of_range_names_field_and_allowed(tmp_path):
    with pytest.raises(C.ConfigError, match=r"\[qlearning\] gamma = 1.5: out of range; allowed: 0\.\.1$"):
        C.load(write(tmp_path, "[qlearning]\ngamma = 1.5\n"))


def test_bad_choice_lists_allowed(tmp_path):
    with pytest.raises(C.ConfigError, match=r"basis = 'cubic': unknown; allowed: gaussian, quadratic"):
        C.load(write(tmp_path, "[ran]\nbasis = 'cubic'\n"))


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(C.ConfigError, match="not found"):
        C.load(tmp_path / "nope.toml")
    with pytest.raises(C.ConfigError, match="not valid TOML"):
        C.load(write(tmp_path, "[ran\n"))


def test_overrides(tmp_path):
    path = write(tmp_path, "[ran]\neta0 = 0.1\n")
    cfg = C.load(path, ["ran.eta0=0.2", "qlearning.prior=none", "experiment.seeds=3"])
    assert cfg.ran.eta0 == 0.2 and cfg.qlearning.prior == "none" and cfg.experiment.seeds == 3
    with pytest.raises(C.ConfigError, match="expected section.key=value"):
        C.load(path, ["eta0=0.2"])
    with pytest.raises(C.ConfigError, match="unknown section"):
        C.load(path, ["foo.eta0=0.2"])


def test_sweep_cartesian_product(tmp_path):
    path = write(tmp_path, '[sweep]\n"ran.eta0" = [0.1, 0.3]\n"qlearning.epsilon0" = [0.0, 0.1, 0.2]\n')
    conds = C.conditions(C.load(path))
    assert len(conds) == 6
    pairs = {(c.ran.eta0, c.qlearning.epsilon0) for _, c in conds}
    assert pairs == {(a, b) for a in (0.1, 0.3) for b in (0.0, 0.1, 0.2)}
    assert all(labels for labels, _ in conds)


def test_sweep_values_are_validated(tmp_path):
    with pytest.raises(C.ConfigError, match="eta0"):
        C.load(write(tmp_path, '[sweep]\n"ran.eta0" = [0.1, -1.0]\n'))
    with pytest.raises(C.ConfigError, match="not a sweep key"):
        C.load(write(tmp_path, '[sweep]\n"experiment.seeds" = [1, 2]\n'))


def test_to_dict_round_trips(tmp_path):
    cfg = C.load(write(tmp_path, "[ran]\neta0 = 0.25\n"))
    raw = cfg.to_dict()
    raw.pop("sweep")
    again = C.from_dict(raw)
    assert again == cfg


def test_controller_section_gains_and_errors(tmp_path):
    cfg = C.load(write(tmp_path, "[controller]\nk_alpha = 0.3\n"))
    assert (cfg.controller.k_alpha, cfg.controller.k_beta) == (0.3, 0.35)
    assert cfg.to_dict()["controller"] == {"k_alpha": 0.3, "k_beta": 0.35}
    with pytest.raises(C.ConfigError, match=r"\[controller\] k_p: unknown key; did you mean k_alpha"):
        C.load(write(tmp_path, "[controller]\nk_p = 0.3\n"))
    with pytest.raises(C.ConfigError, match=r"\[controller\] k_beta = 'x': expected a number"):
        C.load(write(tmp_path, "[controller]\nk_beta = 'x'\n"))
    swept = C.conditions(C.load(write(tmp_path, '[sweep]\n"controller.k_beta" = [0.2, 0.5]\n')))
    assert [c.controller.k_beta for _, c in swept] == [0.2, 0.5]


# ---------------------------------------------------------------------------------------------
# Reruns from config.json, non-finite values, sweeps, MJX consistency (issue 13)


def test_config_json_round_trips_with_sweep_and_versions(tmp_path):
    import json

    cfg = C.load(write(tmp_path, '[ran]\neta0 = 0.25\n[sweep]\n"env.position_angle_range_deg" = '
                                 '[[-20.0, 20.0], [-30, 30]]\n"ran.capacity" = [16, 32]\n'))
    path = tmp_path / "config.json"
    path.write_text(json.dumps({**cfg.to_dict(), "versions": {"jax": "0.0"},
                                "reproduce": {"claim": "basis"}}))  # qran reproduce's entry
    assert C.load(path) == cfg
    assert C.load(path, ["ran.eta0=0.3"]).ran.eta0 == 0.3
    path.write_text("[1, 2]")
    with pytest.raises(C.ConfigError, match="table of sections"):
        C.load(path)
    path.write_text('{"ran": {"eta0": NaN}}')
    with pytest.raises(C.ConfigError, match="finite"):
        C.load(path)


@pytest.mark.parametrize("text, message", [
    ("[ran]\neta0 = nan\n", r"\[ran\] eta0 = nan: expected a finite number"),
    ("[env]\ndt = inf\n", r"\[env\] dt = inf"),
    ("[qlearning]\nactions = [-8.0, -inf]\n", r"\[qlearning\] actions = -inf"),
    ("[supervised]\noutput_scale = nan\n", "output_scale"),
    ("[controller]\nk_alpha = -inf\n", "k_alpha"),
    ("[env]\nposition_angle_range_deg = [nan, 1.0]\n", "position_angle_range_deg"),
    ('[sweep]\n"ran.eta0" = [0.1, nan]\n', "eta0 = nan"),
    ("[ran]\neta0 = 1" + "0" * 400 + "\n", "expected a finite number"),
])
def test_non_finite_numbers_are_rejected(tmp_path, text, message):
    with pytest.raises(C.ConfigError, match=message):
        C.load(write(tmp_path, text))


@pytest.mark.parametrize("text, message", [
    ("[ran]\ncapacity = 4294967296\n", "out of range; allowed: a 32-bit integer"),
    ("[supervised]\noutput_scale = 0.0\n", "output_scale"),
    ('[sweep]\n"ran.eta0" = []\n', "non-empty list"),
    ('[sweep]\n"ran.eta0" = 0.1\n', "non-empty list"),
    ('[sweep]\n"experiment.seeds" = [1, 2]\n', "not a sweep key"),
    ('[sweep]\n"ran." = [1, 2]\n', "not a sweep key"),
    ('[sweep]\n"rann.eta0" = [0.1]\n', r"\[sweep\] rann.eta0: unknown section; did you mean ran\?"),
    ('[sweep]\n"ran.eta_0" = [0.1]\n', r"\[ran\] eta_0: unknown key"),
    ('[sweep]\n"ran.d_min" = [0.9]\n', "exceeds d_max"),  # with the rest of [ran]
    ('[sweep]\n"ran.d_min" = [0.1, 0.5]\n"ran.d_max" = [0.2, 0.6]\n',
     r"\[sweep\] ran.d_min = 0.5, ran.d_max = 0.2: .*exceeds d_max"),  # only together
    ("sweep = 3\n", r"sweep = 3: expected a table \(\[sweep\]\)"),
    ("[[ran]]\neta0 = 0.1\n", r"ran = \[\{'eta0': 0.1\}\]: expected a table"),
])
def test_bad_values_and_sweeps_are_rejected(tmp_path, text, message):
    with pytest.raises(C.ConfigError, match=message):
        C.load(write(tmp_path, text))


def test_set_into_a_value_that_is_not_a_table(tmp_path):
    with pytest.raises(C.ConfigError, match=r"ran = 3: expected a table"):
        C.load(write(tmp_path, "ran = 3\n"), ["ran.eta0=0.1"])
    with pytest.raises(C.ConfigError, match=r"\[rna\]: unknown section"):
        C.load(write(tmp_path, ""), ["rna.eta0=0.1"])


def test_unreadable_files(tmp_path):
    with pytest.raises(C.ConfigError, match="is a directory"):
        C.load(tmp_path)
    (tmp_path / "b.toml").write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(C.ConfigError, match="not valid UTF-8"):
        C.load(tmp_path / "b.toml")
    with pytest.raises(C.ConfigError, match="not valid TOML"):
        C.load(write(tmp_path, "a = " + "[" * 5000))


MJX = '[env]\ndynamics = "mjx"\n'


@pytest.mark.parametrize("text, message", [
    (MJX + "dt = 0.3\n", r"dt = 0.3 with dynamics = 'mjx'.*allowed: \(0, 0.2\]"),
    (MJX + '[sweep]\n"env.dt" = [0.1, 0.25]\n', "dt = 0.25 with dynamics = 'mjx'"),
    ('[env]\ndt = 0.25\n[sweep]\n"env.dynamics" = ["kinematic", "mjx"]\n', "dt = 0.25"),
    (MJX + "cam_height_m = 1.2\n", r"cam_height_m = 1.2 with dynamics = 'mjx'.*allowed: 1.15"),
    (MJX + "pan_range_deg = [-60.0, 60.0]\n", "pan_range_deg"),
    (MJX + "tilt_range_deg = [20.0, 70.0]\n", "tilt_range_deg"),
    (MJX + "pan_rate_deg_s = 120.0\n", "pan_rate_deg_s"),
    (MJX + "gripper_reach_m = 0.35\n", "camera mount"),
    (MJX + '[sweep]\n"env.table_height_m" = [0.72, 0.8]\n', "camera mount"),
])
def test_mjx_rejects_what_its_xml_fixes_and_unstable_dt(tmp_path, text, message):
    with pytest.raises(C.ConfigError, match=message):
        C.load(write(tmp_path, text))


def test_mjx_accepts_its_defaults_and_the_fields_the_xml_only_draws(tmp_path):
    cfg = C.load(write(tmp_path, MJX + "dt = 0.2\ncan_diameter_m = 0.07\ncan_to_edge_m = 0.08\n"
                                 "front_offset_m = 0.3\nstripe_length_m = 1.0\nfov_deg = 40.0\n"
                                 '[sweep]\n"env.dt" = [0.1, 0.15]\n'))
    assert cfg.env.dynamics == "mjx" and len(C.conditions(cfg)) == 2
    assert C.load(write(tmp_path, "[env]\ncam_height_m = 1.3\ndt = 0.5\n")).env.dt == 0.5


def test_mjx_constants_are_the_xmls():
    import numpy as np

    from qran_jax.tasks.docking import mjx_dynamics as md
    from qran_jax.tasks.docking import params as P

    assert (md.SUBSTEPS, md.MAX_TIMESTEP) == (P.MJX_SUBSTEPS, P.MJX_MAX_TIMESTEP)
    model = md.load_mj_model(0.1)
    lo, hi = np.rad2deg(md.head_range())
    np.testing.assert_allclose([lo[0], hi[0]], P.MJX_FIXED["pan_range_deg"], atol=1e-5)
    np.testing.assert_allclose([lo[1], hi[1]], P.MJX_FIXED["tilt_range_deg"], atol=1e-5)
    data = md.mj_init(model, np.zeros(5))
    np.testing.assert_allclose(data.cam_xpos[md.camera_id()],
                               [P.MJX_CAM_FORWARD_M, 0.0, P.MJX_FIXED["cam_height_m"]], atol=1e-9)
    assert float(P.EnvParams().cam_forward_m) == pytest.approx(P.MJX_CAM_FORWARD_M, abs=1e-6)
    for servo, joint, rate in (("pan_servo", "pan", "pan_rate_deg_s"),
                               ("tilt_servo", "tilt", "tilt_rate_deg_s")):
        slew = model.actuator(servo).forcerange[1] / model.joint(joint).damping[0]
        assert np.rad2deg(slew) == pytest.approx(P.MJX_FIXED[rate], rel=0.005)


# ---------------------------------------------------------------------------------------------
# One voice for every config error (issue 45): "[section] key = value: what is wrong; allowed:
# ...", one line, no class names, no infinite bounds, through `qran run`.

ONE_VOICE = [
    ("missing", None, "config file not found: {path}"),
    ("unknown key", "[experiment]\nseeds_count = 3\n",
     "[experiment] seeds_count: unknown key; did you mean seeds? "
     "(all keys: qran run --keys experiment)"),
    ("unknown section", "[rann]\neta0 = 0.1\n",
     "[rann]: unknown section; did you mean ran? (all sections: qran run --keys)"),
    ("wrong type", "[experiment]\nseeds = 'sixty-four'\n",
     "[experiment] seeds = 'sixty-four': expected an integer"),
    ("int out of range", "[experiment]\ntrain_episodes = -5\n",
     "[experiment] train_episodes = -5: out of range; allowed: >= 0"),
    ("int range", "[qlearning]\npoly_degree = 4\n",
     "[qlearning] poly_degree = 4: out of range; allowed: 1..3"),
    ("float out of range", "[qlearning]\ngamma = 1.5\n",
     "[qlearning] gamma = 1.5: out of range; allowed: 0..1"),
    ("float half-open", "[env]\ndropout_prob = 1.0\n",
     "[env] dropout_prob = 1.0: out of range; allowed: [0, 1)"),
    ("float positive", "[ran]\ntau = 0.0\n", "[ran] tau = 0.0: out of range; allowed: > 0"),
    ("bad name", '[env]\ndynamics = "mjxx"\n',
     "[env] dynamics = 'mjxx': unknown; allowed: kinematic, mjx"),
    ("bad task", '[env]\ntask = "cartpole"\n',
     "[env] task = 'cartpole': unknown; allowed: docking, gymnax:NAME (a gymnax environment)"),
    ("broken TOML", "[ran\n",
     "{path}: not valid TOML: Expected ']' at the end of a table declaration (at line 1, "
     "column 5)"),
]


@pytest.mark.parametrize("kind, text, message", ONE_VOICE, ids=[c[0] for c in ONE_VOICE])
def test_config_errors_speak_with_one_voice(tmp_path, capsys, kind, text, message):
    from qran_jax import cli

    path = tmp_path / "absent.toml" if text is None else write(tmp_path, text)
    assert cli.main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == f"qran: error: {message.format(path=path)}\n"
    assert "Config." not in err and "Params." not in err and "inf" not in err
    assert len(err) < 200 and not (tmp_path / "o").exists()


def test_unknown_keys_name_at_most_three_close_ones():
    with pytest.raises(C.ConfigError) as err:
        C.from_dict({"ran": {"center_": 0.1}})  # four keys start so
    assert str(err.value) == ("[ran] center_: unknown key; did you mean center_step, center_clip "
                              "or center_update? (all keys: qran run --keys ran)")
    with pytest.raises(C.ConfigError) as err:
        C.from_dict({"experiment": {"zzzqqq": 1}})
    assert str(err.value) == "[experiment] zzzqqq: unknown key (all keys: qran run --keys experiment)"


def test_run_keys_lists_sections_and_keys(capsys):
    from qran_jax import cli

    assert cli.main(["run", "--keys"]) == 0
    assert capsys.readouterr().out.split() == [*C.SECTIONS, "sweep"]
    assert cli.main(["run", "--keys", "experiment"]) == 0
    lines = capsys.readouterr().out.splitlines()
    fields = [f.name for f in dataclasses.fields(C.ExperimentConfig)]
    assert [line.partition(" = ")[0] for line in lines] == fields
    assert "seeds = 64" in lines and 'controllers = ["linear", "qran"]' in lines
    assert cli.main(["run", "--keys", "supervised_ran"]) == 0
    assert "input_dim = 2" in capsys.readouterr().out.splitlines()  # the section's own default
    assert cli.main(["run", "--keys", "env"]) == 0
    assert capsys.readouterr().out.startswith('profile = "plain"\ntask = "docking"\n')
    assert cli.main(["run", "--keys", "configs/quickstart.toml"]) == 0  # the file, not a section
    assert capsys.readouterr().out.split() == [*C.SECTIONS, "sweep"]
    assert cli.main(["run", "--keys", "experimnt"]) == 2
    assert capsys.readouterr().err == ("qran: error: [experimnt]: unknown section; did you mean "
                                       "experiment? (all sections: qran run --keys)\n")
