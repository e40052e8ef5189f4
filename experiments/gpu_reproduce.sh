#!/usr/bin/env bash
# The run issue 33 still owes on a GPU: the MJX half of the claims at the paper's scale,
# `qran reproduce --seeds 1024 --dynamics mjx` (the claims only: the headroom, the switching-line
# probes and the learners are kinematic work for the CPU), and its time to result, in one call
# of the device tool (10 minutes at most).
#
# Here, once: bash ../shared/tools/gpu-wheels.sh   (MuJoCo/MJX wheels into .whl, ignored by git)
# Then:       device run, carry [".whl"], command "bash experiments/gpu_reproduce.sh 560"
#
# The reproduction stops at the budget (seconds, the first argument) less 40 s; the claims it
# finished are in its runs directory either way. Everything comes back as two files under $OUT:
# the log (with the exit status) and a tarball of the output directory without the figures'
# sources (REPORT.md, report.json, the figures, each run's config, summary and metrics).
set -uo pipefail
cd "$(dirname "$0")/.." || exit 1
source experiments/gpu_env.sh
OUT=${OUT:-/tmp/gpu_reproduce}
T=${1:-560}
mkdir -p "$OUT"
{
  nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"
  start=$(date +%s)
  timeout $(( T - 40 )) python3 -m qran_jax.cli reproduce --seeds 1024 --dynamics mjx \
    --headroom-poses 0 --line-trajectories 0 --no-learners --out /tmp/r-mjx-1024 \
    --compile-cache /tmp/jax-cache
  echo "exit status $? after $(( $(date +%s) - start )) s"
} > "$OUT/reproduce.log" 2>&1
tar -czf "$OUT/reproduce-mjx-1024.tgz" -C /tmp r-mjx-1024 2>> "$OUT/reproduce.log"
tail -n 30 "$OUT/reproduce.log"
