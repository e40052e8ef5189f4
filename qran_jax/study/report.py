"""REPORT.md: the Markdown of a reproduction of Section V, from the claims' and studies' results.

The verdict table, the rule and the statistics, one section per claim (its table, verdict, notes,
figures and episode strips), the positive controls ("Does the learner learn?"), the studies and
"What it takes", where the results differ from the paper, and the provenance. Pure text: the
analyses are ``claim_analyses.analyze``, ``controls.analyze_control``,
``studies.analyze_study`` and ``studies.analyze_what_it_takes``; ``qran reproduce`` writes the
file.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from qran_jax.base import numfmt
from qran_jax.base.stats import finite
from qran_jax.run import cpu_target
from qran_jax.study import beyond as beyond_mod
from qran_jax.study import controls as controls_mod
from qran_jax.study import ladder as ladder_mod
from qran_jax.study.claims import CLAIMS, NAMES, ClaimResult
from qran_jax.study.fmt import fmt, fmt_ci, fmt_vci
from qran_jax.study.provenance import describe_source, seed_list
from qran_jax.study.studies import (
    HEALTH_FLAG_WORDS,
    STUDY_IDS,
    TAKES_LEVEL,
    StudyCell,
    StudyResult,
    TakesResult,
    departure_kind,
    departures_text,
)
from qran_jax.study.switching_line import FAR, NEAR, LineRow, mechanism
from qran_jax.study.verdicts import FAILS, METHODS, RULE

# ---------------------------------------------------------------------------------------------
# Tables and the claims' sections.


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _row(*cells: Any) -> str:
    """One Markdown table row of ``cells`` (``_cell`` each)."""
    return "| " + " | ".join(_cell(x) for x in cells) + " |"


def claim_table(res: ClaimResult) -> str:
    lines = ["| | claim | paper | ours (95% interval) | test | verdict |", "|---|---|---|---|---|---|"]
    for r in res.rows:
        lines.append(_row(
            "*" if r.primary else "", r.what, r.paper, r.ours, r.test, r.verdict))
    return "\n".join(lines)


def summary_table(results: Sequence[ClaimResult]) -> str:
    lines = ["| claim | section | dynamics | paper | ours | verdict |",
             "|---|---|---|---|---|---|"]
    for r in results:
        lines.append(_row(
            f"{r.claim.id}: {r.claim.title}", r.claim.section, r.dynamics or "-",
            r.paper or "-", r.ours or "-", f"**{r.verdict}**"))
    return "\n".join(lines)


def differences(results: Sequence[ClaimResult]) -> list[str]:
    """One line per row that does not hold: where our result differs from the paper."""
    out = []
    for res in results:
        for r in res.rows:
            if r.verdict == FAILS:
                out.append(f"- {res.claim.id} ({res.dynamics}): {r.what}: paper {r.paper}; "
                           f"ours {r.ours}.")
    return out


def render_strips(res: ClaimResult) -> list[str]:
    """The markdown of a claim's episode strips (lines): what they are, then each one's line
    and image, then the note on those not drawn."""
    if not res.strips and not res.strip_note:
        return []
    out = []
    if res.strips:
        names = ", ".join(f"{NAMES.get(s.controller, s.controller)} {s.outcome}"
                          for s in res.strips)
        out += [f"Episode strips: {names} (for each controller the first evaluation episode of "
                "the trajectory seeds that reached the goal and the first that did not, "
                "replayed with the run's saved networks; frames from the first step to the "
                "last, one below the other).", ""]
    for s in res.strips:
        note = f" ({s.note})" if s.note else ""
        out += [f"**{NAMES.get(s.controller, s.controller)} {s.outcome}**: {s.text}{note}.", ""]
        if s.path:
            out += [f"![{Path(s.path).stem}]({s.path})", ""]
    if res.strip_note:
        out += [res.strip_note, ""]
    return out


# ---------------------------------------------------------------------------------------------
# Studies beyond Section V and "What it takes".


def _health_cell(h: Mapping[str, float]) -> str:
    """Share of seeds with any health flag, and the flags behind it ("-" if none measured)."""
    if not h:
        return "-"
    flags = ", ".join(f"{HEALTH_FLAG_WORDS[k]} {fmt(v, '.2f')}" for k, v in h.items()
                      if k != "any" and v > 0)
    return f"{fmt(h['any'], '.2f')}" + (f" ({flags})" if flags else "")


def _ref_row(name: str, where: str, ref: Mapping[str, Any], n_extra: int) -> str:
    """A reference controller's row of a study table (rate and steps; no learner columns)."""
    r, st = ref["rate"], ref["steps"]
    return _row(name, where, f"{fmt_vci(r['rate'], r['ci'])} ({r['k']}/{r['n']})",
                f"{fmt_vci(st['mean'], st['ci'], '.1f')}" if st["n"] else "-",
                "-", "-", *(["-"] * n_extra))


