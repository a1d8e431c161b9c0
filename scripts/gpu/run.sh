#!/bin/bash
# GPU driver for pe_jax: carries the Python packages a GPU machine lacks in bundles (archives
# of an installed folder, or wheels), installs them there, and runs named benchmarks with
# their logs written to $OUT.
# See scripts/gpu/README.md for the wheels and the calls of a whole GPU run.
#
# Usage:  scripts/gpu/run.sh COMMAND [ARGS...]
#
# Here (the machine with the network):
#   site WHEEL_DIR DIR    install the wheels of WHEEL_DIR for CPython 3.12 on x86-64 into a
#                         folder, leave out what the runs do not read, and write it to DIR as
#                         two xz tar archives: site-1-mujoco.tar.xz (all but Warp) and
#                         site-2-warp.tar.xz (warp-lang)
#   warp-cache DIR        build Warp's kernel cache of FetchReach's MJX-Warp step for sm_90
#                         (scripts/gpu/warp_cache.py, with CACHE_PY, default python3, which
#                         must import warp-lang's CUDA build and this project) and write it to
#                         DIR/site-3-warp-cache.tar.xz, unpacked into the site folder there
#   pack DIR [MIB]        split the wheels and archives of DIR into bundles .wheels/c1, c2, ...
#                         of at most MIB MiB each (default 50), smallest first; a file too large
#                         for the space left is cut into numbered parts; .wheels/SHA256SUMS
#                         lists the whole files
#   snapshot [REV]        put `git archive REV` (default HEAD) of the code into .gpu/src
#   check                 bash syntax, the bundles' sizes, and that the snapshot imports
# There (the GPU machine), from the repository root:
#   stage                 move what the carried bundles .wheels/c*/ hold into $STAGE
#   install               join the staged parts, check them against SHA256SUMS, pip install
#                         every complete wheel into $SITE and unpack every complete archive
#                         there (each skipped when already done)
#   env                   GPU, Python and package versions into $OUT/env.txt
#   warp-cache-out        the Warp modules built on this machine since the last archive was
#                         unpacked (MuJoCo-Warp's tile kernels, which warp-cache cannot build
#                         without a GPU), as $OUT/site-4-warp-gpu-cache.tar.xz: put it beside
#                         the other archives here and `pack` again, and a fresh machine loads
#                         them instead of building them
#   sweep-out             the records of `bench sweep` (.gpu/sweep: sweep_calls.jsonl, the
#                         finished arms' results files, REPORT.md) into $OUT/sweep, without the
#                         checkpoints (a deep arm's holds its replay buffers)
#   bench NAME [ARGS...]  run a named benchmark (list: `run.sh names`), log in $OUT/NAME.log
#   all NAME...           stage, install, env, then each NAME in turn (no ARGS)
#
# Environment: OUT (log folder, default .gpu/out), STAGE (default .gpu/stage), SITE (default
# .gpu/site), SRC (code to run, default .gpu/src when it exists, else the repository root),
# LIMIT (seconds for all benchmarks of one call, default 540), JAX_PLATFORMS (default cuda,cpu),
# CACHE_PER_RUN (1: each benchmark compiles into a compilation cache folder of its own).
set -u
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
# The script may run from a snapshot (.gpu/src/scripts/gpu): the repository root is then the
# folder that holds .gpu.
case "$ROOT" in */.gpu/src) ROOT="${ROOT%/.gpu/src}" ;; esac
cd "$ROOT" || exit 2
OUT="${OUT:-$ROOT/.gpu/out}"
STAGE="${STAGE:-$ROOT/.gpu/stage}"
SITE="${SITE:-$ROOT/.gpu/site}"
# The out folder of `bench sweep`, which `sweep-out` brings back.
SWEEP="$ROOT/.gpu/sweep"
if [ -z "${SRC:-}" ]; then
  if [ -d "$ROOT/.gpu/src" ]; then SRC="$ROOT/.gpu/src"; else SRC="$ROOT"; fi
fi
LIMIT="${LIMIT:-540}"
PY="${PY:-python3}"
T0=$(date +%s)
mkdir -p "$OUT"

say() { echo "[t=$(( $(date +%s) - T0 ))s] $*"; }
die() { echo "run.sh: $*" >&2; exit 2; }

# --- here -------------------------------------------------------------------------------------

