"""Each claim of Section V tested on its run: the rows of its table, its notes, its verdict.

Pure NumPy / SciPy over a saved run (``results.RunData``); nothing here runs the engine or draws a
figure. ``analyze`` dispatches a claim id to its analysis (``analyze_online``, ...), which
measures the run (rates and step means with their two-way bootstrap intervals, episodes to the
first goal with censoring at the episode limit, chattering and path lengths from the recorded
trajectories), tests it against the paper's numbers and between controllers or conditions, and
gives each row its verdict by the rule (``verdicts.RULE``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from qran_jax.base.stats import (
    BOOT_SEED,
    N_BOOT,
    clopper_pearson,
    diff_stats,
    finite,
    first_goal,
    fisher_p,
    km_quantile,
    logrank_p,
    mannwhitney_p,
    mean_stats,
    per_seed_mean_steps,
    percentile_interval,
    quantiles,
    rate_diff,
    rate_stats,
    steps_diff,
    steps_stats,
    welch_p,
    wilcoxon_p,
)
from qran_jax.run.results import RunData
from qran_jax.study.calibration import PaperResult
from qran_jax.study.claims import (
    CLAIM_BY_ID,
    NAMES,
    PAPER_EPISODES,
    PAPER_EXAMPLES,
    PAPER_FIRST_GOAL,
    PAPER_LINEAR_2M,
    PAPER_LINEAR_4M,
    PAPER_NEURONS,
    PAPER_QRAN_2M,
    PAPER_QRAN_4M,
    PAPER_RAN_4M,
    ClaimResult,
    Row,
)
from qran_jax.study.fmt import (
    fmt,
    fmt_ci,
    fmt_diff,
    fmt_p,
    fmt_paper_rate,
    fmt_paper_steps,
    fmt_rate,
    fmt_steps,
    fmt_vci,
)
from qran_jax.study.measures import CHATTER_WINDOW, path_length_mm, sign_changes, window_values
from qran_jax.study.verdicts import (
    HOLDS,
    INCONCLUSIVE,
    MARGIN_EPISODES,
    MARGIN_NEURONS,
    MARGIN_PATH_MM,
    MARGIN_RATE,
    MARGIN_SIGN_CHANGES,
    MARGIN_SPEED,
    MARGIN_STEPS,
    NO_VERDICT,
    verdict_effect,
    verdict_match,
    verdict_no_gain,
    verdict_within,
)

GROWTH_WINDOW = 5  # episodes; "Q-RAN did not stop growing": neurons gained over the last 5
FAILURE_NAMES = {0: "time-out", 1: "table collision", 2: "can lost", 3: "|alpha| > limit",
                 4: "|beta| > limit"}
BANG_BANG, FIVE_ACTIONS = (-8.0, 8.0), (-8.0, -4.0, 0.0, 4.0, 8.0)


def _match_rate_row(what: str, r: Mapping[str, Any], paper: PaperResult) -> Row:
    test = f"Fisher {fmt_p(fisher_p(r['k'], r['n'], paper.successes, paper.trials))}"
    if paper.successes == paper.trials:
        p10 = [x ** paper.trials if finite(x) else math.nan
               for x in (r["rate"], *r["ci"])]
        test += f"; P({paper.trials}/{paper.trials}) = p^{paper.trials} = {fmt(p10[0], '.3g')} " \
                f"[{fmt(p10[1], '.3g')}, {fmt(p10[2], '.3g')}]"
    return Row(what, fmt_paper_rate(paper), fmt_rate(r), test,
               verdict_match(r["ci"], paper.ci95()))


def _match_steps_row(what: str, s: Mapping[str, Any], paper: PaperResult) -> Row:
    p = welch_p(s["mean"], s["std"], s["n"], paper.steps_mean, paper.steps_sd, paper.successes)
    return Row(what, fmt_paper_steps(paper), fmt_steps(s), f"Welch t {fmt_p(p)}",
               verdict_match(s["ci"], paper.steps_ci95()))


def _controller_rows(run: RunData, c: int, a: str, b: str, paper_a: PaperResult | None,
                     paper_b: PaperResult | None, primary: bool) -> list[Row]:
    """Success and steps of controller ``a`` against ``b``: A should beat B (more successes,
    fewer steps)."""
    sa, ta, _ = run.eval(a, c)
    sb, tb, _ = run.eval(b, c)
    ra, rb = rate_stats(sa), rate_stats(sb)
    d_rate, d_steps = rate_diff(sa, sb), steps_diff(sa, ta, sb, tb)
    paper_rate = paper_steps = "(not reported)"
    if paper_a and paper_b:
        paper_rate = (f"{paper_a.rate - paper_b.rate:+.2f} ({paper_a.successes}/10 vs "
                      f"{paper_b.successes}/10)")
        paper_steps = (f"{paper_a.steps_mean - paper_b.steps_mean:+.0f} "
                       f"({paper_a.steps_mean:.0f} vs {paper_b.steps_mean:.0f})")
    na, nb = NAMES.get(a, a), NAMES.get(b, b)
    return [
        Row(f"{na} − {nb}: success rate", paper_rate, fmt_diff(d_rate),
            f"Fisher {fmt_p(fisher_p(ra['k'], ra['n'], rb['k'], rb['n']))}",
            verdict_effect(*d_rate["ci"], MARGIN_RATE, +1), primary),
        Row(f"{na} − {nb}: steps to the goal", paper_steps, fmt_diff(d_steps, "+.1f"),
            f"Mann-Whitney (per-seed means) "
            f"{fmt_p(mannwhitney_p(per_seed_mean_steps(sa, ta), per_seed_mean_steps(sb, tb)))}",
            verdict_effect(*d_steps["ci"], MARGIN_STEPS, -1), primary),
    ]


def _chatter_rows(run: RunData, c: int, a: str, b: str) -> list[Row]:
    """Chattering of ``a`` minus that of ``b`` (the paper: a chatters, b does not)."""
    ta, tb = run.traj(a, c), run.traj(b, c)
    if ta is None or tb is None:
        return [Row(f"chattering, {NAMES[a]} − {NAMES[b]}", "linear chatters (Fig. 5)",
                    "- (no trajectories saved)", "-", INCONCLUSIVE)]
    rows = []
    for col, name in ((5, "v_rot"), (4, "beta")):
        ca = sign_changes(ta[0][..., col], ta[1])
        cb = sign_changes(tb[0][..., col], tb[1])
        d = diff_stats((ca.astype(float), np.ones(ca.shape)), (cb.astype(float), np.ones(cb.shape)))
        amp = [np.mean([np.abs(w).mean() for w in window_values(t[0][..., col], t[1]) if w.size]
                       or [math.nan]) for t in (ta, tb)]
        unit = "deg/s" if name == "v_rot" else "deg"
        rows.append(Row(
            f"chattering: sign changes of {name} over the last {CHATTER_WINDOW} steps, "
            f"{NAMES[a]} − {NAMES[b]}",
            "linear: " + ("beta and v_rot oscillate over steps 415-450 (Fig. 5a); Q-RAN: they "
                          "approach zero (Fig. 5b)"),
            f"{fmt(ca.mean(), '.2f')} vs {fmt(cb.mean(), '.2f')}: {fmt_diff(d, '+.2f')} "
            f"({ca.size} episodes each; mean |{name}| there {fmt(amp[0], '.2f')} vs "
            f"{fmt(amp[1], '.2f')} {unit})",
            f"Mann-Whitney {fmt_p(mannwhitney_p(ca, cb))}",
            verdict_effect(*d["ci"], MARGIN_SIGN_CHANGES, +1)))
    return rows


def _path_row(run: RunData, c: int, a: str, b: str, paper_text: str) -> Row:
    """Path length of ``a`` minus ``b`` over successful recorded episodes (paper: b shorter)."""
    ta, tb = run.traj(a, c), run.traj(b, c)
    what = f"path length of successful episodes, {NAMES[a]} − {NAMES[b]} (mm)"
    if ta is None or tb is None:
        return Row(what, paper_text, "- (no trajectories saved)", "-", INCONCLUSIVE)
    k = ta[0].shape[0]
    sa, sb = run.eval(a, c)[0][:k], run.eval(b, c)[0][:k]
    la, lb = path_length_mm(*ta), path_length_mm(*tb)
    d = diff_stats((np.where(sa, la, 0.0), sa.astype(float)), (np.where(sb, lb, 0.0),
                                                                  sb.astype(float)))
    return Row(what, paper_text,
               f"{fmt(la[sa].mean() if sa.any() else math.nan, '.0f')} vs "
               f"{fmt(lb[sb].mean() if sb.any() else math.nan, '.0f')}: {fmt_diff(d, '+.0f')}",
               f"Mann-Whitney {fmt_p(mannwhitney_p(la[sa], lb[sb]))}",
               verdict_effect(*d["ci"], MARGIN_PATH_MM, +1))


def _failure_note(run: RunData, c: int, controllers: Sequence[str]) -> str:
    parts = []
    for name in controllers:
        success, _, failure = run.eval(name, c)
        fails = failure[~success]
        if fails.size == 0:
            parts.append(f"{NAMES.get(name, name)}: no failure")
            continue
        codes, counts = np.unique(fails, return_counts=True)
        what = ", ".join(f"{FAILURE_NAMES.get(int(k), k)} {n}" for k, n in zip(
            codes, counts, strict=True))
        parts.append(f"{NAMES.get(name, name)}: {fails.size} failed ({what})")
    return "Evaluation failures by cause (code of the ending step): " + "; ".join(parts) + "."


def _probe_note(run: RunData, c: int) -> str | None:
    if not run.summary or c >= len(run.summary):
        return None
    t = run.summary[c].get("train") or {}
    bits = []
    if t.get("policy_agreement_mean") is not None:
        bits.append(f"greedy Q-RAN action equals the prior's at {t['policy_agreement_mean']:.2f} "
                    "of the visited states")
    if t.get("centres_outside_box_mean") is not None:
        bits.append(f"{t['centres_outside_box_mean']:.2f} of the neurons are centred outside "
                    "the input box")
    if t.get("saturated_fraction"):
        bits.append(f"{t['saturated_fraction']:.2f} of the seeds hit the network's capacity")
    if t.get("diverged_fraction"):
        bits.append(f"{t['diverged_fraction']:.2f} of the seeds diverged")
    return ("Policy probe (docs/probes.md): " + "; ".join(bits) + ".") if bits else None


def _episodes_note(run: RunData, c: int = 0) -> str | None:
    e = run.train("success", c).shape[1]
    if e != PAPER_EPISODES:
        return (f"This run trained {e} episodes per seed, the paper's online run "
                f"{PAPER_EPISODES}.")
    return None


def _neuron_rows(run: RunData, c: int) -> list[Row]:
    neurons = run.train("neurons", c).astype(float)
    examples = run.train("examples", c).astype(float)
    if neurons.shape[1] == 0:
        return []
    rows = []
    for what, values, paper, text in (
            ("Q-RAN neurons at the end of training", neurons[:, -1], PAPER_NEURONS,
             f"{PAPER_NEURONS} (one run, Fig. 4b)"),
            ("training examples at the end of training", examples[:, -1], PAPER_EXAMPLES,
             f"about {PAPER_EXAMPLES} (one run, Fig. 4b)")):
        q = quantiles(values)
        m = mean_stats(values)
        rows.append(Row(what, text, f"median {fmt(q[1], '.0f')}, central 95% of seeds "
                        f"[{fmt(q[0], '.0f')}, {fmt(q[2], '.0f')}]; mean "
                        f"{fmt_vci(m['mean'], m['ci'], '.1f')}", "-", verdict_within(paper, q[0], q[2])))
    w = min(GROWTH_WINDOW, neurons.shape[1] - 1)
    if w >= 1:
        gain = neurons[:, -1] - neurons[:, -1 - w]
        m = mean_stats(gain)
        rows.append(Row(f"neurons gained over the last {w} episodes", "still growing (Fig. 4b)",
                        f"{fmt_vci(m['mean'], m['ci'], '.2f')}",
                        f"Wilcoxon {fmt_p(wilcoxon_p(gain))}",
                        verdict_effect(*m["ci"], MARGIN_NEURONS, +1)))
    return rows


def behaviour_rows(run: RunData, c: int, which: str, paper_qran: PaperResult | None
                   ) -> tuple[list[Row], str | None]:
    """The behaviour policy ``which`` (a prior discretized to the action set, eq. 3 without its
    random actions) as a controller: its success and steps against the paper's Q-RAN by the
    rule that judges Q-RAN's own rows, and greedy Q-RAN against it (rows, none primary), with a
    note saying whether the discretization alone accounts for the paper's effect.

    Returns:
      ([], None) if the run did not evaluate ``which``.
    """
    if which not in run.controllers:
        return [], None
    s, t, _ = run.eval(which, c)
    r, st = rate_stats(s), steps_stats(s, t)
    name = NAMES.get(which, which)
    rows = []
    if paper_qran is not None:
        rows += [_match_rate_row(f"{name}: success rate (paper: Q-RAN's)", r, paper_qran),
                 _match_steps_row(f"{name}: steps to the goal (paper: Q-RAN's)", st, paper_qran)]
    rows += _controller_rows(run, c, "qran", which, None, None, False)
    rows = [dataclasses.replace(row, primary=False) for row in rows]
    if paper_qran is None:
        return rows, None
    # the paper's effect: Q-RAN docks as often as 10/10 allows and faster than the prior; the
    # behaviour policy accounts for it if it docks as often and at least as fast
    as_often = rows[0].verdict == HOLDS
    as_fast = finite(st["mean"]) and st["mean"] <= paper_qran.steps_ci95()[1]
    return rows, (
        f"The behaviour policy alone ({name}: the prior's action mapped to the nearest of the "
        f"action set, the data Q-RAN learns from without its random actions) docks "
        f"{fmt(r['rate'])} in {fmt(st['mean'], '.0f')} steps (the paper's Q-RAN: "
        f"{paper_qran.successes}/{paper_qran.trials} in {paper_qran.steps_mean:.0f}): "
        + ("as often and at least as fast, so **the discretization alone accounts for the "
           "paper's effect** here; a learner need only recover its behaviour policy."
           if as_often and as_fast else
           "not " + ("as fast" if as_often else "as often") + ", so the discretization alone "
           "does not account for the paper's effect here."))


def _prior_words(doc: Mapping[str, Any]) -> str:
    """The prior a ladder run's behaviour discretized (``ladder.json``'s
    ``behaviour_controller``; documents from before issue 42 have none: the linear one)."""
    which = doc.get("behaviour_controller", "linear_discrete").removesuffix("_discrete")
    return {"linear": "the linear controller", "ran": "the supervised RAN"}.get(which, which)


def learner_rows(docs: Sequence[Mapping[str, Any]], paper_qran: PaperResult
                 ) -> tuple[list[Row], list[str]]:
    """The ladder's learners run beside the claim (``ladder.json`` documents of its config,
    its seeds and shared poses; beyond the paper): success and steps against the paper's Q-RAN
    by the rule that judges Q-RAN's own rows (not primary), and a note per learner with its
    paired differences against the linear controller and the behaviour policy."""
    rows, notes = [], []
    for d in docs:
        name, r, st = d["cell"]["name"], d["learned"]["rate"], d["learned"]["steps"]
        rows += [dataclasses.replace(row, primary=False) for row in (
            _match_rate_row(f"{name}: success rate (paper: Q-RAN's)", r, paper_qran),
            _match_steps_row(f"{name}: steps to the goal (paper: Q-RAN's)", st, paper_qran))]
        vl, vb = d["vs_linear"], d["vs_behaviour"]
        notes.append(
            f"Beyond the paper, {name} ({d['description']}; docs/studies.md, 'The ladder') "
            f"docks {fmt_rate(r)} in {fmt_steps(st)} steps from the same shared poses: against "
            f"the linear controller {fmt_vci(vl['rate']['diff'], vl['rate']['ci'], '+.3f')} "
            "in success and "
            f"{fmt_vci(vl['steps']['diff'], vl['steps']['ci'], '+.0f')} steps, "
            f"against the behaviour policy {fmt_vci(vb['rate']['diff'], vb['rate']['ci'], '+.3f')}"
            f" and {fmt_vci(vb['steps']['diff'], vb['steps']['ci'], '+.0f')} "
            f"(paired, its own episodes; the behaviour and the data are eq. (3) over the "
            f"claim's prior, {_prior_words(d)}).")
    return rows, notes


def labelled_behaviour_rows(run: RunData, conditions: Sequence[tuple[str, int]],
                            which: str = "linear_discrete") -> list[Row]:
    """``behaviour_rows`` (without the paper, which has no numbers for these conditions) for
    each (label, condition), the label before each row's name; none if not evaluated."""
    out = []
    for label, c in conditions:
        rows, _ = behaviour_rows(run, c, which, None)
        if rows:
            s, t, _ = run.eval(which, c)
            out.append(Row(f"{label}: {NAMES[which]}: success rate; steps", "(not reported)",
                           f"{fmt_rate(rate_stats(s))}; {fmt_steps(steps_stats(s, t))}", "-",
                           NO_VERDICT))
        out += [dataclasses.replace(r, what=f"{label}: {r.what}") for r in rows]
    return out


