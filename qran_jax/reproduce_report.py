"""How ``qran reproduce`` writes its report: every claim analysed from the runs under
``DIR/runs`` (``claim_analyses.analyze``), the studies, controls, headroom, switching-line
probes and ladder found there, the figures and episode strips (drawn in a thread beside the later
parts when the runs were just made), and ``DIR/REPORT.md`` and ``DIR/report.json``, atomically.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from qran_jax.reproduce_plan import (
    HEADROOM_STUDIES,
    HEADROOM_STUDY,
    ReproduceError,
    dynamics_list,
    ladder_spec,
    learner_claims,
    run_name,
)
from qran_jax.run import compile_cache
from qran_jax.run import results as results_mod
from qran_jax.study import beyond as beyond_mod
from qran_jax.study import claim_analyses, report, switching_line, verdicts
from qran_jax.study import claims as claims_mod
from qran_jax.study import controls as controls_mod
from qran_jax.study import ladder as ladder_mod
from qran_jax.study import provenance as provenance_mod
from qran_jax.study import studies as studies_mod
from qran_jax.viz.report_figures import (
    KeptStrips,
    beyond_figure,
    control_figures,
    kept_strips,
    ladder_figure,
    line_figures,
    make_figures,
    make_strips,
    study_figure,
)


def fmt_s(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def _run_meta(run: results_mod.RunData, claim: str, dyn: str) -> dict[str, Any]:
    from qran_jax.run import config as cfg_mod

    m = run.meta
    return {
        "run": run.name, "claim": claim, "dynamics": m.get("dynamics", dyn),
        "profile": m.get("profile", (run.config.get("env") or {}).get("profile")),
        "config_hash": m.get("config_hash") or provenance_mod.config_hash(
            {k: v for k, v in run.config.items() if k not in cfg_mod.IGNORED_TABLES}),
        "seeds": run.seeds, "root_seed": int(run.experiment.get("root_seed", 0)),
        "eval_poses": run.experiment.get("eval_poses"), "wall_s": m.get("wall_s"),
        "compile_s": m.get("compile_s"), "device_kind": m.get("device_kind", "?"),
        "jaxlib": (run.config.get("versions") or {}).get("jaxlib"), "source": m.get("source"),
        "groups": m.get("groups", []),
    }


def study_runs(runs_dir: Path, ids: Sequence[str] = studies_mod.STUDY_IDS
               ) -> dict[tuple[str, str], list[results_mod.RunData]]:
    """The runs under ``runs_dir`` of the studies (or controls) ``ids`` (config.json's
    ``reproduce.study``), by (study, dynamics), each list in part order."""
    found: dict[tuple[str, str], list[tuple[int, results_mod.RunData]]] = {}
    if not runs_dir.is_dir():
        return {}
    for path in sorted(runs_dir.iterdir()):
        if not (path / "metrics.npz").is_file() or not (path / "config.json").is_file():
            continue
        meta = json.loads((path / "config.json").read_text()).get("reproduce") or {}
        if meta.get("study") not in ids:
            continue
        run = results_mod.load_run(path)
        key = (meta["study"], meta.get("dynamics", "kinematic"))
        found.setdefault(key, []).append((int(meta.get("part_index", 0)), run))
    return {k: [r for _, r in sorted(v, key=lambda p: p[0])] for k, v in found.items()}


def headroom_docs(runs_dir: Path, label: str | None = None) -> list[dict[str, Any]]:
    """The ``improve.json`` documents ``run_headroom`` wrote (those of ``label`` if given),
    sorted by label and decision period."""
    docs = [json.loads(p.read_text()) for p in sorted(runs_dir.glob("headroom-*/improve.json"))]
    docs = [d for d in docs if label is None or d.get("label") == label]
    return sorted(docs, key=lambda d: (d.get("label", ""), d.get("decision_period", 0)))


def claim_runs(runs_dir: Path, dyn: str, both: bool) -> dict[str, results_mod.RunData | None]:
    """Every claim's run of dynamics ``dyn`` under ``runs_dir`` (None where it has none)."""
    runs: dict[str, results_mod.RunData | None] = {}
    for claim in claims_mod.CLAIM_IDS:
        path = runs_dir / run_name(claim, dyn, both)
        runs[claim] = results_mod.load_run(path) if (path / "metrics.npz").is_file() else None
    return runs


