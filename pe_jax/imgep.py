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
loop over episodes and the Q-sweeps are :func:`pe_jax.loops.masked_while` loops, so
``jax.vmap`` over seeds (and over the float hyper-parameters of the config) never copies the
Q-table per iteration.

Implements :class:`pe_jax.contract.Trainer`: :func:`init`, :func:`run_evals`,
:func:`final_metrics`, and :func:`train`, their composition.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from pe_jax import goal_space as gsp
from pe_jax import her, loops
from pe_jax.agents import tabular_q
from pe_jax.agents.tabular_q import Transitions
from pe_jax.config import check_scalar_leaves
from pe_jax.config_tabular import TabularConfig
from pe_jax.contract import merge_metrics
from pe_jax.post_explore import GO, PAD, next_phase
from pe_jax.rules import decide

__all__ = [
    "Trace",
    "TrainState",
    "evaluate",
    "final_metrics",
    "init",
    "make_task",
    "run_evals",
    "train",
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

    q: jax.Array  # (n_cells, n_cells * states_per_cell, n_actions) float32, Q[g, s, a]
    counts: jax.Array  # (n_cells,) int32 visit counts (goal space = counts > 0)
    env_steps: jax.Array  # () int32, every env step so far
    episodes: jax.Array  # () int32, IMGEP episodes so far (initialisation excluded)
    n_evals: jax.Array  # () int32, evaluations done
    layout: Any  # envs.gridworld.Layout, the run's board
    eval_mask: jax.Array  # (n_cells,) bool, reachable cells except the start
    trans: jax.Array  # (n_states, n_actions) int32 2·s' + terminal (transition_table)
    trace: Trace  # the most recent goal-reaching episode (the latest one until one reaches)
    plan: tabular_q.SweepPlan  # Q-sweeps of the latest episode
    sweep_i: jax.Array  # () int32, sweep iterations of ``plan`` done
    pending: jax.Array  # () bool, ``plan`` not finished yet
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
    """Q-table state index, the task's ``tabular_index``: ``cell · n_dirs + dir`` on the
    gridworlds (``cell`` for absolute actions), with the door bits on MultiRoom."""
    return jnp.asarray(task.tabular_index(env, config.n_dirs), jnp.int32)


def _env_step(config: TabularConfig, task, env, a: jax.Array):
    """One env step with agent action ``a``: native 0..2 or absolute move 0..3, then
    ``n_base_actions + i`` for the task's extra action ``task.extra_actions[i]`` (MultiRoom:
    toggle; native actions only, see :class:`~pe_jax.config_tabular.TabularConfig`)."""
    if config.actions == "absolute":
        return task.step_absolute(env, a)
    extra = tuple(task.extra_actions)
    if extra:
        base = config.n_base_actions
        table = jnp.asarray(extra, jnp.int32)
        a = jnp.where(a >= base, table[jnp.clip(a - base, 0, len(extra) - 1)], a)
    return task.step(env, a)


def _where(pred: jax.Array, a: Any, b: Any) -> Any:
    """Tree-wise ``where(pred, a, b)`` for small pytrees."""
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


def transition_table(config: TabularConfig, layout) -> jax.Array:
    """The env's deterministic dynamics tabulated: ``(n_states, n_actions)`` int32
    ``2 · s' + terminal`` for every Q-table state ``s`` and agent action.

    Built with the task's own ``step`` / ``step_absolute`` from every tabular state of
    ``layout`` (``task.from_tabular_index``: ``(cell, dir)``, and the doors on MultiRoom;
    MiniGrid's truncation is not part of it: the IMGEP ignores it, see
    :class:`~pe_jax.config_tabular.TabularConfig`).
    """
    task = make_task(config.task)
    env0 = task.reset_to(layout)
    n_states = task.n_cells * task.states_per_cell(config.n_dirs)
    st = jnp.arange(n_states, dtype=jnp.int32)

    def one(s, a):
        env = _env_step(config, task, task.from_tabular_index(env0, s, config.n_dirs), a)
        return _state_index(config, task, env) * 2 + env.terminated.astype(jnp.int32)

    acts = jnp.arange(config.n_actions, dtype=jnp.int32)
    per_state = jax.vmap(lambda s: jax.vmap(lambda a: one(s, a))(acts))
    return per_state(st).astype(jnp.int32)


class _RolloutCarry(NamedTuple):
    s: jax.Array  # () int32 Q-table state index
    phase: jax.Array  # () int32 phase of the next step
    go_len: jax.Array  # () int32 go steps taken
    pe_left: jax.Array  # () int32 post-exploration steps left
    counts: jax.Array  # (n_cells,) int32
    t: jax.Array  # () int32 steps taken
    code: jax.Array  # (L_max,) int32 packed steps


def _rollout(
    config: TabularConfig,
    q: jax.Array,
    counts: jax.Array,
    layout,
    trans: jax.Array,
    goal: jax.Array,
    key,
    active: jax.Array | bool = True,
) -> tuple[Transitions, jax.Array, jax.Array]:
    """One episode from the start: go (ε-greedy on ``Q[goal, s]``), then post-exploration.

    The dynamics come from :func:`transition_table` (``trans``). The episode's random numbers
    are drawn up front, ``u ~ U[0, 1)^(L_max, 3)``: column 0 decides ε-exploration, 1 the
    random action (exploratory go step or post-exploration step), 2 breaks greedy ties
    (:func:`pe_jax.agents.tabular_q.eps_greedy_u`).

    The steps run in a :func:`~pe_jax.loops.masked_while` until the episode is over
    (under ``vmap``: until every episode of the batch is over); ``active=False`` takes no step.

    Returns:
      the transitions ``(L_max,)``, the positions after each step ``(L_max, 2)`` and the
      visit counts with the episode's states added (the start state too if
      ``config.count_start``).
    """
    task = make_task(config.task)
    env0 = task.reset_to(layout)
    s0 = _state_index(config, task, env0)
    spc = task.states_per_cell(config.n_dirs)  # the cell of state s is s // spc
    counts = counts.at[s0 // spc].add(jnp.int32(config.count_start))
    goal = jnp.asarray(goal, jnp.int32)
    q_goal = jnp.clip(goal, 0, task.n_cells - 1)
    n_a = config.n_actions
    u = jax.random.uniform(key, (config.rollout_len, 3))
    n_max = config.rollout_len

    def cond(cs, c):
        return (c.phase != PAD) & (c.t < n_max)

    def body(cs, c, on):
        cfg, q, trans, u, goal, q_goal, blocked = cs
        u_t = u[jnp.minimum(c.t, n_max - 1)]
        a_go = tabular_q.eps_greedy_u(
            q[q_goal, c.s], cfg.eps, u_t[0], u_t[1], u_t[2], cfg.tie_break
        )
        a_pe = jnp.minimum((u_t[1] * n_a).astype(jnp.int32), n_a - 1)
        in_go = c.phase == GO
        live = on & (c.phase != PAD)
        a = jnp.where(in_go, a_go, a_pe)
        x = trans[c.s, a]
        s_t, terminal = x >> 1, (x & 1) > 0
        cell = s_t // spc
        reached = in_go & (cell == goal)
        go_len = c.go_len + (in_go & live).astype(jnp.int32)
        counts = c.counts.at[cell].add(live.astype(jnp.int32))
        decision = decide(cfg, gsp.GoalSpace(counts, blocked), goal, go_len)
        phase, pe_left = next_phase(
            c.phase, go_len, c.pe_left, reached, terminal, cfg.go_limit, decision
        )
        s_new = jnp.where(live, s_t, c.s)
        # one packed int32 per step: ((s_t · 8 + a) · 2 + terminal) · 4 + phase
        code = ((s_new * 8 + a) * 2 + terminal.astype(jnp.int32)) * 4 + c.phase
        t_w = jnp.where(live, c.t, n_max)  # out of range: dropped
        return _RolloutCarry(
            s=s_new,
            phase=jnp.where(live, phase, c.phase).astype(jnp.int32),
            go_len=go_len,
            pe_left=jnp.where(live, pe_left, c.pe_left),
            counts=counts,
            t=c.t + live.astype(jnp.int32),
            code=c.code.at[t_w].set(code, mode="drop"),
        )

    c0 = _RolloutCarry(
        s=s0,
        phase=jnp.where(active, GO, PAD).astype(jnp.int32),
        go_len=jnp.int32(0),
        pe_left=jnp.int32(0),
        counts=counts,
        t=jnp.int32(0),
        code=jnp.zeros((n_max,), jnp.int32),
    )
    consts = (config, q, trans, u, goal, q_goal, layout.walls)
    c = loops.masked_while(cond, body, c0, consts)
    # padding steps: the final state, phase PAD
    code = jnp.where(jnp.arange(n_max) < c.t, c.code, c.s * 64)
    phase = code % 4
    terminal_t = (code // 4) % 2 > 0
    a_t = (code // 8) % 8
    s_t = code // 64
    s_tm1 = jnp.concatenate([s0[None], s_t[:-1]])
    cell_t = s_t // spc
    tr = Transitions(
        s_tm1=s_tm1, a_tm1=a_t, s_t=s_t, cell_t=cell_t, terminal_t=terminal_t, phase=phase
    )
    pos = jnp.stack([cell_t % task.width, cell_t // task.width], axis=-1).astype(jnp.int32)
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
    """Start one IMGEP episode (Algorithm 1's loop body up to the update) where ``active``.

    Samples the goal, rolls out go + post-exploration, updates the counts, draws the hindsight
    goals and stores the episode's Q-sweeps as ``state.plan`` (``state.pending``); the sweeps
    themselves run in :func:`_round`. Where ``active`` is false nothing changes.
    """
    task = make_task(config.task)
    key, k_goal, k_roll, k_her = jax.random.split(state.key, 4)
    goal = gsp.GoalSpace(state.counts).sample(k_goal, config.tau)
    tr, pos, counts = _rollout(
        config, state.q, state.counts, state.layout, state.trans, goal, k_roll, active
    )
    in_go = tr.phase == GO
    go_len = jnp.sum(in_go).astype(jnp.int32)
    reached = jnp.any(in_go & (tr.cell_t == goal))
    n_steps = jnp.sum(tr.phase != PAD).astype(jnp.int32)
    idx, valid = her.select_relabel(k_her, tr.phase, config.her_fraction)
    lanes = her.sweep_lanes(tr, goal, go_len, idx, valid, task.n_cells, config.her_unique)
    plan = tabular_q.make_plan(tr, lanes, config.sweep_width)
    goal_xy = jnp.stack([goal % task.width, goal // task.width])
    new_trace = _trace(state.layout, pos, tr.phase, goal_xy, reached)
    keep_trace = state.trace.reached & ~reached
    new = (counts, state.env_steps + n_steps, state.episodes + 1, key, plan, jnp.int32(0), True)
    old = (
        state.counts,
        state.env_steps,
        state.episodes,
        state.key,
        state.plan,
        state.sweep_i,
        state.pending,
    )
    counts, env_steps, episodes, key, plan, sweep_i, pending = _where(active, new, old)
    trace = _where(active & ~keep_trace, new_trace, state.trace)
    return state.replace(
        counts=counts,
        env_steps=env_steps,
        episodes=episodes,
        key=key,
        plan=plan,
        sweep_i=sweep_i,
        pending=pending,
        trace=trace,
    )


def _round(
    config: TabularConfig, state: TrainState, target: jax.Array, active: jax.Array
) -> TrainState:
    """One round: start an episode if none is pending and ``env_steps < target``, then run up
    to ``config.sweep_chunk`` iterations of the pending Q-sweeps.

    A run's sequence of operations (episode, all its sweeps, next episode, ...) does not depend
    on how the sweeps are cut into rounds; under ``vmap`` a seed with a long sweep keeps
    sweeping while the others start new episodes, so no seed waits for the slowest sweep.
    """
    start = active & ~state.pending & (state.env_steps < target)
    state = _episode(config, state, start)
    sweeping = active & state.pending
    q, i = tabular_q.sweep_steps(
        state.q,
        state.plan,
        state.sweep_i,
        state.sweep_i + config.sweep_chunk,
        sweeping,
        config.alpha,
        config.gamma,
    )
    done = i >= tabular_q.plan_iterations(state.plan)
    return state.replace(q=q, sweep_i=i, pending=state.pending & ~done)


def _train_until(config: TabularConfig, state: TrainState, target: jax.Array) -> TrainState:
    """Run episodes while ``env_steps < target`` (the last episode may overshoot), and finish
    the last episode's sweeps."""

    def cond(cs, st):
        return (st.env_steps < cs[1]) | st.pending

    def body(cs, st, active):
        return _round(cs[0], st, cs[1], active)

    return loops.masked_while(cond, body, state, (config, target))


def evaluate(config: TabularConfig, state: TrainState, key: jax.Array) -> jax.Array:
    """Fraction of evaluation cells the greedy policy reaches from the start in ``T`` steps.

    For every cell ``g`` of ``state.eval_mask`` (reachable, start excluded) the greedy policy
    on ``Q[g]`` (ties per ``config.tie_break``) runs ``go_limit`` steps; success if it
    enters ``g`` before or at the step that ends the episode at a terminal tile.
    """
    task = make_task(config.task)
    env0 = task.reset_to(state.layout)
    q, trans = state.q, state.trans
    n = task.n_cells
    goals = jnp.arange(n, dtype=jnp.int32)
    u = jax.random.uniform(key, (config.go_limit, n))
    greedy = jax.vmap(lambda row, u_g: tabular_q.greedy_u(row, u_g, config.tie_break))
    spc = task.states_per_cell(config.n_dirs)

    def step(c, u_t):
        s, done, hit = c  # (n,) each
        a = greedy(q[goals, s], u_t)
        x = trans[s, a]
        s2, term = x >> 1, (x & 1) > 0
        now = ~done & (s2 // spc == goals)
        return (s2, done | now | term, hit | now), None

    s0 = jnp.broadcast_to(_state_index(config, task, env0), (n,))
    c0 = (s0, jnp.zeros((n,), bool), jnp.zeros((n,), bool))
    (_, _, hits), _ = jax.lax.scan(step, c0, u)
    m = state.eval_mask
    return jnp.sum(hits & m) / jnp.maximum(jnp.sum(m), 1)


def _as_arrays(config: TabularConfig) -> TabularConfig:
    """The config with every leaf a JAX array (loops take it as an explicit operand)."""
    return jax.tree.map(jnp.asarray, config)


def init(config: TabularConfig, key: jax.Array) -> TrainState:
    """Build the board, the zero Q-table and the goal space (one random episode of ``T``
    steps, counted in the budget)."""
    check_scalar_leaves(config)
    config = _as_arrays(config)
    task = make_task(config.task)
    layout = initial_layout(config)
    key, k_init = jax.random.split(key)
    counts = jnp.zeros((task.n_cells,), jnp.int32)
    rand_cfg = config.replace(eps=jnp.float32(1.0), post_explore=jnp.float32(0.0))
    trans = transition_table(config, layout)
    tr, pos, counts = _rollout(
        rand_cfg, jnp.zeros((1, 1, config.n_actions)), counts, layout, trans, jnp.int32(-1), k_init
    )
    start = _cell(task, jnp.asarray(layout.start_pos))
    reach = task.reachable(layout).reshape(-1)
    eval_mask = reach & (jnp.arange(task.n_cells) != start)
    n_states = task.n_cells * task.states_per_cell(config.n_dirs)
    return TrainState(
        q=tabular_q.init(n_states, task.n_cells, config.n_actions),
        counts=counts,
        env_steps=jnp.sum(tr.phase != PAD).astype(jnp.int32),
        episodes=jnp.int32(0),
        n_evals=jnp.int32(0),
        layout=layout,
        eval_mask=eval_mask,
        trans=trans,
        trace=_trace(layout, pos, tr.phase, jnp.full((2,), -1, jnp.int32), False),
        plan=_empty_plan(config, tr),
        sweep_i=jnp.int32(0),
        pending=jnp.bool_(False),
        key=key,
    )


def _empty_plan(config: TabularConfig, tr: Transitions) -> tabular_q.SweepPlan:
    """A plan with no work, of the shapes the episodes produce."""
    j = config.rollout_len + 1
    lanes = tabular_q.SweepLanes(
        goal=jnp.zeros((j,), jnp.int32),
        t_end=jnp.zeros((j,), jnp.int32),
        repeats=jnp.zeros((j,), jnp.int32),
    )
    return tabular_q.make_plan(tr, lanes, config.sweep_width)


def _snapshot(config: TabularConfig, state: TrainState, success: jax.Array) -> dict:
    gs = gsp.GoalSpace(state.counts)
    return {
        "env_steps": state.env_steps,
        "episodes": state.episodes,
        "success": jnp.asarray(success, jnp.float32),
        "coverage": gs.coverage(),
        "entropy": gs.entropy(),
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
    """End-of-run metrics, named as in :func:`run_evals`: ``env_steps``, ``episodes``,
    ``visit_counts`` ``(n_cells,)``, ``coverage``, ``entropy`` and the recorded trace
    ``trace_pos`` / ``trace_phase`` / ``trace_goal`` / ``trace_reached`` (stored as
    ``final_<name>`` beside the per-evaluation ones, :func:`pe_jax.contract.merge_metrics`).
    """
    del config
    gs = gsp.GoalSpace(state.counts)
    return {
        "env_steps": state.env_steps,
        "episodes": state.episodes,
        "visit_counts": state.counts,
        "coverage": gs.coverage(),
        "entropy": gs.entropy(),
        "trace_pos": state.trace.pos,
        "trace_phase": state.trace.phase,
        "trace_goal": state.trace.goal,
        "trace_reached": state.trace.reached,
    }


def train(config: TabularConfig, key: jax.Array) -> tuple[TrainState, dict]:
    """The whole run: :func:`init`, :func:`run_evals` over ``config.num_evals`` intervals, then
    :func:`final_metrics` merged in (``final_env_steps``, ``final_visit_counts``, ...). Pure;
    jit/vmap by the caller.
    """
    state = init(config, key)
    state, metrics = run_evals(config, state, config.num_evals)
    return state, merge_metrics(metrics, final_metrics(config, state))
