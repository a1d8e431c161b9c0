"""What a vmapped ``while_loop`` with a per-seed trip count costs per iteration, against the
same loop with one trip count for every seed, for a carry the size of a replay buffer.

With a batched predicate JAX runs the body for every seed until all are done and keeps each
seed's old carry where it had stopped (``select(pred, new, old)`` over the whole carry), so
every iteration reads and writes the whole carry; with an unbatched predicate the body's
in-place update stays in place. The deep trainer's interval loop is of the first kind (each
seed stops at its own env-step count) and carries the replay buffer.

Usage: ``python -m benchmarks.vmap_while_select [SEEDS ROWS WIDTH]`` (default 5 26667
400: 213 MB of float32).
"""

import sys
import time

import jax
import jax.numpy as jnp


def main(seeds: int = 5, rows: int = 26667, width: int = 400, iters: int = 60) -> None:
    """Print the time per iteration of both loops."""

    def loop(buf, n):
        def body(c):
            i, b = c
            return i + 1, b.at[i % rows].set(b[i % rows] + 1.0)

        return jax.lax.while_loop(lambda c: c[0] < n, body, (0, buf))[1]

    buf = jnp.zeros((seeds, rows, width), jnp.float32)
    batched = jax.jit(jax.vmap(loop))  # a trip count per seed: batched predicate
    shared = jax.jit(jax.vmap(loop, in_axes=(0, None)))  # one trip count: unbatched
    for name, f, n in (
        ("per-seed trip counts", batched, jnp.full((seeds,), iters, jnp.int32)),
        ("one trip count", shared, jnp.int32(iters)),
    ):
        jax.block_until_ready(f(buf, n))
        t = time.perf_counter()
        jax.block_until_ready(f(buf, n))
        dt = time.perf_counter() - t
        print(f"{name}: {1e3 * dt / iters:.2f} ms per iteration (carry {buf.nbytes / 1e6:.0f} MB)")


if __name__ == "__main__":
    main(*map(int, sys.argv[1:4]))
