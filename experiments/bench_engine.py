"""Benchmark of the experiment engine: agent steps per second (environment + Q-RAN learner).

Each configuration (dynamics, sensing, batch) runs in its own subprocess: the agents are built
from ``configs/quickstart.toml`` (plus ``--set`` overrides) with ``engine.build``, placed as a run
places them (``Program.setups``: padded and sharded over the devices), initialized with
``Program.init``, then trained with the engine's compiled ``chunk_batch``: one warm-up chunk, then
``--chunks`` timed chunks of ``--chunk-steps`` agent steps, each ending with
``block_until_ready``. Agent steps per second = batch * chunk_steps / chunk time (best and median
over the chunks). The compile time of ``chunk_batch`` is measured apart (``lower().compile()``).

``train_episodes`` is set above what any agent can finish, so no agent freezes during the
benchmark: steps per agent / 50 + 2 (an episode from ~2 m takes ~440-500 steps under the linear
prior, and failing takes > 50: alpha drifts at most 0.8 deg per step toward its 80 deg bound).
It is kept that small because the engine writes and selects the [train_episodes] log buffers on
every step (4000 episodes cost ~30% on CPU). The JSON records the most episodes any agent
finished (``max_episodes_done``) and ``frozen_agents`` (must be 0).

Peak memory: on GPU/TPU the device's ``memory_stats()['peak_bytes_in_use']`` of the subprocess;
on CPU (no memory_stats) the subprocess's peak resident set ``ru_maxrss`` (Python, JAX, the
compiler and the buffers together), with its growth from before ``make_setups``. The JSON's
``memory_source`` says which.

Beside it: ``experiments/baseline_numpy.py``, the same learner in sequential NumPy (MuJoCo C
for mjx dynamics), batch 1, ideal sensing, and the vectorized NumPy learner (all agents as
arrays, ``baseline_numpy.run_vectorized``) at the kinematic ideal batches, with as many steps per
agent as the engine runs. ``--untuned`` adds every engine row again with
``qran_jax.run.cpu_tuning`` off (``engine-untuned``), for the tuning's ratio in the same run;
``--native-isa`` adds them without ``qran_jax.run.cpu_target``'s AVX2 cap
(``engine-native-isa``), for the cap's cost. Speedups = best engine agent-steps/s over the
sequential baseline's of the same dynamics (camera rows compare with the ideal-sensing
baseline) and over the vectorized learner's at the same batch (kinematic ideal rows).

A configuration ``gymnax:NAME`` (``--configs``; CartPole-v1 by default) runs the positive
control's faithful cell instead (``configs/controls/<name>.toml``'s base: Table I's Q-RAN on
the gymnax task, no prior), with ``train_episodes`` sized for episodes of 8 steps; it has no
NumPy baseline.

Usage:
  python experiments/bench_engine.py --quick
  python experiments/bench_engine.py --batches 1,16,256,4096 --mjx-batches 1,16,256
  python experiments/bench_engine.py --batches 1,256,4096,65536 --out PATH.json   # on a GPU
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import REPO, device_info, fmt_bytes, rss_bytes  # noqa: E402

DEFAULT_OUT = REPO / "experiments" / "results" / "bench_engine.json"
CONFIG = REPO / "configs" / "quickstart.toml"
# gymnax rows: the positive control whose base config they run (its [study] is ignored)
GYMNAX_CONFIGS = {"CartPole-v1": REPO / "configs" / "controls" / "cartpole.toml",
                  "MountainCar-v0": REPO / "configs" / "controls" / "mountaincar.toml"}
MIN_EPISODE = {"gymnax": 8}  # fewest steps an episode takes (docking: 50, module docstring)


def build_agents(dynamics: str, sensing: str, batch: int, n_ep: int, overrides: list[str]):
    """(setups, agents) for ``batch`` agents of the quickstart config (or, for dynamics
    "gymnax", of the control of task ``sensing``), on device."""
    import jax

    from qran_jax.run import config, engine

    sets = [f"experiment.seeds={batch}", f"experiment.train_episodes={n_ep}", *overrides]
    if dynamics == "gymnax":
        program = engine.build(config.load(GYMNAX_CONFIGS[sensing], sets))
    else:
        program = engine.build(config.load(
            CONFIG, [f"env.dynamics={dynamics}", f"env.sensing={sensing}", *sets]))
    (group,) = program.groups
    setups = program.setups(group)
    return setups, jax.block_until_ready(program.init(group, setups))


def child(dynamics: str, sensing: str, batch: int, chunk_steps: int, chunks: int,
          overrides: list[str]) -> dict:
    """Measures one configuration in this process (see the module docstring)."""
    import jax

    from qran_jax.run import engine

    dev = jax.devices()[0]
    stats = dev.memory_stats() if hasattr(dev, "memory_stats") else None
    use_dev = bool(stats) and "peak_bytes_in_use" in stats
    rss0 = rss_bytes()
    n_ep = (chunks + 1) * chunk_steps // MIN_EPISODE.get(dynamics, 50) + 2
    t0 = time.perf_counter()
    setups, agents = build_agents(dynamics, sensing, batch, n_ep, overrides)
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    compiled = engine.chunk_batch.lower(
        setups, agents, n_steps=chunk_steps, n_episodes=n_ep).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(chunks + 1):  # the first chunk is the warm-up
        t0 = time.perf_counter()
        agents = jax.block_until_ready(compiled(setups, agents))
        if i:
            times.append(time.perf_counter() - t0)
    row = dict(impl="engine", dynamics=dynamics, sensing=sensing, batch=batch,
               chunk_steps=chunk_steps, compile_s=compile_s, init_s_incl_compile=init_s,
               **_timing(times, batch * chunk_steps), **_episodes(agents, batch, n_ep))
    if use_dev:
        return dict(row, peak_mem_bytes=int(dev.memory_stats()["peak_bytes_in_use"]),
                    rss_growth_bytes=None,
                    memory_source="device memory_stats()['peak_bytes_in_use']")
    return dict(row, peak_mem_bytes=rss_bytes(), rss_growth_bytes=rss_bytes() - rss0,
                memory_source="process ru_maxrss (peak resident set of the subprocess)")


def _timing(times: list[float], agent_steps: int) -> dict:
    best, med = min(times), statistics.median(times)
    return dict(timed_chunks=len(times), times_s=times, best_s=best, median_s=med,
                agent_steps_per_s_best=agent_steps / best,
                agent_steps_per_s_median=agent_steps / med)


def _episodes(agents, batch: int, n_ep: int) -> dict:
    """Episode and network counters of the first ``batch`` agents (padding excluded)."""
    import numpy as np

    episodes = np.asarray(agents.episode)[:batch]
    return dict(train_episodes=n_ep, max_episodes_done=int(episodes.max()),
                frozen_agents=int((episodes >= n_ep).sum()),
                mean_episodes_done=float(episodes.mean()),
                mean_neurons=float(np.asarray(agents.net.count)[:batch].mean()),
                steps_per_agent=int(np.asarray(agents.steps)[:batch].max()))


# Engine rows again under other XLA:CPU settings: the impl name and the environment they add.
VARIANTS = {"untuned": {"QRAN_CPU_TUNING": "0"}, "native-isa": {"QRAN_CPU_ISA": "native"}}


def run_child(dynamics: str, sensing: str, batch: int, chunk_steps: int, chunks: int,
              overrides: list[str], variant: str = "") -> dict:
    """Runs ``child`` in a fresh interpreter (clean peak memory) and returns its row; with a
    ``variant`` of ``VARIANTS``, under its environment (the row's impl is "engine-<variant>":
    untuned, ``qran_jax.run.cpu_tuning`` off; native-isa, ``qran_jax.run.cpu_target``'s AVX2 cap off)."""
    cmd = [sys.executable, __file__, "--_child", dynamics, sensing, str(batch), str(chunk_steps),
           str(chunks)] + [f"--set={s}" for s in overrides]
    env = {**os.environ, **VARIANTS.get(variant, {})}
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env)
    if res.returncode != 0:
        sys.stderr.write(res.stderr[-4000:])
        raise SystemExit(f"{dynamics}/{sensing} batch {batch} failed")
    row = json.loads(res.stdout.strip().splitlines()[-1])
    return dict(row, impl=f"engine-{variant}") if variant else row


