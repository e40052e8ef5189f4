"""The learned switching line of poly-1 RLS-TD on the prior's data and on its own episodes
(issue 43: the measured reason the own-episode learners lose success), 16 seeds, claim 1's run.

    python experiments/beyond_lines.py [RUN ...]     # RUN: a name of RUNS (default: every one)

Per run: greedy success, the angle between the learned line and the prior's (median and
quartiles over seeds, ``ladder.line_angle_deg``), the sign agreement at the behaviour's own
states (``ladder.sign_agreement``) and the learned line's offset (bias over the normal's norm).
For the SPIBB runs also, at those states, the share where SPIBB's rule keeps the prior's action
because the prior's own (cell, action) was seen fewer than N_wedge times, and the share where
it departs from the prior (``spibb.choice`` on the agents' counts at the end of training).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from qran_jax.learn import features as feat
from qran_jax.learn import qlearning, spibb
from qran_jax.run import config as C
from qran_jax.run import engine
from qran_jax.study import ladder

CONFIG = "configs/paper/online-2m.toml"
BASE = ["experiment.seeds=16", "experiment.trajectory_seeds=16", "qlearning.approximator='rls'",
        "qlearning.q_form='per_action'", "experiment.controllers=['qran']"]
OWN = ["qlearning.behaviour_after=23"]
RUNS = {"prior-23": [], "prior-300": ["experiment.train_episodes=300"],
        "own-100": ["experiment.train_episodes=100", *OWN],
        "own-300": ["experiment.train_episodes=300", *OWN],
        "fallback-300": ["experiment.train_episodes=300", *OWN,
                         "qlearning.behaviour_fallback=true"],
        "spibb-100": ["experiment.train_episodes=100", *OWN, "qlearning.behaviour_spibb=true"],
        "spibb-300": ["experiment.train_episodes=300", *OWN, "qlearning.behaviour_spibb=true"]}


def spibb_shares(cfg: C.Config, agents, probe_s: np.ndarray, probe_pi: np.ndarray
                 ) -> tuple[float, float]:
    """(share of (seed, state) where the prior's pair is rare, so SPIBB keeps the prior; share
    where SPIBB's action differs from the prior's) at the probe's states."""
    q_cfg, s = cfg.qlearning, jnp.asarray(probe_s, jnp.float32)

    def one(net, visits):
        def at(x, pi):
            q = qlearning.q_values(cfg.ran, net, q_cfg, x)
            counts = visits[spibb.cell(x, visits.shape[0])]
            return counts[pi] < q_cfg.spibb_threshold, spibb.choice(q, pi, counts,
                                                                    q_cfg.spibb_threshold) != pi
        return jax.vmap(at)(s, jnp.asarray(probe_pi))

    rare, departs = jax.vmap(one)(agents.net, agents.visits)
    n = cfg.experiment.seeds
    return float(np.mean(np.asarray(rare)[:n])), float(np.mean(np.asarray(departs)[:n]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", metavar="RUN",
                    help=f"runs to make (default: all): {', '.join(RUNS)}")
    names = ap.parse_args(argv).runs or list(RUNS)
    unknown = [n for n in names if n not in RUNS]
    if unknown:
        ap.error(f"run {unknown[0]!r}: allowed: {', '.join(RUNS)}")
    probe = ladder.probe_states(C.load(CONFIG), 32)
    fc = feat.FeatureConfig(kind="poly", degree=1)
    for name in names:
        cfg = C.load(CONFIG, BASE + RUNS[name])
        res = engine.run(cfg, progress=False)
        th = np.asarray(res.nets[0][0].theta)
        ang = ladder.line_angle_deg(th, cfg.controller, cfg.env)
        diff = th[:, 3:6] - th[:, 0:3]
        offset = np.median(diff[:, 0] / np.linalg.norm(diff[:, 1:], axis=1))
        extra_text = ""
        if cfg.qlearning.behaviour_spibb:  # the counts: the same agents trained again
            prog = engine.build(cfg)
            agents = prog.train(prog.groups[0], prog.setups(prog.groups[0]))
            rare, departs = spibb_shares(cfg, agents, probe[0], probe[2])
            extra_text = f", SPIBB keeps the prior (rare) {rare:.3f}, departs {departs:.3f}"
        print(f"{name:13s} success {np.asarray(res.eval['qran'].success).mean():.3f} "
              f"angle {np.median(ang):5.1f} [{np.percentile(ang, 25):.1f}, "
              f"{np.percentile(ang, 75):.1f}] deg, sign agreement "
              f"{ladder.sign_agreement(fc, th, *probe):.3f}, offset {offset:+.3f}{extra_text}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
