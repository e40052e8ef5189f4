"""Where an experiment's time goes, part by part, at the paper claims' settings (issue 44).

One invocation builds a config (``configs/paper/online-2m.toml`` by default: 23 episodes from
2 m, camera sensing, the paper profile, 512 slots) at ``--seeds`` agents through the engine and
measures, in this order:

- compile: ``lower()`` and ``compile()`` seconds of each jitted program it runs (``init_batch``,
  ``chunk_batch`` at ``--steps`` and at the config's ``chunk_steps``, ``eval_batch``; JAX's
  calls then reuse the compiled programs, which the backend-compile events confirm);
- training step: ``chunk_batch`` over ``--steps`` K steps after a warm-up chunk, blocked on its
  result, ``--repeats`` times: microseconds per sequential step (all agents in one step);
- training: ``Program.train`` of ``train_episodes`` episodes from fresh agents (with a
  progress callback, as ``qran run`` trains): wall, the chunks it ran, how much of the wall the
  chunks ran (dispatch to result ready) and the host's time between them, and the sequential
  steps run against the steps the agents took;
- evaluation: one ``Program.evaluate`` of the "qran" controller, divided by the iterations
  of its while loop (the longest episode, at most ``t_max``);
- loops: every ``while_loop`` / ``fori_loop`` of the package (file:line, static), those that
  the traced programs contain (their jaxprs' ``while`` and ``cond`` equations, by source line
  and nesting: a ``while`` inside the training scan runs every step), and the compiled HLO's
  ``while`` / ``conditional`` ops without a known trip count (on a GPU each iteration of such a
  loop, and each conditional, copies its predicate to the host);
- with ``--trace-dir``: one training chunk and one evaluation under ``jax.profiler.trace``,
  summarised by ``profile_step.kernel_summary`` (ops per step, device busy share).

It prints a table (part, value, unit) and writes everything as JSON (``--out``, atomically).
Only the first compile group of a swept config is profiled; the K-step chunks run in full
buffers (``ran.capacity``: the paper configs' ``start_capacity = 0``), as does ``train``'s
compile ahead (with growing buffers ``train`` compiles its slot sizes itself: "compiles during
train").

Usage:
  python experiments/profile_parts.py --seeds 1024 --steps 200 --out prof.json --trace-dir tr
  python experiments/profile_parts.py --seeds 8 --steps 20 --out /tmp/prof.json \\
      --set experiment.train_episodes=2 --set env.sensing=ideal        # a quick CPU check
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import re
import statistics
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import REPO, device_info  # noqa: E402
from profile_step import kernel_summary  # noqa: E402

CONFIG = REPO / "configs" / "paper" / "online-2m.toml"
PACKAGE = REPO / "qran_jax"
LOOP_CALLS = ("while_loop", "fori_loop")
CONTROLLER = "qran"


# ------------------------------------------------------------------------------------- loops

def _rel(path: str) -> str:
    """``path`` relative to the repository, or from its site-packages (mujoco/mjx/...)."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(REPO))
    except ValueError:
        parts = p.parts
        return str(Path(*parts[parts.index("site-packages") + 1:])) if (
            "site-packages" in parts) else str(p)


def source_loops(root: Path = PACKAGE) -> list[dict]:
    """Every ``while_loop`` / ``fori_loop`` call under ``root`` (static analysis of the AST):
    where, in which function, and why its trip count is or may be data-dependent."""
    out = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        parents: dict[ast.AST, ast.AST] = {}
        for node in ast.walk(tree):
            for child in ast.iter_child_nodes(node):
                parents[child] = node
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call):
                continue
            name = getattr(node.func, "attr", getattr(node.func, "id", None))
            if name not in LOOP_CALLS:
                continue
            fn, up = "<module>", parents.get(node)
            while up is not None:
                if isinstance(up, ast.FunctionDef | ast.AsyncFunctionDef):
                    fn = up.name
                    break
                up = parents.get(up)
            if name == "while_loop":
                cond = ast.unparse(node.args[0]) if node.args else "?"
                why = f"while_loop, cond {cond[:70]!r}: trip count data-dependent"
            else:
                bounds = node.args[:2]
                static = all(isinstance(b, ast.Constant) for b in bounds)
                why = ("fori_loop with literal bounds (a scan)" if static else
                       "fori_loop, bounds " + ", ".join(ast.unparse(b) for b in bounds) +
                       ": a scan if they are Python ints at trace time, else a while loop")
            out.append(dict(where=f"{_rel(str(path))}:{node.lineno}", function=fn, call=name,
                            end_line=node.end_lineno, note=why))
    return out