def study_table(res: StudyResult) -> str:
    """One row per cell: departures, greedy Q-RAN's success and steps, neurons, health; where
    the study has them, the behaviour policy and the rollout-improved policy as reference rows,
    and per cell the Q-RAN that falls back on the prior and the agreement with the behaviour
    policy."""
    extra = any(c.fallback for c in res.cells) or res.behaviour is not None
    head = ("| cell | departures from the faithful default | Q-RAN success [95% CI] | steps "
            "[95% CI] | neurons [95% CI] | seeds flagged (health) |")
    if extra:
        head += " falling back on the prior: success; steps | agrees with the behaviour policy |"
    lines = [head, "|" + "---|" * (8 if extra else 6)]
    n_extra = 2 if extra else 0
    if res.linear is not None:
        lines.append(_ref_row("linear controller (eq. 15)", f"- (`runs/{res.linear_run}`)",
                              res.linear, n_extra))
    if res.behaviour is not None:
        lines.append(_ref_row("behaviour policy (linear discretized)",
                              f"- (`runs/{res.behaviour['run']}`)", res.behaviour, n_extra))
    for h in res.headroom:
        lines.append(_ref_row(f"rollout-improved behaviour policy, H = {h['decision_period']}",
                              f"- ({h['poses']} poses, `runs/{h['run']}`)", h["improved"],
                              n_extra))
    for c in res.cells:
        health = _health_cell(c.health)
        neurons = (f"{fmt_vci(c.neurons.get('mean'), c.neurons['ci'], '.1f')}"
                   if c.neurons else "-")
        cols = [c.name, f"{len(c.departures)}: {departures_text(c.departures)}",
                f"{fmt_vci(c.rate['rate'], c.rate['ci'])} ({c.rate['k']}/{c.rate['n']})",
                f"{fmt_vci(c.steps['mean'], c.steps['ci'], '.1f')}" if c.steps["n"]
                else "-", neurons, health]
        if extra:
            fb = c.fallback
            cols += [f"{fmt_vci(fb['rate']['rate'], fb['rate']['ci'])}; "
                     f"{fmt(fb['steps']['mean'], '.1f')}" if fb else "-",
                     fmt(c.agreement, ".2f")]
        lines.append(_row(*cols))
    return "\n".join(lines)


def takes_table(cells: Sequence[StudyCell]) -> str:
    lines = ["| cell (study) | departures | kinds | Q-RAN success | 95% CI | steps |",
             "|---|---|---|---|---|---|"]
    for c in cells:
        lines.append(_row(
            f"{c.name} ({c.study})", f"{c.n_departures}: {departures_text(c.departures)}",
            ", ".join(sorted({departure_kind(k) for k in c.departures})) or "-",
            f"{numfmt.number(c.rate['rate'], numfmt.decimals(*c.rate['ci']))} "
            f"({c.rate['k']}/{c.rate['n']})", fmt_ci(c.rate["ci"]),
            fmt(c.steps["mean"], ".1f")))
    return "\n".join(lines)


def render_studies(studies: Sequence[StudyResult], takes: Sequence[TakesResult]) -> list[str]:
    """The markdown of the studies and of "What it takes" (lines)."""
    out = ["## Studies beyond Section V", ""]
    if not studies:
        out += ["No study was run (`qran reproduce --only "
                f"{','.join(STUDY_IDS)}` runs them; docs/studies.md).", ""]
        return out
    out += ["Studies of the paper's readings, of Table I's numbers and of variants beyond the "
            "paper (`configs/studies/`, docs/studies.md). They are not claims of the paper and "
            "get no verdict; the headline stays the faithful result (claim online-2m). Each "
            "cell is one condition of one part's run; its departures are the fields that differ "
            "from the faithful default (the study's base config). Rates: greedy Q-RAN over "
            "seeds x shared poses, with the union of the Clopper-Pearson and two-way bootstrap "
            "95% intervals; steps over successful episodes, neurons at the end of training, "
            "each with its two-way bootstrap interval.", ""]
    for i, res in enumerate(studies, 1):
        s = res.spec
        out += [f"### S{i}. {s.title} ({s.id}{', ' + res.dynamics if res.dynamics else ''})", "",
                s.statement, "",
                f"Runs {', '.join(f'`runs/{r}`' for r in res.runs)} (`configs/studies/{s.id}"
                f".toml`): {res.seeds} seeds x {res.poses} shared evaluation poses per cell, "
                f"{len(res.cells)} cells.", "", study_table(res), ""]
        out += [f"- {n}" for n in res.notes]
        if res.notes:
            out.append("")
        for fig in res.figures:
            out += [f"![{Path(fig).stem}]({fig})", ""]
    for t in takes:
        out += [f"## What it takes{' (' + t.dynamics + ')' if t.dynamics else ''}", "",
                f"Selection rule: among every study cell run ({', '.join(t.studies)}; "
                f"{t.n_cells} cells), those whose greedy Q-RAN success rate has the lower end of "
                f"its 95% interval at or above {TAKES_LEVEL:.2f}, from about 2 m on the "
                "calibrated profile; of these the one with the fewest departures (changed "
                "fields) from the faithful default, ties to the higher lower bound. Only the "
                "cells run are searched (one departure at a time and the combinations named in "
                "the study files), not every subset. The headline stays the faithful result.",
                ""]
        out += t.lines + [""]
        if t.rows:
            out += [claim_table(ClaimResult(CLAIMS[0], t.dynamics, "takes", rows=t.rows)), ""]
        shown = t.passing[:10] if t.chosen is not None else t.best
        if shown:
            out += [("Passing cells, in the order of the rule:" if t.chosen is not None else
                     "The cells with the highest lower bounds:"), "", takes_table(shown), ""]
    return out


