"""The learned switching line of poly-1 RLS-TD on the prior's data and on its own episodes
(issue 43: the measured reason the own-episode learners lose success), 16 seeds, claim 1's run.

    python experiments/beyond_lines.py

Per run: greedy success, the angle between the learned line and the prior's (median and
quartiles over seeds, ``ladder.line_angle_deg``), the sign agreement at the behaviour's own
states (``ladder.sign_agreement``) and the learned line's offset (bias over the normal's norm).
"""

from __future__ import annotations

import numpy as np

from qran_jax.learn import features as feat
from qran_jax.run import config as C
from qran_jax.run import engine
from qran_jax.study import ladder

CONFIG = "configs/paper/online-2m.toml"
BASE = ["experiment.seeds=16", "experiment.trajectory_seeds=16", "qlearning.approximator='rls'",
        "qlearning.q_form='per_action'", "experiment.controllers=['qran']"]
RUNS = {"prior-23": [], "prior-300": ["experiment.train_episodes=300"],
        "own-100": ["experiment.train_episodes=100", "qlearning.behaviour_after=23"],
        "own-300": ["experiment.train_episodes=300", "qlearning.behaviour_after=23"],
        "fallback-300": ["experiment.train_episodes=300", "qlearning.behaviour_after=23",
                         "qlearning.behaviour_fallback=true"]}


def main() -> int:
    probe = ladder.probe_states(C.load(CONFIG), 32)
    fc = feat.FeatureConfig(kind="poly", degree=1)
    for name, extra in RUNS.items():
        cfg = C.load(CONFIG, BASE + extra)
        res = engine.run(cfg, progress=False)
        th = np.asarray(res.nets[0][0].theta)
        ang = ladder.line_angle_deg(th, cfg.controller, cfg.env)
        diff = th[:, 3:6] - th[:, 0:3]
        offset = np.median(diff[:, 0] / np.linalg.norm(diff[:, 1:], axis=1))
        print(f"{name:13s} success {np.asarray(res.eval['qran'].success).mean():.3f} "
              f"angle {np.median(ang):5.1f} [{np.percentile(ang, 25):.1f}, "
              f"{np.percentile(ang, 75):.1f}] deg, sign agreement "
              f"{ladder.sign_agreement(fc, th, *probe):.3f}, offset {offset:+.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
