"""Benchmark of real training runs: agents that finish and freeze, logs on, growth as it happens.

``bench_engine.py`` times steady-state chunks; this one times what a user waits for. Each row
builds the quickstart config (the paper's settings: 25 episodes from about 2 m, Table I) with
the row's dynamics, sensing, seeds, ``ran.capacity`` and ``experiment.start_capacity`` (0: the
buffers hold ``ran.capacity`` from the start; N: they start at N slots and double as the nets
grow), and runs ``Program.train`` twice in one process: the first run compiles, the second is
timed. Agent steps per second = the agents' training steps (``Agent.steps``, the finished
agents' frozen steps excluded) / the second run's wall time.

The memory bound: a training step must at least read the RAN's buffers once (centres [K, D],
widths and weights [K]) and write the centres and weights it changes (LMS touches every active
slot), ``4 K (2 D + 3)`` bytes for K slots of float32 and input dimension D = 3. On a GPU the
JSON divides the card's bandwidth by that to give the bound, and the fraction of it reached, for
the slots the agents ended with. It is a lower bound of the traffic (the env, the log and the
second basis evaluations of Q(s', .) come on top), so the fraction is an upper estimate.

Usage:
  python experiments/bench_run.py --quick                  # CPU: 64 seeds, kinematic
  python experiments/bench_run.py --seeds 65536 --configs kinematic:ideal,kinematic:camera \
      --start-capacities 0,64 --out PATH.json             # one GPU
  python experiments/bench_run.py --seeds 65536 --capacities 64,256,1024 --start-capacities 0
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import REPO, device_info  # noqa: E402

CONFIG = REPO / "configs" / "quickstart.toml"
DEFAULT_OUT = REPO / "experiments" / "results" / "bench_run.json"
# Peak memory bandwidth, bytes/s, by jax device_kind (vendor data sheets: SXM parts).
BANDWIDTH = {"NVIDIA H100 80GB HBM3": 3.35e12, "NVIDIA H200": 4.8e12}
INPUT_DIM = 3  # x = [alpha, beta, u] (eq. 2)


def bytes_per_step(slots: int, dim: int = INPUT_DIM) -> int:
    """The RAN bytes one training step must move at least: read all buffers, write w and mu."""
    return 4 * slots * (2 * dim + 3)


def measure(dynamics: str, sensing: str, seeds: int, capacity: int, start: int,
            episodes: int, chunk_steps: int) -> dict:
    """One row: compile run, then a timed run of ``Program.train`` (see the module docstring)."""
    import jax
    import numpy as np

    from qran_jax.run import config, engine

    sets = [f"env.dynamics='{dynamics}'", f"env.sensing='{sensing}'", f"experiment.seeds={seeds}",
            f"experiment.train_episodes={episodes}", f"ran.capacity={capacity}",
            f"experiment.start_capacity={start}", f"experiment.chunk_steps={chunk_steps}"]
    program = engine.build(config.load(CONFIG, sets))
    (group,) = program.groups
    setups = program.setups(group)
    walls, chunks = [], []
    for _ in range(2):
        count = [0]
        t0 = time.perf_counter()
        agents = program.train(group, setups, progress=lambda e, s, c=count: c.__setitem__(
            0, c[0] + 1))
        jax.block_until_ready(agents)
        walls.append(time.perf_counter() - t0)
        chunks.append(count[0])
    steps = int(np.asarray(agents.steps)[:seeds].sum())
    log = jax.tree.map(lambda x: np.asarray(x)[:seeds], agents.log)
    slots = int(agents.net.weights.shape[-1])
    row = dict(dynamics=dynamics, sensing=sensing, seeds=seeds, capacity=capacity,
               start_capacity=start, train_episodes=episodes, chunk_steps=chunk_steps,
               chunks=chunks[1], first_run_s=walls[0], timed_run_s=walls[1], agent_steps=steps,
               agent_steps_per_s=steps / walls[1], final_slots=slots,
               max_neurons=int(log.neurons.max()),
               mean_neurons_end=float(log.neurons[:, -1].mean()),
               train_success_last5=float(log.success[:, -5:].mean()),
               bytes_per_step_min=bytes_per_step(slots))
    bw = BANDWIDTH.get(jax.devices()[0].device_kind)
    if bw:
        bound = bw / row["bytes_per_step_min"]
        row.update(bandwidth_bytes_s=bw, memory_bound_steps_s=bound,
                   fraction_of_bound=row["agent_steps_per_s"] / bound)
    return row


def table(rows: list[dict]) -> str:
    """Markdown table of the rows."""
    lines = ["| dynamics | sensing | seeds | capacity | start slots | final slots | agent-steps/s "
             "| timed run s | first run s | neurons (max) | train success, last 5 | bound "
             "fraction |", "|" + "---|" * 12]
    for r in rows:
        frac = f"{r['fraction_of_bound']:.2f}" if "fraction_of_bound" in r else "-"
        lines.append(
            f"| {r['dynamics']} | {r['sensing']} | {r['seeds']} | {r['capacity']} "
            f"| {r['start_capacity'] or 'off'} | {r['final_slots']} | {r['agent_steps_per_s']:,.0f} "
            f"| {r['timed_run_s']:.2f} | {r['first_run_s']:.1f} | {r['max_neurons']} "
            f"| {r['train_success_last5']:.3f} | {frac} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="CPU sizes: 64 seeds, kinematic only")
    p.add_argument("--seeds", type=int, default=None, help="agents per row (default 4096; "
                   "quick 64)")
    p.add_argument("--episodes", type=int, default=25, help="training episodes (paper: 23-25)")
    p.add_argument("--configs", default=None, help="dynamics:sensing list (default kinematic:"
                   "ideal,kinematic:camera,mjx:ideal; quick kinematic:ideal,kinematic:camera)")
    p.add_argument("--capacities", default="512", help="ran.capacity list (default 512)")
    p.add_argument("--start-capacities", default="0,64", help="experiment.start_capacity list")
    p.add_argument("--chunk-steps", type=int, default=2500, help="experiment.chunk_steps")
    p.add_argument("--mjx-seeds", type=int, default=None, help="agents of mjx rows (--seeds)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON output path")
    a = p.parse_args(argv)
    seeds = a.seeds or (64 if a.quick else 4096)
    cfgs = a.configs or ("kinematic:ideal,kinematic:camera" if a.quick
                         else "kinematic:ideal,kinematic:camera,mjx:ideal")
    rows = []
    for item in cfgs.split(","):
        dynamics, sensing = item.split(":")
        n = (a.mjx_seeds or seeds) if dynamics == "mjx" else seeds
        for cap in (int(c) for c in a.capacities.split(",")):
            for start in (int(s) for s in a.start_capacities.split(",")):
                if start >= cap:
                    continue
                rows.append(measure(dynamics, sensing, n, cap, start, a.episodes, a.chunk_steps))
                print(table(rows[-1:]).splitlines()[-1], flush=True)
                write_json(a.out, dict(device=device_info(), argv=sys.argv[1:], rows=rows))
    print(table(rows))
    print(f"wrote {a.out}")
    return 0


def write_json(path: Path, data: dict) -> None:
    """Writes ``data`` atomically (after every row: a run cut short keeps the rows it made)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)


if __name__ == "__main__":
    raise SystemExit(main())
