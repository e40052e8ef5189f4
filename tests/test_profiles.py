"""Named simulation profiles (envs/profiles.py): loading, and the two bases under "paper"."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from qran_jax.run import config as C
from qran_jax.run import engine
from qran_jax.tasks.docking import EnvParams
from qran_jax.tasks.docking.profiles import PROFILES

ROOT = Path(__file__).resolve().parents[1]
QUICKSTART = ROOT / "configs" / "quickstart.toml"


def test_plain_is_every_default_and_paper_changes_only_its_fields():
    plain = C.load(QUICKSTART, ["env.profile=plain"]).env
    paper = C.load(QUICKSTART, ["env.profile=paper"]).env
    assert plain == C.load(QUICKSTART).env
    assert PROFILES["plain"] == {}
    changed = {f.name for f in dataclasses.fields(EnvParams)
               if getattr(plain, f.name) != getattr(paper, f.name)}
    assert changed == set(PROFILES["paper"])
    for key, value in PROFILES["paper"].items():
        assert getattr(paper, key) == value


def test_explicit_env_keys_override_the_profile(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[env]\nprofile = "paper"\nlatency_steps = 1\n')
    cfg = C.load(path)
    assert cfg.env.latency_steps == 1 and cfg.env.dt == PROFILES["paper"]["dt"]
    assert cfg.to_dict()["env"]["profile"] == "paper"
    again = C.from_dict(cfg.to_dict())  # a run's config.json reloads to the same values
    assert again.env == cfg.env and again.env_profile == "paper"


def test_profiles_are_not_swept(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[sweep]\n"env.profile" = ["plain", "paper"]\n')
    with pytest.raises(C.ConfigError, match=r"\[sweep\] env.profile: not swept"):
        C.load(path)


@pytest.mark.slow
def test_mjx_and_kinematic_bases_agree_under_the_paper_profile():
    """The profile was fitted on the kinematic base alone; the MJX base (its own drive and head
    servos) must dock the linear controller from the same poses at a rate and in step counts of
    the same distribution: Fisher's exact test on the rates, Mann-Whitney on the steps."""
    sets = ["env.profile=paper", "experiment.seeds=4", "experiment.eval_poses=16",
            "experiment.train_episodes=0", "experiment.controllers=['linear']",
            "experiment.trajectory_seeds=0", "ran.capacity=4"]
    out = {}
    for base in ("kinematic", "mjx"):
        res = engine.run(C.load(QUICKSTART, [*sets, f"env.dynamics={base}"]), progress=False)
        o = res.eval["linear"]
        out[base] = (np.asarray(o.success[0]).ravel(), np.asarray(o.steps[0]).ravel())
    (sk, tk), (sm, tm) = out["kinematic"], out["mjx"]
    assert 0.4 < sk.mean() < 0.98 and 0.4 < sm.mean() < 0.98  # both fail sometimes, as the paper
    table = [[sk.sum(), (~sk).sum()], [sm.sum(), (~sm).sum()]]
    assert stats.fisher_exact(table).pvalue > 0.001, table
    assert stats.mannwhitneyu(tk[sk], tm[sm]).pvalue > 0.001
    assert abs(tk[sk].mean() - tm[sm].mean()) < 40  # steps, about 1.5 x the spread of one run
