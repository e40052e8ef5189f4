"""Synthetic run directories in the layout of docs/outputs.md (no engine: seconds), for the tests
of the claims, REPORT.md and the figures. Not a test module; the tests import it by name."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

TRAJ_L = 60


def make_run(path: Path, name: str = "run", controllers=("linear", "qran"), rates=None,
             steps=None, n_cond: int = 1, sweep: dict | None = None, seeds: int = 12,
             poses: int = 6, episodes: int = 23, traj_seeds: int = 2, prior: str = "linear",
             first_goal_p: float = 0.9, timing: list | None = None, seed: int = 0) -> Path:
    """Writes config.json, metrics.npz and summary.json of a fake run.

    ``rates[c][ctrl]`` and ``steps[c][ctrl]`` set each condition's success probability and mean
    steps (default 0.5 and 450).
    """
    rng = np.random.default_rng(seed)
    rates = rates or [{c: 0.5 for c in controllers}] * n_cond
    steps = steps or [{c: 450.0 for c in controllers}] * n_cond
    c_, s_, e_ = n_cond, seeds, episodes
    arrays = {
        "train_success": rng.random((c_, s_, e_)) < first_goal_p,
        "train_steps": rng.integers(100, 600, (c_, s_, e_)).astype(np.int32),
        "train_ret": rng.normal(-0.3, 0.2, (c_, s_, e_)).astype(np.float32),
        "train_neurons": np.cumsum(rng.integers(0, 3, (c_, s_, e_)), -1).astype(np.int32),
        "train_examples": np.cumsum(rng.integers(300, 600, (c_, s_, e_)), -1).astype(np.int32),
        "train_saturated": np.zeros((c_, s_, e_), bool),
        "train_diverged": np.zeros((c_, s_, e_), bool),
        "traj_fields": np.asarray(("x_mm", "y_mm", "theta_deg", "alpha_deg", "beta_deg",
                                   "v_rot_deg_s")),
    }
    for ctrl in controllers:
        success = np.stack([rng.random((s_, poses)) < rates[c][ctrl] for c in range(c_)])
        st = np.stack([rng.normal(steps[c][ctrl], 10.0, (s_, poses)) for c in range(c_)])
        arrays[f"eval_{ctrl}_success"] = success
        arrays[f"eval_{ctrl}_steps"] = np.clip(st, 1, None).astype(np.int32)
        arrays[f"eval_{ctrl}_failure"] = np.where(success, 0, 3).astype(np.int32)
        t = np.linspace(0, 1, TRAJ_L)
        traj = np.zeros((c_, traj_seeds, poses, TRAJ_L, 6), np.float32)
        traj[..., 0] = -2000 + 1700 * t
        traj[..., 1] = 100 * (1 - t) * rng.normal(size=(c_, traj_seeds, poses, 1))
        traj[..., 3] = 20 * (1 - t)
        traj[..., 4] = 5 * np.sin(9 * t)
        traj[..., 5] = np.where(rng.random((c_, traj_seeds, poses, TRAJ_L)) < 0.5, -8.0, 8.0)
        mask = np.ones((c_, traj_seeds, poses, TRAJ_L), bool)
        mask[..., -5:] = False
        arrays[f"traj_{ctrl}"], arrays[f"traj_{ctrl}_mask"] = traj, mask
    g = 7
    arrays.update({"policy_q_grid": rng.normal(size=(c_, traj_seeds, g, g, 2)).astype(np.float32),
                   "policy_grid_alpha_deg": np.linspace(-80, 80, g).astype(np.float32),
                   "policy_grid_beta_deg": np.linspace(-60, 60, g).astype(np.float32),
                   "policy_agreement": np.full((c_, traj_seeds), 0.5, np.float32),
                   "policy_centres_outside": np.zeros((c_, s_), np.float32)})
    config = {"experiment": {"name": name, "seeds": s_, "eval_poses": poses, "root_seed": 0,
                             "train_episodes": e_},
              "env": {"profile": "plain", "dynamics": "kinematic", "can_to_edge_m": 0.06},
              "qlearning": {"prior": prior, "actions": [-8.0, 8.0]},
              "controller": {"k_alpha": 0.25, "k_beta": 0.35}, "sweep": sweep or {}}
    if timing is not None:
        config["reproduce"] = {"groups": timing, "config_hash": "0" * 64, "wall_s": 1.0,
                               "dynamics": "kinematic", "profile": "plain"}
    path.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path / "metrics.npz", **arrays)
    (path / "config.json").write_text(json.dumps(config))
    (path / "summary.json").write_text(json.dumps(
        [{"condition": c, "train": {"policy_agreement_mean": 0.5}} for c in range(c_)]))
    return path


def claim_runs(root: Path) -> dict[str, Path]:
    """One run directory per claim of Section V under ``root``, each with known answers (the
    online and layered runs as the paper reports them; the basis run 50% faster with the
    quadratic basis)."""
    timing = [{"conditions": [0], "train_s": 2.0, "agent_steps": 1000, "steady_s_per_step": 1e-3,
               "chunk_s": [1.0, 1.1, 0.9, 1.0]},
              {"conditions": [1], "train_s": 1.0, "agent_steps": 1000, "steady_s_per_step": 5e-4,
               "chunk_s": [0.5, 0.55, 0.45, 0.5]}]
    return {
        "online-2m": make_run(root / "online-2m", "online-2m",
                              rates=[{"linear": 0.8, "qran": 1.0}],
                              steps=[{"linear": 458.0, "qran": 405.0}]),
        "no-bootstrap": make_run(root / "no-bootstrap", "no-bootstrap", ("qran",), prior="none",
                                 first_goal_p=0.03),
        "layered-4m": make_run(root / "layered-4m", "layered-4m", ("linear", "ran", "qran"),
                               rates=[{"linear": 0.7, "ran": 0.9, "qran": 1.0}],
                               steps=[{"linear": 685.0, "ran": 618.0, "qran": 518.0}],
                               seeds=40),
        "action-set": make_run(root / "action-set", "action-set", ("qran",), n_cond=2,
                               sweep={"qlearning.actions": [[-8.0, 8.0],
                                                            [-8.0, -4.0, 0.0, 4.0, 8.0]]}),
        "basis": make_run(root / "basis", "basis", ("qran",), n_cond=2,
                          sweep={"ran.basis": ["gaussian", "quadratic"]}, timing=timing),
    }