# What `site` leaves out: assets of other robots, MJX's test models, Warp's examples and tests,
# and Warp's CPU compiler (MJX-Warp runs its kernels on the GPU, compiled there by NVRTC;
# building the task needs no CPU kernel).
SITE_PRUNE="gymnasium_robotics/envs/assets/adroit_hand gymnasium_robotics/envs/assets/kitchen_franka
mujoco/mjx/test_data warp/examples warp/tests warp/bin/warp-clang.so"

site() {
  local wheels="${1:-}" dir="${2:-}" py="${SITE_PY:-python3}"
  [ -d "$wheels" ] || die "site: WHEEL_DIR '$wheels' is not a folder"
  [ -n "$dir" ] || die "site: DIR missing"
  local tmp; tmp=$(mktemp -d) || die "site: mktemp failed"
  "$py" -m pip install -q --no-deps --no-compile --only-binary=:all: --python-version 3.12 \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 --platform manylinux1_x86_64 \
    --target "$tmp/site" "$wheels"/*.whl || { rm -rf "$tmp"; die "site: pip install failed"; }
  local p; for p in $SITE_PRUNE; do rm -rf "${tmp:?}/site/$p"; done
  mkdir -p "$dir" && rm -f "$dir"/site-*.tar.xz
  (cd "$tmp/site" && tar -cf - --exclude=./warp --exclude='./warp_lang-*' . | xz -6 -T0) \
    > "$dir/site-1-mujoco.tar.xz" || { rm -rf "$tmp"; die "site: archive failed"; }
  (cd "$tmp/site" && tar -cf - ./warp ./warp_lang-*.dist-info | xz -6 -T0) \
    > "$dir/site-2-warp.tar.xz" || { rm -rf "$tmp"; die "site: archive failed"; }
  rm -rf "$tmp"
  ls -l "$dir"/site-*.tar.xz
}

warp_cache() {
  local dir="${1:-}" py="${CACHE_PY:-python3}"
  [ -n "$dir" ] || die "warp-cache: DIR missing"
  local tmp; tmp=$(mktemp -d) || die "warp-cache: mktemp failed"
  (cd "$ROOT" && PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}" "$py" scripts/gpu/warp_cache.py \
    --out "$tmp" --arch "${CACHE_ARCH:-90}") || { rm -rf "$tmp"; die "warp-cache: build failed"; }
  mkdir -p "$dir" && (cd "$tmp" && tar -cf - ./warp-cache | xz -6 -T0) \
    > "$dir/site-3-warp-cache.tar.xz" || { rm -rf "$tmp"; die "warp-cache: archive failed"; }
  rm -rf "$tmp"
  ls -l "$dir/site-3-warp-cache.tar.xz"
}

warp_cache_out() {
  local cache="$SITE/warp-cache" dst="$OUT/site-4-warp-gpu-cache.tar.xz" marker list n
  [ -d "$cache" ] || die "warp-cache-out: no Warp kernel cache in $cache"
  # the newest unpacked archive: files older than it came in archives, newer ones were built here
  marker=$(ls -t "$SITE"/.unpacked-* 2> /dev/null | head -1)
  [ -n "$marker" ] || die "warp-cache-out: no archive unpacked into $SITE (run install first)"
  list=$(mktemp) || die "warp-cache-out: mktemp failed"
  (cd "$SITE" && find warp-cache -type f \( -name '*.ptx' -o -name '*.cubin' -o -name '*.meta' \) \
    -newer "$marker" | sort) > "$list"
  n=$(wc -l < "$list")
  if [ "$n" -eq 0 ]; then rm -f "$list"; say "warp-cache-out: no module built here"; return 0; fi
  (cd "$SITE" && tar -cf - -T "$list") | "$PY" -c \
    'import lzma, shutil, sys; shutil.copyfileobj(sys.stdin.buffer, lzma.open(sys.stdout.buffer, "w"))' \
    > "$dst" || { rm -f "$list" "$dst"; die "warp-cache-out: archive failed"; }
  rm -f "$list"
  say "warp-cache-out: $n files of modules built here in $dst ($(wc -c < "$dst") bytes)"
}

sweep_out() {
  local src="$SWEEP" dst="$OUT/sweep" n
  [ -d "$src" ] || die "sweep-out: no sweep results in $src (run bench sweep first)"
  mkdir -p "$dst" || die "sweep-out: cannot write $dst"
  (cd "$src" && find . -type f \( -name '*.npz' -o -name sweep_calls.jsonl -o -name REPORT.md \) \
    -exec cp --parents -t "$dst" {} +) || die "sweep-out: copy failed"
  n=$(find "$dst" -type f | wc -l)
  say "sweep-out: $n files of $src in $dst"
}

pack() {
  local dir="${1:-}" mib="${2:-50}"
  [ -d "$dir" ] || die "pack: DIR '$dir' is not a folder"
  [[ "$mib" =~ ^[0-9]+$ ]] && [ "$mib" -ge 1 ] || die "pack: MIB must be a whole number >= 1, got '$mib'"
  local cap=$(( mib * 1024 * 1024 )) n=1 used=0 f name size off chunk part
  shopt -s nullglob
  local wheels=("$dir"/*.whl "$dir"/*.tar.xz)
  [ ${#wheels[@]} -gt 0 ] || die "pack: no .whl or .tar.xz files in '$dir'"
  rm -rf "$ROOT/.wheels" && mkdir -p "$ROOT/.wheels/c1"
  # Smaller wheels first, so that the bundles fill in order and the largest wheel is cut last.
  while read -r size f; do
    name=$(basename "$f"); off=0; part=0
    while [ "$off" -lt "$size" ]; do
      if [ "$used" -ge "$cap" ]; then n=$(( n + 1 )); used=0; mkdir -p "$ROOT/.wheels/c$n"; fi
      chunk=$(( size - off )); [ $(( cap - used )) -lt "$chunk" ] && chunk=$(( cap - used ))
      if [ "$off" -eq 0 ] && [ "$chunk" -eq "$size" ]; then
        cp "$f" "$ROOT/.wheels/c$n/$name"
      else
        part=$(( part + 1 ))
        tail -c +$(( off + 1 )) "$f" | head -c "$chunk" > "$ROOT/.wheels/c$n/$name.part-$(printf %03d $part)"
      fi
      off=$(( off + chunk )); used=$(( used + chunk ))
    done
  done < <(for f in "${wheels[@]}"; do echo "$(stat -c %s "$f") $f"; done | sort -n)
  (cd "$dir" && for f in "${wheels[@]}"; do sha256sum -- "$(basename "$f")"; done) > "$ROOT/.wheels/SHA256SUMS"
  local c; for c in "$ROOT"/.wheels/c*; do cp "$ROOT/.wheels/SHA256SUMS" "$c/"; done
  du -sm "$ROOT"/.wheels/c* | sed 's|'"$ROOT"'/||'
}

snapshot() {
  local rev="${1:-HEAD}"
  git -C "$ROOT" rev-parse --verify -q "$rev^{commit}" > /dev/null || die "snapshot: unknown revision '$rev'"
  rm -rf "$ROOT/.gpu/src" && mkdir -p "$ROOT/.gpu/src"
  # Code, tests and their data; the recorded results and figures stay behind.
  git -C "$ROOT" archive "$rev" -- envs pe_jax benchmarks experiments tests scripts pyproject.toml \
    | tar -x -C "$ROOT/.gpu/src" || die "snapshot: git archive failed"
  git -C "$ROOT" rev-parse "$rev" > "$ROOT/.gpu/src/REVISION"
  echo "snapshot of $(cat "$ROOT/.gpu/src/REVISION") in .gpu/src ($(du -sm "$ROOT/.gpu/src" | cut -f1) MiB)"
}

check() {
  local rc=0 py="${CHECK_PY:-$PY}"
  # A relative CHECK_PY names a file under the repository root (the check runs from $SRC).
  case "$py" in */*) [ "${py#/}" = "$py" ] && py="$ROOT/$py" ;; esac
  bash -n "$0" && echo "syntax: ok" || rc=1
  [ -d "$ROOT/.wheels" ] && du -sm "$ROOT"/.wheels/c* 2> /dev/null | sed 's|'"$ROOT"'/||'
  if [ -d "$SRC" ]; then
    (cd "$SRC" && PYTHONPATH="$SRC" "$py" -c "import envs, pe_jax, envs.fetch_reach, benchmarks.bench_mjx, benchmarks.bench_deep" \
      && echo "imports from $SRC: ok") || rc=1
  fi
  return $rc
}