def control_table(res: controls_mod.ControlResult) -> str:
    """One row per cell of a control: greedy success and episode length, the last training
    episodes, neurons, saturation and health."""
    fm = controls_mod.fmt_mean
    lines = ["| cell | departures from Table I | greedy success (95%) | greedy episode length "
             "(95%) | last 25 training episodes (95%) | neurons | saturated | health flags | "
             "bar |", "|---|---|---|---|---|---|---|---|---|"]
    for c in res.cells:
        x = c.cell
        lines.append(_row(
            x.name, departures_text(x.departures), controls_mod.fmt_rate(c), fm(c.greedy_steps),
            fm(c.last_steps), fm(x.neurons) if x.neurons else "-",
            fmt(x.saturated, ".2f"), _health_cell(x.health) +
            (f"; diverged {c.diverged:.2f}" if c.diverged > 0 else ""),
            "**passes**" if controls_mod.passes(res.spec, c) else "-"))
    return "\n".join(lines)


def render_controls(controls: Sequence[controls_mod.ControlResult]) -> list[str]:
    """The markdown of "Does the learner learn?" (lines): one subsection per control."""
    out = ["## Does the learner learn? Positive controls", "",
           "Before the docking failure can mean that the method fails, the learner must learn "
           "*something*: textbook tasks that nobody here wrote, from gymnax "
           "(`configs/controls/`, docs/controls.md). Each cell trains Q-learning "
           "epsilon-greedily (0.1) on its own Q with no prior, gamma 0.99; Table I's Q-RAN is "
           "the faithful cell, every departure is counted from it, and the baselines (fixed RBF "
           "grid, tile coding, MLP) share the behaviour policy and the budget. Greedy measures "
           "are over seeds x shared start states (two-way bootstrap intervals; rates with the "
           "Clopper-Pearson union); the episode length counts every episode.", ""]
    for i, res in enumerate(controls, 1):
        s = res.spec
        out += [f"### C{i}. {s.title} ({s.id})", "",
                f"Runs {', '.join(f'`runs/{r}`' for r in res.runs)} (`configs/controls/{s.id}"
                f".toml`): {res.seeds} seeds x {res.poses} shared start states per cell, "
                f"{len(res.cells)} cells. The bar: {controls_mod.bar_text(s)}. Anchor: "
                f"{s.anchor}", "", control_table(res), ""]
        out += [f"- {line}" for line in res.lines] + [""]
        for fig in res.figures:
            out += [f"![{Path(fig).stem}]({fig})", ""]
    return out


def _rate_steps(m: Mapping[str, Any]) -> str:
    """"rate [ci]; steps [ci]" of a controller's {"rate", "steps"} (steps "-" if none)."""
    r, st = m["rate"], m["steps"]
    return (f"{fmt_vci(r['rate'], r['ci'])}; "
            + (f"{fmt_vci(st['mean'], st['ci'], '.0f')}" if st["n"] else "-"))


def _docks(m: Mapping[str, Any]) -> str:
    """"rate [ci] in steps [ci] steps" (or "(no success)") for the headline's prose."""
    r, st = m["rate"], m["steps"]
    return (f"{fmt_vci(r['rate'], r['ci'])} of its episodes"
            + (f" in {fmt_vci(st['mean'], st['ci'], '.0f')} steps" if st["n"]
               else ""))