def analyze_online(run: RunData) -> ClaimResult:
    """Claim 1 (Section V-A, 2 m): Q-RAN bootstrapped by the linear controller vs linear."""
    res = ClaimResult(CLAIM_BY_ID["online-2m"], "", run.name)
    sl, tl, _ = run.eval("linear")
    sq, tq, _ = run.eval("qran")
    rl, rq = rate_stats(sl), rate_stats(sq)
    stl, stq = steps_stats(sl, tl), steps_stats(sq, tq)
    res.rows += _controller_rows(run, 0, "qran", "linear", PAPER_QRAN_2M, PAPER_LINEAR_2M, True)
    res.rows += [
        _match_rate_row("linear: success rate", rl, PAPER_LINEAR_2M),
        _match_steps_row("linear: steps to the goal", stl, PAPER_LINEAR_2M),
        _match_rate_row("Q-RAN: success rate", rq, PAPER_QRAN_2M),
        _match_steps_row("Q-RAN: steps to the goal", stq, PAPER_QRAN_2M),
    ]
    rows, behaviour = behaviour_rows(run, 0, "linear_discrete", PAPER_QRAN_2M)
    res.rows += rows + _neuron_rows(run, 0)
    res.rows += _chatter_rows(run, 0, "linear", "qran")
    res.rows.append(_path_row(run, 0, "linear", "qran", "Q-RAN's path is straighter (Fig. 4a)"))
    res.paper = "Q-RAN 10/10, 405 ± 12 steps; linear 8/10, 458 ± 14"
    res.ours = (f"Q-RAN {fmt(rq['rate'])}, {fmt(stq['mean'], '.0f')} steps; linear "
                f"{fmt(rl['rate'])}, {fmt(stl['mean'], '.0f')} steps")
    res.measured = {"qran": {"rate": rq, "steps": stq}, "linear": {"rate": rl, "steps": stl},
                    "profile": (run.config.get("env") or {}).get("profile")}
    if "linear_discrete" in run.controllers:
        s, t, _ = run.eval("linear_discrete")
        res.measured["behaviour"] = {"rate": rate_stats(s), "steps": steps_stats(s, t)}
    res.notes += [n for n in (_episodes_note(run), _failure_note(run, 0, [
        c for c in ("linear", "linear_discrete", "qran") if c in run.controllers]),
        _probe_note(run, 0), behaviour) if n]
    return res