# --- there ------------------------------------------------------------------------------------

stage() {
  mkdir -p "$STAGE"
  shopt -s nullglob
  local c f moved=0
  for c in "$ROOT"/.wheels/c*/; do
    for f in "$c"*; do mv -f "$f" "$STAGE/" && moved=$(( moved + 1 )); done
  done
  say "staged $moved files; $STAGE holds $(du -sm "$STAGE" | cut -f1) MiB:"
  ls "$STAGE"
}

install() {
  [ -f "$STAGE/SHA256SUMS" ] || { echo "install: nothing staged in $STAGE"; return 1; }
  shopt -s nullglob
  local name parts missing=0 wheels=()
  while read -r _ name; do
    parts=()
    if [ ! -f "$STAGE/$name" ]; then
      parts=("$STAGE/$name".part-*)
      if [ ${#parts[@]} -gt 0 ]; then cat "${parts[@]}" > "$STAGE/$name.tmp" && mv "$STAGE/$name.tmp" "$STAGE/$name"; fi
    fi
    if [ -f "$STAGE/$name" ] && (cd "$STAGE" && grep " $name\$" SHA256SUMS | sha256sum -c --status -); then
      rm -f "$STAGE/$name".part-*
      wheels+=("$STAGE/$name")
    else
      rm -f "$STAGE/$name"  # incomplete: its parts wait for the next bundle
      echo "install: $name incomplete (parts so far: ${#parts[@]})"; missing=$(( missing + 1 ))
    fi
  done < "$STAGE/SHA256SUMS"
  [ ${#wheels[@]} -gt 0 ] || return 1
  local archives=() whls=() w
  for w in "${wheels[@]}"; do
    case "$w" in *.tar.xz) archives+=("$w") ;; *) whls+=("$w") ;; esac
  done
  mkdir -p "$SITE"
  for w in "${archives[@]}"; do
    name=$(basename "$w")
    if [ -f "$SITE/.unpacked-$name" ]; then
      say "install: $name already in $SITE"
    else
      say "install: unpacking $name into $SITE"
      # Python's lzma, not the xz command, which a bare machine may lack.
      "$PY" -c 'import lzma, shutil, sys; shutil.copyfileobj(lzma.open(sys.argv[1]), sys.stdout.buffer)' \
        "$w" | tar -x -C "$SITE" || return 1
      touch "$SITE/.unpacked-$name"
    fi
  done
  if [ ${#whls[@]} -gt 0 ]; then
    local want; want=$(for w in "${whls[@]}"; do basename "$w"; done | sort | sha256sum | cut -c1-16)
    if [ "$(cat "$SITE/.installed" 2> /dev/null)" = "$want" ]; then
      say "install: ${#whls[@]} wheels already in $SITE"
    else
      say "install: ${#whls[@]} wheels into $SITE"
      "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
        --target "$SITE" "${whls[@]}" || return 1
      echo "$want" > "$SITE/.installed"
    fi
  fi
  [ "$missing" -eq 0 ] || echo "install: $missing wheels still incomplete"
  return 0
}

setup_env() {
  export PYTHONPATH="$SRC:$SITE${PYTHONPATH:+:$PYTHONPATH}"
  export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
  # The GPU first: tests/conftest.py makes the CPU JAX's only platform unless this is set.
  export JAX_PLATFORMS="${JAX_PLATFORMS:-cuda,cpu}"
  export JAX_COMPILATION_CACHE_DIR="${JAX_COMPILATION_CACHE_DIR:-$ROOT/.gpu/jax-cache}"
  # Warp's kernels: those of site-3-warp-cache.tar.xz where it came, and those built here
  export WARP_CACHE_PATH="${WARP_CACHE_PATH:-$SITE/warp-cache}"
  # Several GPUs of one host: NVLink multicast stays off.
  export NCCL_NVLS_ENABLE=0 TORCH_SYMM_MEM_DISABLE_MULTICAST=1 NVSHMEM_DISABLE_NVLS=1
}

env_report() {
  setup_env
  {
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1
    "$PY" --version 2>&1; uname -m
    lscpu 2>/dev/null | grep -E "^(CPU\(s\)|Thread\(s\) per core|Core\(s\) per socket|Socket\(s\)|Model name)"
    command -v nvidia-cuda-mps-control || echo "nvidia-cuda-mps-control: not found"
    (cd "$SRC" && "$PY" - << 'EOF' 2>&1
import importlib.metadata as md
for p in ("jax", "jaxlib", "jax-cuda13-plugin", "jax-cuda12-plugin", "flax", "optax", "mujoco",
          "mujoco-mjx", "brax", "gymnasium-robotics", "warp-lang"):
    try:
        print(p, md.version(p))
    except md.PackageNotFoundError:
        print(p, "-")
import jax
print("devices", jax.devices())
EOF
    )
    echo "revision $(cat "$SRC/REVISION" 2> /dev/null || git -C "$SRC" rev-parse HEAD 2> /dev/null || echo unknown)"
  } > "$OUT/env.txt"
  cat "$OUT/env.txt"
}

# Named benchmarks: NAME -> python command line (run from $SRC).
bench_cmd() {
  local s="scripts/gpu/with_options.py --set FetchReach-v4:physics=warp"
  case "$1" in
    mjx-jax)      echo "-m benchmarks.bench_mjx --tasks FetchReach-v4 --impl jax --n 200 16384 --steps 50" ;;
    mjx-warp)     echo "-m benchmarks.bench_mjx --tasks FetchReach-v4 --impl warp --n 200 16384 --steps 50" ;;
    mjx-gpu)      echo "-m benchmarks.bench_mjx --gpu" ;;
    parity-warp)  echo "scripts/gpu/warp_parity.py --episodes 16 --json $OUT/parity-warp.json" ;;
    deep-jax)     echo "-m benchmarks.bench_deep --seeds 100 --epochs 10 --repeats 1 --json $OUT/deep-jax.json" ;;
    deep-warp)    echo "-m benchmarks.bench_deep --seeds 100 --epochs 10 --repeats 1 --impl warp --json $OUT/deep-warp.json" ;;
    deep2-jax)    echo "-m benchmarks.bench_deep --seeds 100 --epochs 2 --repeats 1 --json $OUT/deep2-jax.json" ;;
    deep2-warp)   echo "-m benchmarks.bench_deep --seeds 100 --epochs 2 --repeats 1 --impl warp --json $OUT/deep2-warp.json" ;;
    tests-fetch)  echo "-m pytest tests/test_fetch_reach.py -q -x -p no:cacheprovider" ;;
    # one sweep arm, timed over its first intervals (benchmarks.time_arm), on the GPU or, with
    # JAX_PLATFORMS=cpu in the environment, on the GPU machine's host CPU with the C engine
    arm-fr)       echo "-m benchmarks.time_arm --figure go_phase --task FetchReach-v4 --arm pe_on --chunks 2" ;;
    arm-pu)       echo "-m benchmarks.time_arm --figure go_phase --task PointUMaze-v1 --arm pe_on --chunks 2" ;;
    # a PointUMaze arm on MJX-Warp (GPU), and both of its arms side by side with FetchReach's
    # (concurrent_arms.sh with MPS=1 times processes at once)
    arm-pu-warp)  echo "-m benchmarks.time_arm --figure go_phase --task PointUMaze-v1 --arm pe_on --chunks 2 --physics warp" ;;
    # PointUMaze's PE off arm on MJX-Warp, the critical path of the sweep on a GPU machine
    arm-puoff-warp) echo "-m benchmarks.time_arm --figure go_phase --task PointUMaze-v1 --arm pe_off --chunks 3 --physics warp" ;;
    # the same arm with its learning on the GPU and its physics on the host's C engine (one
    # jax.pure_callback a batched env step): the reference's dynamics on the GPU machine
    arm-puoff-c) echo "-m benchmarks.time_arm --figure go_phase --task PointUMaze-v1 --arm pe_off --chunks 3 --physics c" ;;
    breakdown-puoff-c) echo "-m benchmarks.time_arm --figure go_phase --task PointUMaze-v1 --arm pe_off --chunks 2 --physics c --breakdown" ;;
    breakdown-puoff-c3) echo "-m benchmarks.time_arm --figure go_phase --task PointUMaze-v1 --arm pe_off --seeds 3 --chunks 2 --physics c --breakdown" ;;
    # both arms of a task in one program (--fuse-arms)
    arm-fr-fused) echo "-m benchmarks.time_arm --figure go_phase --task FetchReach-v4 --arm pe_on,pe_off --chunks 2" ;;
    arm-fourrooms-evals) echo "-m benchmarks.time_arm --figure fig3 --task MiniGrid-FourRooms-v0 --arm pe_on --chunks 2" ;;
    # a gridworld arm of the sweep, placed on the host CPU beside the GPU (--tabular-device cpu)
    arm-fourrooms) echo "-m experiments.sweep --only fig3 --tasks MiniGrid-FourRooms-v0 --arms pe_on --device gpu --out $OUT/sweep --no-figures --no-progress" ;;
    # the paper's sweep on the GPU machine, resumable across calls (its out folder stays while
    # the machine does; pass --time-limit S to bound a call, exit 4 = stopped in time)
    sweep)        echo "-m experiments.sweep --device gpu --out $SWEEP --fuse-arms auto --no-figures --no-progress" ;;
    sweep-seeds)  echo "-m experiments.sweep --device gpu --out $ROOT/.gpu/sweep-seeds --host-parts seeds --fuse-arms auto --no-figures --no-progress" ;;
    # the same with PointUMaze on the GPU too (MJX-Warp; one worker per arm through MPS)
    sweep-gpu-pu) echo "-m experiments.sweep --device gpu --out $ROOT/.gpu/sweep-gpu-pu --gpu-tasks FetchReach-v4,PointUMaze-v1 --physics PointUMaze-v1=warp --no-figures --no-progress" ;;
    # the same with PointUMaze's PE off arm on the GPU (MJX-Warp) too, PE on on the host's C
    # engine: the fastest placement measured, its PointUMaze arms on two physics
    sweep-pu-split) echo "-m experiments.sweep --device gpu --out $ROOT/.gpu/sweep-pu-split --gpu-tasks FetchReach-v4,PointUMaze-v1:pe_off --physics PointUMaze-v1=warp --fuse-arms auto --no-figures --no-progress" ;;
    # the same with both PointUMaze arms on the GPU too, learning there with the host's C
    # engine as their physics (a jax.pure_callback a batched env step): the reference's dynamics
    sweep-pu-c) echo "-m experiments.sweep --device gpu --out $ROOT/.gpu/sweep-pu-c --gpu-tasks FetchReach-v4,PointUMaze-v1 --physics PointUMaze-v1=c --fuse-arms auto --no-figures --no-progress" ;;
    # the point robot's floor contact and one-step velocities on C, MJX and MJX-Warp (GPU)
    floor-pu) echo "-m tests.test_point_maze_floor" ;;
    # the same for the MJX port alone, its matrix products in full float32 (no TF32)
    floor-pu-highest) echo "-m tests.test_point_maze_floor --backends mjx --matmul-precision highest" ;;
    # the MJX port state by state against the C engine, and the hinge's cos/sin bits
    floor-states) echo "-m tests.test_point_maze_floor --states --save $OUT/floor-states.npz" ;;
    # Fig. 5's PointUMaze PE off arm on MJX's JAX physics, and its profile
    arm-puoff-mjx) echo "-m benchmarks.time_arm --figure go_phase --task PointUMaze-v1 --arm pe_off --chunks 2 --physics mjx" ;;
    trace-arm-puoff-mjx) echo "-m benchmarks.time_arm --figure go_phase --task PointUMaze-v1 --arm pe_off --chunks 2 --physics mjx --trace $ROOT/.gpu/trace/arm-puoff-mjx" ;;
    # the same arm with XLA's command buffers (CUDA graphs) for every command, loops included
    arm-puoff-mjx-graphs) bench_cmd arm-puoff-mjx ;;
    # PointUMaze's env step on MJX's JAX physics alone (no MJX-Warp rows), its HLO counts, and
    # the same traced kernel by kernel; the first also with XLA's command buffers
    step-pu-mjx | step-pu-mjx-graphs) echo "-m benchmarks.warp_step --task PointUMaze-v1 --n 20 200 --no-warp --json $OUT/$1.json" ;;
    trace-step-pu-mjx) echo "-m benchmarks.warp_step --task PointUMaze-v1 --n 20 --steps 10 --repeats 3 --no-warp --trace $ROOT/.gpu/trace/step-pu-mjx --json $OUT/trace-step-pu-mjx.json" ;;
    # learning curves of PointUMaze on MJX's JAX physics (GPU) against the C engine (host)
    curves-pu-mjx) echo "-m tests.test_physics_curves --task PointUMaze-v1 --physics mjx,c --seeds 32" ;;
    # one interval of FetchReach PE off on MJX-Warp, the digests of its state and metrics:
    # run twice, two processes on one machine (an H200 printed two different ones)
    digest-fr-warp) echo "-m benchmarks.time_arm --figure go_phase --task FetchReach-v4 --arm pe_off --chunks 1 --physics warp --digest" ;;
    # a batched MJX-Warp roll-out compiled and run twice: bitwise the same?
    tests-warp-repro) echo "-m pytest tests/test_fetch_reach_warp.py -k reproducible -q -rA -p no:cacheprovider" ;;
    # the MJX side of the FetchReach tests on MJX-Warp (physics="warp" over the tests' "mjx")
    tests-fetch-warp) echo "$s -m pytest tests/test_fetch_reach.py -k 'mjx and not static_facts' -q -rA -s -p no:cacheprovider" ;;
    # PointUMaze's tests on MJX-Warp (the warp-parametrised ones, both tiers: the recorded
    # episodes, the C engine's box-box contacts)
    tests-pu-warp) echo "-m pytest tests/test_point_umaze.py -k warp -q -rA -p no:cacheprovider" ;;
    tests-fetch-carry) echo "$s --option FetchReach-v4:warp_velocities=carry -m pytest tests/test_fetch_reach.py -k 'mjx and not static_facts' -q -rA -s -p no:cacheprovider" ;;
    # where a MJX-Warp env step's time goes (benchmarks.warp_step), and with warp_velocities=carry
    warp-step)    echo "-m benchmarks.warp_step --n 20 200 1350 --json $OUT/warp-step.json" ;;
    # PointUMaze's MJX-Warp env step against its physics alone (the batch rebuild and one RK4 call)
    warp-step-pu) echo "-m benchmarks.warp_step --task PointUMaze-v1 --n 20 200 --no-jax --json $OUT/warp-step-pu.json" ;;
    # the same with XLA's command buffers (CUDA graphs) for every kind of command, loops included
    warp-step-pu-graphs) echo "-m benchmarks.warp_step --task PointUMaze-v1 --n 20 200 --no-jax --json $OUT/warp-step-pu-graphs.json" ;;
    # where the GPU's time goes: kernels, their time and the GPU's idle time between them
    # (benchmarks.trace_summary of a jax.profiler trace, kept in .gpu/trace on that machine)
    warp-launches-pu) echo "-m benchmarks.warp_launches --task PointUMaze-v1 --n 20 --json $OUT/warp-launches-pu.json" ;;
    trace-step-pu) echo "-m benchmarks.warp_step --task PointUMaze-v1 --n 20 --steps 10 --repeats 3 --no-jax --trace $ROOT/.gpu/trace/step-pu --json $OUT/trace-step-pu.json" ;;
    trace-step-fr) echo "-m benchmarks.warp_step --n 20 --steps 5 --repeats 2 --no-jax --trace $ROOT/.gpu/trace/step-fr --json $OUT/trace-step-fr.json" ;;
    # the same beside warp_calls="substep" (a MJX-Warp call a substep), in one process
    trace-step-fr-calls) echo "-m benchmarks.warp_step --n 20 --steps 5 --repeats 2 --no-jax --variant warp_calls=substep --trace $ROOT/.gpu/trace/step-fr-calls --json $OUT/trace-step-fr-calls.json" ;;
    trace-arm-puoff) echo "-m benchmarks.time_arm --figure go_phase --task PointUMaze-v1 --arm pe_off --chunks 2 --physics warp --trace $ROOT/.gpu/trace/arm-puoff" ;;
    warp-step-carry) echo "scripts/gpu/with_options.py --option FetchReach-v4:warp_velocities=carry -m benchmarks.warp_step --n 20 200 1350 --no-jax --json $OUT/warp-step-carry.json" ;;
    # the default env step beside its variants, in one process (same machine, same run)
    warp-step-variants) echo "-m benchmarks.warp_step --n 20 200 1350 --no-jax --variant warp_calls=step --variant warp_velocities=carry --variant warp_calls=step,warp_velocities=carry --json $OUT/warp-step-variants.json" ;;
    tests-fetch-one) echo "$s --option FetchReach-v4:warp_calls=step -m pytest tests/test_fetch_reach.py -k 'mjx and not static_facts' -q -rA -s -p no:cacheprovider" ;;
    # learning curves of FetchReach on MJX-Warp (GPU) against the C engine (host), 8 seeds each
    curves-warp) echo "-m tests.test_physics_curves --task FetchReach-v4 --physics warp,c" ;;
    arm-fr-one) echo "scripts/gpu/with_options.py --option FetchReach-v4:warp_calls=step -m benchmarks.time_arm --figure go_phase --task FetchReach-v4 --arm pe_on,pe_off --chunks 2" ;;
    arm-fr-carry) echo "scripts/gpu/with_options.py --option FetchReach-v4:warp_velocities=carry -m benchmarks.time_arm --figure go_phase --task FetchReach-v4 --arm pe_on,pe_off --chunks 2" ;;
    # NAME-autotune0, NAME-opt1: NAME with XLA flags added (suffix_flags)
    *-autotune0 | *-opt1) bench_cmd "${1%-*}" ;;
    *) return 1 ;;
  esac
}

