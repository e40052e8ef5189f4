"""Re-measures the paper's controllers on a simulation profile (issue 9, item 5).

For each profile and base it runs two jobs from ``configs/quickstart.toml``: at 2 m the linear
controller against Q-RAN bootstrapped by it (25 training episodes), and at 4 m the layered
architecture of Section V-B (the linear controller, the supervised RAN controller fitted to it,
and Q-RAN bootstrapped by the RAN controller). It prints and writes a table with the paper's
numbers beside the simulation's (success rate with its seed-bootstrap CI, steps over successes)
and the action-gap probe's summary of the profile (``value_probe``).

Usage:
  python experiments/remeasure.py --profiles plain,paper --dynamics kinematic --seeds 64
  python experiments/remeasure.py --profiles plain,paper --dynamics kinematic,mjx --seeds 256
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from benchutil import REPO, device_info

from qran_jax.run import config, engine, results
from qran_jax.run.atomic import atomic_dir
from qran_jax.study import calibration, value_probe

CONFIG = REPO / "configs" / "quickstart.toml"
JOBS = {  # name -> (start distance m, overrides)
    "2m": (2.0, ["qlearning.prior=linear", "experiment.controllers=['linear', 'qran']"]),
    "4m": (4.0, ["qlearning.prior=ran", "experiment.controllers=['linear', 'ran', 'qran']"]),
}
PAPER = {("2m", "linear"): calibration.PAPER_LINEAR[2.0], ("4m", "linear"):
         calibration.PAPER_LINEAR[4.0], ("4m", "ran"): calibration.PAPER_RAN[4.0]}
PAPER_QRAN = {"2m": "10/10, 405 +- 12", "4m": "10/10, 518 +- 19"}


def run_job(profile: str, dynamics: str, job: str, seeds: int, poses: int) -> dict:
    """One job's summary: per controller success, CI, steps; Q-RAN's neurons."""
    dist, sets = JOBS[job]
    cfg = config.load(CONFIG, [f"env.profile={profile}", f"env.dynamics={dynamics}",
                               f"env.start_distance_m={dist}", f"experiment.seeds={seeds}",
                               f"experiment.eval_poses={poses}", "experiment.trajectory_seeds=0",
                               *sets])
    t0 = time.perf_counter()
    summary = results.summarize(engine.run(cfg, progress=True))[0]
    return dict(profile=profile, dynamics=dynamics, job=job, seeds=seeds, poses=poses,
                wall_s=time.perf_counter() - t0, eval=summary["eval"], train=summary["train"])


def probe_profile(profile: str, dynamics: str) -> dict:
    """The action-gap probe's summary on the profile (camera sensing, 2 m, 32 x 9 states)."""
    import jax

    cfg = config.load(CONFIG, [f"env.profile={profile}", f"env.dynamics={dynamics}"])
    probe = value_probe.action_gaps(cfg.env, cfg.controller, cfg.qlearning.actions,
                                    cfg.qlearning.gamma, jax.random.key(0), 32, 9)
    return value_probe.summarize(probe, cfg.ran.err_threshold)


def _cell(ev: dict) -> str:
    lo, hi = ev["success_ci95"]
    steps = "-" if ev["steps_mean"] is None else f"{ev['steps_mean']:.0f} +- {ev['steps_std']:.0f}"
    return f"{ev['success_rate']:.3f} [{lo:.3f}, {hi:.3f}], {steps}"


def table(rows: list[dict], probes: dict) -> str:
    """Markdown: one row per (profile, base, job, controller), the paper's number beside."""
    out = ["| profile | base | start | controller | success [95% CI], steps | paper (10 trials) |"
           " neurons (Q-RAN) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        for name, ev in r["eval"].items():
            paper = PAPER.get((r["job"], name))
            ref = (f"{paper.successes}/10, {paper.steps_mean:.0f} +- {paper.steps_sd:.0f}"
                   if paper else PAPER_QRAN[r["job"]] if name == "qran" else "-")
            neurons = r["train"].get("final_neurons_mean") if name == "qran" else None
            out.append(f"| {r['profile']} | {r['dynamics']} | {r['job']} | {name} | {_cell(ev)} "
                       f"| {ref} | {'-' if neurons is None else f'{neurons:.0f}'} |")
    out += ["", "| profile | base | median abs gap | 90% | max | share > 1e-3 | share > 0.2 |",
            "|---|---|---|---|---|---|---|"]
    for (profile, dyn), s in probes.items():
        out.append(f"| {profile} | {dyn} | {s['median_abs_gap']:.2g} | {s['q90_abs_gap']:.2g} | "
                   f"{s['max_abs_gap']:.2g} | {s['share_abs_gap_above_step_cost']:.2f} | "
                   f"{s['share_abs_gap_above_err_threshold']:.2f} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--profiles", default="plain,paper")
    p.add_argument("--dynamics", default="kinematic")
    p.add_argument("--jobs", default="2m,4m")
    p.add_argument("--seeds", type=int, default=64)
    p.add_argument("--poses", type=int, default=10)
    p.add_argument("--no-probe", action="store_true")
    p.add_argument("--out", type=Path, default=REPO / "runs" / "remeasure")
    p.add_argument("--force", action="store_true")
    a = p.parse_args(argv)
    rows, probes = [], {}
    for profile in a.profiles.split(","):
        for dyn in a.dynamics.split(","):
            for job in a.jobs.split(","):
                rows.append(run_job(profile, dyn, job, a.seeds, a.poses))
                print(f"[remeasure] {profile}/{dyn}/{job}: {rows[-1]['wall_s']:.0f} s",
                      file=sys.stderr, flush=True)
            if not a.no_probe:
                probes[(profile, dyn)] = probe_profile(profile, dyn)
    text = table(rows, probes)
    print(text)
    with atomic_dir(a.out, a.force) as tmp:
        (tmp / "remeasure.md").write_text(text + "\n")
        (tmp / "remeasure.json").write_text(json.dumps(results.json_safe(dict(
            device=device_info(), argv=sys.argv[1:], rows=rows,
            probes={f"{k[0]}/{k[1]}": v for k, v in probes.items()})), indent=2))
    print(f"wrote {a.out}/remeasure.md, remeasure.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