def first_goal_stats(success: np.ndarray) -> dict[str, Any]:
    """Episodes to the first goal of [S, E] training outcomes, censored at E."""
    times, reached = first_goal(success)
    e = success.shape[1]
    before = np.where(reached, times - 1, e)  # episodes without a goal before the first, <= E
    return {"times": times, "reached": reached, "episodes": e,
            "k": int(reached.sum()), "n": int(reached.size),
            "median": km_quantile(times, reached, 0.5), "q025": km_quantile(times, reached, 0.025),
            "q975": km_quantile(times, reached, 0.975), "before": before,
            "before_mean": mean_stats(before)}


def _fmt_q(q: float | None, e: int) -> str:
    return f"> {e}" if q is None else f"{q:.0f}"


def analyze_no_bootstrap(run: RunData, online: RunData | None) -> ClaimResult:
    """Claim 2: episodes to the first goal without bootstrapping, beside the bootstrapped run."""
    res = ClaimResult(CLAIM_BY_ID["no-bootstrap"], "", run.name)
    success = run.train("success")
    if success.shape[1] == 0:
        res.rows.append(Row("episodes to the first goal", f"{PAPER_FIRST_GOAL}",
                            "- (no training episodes)", "-", INCONCLUSIVE, True))
        return res
    fg = first_goal_stats(success)
    e = fg["episodes"]
    reached = list(clopper_pearson(fg["k"], fg["n"]))
    res.rows.append(Row(
        "episodes to the first goal without a prior", f"{PAPER_FIRST_GOAL} (one run on the robot)",
        f"median {_fmt_q(fg['median'], e)}, central 95% of seeds [{_fmt_q(fg['q025'], e)}, "
        f"{_fmt_q(fg['q975'], e)}] (Kaplan-Meier, censored at {e}); reached within {e}: "
        f"{fg['k']}/{fg['n']} {fmt_ci(reached)}", "-",
        verdict_within(PAPER_FIRST_GOAL, fg["q025"], fg["q975"], limit=e), True))
    paper = "bootstrapped: docking learned in 23 episodes; unbootstrapped: 30 to the first goal"
    if online is None or online.train("success").shape[1] == 0:
        res.rows.append(Row("episodes before the first goal, none − linear prior", paper,
                            "- (the online-2m run is not available)", "-", INCONCLUSIVE, True))
    else:
        fb = first_goal_stats(online.train("success"))
        n = min(len(fg["before"]), len(fb["before"]))
        d = diff_stats((fg["before"][:n], np.ones(n)), (fb["before"][:n], np.ones(n)))
        res.rows.append(Row(
            "episodes before the first goal (censored at the limit), none − linear prior", paper,
            f"{fmt(fg['before_mean']['mean'], '.2f')} vs {fmt(fb['before_mean']['mean'], '.2f')}:"
            f" {fmt_diff(d, '+.2f')}",
            f"log-rank {fmt_p(logrank_p((fg['times'], fg['reached']), (fb['times'], fb['reached'])))}",
            verdict_effect(*d["ci"], MARGIN_EPISODES, +1), True))
    if "qran" in run.controllers:
        r = rate_stats(run.eval("qran")[0])
        res.rows.append(Row("greedy Q-RAN after training: success rate", "(not reported)",
                            fmt_rate(r), "-", NO_VERDICT))
    res.paper = f"first goal after {PAPER_FIRST_GOAL} episodes"
    res.ours = (f"first goal: median {_fmt_q(fg['median'], e)} episodes; {fg['k']}/{fg['n']} "
                f"seeds within {e}")
    if e < PAPER_FIRST_GOAL:
        res.notes.append(f"The episode budget ({e}) is below the paper's {PAPER_FIRST_GOAL}: a "
                         "seed that has not reached the goal is censored there, so the first row "
                         "can hold or fail only if the first goals come earlier than that.")
    res.notes += [n for n in (_failure_note(run, 0, run.controllers), _probe_note(run, 0)) if n]
    return res