# The XLA flags a benchmark's name adds to its run: *-graphs XLA's command buffers (CUDA graphs)
# for every kind of command, loops and conditionals included, however short the sequence;
# *-autotune0 no autotuning of XLA's GPU kernels (cuBLAS, Triton) while compiling; *-opt1 XLA's
# backend (LLVM) optimisation level 1.
suffix_flags() {
  case "$1" in
    *-graphs) echo "$GRAPH_FLAGS" ;;
    *-autotune0) echo "--xla_gpu_autotune_level=0" ;;
    *-opt1) echo "--xla_backend_optimization_level=1" ;;
  esac
}
NAMES="arm-pu-warp arm-puoff-warp arm-puoff-c breakdown-puoff-c breakdown-puoff-c3 sweep-gpu-pu sweep-pu-split sweep-pu-c floor-pu floor-pu-highest floor-states arm-puoff-mjx arm-puoff-mjx-graphs trace-arm-puoff-mjx step-pu-mjx step-pu-mjx-graphs trace-step-pu-mjx curves-pu-mjx digest-fr-warp curves-warp mjx-jax mjx-warp mjx-gpu parity-warp deep-jax deep-warp deep2-jax deep2-warp tests-fetch tests-fetch-warp tests-warp-repro tests-pu-warp tests-fetch-carry tests-fetch-one warp-step warp-step-pu warp-step-pu-graphs warp-launches-pu trace-step-pu trace-step-fr trace-step-fr-calls trace-arm-puoff warp-step-carry warp-step-variants arm-fr-carry arm-fr-one arm-fr arm-pu arm-fr-fused arm-fourrooms-evals arm-fourrooms sweep sweep-seeds arm-fr-autotune0 arm-fr-opt1 sweep-autotune0"

