"""Config loading: TOML into validated frozen dataclasses, overrides, sweeps."""

from __future__ import annotations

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
    with pytest.raises(C.ConfigError, match=r"unknown key \[ran\] eta_0.*did you mean 'eta0'"):
        C.load(write(tmp_path, "[ran]\neta_0 = 0.1\n"))


def test_unknown_section(tmp_path):
    with pytest.raises(C.ConfigError, match=r"unknown section \[rann\].*did you mean 'ran'"):
        C.load(write(tmp_path, "[rann]\neta0 = 0.1\n"))


def test_wrong_type(tmp_path):
    with pytest.raises(C.ConfigError, match=r"\[ran\] capacity = '512': expected int"):
        C.load(write(tmp_path, "[ran]\ncapacity = '512'\n"))


def test_out_of_range_names_field_and_allowed(tmp_path):
    with pytest.raises(C.ConfigError, match=r"\[qlearning\].*gamma.*allowed: \[0, 1\]"):
        C.load(write(tmp_path, "[qlearning]\ngamma = 1.5\n"))


def test_bad_choice_lists_allowed(tmp_path):
    with pytest.raises(C.ConfigError, match=r"basis.*allowed: gaussian, quadratic"):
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
    with pytest.raises(C.ConfigError, match="sweeps take keys"):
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
    with pytest.raises(C.ConfigError, match=r"unknown key \[controller\] k_p.*allowed: k_alpha"):
        C.load(write(tmp_path, "[controller]\nk_p = 0.3\n"))
    with pytest.raises(C.ConfigError, match=r"\[controller\] k_beta = 'x': expected float"):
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
    ("[ran]\ncapacity = 4294967296\n", "32-bit integers"),
    ("[supervised]\noutput_scale = 0.0\n", "output_scale"),
    ('[sweep]\n"ran.eta0" = []\n', "non-empty list"),
    ('[sweep]\n"ran.eta0" = 0.1\n', "non-empty list"),
    ('[sweep]\n"experiment.seeds" = [1, 2]\n', "sweeps take keys"),
    ('[sweep]\n"ran." = [1, 2]\n', "sweeps take keys"),
    ('[sweep]\n"ran.eta_0" = [0.1]\n', r"unknown key \[ran\] eta_0"),
    ('[sweep]\n"ran.d_min" = [0.9]\n', "exceeds d_max"),  # with the rest of [ran]
    ('[sweep]\n"ran.d_min" = [0.1, 0.5]\n"ran.d_max" = [0.2, 0.6]\n',
     r"\[sweep\] ran.d_min = 0.5, ran.d_max = 0.2: .*exceeds d_max"),  # only together
    ("sweep = 3\n", r"\[sweep\] must be a table"),
    ("[[ran]]\neta0 = 0.1\n", r"\[ran\] must be a table"),
])
def test_bad_values_and_sweeps_are_rejected(tmp_path, text, message):
    with pytest.raises(C.ConfigError, match=message):
        C.load(write(tmp_path, text))


def test_set_into_a_value_that_is_not_a_table(tmp_path):
    with pytest.raises(C.ConfigError, match=r"\[ran\] must be a table"):
        C.load(write(tmp_path, "ran = 3\n"), ["ran.eta0=0.1"])
    with pytest.raises(C.ConfigError, match="unknown section 'rna'"):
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
    (MJX + "dt = 0.3\n", r"dt = 0.3 with dynamics = 'mjx'.*allowed: 0 < dt <= 0.2"),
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