def _frames(eqn) -> list[str]:
    """The equation's source frames (innermost first) in this repository or MuJoCo/MJX."""
    tb = getattr(eqn.source_info, "traceback", None)
    frames = getattr(tb, "frames", None) or []
    keep = []
    for f in frames:
        name = f.file_name
        if (str(PACKAGE) in name or "/mujoco/" in name) and "/jax/" not in name:
            keep.append(f"{_rel(name)}:{f.line_num}")
    return keep


def _sub_jaxprs(params: dict) -> list:
    """The jaxprs among an equation's params (a pjit's, a scan's body, a cond's branches...)."""
    subs = []
    for v in params.values():
        for x in v if isinstance(v, list | tuple) else (v,):
            inner = getattr(x, "jaxpr", x)
            if hasattr(inner, "eqns"):
                subs.append(inner)
    return subs


def jaxpr_loops(jaxpr, path: tuple[str, ...] = ()) -> list[dict]:
    """The ``while``, ``cond`` and ``scan`` equations of a (closed) jaxpr and its sub-jaxprs:
    primitive, source frames, and the loops around it (``scan[n]`` / ``while``)."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    found = []
    for eqn in jaxpr.eqns:
        prim = eqn.primitive.name
        inside = path
        if prim in ("while", "cond", "scan"):
            frames = _frames(eqn)
            row = dict(primitive=prim, where=frames[0] if frames else "?",
                       frames=frames[:4], inside=" > ".join(path) or "-")
            if prim == "scan":
                row["length"] = int(eqn.params.get("length", -1))
                inside = (*path, f"scan[{row['length']}]@{row['where']}")
            elif prim == "while":
                inside = (*path, f"while@{row['where']}")
            else:
                row["branches"] = len(eqn.params.get("branches", ()))
            found.append(row)
        for sub in _sub_jaxprs(eqn.params):
            found.extend(jaxpr_loops(sub, inside))
    return found


def summarise_jaxpr(rows: list[dict]) -> dict:
    """Counts of a program's ``jaxpr_loops`` by (primitive, where, nesting), as strings."""
    keyed = Counter(
        f"{r['primitive']}{'[' + str(r['length']) + ']' if 'length' in r else ''} at "
        f"{r['where']} (inside {r['inside']})"
        + (f" via {' <- '.join(r['frames'][1:3])}" if len(r["frames"]) > 1 else "")
        for r in rows)
    return dict(while_=sum(r["primitive"] == "while" for r in rows),
                cond=sum(r["primitive"] == "cond" for r in rows),
                scan=sum(r["primitive"] == "scan" for r in rows),
                equations=[f"{n} x {k}" for k, n in sorted(keyed.items())])


HLO_OP = re.compile(r"\s(while|conditional)\(")
HLO_FILE = re.compile(r'source_file="([^"]+)"')
HLO_LINE = re.compile(r"source_line=(\d+)")
HLO_FRAME = re.compile(r"stack_frame_id=(\d+)")
HLO_TRIP = re.compile(r'known_trip_count"?\s*:\s*\{\s*"?n"?\s*:\s*"?(\d+)')
HLO_TABLE_ROW = re.compile(r'^(\d+)\s+(.*)$')
HLO_FIELD = re.compile(r"(\w+)=(\d+)")


