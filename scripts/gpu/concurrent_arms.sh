#!/bin/bash
# Several time_arm processes of Fig. 5 arms on one GPU at once, each pinned to CPUS host CPUs
# (default 2), to see whether the GPU runs their kernel chains side by side.
#
#   bash scripts/gpu/concurrent_arms.sh TAG SEEDS [TASK:]ARMS...
#
# One process per word: ARMS an arm, or arms fused (pe_on,pe_off), of TASK (default
# FetchReach-v4; e.g. PointUMaze-v1:pe_on), each with --seeds SEEDS (10: the sweep's) and,
# with PHYSICS set, --physics PHYSICS (e.g. warp), logging to $OUT/concurrent-TAG-K.log; with
# MPS=1 the processes share the
# GPU through an NVIDIA MPS daemon that the script starts in .gpu/mps and stops afterwards
# (without it, the processes of one GPU are time-sliced); with FRESH=1 each process compiles
# into an empty JAX compilation cache of its own (.gpu/jax-cache-TAG-K), so that its compile
# time is its own (XLA_FLAGS, e.g. --xla_gpu_autotune_level=0, reaches every process). CPUS_K
# and XLA_FLAGS_K set those of the K-th process alone (from 0); ENV_K adds NAME=VALUE words to
# its environment (e.g. ENV_0=CUDA_MPS_CLIENT_PRIORITY=1: MPS's lower client priority). Prints
# each process's per-interval line and the GPU utilization sampled every 15 s.
set -u
[ $# -ge 3 ] || { sed -n '2,17p' "$0"; exit 2; }
tag=$1; seeds=$2; shift 2
case "${CHUNKS:-3}" in *[!0-9]*|0) echo "CHUNKS must be a whole number >= 1, got '$CHUNKS'"; exit 2 ;; esac
widths=(); need=0
for ((k = 0; k < $#; k++)); do
  name=CPUS_$k; cpus=${!name:-${CPUS:-2}}
  case "$cpus" in ''|*[!0-9]*|0) echo "$name (or CPUS) must be a whole number >= 1, got '$cpus'"; exit 2 ;; esac
  widths+=("$cpus"); need=$((need + cpus))
  name=ENV_$k
  for word in ${!name:-}; do
    [[ "$word" =~ ^[A-Za-z_][A-Za-z0-9_]*=.*$ ]] || { echo "$name must hold NAME=VALUE words, got '$word'"; exit 2; }
  done
done
[ "$need" -le "$(nproc)" ] || { echo "$# processes need $need CPUs, more than $(nproc)"; exit 2; }
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
OUT=${OUT:-$ROOT/.gpu/out}; mkdir -p "$OUT"
export PYTHONPATH="$ROOT:$ROOT/.gpu/site" PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
export JAX_PLATFORMS=cuda,cpu JAX_COMPILATION_CACHE_DIR="$ROOT/.gpu/jax-cache"
export WARP_CACHE_PATH="$ROOT/.gpu/site/warp-cache"
pids=()
if [ "${MPS:-0}" = 1 ]; then
  command -v nvidia-cuda-mps-control > /dev/null || { echo "MPS=1: nvidia-cuda-mps-control not found"; exit 3; }
  export CUDA_MPS_PIPE_DIRECTORY="$ROOT/.gpu/mps/pipe" CUDA_MPS_LOG_DIRECTORY="$ROOT/.gpu/mps/log"
  mkdir -p "$CUDA_MPS_PIPE_DIRECTORY" "$CUDA_MPS_LOG_DIRECTORY"
  nvidia-cuda-mps-control -d || { echo "MPS daemon did not start"; exit 3; }
  # also when stopped (`timeout`, Ctrl-C): the EXIT trap runs only on a normal exit
  trap 'kill ${pids[*]} 2> /dev/null; echo quit | nvidia-cuda-mps-control' EXIT
  trap 'exit 143' TERM INT
  echo "MPS daemon started"
fi
k=0; first=0
for word in "$@"; do
  task=FetchReach-v4; arm=$word
  case "$word" in *:*) task=${word%%:*}; arm=${word#*:} ;; esac
  if [ "${FRESH:-0}" = 1 ]; then
    export JAX_COMPILATION_CACHE_DIR="$ROOT/.gpu/jax-cache-$tag-$k"
    rm -rf "$JAX_COMPILATION_CACHE_DIR"
  fi
  flags=XLA_FLAGS_$k; cpus=${widths[$k]}; extra=ENV_$k
  # shellcheck disable=SC2086  # ENV_K: NAME=VALUE words, checked above
  env ${!extra:-} XLA_FLAGS="${!flags-${XLA_FLAGS:-}}" taskset -c "$first-$((first + cpus - 1))" \
    python -m benchmarks.time_arm --figure go_phase --task "$task" --arm "$arm" --seeds "$seeds" \
    --chunks "${CHUNKS:-3}" ${PHYSICS:+--physics "$PHYSICS"} > "$OUT/concurrent-$tag-$k.log" 2>&1 &
  pids+=($!); first=$((first + cpus)); k=$((k + 1))
done
(while sleep 15; do nvidia-smi --query-gpu=utilization.gpu --format=csv,noheader; done) \
  > "$OUT/concurrent-$tag-utilization.txt" 2> /dev/null &
sampler=$!
wait "${pids[@]}"; kill "$sampler" 2> /dev/null
for f in "$OUT"/concurrent-"$tag"-[0-9]*.log; do grep -h "per eval" "$f" || tail -3 "$f"; done
echo "utilization: $(tr '\n' ' ' < "$OUT/concurrent-$tag-utilization.txt")"