def _host_row(impl: str, dynamics: str, batch: int, steps: int, seconds: float, neurons: float,
              episodes: float) -> dict:
    """A NumPy learner's row in the engine rows' format (one timed run, no compile)."""
    rate = batch * steps / seconds
    return dict(impl=impl, dynamics=dynamics, sensing="ideal", batch=batch, chunk_steps=steps,
                timed_chunks=1, best_s=seconds, median_s=seconds, agent_steps_per_s_best=rate,
                agent_steps_per_s_median=rate, compile_s=None, peak_mem_bytes=None,
                mean_neurons=float(neurons), mean_episodes_done=float(episodes),
                steps_per_agent=steps)


def baseline_row(dynamics: str, steps: int, seed: int = 0) -> dict:
    """The sequential NumPy learner (``baseline_numpy.train``), batch 1, ideal sensing."""
    import baseline_numpy

    s = baseline_numpy.train(steps, seed, dynamics)
    return _host_row("numpy-seq", dynamics, 1, steps, s.seconds, s.neurons, s.episodes)


def vectorized_row(batch: int, steps: int, seed: int = 0) -> dict:
    """The vectorized NumPy learner (``baseline_numpy.run_vectorized``: all agents as arrays,
    sums over the batch's largest net only), kinematic, ideal sensing."""
    import baseline_numpy

    r = baseline_numpy.run_vectorized(batch, steps, seed)
    return _host_row("numpy-vec", "kinematic", batch, steps, r["seconds"], r["mean_neurons"],
                     r["episodes"] / batch)