def _hlo_frames(text: str) -> Callable[[str], str]:
    """A function from an HLO instruction line to its source "file:line" (the innermost frame
    in this repository or MuJoCo/MJX, else the innermost), read from the module's FileNames,
    FileLocations and StackFrames tables (``stack_frame_id``) or from the older
    ``source_file`` / ``source_line`` metadata."""
    tables: dict[str, dict[int, str]] = {}
    current = None
    for line in text.splitlines():
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            current = tables.setdefault(line, {})
            continue
        if current is None:
            continue
        m = HLO_TABLE_ROW.match(line)
        if not m:
            if line.startswith(("HloModule", "ENTRY", "%")) or " = " in line:
                current = None
            continue
        current[int(m.group(1))] = m.group(2).strip().strip('"')
    files = tables.get("FileNames", {})
    locs = {i: dict(HLO_FIELD.findall(v)) for i, v in tables.get("FileLocations", {}).items()}
    frames = {i: dict(HLO_FIELD.findall(v)) for i, v in tables.get("StackFrames", {}).items()}

    def where(frame: int) -> str:
        chain, seen = [], set()
        while frame in frames and frame not in seen:
            seen.add(frame)
            loc = locs.get(int(frames[frame].get("file_location_id", -1)), {})
            name = files.get(int(loc.get("file_name_id", -1)), "?")
            chain.append((name, loc.get("line", "?")))
            frame = int(frames[frame].get("parent_frame_id", -1))
        own = [c for c in chain if str(PACKAGE) in c[0] or "/mujoco/" in c[0]] or chain
        return f"{_rel(own[0][0])}:{own[0][1]}" if own else "?"

    def of(line: str) -> str:
        f, n = HLO_FILE.search(line), HLO_LINE.search(line)
        if f and n:
            return f"{_rel(f.group(1))}:{n.group(1)}"
        fr = HLO_FRAME.search(line)
        return where(int(fr.group(1))) if fr else "?"

    return of


def hlo_loops(text: str) -> dict:
    """The compiled HLO's ``while`` and ``conditional`` ops: how many, how many without a
    known trip count (XLA's annotation; a GPU copies such a loop's predicate to the host at
    every iteration, and a conditional's branch index at every execution), by source line."""
    of = _hlo_frames(text)
    whiles, conds, unknown, known = 0, 0, Counter(), Counter()
    for line in text.splitlines():
        m = HLO_OP.search(line)
        if not m or " = " not in line:
            continue
        where = of(line)
        if m.group(1) == "while":
            whiles += 1
            trip = HLO_TRIP.search(line)
            if trip:
                known[f"while at {where} (n={trip.group(1)})"] += 1
            else:
                unknown[f"while at {where}"] += 1
        else:
            conds += 1
            unknown[f"conditional at {where}"] += 1
    return dict(while_ops=whiles, conditional_ops=conds,
                while_known_trip=sum(known.values()),
                data_dependent=[f"{n} x {k}" for k, n in sorted(unknown.items())],
                known_trip=[f"{n} x {k}" for k, n in sorted(known.items())])


# ----------------------------------------------------------------------------------- helpers

class Compiles:
    """Backend compiles (count, seconds) seen since the last ``take`` (``jax.monitoring``)."""

    def __init__(self) -> None:
        import jax

        from qran_jax.run.compile_cache import BACKEND_COMPILE_EVENT

        self.event, self.n, self.s, self.total_n, self.total_s = BACKEND_COMPILE_EVENT, 0, 0., 0, 0.
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, event: str, duration: float, **_: object) -> None:
        if event == self.event:
            self.n, self.s = self.n + 1, self.s + duration
            self.total_n, self.total_s = self.total_n + 1, self.total_s + duration

    def take(self) -> dict:
        out = dict(compiles=self.n, compile_s=self.s)
        self.n, self.s = 0, 0.
        return out


