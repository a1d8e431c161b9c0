#!/bin/bash
# GPU call I (session 8): PointUMaze fig5 arms per-interval time (time_arm): PE off on the transition ring, PE on in its 26667 slots.
cd "$(dirname "$0")/.."
T0=$(date +%s)
. .devsite/setup_device.sh || echo "setup failed"
export XLA_PYTHON_CLIENT_PREALLOCATE=false
el() { echo "[t=$(( $(date +%s) - T0 ))s] $*"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/env.txt 2>&1
python3 -c "import jax, jaxlib; print('jax', jax.__version__, jaxlib.__version__, jax.devices())" >> $OUT/env.txt 2>&1
cat $OUT/env.txt
run() {  # name budget args...
  name=$1; b=$2; shift 2
  left=$(( ${LIMIT:-560} - ($(date +%s) - T0) )); [ $left -lt 40 ] && { el "skip $name"; return; }
  [ $b -gt $left ] && b=$left
  el "$name (limit $b s)"
  timeout $b python3 -m experiments.time_arm "$@" > $OUT/$name.log 2>&1; echo "rc=$?" >> $OUT/$name.log
  grep -v -i "warp\|adroit" $OUT/$name.log | tail -8
}
run pointumaze_off 260 --figure fig5 --task PointUMaze-v1 --arm pe_off --chunks 2 --chunk-evals 1
run pointumaze_on 240 --figure fig5 --task PointUMaze-v1 --arm pe_on --chunks 2 --chunk-evals 1
el done
