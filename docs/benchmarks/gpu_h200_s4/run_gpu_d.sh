#!/bin/bash
# GPU call D: does putting while loops into CUDA graphs (XLA command buffers) cut the per-step
# latency of MJX FetchReach and of the deep bench? default flags vs WHILE,CONDITIONAL.
cd "$(dirname "$0")/.."
T0=$(date +%s)
. .devsite/setup_device.sh || echo "setup failed"
export XLA_PYTHON_CLIENT_PREALLOCATE=false
el() { echo "[t=$(( $(date +%s) - T0 ))s] $*"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/env.txt 2>&1
python3 -c "import jax, jaxlib; print('jax', jax.__version__, jaxlib.__version__, jax.devices())" >> $OUT/env.txt 2>&1
cat $OUT/env.txt
CB="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL"
for mode in default cmdbuf; do
  if [ $mode = cmdbuf ]; then export XLA_FLAGS="$CB"; else unset XLA_FLAGS; fi
  el "mjx $mode"; timeout 100 python3 -m experiments.bench_mjx --n 200 --steps 50 --tasks FetchReach-v4 > $OUT/mjx_$mode.log 2>&1; echo "rc=$?" >> $OUT/mjx_$mode.log
  grep -v -i "warp\|adroit" $OUT/mjx_$mode.log | tail -4
done
for mode in cmdbuf default; do
  if [ $mode = cmdbuf ]; then export XLA_FLAGS="$CB"; else unset XLA_FLAGS; fi
  left=$(( 560 - ($(date +%s) - T0) )); [ $left -lt 60 ] && break
  el "deep $mode ($left s left)"; timeout $left python3 -m experiments.bench_deep --seeds 100 --epochs 2 --repeats 1 --json $OUT/deep_$mode.json > $OUT/deep_$mode.log 2>&1; echo "rc=$?" >> $OUT/deep_$mode.log
  grep -v -i "warp\|adroit" $OUT/deep_$mode.log | tail -6
done
el done
