"""Config loading: TOML into validated frozen dataclasses, overrides, sweeps."""

from __future__ import annotations

from pathlib import Path

import pytest

from qran_jax import config as C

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
