"""The study "beyond" (configs/studies/beyond.toml) as a table and a figure: per part, greedy
success and steps at each learning-curve point and at the end of training, with 95 % intervals,
the behaviour policy and the linear controller as references (issue 43, item 5).

    python experiments/beyond_table.py DIR        # DIR: a `qran reproduce --only beyond` output

Prints a Markdown table and writes DIR/beyond.json and DIR/figures/beyond-curves.png
(atomically).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from qran_jax.base.numfmt import value_ci
from qran_jax.base.stats import rate_stats, steps_stats
from qran_jax.run.atomic import write_json


def part_points(run: Path) -> dict:
    """One part's greedy outcomes at each point (eval_at, then the end) and its references."""
    cfg = json.loads((run / "config.json").read_text())
    exp = cfg["experiment"]
    with np.load(run / "metrics.npz") as z:
        k = z["curve_qran_success"].shape[2] if "curve_qran_success" in z.files else 0
        goal = [z["curve_qran_success"][0, :, i] for i in range(k)]
        steps = [z["curve_qran_steps"][0, :, i] for i in range(k)]
        goal.append(z["eval_qran_success"][0])
        steps.append(z["eval_qran_steps"][0])
        refs = {c: (z[f"eval_{c}_success"][0], z[f"eval_{c}_steps"][0])
                for c in ("linear_discrete", "linear") if f"eval_{c}_success" in z.files}
        basis = z["train_neurons"][0].mean(0)
    episodes = [*exp.get("eval_at", ()), exp["train_episodes"]]
    points = [{"episodes": e, "rate": rate_stats(g), "steps": steps_stats(g, s.astype(float))}
              for e, g, s in zip(episodes, goal, steps, strict=True)]
    return {"part": run.name.removeprefix("beyond-"), "points": points,
            "refs": {c: {"rate": rate_stats(g), "steps": steps_stats(g, s.astype(float))}
                     for c, (g, s) in refs.items()},
            "basis_mean": [float(basis[e - 1]) for e in episodes]}


def cell(point: dict) -> str:
    r, st = point["rate"], point["steps"]
    steps = "-" if st.get("mean") is None or not np.isfinite(st["mean"]) else f"{st['mean']:.0f}"
    return f"{value_ci(r['rate'], r['ci'])} in {steps}"


def references(parts: list[dict]) -> dict:
    """The references of the part that evaluated the most of them (the faithful one)."""
    return max((p["refs"] for p in parts), key=len)


def table(parts: list[dict]) -> str:
    """A Markdown row per part: its outcome at each episode count any part was evaluated at."""
    eps = sorted({q["episodes"] for p in parts for q in p["points"]})
    head = "| part | " + " | ".join(f"{e} episodes" for e in eps) + " |"
    rows = [head, "|" + "---|" * (len(eps) + 1)]
    for p in parts:
        at = {q["episodes"]: cell(q) for q in p["points"]}
        rows.append(f"| {p['part']} | " + " | ".join(at.get(e, "") for e in eps) + " |")
    refs = references(parts)
    for name, label in (("linear_discrete", "behaviour policy"), ("linear", "linear")):
        if name in refs:
            rows.append(f"| {label} (reference) | {cell(refs[name])} |" + " |" * (len(eps) - 1))
    return "\n".join(rows)


def figure(parts: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(11, 4))
    for p in parts:
        e = [q["episodes"] for q in p["points"]]
        r = [q["rate"]["rate"] for q in p["points"]]
        lo = [q["rate"]["ci"][0] for q in p["points"]]
        hi = [q["rate"]["ci"][1] for q in p["points"]]
        line = ax_r.plot(e, r, marker="o", label=p["part"])[0]
        ax_r.fill_between(e, lo, hi, color=line.get_color(), alpha=0.15)
        s = [q["steps"].get("mean") for q in p["points"]]
        ax_s.plot(e, [np.nan if v is None else v for v in s], marker="o", color=line.get_color())
    ref = references(parts).get("linear_discrete")
    if ref is not None:
        ax_r.axhline(ref["rate"]["rate"], color="k", ls="--", lw=1, label="behaviour policy")
        ax_s.axhline(ref["steps"]["mean"], color="k", ls="--", lw=1)
    ax_r.set(xlabel="training episodes", ylabel="greedy success", ylim=(-0.02, 1.02))
    ax_s.set(xlabel="training episodes", ylabel="steps of successful episodes")
    ax_r.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    a = ap.parse_args(argv)
    runs = sorted((a.dir / "runs").glob("beyond-*"))
    if not runs:
        print(f"beyond_table: no runs/beyond-* in {a.dir}", file=sys.stderr)
        return 2
    parts = [part_points(r) for r in runs]
    print(table(parts))
    write_json(a.dir / "beyond.json", {"parts": parts}, default=float)
    figure(parts, a.dir / "figures" / "beyond-curves.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