Drawn = tuple[list[str], list[claims_mod.Strip], str]  # a claim's figures, strips, strip note
def draw_claim(claim: str, run: results_mod.RunData,
               runs: dict[str, results_mod.RunData | None], fig_dir: Path,
               kept: KeptStrips | None = None) -> Drawn:
    """A claim's figures and episode strips, drawn into ``fig_dir`` (REPORT.md's links);
    ``kept``: an earlier report's strips over the same runs (``make_strips``)."""
    figures = make_figures(claim, run, runs, fig_dir)
    return (figures, *make_strips(run, fig_dir, kept))


def draw_claims(out: Path, dynamics: str) -> dict[tuple[str, str], Drawn]:
    """``draw_claim`` of every claim run under ``out/runs``, by (dynamics, claim)."""
    drawn = {}
    for dyn in dynamics_list(dynamics):
        runs = claim_runs(out / "runs", dyn, dynamics == "both")
        for claim, run in runs.items():
            if run is not None:
                drawn[(dyn, claim)] = draw_claim(claim, run, runs, out / "figures")
    return drawn


class Beside(threading.Thread):
    """``draw_claims`` in a thread of its own, while the later parts run.

    The claims' figures and strips need only the claims' runs. Drawn in the main thread after
    every part, they kept one core busy while the other waited; beside the headroom they use
    what its two devices leave. ``result()`` waits for them and raises what the drawing
    raised; the thread's wall and compile seconds are a part of ``parts`` (``part_clock``).
    """

    NAME = "claims' figures and strips (beside the later parts)"

    def __init__(self, out: Path, dynamics: str, parts: dict[str, dict[str, float]]) -> None:
        super().__init__(daemon=True, name="draw-claims")  # an interrupt need not wait for it
        self._args, self._parts = (out, dynamics), parts
        self._drawn: dict[tuple[str, str], Drawn] = {}
        self._error: BaseException | None = None

    def run(self) -> None:
        try:
            with part_clock(self.NAME, self._parts):
                self._drawn = draw_claims(*self._args)
        except BaseException as err:  # noqa: BLE001 (re-raised in the main thread)
            self._error = err

    def result(self) -> dict[tuple[str, str], Drawn]:
        self.join()
        if self._error is not None:
            raise self._error
        return self._drawn


def write_report(out: Path, claims_run: Sequence[str], dynamics: str, provenance: dict[str, Any],
                 command: str, drawn: dict[tuple[str, str], Drawn] | None = None,
                 kept: KeptStrips | None = None) -> tuple[Path, int]:
    """Analyses every claim from the run directories under ``out/runs`` and writes REPORT.md,
    report.json and the figures; then every study run found there and "What it takes".
    ``drawn``: claims' figures and strips drawn already (``draw_claims``), by (dynamics, claim);
    ``kept``: the strips an earlier report over these runs drew (``kept_strips``).
    Returns (REPORT.md's path, the number of figures)."""
    drawn = drawn or {}
    runs_dir, fig_dir = out / "runs", out / "figures"
    both = dynamics == "both"
    results, metas, n_fig = [], [], 0
    for dyn in dynamics_list(dynamics):
        runs = claim_runs(runs_dir, dyn, both)
        for claim in claims_mod.CLAIM_IDS:
            res = claim_analyses.analyze(claim, runs, dyn)
            if res.run and claim in learner_claims():
                docs = ladder_mod.load(runs_dir, prefix=f"learner-{res.run}-")
                rows, notes = claim_analyses.learner_rows(docs, learner_claims()[claim])
                res.rows += rows
                res.notes += notes
                if docs:
                    res.measured["learner"] = docs[0]
            run = runs[claim]
            if run is not None:
                res.figures, res.strips, res.strip_note = (
                    drawn[(dyn, claim)] if (dyn, claim) in drawn
                    else draw_claim(claim, run, runs, fig_dir, kept))
                n_fig += len(res.figures) + sum(1 for s in res.strips if s.path)
                metas.append(_run_meta(run, claim, dyn))
            results.append(res)
    found = study_runs(runs_dir)
    studies, takes, past = [], [], []
    for dyn in dynamics_list(dynamics):
        of_dyn = []
        for study in studies_mod.STUDY_IDS:
            runs_of = found.get((study, dyn))
            if not runs_of:
                continue
            res = studies_mod.analyze_study(study, runs_of, dyn if both else "")
            if study == HEADROOM_STUDY:
                res.headroom = headroom_docs(runs_dir, HEADROOM_STUDY)
            if study == beyond_mod.STUDY:
                past.append(beyond_section(runs_of, runs_dir, fig_dir, dyn if both else ""))
                n_fig += 1
            if res.cells:
                res.figures = [study_figure(res, fig_dir)]
                n_fig += 1
            metas += [_run_meta(r, study, dyn) for r in runs_of]
            of_dyn.append(res)
        if of_dyn:
            takes.append(studies_mod.analyze_what_it_takes(of_dyn, dyn if both else ""))
        studies += of_dyn
    controls = []
    for cid, runs_of in sorted(study_runs(runs_dir, controls_mod.CONTROL_IDS).items(),
                               key=lambda kv: controls_mod.CONTROL_IDS.index(kv[0][0])):
        res = controls_mod.analyze_control(cid[0], runs_of)
        res.figures = control_figures(res, fig_dir)
        n_fig += len(res.figures)
        metas += [_run_meta(r, cid[0], "-") for r in runs_of]
        controls.append(res)
    headroom = [d for d in headroom_docs(runs_dir) if d.get("label") not in HEADROOM_STUDIES]
    ladder = ladder_mod.analyze(ladder_mod.load(runs_dir, _ladder_order()))
    ladder_fig = ladder_figure(ladder.docs, fig_dir) if ladder.docs else None
    n_fig += ladder_fig is not None
    line_docs = switching_line.load(runs_dir)
    line = report.LineSection(switching_line.analyze(line_docs),
                              line_figures(line_docs, fig_dir))
    n_fig += len(line.figures)
    text = report.render(results, provenance, metas, command, studies, takes, controls,
                         headroom, line, report.LadderSection(ladder, ladder_fig), past)
    write_atomic(out / "REPORT.md", text)
    write_atomic(out / "report.json", json.dumps(
        {"provenance": provenance, "runs": metas, "claims": [r.to_dict() for r in results],
         "studies": [s.to_dict() for s in studies],
         "what_it_takes": [t.to_dict() for t in takes],
         "controls": [c.to_dict() for c in controls],
         "headroom": [{k: v for k, v in d.items() if k != "config"} for d in headroom],
         "switching_line": [{k: v for k, v in d.items() if k != "config"} for d in line_docs],
         "ladder": ladder.docs, "beyond": [b.to_dict() for b in past],
         "rule": verdicts.RULE, "claims_run_now": list(claims_run)}, indent=2, default=str))
    return out / "REPORT.md", n_fig