def table(rows: list[dict]) -> str:
    """Markdown table; speedups are over the sequential NumPy learner of the same dynamics and
    over the vectorized one at the same batch (kinematic, ideal sensing)."""
    seq = {r["dynamics"]: r["agent_steps_per_s_best"] for r in rows if r["impl"] == "numpy-seq"}
    vec = {r["batch"]: r["agent_steps_per_s_best"] for r in rows if r["impl"] == "numpy-vec"}
    ratio = lambda r, b: None if b is None else r["agent_steps_per_s_best"] / b  # noqa: E731
    shown = lambda x: "-" if x is None else f"{x:,.1f}x"  # noqa: E731
    lines = ["| impl | dynamics | sensing | batch | agent-steps/s (best) | (median) | vs "
             "numpy-seq | vs numpy-vec | compile s | peak mem | neurons (mean) |",
             "|" + "---|" * 11]
    for r in rows:
        r["speedup_vs_numpy_seq"] = ratio(r, seq.get(r["dynamics"]))
        same = r["impl"].startswith("engine") and (r["dynamics"], r["sensing"]) == (
            "kinematic", "ideal")
        r["speedup_vs_numpy_vec"] = ratio(r, vec.get(r["batch"])) if same else None
        comp = "-" if r["compile_s"] is None else f"{r['compile_s']:.1f}"
        lines.append(
            f"| {r['impl']} | {r['dynamics']} | {r['sensing']} | {r['batch']} "
            f"| {r['agent_steps_per_s_best']:,.0f} | {r['agent_steps_per_s_median']:,.0f} "
            f"| {shown(r['speedup_vs_numpy_seq'])} | {shown(r['speedup_vs_numpy_vec'])} "
            f"| {comp} | {fmt_bytes(r['peak_mem_bytes'])} | {r['mean_neurons']:.1f} |")
    return "\n".join(lines)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes (< 2 min on a 2-core CPU)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON output path")
    p.add_argument("--batches", default=None, help="comma list (default 1,16,256,4096; quick 1,64)")
    p.add_argument("--mjx-batches", default=None, help="for mjx (default: --batches; quick 1,16)")
    p.add_argument("--camera-batches", default=None,
                   help="for kinematic+camera (default: --batches; quick 1,64)")
    p.add_argument("--chunk-steps", type=int, default=None, help="agent steps per chunk (1000; "
                   "quick 200)")
    p.add_argument("--mjx-chunk-steps", type=int, default=None, help="(default --chunk-steps; "
                   "quick 50)")
    p.add_argument("--chunks", type=int, default=None, help="timed chunks after a warm-up (3; "
                   "quick 2)")
    p.add_argument("--baseline-steps", type=int, default=None, help="NumPy agent steps (default: "
                   "the engine's steps per agent, (chunks + 1) * chunk_steps)")
    p.add_argument("--vectorized-batches", default=None,
                   help="batches of the vectorized NumPy learner (default: the kinematic ideal "
                   "engine batches from 2 to 4096; 'none': no such rows)")
    p.add_argument("--configs", default="kinematic:ideal,kinematic:camera,mjx:ideal,"
                   "gymnax:CartPole-v1", help="comma list of dynamics:sensing, or gymnax:NAME "
                   f"(a positive control: {', '.join(GYMNAX_CONFIGS)})")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="config override (repeatable), as `qran run --set`")
    p.add_argument("--untuned", action="store_true", help="also each engine row with "
                   "qran_jax.run.cpu_tuning off (QRAN_CPU_TUNING=0): impl engine-untuned")
    p.add_argument("--native-isa", action="store_true", help="also each engine row without the "
                   "AVX2 cap of qran_jax.run.cpu_target (QRAN_CPU_ISA=native): impl engine-native-isa")
    p.add_argument("--_child", nargs=5, help=argparse.SUPPRESS)
    return p.parse_args(argv)


