"""The tabular IMGEP loop (the paper's Algorithm 1; PROTOCOL §1–2) under one ``jax.jit``.

Outline (Algorithm 1 line → function)::

    Initialize G by one random episode of T steps ......... init -> _rollout (ε = 1, no goal)
    until the budget is spent: ............................ run_evals -> _train_until
      sample g ~ p(g) ∝ (1/n(g))^τ ........................ _episode -> goal_space.sample_goal
      reset; go with ε-greedy Q(s, g, ·) until g, a
        terminal state or T ............................... _rollout (phase GO)
      add visited states to G and n ....................... _rollout (counts in the scan carry)
      post-explore ceil(p_pe·l) random steps if g reached . _rollout (phase PE) + post_explore
      relabel (hindsight) and update Q .................... her.sweep_lanes + tabular_q.sweep
    every eval_every steps: greedy policy to every
      reachable cell ...................................... _evaluate

Episodes are fixed-length rollouts (``L_max = go_limit + max_pe_len``) with a phase mask; the
loop over episodes and the Q-sweeps are :func:`pe_jax.agents.tabular_q.masked_while` loops, so
``jax.vmap`` over seeds (and over the float hyper-parameters of the config) never copies the
Q-table per iteration.

Chunked interface (used by the sweep): :func:`init`, :func:`run_evals`, :func:`final_metrics`;
:func:`train_tabular` is their composition.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from pe_jax import goal_space as gsp
from pe_jax import her
from pe_jax.agents import tabular_q
from pe_jax.agents.tabular_q import Transitions
from pe_jax.config_tabular import TabularConfig
from pe_jax.post_explore import GO, PAD, decide, next_phase

__all__ = [
    "Trace",
    "TrainState",
    "evaluate",
    "final_metrics",
    "init",
    "make_task",
    "run_evals",
    "train_tabular",
]


class Trace(NamedTuple):
    """One recorded episode (for the paper's Fig. 4)."""

    pos: jax.Array  # (L_max + 1, 2) int32 (x, y); entry 0 is the start
    phase: jax.Array  # (L_max + 1,) int32: 0 pad, 1 go (entry 0: start), 2 post-exploration
    goal: jax.Array  # (2,) int32 (x, y) of the episode's goal
    reached: jax.Array  # () bool, the goal was reached


@struct.dataclass
class TrainState:
    """State of one run (one seed)."""

    q: jax.Array  # (n_cells * n_dirs, n_cells, n_actions) float32
    counts: jax.Array  # (n_cells,) int32 visit counts (goal space = counts > 0)
    env_steps: jax.Array  # () int32, every env step so far
    episodes: jax.Array  # () int32, IMGEP episodes so far (initialisation excluded)
    n_evals: jax.Array  # () int32, evaluations done
    layout: Any  # envs.gridworld.Layout, the run's board
    eval_mask: jax.Array  # (n_cells,) bool, reachable cells except the start
    trace: Trace  # the most recent goal-reaching episode (the latest one until one reaches)
    key: jax.Array  # PRNG key


@functools.cache
def make_task(task_name: str):
    """The :class:`envs.gridworld.GridTask` of ``task_name`` (its board comes from the config)."""
    import envs

    return envs.make(task_name)


def initial_layout(config: TabularConfig):
    """The run's board: PROTOCOL's FourRooms board, or ``draw_layout(key(layout_seed))``."""
    if config.layout == "paper":
        from envs.gridworld import FOUR_ROOMS_PAPER

        return FOUR_ROOMS_PAPER
    seed = jnp.asarray(config.layout_seed).astype(jnp.int32)
    return make_task(config.task).draw_layout(jax.random.key(seed))


def _cell(task, pos: jax.Array) -> jax.Array:
    """Cell index ``y · W + x``."""
    return (pos[..., 1] * task.width + pos[..., 0]).astype(jnp.int32)


def _state_index(config: TabularConfig, task, env) -> jax.Array:
    """Q-table state index ``cell · n_dirs + dir`` (``cell`` for absolute actions)."""
    c = _cell(task, env.pos)
    if config.n_dirs == 1:
        return c
    return c * 4 + env.dir


def _env_step(config: TabularConfig, task, env, a: jax.Array):
    """One env step with agent action ``a`` (native 0..2 or absolute move 0..3)."""
    if config.actions == "absolute":
        return task.step_absolute(env, a)
    return task.step(env, a)


def _where(pred: jax.Array, a: Any, b: Any) -> Any:
    """Tree-wise ``where(pred, a, b)`` for small pytrees."""
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


class _RolloutCarry(NamedTuple):
    env: Any  # GridState
    phase: jax.Array  # () int32 phase of the next step
    go_len: jax.Array  # () int32 go steps taken
    pe_left: jax.Array  # () int32 post-exploration steps left
    counts: jax.Array  # (n_cells,) int32
    key: jax.Array


def _rollout(
    config: TabularConfig, q: jax.Array, counts: jax.Array, layout, goal: jax.Array, key
) -> tuple[Transitions, jax.Array, jax.Array]:
    """One episode from the start: go (ε-greedy on ``Q[s, goal]``), then post-exploration.

    Returns:
      the transitions ``(L_max,)``, the positions after each step ``(L_max, 2)`` and the
      visit counts with the episode's states added (the start state too if
      ``config.count_start``).
    """
    task = make_task(config.task)
    env0 = task.reset_to(layout)
    start = _cell(task, env0.pos)
    counts = counts.at[start].add(jnp.int32(config.count_start))
    goal = jnp.asarray(goal, jnp.int32)
    q_goal = jnp.clip(goal, 0, task.n_cells - 1)

    def step(c: _RolloutCarry, _):
        key, k_act, k_pe = jax.random.split(c.key, 3)
        s_tm1 = _state_index(config, task, c.env)
        a_go = tabular_q.eps_greedy(k_act, q[s_tm1, q_goal], config.eps, config.tie_break)
        a_pe = jax.random.randint(k_pe, (), 0, config.n_actions, jnp.int32)
        in_go = c.phase == GO
        live = c.phase != PAD
        a = jnp.where(in_go, a_go, a_pe)
        env = _env_step(config, task, c.env, a)
        cell = _cell(task, env.pos)
        reached = in_go & (cell == goal)
        terminal = env.terminated
        go_len = c.go_len + in_go.astype(jnp.int32)
        counts = c.counts.at[cell].add(live.astype(jnp.int32))
        decision = decide(config, gsp.GoalSpace(counts, layout.walls), goal, go_len)
        phase, pe_left = next_phase(
            c.phase, go_len, c.pe_left, reached, terminal, config.go_limit, decision
        )
        out = Transitions(
            s_tm1=s_tm1,
            a_tm1=a,
            s_t=_state_index(config, task, env),
            cell_t=cell,
            terminal_t=terminal & live,
            phase=c.phase,
        )
        new = _RolloutCarry(
            env=_where(live, env, c.env),
            phase=jnp.where(live, phase, PAD).astype(jnp.int32),
            go_len=go_len,
            pe_left=pe_left,
            counts=counts,
            key=key,
        )
        return new, (out, jnp.where(live, env.pos, c.env.pos))

    c0 = _RolloutCarry(
        env=env0,
        phase=jnp.int32(GO),
        go_len=jnp.int32(0),
        pe_left=jnp.int32(0),
        counts=counts,
        key=key,
    )
    c, (tr, pos) = jax.lax.scan(step, c0, None, length=config.rollout_len)
    return tr, pos, c.counts


def _trace(layout, pos: jax.Array, phase: jax.Array, goal_xy: jax.Array, reached) -> Trace:
    start = jnp.asarray(layout.start_pos, jnp.int32)
    return Trace(
        pos=jnp.concatenate([start[None], pos.astype(jnp.int32)]),
        phase=jnp.concatenate([jnp.full((1,), GO, jnp.int32), phase]),
        goal=goal_xy.astype(jnp.int32),
        reached=jnp.asarray(reached, bool),
    )


def _episode(config: TabularConfig, state: TrainState, active: jax.Array) -> TrainState:
    """One IMGEP episode (Algorithm 1's loop body); no change at all where ``active`` is false."""
    task = make_task(config.task)
    key, k_goal, k_roll, k_her = jax.random.split(state.key, 4)
    goal = gsp.sample_goal(k_goal, gsp.GoalSpace(state.counts), config.tau)
    tr, pos, counts = _rollout(config, state.q, state.counts, state.layout, goal, k_roll)
    in_go = tr.phase == GO
    go_len = jnp.sum(in_go).astype(jnp.int32)
    reached = jnp.any(in_go & (tr.cell_t == goal))
    n_steps = jnp.sum(tr.phase != PAD).astype(jnp.int32)
    idx, valid = her.select_relabel(k_her, tr.phase, config.her_fraction)
    lanes = her.sweep_lanes(tr, goal, go_len, idx, valid, config.her_unique, active)
    q = tabular_q.sweep(state.q, tr, lanes, config.alpha, config.gamma, config.sweep_width)
    goal_xy = jnp.stack([goal % task.width, goal // task.width])
    new_trace = _trace(state.layout, pos, tr.phase, goal_xy, reached)
    keep_trace = state.trace.reached & ~reached
    small_new = (counts, state.env_steps + n_steps, state.episodes + 1, key)
    small_old = (state.counts, state.env_steps, state.episodes, state.key)
    counts, env_steps, episodes, key = _where(active, small_new, small_old)
    trace = _where(active & ~keep_trace, new_trace, state.trace)
    return state.replace(
        q=q, counts=counts, env_steps=env_steps, episodes=episodes, key=key, trace=trace
    )


def _train_until(config: TabularConfig, state: TrainState, target: jax.Array) -> TrainState:
    """Run episodes while ``env_steps < target`` (the last episode may overshoot)."""

    def cond(cs, st):
        return st.env_steps < cs[1]

    def body(cs, st, active):
        return _episode(cs[0], st, active)

    return tabular_q.masked_while(cond, body, state, (config, target))


def evaluate(config: TabularConfig, state: TrainState, key: jax.Array) -> jax.Array:
    """Fraction of evaluation cells the greedy policy reaches from the start in ``T`` steps.

    For every cell ``g`` of ``state.eval_mask`` (reachable, start excluded) the greedy policy
    on ``Q[·, g, ·]`` (ties per ``config.tie_break``) runs ``go_limit`` steps; success if it
    enters ``g`` before or at the step that ends the episode at a terminal tile.
    """
    task = make_task(config.task)
    env0 = task.reset_to(state.layout)
    q = state.q

    def one_goal(goal, k):
        def step(c, k_t):
            env, done, hit = c
            a = tabular_q.greedy(k_t, q[_state_index(config, task, env), goal], config.tie_break)
            env2 = _env_step(config, task, env, a)
            now = ~done & (_cell(task, env2.pos) == goal)
            return (env2, done | now | env2.terminated, hit | now), None

        keys = jax.random.split(k, config.go_limit)
        (_, _, hit), _ = jax.lax.scan(step, (env0, jnp.bool_(False), jnp.bool_(False)), keys)
        return hit

    goals = jnp.arange(task.n_cells, dtype=jnp.int32)
    hits = jax.vmap(one_goal)(goals, jax.random.split(key, task.n_cells))
    m = state.eval_mask
    return jnp.sum(hits & m) / jnp.maximum(jnp.sum(m), 1)


def _as_arrays(config: TabularConfig) -> TabularConfig:
    """The config with every leaf a JAX array (loops take it as an explicit operand)."""
    return jax.tree.map(jnp.asarray, config)


def init(config: TabularConfig, key: jax.Array) -> TrainState:
    """Build the board, the zero Q-table and the goal space (one random episode of ``T``
    steps, counted in the budget)."""
    config = _as_arrays(config)
    task = make_task(config.task)
    layout = initial_layout(config)
    key, k_init = jax.random.split(key)
    counts = jnp.zeros((task.n_cells,), jnp.int32)
    rand_cfg = config.replace(eps=jnp.float32(1.0), post_explore=jnp.float32(0.0))
    tr, pos, counts = _rollout(
        rand_cfg, jnp.zeros((1, 1, config.n_actions)), counts, layout, jnp.int32(-1), k_init
    )
    start = _cell(task, jnp.asarray(layout.start_pos))
    reach = task.reachable(layout).reshape(-1)
    eval_mask = reach & (jnp.arange(task.n_cells) != start)
    n_states = task.n_cells * config.n_dirs
    return TrainState(
        q=tabular_q.init(n_states, task.n_cells, config.n_actions),
        counts=counts,
        env_steps=jnp.sum(tr.phase != PAD).astype(jnp.int32),
        episodes=jnp.int32(0),
        n_evals=jnp.int32(0),
        layout=layout,
        eval_mask=eval_mask,
        trace=_trace(layout, pos, tr.phase, jnp.full((2,), -1, jnp.int32), False),
        key=key,
    )


def _snapshot(config: TabularConfig, state: TrainState, success: jax.Array) -> dict:
    gs = gsp.GoalSpace(state.counts)
    return {
        "env_steps": state.env_steps,
        "episodes": state.episodes,
        "success": jnp.asarray(success, jnp.float32),
        "coverage": gsp.coverage(gs),
        "entropy": gsp.entropy(gs),
        "visit_counts": state.counts,
        "trace_pos": state.trace.pos,
        "trace_phase": state.trace.phase,
        "trace_goal": state.trace.goal,
        "trace_reached": state.trace.reached,
    }


def run_evals(config: TabularConfig, state: TrainState, n: int) -> tuple[TrainState, dict]:
    """Run ``n`` (static) evaluation intervals: train until ``env_steps`` reaches the next
    multiple of ``eval_every``, then evaluate.

    Returns:
      the new state and metrics stacked over a leading axis ``n``: ``env_steps``, ``episodes``,
      ``success``, ``coverage``, ``entropy``, ``visit_counts`` ``(n, n_cells)`` and the trace
      ``trace_pos`` ``(n, L_max+1, 2)``, ``trace_phase``, ``trace_goal``, ``trace_reached``.
    """
    config = _as_arrays(config)

    def interval(st: TrainState, _):
        target = (st.n_evals + 1) * config.eval_every
        st = _train_until(config, st, target)
        key, k_eval = jax.random.split(st.key)
        if config.evaluate:
            success = evaluate(config, st, k_eval)
        else:
            success = jnp.float32(jnp.nan)
        st = st.replace(key=key, n_evals=st.n_evals + 1)
        return st, _snapshot(config, st, success)

    return jax.lax.scan(interval, state, None, length=n)


def final_metrics(config: TabularConfig, state: TrainState) -> dict:
    """End-of-run metrics: ``final_env_steps``, ``final_episodes``, ``final_visit_counts``
    ``(n_cells,)``, ``final_coverage``, ``final_entropy`` and the recorded trace
    ``final_trace_pos`` / ``final_trace_phase`` / ``final_trace_goal`` / ``final_trace_reached``.
    """
    del config
    gs = gsp.GoalSpace(state.counts)
    return {
        "final_env_steps": state.env_steps,
        "final_episodes": state.episodes,
        "final_visit_counts": state.counts,
        "final_coverage": gsp.coverage(gs),
        "final_entropy": gsp.entropy(gs),
        "final_trace_pos": state.trace.pos,
        "final_trace_phase": state.trace.phase,
        "final_trace_goal": state.trace.goal,
        "final_trace_reached": state.trace.reached,
    }


def train_tabular(config: TabularConfig, key: jax.Array) -> tuple[TrainState, dict]:
    """The whole run: :func:`init`, :func:`run_evals` over ``config.num_evals`` intervals, then
    :func:`final_metrics` merged into the per-evaluation metrics. Pure; jit/vmap by the caller.
    """
    state = init(config, key)
    state, metrics = run_evals(config, state, config.num_evals)
    return state, {**metrics, **final_metrics(config, state)}
