"""FetchReach-v4 on MJX-Warp against MJX-JAX and the reference env, same actions.

The reference (``gymnasium.make("FetchReach-v4")``, plain MuJoCo C) runs ``--episodes``
episodes of 50 uniformly random actions from its own resets; both MJX implementations
(``impl="jax"`` and ``impl="warp"``) replay the same actions from the task's start state, the
episodes vmapped in one jitted ``lax.scan``. Printed: for each implementation, the largest
grip-position deviation (m) from the reference over every step of every episode, and the
largest deviation between the two implementations; with ``--json`` the numbers are written to
a file. Exit status 1 when an implementation leaves the bound ``--bound`` (m; default 0.02,
the episode bound of ``tests/test_fetch_reach.py``).

Usage (MJX-Warp needs an NVIDIA GPU and the ``warp-lang`` package)::

    python scripts/gpu/warp_parity.py [--episodes 16] [--impls jax warp] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

T = 50


def reference_episodes(n_episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(actions (E, T, 4), grip positions (E, T + 1, 3))`` of the reference env."""
    from benchmarks.bench_mjx import reference_fetch_reach

    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (n_episodes, T, 4))
    grips = []
    with reference_fetch_reach() as env:
        for ep in range(n_episodes):
            o, _ = env.reset(seed=ep)
            pos = [o["observation"][:3]]
            for a in actions[ep]:
                o, *_ = env.step(a)
                pos.append(o["observation"][:3])
            grips.append(np.stack(pos))
    return actions, np.stack(grips)


def replay(impl: str, actions: np.ndarray) -> tuple[np.ndarray, float, float]:
    """``(grip positions (E, T + 1, 3), compile s, run s)`` of one MJX implementation."""
    import jax
    import jax.numpy as jnp

    import envs

    task = envs.make("FetchReach-v4", impl=impl)
    n = actions.shape[0]
    step = jax.vmap(task.step)

    def episodes(acts):
        states = jax.vmap(task.reset)(jax.random.split(jax.random.key(0), n))

        def body(s, a):
            s = step(s, a)
            return s, s.obs[:, :3]

        s0 = states.obs[:, :3]
        _, pos = jax.lax.scan(body, states, jnp.swapaxes(acts, 0, 1))
        return jnp.concatenate([s0[None], pos], axis=0).swapaxes(0, 1)

    acts = jnp.asarray(actions, jnp.float32)
    t0 = time.perf_counter()
    compiled = jax.jit(episodes).lower(acts).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    pos = np.asarray(jax.block_until_ready(compiled(acts)))
    return pos, compile_s, time.perf_counter() - t0


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print the deviations; exit 1 when one leaves ``--bound``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=16, help="reference episodes (>= 1)")
    p.add_argument("--seed", type=int, default=20240607, help="seed of the random actions")
    p.add_argument("--impls", nargs="+", default=["jax", "warp"], choices=("jax", "warp"))
    p.add_argument("--bound", type=float, default=0.02, help="largest allowed deviation (m)")
    p.add_argument("--json", default=None, help="write the numbers to this JSON file")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1, got {a.episodes}")
    if not a.bound > 0:
        p.error(f"--bound must be > 0, got {a.bound}")

    import jax

    actions, ref = reference_episodes(a.episodes, a.seed)
    out: dict = {"device": str(jax.devices()[0]), "episodes": a.episodes, "steps": T}
    pos = {}
    ok = True
    for impl in a.impls:
        pos[impl], compile_s, run_s = replay(impl, actions)
        dev = np.abs(pos[impl] - ref).max(axis=-1)  # (E, T + 1)
        out[impl] = {
            "max_dev_m": float(dev.max()),
            "median_final_dev_m": float(np.median(dev[:, -1])),
            "first_step_max_dev_m": float(dev[:, 1].max()),
            "compile_s": compile_s,
            "run_s": run_s,
        }
        ok &= bool(dev.max() <= a.bound)
        r = out[impl]
        print(
            f"{impl:5s} vs reference: max {r['max_dev_m']:.3e} m, median final "
            f"{r['median_final_dev_m']:.3e} m, first step {r['first_step_max_dev_m']:.3e} m "
            f"(compile {compile_s:.1f} s, run {run_s:.3f} s)",
            flush=True,
        )
    if len(pos) == 2:
        d = float(np.abs(pos["jax"] - pos["warp"]).max())
        out["warp_vs_jax_max_dev_m"] = d
        print(f"warp vs jax: max {d:.3e} m")
    out["bound_m"] = a.bound
    out["within_bound"] = ok
    print("within bound" if ok else f"OUT OF BOUND ({a.bound} m)")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    raise SystemExit(main())
