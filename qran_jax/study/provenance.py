"""Provenance of a report: what produced its numbers (REPORT.md's "Provenance", report.json).

The tree that ran (``source_info``: the git commit and whether the working tree was dirty where
the package is a checkout of this project, else "not a git checkout", and a digest of the
package's sources either way), the versions of the packages the results
depend on, the JAX device, the XLA flags and the host CPU (``cpu_target``), the sha256 of each
run's canonical config and its seeds in words.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import qran_jax
from qran_jax.run import cpu_target

PACKAGE_DIR = Path(qran_jax.__file__).resolve().parent


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace (the input of ``config_hash``)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=list)


def config_hash(config_dict: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of ``Config.to_dict()``."""
    return hashlib.sha256(canonical_json(config_dict).encode()).hexdigest()


# What the numbers depend on, relative to the repository: "dirty" means one of these differs
# from HEAD (a report written into reports/ does not make its own tree dirty).
SOURCE_PATHS = (":/qran_jax", ":/configs", ":/pyproject.toml")


def git_info(package_dir: str | os.PathLike) -> dict[str, Any]:
    """{"commit": HEAD or None, "dirty": the package, configs/ or pyproject.toml differ from
    HEAD (``SOURCE_PATHS``), or None without git}.

    Only a checkout of this project counts: ``package_dir`` (the ``qran_jax`` directory) must be
    tracked at the top level of the repository whose work tree holds it. A tree unpacked inside
    another repository (git walks up to it) or outside any gives ``{"commit": None, ...}``.
    """
    package_dir = Path(package_dir).resolve()

    def run(*args: str) -> str | None:
        try:
            proc = subprocess.run(["git", "-C", str(package_dir), *args], capture_output=True,
                                  text=True, timeout=20)
        except (OSError, subprocess.SubprocessError):
            return None
        return proc.stdout if proc.returncode == 0 else None

    top = run("rev-parse", "--show-toplevel")
    if top is None or Path(top.strip()).resolve() != package_dir.parent:
        return {"commit": None, "dirty": None}
    if run("ls-files", "--error-unmatch", "__init__.py") is None:  # untracked: not this project
        return {"commit": None, "dirty": None}
    commit = run("rev-parse", "HEAD")
    status = run("status", "--porcelain", "--", *SOURCE_PATHS) if commit else None
    return {"commit": commit.strip() if commit else None,
            "dirty": None if status is None else bool(status.strip())}


def source_digest(package_dir: str | os.PathLike) -> str:
    """sha256 over the package's Python sources (relative path and bytes, in path order): the
    same for two copies of one tree, whether or not either is a git checkout."""
    package_dir = Path(package_dir)
    h = hashlib.sha256()
    for path in sorted(package_dir.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        h.update(path.relative_to(package_dir).as_posix().encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()


def source_info(package_dir: str | os.PathLike = PACKAGE_DIR) -> dict[str, Any]:
    """What tree produced the results: ``git_info`` of the package's checkout (``commit`` None
    where it is not one: ``checkout`` False) and the ``source_digest`` of its sources."""
    git = git_info(package_dir)
    return {**git, "checkout": git["commit"] is not None,
            "source_sha256": source_digest(package_dir)}


def describe_source(source: Mapping[str, Any]) -> str:
    """One line for REPORT.md: the commit and whether the tree was dirty, or that the tree was
    not a git checkout; then the sources' digest where recorded."""
    digest = source.get("source_sha256")
    tail = f"; sources sha256 `{digest[:16]}`" if digest else ""
    if source.get("commit") and source.get("checkout") is False:  # recorded by hand
        return f"the tree of git commit {source['commit']}, not a git checkout{tail}"
    if source.get("commit"):
        dirty = source.get("dirty")
        state = "" if dirty is None else f", working tree {'dirty' if dirty else 'clean'}"
        return f"git commit {source['commit']}{state}{tail}"
    if source.get("checkout") is False or digest:
        return f"not a git checkout{tail}"
    return "unknown (not recorded)"


VERSION_PACKAGES = ("qran_jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "optax", "numpy", "scipy",
                    "matplotlib")


def package_versions() -> dict[str, str | None]:
    """Versions of the packages the results depend on (None if not installed); qran_jax's is
    ``qran_jax.__version__`` (package metadata, else pyproject.toml)."""
    out: dict[str, str | None] = {"qran_jax": qran_jax.__version__}
    for name in VERSION_PACKAGES[1:]:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def device_info() -> dict[str, Any]:
    """The JAX device the runs used, the XLA flags and the host CPU (``cpu_target``)."""
    import jax

    dev = jax.devices()[0]
    return {"device_kind": dev.device_kind, "platform": dev.platform,
            "device_count": jax.device_count(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "cpu": cpu_target.fingerprint()}


def seed_list(root_seed: int, seeds: int) -> str:
    """The seeds of a run in words (``engine.make_setups``: key i = fold_in(key(root), i))."""
    return f"root_seed {root_seed}: seeds 0..{seeds - 1} (key_i = fold_in(key({root_seed}), i))"
