#!/usr/bin/env bash
# The GPU measurements issue 12 still owes, in one call of the device tool (10 minutes at most).
#
# Here, once: bash ../shared/tools/gpu-wheels.sh   (MuJoCo/MJX wheels into .whl, ignored by git)
# Then:       device run, carry [".whl"], command "bash experiments/gpu_owed.sh 560"
#
# Each step gets what is left of the budget (seconds, the first argument) up to its own deadline,
# so a slow step cuts the later ones short instead of the whole call; every step writes its JSON
# under $OUT as soon as it ends. In order of value:
#   1. profile_step.py on 16384 agents (kinematic, ideal sensing, 64 slots): where a GPU step goes;
#   2. bench_run.py real runs at 65536 seeds from 64 slots, ideal sensing and camera (the targets
#      >= 2e8 and >= 5e7 agent-steps/s);
#   3. the MJX real run at 1024 seeds (target >= 5e6; never measured);
#   4. fixed buffers of 1024 slots at 8192 seeds (the memory-bound row never measured).
set -uo pipefail
cd "$(dirname "$0")/.." || exit 1
source experiments/gpu_env.sh
OUT=${OUT:-/tmp/gpu_owed}
T=${1:-560}
T0=$(date +%s)
stamp() { echo "[t=$(( $(date +%s) - T0 ))s] $*"; }
step() {  # name, deadline (s since start, at most T - 10), command...: skipped once it has passed
  local name=$1 deadline=$2 left
  shift 2
  (( deadline > T - 10 )) && deadline=$(( T - 10 ))
  left=$(( deadline - ($(date +%s) - T0) ))
  if (( left < 5 )); then stamp "$name: skipped, no time left"; return; fi
  stamp "$name (${left} s)"
  timeout "$left" "$@"
}
mkdir -p "$OUT/p"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader

step profile 70 python3 experiments/profile_step.py --seeds 16384 --slots 64 --steps 500 \
  --warm-chunks 2 --out "$OUT/p/k16k" > "$OUT/p/k16k.log" 2>&1
grep -v -i "warn" "$OUT/p/k16k.log" | head -24

real() {  # name, deadline, bench_run.py arguments
  local name=$1 deadline=$2
  shift 2
  step "$name" "$deadline" python3 experiments/bench_run.py "$@" \
    --out "$OUT/bench_run_$name.json" 2>&1 | grep "^\[t=\|^|\|wrote\|rror" | tail -5
}
real ideal65k 160 --seeds 65536 --configs kinematic:ideal --start-capacities 64
real camera65k 280 --seeds 65536 --configs kinematic:camera --start-capacities 64
real mjx1k $((T - 90)) --seeds 1024 --configs mjx:ideal --start-capacities 64
real cap1024 $((T - 10)) --seeds 8192 --configs kinematic:ideal --capacities 1024 \
  --start-capacities 0

stamp packing
find "$OUT/p" -name trace -type d -prune -exec rm -rf {} +
gzip -f "$OUT/p/k16k/chunk_hlo.txt" 2>/dev/null
ls -la "$OUT" "$OUT/p/k16k"
stamp done