def analyze_layered(run: RunData) -> ClaimResult:
    """Claim 3 (Section V-B, 4 m): linear -> supervised RAN -> Q-RAN with the RAN as prior."""
    res = ClaimResult(CLAIM_BY_ID["layered-4m"], "", run.name)
    res.rows += _controller_rows(run, 0, "ran", "linear", PAPER_RAN_4M, PAPER_LINEAR_4M, True)
    res.rows += _controller_rows(run, 0, "qran", "ran", PAPER_QRAN_4M, PAPER_RAN_4M, True)
    res.rows += _controller_rows(run, 0, "qran", "linear", PAPER_QRAN_4M, PAPER_LINEAR_4M, False)
    rates, steps = {}, {}
    for name, paper in (("linear", PAPER_LINEAR_4M), ("ran", PAPER_RAN_4M),
                        ("qran", PAPER_QRAN_4M)):
        s, t, _ = run.eval(name)
        rates[name], steps[name] = rate_stats(s), steps_stats(s, t)
        res.rows += [_match_rate_row(f"{NAMES[name]}: success rate", rates[name], paper),
                     _match_steps_row(f"{NAMES[name]}: steps to the goal", steps[name], paper)]
    rows, behaviour = behaviour_rows(run, 0, "ran_discrete", PAPER_QRAN_4M)
    res.rows += rows
    res.rows += [_path_row(run, 0, "linear", "ran", "the RAN controller improves the trajectory"
                           " (Fig. 7)"),
                 _path_row(run, 0, "ran", "qran", "Q-RAN improves it further, less overshoot "
                           "(Fig. 7)")]
    res.paper = "Q-RAN 10/10, 518 ± 19; RAN 9/10, 618 ± 28; linear 7/10, 685 ± 30"
    res.ours = ", ".join(f"{NAMES[n]} {fmt(rates[n]['rate'])}, {fmt(steps[n]['mean'], '.0f')}"
                         for n in ("qran", "ran", "linear"))
    res.notes += [n for n in (_failure_note(run, 0, [
        c for c in ("linear", "ran", "ran_discrete", "qran") if c in run.controllers]),
        _probe_note(run, 0), behaviour) if n]
    return res