def aot(clock: Compiles, fn, *args) -> tuple[Any, dict]:
    """``fn.lower(*args).compile()``, timed: (compiled, {lower_s, compile_s, and the backend
    compiles ``clock`` saw meanwhile: their count and seconds})."""
    clock.take()
    t0 = time.perf_counter()
    lowered = fn.lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    seen = clock.take()
    return compiled, dict(lower_s=t1 - t0, compile_s=t2 - t1, backend_compiles=seen["compiles"],
                          backend_compile_s=seen["compile_s"])


def timed(fn, *args) -> tuple[Any, float]:
    """(``fn(*args)`` blocked until ready, seconds)."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def traced(trace_dir: Path, steps: int, fn, *args) -> tuple[Any, dict]:
    """``fn(*args)`` under ``jax.profiler.trace(trace_dir)``: (result, ``kernel_summary`` of
    the trace over ``steps`` steps, top 10 ops, with the wall seconds)."""
    import jax

    trace_dir.mkdir(parents=True, exist_ok=True)
    with jax.profiler.trace(str(trace_dir), create_perfetto_trace=True):
        out, wall = timed(fn, *args)
    files = sorted(trace_dir.rglob("perfetto_trace.json.gz"), key=lambda p: p.stat().st_mtime)
    summary = kernel_summary(files[-1], max(steps, 1)) if files else dict(device_events=0)
    summary["top"] = summary.get("top", [])[:10]
    return out, dict(dir=str(trace_dir), wall_s=wall, steps=steps, **summary)


def timing_program(program):
    """``program`` whose ``chunk`` logs (dispatched, returned, ready) times: ``Program.train``
    runs as in ``qran run``, with each chunk blocked on at its end (the train loop reads the
    agents' episodes right after it anyway)."""
    import jax

    from qran_jax.run import engine

    @dataclasses.dataclass(frozen=True)
    class TimedProgram(engine.Program):
        marks: list = dataclasses.field(default_factory=list)

        def chunk(self, setups, agents, until=None):
            t0 = time.perf_counter()
            out = super().chunk(setups, agents, until)
            t1 = time.perf_counter()
            jax.block_until_ready(out)
            self.marks.append((t0, t1, time.perf_counter()))
            return out

    return TimedProgram(program.experiment, program.labels, program.groups)


# -------------------------------------------------------------------------------------- main

def profile(a: argparse.Namespace) -> dict:
    import jax
    import jax.numpy as jnp
    import jaxlib
    import numpy as np

    from qran_jax.run import config, engine
    from qran_jax.run.agent import program_names

    sets = [f"experiment.seeds={a.seeds}", f"env.dynamics='{a.dynamics}'", *a.set]
    cfg = config.load(a.config, sets)
    program = engine.build(cfg)
    exp = program.experiment
    group = program.groups[0]
    cond = group.conditions[0]
    k = a.steps or exp.chunk_steps
    n_real = len(group.conditions) * exp.seeds
    n_ep = exp.train_episodes
    doc: dict[str, Any] = dict(
        device=dict(device_info(), jaxlib_version=jaxlib.__version__),
        config=str(a.config), overrides=sets,
        args={key: str(v) for key, v in vars(a).items()},
        experiment=dict(seeds=exp.seeds, agents=program.n_agents, groups=len(program.groups),
                        train_episodes=n_ep, chunk_steps=exp.chunk_steps, steps=k,
                        eval_poses=exp.eval_poses, t_max=int(cond.env.t_max),
                        dynamics=cond.env.dynamics, sensing=cond.env.sensing,
                        capacity=cond.ran.capacity, start_capacity=exp.start_capacity,
                        controllers=list(exp.controllers)))
    rows: list[tuple[str, float | int | str, str]] = []
    clock = Compiles()

    with program.precision():
        t0 = time.perf_counter()
        setups = jax.block_until_ready(program.setups(group))
        doc["setups"] = dict(wall_s=time.perf_counter() - t0, **clock.take())

        # -- compile: each program ahead of its first call, which must then reuse it
        compile_doc: dict[str, dict] = {}
        _, compile_doc["init_batch"] = aot(clock, engine.init_batch, setups, n_ep,
                                           group.needs_supervised)
        agents, first = timed(program.init, group, setups)
        compile_doc["init_batch"].update(first_call_s=first, first_call=clock.take())
        limit = jnp.int32(n_ep)
        chunk_key = f"chunk_batch[n_steps={k}]"
        compiled_chunk, compile_doc[chunk_key] = aot(clock, engine.chunk_batch, setups, agents, k,
                                                     n_ep, limit)
        hlo_chunk = compiled_chunk.as_text()
        del compiled_chunk
        clock.take()

        # -- training step: K steps, warm-up first
        chunk = lambda ag: engine.chunk_batch(setups, ag, k, n_ep, limit)  # noqa: E731
        agents, warm = timed(chunk, agents)
        compile_doc[chunk_key].update(first_call_s=warm, first_call=clock.take())
        walls = []
        for _ in range(a.repeats):
            agents, w = timed(chunk, agents)
            walls.append(w)
        best, med = min(walls), statistics.median(walls)
        doc["train_step"] = dict(steps=k, repeats=a.repeats, warmup_s=warm, chunk_s=walls,
                                 us_per_step_best=1e6 * best / k, us_per_step_median=1e6 * med / k,
                                 agent_steps_per_s=program.n_agents * k / best,
                                 agent_steps_after=float(np.asarray(agents.steps)[:n_real].mean()))
        rows += [("train step (best)", 1e6 * best / k, "us/step"),
                 ("train step (median)", 1e6 * med / k, "us/step"),
                 ("agent-steps/s (best)", program.n_agents * k / best, "1/s")]
        traces: dict[str, dict] = {}
        if a.trace_dir is not None:
            agents, traces["chunk"] = traced(a.trace_dir / "chunk", k, chunk, agents)
            clock.take()
        del agents

        # -- the whole training through Program.train, the config's chunks
        if exp.chunk_steps != k:
            key = f"chunk_batch[n_steps={exp.chunk_steps}]"
            fresh = program.init(group, setups)
            compiled, compile_doc[key] = aot(clock, engine.chunk_batch, setups, fresh,
                                             exp.chunk_steps, n_ep, limit)
            del compiled, fresh
        clock.take()
        agents, init_s = timed(program.init, group, setups)
        timing = timing_program(program)
        calls = []

        def progress(episodes: int, steps: int) -> None:
            calls.append(time.perf_counter())

        t0 = time.perf_counter()
        agents = jax.block_until_ready(timing.train(group, setups, progress, (0, agents)))
        wall = time.perf_counter() - t0
        train_compiles = clock.take()
        marks = timing.marks
        run_s = sum(r - s for s, _, r in marks)
        gaps = [s - r for (_, _, r), (s, _, _) in zip(marks, marks[1:], strict=False)]
        steps_taken = np.asarray(agents.steps)[:n_real]
        seq = len(marks) * exp.chunk_steps
        doc["train"] = dict(
            wall_s=wall, init_s=init_s, chunks=len(marks), max_chunks=program.max_chunks(group),
            chunk_steps=exp.chunk_steps, chunk_run_s=run_s, host_s=wall - run_s,
            host_share=(wall - run_s) / wall if wall else 0.0,
            dispatch_s=[d - s for s, d, _ in marks], chunk_s=[r - s for s, _, r in marks],
            gaps_between_chunks_s=gaps, before_first_chunk_s=(marks[0][0] - t0) if marks else 0,
            after_last_chunk_s=(t0 + wall - marks[-1][2]) if marks else 0,
            progress_calls=len(calls), sequential_steps=seq,
            agent_steps_mean=float(steps_taken.mean()), agent_steps_max=int(steps_taken.max()),
            agent_steps_total=int(steps_taken.sum()),
            step_utilization=float(steps_taken.mean()) / seq if seq else 0.0,
            us_per_sequential_step=1e6 * run_s / seq if seq else 0.0,
            episodes_done_min=int(np.asarray(agents.episode)[:n_real].min()), **train_compiles)
        rows += [("train wall", wall, "s"), ("  chunks", len(marks), "chunks"),
                 ("  chunk execution", run_s, "s"), ("  host between/around chunks",
                                                    wall - run_s, "s"),
                 ("  sequential steps run", seq, "steps"),
                 ("  mean steps an agent took", float(steps_taken.mean()), "steps"),
                 ("  step utilization (mean agent steps / run)",
                  float(steps_taken.mean()) / max(seq, 1), "share"),
                 ("  us per sequential step in train", 1e6 * run_s / max(seq, 1), "us/step")]
        if train_compiles["compiles"]:
            rows.append(("  compiles during train", train_compiles["compile_s"], "s"))
        agents = program.refit(group, setups, agents)  # a batch learner's solve (else nothing)

        # -- evaluation of "qran"
        names = program_names(exp.controllers, cond.q.prior)
        index = jnp.int32(names.index(CONTROLLER))
        row_ids = jnp.asarray(program._trajectory_row_ids(group))
        compiled, compile_doc["eval_batch"] = aot(clock, engine.eval_batch, setups, agents.net,
                                                  agents.prior_net, index, row_ids,
                                                  exp.eval_poses, names)
        hlo_eval = compiled.as_text()
        del compiled
        clock.take()
        evaluate = lambda: program.evaluate(group, setups, agents, [CONTROLLER])  # noqa: E731
        (outcomes, _), first = timed(evaluate)
        compile_doc["eval_batch"].update(first_call_s=first, first_call=clock.take())
        (outcomes, _), eval_s = timed(evaluate)
        direct = lambda: engine.eval_batch(setups, agents.net, agents.prior_net,  # noqa: E731
                                           index, row_ids, exp.eval_poses, names)
        _, batch_s = timed(direct)
        out = outcomes[CONTROLLER]
        steps = np.asarray(out.steps)
        iters = int(min(int(cond.env.t_max), int(steps.max())))
        doc["eval"] = dict(controller=CONTROLLER, evaluate_s=eval_s, eval_batch_s=batch_s,
                           first_call_s=first, iterations=iters, t_max=int(cond.env.t_max),
                           episodes=int(steps.size), mean_steps=float(steps.mean()),
                           success_rate=float(np.asarray(out.success).mean()),
                           us_per_iteration=1e6 * eval_s / max(iters, 1),
                           us_per_iteration_eval_batch=1e6 * batch_s / max(iters, 1))
        rows += [("eval qran (Program.evaluate)", eval_s, "s"),
                 ("  while-loop iterations", iters, "iters"),
                 ("  per iteration", 1e6 * eval_s / max(iters, 1), "us/iter"),
                 ("  per iteration, eval_batch alone", 1e6 * batch_s / max(iters, 1), "us/iter"),
                 ("  success rate", float(np.asarray(out.success).mean()), "share")]
        if a.trace_dir is not None:
            _, traces["eval"] = traced(a.trace_dir / "eval", iters, direct)
            clock.take()

        # -- loops: source, jaxprs of the programs run, compiled HLO
        fresh = program.init(group, setups)
        jaxprs = {
            "init_batch": jax.make_jaxpr(lambda s: engine.init_batch(
                s, n_ep, group.needs_supervised))(setups),
            "chunk_batch": jax.make_jaxpr(lambda s, ag, lim: engine.chunk_batch(
                s, ag, k, n_ep, lim))(setups, fresh, limit),
            "eval_batch": jax.make_jaxpr(lambda s, n, p, i, r: engine.eval_batch(
                s, n, p, i, r, exp.eval_poses, names))(setups, agents.net, agents.prior_net,
                                                        index, row_ids),
        }
        del fresh
        programs = {name: summarise_jaxpr(jaxpr_loops(j)) for name, j in jaxprs.items()}
        programs["chunk_batch"]["hlo"] = hlo_loops(hlo_chunk)
        programs["eval_batch"]["hlo"] = hlo_loops(hlo_eval)
        hot_lines = {r.split(" at ", 1)[1].split(" ")[0]
                     for p in programs.values() for r in p["equations"]}
        src = source_loops()
        for r in src:
            file, line = r["where"].rsplit(":", 1)
            hits = [h for h in hot_lines if ":" in h and h.rsplit(":", 1)[0] == file
                    and h.rsplit(":", 1)[1].isdigit()
                    and int(line) <= int(h.rsplit(":", 1)[1]) <= r["end_line"]]
            r["in_programs_run"] = bool(hits)
        doc["loops"] = dict(
            source=[f"{r['where']} {r['call']} in {r['function']}: {r['note']}"
                    + (" [in the programs run]" if r["in_programs_run"] else "") for r in src],
            data_dependent_source=[r["where"] for r in src if r["call"] == "while_loop"],
            programs=programs)
        doc["compile"] = compile_doc
        doc["traces"] = traces
        doc["compiles_all"] = dict(compiles=clock.total_n, compile_s=clock.total_s)

    rows[:0] = [(f"compile {name} (lower + compile)", c["lower_s"] + c["compile_s"], "s")
                for name, c in compile_doc.items()]
    rows.insert(len(compile_doc), ("compiles in all (count, backend s)",
                                   f"{clock.total_n}, {clock.total_s:.1f}", "-"))
    rows += [("data-dependent while_loop calls (source)", len(doc["loops"]["data_dependent_source"]),
              "loops")]
    for name in ("chunk_batch", "eval_batch"):
        h = programs[name]["hlo"]
        rows.append((f"{name}: HLO while/cond without known trip",
                     sum(int(s.split(" x ")[0]) for s in h["data_dependent"]), "ops"))
    for name, t in traces.items():
        if t.get("device_events"):
            rows.append((f"trace {name}: ops per step", t["kernels_per_step"], "ops/step"))
            rows.append((f"trace {name}: device busy", t["busy_fraction"], "share"))
    doc["table"] = [dict(part=p, value=v, unit=u) for p, v, u in rows]
    return doc


def print_table(doc: dict) -> None:
    d = doc["device"]
    print(f"{d['device_kind']} ({d['platform']}), jax {d['jax_version']} / jaxlib "
          f"{d['jaxlib_version']}; {doc['experiment']['agents']} agents, "
          f"{doc['experiment']['dynamics']} / {doc['experiment']['sensing']}")
    width = max(len(r["part"]) for r in doc["table"])
    print(f"{'part':<{width}}  {'value':>14}  unit")
    for r in doc["table"]:
        v = r["value"]
        text = (f"{v:,.3f}" if isinstance(v, float) else f"{v:,}" if isinstance(v, int)
                else str(v))
        print(f"{r['part']:<{width}}  {text:>14}  {r['unit']}")
    print("data-dependent loops and conditionals in the programs run (jaxpr):")
    for name, p in doc["loops"]["programs"].items():
        for e in p["equations"]:
            if e.split(" x ", 1)[1].split(" ", 1)[0] in ("while", "cond"):
                print(f"  {name}: {e}")
    print("compiled HLO ops without a known trip count (a GPU reads their predicate on the host):")
    for name, p in doc["loops"]["programs"].items():
        for e in p.get("hlo", {}).get("data_dependent", []):
            print(f"  {name}: {e}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=1024)
    p.add_argument("--config", type=Path, default=CONFIG)
    p.add_argument("--dynamics", default="kinematic", choices=("kinematic", "mjx"))
    p.add_argument("--steps", type=int, default=None,
                   help="K, steps of the timed chunks (default: the config's chunk_steps, "
                   "so the training reuses its program)")
    p.add_argument("--repeats", type=int, default=3, help="timed chunks of K steps")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override (section.key=value), repeatable")
    p.add_argument("--out", type=Path, required=True, help="JSON output file")
    p.add_argument("--trace-dir", type=Path, default=None,
                   help="trace one chunk and one evaluation with jax.profiler here")
    a = p.parse_args(argv)
    from qran_jax.run.atomic import write_json

    doc = profile(a)
    write_json(a.out, doc)
    print_table(doc)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