def plan(a: argparse.Namespace) -> list[tuple[str, str, int, int]]:
    """(dynamics, sensing, batch, chunk_steps) of every engine configuration."""
    ints = lambda s: [int(v) for v in s.split(",")]  # noqa: E731
    batches = ints(a.batches or ("1,64" if a.quick else "1,16,256,4096"))
    chunk = a.chunk_steps or (200 if a.quick else 1000)
    by_dyn = {
        ("mjx", "ideal"): (ints(a.mjx_batches or ("1,16" if a.quick else a.batches or
                                                   "1,16,256,4096")),
                           a.mjx_chunk_steps or (50 if a.quick else chunk)),
        ("kinematic", "camera"): (ints(a.camera_batches) if a.camera_batches else batches, chunk),
    }
    out = []
    for item in a.configs.split(","):
        dyn, sensing = item.split(":")
        bs, steps = by_dyn.get((dyn, sensing), (batches, chunk))
        out += [(dyn, sensing, b, steps) for b in bs]
    return out


def vectorized_plan(a: argparse.Namespace, configs: list[tuple[str, str, int, int]],
                    chunks: int) -> list[tuple[int, int]]:
    """(batch, steps per agent) of the vectorized NumPy rows: as many steps per agent as the
    engine's kinematic ideal rows run, so that both grow their nets as far."""
    ideal = [(b, s) for d, sen, b, s in configs if (d, sen) == ("kinematic", "ideal")]
    steps = (chunks + 1) * max((s for _, s in ideal), default=a.chunk_steps or 1000)
    if a.vectorized_batches == "none":
        return []
    if a.vectorized_batches:
        return [(int(b), steps) for b in a.vectorized_batches.split(",")]
    return [(b, steps) for b, _ in ideal if 2 <= b <= 4096]


def main(argv: list[str] | None = None) -> None:
    a = parse_args(argv)
    if a._child:
        dyn, sensing, batch, steps, chunks = a._child
        print(json.dumps(child(dyn, sensing, int(batch), int(steps), int(chunks), a.set)))
        return
    chunks = a.chunks or (2 if a.quick else 3)
    info = device_info()
    print(f"device: {info['device_kind']} ({info['platform']}, {info['cpu_model']}), jax "
          f"{info['jax_version']}, {info['cpu_count']} CPUs (load average "
          f"{info['loadavg_1_5_15_at_start'][0]:.2f})", flush=True)
    configs = plan(a)
    rows = []
    for dyn in dict.fromkeys(d for d, *_ in configs if d != "gymnax"):
        steps = a.baseline_steps or max((chunks + 1) * s for d, _, _, s in configs if d == dyn)
        rows.append(baseline_row(dyn, steps))
        print(f"  numpy-seq {dyn:9s} ideal  batch      1: "
              f"{rows[-1]['agent_steps_per_s_best']:12,.0f} agent-steps/s", flush=True)
    for batch, steps in vectorized_plan(a, configs, chunks):
        rows.append(vectorized_row(batch, steps))
        print(f"  numpy-vec kinematic ideal  batch {batch:6d}: "
              f"{rows[-1]['agent_steps_per_s_best']:12,.0f} agent-steps/s", flush=True)
    variants = [""] + ["untuned"] * a.untuned + ["native-isa"] * a.native_isa
    for (dyn, sensing, batch, steps), variant in itertools.product(configs, variants):
        rows.append(run_child(dyn, sensing, batch, steps, chunks, a.set, variant))
        r = rows[-1]
        print(f"  {r['impl']:9s} {dyn:9s} {sensing:6s} batch {batch:6d}: "
              f"{r['agent_steps_per_s_best']:12,.0f} agent-steps/s (best), compile "
              f"{r['compile_s']:.1f} s, peak {fmt_bytes(r['peak_mem_bytes'])}, frozen "
              f"{r['frozen_agents']}", flush=True)
    print("\n" + table(rows))
    print(f"\npeak memory: {rows[-1]['memory_source']}")
    print(f"load average at end: {os.getloadavg()[0]:.2f} (other processes share the CPUs)")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(dict(
        benchmark="bench_engine", created=time.strftime("%Y-%m-%dT%H:%M:%S%z"), device=info,
        quick=a.quick, argv=sys.argv[1:], config=str(CONFIG.relative_to(REPO)), overrides=a.set,
        chunks=chunks, loadavg_1_5_15_at_end=list(os.getloadavg()), results=rows),
        indent=2) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