def _zero_share(run: RunData, c: int) -> tuple[float, float]:
    """(share of the last-window steps with v_rot = 0, mean |v_rot| there) of Q-RAN, or NaNs."""
    t = run.traj("qran", c)
    if t is None:
        return math.nan, math.nan
    vals = [v for v in window_values(t[0][..., 5], t[1]) if v.size]
    if not vals:
        return math.nan, math.nan
    allv = np.concatenate(vals)
    return float(np.mean(allv == 0.0)), float(np.mean(np.abs(allv)))


def no_gain_rows(name_a: str, name_b: str, a: tuple, b: tuple, paper: str,
                 primary: bool) -> list[Row]:
    """Rows for a claimed "no gain" of condition a over b: success gain, steps saved.

    Args:
      name_a, name_b: how the report names the two conditions.
      a, b: (success [S, P], steps [S, P]) of each condition's greedy Q-RAN.
      paper: the paper's side of the comparison.
      primary: the rows decide the claim's verdict.
    """
    (sa, ta), (sb, tb) = a, b
    ra, rb, ma, mb = rate_stats(sa), rate_stats(sb), steps_stats(sa, ta), steps_stats(sb, tb)
    d_rate, d_steps = rate_diff(sa, sb), steps_diff(sb, tb, sa, ta)
    mw = mannwhitney_p(per_seed_mean_steps(sa, ta), per_seed_mean_steps(sb, tb))
    return [
        Row(f"success gain of {name_a} over {name_b}", paper,
            f"{fmt(ra['rate'])} vs {fmt(rb['rate'])}: {fmt_diff(d_rate)}",
            f"Fisher {fmt_p(fisher_p(ra['k'], ra['n'], rb['k'], rb['n']))}",
            verdict_no_gain(*d_rate["ci"], MARGIN_RATE, +1), primary),
        Row(f"steps saved by {name_a} against {name_b}", paper,
            f"{fmt(ma['mean'], '.1f')} vs {fmt(mb['mean'], '.1f')}: saved "
            f"{fmt_diff(d_steps, '+.1f')}",
            f"Mann-Whitney (per-seed means) {fmt_p(mw)}",
            verdict_no_gain(*d_steps["ci"], MARGIN_STEPS, +1), primary),
    ]


