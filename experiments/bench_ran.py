"""Benchmark of ``qran_jax.learn.ran.update``: updates per second and peak memory.

For every (capacity, batch) pair the update loop is one jitted ``lax.scan`` over a stream of
samples; batch 1 is a single network, batch B > 1 is ``vmap`` over B independent networks (each
with its own stream) inside the scan. Times exclude compilation (the compiled executable is built
first, then run once to warm up) and end with ``block_until_ready``; the best and median of a few
repeats are reported. Updates per second = batch * samples / time.

Peak memory: each configuration runs in its own subprocess, so that the measurement is not hidden
by an earlier, larger one. On a GPU/TPU it is the device allocator's ``peak_bytes_in_use`` (from
``Device.memory_stats()``) minus the bytes in use before compiling; on CPU, where memory_stats is
not available, it is the growth of the process's peak resident set (``ru_maxrss``) over the same
span, which includes the compiler's own memory. The JSON says which was used
(``memory_source``). ``state_bytes`` is the size of the network buffers alone, for comparison.

Both bases (``--bases gaussian quadratic``) at the same capacities give the cost of one basis
function per update side by side: every update computes all ``capacity`` padded slots, so
"ns per slot" (time per update / capacity) is the cost per neuron-step at equal neurons, the
number the basis claim's speed argument (eq. 13, Section III) is about.

Usage:
  python experiments/bench_ran.py                 # full: capacities 256/1024/4096, batch 1/256
  python experiments/bench_ran.py --bases gaussian quadratic --capacities 128 512 --batches 64
  python experiments/bench_ran.py --quick         # a short stream and 2 repeats
  python experiments/bench_ran.py --out PATH.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import REPO, device_info, fmt_bytes, rss_bytes  # noqa: E402

from qran_jax.study import basis_cost  # noqa: E402

DEFAULT_OUT = REPO / "experiments" / "results" / "bench_ran.json"

# Hyperparameters: Table I except eta0 / d_min / tau / err_threshold, which on this 3-D noisy
# stream keep the LMS stable (with Table I's values the centres drift off to |mu| ~ 10-1e4,
# see tests/test_ran.py); the basis claim's own-cost row uses the same ones. The cost of an
# update does not depend on them: every update touches all `capacity` padded slots whatever
# `count` is.
HPARAMS = dict(input_dim=3, **basis_cost.STABLE)


def child(capacity: int, batch: int, samples: int, repeats: int, max_seconds: float,
          basis: str = "gaussian") -> dict:
    """Runs one configuration in this process and returns its measurements."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, str(REPO))
    from qran_jax.learn import ran

    dev = jax.devices()[0]
    stats = dev.memory_stats() if hasattr(dev, "memory_stats") else None
    use_device_mem = bool(stats) and "peak_bytes_in_use" in stats

    cfg = ran.RANConfig(capacity=capacity, basis=basis, **HPARAMS)
    rng = np.random.default_rng(0)
    xs = rng.uniform(0.0, 1.0, (samples, batch, cfg.input_dim)).astype(np.float32)
    ys = (
        np.sin(2 * np.pi * xs[..., 0]) * np.cos(np.pi * xs[..., 1]) + 0.5 * xs[..., 2]
        + 0.05 * rng.standard_normal((samples, batch))
    ).astype(np.float32)

    if batch == 1:
        state0 = ran.init(cfg)
        xs_d, ys_d = jax.device_put(xs[:, 0]), jax.device_put(ys[:, 0])
        step = lambda s, xy: (ran.update(cfg, s, xy[0], xy[1])[0], None)  # noqa: E731
    else:
        state0 = jax.vmap(lambda _: ran.init(cfg))(jnp.arange(batch))
        xs_d, ys_d = jax.device_put(xs), jax.device_put(ys)
        vupdate = jax.vmap(lambda s, x, y: ran.update(cfg, s, x, y)[0])
        step = lambda s, xy: (vupdate(s, xy[0], xy[1]), None)  # noqa: E731

    def run(state, xs, ys):
        return jax.lax.scan(step, state, (xs, ys))[0]

    state0 = jax.block_until_ready(state0)
    state_bytes = sum(a.nbytes for a in jax.tree.leaves(state0))
    mem0 = dev.memory_stats()["bytes_in_use"] if use_device_mem else rss_bytes()

    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(state0, xs_d, ys_d).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(state0, xs_d, ys_d))  # warm-up
    times: list[float] = []
    spent = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(state0, xs_d, ys_d))
        times.append(time.perf_counter() - t0)
        spent += times[-1]
        if len(times) >= 2 and spent > max_seconds:
            break
    if use_device_mem:
        peak = dev.memory_stats()["peak_bytes_in_use"] - mem0
        source = "device memory_stats()['peak_bytes_in_use'] minus bytes_in_use before compile"
    else:
        peak = rss_bytes() - mem0
        source = "resource.getrusage(RUSAGE_SELF).ru_maxrss growth from before compile (process RSS)"
    updates = batch * samples
    counts = np.asarray(out.count).reshape(-1)
    return dict(
        basis=basis,
        capacity=capacity,
        batch=batch,
        samples=samples,
        repeats=len(times),
        times_s=times,
        best_s=min(times),
        median_s=statistics.median(times),
        updates_per_s_best=updates / min(times),
        updates_per_s_median=updates / statistics.median(times),
        compile_s=compile_s,
        peak_mem_bytes=int(peak),
        memory_source=source,
        state_bytes=int(state_bytes),
        final_count_mean=float(counts.mean()),
        final_count_max=int(counts.max()),
    )


