"""The figures of a reproduction's REPORT.md: each claim's figures (``make_figures``), its
episode strips (``make_strips``: the run's saved networks replayed by ``replay`` and drawn by
``render``; nothing is trained again), a study's (``study_figure``), a positive control's
(``control_figures``), the switching-line probes' (``line_figures``) and the ladder's
(``ladder_figure``). ``qran reproduce`` calls
them while writing the report."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qran_jax.run import results as results_mod
from qran_jax.study import claims as claims_mod
from qran_jax.study import controls as controls_mod
from qran_jax.study import studies as studies_mod

if TYPE_CHECKING:
    from qran_jax.viz import replay


# Figures of each claim: (figure kind, keyword arguments), drawn by ``make_figures``.
def _figures_of(claim: str, run: results_mod.RunData, runs: dict[str, results_mod.RunData | None]
                ) -> list[tuple[str, Any]]:
    from qran_jax.viz import plots

    a, cfg, name = run.arrays, run.config, run.name
    series = plots.learning_series(name, a, cfg)
    traj = plots.trajectory_controllers(a)
    has_traj = bool(traj) and a[f"traj_{traj[0]}"].shape[1] > 0
    has_train = a["train_success"].shape[2] > 0
    out: list[tuple[str, Any]] = []
    if claim == "no-bootstrap":
        online = runs.get("online-2m")
        both = (plots.learning_series(f"{online.name} (linear prior)", online.arrays,
                                      online.config) if online is not None else [])
        marks = [(claims_mod.PAPER_EPISODES, "paper: docking learned after 23 episodes (prior)"),
                 (claims_mod.PAPER_FIRST_GOAL, "paper: first goal without a prior (30)")]
        if has_train:
            out.append(("learning", lambda: plots.learning_figure(
                both + plots.learning_series(f"{name} (no prior)", a, cfg), marks,
                "Without bootstrapping beside the bootstrapped run")))
        return out
    if has_train:
        out.append(("learning", lambda: plots.learning_figure(series, plots.paper_marks(cfg),
                                                              f"{name}: learning curves")))
        if claim != "action-set":
            out.append(("neurons", lambda: plots.neurons_figure(series, f"{name}: Q-RAN growth "
                                                                "(Fig. 4b)")))
    if claim in ("action-set", "basis"):
        out.append(("sweep", lambda: plots.sweep_figure(a, cfg, f"{name}")))
    if has_traj:
        for c in range(a["train_success"].shape[0]):
            suffix = f"-c{c}" if a["train_success"].shape[0] > 1 else ""
            if claim in ("online-2m", "layered-4m"):
                out.append((f"trajectories{suffix}", lambda c=c: plots.trajectories_figure(
                    a, cfg, c, title=f"{name}: trajectories (Fig. {4 if claim == 'online-2m' else 7}"
                    f"{'a' if claim == 'online-2m' else ', 8'})")))
            if claim != "basis":
                out.append((f"profiles{suffix}", lambda c=c: plots.profiles_figure(
                    a, cfg, c, title=f"{name}: profiles (Fig. 5)")))
    if claim in ("online-2m", "layered-4m") and "policy_q_grid" in a and \
            a["policy_q_grid"].shape[1] > 0:
        out.append(("policy", lambda: plots.policy_figure(a, cfg, 0, run_name=name)))
    return out


def make_figures(claim: str, run: results_mod.RunData, runs: dict[str, results_mod.RunData | None],
                 fig_dir: Path) -> list[str]:
    """Draws and saves a claim's figures into ``fig_dir``; returns their paths relative to its
    parent (as REPORT.md links them)."""
    from qran_jax.viz import plots

    paths = []
    for kind, draw in _figures_of(claim, run, runs):
        path = plots.save(draw(), fig_dir / f"{run.name}-{kind}.png")
        paths.append(f"{fig_dir.name}/{path.name}")
    return paths


STRIP_FRAMES = 6  # frames of an episode strip in REPORT.md


# A strip of an earlier report over the same runs, by its figure path: (episode, text).
KeptStrips = Mapping[str, tuple[tuple[int, ...], str]]


def make_strips(run: results_mod.RunData, fig_dir: Path, kept: KeptStrips | None = None
                ) -> tuple[list[claims_mod.Strip], str]:
    """Draws a claim run's episode strips (``claims.strip_episodes``) into ``fig_dir``.

    Each episode is replayed with the run's saved networks (``replay``, batch "saved") and
    checked against the run; nothing is trained again, so a strip whose networks the run did
    not save (a run made before they were saved) is left out. Where the replay here ends
    otherwise (another backend's floats) and ``kept`` has the strip of the same episode that
    the invocation which made the run drew (``kept_strips``), its figure stays and is linked.

    Returns:
      (the strips, paths relative to ``fig_dir``'s parent; a one-line note naming the
      controllers left out, "" if none).
    """
    from qran_jax.run.config import ConfigError
    from qran_jax.viz import replay

    try:
        source = replay.load_source(run.path)
    except (ConfigError, replay.RenderError) as err:  # e.g. a config.json of an older version
        return [], f"Episode strips not drawn: {err}."
    strips, lacking = [], []
    for strip in claims_mod.strip_episodes(run):
        if strip.episode is not None:
            c, seed, pose = strip.episode
            choice = replay.choose(source, strip.controller, seed, pose, c)
            if replay.missing_nets(source, choice):  # nets are saved for every trajectory seed
                lacking.append(claims_mod.NAMES.get(strip.controller, strip.controller))
                continue
            strip = _draw_strip(source, choice, strip, fig_dir, run.meta.get("device_kind"))
            strip = _keep_earlier(strip, run.name, fig_dir, kept or {},
                                  run.meta.get("device_kind"))
        strips.append(strip)
    note = (f"Episode strips of {', '.join(dict.fromkeys(lacking))} not drawn: "
            f"`runs/{run.name}` has no saved networks (a run made before runs saved them, and "
            "the report trains nothing); "
            f"`qran reproduce --only {run.meta.get('claim', run.name)} --force` reruns the claim."
            if lacking else "")
    return strips, note


def _draw_strip(source: replay.Source, choice: replay.Choice, strip: claims_mod.Strip,
                fig_dir: Path, made_on: str | None = None) -> claims_mod.Strip:
    """``strip`` drawn from the replay of its episode with the saved networks, or with a line
    saying why not: the replay ends otherwise than the run's episode. A replay that ends as the
    run's but whose path differs by rounding (docs/render.md) is drawn, and the line says so."""
    from qran_jax.viz import render, replay

    several = len(source.arrays["train_success"]) > 1
    where = (f"seed {choice.seed}, pose {choice.pose}"
             + (f", condition {choice.condition}" if several else ""))
    checked = replay.replay_checked(source, choice, "saved")
    episode, index = checked.episode, (choice.condition, choice.seed, choice.pose)
    recorded = (int(source.arrays[f"eval_{choice.controller}_steps"][index]),
                bool(source.arrays[f"eval_{choice.controller}_success"][index]))
    if (episode.steps, episode.success) != recorded:
        return dataclasses.replace(strip, text=f"{where}: not drawn, the replay with the saved "
                                   f"networks ends otherwise than the run ({checked.problems[0]})"
                                   + _other_backend(made_on))
    fig_dir.mkdir(parents=True, exist_ok=True)
    path = fig_dir / f"{source.name}-strip-{strip.controller}-{strip.outcome}.png"
    render.write(episode, path, title=render.describe(source, choice, episode),
                 strip_frames=STRIP_FRAMES)
    drift = f"; the replay's {checked.problems[0]}" if checked.problems else ""
    return dataclasses.replace(strip, path=f"{fig_dir.name}/{path.name}",
                               text=f"{where}, {render.outcome_text(episode)}{drift}")


def kept_strips(report_json: Mapping[str, Any]) -> dict[str, tuple[tuple[int, ...], str]]:
    """The drawn strips of an earlier report.json (its claims' ``strips``), by figure path."""
    out = {}
    for claim in report_json.get("claims") or []:
        for s in claim.get("strips") or []:
            if s.get("path") and s.get("episode") is not None:
                out[s["path"]] = (tuple(s["episode"]), s.get("text", ""))
    return out


def _keep_earlier(strip: claims_mod.Strip, run_name: str, fig_dir: Path, kept: KeptStrips,
                  made_on: str | None) -> claims_mod.Strip:
    """``strip`` as the earlier report drew it, where this replay could not draw it and that
    report's figure of the same episode is still in ``fig_dir``; else ``strip``."""
    if strip.path or strip.episode is None:
        return strip
    name = f"{run_name}-strip-{strip.controller}-{strip.outcome}.png"
    episode, text = kept.get(f"{fig_dir.name}/{name}", (None, ""))
    if episode != tuple(strip.episode) or not (fig_dir / name).is_file():
        return strip
    why = strip.text.split(": not drawn, ", 1)[-1]
    return dataclasses.replace(strip, path=f"{fig_dir.name}/{name}", text=text, note=(
        f"drawn on {made_on or 'the device that made the run'} when the run was made; this "
        f"report's replay was not: {why}"))


def _other_backend(made_on: str | None) -> str:
    """Why a replay can end otherwise: the run was made on another kind of device, whose floats
    differ from this one's ("" where it was this kind, or is not recorded)."""
    import jax

    here = jax.devices()[0].device_kind
    if not made_on or made_on == here:
        return ""
    return (f"; the run was made on {made_on} and this replay on {here}, and a camera episode's "
            "floats differ between backends")


def study_figure(res: studies_mod.StudyResult, fig_dir: Path) -> str:
    """Draws a study's figure (success against each factor); returns its path as REPORT.md
    links it."""
    from qran_jax.viz import plots, study_plots

    linear = res.linear["rate"] if res.linear else None
    suffix = f"-{res.dynamics}" if res.dynamics else ""
    fig = study_plots.study_figure(studies_mod.factor_panels(res), linear,
                             f"{res.spec.id}: greedy Q-RAN success ({res.seeds} seeds x "
                             f"{res.poses} poses per cell, 95% intervals)")
    path = plots.save(fig, fig_dir / f"study-{res.spec.id}{suffix}.png")
    return f"{fig_dir.name}/{path.name}"


def control_figures(res: controls_mod.ControlResult, fig_dir: Path) -> list[str]:
    """A control's figures: learning curves of Table I, the chosen cell and the baselines, and
    every cell's greedy success; their paths as REPORT.md links them."""
    from qran_jax.viz import plots, study_plots

    if not res.cells:
        return []
    best = res.chosen or controls_mod.best_qran(res.spec, res.cells)
    shown = [c for c in res.cells if not c.cell.departures or c is best or not c.is_qran]
    fig = plots.learning_figure([(c.cell.name, c.curves) for c in shown],
                                title=f"{res.spec.title}: training episodes")
    curves = plots.save(fig, fig_dir / f"control-{res.spec.id}-learning.png")
    spec, success = res.spec, res.spec.bar == "success"
    points = [(c.cell.rate["rate"], *c.cell.rate["ci"]) if success else
              (c.greedy_steps["mean"], *c.greedy_steps["ci"]) for c in res.cells]
    panel = {"title": spec.title, "x": [c.cell.name for c in res.cells],
             "rate": [p[0] for p in points], "lo": [p[1] for p in points],
             "hi": [p[2] for p in points],
             "default": next((i for i, c in enumerate(res.cells) if not c.cell.departures), None),
             "numeric": False}
    what = "success" if success else "episode length"
    fig = study_plots.study_figure(
        [panel], None, f"{spec.title}: greedy {what} ({res.seeds} seeds x {res.poses} start "
        "states per cell, 95% intervals)", level=spec.level,
        ylabel="success rate" if success else "episode length (steps)", level_label="the bar")
    greedy = plots.save(fig, fig_dir / f"control-{res.spec.id}-greedy.png")
    return [f"{fig_dir.name}/{curves.name}", f"{fig_dir.name}/{greedy.name}"]


def line_figures(docs: Sequence[Mapping[str, Any]], fig_dir: Path) -> list[str]:
    """One "where the gap is" figure per config, profile and sensing of the switching-line
    probes (``study.switching_line``); their paths as REPORT.md links them."""
    from qran_jax.viz import plots, study_plots

    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = {}
    for d in docs:
        groups.setdefault((d["label"], d["profile"], d["sensing"]), []).append(d)
    paths = []
    for (label, profile, sensing), group in groups.items():
        n = group[0]["trajectories"]
        fig = study_plots.line_figure(
            group, f"{label}, {profile} profile, {sensing} sensing: the true gap by distance "
            f"from the prior's switching line ({n} episodes)")
        path = plots.save(fig, fig_dir / f"line-{label}-{profile}-{sensing}.png")
        paths.append(f"{fig_dir.name}/{path.name}")
    return paths


def ladder_figure(docs: Sequence[Mapping[str, Any]], fig_dir: Path) -> str:
    """The learnability ladder's figure (greedy success against episodes); its path as
    REPORT.md links it."""
    from qran_jax.viz import plots, study_plots

    d0 = docs[0]
    fig = study_plots.ladder_figure(docs, f"the learnability ladder: greedy success ({d0['seeds']} "
                              f"seeds x {d0['eval_poses']} poses, {d0['profile']} profile, "
                              f"{d0['sensing']} sensing, {d0['start_distance_m']:g} m; 95 % "
                              "intervals)")
    path = plots.save(fig, fig_dir / "ladder.png")
    return f"{fig_dir.name}/{path.name}"


def beyond_figure(section: Mapping[str, Any], seeds: int, fig_dir: Path) -> str:
    """The study "beyond"'s learning and basis-size curves; its path as REPORT.md links it."""
    from qran_jax.viz import plots, study_plots

    suffix = f"-{section['dynamics']}" if section.get("dynamics") else ""
    fig = study_plots.beyond_figure(section, f"past the behaviour: greedy success, steps and "
                                             f"basis size against training episodes ({seeds} "
                                             "seeds per part, 95 % intervals)")
    path = plots.save(fig, fig_dir / f"beyond-curves{suffix}.png")
    return f"{fig_dir.name}/{path.name}"