def headroom_table(docs: Sequence[Mapping[str, Any]]) -> str:
    """One row per rollout improvement (``reproduce.run_headroom``): the behaviour policy and
    the improved one from the same poses, their paired differences, departures and gaps."""
    lines = ["| config | profile | start | H | poses | behaviour policy: success; steps | "
             "rollout-improved: success; steps | improved − behaviour: success; steps (paired)"
             " | decisions departing | median gap |", "|---|---|---|---|---|---|---|---|---|---|"]
    for d in docs:
        gap = d.get("gap_median")
        lines.append(_row(
            d.get("label", "?").removesuffix(f"-{d.get('profile')}"), d.get("profile", "?"),
            f"{fmt(d.get('start_distance_m'), '.1f')} m",
            d["decision_period"], d["poses"], _rate_steps(d["base"]), _rate_steps(d["improved"]),
            f"{fmt_vci(d['rate_diff']['diff'], d['rate_diff']['ci'], '+.3f')}; "
            f"{fmt_vci(d['steps_diff']['diff'], d['steps_diff']['ci'], '+.0f')}",
            fmt(d["share_departing"], ".2f"), "-" if gap is None else f"{gap:.2g}"))
    return "\n".join(lines)


def render_headroom(docs: Sequence[Mapping[str, Any]]) -> list[str]:
    """The markdown of "Headroom above the behaviour policy" (lines); none if not run."""
    if not docs:
        return []
    return ["## Headroom above the behaviour policy", "",
            "The behaviour policy (the linear prior discretized to the action set: Q-RAN's data "
            "without their random actions) and one step of policy iteration on top of it, "
            "computed by simulation (`qran probe --improve`, docs/probes.md): every H steps each "
            "action is rolled out (hold it H steps, then the behaviour policy) with common "
            "random numbers and the best is held. Both drive from the same start poses (the "
            "runs' shared evaluation poses) with the same noise keys; intervals are over poses. "
            "It is the upper reference a Q-learner of this state and action set could reach "
            "after one improvement step.", "", headroom_table(docs), ""] + _headroom_notes(docs)


def _headroom_notes(docs: Sequence[Mapping[str, Any]]) -> list[str]:
    """A line for the improvements that lost to the behaviour policy (paired interval below 0)."""
    worse = [d for d in docs if d["rate_diff"]["ci"][1] < 0]
    if not worse:
        return []
    what = ", ".join(f"{d.get('label', '?')} H = {d['decision_period']} (median gap "
                     f"{d.get('gap_median') or 0:.2g})" for d in worse)
    return [f"- Where the rollout-improved policy docks less often than the behaviour policy "
            f"({what}), its one rollout per action under the sensing noise is noisier than the "
            "gaps it ranks: the improvement is guaranteed for exact values only (on a noise-free "
            "task `tests/test_headroom.py` checks it pose by pose); `qran probe --improve "
            "--rollouts R` averages R rollouts per action.", ""]


class LineSection(NamedTuple):
    """The switching-line probes for REPORT.md: their rows and figure paths (as linked)."""

    rows: Sequence[LineRow] = ()
    figures: Sequence[str] = ()


def _shares(region: Mapping[str, Any], keys: Sequence[str]) -> str:
    return " / ".join(fmt(region.get(k), ".2f") for k in keys)