def analyze_action_set(run: RunData) -> ClaimResult:
    """Claim 4: the five-action set gains nothing over the bang-bang set."""
    res = ClaimResult(CLAIM_BY_ID["action-set"], "", run.name)
    c2, c5 = run.condition("qlearning.actions", BANG_BANG), run.condition("qlearning.actions",
                                                                         FIVE_ACTIONS)
    if c2 is None or c5 is None:
        res.rows.append(Row("the two action sets", "no gain", "- (the run does not sweep "
                            "qlearning.actions over both sets)", "-", INCONCLUSIVE, True))
        return res
    s2, t2, _ = run.eval("qran", c2)
    s5, t5, _ = run.eval("qran", c5)
    r2, r5, st2, st5 = rate_stats(s2), rate_stats(s5), steps_stats(s2, t2), steps_stats(s5, t5)
    res.rows += no_gain_rows("{-8, -4, 0, 4, 8}", "{-8, 8}", (s5, t5), (s2, t2),
                             "none (did not outperform)", primary=True)
    res.rows += [
        Row("Q-RAN {-8, 8}: success rate; steps", "best results (Section V-A)",
            f"{fmt_rate(r2)}; {fmt_steps(st2)}", "-", NO_VERDICT),
        Row("Q-RAN {-8, -4, 0, 4, 8}: success rate; steps", "(not reported)",
            f"{fmt_rate(r5)}; {fmt_steps(st5)}", "-", NO_VERDICT),
    ]
    res.rows += labelled_behaviour_rows(run, [("{-8, 8}", c2), ("{-8, -4, 0, 4, 8}", c5)])
    chatter = {}
    for c in (c2, c5):
        t = run.traj("qran", c)
        chatter[c] = None if t is None else sign_changes(t[0][..., 5], t[1])
    z5, mean_abs5 = _zero_share(run, c5)
    if chatter[c2] is not None:
        m2 = mean_stats(chatter[c2])
        m5 = mean_stats(chatter[c5])
        res.rows.append(Row(f"Q-RAN sign changes of v_rot over the last {CHATTER_WINDOW} steps",
                            "Q-RAN: v_rot approaches zero at the goal (Fig. 5b)",
                            f"{{-8, 8}}: {fmt_vci(m2['mean'], m2['ci'], '.2f')}; "
                            f"{{-8, -4, 0, 4, 8}}: {fmt_vci(m5['mean'], m5['ci'], '.2f')}",
                            f"Mann-Whitney {fmt_p(mannwhitney_p(chatter[c2], chatter[c5]))}",
                            NO_VERDICT))
        res.notes.append(
            f"Fig. 5b's \"v_rot approaches zero\" cannot happen with A = {{-8, 8}}: |v_rot| is 8 "
            f"deg/s at every step. What the simulation shows instead: over the last "
            f"{CHATTER_WINDOW} steps of each recorded episode the bang-bang Q-RAN changed the sign "
            f"of v_rot {fmt(m2['mean'], '.1f')} times on average; with the five actions it chose "
            f"v_rot = 0 at {fmt(100 * z5, '.0f')}% of those steps (mean |v_rot| "
            f"{fmt(mean_abs5, '.1f')} deg/s) and changed sign {fmt(m5['mean'], '.1f')} times.")
    res.paper = "no gain from the larger set"
    res.ours = (f"{{-8, 8}} {fmt(r2['rate'])}, {fmt(st2['mean'], '.0f')} steps; {{-8..8}} "
                f"{fmt(r5['rate'])}, {fmt(st5['mean'], '.0f')} steps")
    res.notes += [n for n in (_failure_note(run, c2, ["qran"]).replace(
        "Evaluation failures", "{-8, 8}: evaluation failures"),
        _failure_note(run, c5, ["qran"]).replace("Evaluation failures",
                                                 "{-8, -4, 0, 4, 8}: evaluation failures")) if n]
    return res