# What the benchmarks named *-graphs add to XLA_FLAGS (suffix_flags).
GRAPH_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1"

bench() {
  local name="${1:-}"; shift || true
  local cmd; cmd=$(bench_cmd "$name") || die "unknown benchmark '$name'; known: $NAMES"
  local left=$(( LIMIT - ($(date +%s) - T0) ))
  [ "$left" -ge 30 ] || { say "skip $name: $left s left of LIMIT=$LIMIT"; return 0; }
  setup_env
  local xla; xla=$(suffix_flags "$name")
  say "$name: ${xla:+XLA_FLAGS+=\"$xla\" }$PY $cmd $* (limit $left s)"
  # CACHE_PER_RUN=1: a compilation cache folder of the run's own (JAX keeps XLA's GPU
  # autotuning results there too), so that no run compiles faster for finding another's
  (cd "$SRC" && if [ -n "$xla" ]; then export XLA_FLAGS="${XLA_FLAGS:+$XLA_FLAGS }$xla"; fi &&
    if [ "${CACHE_PER_RUN:-0}" = 1 ]; then
      export JAX_COMPILATION_CACHE_DIR="$ROOT/.gpu/jax-cache-runs/$name"
    fi &&
    eval timeout "$left" "$PY" $cmd '"$@"') > "$OUT/$name.log" 2>&1
  local rc=$?
  echo "rc=$rc" >> "$OUT/$name.log"
  grep -v -i -E "^Module |adroit|^Warp .*initialized|^   " "$OUT/$name.log" | tail -12
  say "$name rc=$rc"
  return 0
}

cmd="${1:-}"; shift || true
case "$cmd" in
  site) site "$@" ;;
  warp-cache) warp_cache "$@" ;;
  pack) pack "$@" ;;
  snapshot) snapshot "$@" ;;
  check) check ;;
  stage) stage ;;
  install) install ;;
  env) env_report ;;
  warp-cache-out) warp_cache_out ;;
  sweep-out) sweep_out ;;
  names) echo "$NAMES"; for n in $NAMES; do f=$(suffix_flags "$n"); echo "  $n: python $(bench_cmd "$n")${f:+ (XLA_FLAGS+=\"$f\")}"; done ;;
  bench) bench "$@" ;;
  all)
    stage; install || say "install incomplete"; env_report
    for n in "$@"; do bench "$n"; done
    say done ;;
  *) sed -n '2,40p' "$0"; [ -z "$cmd" ] || die "unknown command '$cmd'"; exit 2 ;;
esac