def line_table(rows: Sequence[LineRow]) -> str:
    """One row per switching-line probe: where the behaviour's steps lie, and the true gap's
    sign near and away from pi's line."""
    sign, resolved = ("prior_better", "tie", "other_better"), (
        "resolved_prior_better", "resolved_other_better")
    lines = [f"| claim profile / sensing | H | epsilon | R | episodes: goal; length | steps "
             rf"with \|v\| < {NEAR:g} | near the line: pi better / tie / other better "
             rf"(states) | near: resolved pi / other | \|v\| >= {FAR:g}: pi better / tie / "
             f"other better (states) | far: resolved pi / other |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        st = r.setting
        lines.append(_row(
            f"{st.profile} / {st.sensing}", st.hold, f"{st.epsilon:g}", r.rollouts,
            f"{fmt(r.goal_rate, '.2f')}; {fmt(r.length, '.0f')}", fmt(r.near["visits"], ".2f"),
            f"{_shares(r.near, sign)} ({r.near['states']})", _shares(r.near, resolved),
            f"{_shares(r.away, sign)} ({r.away['states']})", _shares(r.away, resolved)))
    return "\n".join(lines)


def render_line(section: LineSection) -> list[str]:
    """The markdown of "Where the value signal is along the prior's line" (lines); none if not
    run."""
    if not section.rows:
        return []
    out = ["## Where the value signal is along the prior's switching line", "",
           "The behaviour policy pi is bang-bang on the sign of v = K_alpha alpha_hat + K_beta "
           "beta_hat (deg/s). From states of its own episodes (32 start poses, 9 states each, "
           "`qran probe --decision-period H --epsilon E --rollouts R`, docs/probes.md), each "
           "action is held H steps, then pi (or eq. (3)'s behaviour at epsilon) drives to the "
           "episode's end, every action with the same keys. The sign of Q(pi's action) minus "
           "the best other action's Q: pi better, an exact tie (equal returns), or another "
           "action better (by the mean of R rollouts; 'resolved' where the t interval over the "
           "rollouts excludes 0). 'Steps' counts every step of the episodes by |v|.", "",
           mechanism(section.rows), "", line_table(section.rows), ""]
    for fig in section.figures:
        out += [f"![{Path(fig).stem}]({fig})", ""]
    return out


class LadderSection(NamedTuple):
    """The learnability ladder for REPORT.md: its analysis and figure path (as linked)."""

    result: ladder_mod.LadderResult | None = None
    figure: str | None = None


def _diff(d: Mapping[str, Any], f: str) -> str:
    return fmt_vci(d["diff"], d["ci"], f)


def ladder_table(docs: Sequence[Mapping[str, Any]]) -> str:
    """One row per ladder cell: its greedy success and steps, paired against the behaviour
    policy and the linear controller, the seeds at the behaviour policy's rate, the learned
    gap's sign agreement and (poly-1) the switching line's angle."""
    lines = ["| cell | features | estimator | episodes | H | epsilon | greedy success | steps | "
             "− behaviour: success; steps (paired) | − linear: success; steps (paired) | "
             "seeds at the behaviour's rate | sign agreement | line angle (median) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in docs:
        c, r, st = d["cell"], d["learned"]["rate"], d["learned"]["steps"]
        angle = d.get("line_angle_deg")
        lines.append(_row(
            c["name"], c["features"] + (f" {c['degree']}" if c["features"] == "poly" else ""),
            c["estimator"], c["episodes"], c["hold"], fmt(c["epsilon"], "g"),
            f"{fmt_vci(r['rate'], r['ci'])}",
            fmt(st["mean"], ".0f") if st["n"] else "-",
            f"{_diff(d['vs_behaviour']['rate'], '+.3f')}; "
            f"{_diff(d['vs_behaviour']['steps'], '+.0f')}",
            f"{_diff(d['vs_linear']['rate'], '+.3f')}; {_diff(d['vs_linear']['steps'], '+.0f')}",
            fmt(d["share_seeds_reaching_behaviour"], ".2f"), fmt(d.get("sign_agreement"), ".2f"),
            "-" if not angle else f"{sorted(angle)[len(angle) // 2]:.0f}°"))
    return "\n".join(lines)


def render_ladder(section: LadderSection) -> list[str]:
    """The markdown of "What a learner needs" (lines); none if the ladder was not run."""
    res = section.result
    if res is None or not res.docs:
        return []
    d0 = res.docs[0]
    out = ["## What a learner needs: the learnability ladder", "",
           "Every cell is one engine run of the claim's config with one learner (an estimator "
           "on one feature set: each run's ladder.json lists its `qran run --set` values) on "
           "the same transitions of eq. (3)'s behaviour (the seeds' own training streams, per "
           "epsilon and decision period H; a cell of E episodes sees the first E of a longer "
           "one's; docs/studies.md, 'The ladder'); its greedy "
           "policy, holding each choice H steps, drives from the shared evaluation poses beside "
           "the behaviour policy (the prior discretized) and the linear controller, with the "
           "same noise keys (paired; intervals over seeds and poses). 'Sign agreement': the "
           "share of the behaviour's own states (issue 29's probe, 4 rollouts, resolved signs "
           "only) where the learned gap's sign against the prior's action is the true one. "
           "'Line angle': poly-1's learned switching line against the prior's (0° the same).",
           "", ladder_mod.summary(res), "",
           f"References on the same poses: behaviour policy "
           f"{fmt_vci(d0['behaviour']['rate']['rate'], d0['behaviour']['rate']['ci'])} in "
           f"{fmt(d0['behaviour']['steps']['mean'], '.0f')} steps; linear controller "
           f"{fmt_vci(d0['linear']['rate']['rate'], d0['linear']['rate']['ci'])} in "
           f"{fmt(d0['linear']['steps']['mean'], '.0f')} steps.", "", ladder_table(res.docs),
           ""]
    if section.figure:
        out += [f"![ladder]({section.figure})", ""]
    return out


def _point(q: Mapping[str, Any] | None) -> str:
    """"rate [ci] in steps" of a study "beyond" point ("" where the part has none)."""
    if q is None:
        return ""
    st = q["steps"]
    return f"{fmt_vci(q['rate']['rate'], q['rate']['ci'])} in {fmt(st['mean'], '.0f')}"


def _answer(a: Mapping[str, Any], best_is: str) -> str:
    """"yes: parts" or "no (the best ...: part, rate in steps)" of ``beyond.matches``/``past``."""
    if a["parts"]:
        return f"**Yes**: {', '.join(a['parts'])}."
    best = f"{a['best']}, {_point(a['best_point'])}" if a["best"] else "none run"
    return f"**No** ({best_is}: {best})."


def render_beyond(section: beyond_mod.Section | None) -> list[str]:
    """The markdown of "Past the behaviour" (study "beyond", issue 43); none if not run."""
    if section is None:
        return []
    d = section.to_dict()
    m, p = d["match"]["bar"], d["past"]["bar"]
    own = section.start_m != beyond_mod.ISSUE_START_M  # the bars' steps: this start's own
    eps = sorted({q["episodes"] for part in section.parts for q in part.points})
    out = [f"## Past the behaviour{' (' + section.dynamics + ')' if section.dynamics else ''}",
           "", "The study `beyond` (docs/studies.md): each learner trained on the prior's "
           "behaviour, or on its own after `behaviour_after` episodes; greedy success [95 %] "
           "in mean steps at each point.", "",
           f"- Does a constructive learner match poly-1 RLS-TD at {m['episodes']} episodes "
           f"(success lower bound >= {m['lower']} in <= {fmt(m['steps'], '.0f')} steps"
           f"{', its own steps from this start' if own else ''})? "
           + _answer(d["match"], "the best"),
           f"- Does a learner on its own episodes dock >= {p['rate']} in <= "
           f"{fmt(p['steps'], '.0f')} steps by {p['episodes']} episodes"
           f"{', the rollout step from this start less 9' if own else ''}? "
           + _answer(d["past"], "the best at the end"),
           "", "| part | learner | data | " + " | ".join(f"{e} ep." for e in eps)
           + " | basis at the end |", "|---" * (len(eps) + 4) + "|"]
    for part in section.parts:
        data = f"own after {part.own_after}" if part.own_after else "prior's"
        out.append(_row(part.name, part.learner, data, *(_point(part.at(e)) for e in eps),
                        fmt(part.points[-1]["basis"], ".1f")))
    refs = [(f"{beyond_mod.REFERENCE_NAMES.get(k, k)} (reference)", v)
            for k, v in section.references.items()]
    refs += [(f"rollout step H = {r['decision_period']} (reference, {r['poses']} poses)",
              r["improved"]) for r in section.rollout]
    out += [_row(name, "", "", _point({**ref, "episodes": 0}), *[""] * len(eps))
            for name, ref in refs]
    why = [part for part in section.parts if part.reasons]
    if why:
        out += ["", "Measured reasons at the end of training (the saved nets, at the behaviour's "
                "own states): the sign agreement of the learned gap with the true one, the "
                "angle of the line fitted to the learned gap to the prior's line (degrees, "
                "median [quartiles]) and the gap's share off that line.", "",
                "| part | nets | sign agreement | line angle | gap off the line |",
                "|---|---|---|---|---|"]
        out += [_row(x.name, x.reasons["nets"], fmt(x.reasons["agreement"], ".2f"),
                     f"{x.reasons['angle_deg']:.1f} [{x.reasons['angle_iqr'][0]:.1f}, "
                     f"{x.reasons['angle_iqr'][1]:.1f}]", fmt(x.reasons["off_line"], ".2f"))
                for x in why]
    if section.figure:
        out += ["", f"![beyond]({section.figure})"]
    return out + [""]


def headline(results: Sequence[ClaimResult], headroom: Sequence[Mapping[str, Any]],
             studies: Sequence[StudyResult] | None,
             line: Sequence[LineRow] = ()) -> list[str]:
    """The report's first paragraph: what the paper claims, what the faithful Q-RAN does, what
    the behaviour policy already does, the headroom above it and which learner captures it."""
    online = next((r for r in results if r.claim.id == "online-2m" and r.measured), None)
    if online is None:
        return []
    m = online.measured
    text = (f"**Headline.** The paper: after 23 episodes Q-RAN docks 10/10 in 405 steps from "
            f"2 m against the linear controller's 8/10 in 458. Here (`runs/{online.run}`) the "
            f"faithful Q-RAN docks {_docks(m['qran'])}, the linear controller "
            f"{_docks(m['linear'])}.")
    if "behaviour" in m:
        text += (f" The behaviour policy Q-RAN learns from (the linear prior discretized) "
                 f"already docks {_docks(m['behaviour'])}.")
    label = f"{online.run}-{m.get('profile')}"  # the claim's own profile and distance
    head = next((d for d in headroom if d.get("label") == label and d["decision_period"] == 1),
                None)
    if head is not None:
        text += (f" One step of rollout improvement above it ({head.get('profile')} profile, "
                 f"{head['poses']} poses) docks {_docks(head['improved'])}: "
                 f"{fmt_vci(head['steps_diff']['diff'], head['steps_diff']['ci'], '+.0f')} "
                 "steps against the behaviour "
                 "policy on the same poses.")
    cells = [c for s in studies or () for c in s.cells]
    if cells:
        best = max(cells, key=lambda c: (c.lower if finite(c.lower) else -1.0, c.rate["rate"]))
        text += (f" The best learner of the {len(cells)} study cells run, **{best.name}** "
                 f"({best.study}), docks {fmt_vci(best.rate['rate'], best.rate['ci'])}: "
                 + ("it reaches the behaviour policy's rate." if "behaviour" in m and
                    best.rate["ci"][1] >= m["behaviour"]["rate"]["rate"] else
                    "no learner captures the behaviour policy, let alone the headroom above it."))
    else:
        text += " No learner study was run in this report (`--only studies`)."
    if "learner" in m:
        d = m["learner"]
        text += (f" Beyond the paper, **{d['cell']['name']}** ({d['description']}) docks "
                 f"{_docks(d['learned'])} from the same poses after the same 23 episodes of "
                 f"eq. (3)'s behaviour: it departs from the paper in {d['departures']}.")
    if line:
        text += " " + mechanism(line)
    return [text, ""]


# ---------------------------------------------------------------------------------------------
# The whole report.


def _parts_text(parts: Mapping[str, Mapping[str, float]] | None) -> str:
    """`` (before this report: claims 270 s, 130 s of it compiling; ...)``, or "" without parts."""
    if not parts:
        return ""
    return " (before this report: " + "; ".join(
        f"{name} {fmt(p['wall_s'], '.1f')} s, {fmt(p['compile_s'], '.1f')} s of it compiling"
        for name, p in parts.items()) + ")"

def _source(prov: Mapping[str, Any]) -> str:
    """The tree of a provenance (``source``; ``git`` in reports made before it)."""
    return describe_source(prov.get("source") or prov.get("git") or {})


def _setup_lines(prov: Mapping[str, Any]) -> list[str]:
    """The versions, device, host CPU and cache lines of one invocation's provenance."""
    dev = prov.get("device") or {}
    vers = prov.get("versions") or {}
    return ["- versions: " + ", ".join(f"{k} {v or 'not recorded'}" for k, v in vers.items()),
            f"- device: {dev.get('device_kind', '?')} ({dev.get('platform', '?')}, "
            f"{dev.get('device_count', '?')} device(s)); XLA_FLAGS="
            f"`{dev.get('xla_flags', '') or '(unset)'}`",
            "- host CPU: " + (cpu_target.describe(dev["cpu"]) if dev.get("cpu") else
                              "not recorded")
            + " (CPU runs are bit-identical only on the same instruction set and jaxlib)",
            "- JAX persistent compilation cache: "
            + ("used" if prov.get("compile_cache") else "off")]


def _made_by_lines(made: Mapping[str, Any] | None, runs_meta: Sequence[Mapping[str, Any]]
                   ) -> list[str]:
    """What made the runs a report-only pass reads: the earlier invocation's provenance, or
    the runs' own records where it left none."""
    if made:
        return ([f"- source: {_source(made)}"] + _setup_lines(made)
                + [f"- wall time: {fmt(made.get('wall_s'), '.1f')} s for that invocation"
                   + _parts_text(made.get("parts"))])
    sources = sorted({describe_source(m["source"]) for m in runs_meta if m.get("source")})
    return ["- no report of the invocation is left beside them: what the runs recorded "
            "themselves is in the table below (device, jaxlib, time)"
            + (f"; their tree: {'; '.join(sources)}" if sources else "")]


def provenance_section(prov: Mapping[str, Any], runs_meta: Sequence[Mapping[str, Any]]
                       ) -> list[str]:
    """REPORT.md's "Provenance": the tree, versions and device of this invocation (and, for a
    ``--report-only`` pass, of the one that made the runs), then one row per run."""
    out = []
    if prov.get("report_only"):
        out += ["The runs were made by an earlier invocation, whose records follow; this report "
                "was drawn from them by `qran reproduce --report-only` (figures redrawn, nothing "
                "trained again).", "", "The invocation that made the runs:", ""]
        out += _made_by_lines(prov.get("runs_made_by"), runs_meta)
        out += ["", "This report-only pass:", ""]
    runs_s = (f"{fmt(sum(m.get('wall_s') or 0.0 for m in runs_meta), '.1f')} s for the runs "
              "(the sum of the table's wall s; compiling is the time JAX spent compiling "
              "programs or loading them from the persistent cache)")
    out += [f"- source: {_source(prov)}", *_setup_lines(prov),
            f"- wall time: {runs_s}" if prov.get("report_only") else
            f"- wall time: {fmt(prov.get('wall_s'), '.1f')} s for this invocation"
            + _parts_text(prov.get("parts")) + f"; {runs_s}", ""]
    out += ["| run | config sha256 | seeds | dynamics | profile | device | wall s | of it "
            "compiling s |", "|---|---|---|---|---|---|---|---|"]
    for m in runs_meta:
        device = m.get("device_kind", "?") + (f", jaxlib {m['jaxlib']}" if m.get("jaxlib")
                                               else "")
        out.append(f"| {m['run']} | `{m['config_hash'][:16]}` | "
                   f"{_cell(seed_list(m['root_seed'], m['seeds']))} | {m.get('dynamics', '?')} | "
                   f"{m.get('profile', '?')} | {device} | "
                   f"{fmt(m.get('wall_s'), '.1f')} | {fmt(m.get('compile_s'), '.1f')} |")
    return out + [""]


def render(results: Sequence[ClaimResult], provenance: Mapping[str, Any],
           runs_meta: Sequence[Mapping[str, Any]], command: str = "",
           studies: Sequence[StudyResult] | None = None,
           takes: Sequence[TakesResult] = (),
           controls: Sequence[controls_mod.ControlResult] = (),
           headroom: Sequence[Mapping[str, Any]] = (),
           line: LineSection | None = None, ladder: LadderSection | None = None,
           beyond: Sequence[beyond_mod.Section] = ()) -> str:
    """REPORT.md: the verdict table, the rule, one section per claim, the differences from the
    paper and the provenance.

    Args:
      results: one ``ClaimResult`` per claim and dynamics, every claim present (not run ones
        included).
      provenance: ``git``, ``versions``, ``device`` (``device_info``), ``wall_s``,
        ``compile_cache`` and ``profile`` of the invocation.
      runs_meta: per run: ``run``, ``claim``, ``dynamics``, ``profile``, ``config_hash``,
        ``seeds``, ``root_seed``, ``eval_poses``, ``wall_s``, ``device_kind``.
      studies, takes: the studies run (``analyze_study``) and "What it takes"
        (``analyze_what_it_takes``), after the claims; None leaves the studies' section out.
      controls: the positive controls run (``controls.analyze_control``), before the studies;
        none leaves their section out.
      headroom: the rollout improvements over the behaviour policy (``improve.json``
        documents of ``reproduce.run_headroom``), after the claims.
      line: the switching-line probes (``switching_line.analyze``) and their figures, after
        the headroom.
      ladder: the learnability ladder (``ladder.analyze``) and its figure, after the studies.
      beyond: the study "beyond" per dynamics (``beyond.analyze``), after the studies.
    """
    seeds = sorted({m["seeds"] for m in runs_meta}) if runs_meta else []
    out = ["# Section V of the Q-RAN paper, reproduced over seeds", ""]
    out.append(
        f"Every claim of Section V tested over {', '.join(map(str, seeds))} seeds per "
        f"condition (the paper: 10 trials per controller, one training run), profile "
        f"`{provenance.get('profile', '?')}`. Table I parameters and the profile as given; "
        "nothing was retuned to match the paper. Where a result differs from the paper the "
        "verdict says so, with the measured cause where a probe gives one." if seeds else
        "No claim or study run is in this report (`qran reproduce --only` selected none): the "
        "verdict table lists every claim as not run, and what was run follows it.")
    line = line or LineSection()
    out += [""] + headline(results, headroom, studies, line.rows)
    if command:
        out += [f"Command: `{command}`"]
    out += ["", "## Verdicts", "", summary_table(results), "", "## The rule", "", RULE, "",
            "## Statistics", "", METHODS, ""]
    for i, res in enumerate(results, 1):
        c = res.claim
        out += [f"## {i}. {c.title} ({c.id}, Section {c.section}"
                f"{', ' + res.dynamics if res.dynamics else ''})", "", f"Paper: {c.statement}", ""]
        if res.run is None:
            out += ["Not run in this reproduction (`qran reproduce --only` left it out).", ""]
            continue
        meta = next((m for m in runs_meta if m["run"] == res.run), None)
        if meta:
            out += [f"Run `runs/{res.run}` (`configs/paper/{c.id}.toml`): {meta['seeds']} seeds "
                    f"x {meta.get('eval_poses', '?')} shared evaluation poses, "
                    f"{meta.get('dynamics', '?')} dynamics, profile `{meta.get('profile', '?')}`.",
                    ""]
        out += [claim_table(res), "", f"**Verdict: {res.verdict}.**", ""]
        out += [f"- {n}" for n in res.notes]
        if res.notes:
            out.append("")
        for fig in res.figures:
            out += [f"![{Path(fig).stem}]({fig})", ""]
        out += render_strips(res)
    out += render_headroom(headroom)
    out += render_line(line)
    if controls:
        out += render_controls(controls)
    if studies is not None:
        out += render_studies(studies, takes)
    for section in beyond:
        out += render_beyond(section)
    out += render_ladder(ladder or LadderSection())
    diffs = differences(results)
    out += ["## Where the results differ from the paper", ""]
    out += diffs or ["No row of this reproduction contradicts the paper."]
    out += ["", "The causes measured so far are in the claims' notes (evaluation failures by "
            "cause, the policy probe of docs/probes.md) and in README.md / docs/paper-notes.md.",
            "", "## Provenance", ""]
    out += provenance_section(provenance, runs_meta)
    return "\n".join(out)