def group_timing(run: RunData, c: int) -> dict[str, Any] | None:
    """The timing ``qran reproduce`` recorded for the compile group holding condition ``c``."""
    for g in run.meta.get("groups", []):
        if c in g.get("conditions", []):
            return g
    return None


def _reused_text(*named: tuple[str, Mapping[str, Any]]) -> str:
    """A note for each (name, timing) whose group ``qran reproduce`` took from an earlier
    experiment of the process that ran the same condition: its chunks are that run's."""
    return "".join(f"; the {name}'s chunks are those of `{t['reused_from']}`'s training of the "
                   "same condition in the same process" for name, t in named
                   if t.get("reused_from"))


def basis_cost_rows(cost: Mapping[str, Any] | None) -> list[Row]:
    """The basis's own cost (``study.basis_cost``): the time saved per slot of a RAN update at
    equal capacity, paired by repeat (a primary row: what Section III claims), and each basis's
    ns per slot (none if not measured)."""
    if not cost:
        return []
    g, q = (np.asarray(cost["ns_per_slot"][b], float) for b in ("gaussian", "quadratic"))
    rng = np.random.default_rng(BOOT_SEED)
    pick = rng.integers(0, g.size, (N_BOOT, g.size))  # repeats resampled in pairs
    saving = 1 - q.mean() / g.mean()
    ci = percentile_interval(1 - q[pick].mean(1) / g[pick].mean(1))
    where = f"ran.update, {cost['capacity']} slots, {cost['batch']} networks, {g.size} repeats"
    rows = [Row("the basis's own cost: time saved per slot of a RAN update at equal capacity",
                "faster (Section III)", f"{fmt(100 * saving, '+.1f')}% [{fmt(100 * ci[0], '+.1f')}"
                f", {fmt(100 * ci[1], '+.1f')}]% ({where})",
                f"Mann-Whitney {fmt_p(mannwhitney_p(g, q))}", verdict_effect(*ci, MARGIN_SPEED, +1),
                True)]
    for name, x in (("Gaussian", g), ("quadratic", q)):
        rows.append(Row(f"{name}: ns per slot of a RAN update", "(not reported)",
                        f"{fmt(np.median(x), '.2f')} (median of {x.size})", "-", NO_VERDICT))
    return rows


