"""Where a training step's time goes on the device: a ``jax.profiler`` trace of one chunk.

Builds the quickstart config (the paper's settings) at ``--seeds`` agents in fixed buffers of
``--slots``, trains ``--warm-chunks`` chunks (compiling, and taking the agents into the middle of
training), then traces one more chunk of ``--steps`` steps with ``jax.profiler.trace`` and reads
the trace's Perfetto JSON: device time by kernel name, the kernels launched per step, and the
share of the chunk's wall time the device was busy (idle time between kernels is launch and
host-device synchronization, not work). Also writes the compiled chunk's optimized HLO.

Usage (one GPU):
  python experiments/profile_step.py --seeds 16384 --slots 64 --out DIR
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import REPO, device_info  # noqa: E402

CONFIG = REPO / "configs" / "quickstart.toml"


# Host-side events of XLA:CPU that wrap or wait for the op events rather than compute.
CPU_WRAPPERS = ("ThunkExecutor", "Await")


def _op_events(events: list[dict]) -> list[dict]:
    """The trace's op events: kernels on device streams (processes named like "/device:GPU:0"),
    or on a CPU backend the ops run by XLA's worker threads (named "...XLAEigen...")."""
    meta = [e for e in events if e.get("ph") == "M"]
    pids = {e["pid"] for e in meta if e.get("name") == "process_name"
            and "device:" in str(e.get("args", {}).get("name", "")).lower()}
    tids = {(e["pid"], e.get("tid")) for e in meta if e.get("name") == "thread_name"
            and "XLAEigen" in str(e.get("args", {}).get("name", ""))}
    done = [e for e in events if e.get("ph") == "X" and "dur" in e]
    if pids:
        return [e for e in done if e["pid"] in pids]
    return [e for e in done if (e["pid"], e.get("tid")) in tids
            and not any(w in e["name"] for w in CPU_WRAPPERS)]


def _busy_us(spans: list[tuple[float, float]]) -> float:
    """Length of the union of [start, end) intervals, microseconds."""
    total, end = 0.0, -float("inf")
    for s, e in sorted(spans):
        if e > end:
            total += e - max(s, end)
            end = e
    return total


def kernel_summary(trace_file: Path, steps: int) -> dict:
    """Op time by name from a Perfetto trace (``create_perfetto_trace=True``); on a CPU the
    ops of XLA's threads overlap, so the busy share there counts any thread at work."""
    with gzip.open(trace_file, "rt") as f:
        data = json.load(f)
    events = data["traceEvents"] if isinstance(data, dict) else data
    by_name: dict[str, list[float]] = defaultdict(lambda: [0, 0.0])
    spans = []
    for e in _op_events(events):
        by_name[e["name"]][0] += 1
        by_name[e["name"]][1] += float(e["dur"])
        spans.append((float(e["ts"]), float(e["ts"]) + float(e["dur"])))
    if not spans:
        return dict(device_events=0)
    first, last = min(s for s, _ in spans), max(e for _, e in spans)
    top = sorted(by_name.items(), key=lambda kv: -kv[1][1])
    return dict(device_events=len(spans), kernels_per_step=len(spans) / steps,
                device_span_us=last - first, device_busy_us=_busy_us(spans),
                busy_fraction=_busy_us(spans) / max(last - first, 1e-9),
                top=[dict(name=n, count=c, total_us=t, us_per_step=t / steps)
                     for n, (c, t) in top[:40]])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=4096)
    p.add_argument("--slots", type=int, default=64, help="ran.capacity (fixed buffers)")
    p.add_argument("--sensing", default="ideal", choices=("ideal", "camera"))
    p.add_argument("--dynamics", default="kinematic", choices=("kinematic", "mjx"))
    p.add_argument("--steps", type=int, default=500, help="steps of the traced chunk")
    p.add_argument("--warm-chunks", type=int, default=4)
    p.add_argument("--out", type=Path, required=True, help="output directory")
    a = p.parse_args(argv)

    import jax

    from qran_jax.run import config, engine

    sets = [f"env.dynamics='{a.dynamics}'", f"env.sensing='{a.sensing}'",
            f"experiment.seeds={a.seeds}", f"ran.capacity={a.slots}",
            "experiment.start_capacity=0", f"experiment.chunk_steps={a.steps}"]
    program = engine.build(config.load(CONFIG, sets))
    (group,) = program.groups
    setups = program.setups(group)
    agents = program.init(group, setups)
    for _ in range(a.warm_chunks):
        agents = jax.block_until_ready(program.chunk(setups, agents))
    t0 = time.perf_counter()
    agents = jax.block_until_ready(program.chunk(setups, agents))
    untraced = time.perf_counter() - t0
    a.out.mkdir(parents=True, exist_ok=True)
    trace_dir = a.out / "trace"
    with jax.profiler.trace(str(trace_dir), create_perfetto_trace=True):
        t0 = time.perf_counter()
        agents = jax.block_until_ready(program.chunk(setups, agents))
        traced = time.perf_counter() - t0
    hlo = engine.chunk_batch.lower(setups, agents, a.steps,
                                   program.experiment.train_episodes).compile().as_text()
    (a.out / "chunk_hlo.txt").write_text(hlo)
    traces = sorted(trace_dir.rglob("perfetto_trace.json.gz"))
    summary = kernel_summary(traces[-1], a.steps) if traces else dict(device_events=0)
    summary.update(device=device_info(), args={k: str(v) for k, v in vars(a).items()},
                   untraced_chunk_s=untraced, traced_chunk_s=traced,
                   us_per_step=1e6 * untraced / a.steps,
                   agent_steps_per_s_upper=a.seeds * a.steps / untraced)
    (a.out / "profile.json").write_text(json.dumps(summary, indent=1))
    print(f"{a.seeds} agents x {a.steps} steps: {1e6 * untraced / a.steps:.1f} us/step "
          f"untraced, {summary.get('kernels_per_step', 0):.1f} kernels/step, busy "
          f"{summary.get('busy_fraction', 0):.2f}")
    for row in summary.get("top", [])[:25]:
        print(f"{row['us_per_step']:8.2f} us/step {row['count']:7d}  {row['name'][:90]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
