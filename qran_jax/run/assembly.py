"""A run's results: one compile group's host arrays (``GroupResult``), cut per condition
(``split_group``) and stacked along the condition axis (``assemble``) into ``Results``, the
layout metrics.npz writes (docs/outputs.md).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import numpy as np

from qran_jax.run.agent import EpisodeLog, Outcome
from qran_jax.run.config import ExperimentConfig

# The probe arrays and what their leading axis counts (``Program.probe``; docs/outputs.md).
PROBE_AXES = {"q_grid": "trajectory_seeds", "agreement": "trajectory_seeds",
              "centres_outside": "seeds", "grid_alpha_deg": "conditions",
              "grid_beta_deg": "conditions", "return_bounds": "conditions"}
# The health measures of ``policy_probe.health``, [agents] each, as probe arrays "health_<name>".
HEALTH_NAMES = ("q_outside_grid", "max_abs_q", "q_outside_train", "max_abs_q_train", "failures",
                "failure_insertions", "flag_centres_outside", "flag_q_outside", "flag_max_abs_q",
                "flag_no_failure_insertion")
PROBE_AXES.update({f"health_{name}": "seeds" for name in HEALTH_NAMES})


def stack_trees(trees: list) -> Any:
    """The trees' leaves stacked along a new leading axis, as host arrays."""
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


class GroupResult(NamedTuple):
    """Host arrays for the agents of one compile group, leading axis = agent (condition-major).

    ``probe`` is ``Program.probe``'s dict (leading axes in ``PROBE_AXES``); ``nets`` the
    (Q-network, supervised net) of the trajectory rows in full slots, leading axis = those rows.
    """

    log: EpisodeLog
    outcomes: dict[str, Outcome]
    trajectories: dict[str, tuple[np.ndarray, np.ndarray]]
    probe: dict[str, np.ndarray]
    nets: tuple[Any, Any]
    curves: dict[str, Outcome] | None = None  # controller -> [agents, K, P] (``eval_at``)


class Results(NamedTuple):
    """Everything a run produced, as host arrays with a leading condition axis.

    Layout (C conditions, S seeds, E training episodes, K controllers, P poses, T seeds with
    trajectories, L = t_max steps, F = len(traj_fields)):
      ``train``: ``EpisodeLog`` of [C, S, E] arrays;
      ``eval``: controller name -> ``Outcome`` of [C, S, P] arrays;
      ``trajectories``: controller name -> ([C, T, P, L, F] float32, [C, T, P, L] bool mask);
      ``labels``: one dict per condition with its sweep values;
      ``probe``: the trained Q-functions probed (``Program.probe``, G = ``policy_probe.GRID``,
        A actions): ``q_grid`` [C, T, G, G, A], ``agreement`` [C, T], ``centres_outside``
        [C, S], ``grid_alpha_deg`` and ``grid_beta_deg`` [C, G], ``return_bounds`` [C, 2] and
        ``health_<name>`` [C, S] for each of ``HEALTH_NAMES``;
      ``nets``: per condition, the (Q-network, supervised net) pytrees of its T trajectory
        seeds, [T, ...] leaves in full slots (a list: compile groups may differ in structure);
      ``traj_fields``: the names of the F trajectory columns (the task's);
      ``curves``: with ``experiment.eval_at`` (K points), each learned controller's
        ``Outcome`` of [C, S, K, P] arrays after that many training episodes; else None.
    """

    train: EpisodeLog
    eval: dict[str, Outcome]
    trajectories: dict[str, tuple[np.ndarray, np.ndarray]]
    labels: list[dict[str, Any]]
    probe: dict[str, np.ndarray]
    nets: list[tuple[Any, Any]]
    traj_fields: tuple[str, ...]
    curves: dict[str, Outcome] | None = None


def split_group(res: GroupResult, group: Any, exp: ExperimentConfig) -> dict[int, tuple]:
    """A group's (``engine.Group``: its ``indices``) agent-major arrays cut into per-condition
    (log, outcomes, trajectories, probe, nets, curves)."""
    k = exp.kept_seeds
    out = {}
    for j, i in enumerate(group.indices):
        rows = slice(j * exp.seeds, (j + 1) * exp.seeds)
        cut = {"seeds": rows, "trajectory_seeds": slice(j * k, (j + 1) * k), "conditions": j}
        out[i] = (
            jax.tree.map(lambda x, r=rows: x[r], res.log),
            {c: jax.tree.map(lambda x, r=rows: x[r], o) for c, o in res.outcomes.items()},
            {c: (t[j * k:(j + 1) * k], m[j * k:(j + 1) * k])
             for c, (t, m) in res.trajectories.items()},
            {name: v[cut[PROBE_AXES[name]]] for name, v in res.probe.items()},
            jax.tree.map(lambda x, j=j: x[j * k:(j + 1) * k], res.nets),
            None if res.curves is None else {
                c: jax.tree.map(lambda x, r=rows: x[r], o) for c, o in res.curves.items()},
        )
    return out


def assemble(per_cond: dict[int, tuple], labels, controllers,
             traj_fields: tuple[str, ...]) -> Results:
    """Stacks per-condition pieces along a leading condition axis."""
    order = [per_cond[i] for i in range(len(labels))]
    train = stack_trees([o[0] for o in order])
    evals = {c: stack_trees([o[1][c] for o in order]) for c in controllers}
    trajs = {c: (np.stack([o[2][c][0] for o in order]), np.stack([o[2][c][1] for o in order]))
             for c in order[0][2]}
    # Action sets may differ between compile groups: Q grids are padded to the largest with NaN.
    n_act = max((o[3]["q_grid"].shape[-1] for o in order if "q_grid" in o[3]), default=0)
    grids = [np.pad(o[3]["q_grid"], [(0, 0)] * 3 + [(0, n_act - o[3]["q_grid"].shape[-1])],
                    constant_values=np.nan) for o in order if "q_grid" in o[3]]
    probe = {name: np.stack(grids if name == "q_grid" else [o[3][name] for o in order])
             for name in order[0][3]}
    curves = (None if order[0][5] is None else
              {c: stack_trees([o[5][c] for o in order]) for c in order[0][5]})
    return Results(train, evals, trajs, list(labels), probe, [o[4] for o in order],
                   traj_fields, curves)