def analyze_basis(run: RunData) -> ClaimResult:
    """Claim 5: the quadratic basis (eq. 13) is faster per step, at no cost in the result."""
    res = ClaimResult(CLAIM_BY_ID["basis"], "", run.name)
    cg, cq = run.condition("ran.basis", "gaussian"), run.condition("ran.basis", "quadratic")
    if cg is None or cq is None:
        res.rows.append(Row("the two bases", "quadratic faster", "- (the run does not sweep "
                            "ran.basis over both)", "-", INCONCLUSIVE, True))
        return res
    tg, tq = group_timing(run, cg), group_timing(run, cq)
    own = basis_cost_rows(run.meta.get("basis_cost"))
    # The whole training step is primary only where the basis's own cost was not measured.
    end_to_end_primary = not own
    what = "wall time saved per training step by the quadratic basis (relative)"
    saving_text = "time saved: -"
    if tg is None or tq is None or min(len(tg.get("chunk_s", [])), len(tq.get("chunk_s", []))) < 2:
        res.rows.append(Row(what, "faster (Section III)", "- (fewer than 2 timed chunks after "
                            "the compiling one per basis)", "-", INCONCLUSIVE,
                            end_to_end_primary))
    else:
        a, b = np.asarray(tg["chunk_s"], float), np.asarray(tq["chunk_s"], float)
        reused = _reused_text(("Gaussian", tg), ("quadratic", tq))
        rng = np.random.default_rng(BOOT_SEED)
        ma = a[rng.integers(0, a.size, (N_BOOT, a.size))].mean(1)
        mb = b[rng.integers(0, b.size, (N_BOOT, b.size))].mean(1)
        saving = 1 - b.mean() / a.mean()
        ci = percentile_interval(1 - mb / ma)
        saving_text = f"time saved {fmt(100 * saving, '+.1f')}%"
        res.rows.append(Row(what, "faster (Section III)",
                            f"{fmt(100 * saving, '+.1f')}% [{fmt(100 * ci[0], '+.1f')}, "
                            f"{fmt(100 * ci[1], '+.1f')}]% (chunk times after compilation, "
                            f"{a.size} and {b.size} chunks{reused})",
                            f"Mann-Whitney (chunk times) {fmt_p(mannwhitney_p(a, b))}",
                            verdict_effect(*ci, MARGIN_SPEED, +1), end_to_end_primary))
        for name, g in (("Gaussian", tg), ("quadratic", tq)):
            res.rows.append(Row(f"{name}: training wall time per agent step",
                                "(not reported)",
                                f"{fmt(1e6 * g['train_s'] / max(g['agent_steps'], 1), '.2f')} us "
                                f"over the training phase ({fmt(g['train_s'], '.1f')} s / "
                                f"{g['agent_steps']} agent steps; its first chunk compiles "
                                "unless an earlier experiment of the process compiled the same "
                                f"program); {fmt(1e6 * g['steady_s_per_step'], '.2f')} us over "
                                "the chunks after the first",
                                "-", NO_VERDICT))
    res.rows += own
    sg, stg, _ = run.eval("qran", cg)
    sq, stq, _ = run.eval("qran", cq)
    rg, rq = rate_stats(sg), rate_stats(sq)
    res.rows += no_gain_rows("the Gaussian", "the quadratic basis", (sg, stg), (sq, stq),
                             "none (implied)", primary=False)
    res.rows += labelled_behaviour_rows(run, [("Gaussian", cg), ("quadratic", cq)])
    for name, c in (("Gaussian", cg), ("quadratic", cq)):
        n = run.train("neurons", c)
        if n.shape[1]:
            m = mean_stats(n[:, -1])
            res.rows.append(Row(f"{name}: neurons at the end of training", "(not reported)",
                                f"{fmt_vci(m['mean'], m['ci'], '.1f')}", "-",
                                NO_VERDICT))
    res.paper = "quadratic basis for speed"
    if own:
        saving_text = f"own cost: {own[0].ours.split(' (')[0]} per slot; whole step: {saving_text}"
    res.ours = f"Gaussian {fmt(rg['rate'])}, quadratic {fmt(rq['rate'])}; {saving_text}"
    res.notes.append("Both bases compute every one of the capacity's padded slots at every "
                     "step (docs/benchmarks.md), so the saving is that of exp() against a few "
                     "multiplications, not that of fewer neurons. Section III adopts the "
                     "quadratic basis because computing many Gaussians is slow: the primary row "
                     "is the basis's own cost, RAN updates timed at equal capacity. The whole "
                     "training step (not primary where the own cost was measured) also holds "
                     "the camera and the rest of the step, and the quadratic basis's Q-RAN "
                     "grows more neurons, so it computes more slots; with three chunks a basis "
                     "its interval is wide and its verdict moves from run to run. The timings "
                     "come from one machine that may have been shared with other jobs.")
    return res


def analyze(claim_id: str, runs: Mapping[str, RunData | None], dynamics: str = "") -> ClaimResult:
    """The analysis of claim ``claim_id`` from ``runs`` (claim id -> run or None)."""
    run = runs.get(claim_id)
    spec = CLAIM_BY_ID[claim_id]
    if run is None:
        return ClaimResult(spec, dynamics, None, paper="", ours="not run")
    fns: dict[str, Callable[[], ClaimResult]] = {
        "online-2m": lambda: analyze_online(run),
        "no-bootstrap": lambda: analyze_no_bootstrap(run, runs.get("online-2m")),
        "layered-4m": lambda: analyze_layered(run),
        "action-set": lambda: analyze_action_set(run),
        "basis": lambda: analyze_basis(run),
    }
    res = fns[claim_id]()
    res.dynamics = dynamics
    return res