def beyond_section(runs: Sequence[results_mod.RunData], runs_dir: Path, fig_dir: Path,
                   dynamics: str) -> beyond_mod.Section:
    """The study "beyond" analysed (``beyond.analyze``: its rollout step's documents, the
    reasons at the probe of its faithful part's config where the parts saved nets) and its
    figure drawn."""
    probe = None
    if any(k.startswith("trajnet_q_") for r in runs for k in r.arrays):
        from qran_jax.run import config as cfg_mod

        probe = ladder_mod.probe_states(cfg_mod.from_dict(runs[0].config),
                                        beyond_mod.PROBE_TRAJECTORIES)
    section = beyond_mod.analyze(runs, headroom_docs(runs_dir, beyond_mod.STUDY), probe, dynamics)
    section.figure = beyond_figure(section.to_dict(), runs[0].seeds, fig_dir)
    return section


def _ladder_order() -> list[str]:
    """The cells' names in the ladder file's order (none if it cannot be read)."""
    try:
        return [c.name for c in ladder_spec().cells]
    except ReproduceError:
        return []


def earlier_report(out: Path) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """What the report.json already in ``out`` says of the runs under ``out/runs``, read before
    a ``--report-only`` pass replaces it: the provenance of the invocation that made them (its
    own, or the one it carried if it was a report-only pass too; None where there is none),
    and the episode strips it drew (``kept_strips``)."""
    try:
        doc = json.loads((out / "report.json").read_text())
        prov = doc["provenance"]
    except (OSError, ValueError, KeyError, TypeError):
        return None, {}
    if not isinstance(prov, dict):
        return None, {}
    return (prov.get("runs_made_by") if prov.get("report_only") else prov), kept_strips(doc)


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


@contextlib.contextmanager
def part_clock(name: str, parts: dict[str, dict[str, float]]):
    """Times one part of the reproduction into ``parts[name]`` (wall and compile seconds) and
    prints a line when it ends."""
    t0 = time.perf_counter()
    with compile_cache.CompileClock() as clock:
        yield
    wall = time.perf_counter() - t0
    parts[name] = {"wall_s": round(wall, 1), "compile_s": round(clock.seconds, 1)}
    print(f"[{name}] done in {fmt_s(wall)} ({fmt_s(clock.seconds)} of it compiling)",
          file=sys.stderr, flush=True)
