"""Build Warp's kernel cache for a GPU architecture on a machine without a GPU.

    python scripts/gpu/warp_cache.py --out DIR [--arch 90] [--copies 2] [--tasks T,...]

MJX-Warp compiles MuJoCo-Warp's kernels on first use, about 100 s on a fresh GPU machine for
FetchReach. ``warp-lang``'s CUDA build compiles CUDA code with NVRTC, which needs no GPU and no
driver, so the kernels can be built where the packages are prepared: this script steps each of
``--tasks`` (default FetchReach-v4 and PointUMaze-v1, the tasks with MJX-Warp) on MJX-Warp on
this machine's CPU (which defines the Warp modules the step uses and
compiles them for the CPU), then compiles every module that has kernels for each ``--arch``
(PTX and CUBIN, :func:`warp.compile_aot_module`) into ``DIR/warp-cache/<warp version>``, the
layout of ``WARP_CACHE_PATH=DIR/warp-cache``. The CPU's own artifacts are left out. Where a
GPU run later finds a module there under the same hash it loads it instead of compiling it;
modules that MuJoCo-Warp only builds on a GPU (its tile kernels) are compiled there as before.

``run.sh site`` packs the result as ``site-3-warp-cache.tar.xz``, unpacked into the site folder
on the GPU machine, where ``run.sh`` points ``WARP_CACHE_PATH``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

#: Files of a module's cache folder that a GPU run reads (the CUDA binaries and their metadata).
KEEP = (".ptx", ".cubin", ".meta")


#: The tasks whose MJX-Warp step the cache holds by default (those with an MJX-Warp backend).
TASKS = ("FetchReach-v4", "PointUMaze-v1")


def build(out: Path, archs: list[int], copies: int, tasks: tuple[str, ...] = TASKS) -> dict:
    """Compile the modules of the MJX-Warp steps of ``tasks`` for ``archs`` into
    ``out/warp-cache/<version>``; returns counts and timings."""
    import os

    scratch = Path(tempfile.mkdtemp(prefix="warp-cache-"))
    os.environ["WARP_CACHE_PATH"] = str(scratch)
    import jax
    import jax.numpy as jnp
    import warp as wp
    from warp._src import context

    import envs

    t0 = time.perf_counter()
    for name in tasks:
        task = envs.make(name, physics="warp")
        state = jax.vmap(task.reset)(jax.random.split(jax.random.key(0), copies))
        state = jax.jit(jax.vmap(task.step))(state, jnp.zeros((copies, task.action_size)))
        jax.block_until_ready(state.obs)
    traced = time.perf_counter() - t0
    compiled = helpers = 0
    for module in list(context.user_modules.values()):
        if not any(not k.is_generic or k.overloads for k in module.kernels.values()):
            helpers += 1  # functions only, no kernel of their own
            continue
        for use_ptx in (True, False):
            wp.compile_aot_module(module, arch=archs, use_ptx=use_ptx)
        compiled += 1
    version = wp.config.version
    src, dst = scratch / version, out / "warp-cache" / version
    files = 0
    for f in src.rglob("*"):
        if f.is_file() and f.suffix in KEEP and (f.suffix != ".meta" or _has_cuda(f)):
            target = dst / f.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, target)
            files += 1
    shutil.rmtree(scratch, ignore_errors=True)
    return dict(modules=compiled, helpers=helpers, files=files, version=version,
                trace_s=round(traced, 1), total_s=round(time.perf_counter() - t0, 1))  # fmt: skip


def _has_cuda(meta: Path) -> bool:
    """Whether a ``.meta`` file sits beside a CUDA binary (not a CPU module's)."""
    return any(p.suffix in (".ptx", ".cubin") for p in meta.parent.iterdir())


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True, help="writes OUT/warp-cache/<version>")
    p.add_argument("--arch", type=int, action="append", help="CUDA arch, e.g. 90 (H100, H200)")
    p.add_argument("--copies", type=int, default=2, help="batch of the traced step")
    p.add_argument("--tasks", default=",".join(TASKS), help="comma-separated tasks with MJX-Warp")
    a = p.parse_args(argv)
    archs = a.arch or [90]
    if any(x < 50 for x in archs) or a.copies < 1:
        p.error("--arch must name a CUDA architecture (e.g. 90) and --copies be >= 1")
    from envs.mujoco_c import WARP_TASKS, warp_installed

    tasks = tuple(t for t in a.tasks.split(",") if t)
    bad = [t for t in tasks if t not in WARP_TASKS]
    if not tasks or bad:
        p.error(
            f"--tasks must name tasks with MJX-Warp ({', '.join(sorted(WARP_TASKS))}), "
            f"got {a.tasks!r}"
        )

    if not warp_installed():
        print("warp_cache: warp-lang is not installed", file=sys.stderr)
        return 2
    print(build(a.out, archs, a.copies, tasks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
