#!/bin/bash
# Run queued parts of long sweep arms (`--shard p/P`), one worker per core, each part pinned to
# its core; optionally copy (and commit) every finished part into a folder of recorded results.
#
#   QUEUE=/path/queue.txt WORK=/path/worktree [RECORD=docs/recorded/sweep] [COMMIT=1] \
#       bash scripts/run_parts.sh K
#
# K       the core to pin to (taskset -c K). Start one worker per core on the same queue.
# QUEUE   a file of lines "FIGURE TASK ARM p P", e.g. "fig5 PointUMaze-v1 pe_off 3 10"; each
#         worker pops the first line under a lock (flock QUEUE.lock) until the file is empty.
# WORK    the checkout the sweep runs in (this repository or a worktree of it). Its results/
#         holds finished arms, which are skipped, and the parts' checkpoints, from which an
#         interrupted part resumes when the same line is queued again. To build on the
#         recorded results: mkdir -p WORK/results && cp -r docs/recorded/sweep/. WORK/results/
# RECORD  optional: a folder (relative to this repository) into which each finished part's
#         results file is copied, under RECORD/FIGURE/.
# COMMIT  optional: with RECORD, 1 commits each copied file (that path only).
# PYTHON  the interpreter (default: this repository's .venv/bin/python).
# Logs go to QUEUE's folder, logs/: one per part and queue.log (start and end of each part).
# JAX_COMPILATION_CACHE_DIR defaults to WORK/.jax_cache: the parts of an arm compile the same
# program, so every part after the first loads it from the cache instead of compiling it.
set -u
K=${1:?usage: QUEUE=... WORK=... bash scripts/run_parts.sh CORE}
REPO=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-$REPO/.venv/bin/python}
Q=${QUEUE:?set QUEUE}
WORK=${WORK:?set WORK}
RECORD=${RECORD:-}
COMMIT=${COMMIT:-0}
LOGS=$(dirname "$Q")/logs
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$WORK/.jax_cache}
mkdir -p "$LOGS"
cd "$WORK" || exit 2
while true; do
  line=$(flock "$Q.lock" sh -c 'l=$(head -n1 "$1"); [ -n "$l" ] && sed -i 1d "$1"; echo "$l"' _ "$Q")
  [ -z "$line" ] && { echo "$(date -u +%FT%TZ) core $K: queue empty" >> "$LOGS/queue.log"; exit 0; }
  set -- $line
  if [ $# -ne 5 ]; then
    echo "$(date -u +%FT%TZ) core $K: skip malformed line: $line" >> "$LOGS/queue.log"
    continue
  fi
  fig=$1 task=$2 arm=$3 p=$4 P=$5
  name=${task}__${arm}.host${p}of${P}.npz
  log=$LOGS/${fig}_${task}_${arm}_${p}of${P}.log
  echo "$(date -u +%FT%TZ) core $K: start $fig $task $arm $p/$P" >> "$LOGS/queue.log"
  taskset -c "$K" "$PY" -m experiments.sweep --only "$fig" --tasks "$task" --arms "$arm" \
    --shard "$p/$P" --no-progress --no-figures >> "$log" 2>&1
  rc=$?
  echo "$(date -u +%FT%TZ) core $K: end $fig $task $arm $p/$P rc=$rc" >> "$LOGS/queue.log"
  [ $rc -eq 0 ] && [ -f "results/$fig/$name" ] && [ -n "$RECORD" ] || continue
  flock "$REPO/.git/record.lock" sh -c '
    set -e; cd "$1"; mkdir -p "$2/$3"
    cp "$4" "$2/$3/$5.tmp" && mv "$2/$3/$5.tmp" "$2/$3/$5"
    if [ "$6" = 1 ]; then
      git add "$2/$3/$5"
      git commit -q -m "$2: $3 $7 $8, part $9 of ${10}" -- "$2/$3/$5"
    fi
  ' _ "$REPO" "$RECORD" "$fig" "$WORK/results/$fig/$name" "$name" "$COMMIT" "$task" "$arm" "$p" "$P" >> "$log" 2>&1
done
