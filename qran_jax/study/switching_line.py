"""Where the value signal is along the prior's switching line (docs/probes.md, "Along the line").

The behaviour policy pi (the linear prior of eq. (15) discretized to A = {-8, 8}) is bang-bang on
the sign of ``v = K_alpha alpha_hat + K_beta beta_hat`` (deg/s), so Q-RAN's data come from the
states pi drives through, and the greedy policy can copy pi only where the values of eq. (5)'s
targets rank pi's action first. ``value_probe`` measures the true gap there; this module runs it
over the settings that separate what could hide pi's line from a value learner:

- the gap's three-way sign relative to pi's action (pi strictly better / a tie, exactly / another
  action strictly better) by |v| bin, beside where the behaviour's steps lie (the |v| histogram);
- the decision period H (the first action held H steps, then pi): ``PERIODS``;
- eq. (3)'s behaviour itself (epsilon = 0.2 after the held action: Q-RAN's own data policy),
  with R rollouts per action and common random numbers: ``EXPLORING``;
- both profiles and both sensings of a claim's config (``PROFILES``, ``SENSINGS``).

Each probe writes ``DIR/runs/line-<claim>-<profile>-<sensing>-h<H>-e<epsilon>/line.json``;
``load`` reads them back and ``analyze`` condenses them into the report's table and sentence.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

PROFILES = ("plain", "paper")
SENSINGS = ("ideal", "camera")
PERIODS = (1, 3, 5, 10)  # decision periods H under pi alone, steps
EXPLORING = (0.2, (1, 10))  # eq. (3)'s epsilon (Table I) and its decision periods
ROLLOUTS = 4  # rollouts per action where a branch is random (camera noise or exploration)
NEAR = 1.0  # deg/s: |v| below this is "on the line"
FAR = 4.0  # deg/s: |v| at or above this is "away from the line"
PREFIX = "line-"


class Setting(NamedTuple):
    """One probe of a config: its profile, sensing, decision period and exploration."""

    profile: str
    sensing: str
    hold: int
    epsilon: float

    @property
    def rollouts(self) -> int:
        """R: one where the branch is deterministic (ideal sensing, no exploration)."""
        return 1 if self.sensing == "ideal" and self.epsilon == 0.0 else ROLLOUTS

    def name(self, label: str) -> str:
        """The run directory's name under ``DIR/runs``."""
        return f"{PREFIX}{label}-{self.profile}-{self.sensing}-h{self.hold}-e{self.epsilon:g}"


def settings() -> list[Setting]:
    """Every probe of one config, grouped by profile and sensing (one compile per group and R)."""
    eps, periods = EXPLORING
    return [Setting(p, s, h, e) for p in PROFILES for s in SENSINGS
            for h, e in [*((h, 0.0) for h in PERIODS), *((h, eps) for h in periods)]]


def run(label: str, config_of: Callable[[str, str], Any], runs_dir: Path, trajectories: int,
        states: int, stream=None) -> list[Path]:
    """Runs every ``settings()`` probe of a config and writes its ``line.json``.

    Args:
      label: the claim (``online-2m``), part of each run's name.
      config_of: (profile, sensing) -> the claim's resolved config with those two set.
      runs_dir: ``DIR/runs``.
      trajectories, states: N start poses and S recorded states per episode.
      stream: where the progress lines go.

    Returns:
      The paths written.
    """
    import jax

    from qran_jax.run.atomic import write_json
    from qran_jax.study import value_probe

    stream = stream or sys.stderr
    written = []
    for st in settings():
        cfg = config_of(st.profile, st.sensing)
        t0 = time.perf_counter()
        probe = jax.block_until_ready(value_probe.action_gaps(
            cfg.env, cfg.controller, cfg.qlearning.actions, cfg.qlearning.gamma,
            jax.random.key(cfg.experiment.root_seed), trajectories, states, st.hold,
            st.epsilon, st.rollouts))
        doc = {"run": st.name(label), "label": label, **st._asdict(), "rollouts": st.rollouts,
               "trajectories": trajectories, "states_per_trajectory": states,
               "start_distance_m": cfg.env.start_distance_m,
               "summary": value_probe.summarize(probe, cfg.ran.err_threshold),
               "wall_s": round(time.perf_counter() - t0, 2), "config": cfg.to_dict()}
        path = runs_dir / st.name(label) / "line.json"
        write_json(path, doc, allow_nan=False)
        written.append(path)
        near = near_line(doc["summary"])
        print(f"[line {label} {st.profile}/{st.sensing}, H = {st.hold}, epsilon = "
              f"{st.epsilon:g}] visits |v| < {NEAR:g}: {_pct(near['visits'])}; there tie "
              f"{_pct(near['tie'])}, other better {_pct(near['other_better'])} "
              f"({doc['wall_s']:.1f} s)", file=stream, flush=True)
    return written


