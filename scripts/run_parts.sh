#!/bin/bash
# Run queued one-seed parts of long sweep arms, one process per core, and commit each finished
# part into docs/recorded/sweep/ (how sessions 9-11 ran the MuJoCo arms on a 2-core CPU).
#
#   QUEUE=/path/queue.txt WORK=/path/worktree bash docs/recorded/run_parts.sh K
#
# K: the core to pin to (taskset -c K). QUEUE: lines "FIGURE TASK ARM p P", e.g.
# "fig5 PointUMaze-v1 pe_off 3 10"; each worker pops the first line under a lock, so start one
# worker per core on the same queue. WORK: a detached worktree of this repository whose
# results/ holds the recorded files (mkdir -p WORK/results && cp -r docs/recorded/sweep/.
# WORK/results/), so that finished arms are skipped and interrupted parts resume from their
# checkpoints there. PYTHON defaults to this repository's .venv. Logs go to QUEUE's folder.
# JAX_COMPILATION_CACHE_DIR defaults to WORK/.jax_cache (git-ignored).
set -u
K=$1
REPO=$(cd "$(dirname "$0")/../.." && pwd)
PY=${PYTHON:-$REPO/.venv/bin/python}
Q=${QUEUE:?set QUEUE}
WORK=${WORK:?set WORK}
LOGS=$(dirname "$Q")/logs
# One persistent XLA compilation cache for all workers: the parts of an arm compile the same
# program (one run each), so every part after the first loads it instead of compiling again.
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$WORK/.jax_cache}
mkdir -p "$LOGS"
cd "$WORK" || exit 2
while true; do
  line=$(flock "$Q.lock" sh -c 'l=$(head -n1 "$1"); [ -n "$l" ] && sed -i 1d "$1"; echo "$l"' _ "$Q")
  [ -z "$line" ] && { echo "$(date -u +%FT%TZ) core $K: queue empty" >> "$LOGS/queue.log"; exit 0; }
  set -- $line
  fig=$1 task=$2 arm=$3 p=$4 P=$5
  name=${task}__${arm}.host${p}of${P}.npz
  log=$LOGS/${fig}_${task}_${arm}_${p}of${P}.log
  echo "$(date -u +%FT%TZ) core $K: start $fig $task $arm $p/$P" >> "$LOGS/queue.log"
  taskset -c "$K" "$PY" -m experiments.sweep --only "$fig" --tasks "$task" --arms "$arm" \
    --shard "$p/$P" --no-progress --no-figures >> "$log" 2>&1
  rc=$?
  echo "$(date -u +%FT%TZ) core $K: end $fig $task $arm $p/$P rc=$rc" >> "$LOGS/queue.log"
  [ $rc -eq 0 ] && [ -f "results/$fig/$name" ] || continue
  flock "$REPO/.git/record.lock" sh -c '
    set -e; cd "$1"; mkdir -p "docs/recorded/sweep/$2"
    cp "$3" "docs/recorded/sweep/$2/$4.tmp" && mv "docs/recorded/sweep/$2/$4.tmp" "docs/recorded/sweep/$2/$4"
    git add "docs/recorded/sweep/$2/$4"
    git commit -q -m "docs/recorded/sweep: $2 $5 $6, part $7 of $8 (one core)" -- "docs/recorded/sweep/$2/$4"
  ' _ "$REPO" "$fig" "$WORK/results/$fig/$name" "$name" "$task" "$arm" "$p" "$P" >> "$log" 2>&1
done