def table(rows: list[dict]) -> str:
    head = (
        "| basis | capacity | batch | updates/s (best) | updates/s (median) | us / scan step "
        "(best) | ns per slot | compile s | peak mem | state buffers |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        step_us = 1e6 * r["best_s"] / r["samples"]
        per_slot = 1e9 / r["updates_per_s_best"] / r["capacity"]
        lines.append(
            f"| {r.get('basis', 'gaussian')} | {r['capacity']} | {r['batch']} "
            f"| {r['updates_per_s_best']:,.0f} | {r['updates_per_s_median']:,.0f} "
            f"| {step_us:,.1f} | {per_slot:.2f} | {r['compile_s']:.2f} "
            f"| {fmt_bytes(r['peak_mem_bytes'])} | {fmt_bytes(r['state_bytes'])} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON output path")
    p.add_argument("--quick", action="store_true", help="200-sample stream, 2 repeats")
    p.add_argument("--capacities", type=int, nargs="+", default=[256, 1024, 4096])
    p.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    p.add_argument("--bases", nargs="+", default=["gaussian"], choices=["gaussian", "quadratic"],
                   help="RAN bases to measure side by side (default gaussian)")
    p.add_argument("--samples", type=int, default=None, help="stream length (default 2000)")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats (default 5)")
    p.add_argument("--max-seconds", type=float, default=60.0,
                   help="stop repeating a configuration after this much timed run (>= 2 repeats)")
    p.add_argument("--_child", nargs=6, metavar=("CAP", "BATCH", "N", "REPEATS", "MAXS", "BASIS"),
                   help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    if args._child:
        cap, batch, n, reps = (int(v) for v in args._child[:4])
        print(json.dumps(child(cap, batch, n, reps, float(args._child[4]), args._child[5])))
        return

    samples = args.samples or (200 if args.quick else 2000)
    repeats = args.repeats or (2 if args.quick else 5)
    info = device_info()
    print(f"device: {info['device_kind']} ({info['platform']}), jax {info['jax_version']}, "
          f"{info['cpu_count']} CPUs (load average {info['loadavg_1_5_15_at_start'][0]:.2f}); "
          f"stream {samples} samples, {repeats} repeats", flush=True)
    rows = []
    for batch in args.batches:
        for cap in args.capacities:
            for basis in args.bases:
                cmd = [sys.executable, __file__, "--_child", str(cap), str(batch), str(samples),
                       str(repeats), str(args.max_seconds), basis]
                res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
                if res.returncode != 0:
                    sys.stderr.write(res.stderr)
                    raise SystemExit(f"{basis} capacity {cap} batch {batch} failed")
                row = json.loads(res.stdout.strip().splitlines()[-1])
                rows.append(row)
                print(f"  {basis:9s} capacity {cap:5d} batch {batch:4d}: "
                      f"{row['updates_per_s_best']:12,.0f} updates/s (best), peak "
                      f"{fmt_bytes(row['peak_mem_bytes'])}", flush=True)
    print()
    print(table(rows))
    print(f"\npeak memory: {rows[0]['memory_source']}")
    print(f"load average at end: {os.getloadavg()[0]:.2f} (other processes share the host's CPUs)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = dict(
        benchmark="bench_ran",
        created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        device=info,
        hyperparameters=HPARAMS,
        samples=samples,
        repeats=repeats,
        quick=args.quick,
        memory_source=rows[0]["memory_source"],
        loadavg_1_5_15_at_end=list(os.getloadavg()),
        results=rows,
    )
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