def load(runs_dir: Path) -> list[dict[str, Any]]:
    """The ``line.json`` documents under ``runs_dir``, in ``settings()`` order."""
    docs = [json.loads(p.read_text()) for p in sorted(runs_dir.glob(f"{PREFIX}*/line.json"))]
    order = {st: i for i, st in enumerate(settings())}
    return sorted(docs, key=lambda d: (d["label"], order.get(_setting(d), len(order))))


def _setting(doc: Mapping[str, Any]) -> Setting:
    return Setting(doc["profile"], doc["sensing"], int(doc["hold"]), float(doc["epsilon"]))


def _pooled(rows: Sequence[Mapping[str, Any]], key: str) -> float | None:
    """The share ``key`` over the states of several |v| bins (weighted by their states)."""
    n = sum(r["states"] for r in rows)
    if not n or key not in rows[0]:
        return None
    return sum(r["states"] * (r[key] or 0.0) for r in rows) / n


def _region(summary: Mapping[str, Any], inside: Callable[[float, float | None], bool]
            ) -> dict[str, float | None]:
    """Visits share, states and pooled sign shares over the |v| bins that ``inside`` keeps."""
    rows = [r for r in summary["by_abs_v"] if inside(*r["range"])]
    seen = [v for v in summary["visits_by_abs_v"] if inside(*v["range"])]
    out: dict[str, float | None] = {
        "visits": sum(v["share"] for v in seen), "states": sum(r["states"] for r in rows)}
    for key in ("prior_better", "tie", "other_better", "resolved_prior_better",
                "resolved_other_better"):
        out[key] = _pooled(rows, key)
    return out


def near_line(summary: Mapping[str, Any]) -> dict[str, float | None]:
    """``_region`` of the bins below ``NEAR`` deg/s."""
    return _region(summary, lambda lo, hi: hi is not None and hi <= NEAR)


def away_from_line(summary: Mapping[str, Any]) -> dict[str, float | None]:
    """``_region`` of the bins from ``FAR`` deg/s up."""
    return _region(summary, lambda lo, hi: lo >= FAR)


class LineRow(NamedTuple):
    """One probe condensed for the report's table."""

    setting: Setting
    rollouts: int
    near: dict[str, float | None]
    away: dict[str, float | None]
    sign: dict[str, float | None]
    goal_rate: float
    length: float


def analyze(docs: Sequence[Mapping[str, Any]]) -> list[LineRow]:
    """The report's rows, one per probe, in ``load``'s order."""
    return [LineRow(_setting(d), int(d["rollouts"]), near_line(d["summary"]),
                    away_from_line(d["summary"]), d["summary"]["sign"],
                    d["summary"]["prior_goal_rate"], d["summary"]["prior_length_mean"])
            for d in docs]


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


CONSISTENT = 0.75  # pi's action better at this share of the states near the line: a sign to learn


def mechanism(rows: Sequence[LineRow]) -> str:
    """Two sentences that state what the probes measured, whichever way it came out.

    Read on the paper profile (else the first) with camera sensing at H = 1 without exploration,
    and on the plain profile with ideal sensing (no noise, no latency, no lag) for the ties.
    """
    def find(profile, sensing, hold=1, eps=0.0):
        return next((r for r in rows if r.setting == Setting(profile, sensing, hold, eps)), None)

    profile = "paper" if find("paper", "camera") else (rows[0].setting.profile if rows else "")
    cam, clean = find(profile, "camera"), find("plain", "ideal")
    text = ""
    if cam is not None:
        n = cam.near
        sign = ("pi's action is mostly the better one there" if (n["prior_better"] or 0.0)
                >= CONSISTENT else "the gap's sign there is close to a coin flip against pi's "
                "choice")
        text += (f"On the {profile} profile with camera sensing {_pct(n['visits'])} of the "
                 f"behaviour policy's steps lie within {NEAR:g} deg/s of its switching line, "
                 f"and {sign}: pi's action is better at {_pct(n['prior_better'])} of those "
                 f"states, another action at {_pct(n['other_better'])} (resolved by "
                 f"{cam.rollouts} rollouts: {_pct(n['resolved_prior_better'])} against "
                 f"{_pct(n['resolved_other_better'])}).")
    if clean is not None:
        text += (f" Without noise, latency or lag (plain profile, ideal sensing) "
                 f"{_pct(clean.near['visits'])} of the steps lie near the line, where a one-step "
                 f"deviation ties exactly at {_pct(clean.near['tie'])} of the states.")
    return text.strip()
