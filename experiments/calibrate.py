"""Calibrates the simulation on the linear controller against the paper's 2 m and 4 m trials.

Runs a calibration config (its ``[sweep]`` has ``"env.start_distance_m" = [2.0, 4.0]`` and any
``env.*`` axes; ``experiment.train_episodes = 0``, ``experiment.controllers = ["linear"]``) with
``engine.run``, pairs each grid point's 2 m and 4 m conditions, scores them by
``qran_jax.study.calibration.RULE``, prints the top 10 rows and writes DIR atomically (a temporary
sibling directory renamed into place): ``calibration.json``, ``calibration.md`` and
``figures/<field>.png`` (one per swept field other than the distance). See docs/calibration.md.

Episodes per grid point and distance = seeds x poses: every seed evaluates the same ``--poses``
start poses; with no training the seeds differ only in image noise, so prefer many poses.

Usage:
  python experiments/calibrate.py configs/calibration/today.toml --seeds 8 --poses 32
  python experiments/calibrate.py CONFIG --seeds 256 --poses 16 --out DIR --force   # on a GPU
  python experiments/calibrate.py --from DIR            # re-render calibration.md and figures

Bad input (a config without the distance axis, an unknown key, an existing DIR without --force)
exits with status 2 and one line on stderr, and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import benchutil  # noqa: F401  (puts the repository on sys.path)

from qran_jax.run.atomic import atomic_dir
from qran_jax.study import calibration as cal

DEFAULT_SEEDS, DEFAULT_POSES = 16, 64
TOP = 10


def _log(msg: str) -> None:
    print(f"[calibrate] {msg}", file=sys.stderr, flush=True)


def render_markdown(payload: Mapping[str, Any]) -> str:
    """calibration.md: the run, the rule, the picked profile and the table sorted by score."""
    fields = payload["fields"]
    picked = payload["picked"]
    held = "; ".join(f"{d:g} m: {r.successes}/{r.trials}, {r.steps_mean:.0f} ± {r.steps_sd:.0f} "
                     f"steps ({r.source})" for d, r in cal.PAPER_RAN.items())
    flags = ", ".join(
        f"{p['distance_m']:g} m: success {'inside' if p['success_inside_ci95'] else 'outside'} "
        f"the paper's 95% CI, steps {'within' if p['steps_within_sd'] else 'outside'} ± sd"
        for p in picked["by_distance"])
    lines = [
        f"# Calibration: {payload['config']['experiment']['name']}",
        "",
        f"Linear controller (eq. 15), {payload['episodes_per_point']} episodes per grid point and "
        f"distance ({payload['seeds']} seeds x {payload['poses']} shared start poses), "
        f"{len(payload['rows'])} grid points, device {payload['device']}, "
        f"{payload['wall_s']:.0f} s wall.",
        "",
        f"Rule: {payload['rule']}",
        "",
        f"Picked: **{picked['label'] or '(the one point)'}**, score "
        f"{cal.format_number(picked['score'], '.2f') if picked['scored'] else 'unscored'} "
        f"({flags}).",
        "",
        f"Held out, not fitted (supervised RAN controller): {held}.",
        "",
        "Success: rate over episodes (✗: outside the paper's 95% Clopper-Pearson interval). "
        "Steps: mean ± std over successful episodes (✗: mean outside the paper's mean ± sd). "
        "z: as in the rule.",
        "",
        cal.markdown_table(payload["rows"], fields),
        "",
    ]
    return "\n".join(lines)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def render_figure(payload: Mapping[str, Any], field: str, path: Path) -> None:
    """figures/<field>.png: success rate and step means at each distance against ``field``.

    Every other swept field is held at the picked point's values. The paper's 95% CI (success)
    and mean +- sd (steps) are drawn as bands; the picked value as a dotted vertical line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picked = payload["picked"]
    values = payload["config"]["sweep"].get(field)
    rows = cal.slice_rows(payload["rows"], field, picked["labels"], values)
    xs_raw = [r["labels"][field] for r in rows]
    numeric = all(_is_number(v) for v in xs_raw)
    xs = [float(v) for v in xs_raw] if numeric else list(range(len(rows)))
    x_pick = next(x for x, r in zip(xs, rows, strict=True) if r["labels"] == picked["labels"])
    colors = {2.0: "tab:blue", 4.0: "tab:orange"}

    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(11, 4.2))
    for d, ref in cal.PAPER_LINEAR.items():
        color = colors.get(d)
        parts = [next(p for p in r["by_distance"] if math.isclose(p["distance_m"], d))
                 for r in rows]
        lo, hi = ref.ci95()
        ax_s.axhspan(lo, hi, color=color, alpha=0.12,
                     label=f"paper {d:g} m: {ref.successes}/{ref.trials}, 95% CI")
        ax_s.axhline(ref.rate, color=color, lw=0.8, ls="--")
        ax_s.plot(xs, [p["success_rate"] for p in parts], "o-", color=color,
                  label=f"simulated {d:g} m")
        ax_t.axhspan(ref.steps_mean - ref.steps_sd, ref.steps_mean + ref.steps_sd, color=color,
                     alpha=0.12, label=f"paper {d:g} m: {ref.steps_mean:.0f} ± {ref.steps_sd:.0f}")
        ax_t.axhline(ref.steps_mean, color=color, lw=0.8, ls="--")
        means = [p["steps_mean"] if p["steps_mean"] is not None else math.nan for p in parts]
        stds = [p["steps_std"] if p["steps_std"] is not None else math.nan for p in parts]
        ax_t.errorbar(xs, means, yerr=stds, fmt="o-", color=color, capsize=3,
                      label=f"simulated {d:g} m (± std)")
    for ax in (ax_s, ax_t):
        ax.axvline(x_pick, color="grey", ls=":", lw=1, label="picked point")
        ax.set_xlabel(cal.axis_label(field))
        if not numeric:
            ax.set_xticks(xs, [cal.format_value(v) for v in xs_raw])
            ax.set_xlim(-0.5, len(xs) - 0.5)
        elif len(xs) <= 12:
            ax.set_xticks(xs, [cal.format_value(v) for v in xs_raw])
        ax.grid(alpha=0.3)
    ax_s.set_ylim(-0.03, 1.03)
    ax_s.set_ylabel("success rate (linear controller)")
    ax_t.set_ylabel("steps to goal, mean over successes (steps)")
    ax_s.legend(fontsize=7, loc="best")
    ax_t.legend(fontsize=7, loc="best")
    held = cal.label_text({k: v for k, v in picked["labels"].items() if k != field})
    fig.suptitle(f"{field}: {payload['episodes_per_point']} episodes per point "
                 f"({payload['seeds']} seeds x {payload['poses']} poses)"
                 + (f"; held at {held}" if held else ""), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(out: Path, payload: Mapping[str, Any], force: bool,
                  replace_self: bool = False) -> list[str]:
    """Writes calibration.json, calibration.md and figures/*.png into ``out`` atomically."""
    from qran_jax.run.results import json_safe

    names = ["calibration.json", "calibration.md"]
    with atomic_dir(out, force or replace_self) as tmp:
        (tmp / "calibration.json").write_text(json.dumps(json_safe(payload), indent=2))
        (tmp / "calibration.md").write_text(render_markdown(payload))
        (tmp / "figures").mkdir()
        for field in payload["fields"]:
            name = f"figures/{cal.short_name(field)}.png"
            render_figure(payload, field, tmp / name)
            names.append(name)
    return names


def calibrate(args: argparse.Namespace) -> int:
    """Runs the calibration grid and writes its outputs."""
    import jax

    from qran_jax.run import config as cfg_mod
    from qran_jax.run import engine, results

    overrides = [f"experiment.seeds={args.seeds}", f"experiment.eval_poses={args.poses}",
                 *(args.set or [])]
    config = cfg_mod.load(args.config, overrides)
    cal.check_config(config.experiment, config.sweep)
    out = Path(args.out) if args.out else Path("runs") / f"calibration-{config.experiment.name}"
    if out.exists() and not args.force:
        raise FileExistsError(f"output directory {out} exists; pass --force to replace it")
    exp = config.experiment
    n_cond = math.prod(len(v) for _, v in config.sweep)
    device = jax.devices()[0].device_kind
    _log(f"{n_cond // 2} grid points x 2 distances = {n_cond} conditions; {exp.seeds} seeds x "
         f"{exp.eval_poses} poses = {exp.seeds * exp.eval_poses} episodes each; device {device}")
    start = time.perf_counter()
    res = engine.run(config, progress=True)
    wall = time.perf_counter() - start
    _log(f"evaluated in {wall:.1f} s; scoring")
    rows = cal.score_rows(cal.records_from_summary(results.summarize(res)))
    payload = {
        "rule": cal.RULE,
        "paper_linear": {f"{d:g}": r.to_dict() for d, r in cal.PAPER_LINEAR.items()},
        "paper_ran_held_out": {f"{d:g}": r.to_dict() for d, r in cal.PAPER_RAN.items()},
        "fields": cal.swept_fields(config.sweep),
        "picked": dict(cal.pick(rows)),
        "rows": rows,
        "config": config.to_dict(),
        "device": device,
        "wall_s": wall,
        "seeds": exp.seeds,
        "poses": exp.eval_poses,
        "episodes_per_point": exp.seeds * exp.eval_poses,
        "command": " ".join(["python", "experiments/calibrate.py", *sys.argv[1:]]),
    }
    names = write_outputs(out, payload, args.force)
    print(cal.markdown_table(rows, payload["fields"], limit=TOP))
    print(f"picked: {payload['picked']['label'] or '(the one point)'}, score "
          f"{cal.format_number(payload['picked']['score'], '.2f')}")
    print(f"wrote {out}/" + ", ".join(names)
          + ("" if payload["fields"] else " (no swept field besides the distance: no figures)"))
    return 0


def rerender(args: argparse.Namespace) -> int:
    """Re-renders calibration.md and the figures from DIR/calibration.json (no recompute)."""
    src = Path(args.from_dir)
    path = src / "calibration.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found")
    payload = json.loads(path.read_text())
    out = Path(args.out) if args.out else src
    same = out.resolve() == src.resolve()
    names = write_outputs(out, payload, args.force, replace_self=same)
    print(f"wrote {out}/" + ", ".join(names))
    return 0


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", help="calibration TOML (see configs/calibration/)")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS,
                   help=f"seeds per condition (default {DEFAULT_SEEDS})")
    p.add_argument("--poses", type=int, default=DEFAULT_POSES,
                   help=f"shared evaluation start poses (default {DEFAULT_POSES})")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override one config value (repeatable), e.g. --set env.t_max=150")
    p.add_argument("--out", help="output directory (default runs/calibration-<experiment.name>)")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.add_argument("--from", dest="from_dir", metavar="DIR",
                   help="re-render calibration.md and figures from DIR/calibration.json")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    from qran_jax.run.config import ConfigError

    try:
        if args.from_dir:
            return rerender(args)
        if not args.config:
            raise cal.CalibrationError("give a CONFIG to run, or --from DIR to re-render")
        return calibrate(args)
    except (ConfigError, cal.CalibrationError, FileNotFoundError, FileExistsError) as err:
        print(f"calibrate: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
