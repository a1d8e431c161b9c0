#!/bin/bash
# GPU call F: per-interval time of sweep arms on one GPU (experiments.time_arm), for the
# README's GPU column: PointUMaze and FetchReach (fig5) and FourRooms (fig3).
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
run pointumaze 230 --figure fig5 --task PointUMaze-v1 --chunks 2 --chunk-evals 1
run fourrooms 170 --figure fig3 --task MiniGrid-FourRooms-v0 --chunks 2 --chunk-evals 1
run fetchreach 200 --figure fig5 --task FetchReach-v4 --chunks 2 --chunk-evals 1
el done
