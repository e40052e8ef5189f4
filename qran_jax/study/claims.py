"""The claims of Section V: what each says, the paper's numbers, and what its analysis gives.

One claim per ``configs/paper/<id>.toml`` (``CLAIMS``); the paper's numbers (``PAPER_*``, reusing
``calibration.PAPER_LINEAR`` / ``PAPER_RAN``: 10 trials per controller, one training run); a
claim's analysis on one run (``claim_analyses.analyze``) is a ``ClaimResult``: rows of its table
(``Row``), notes, figures and the episode strips (``Strip``, picked by ``strip_episodes``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from qran_jax.run.results import RunData
from qran_jax.study.calibration import PAPER_LINEAR, PAPER_RAN, PaperResult
from qran_jax.study.verdicts import combine

# The controllers as the report names them.
NAMES = {"linear": "linear", "ran": "RAN", "qran": "Q-RAN",
         "linear_discrete": "behaviour (linear discretized)",
         "ran_discrete": "behaviour (RAN discretized)",
         "qran_fallback": "Q-RAN falling back on the prior"}

# The paper's numbers (10 trials per controller; "+-" read as the spread of the trials, as in
# docs/calibration.md).
PAPER_LINEAR_2M = PAPER_LINEAR[2.0]
PAPER_QRAN_2M = PaperResult(10, 10, 405.0, 12.0, "Section V-A")
PAPER_LINEAR_4M = PAPER_LINEAR[4.0]
PAPER_RAN_4M = PAPER_RAN[4.0]
PAPER_QRAN_4M = PaperResult(10, 10, 518.0, 19.0, "Section V-B")
PAPER_EPISODES = 23  # training episodes of the online run (Section V-A)
PAPER_NEURONS = 263  # neurons after them, one run (Fig. 4b)
PAPER_EXAMPLES = 10000  # "some 10000 training examples" (Fig. 4b)
PAPER_FIRST_GOAL = 30  # episodes to the first goal without bootstrapping, one run (Section V-A)


@dataclasses.dataclass(frozen=True)
class ClaimSpec:
    """One claim of Section V and its experiment (``configs/paper/<id>.toml``)."""

    id: str
    section: str
    title: str
    statement: str


CLAIMS: tuple[ClaimSpec, ...] = (
    ClaimSpec("online-2m", "V-A", "Online Q-RAN bootstrapped by the linear controller, 2 m",
              "After 23 training episodes Q-RAN docks 10/10 in 405 +- 12 steps against the "
              "linear controller's 8/10 in 458 +- 14, on a straighter path (Fig. 4a) and without "
              "the linear controller's terminal chattering (Fig. 5); 263 neurons from some "
              "10000 examples, still growing (Fig. 4b)."),
    ClaimSpec("no-bootstrap", "V-A", "Without bootstrapping (prior none)",
              "Without the prior controller the robot first reached the goal after 30 episodes; "
              "bootstrapping is what makes online learning feasible."),
    ClaimSpec("layered-4m", "V-B", "Layered learning, 4 m",
              "The supervised RAN controller improves on the linear controller (9/10, 618 +- 28 "
              "against 7/10, 685 +- 30) and Q-RAN bootstrapped by it improves further (10/10, "
              "518 +- 19), with less overshoot (Figs. 7, 8)."),
    ClaimSpec("action-set", "V-A", "Action sets {-8, 8} vs {-8, -4, 0, 4, 8}",
              "The larger action set did not outperform the bang-bang set."),
    ClaimSpec("basis", "III", "Gaussian (eq. 7) vs quadratic (eq. 13) basis",
              "The quadratic basis is used to speed up the computation (implied: at no cost in "
              "the result)."),
)
CLAIM_IDS = tuple(c.id for c in CLAIMS)
CLAIM_BY_ID = {c.id: c for c in CLAIMS}


@dataclasses.dataclass
class Row:
    """One line of a claim's table."""

    what: str
    paper: str
    ours: str
    test: str
    verdict: str
    primary: bool = False


@dataclasses.dataclass
class Strip:
    """One episode strip of a claim's section: an evaluation episode of a trajectory seed drawn
    frame by frame (``strip_episodes`` picks it, ``reproduce.make_strips`` draws it).

    Attributes:
      controller: the controller evaluated.
      outcome: "success" (at the goal) or "failure" (not at the goal: a failure or the time-out).
      episode: (condition, seed, pose) of the first such episode, or None: there is none.
      path: the PNG, relative to REPORT.md ("": not drawn).
      text: what the strip shows, or why there is none.
      note: where the figure was drawn, when not by this report (a report-only pass keeps the
        figure the run's own invocation drew where its replay here ends otherwise).
    """

    controller: str
    outcome: str
    episode: tuple[int, int, int] | None
    path: str = ""
    text: str = ""
    note: str = ""


def strip_episodes(run: RunData) -> list[Strip]:
    """For each evaluated controller (the behaviour policies "<prior>_discrete" aside: their
    rows are in the table), the first successful and the first failed evaluation episode among
    the trajectory seeds (by condition, then seed, then pose), not drawn yet; where there is
    none the strip says so."""
    out = []
    for ctrl in (c for c in run.controllers if not c.endswith("_discrete")):
        traj = run.arrays.get(f"traj_{ctrl}")
        n_traj = 0 if traj is None else traj.shape[1]
        success = np.asarray(run.arrays[f"eval_{ctrl}_success"][:, :n_traj], bool)
        for outcome, hits, none in (("success", success, "none succeeded"),
                                    ("failure", ~success, "none failed")):
            found = np.argwhere(hits)
            if len(found):
                out.append(Strip(ctrl, outcome, (int(found[0, 0]), int(found[0, 1]),
                                                 int(found[0, 2]))))
            else:
                why = (f"{none} ({hits.size} episodes of the trajectory seeds)" if n_traj
                       else "no trajectory seed was saved")
                out.append(Strip(ctrl, outcome, None, text=why))
    return out


@dataclasses.dataclass
class ClaimResult:
    """A claim analysed on one dynamics' run (``run`` None: not run); ``strips`` and
    ``strip_note`` are its episode strips and why some were not drawn (``reproduce``)."""

    claim: ClaimSpec
    dynamics: str
    run: str | None
    rows: list[Row] = dataclasses.field(default_factory=list)
    notes: list[str] = dataclasses.field(default_factory=list)
    paper: str = ""
    ours: str = ""
    figures: list[str] = dataclasses.field(default_factory=list)
    strips: list[Strip] = dataclasses.field(default_factory=list)
    strip_note: str = ""
    # controller -> {"rate": rate_stats, "steps": steps_stats}, for the report's headline
    measured: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def verdict(self) -> str:
        if self.run is None:
            return "not run"
        return combine([r.verdict for r in self.rows if r.primary])

    def to_dict(self) -> dict[str, Any]:
        return {"claim": self.claim.id, "section": self.claim.section, "dynamics": self.dynamics,
                "run": self.run, "verdict": self.verdict, "paper": self.paper, "ours": self.ours,
                "rows": [dataclasses.asdict(r) for r in self.rows], "notes": self.notes,
                "figures": self.figures, "strips": [dataclasses.asdict(s) for s in self.strips],
                "strip_note": self.strip_note}
