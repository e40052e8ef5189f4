"""Provenance of a report (study/provenance.py): config hashes, versions, the tree, seeds."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import qran_jax
from qran_jax.study import provenance

REPO = Path(qran_jax.__file__).resolve().parents[1]
HAS_GIT = shutil.which("git") is not None and (REPO / ".git").exists()


def test_provenance_helpers(tmp_path, monkeypatch):
    d = {"b": [1, 2], "a": {"y": 1.5, "x": "s"}}
    want = hashlib.sha256(b'{"a":{"x":"s","y":1.5},"b":[1,2]}').hexdigest()
    assert provenance.config_hash(d) == want == provenance.config_hash(dict(reversed(d.items())))
    assert set(provenance.package_versions()) == set(provenance.VERSION_PACKAGES)
    assert provenance.package_versions()["qran_jax"] == qran_jax.__version__
    assert provenance.git_info(tmp_path) == {"commit": None, "dirty": None}  # not a repository

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(provenance.subprocess, "run", no_git)
    assert provenance.git_info(provenance.PACKAGE_DIR) == {"commit": None, "dirty": None}
    assert provenance.seed_list(3, 64) == "root_seed 3: seeds 0..63 (key_i = fold_in(key(3), i))"


def _git(cwd: Path, *args: str) -> str:
    env = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t",
           "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"}
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True,
                          env=env).stdout.strip()


def _copy_tree(dest: Path) -> Path:
    """A copy of the package and its pyproject.toml at ``dest`` (as an unpacked tarball)."""
    dest.mkdir(parents=True)
    shutil.copytree(provenance.PACKAGE_DIR, dest / "qran_jax",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", dest / "pyproject.toml")
    return dest / "qran_jax"


@pytest.mark.skipif(shutil.which("git") is None, reason="needs the git command")
def test_a_tree_inside_another_repository_names_no_commit(tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    _git(other, "init", "-q")
    (other / "README").write_text("another project\n")
    _git(other, "add", "README")
    _git(other, "commit", "-qm", "another project's commit")
    deep = _copy_tree(other / "unpacked" / "tree")  # git walks up to the other repository
    shutil.copytree(provenance.PACKAGE_DIR, other / "qran_jax",  # at its top, untracked
                    ignore=shutil.ignore_patterns("__pycache__"))
    for package in (deep, other / "qran_jax"):
        info = provenance.source_info(package)
        assert info["commit"] is None and info["dirty"] is None and info["checkout"] is False
        assert info["source_sha256"] == provenance.source_digest(provenance.PACKAGE_DIR)
        assert provenance.describe_source(info).startswith("not a git checkout; sources sha256")


def test_a_tree_outside_any_repository_is_recognizable_by_its_digest(tmp_path):
    a = _copy_tree(tmp_path / "a")
    b = _copy_tree(tmp_path / "b")
    ia, ib = provenance.source_info(a), provenance.source_info(b)
    assert ia["checkout"] is False and ia["commit"] is None
    assert ia["source_sha256"] == ib["source_sha256"]  # two copies of one tree
    (b / "learn" / "ran.py").write_text((b / "learn" / "ran.py").read_text() + "\n# edit\n")
    assert provenance.source_digest(b) != ia["source_sha256"]  # one edited byte shows


@pytest.mark.skipif(not HAS_GIT, reason="needs a git checkout of the project")
def test_the_projects_checkout_names_its_head():
    info = provenance.source_info()
    assert info["checkout"] is True
    assert info["commit"] == _git(REPO, "rev-parse", "HEAD")
    assert info["dirty"] == bool(_git(REPO, "status", "--porcelain", "--", "qran_jax",
                                      "configs", "pyproject.toml"))
    assert provenance.describe_source(info).startswith(f"git commit {info['commit']}")


def test_version_of_a_tree_on_pythonpath_comes_from_its_pyproject(tmp_path):
    """No installed distribution (an unpacked tree on PYTHONPATH): pyproject.toml's version."""
    package = _copy_tree(tmp_path / "tree")
    script = ("import importlib.metadata as m\n"
              "def missing(name):\n    raise m.PackageNotFoundError(name)\n"
              "m.version = missing\n"
              "import qran_jax\nprint(qran_jax.__file__)\nprint(qran_jax.__version__)\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True, env={**os.environ, "PYTHONPATH": str(package.parent)},
                         cwd=tmp_path).stdout.split()
    assert Path(out[0]).resolve().parent == package.resolve()
    import tomllib

    want = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    assert out[1] == want


def test_describe_source_of_old_and_unknown_records():
    assert provenance.describe_source({"commit": "abc", "dirty": False}) == (
        "git commit abc, working tree clean")
    assert provenance.describe_source({}) == "unknown (not recorded)"


@pytest.mark.skipif(shutil.which("git") is None, reason="needs the git command")
def test_a_checkout_is_dirty_by_its_sources_not_by_its_reports(tmp_path):
    package = _copy_tree(tmp_path / "repo")
    repo = package.parent
    _git(repo, "init", "-q")
    _git(repo, "add", "qran_jax", "pyproject.toml")
    _git(repo, "commit", "-qm", "the tree")
    head = _git(repo, "rev-parse", "HEAD")
    assert provenance.git_info(package) == {"commit": head, "dirty": False}
    (repo / "reports").mkdir()
    (repo / "reports" / "REPORT.md").write_text("a report written into the tree\n")
    assert provenance.git_info(package)["dirty"] is False
    (package / "cli.py").write_text((package / "cli.py").read_text() + "\n# edit\n")
    assert provenance.git_info(package) == {"commit": head, "dirty": True}
