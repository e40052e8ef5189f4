"""Provenance of a report (study/provenance.py): config hashes, versions, git, seeds."""

from __future__ import annotations

import hashlib

from qran_jax.study import provenance


def test_provenance_helpers(tmp_path, monkeypatch):
    d = {"b": [1, 2], "a": {"y": 1.5, "x": "s"}}
    want = hashlib.sha256(b'{"a":{"x":"s","y":1.5},"b":[1,2]}').hexdigest()
    assert provenance.config_hash(d) == want == provenance.config_hash(dict(reversed(d.items())))
    assert set(provenance.package_versions()) == set(provenance.VERSION_PACKAGES)
    assert provenance.git_info(tmp_path) == {"commit": None, "dirty": None}  # not a repository

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(provenance.subprocess, "run", no_git)
    assert provenance.git_info() == {"commit": None, "dirty": None}
    assert provenance.seed_list(3, 64) == "root_seed 3: seeds 0..63 (key_i = fold_in(key(3), i))"
