"""Which arrays of the pinned runs (tests/test_engine.py) hold on this host, under each XLA:CPU
instruction-set cap: the evidence for README "Reproducibility" and docs/benchmarks.md
"Portability".

Each cap runs the pinned run in a fresh interpreter (the cap is read when the CPU backend starts)
with ``QRAN_CPU_ISA`` set, and compares every array with tests/data/pinned_run*.npz as the test
does. It prints one row per (cap, dtype): the ``cpu_target`` key, whether it is the pin's key,
and the arrays that differ; and writes the rows with the host's fingerprint as JSON.

Usage:
  python experiments/pin_portability.py                       # native,AVX512,AVX2,AVX,SSE4_2
  python experiments/pin_portability.py --isas native,AVX2 --dtypes float32,float64 --out X.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchutil import REPO  # noqa: E402

DEFAULT_OUT = REPO / "experiments" / "results" / "pin_portability.json"
CHILD = """
import json, sys
sys.path.insert(0, "tests")
import numpy as np
import test_engine as T
from qran_jax.run import cpu_target
dtype = sys.argv[1]
got = T.pinned_arrays(dtype)
pinned = np.load(f"tests/data/{T.PIN_FILES[dtype]}")
written = json.load(open("tests/data/pinned_run.json"))[T.PIN_FILES[dtype]]
fp = cpu_target.fingerprint()
print(json.dumps({"fingerprint": fp, "pin_key": written["key"],
                  "differ": T.pin_mismatches(got, pinned, pinned.files),
                  "stable_differ": T.pin_mismatches(got, pinned, T.STABLE)}))
"""


def one(isa: str, dtype: str) -> dict:
    """The pinned run in ``dtype`` under ``QRAN_CPU_ISA=isa``, compared with its pin."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", CHILD, dtype], capture_output=True, text=True,
                          cwd=REPO, env={**os.environ, "QRAN_CPU_ISA": isa}, timeout=900)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-3000:])
        raise SystemExit(f"the pinned run under QRAN_CPU_ISA={isa} ({dtype}) failed")
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    return dict(row, isa=isa, dtype=dtype, wall_s=round(time.perf_counter() - start, 1))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--isas", default="native,AVX512,AVX2,AVX,SSE4_2",
                   help="QRAN_CPU_ISA values, comma-separated")
    p.add_argument("--dtypes", default="float32", help="float32 and/or float64")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON output path")
    a = p.parse_args(argv)
    from qran_jax.run import cpu_target

    print(f"host: {cpu_target.describe(cpu_target.fingerprint())}, {os.cpu_count()} CPUs",
          flush=True)
    print(f"{'QRAN_CPU_ISA':12s} {'dtype':8s} {'key':34s} {'pin key?':8s} arrays differing",
          flush=True)
    rows = []
    for dtype in a.dtypes.split(","):
        for isa in a.isas.split(","):
            r = one(isa, dtype)
            rows.append(r)
            same = r["fingerprint"]["key"] == r["pin_key"]
            print(f"{isa:12s} {dtype:8s} {r['fingerprint']['key']:34s} {'yes' if same else 'no':8s}"
                  f" {len(r['differ'])}: {', '.join(r['differ']) or '-'}"
                  f"{'' if not r['stable_differ'] else ' (STABLE ones too!)'}", flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(dict(
        benchmark="pin_portability", created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        host=cpu_target.fingerprint(), cpu_count=os.cpu_count(), rows=rows), indent=2) + "\n")
    tmp.replace(a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
