"""The IMGEP loop of the paper's Algorithm 1 with DDPG + HER, jit-compiled end to end.

Outline (Algorithm 1 line -> function):

    Initialise G, n (one random episode)       first _cycle -> _rollout(random_policy=True)
    while budget left:                         run_evals -> _interval (while_loop of cycles)
      g ~ p(g)                                 _cycle -> BinnedGoalSpace.sample
      s = Env.reset(); go until g reached      _rollout (go phase: actor + exploration noise;
        (go_phase="full_episode": T steps)                 the phase masks of go_phase)
      post-explore n_pe random steps if
        g was reached                          _rollout (phase mask, same while loop)
      update G, n                              _add_episodes -> BinnedGoalSpace.add
      store T (+ T_r) in M                     _cycle -> replay.store
      sample a batch, relabel ('future'),      _cycle -> replay.batch_sampler,
        update the agent                                  agents.ddpg.update (n_batches),
                                                          agents.ddpg.soft_update_targets
    every eval_every steps: evaluate           _evaluate (deterministic actor, inside jit)

A cycle collects ``n_rollouts_per_cycle`` episodes in parallel, stores them, updates the
normalisers (from ``slot_len`` relabelled transitions of the new episodes, as the reference),
takes ``n_batches`` gradient steps and one soft target update (the reference's cycle). With
``config.imgep = False`` the same loop is plain DDPG + HER on the task's own goals with
full-length episodes (the reference algorithm).

Only real steps are computed: a rollout stops once its episode is over (goal-directed
episodes are often much shorter than their ``slot_len`` slot) and an
``eval_success="any"`` evaluation episode once it has succeeded. This is the computation of
the fixed-length reference scans (``early_stop=False``, a static config field) with the
discarded steps left out: bitwise the same results where XLA compiles the task's step to the
same floats in both loop structures (the pure-JAX toy task of the tests; PointUMaze, measured). The
FetchReach MJX step is rounded differently (~1 ulp) inside a ``while_loop`` than inside the
reference's ``scan``, as it already is at another ``vmap`` width, and the trajectories then
drift apart: there runs agree in distribution, not bitwise.

Implements :class:`pe_jax.contract.Trainer`: ``init``, ``run_evals``, ``final_metrics`` and
``train = init + run_evals(num_evals) + final_metrics``.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

import envs
from pe_jax import goal_bins, replay, rules
from pe_jax.agents import ddpg
from pe_jax.config import check_scalar_leaves
from pe_jax.config_deep import DeepConfig
from pe_jax.contract import merge_metrics

# --- task access ------------------------------------------------------------------------


@functools.cache
def _task(name: str, options: tuple = ()):
    """The task ``envs.make(name, **dict(options))``, built once per process."""
    import envs

    with jax.ensure_compile_time_eval():  # task constants stay concrete if built under a trace
        return envs.make(name, **dict(options))


class _Static(NamedTuple):
    """Task facts and networks, derived from the config at trace time."""

    task: Any
    spec: ddpg.DDPGSpec
    box: ddpg.ActionBox
    goal_low: jax.Array
    goal_high: jax.Array
    n_bins_total: int


def _static(config: DeepConfig) -> _Static:
    task = _task(config.task, config.task_options)
    spec = ddpg.make_spec(
        config.hidden,
        int(task.observation_size),
        int(task.goal_dim),
        int(task.action_size),
        config.clip_obs,
        config.clip_range,
        config.norm_eps,
    )
    return _Static(
        task=task,
        spec=spec,
        box=ddpg.action_box(task.action_low, task.action_high),
        goal_low=jnp.asarray(task.goal_low, jnp.float32),
        goal_high=jnp.asarray(task.goal_high, jnp.float32),
        n_bins_total=goal_bins.n_total_bins(int(task.goal_dim), config.n_bins),
    )


def _space(config: DeepConfig, st: _Static, counts: jax.Array) -> goal_bins.BinnedGoalSpace:
    """The binned goal space of ``counts`` over the task's goal box."""
    return goal_bins.BinnedGoalSpace(counts, st.goal_low, st.goal_high, config.n_bins)


# --- state ------------------------------------------------------------------------------


@struct.dataclass
class TrainState:
    """Everything the loop carries between evaluations (one run, one seed)."""

    agent: ddpg.DDPGState
    buffer: replay.ReplayBuffer | replay.FlatBuffer  # see DeepConfig.replay
    counts: jax.Array  # (n_bins ** goal_dim,) int32 visits per bin
    env_steps: jax.Array  # () int32, every step taken so far
    n_evals: jax.Array  # () int32, evaluations done
    nonfinite: jax.Array  # () bool, sticky: a NaN/inf appeared in params or losses
    key: jax.Array  # PRNG key
    blocks: jax.Array  # () int32, learning blocks done (n_batches gradient steps each)


class _StepCarry(NamedTuple):
    env_state: Any  # brax State of one episode
    reached: jax.Array  # () bool, goal reached during the go phase
    pe_steps: jax.Array  # () int32, post-exploration steps taken
    pe_len: jax.Array  # () int32, post-exploration steps to take (n_pe, or the rule's)
    alive: jax.Array  # () bool, episode not over
    key: jax.Array


class _RolloutCarry(NamedTuple):
    """Carry of the early-stopping rollout: the step carry and the slot being written."""

    step: _StepCarry
    t: jax.Array  # () int32, steps taken (= valid steps so far)
    obs: jax.Array  # (slot_len + 1, obs_dim) float32, rows t > steps taken are 0
    ag: jax.Array  # (slot_len + 1, goal_dim) float32, idem
    actions: jax.Array  # (slot_len, action_dim) float32, idem


class _StepOut(NamedTuple):
    obs: jax.Array  # (obs_dim,) observation before the step
    ag: jax.Array  # (goal_dim,) achieved goal before the step
    action: jax.Array  # (action_dim,)
    valid: jax.Array  # () bool, the step belongs to the episode
    obs_next: jax.Array  # (obs_dim,)
    ag_next: jax.Array  # (goal_dim,)


# --- one episode ------------------------------------------------------------------------


def _rollout(
    config: DeepConfig,
    st: _Static,
    agent: ddpg.DDPGState,
    key: jax.Array,
    goal: jax.Array,
    random_policy: jax.Array,
    active: jax.Array,
    counts: jax.Array | None = None,
) -> replay.Episodes:
    """One episode in a fixed-length slot of ``slot_len`` steps, with a valid-prefix mask.

    Phases (masks, never Python branches):
      go   ``alive & ~reached & t < go_limit`` (imgep with ``go_phase="until_reached"``;
           plain, or ``go_phase="full_episode"``: ``alive & t < go_limit``):
           exploration action of the actor (uniform random for the initial episode);
      pe   ``alive & reached & pe_steps < pe_len & post_explore`` (with
           ``go_phase="full_episode"`` also ``t >= go_limit``: after the whole roll-out):
           uniform random action;
           ``pe_len = n_pe`` (``pe_rule="fixed"``) or, for the other rules, decided when the
           goal is reached by :func:`pe_jax.rules.decide` from ``counts`` (the bin
           counts before the episode) and the achieved goal (0 when the rule says no).
    ``reached`` turns on when a go step ends within the success threshold of ``goal`` (imgep
    only); ``alive`` starts as ``active`` and turns off after the first step that is in
    neither phase or that terminates the task. ``random_policy`` (traced bool): the
    goal-space initialisation episode (uniform random go actions, never reaches, labelled
    with its last achieved goal).

    The valid steps form a prefix, so the rollout is a ``while_loop`` that stops before the
    first step in neither phase (at most ``slot_len`` steps); each step splits its key and
    writes its row into the preallocated slot (``obs[t + 1]``, ``ag[t + 1]``,
    ``actions[t]``; ``obs[0]``, ``ag[0]`` the start state), so the valid prefix is the
    reference scan's (bit for bit where the task's step compiles to the same floats in
    both loops, see the module docstring); rows past ``length`` stay zero (the scan filled them with
    discarded steps). Nothing reads them: bins count states ``t <= length`` only, replay and
    'future' indices stay within ``[0, length]`` and the normaliser sees replayed
    transitions only. Under ``vmap`` the loop runs until the longest episode of the batch
    ends, the finished lanes frozen.

    With ``config.imgep = False`` the goal is the task's own desired goal from ``reset``.
    """
    task = st.task
    k_reset, k_steps = jax.random.split(key)
    s0 = task.reset(k_reset)
    if not config.imgep:
        goal = s0.info["desired_goal"].astype(jnp.float32)
    stop_at_goal = config.imgep
    full_go = config.go_phase == "full_episode"  # the go phase runs on after the goal
    pe_on = config.post_explore > 0.5
    rule_decides = stop_at_goal and config.pe_rule != "fixed"

    def phases(c: _StepCarry, t: jax.Array) -> tuple[jax.Array, jax.Array]:
        # (go, pe) of the step at t, before ``alive``
        if full_go:
            go = t < config.go_limit
            pe = c.reached & (c.pe_steps < c.pe_len) & pe_on & (t >= config.go_limit)
        else:
            go = ~c.reached & (t < config.go_limit)
            pe = c.reached & (c.pe_steps < c.pe_len) & pe_on
        return go, pe

    def step(c: _StepCarry, t: jax.Array, masked: bool = False):
        # masked (the early-stopping loop): only valid steps are simulated (envs.step_where)
        k, k_act, k_rand = jax.random.split(c.key, 3)
        obs = c.env_state.obs
        ag = c.env_state.info["achieved_goal"]
        go, pe = phases(c, t)
        go, pe = c.alive & go, c.alive & pe
        a_rand = jax.random.uniform(
            k_rand, (st.spec.action_dim,), minval=st.box.low, maxval=st.box.high
        )
        pi = ddpg.act_deterministic(st.spec, agent, obs, goal, st.box)
        a_go = ddpg.explore_action(k_act, pi, st.box, config.noise_eps, config.random_eps)
        a = jnp.where(pe | random_policy, a_rand, a_go)
        valid = go | pe
        nxt = envs.step_where(task, c.env_state, a, valid) if masked else task.step(c.env_state, a)
        ag_next = nxt.info["achieved_goal"]
        if stop_at_goal:
            reached = c.reached | (go & ~random_policy & task.success(ag_next, goal))
        else:
            reached = c.reached
        pe_len = c.pe_len
        if rule_decides:
            d = rules.decide(config, _space(config, st, counts), ag_next, t + 1)
            pe_len = jnp.where(reached & ~c.reached, jnp.where(d.do_pe, d.n_pe, 0), pe_len)
        alive = valid & ~nxt.info["terminated"]
        out = _StepOut(obs, ag, a, valid, nxt.obs, ag_next)
        return _StepCarry(nxt, reached, c.pe_steps + pe.astype(jnp.int32), pe_len, alive, k), out

    carry0 = _StepCarry(
        env_state=s0,
        reached=jnp.zeros((), bool),
        pe_steps=jnp.zeros((), jnp.int32),
        pe_len=jnp.full((), config.n_pe, jnp.int32),
        alive=jnp.asarray(active, bool),
        key=k_steps,
    )
    if not config.early_stop:  # reference: every slot step computed, the tail discarded
        _, out = jax.lax.scan(step, carry0, jnp.arange(config.slot_len))
        length = jnp.sum(out.valid).astype(jnp.int32)
        # RA: the random episode is labelled with its last achieved goal
        goal = jnp.where(random_policy, out.ag_next[jnp.maximum(length - 1, 0)], goal)
        return replay.Episodes(
            obs=jnp.concatenate([out.obs, out.obs_next[-1:]], 0).astype(jnp.float32),
            ag=jnp.concatenate([out.ag, out.ag_next[-1:]], 0).astype(jnp.float32),
            g=goal.astype(jnp.float32),
            actions=out.action.astype(jnp.float32),
            length=length,
        )

    def valid_next(c: _StepCarry, t: jax.Array) -> jax.Array:
        # the step at t is in the go or pe phase (the ``valid`` of ``step``)
        go, pe = phases(c, t)
        return c.alive & (t < config.slot_len) & (go | pe)

    def body(c: _RolloutCarry) -> _RolloutCarry:
        step_c, out = step(c.step, c.t, masked=True)
        return _RolloutCarry(
            step=step_c,
            t=c.t + 1,
            obs=c.obs.at[c.t + 1].set(out.obs_next.astype(jnp.float32)),
            ag=c.ag.at[c.t + 1].set(out.ag_next.astype(jnp.float32)),
            actions=c.actions.at[c.t].set(out.action.astype(jnp.float32)),
        )

    T = config.slot_len
    spec = st.spec
    c0 = _RolloutCarry(
        step=carry0,
        t=jnp.zeros((), jnp.int32),
        obs=jnp.zeros((T + 1, spec.obs_dim), jnp.float32).at[0].set(s0.obs),
        ag=jnp.zeros((T + 1, spec.goal_dim), jnp.float32).at[0].set(s0.info["achieved_goal"]),
        actions=jnp.zeros((T, spec.action_dim), jnp.float32),
    )
    c = jax.lax.while_loop(lambda c: valid_next(c.step, c.t), body, c0)
    length = c.t  # the steps taken are the valid prefix
    # RA: the random episode is labelled with its last achieved goal (ag[L] = ag_next[L - 1])
    goal = jnp.where(random_policy, c.ag[length], goal)
    return replay.Episodes(
        obs=c.obs, ag=c.ag, g=goal.astype(jnp.float32), actions=c.actions, length=length
    )


def _add_episodes(
    config: DeepConfig, st: _Static, state: TrainState, eps: replay.Episodes, key: jax.Array
) -> TrainState:
    """Count visited states in their bins, store the episodes, update the normalisers.

    The normalisers see ``slot_len`` 'future'-relabelled transitions drawn from the new
    episodes (the reference's ``_update_normalizer``): observations and relabelled goals.
    """
    states_valid = (jnp.arange(config.slot_len + 1)[None, :] <= eps.length[:, None]) & (
        eps.length[:, None] > 0
    )
    counts = _space(config, st, state.counts).add(eps.ag, states_valid).counts
    buffer = replay.store(state.buffer, eps)
    tr = replay.sample_her_transitions(key, eps, config.slot_len, config.future_p, st.task.success)
    agent = ddpg.update_normalisers(st.spec, state.agent, tr.obs, tr.g)
    return state.replace(
        agent=agent,
        buffer=buffer,
        counts=counts,
        env_steps=state.env_steps + jnp.sum(eps.length).astype(jnp.int32),
    )


# --- one cycle --------------------------------------------------------------------------


class _IntervalCarry(NamedTuple):
    state: TrainState
    actor_loss_sum: jax.Array  # () float32
    critic_loss_sum: jax.Array  # () float32
    n_updates: jax.Array  # () int32


def _learn(
    config: DeepConfig,
    st: _Static,
    agent: ddpg.DDPGState,
    buffer: replay.ReplayBuffer | replay.FlatBuffer,
    key: jax.Array,
) -> tuple[ddpg.DDPGState, jax.Array, jax.Array]:
    """``n_batches`` gradient steps on relabelled batches from ``buffer``, then one soft
    target update (the reference's cycle). Returns ``(agent, actor_losses, critic_losses)``,
    the losses of shape ``(n_batches,)``."""

    draw = replay.batch_sampler(buffer, config.batch_size, config.future_p, st.task.success)

    def learn(agent: ddpg.DDPGState, k: jax.Array):
        tr = draw(k)
        batch = ddpg.make_batch(st.spec, agent, tr)
        agent, l_a, l_c = ddpg.update(
            st.spec,
            agent,
            batch,
            gamma=config.gamma,
            action_l2=config.action_l2,
            lr_actor=config.lr_actor,
            lr_critic=config.lr_critic,
            box=st.box,
        )
        return agent, (l_a, l_c)

    agent, (l_a, l_c) = jax.lax.scan(learn, agent, jax.random.split(key, config.n_batches))
    return ddpg.soft_update_targets(agent, config.polyak), l_a, l_c


def _cycle(config: DeepConfig, st: _Static, c: _IntervalCarry) -> _IntervalCarry:
    """Collect ``n_rollouts_per_cycle`` episodes, learn ``n_batches`` steps, soft update.

    With ``imgep``, the first cycle (``env_steps == 0``) collects the goal-space
    initialisation episode instead (uniform random policy, ``go_limit`` steps; the other
    slots of that cycle stay empty), so the task's step appears once in the training program.
    """
    state = c.state
    key, k_goal, k_roll, k_norm, k_learn = jax.random.split(state.key, 5)
    n = config.n_rollouts_per_cycle
    if config.imgep:
        space = _space(config, st, state.counts)
        goals = jax.vmap(lambda k: space.sample(k, config.tau))(jax.random.split(k_goal, n))
    else:
        goals = jnp.zeros((n, st.spec.goal_dim), jnp.float32)  # replaced by the task's goals
    idx = jnp.arange(n)
    if config.imgep:
        # The first cycle is the goal-space initialisation: one random-policy episode only.
        first = state.env_steps == 0
        random_ep = first & (idx == 0)
        active = ~first | (idx == 0)
    else:
        random_ep = jnp.zeros((n,), bool)
        active = jnp.ones((n,), bool)
    eps = jax.vmap(
        lambda k, g, r, a: _rollout(config, st, state.agent, k, g, r, a, counts=state.counts)
    )(jax.random.split(k_roll, n), goals, random_ep, active)
    state = _add_episodes(config, st, state.replace(key=key), eps, k_norm)
    if config.updates_per_step is None:  # the reference: one learning block per cycle
        agent, l_a, l_c = _learn(config, st, state.agent, state.buffer, k_learn)
        l_a, l_c, n_blocks = jnp.sum(l_a), jnp.sum(l_c), jnp.ones((), jnp.int32)
    else:
        agent, l_a, l_c, n_blocks = _paced_learn(config, st, state, k_learn)
    finite = ddpg.params_finite(agent) & jnp.isfinite(l_a) & jnp.isfinite(l_c)
    state = state.replace(
        agent=agent, nonfinite=state.nonfinite | ~finite, blocks=state.blocks + n_blocks
    )
    return _IntervalCarry(
        state=state,
        actor_loss_sum=c.actor_loss_sum + l_a,
        critic_loss_sum=c.critic_loss_sum + l_c,
        n_updates=c.n_updates + n_blocks * config.n_batches,
    )


def _paced_learn(
    config: DeepConfig, st: _Static, state: TrainState, key: jax.Array
) -> tuple[ddpg.DDPGState, jax.Array, jax.Array, jax.Array]:
    """The learning blocks owed after a cycle with ``updates_per_step = r``:
    ``k = max(0, floor(r * env_steps / n_batches) - blocks)`` blocks of :func:`_learn` (a
    ``fori_loop`` with a traced trip count; the key of block ``i`` is ``fold_in(key, i)``).

    Returns ``(agent, actor loss sum, critic loss sum, k)``.
    """
    owed = jnp.floor(
        jnp.float32(config.updates_per_step) * state.env_steps.astype(jnp.float32)
        / config.n_batches
    ).astype(jnp.int32)  # fmt: skip
    k = jnp.maximum(owed - state.blocks, 0)

    def block(i, carry):
        agent, sa, sc = carry
        agent, l_a, l_c = _learn(config, st, agent, state.buffer, jax.random.fold_in(key, i))
        return agent, sa + jnp.sum(l_a), sc + jnp.sum(l_c)

    zero = jnp.zeros((), jnp.float32)
    agent, sa, sc = jax.lax.fori_loop(0, k, block, (state.agent, zero, zero))
    return agent, sa, sc, k


# --- evaluation -------------------------------------------------------------------------


class _EvalCarry(NamedTuple):
    env_state: Any  # brax State of one evaluation episode
    t: jax.Array  # () int32, steps taken
    hit: jax.Array  # () bool, the goal was reached at some step


def _eval_episode(
    config: DeepConfig,
    st: _Static,
    agent: ddpg.DDPGState,
    key: jax.Array,
    goal: jax.Array,
    own_goal: jax.Array,
) -> jax.Array:
    """Deterministic actor for ``go_limit`` steps toward ``goal`` (or, where ``own_goal``,
    the task's own desired goal from ``reset``).

    Success: within the threshold at the last step (``eval_success="last"``) or at any step
    (``"any"``). With ``"any"`` the episode is a ``while_loop`` that stops at the first hit
    (the later steps cannot change the result; under ``vmap`` the batch runs until every
    episode has succeeded or ``go_limit`` steps are taken); ``"last"`` needs every step.
    """
    s0 = st.task.reset(key)
    g = jnp.where(own_goal, s0.info["desired_goal"].astype(jnp.float32), goal)

    def step(s, live=None):
        a = ddpg.act_deterministic(st.spec, agent, s.obs, g, st.box)
        nxt = st.task.step(s, a) if live is None else envs.step_where(st.task, s, a, live)
        return nxt, st.task.success(nxt.info["achieved_goal"], g)

    if config.eval_success == "any" and config.early_stop:

        def body(c: _EvalCarry) -> _EvalCarry:
            # only the episodes still running are simulated (envs.step_where)
            nxt, hit = step(c.env_state, ~c.hit & (c.t < config.go_limit))
            return _EvalCarry(nxt, c.t + 1, c.hit | hit)

        c0 = _EvalCarry(s0, jnp.zeros((), jnp.int32), jnp.zeros((), bool))
        c = jax.lax.while_loop(lambda c: ~c.hit & (c.t < config.go_limit), body, c0)
        return c.hit
    _, hits = jax.lax.scan(step, s0, None, length=config.go_limit)
    return hits[-1] if config.eval_success == "last" else jnp.any(hits)


def _evaluate(
    config: DeepConfig, st: _Static, agent: ddpg.DDPGState, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """``(success on eval_goals, task_success on n_test_rollouts own-goal episodes)``.

    Both sets run as one batch of episodes (one copy of the task's step in the program).
    """
    n_task = config.n_test_rollouts
    gd = st.spec.goal_dim
    if config.eval_goal_set:
        goal_set = jnp.asarray(st.task.eval_goals, jnp.float32).reshape(-1, gd)
    else:
        goal_set = jnp.zeros((0, gd), jnp.float32)
    n_set = goal_set.shape[0]
    goals = jnp.concatenate([goal_set, jnp.zeros((n_task, gd), jnp.float32)], 0)
    own = jnp.arange(n_set + n_task) >= n_set
    keys = jax.random.split(key, n_set + n_task)
    hits = jax.vmap(lambda k, g, o: _eval_episode(config, st, agent, k, g, o))(keys, goals, own)
    hits = hits.astype(jnp.float32)
    success = jnp.mean(hits[:n_set]) if n_set else jnp.full((), jnp.nan, jnp.float32)
    return success, jnp.mean(hits[n_set:])


# --- public interface -------------------------------------------------------------------


def _init_buffer(config: DeepConfig, st: _Static) -> replay.ReplayBuffer | replay.FlatBuffer:
    """The empty replay of ``config.replay``'s layout."""
    dims = (st.spec.obs_dim, st.spec.goal_dim, st.spec.action_dim)
    if config.replay == "transitions":
        return replay.init_flat_buffer(config.buffer_transitions, *dims)
    return replay.init_buffer(config.buffer_episodes, config.slot_len, *dims)


def init(config: DeepConfig, key: jax.Array) -> TrainState:
    """Fresh agent, empty buffer and counts (the goal-space initialisation episode is the
    first cycle's, see :func:`_cycle`)."""
    check_scalar_leaves(config)
    st = _static(config)
    k_agent, key = jax.random.split(key)
    state = TrainState(
        agent=ddpg.init(st.spec, k_agent),
        buffer=_init_buffer(config, st),
        counts=jnp.zeros((st.n_bins_total,), jnp.int32),
        env_steps=jnp.zeros((), jnp.int32),
        n_evals=jnp.zeros((), jnp.int32),
        nonfinite=jnp.zeros((), bool),
        key=key,
        blocks=jnp.zeros((), jnp.int32),
    )
    return state


def _interval(config: DeepConfig, st: _Static, state: TrainState) -> tuple[TrainState, dict]:
    """Train (whole cycles) until ``env_steps >= (n_evals + 1) eval_every``, then evaluate."""
    target = (state.n_evals + 1) * config.eval_every
    c0 = _IntervalCarry(
        state=state,
        actor_loss_sum=jnp.zeros((), jnp.float32),
        critic_loss_sum=jnp.zeros((), jnp.float32),
        n_updates=jnp.zeros((), jnp.int32),
    )
    c = jax.lax.while_loop(
        lambda c: c.state.env_steps < target, lambda c: _cycle(config, st, c), c0
    )
    state = c.state
    key, k_eval = jax.random.split(state.key)
    success, task_success = _evaluate(config, st, state.agent, k_eval)
    n_upd = jnp.maximum(c.n_updates, 1).astype(jnp.float32)
    metrics = {
        "env_steps": state.env_steps,
        "success": success,
        "task_success": task_success,
        "coverage": _space(config, st, state.counts).coverage(),
        "entropy": _space(config, st, state.counts).entropy(),
        "actor_loss": c.actor_loss_sum / n_upd,
        "critic_loss": c.critic_loss_sum / n_upd,
        "grad_steps": state.blocks * config.n_batches,
        "replay_transitions": replay.held(state.buffer),
        "nonfinite": state.nonfinite,
    }
    return state.replace(key=key, n_evals=state.n_evals + 1), metrics


def run_evals(config: DeepConfig, state: TrainState, n: int) -> tuple[TrainState, dict]:
    """Run ``n`` (static) evaluation intervals; metrics stacked over a leading axis ``n``.

    Per-interval metrics: ``env_steps`` (steps taken so far), ``success`` (fraction of the
    task's ``eval_goals`` reached; NaN if ``eval_goal_set`` is off), ``task_success`` (the
    task's own goals), ``coverage`` (visited bins), ``entropy`` (paper Eq. 5 over the bins),
    ``actor_loss`` / ``critic_loss`` (means over the interval's gradient steps),
    ``grad_steps`` (gradient steps taken so far; see ``updates_per_step``),
    ``replay_transitions`` (valid transitions the replay holds: below ``env_steps`` once
    the replay overwrites; with ``replay="slots"`` short episodes in ``slot_len`` slots
    cause that long before ``buffer_size`` transitions) and ``nonfinite`` (a NaN/inf has appeared in
    parameters or losses).
    """
    st = _static(config)
    return jax.lax.scan(lambda s, _: _interval(config, st, s), state, None, length=n)


def final_metrics(config: DeepConfig, state: TrainState) -> dict:
    """``{"visit_counts": (n_bins,) * goal_dim int32}``: visits per bin at the end."""
    d = int(_task(config.task, config.task_options).goal_dim)
    return {"visit_counts": state.counts.reshape((config.n_bins,) * d)}


def train(config: DeepConfig, key: jax.Array) -> tuple[TrainState, dict]:
    """The whole loop: ``init``, ``config.num_evals`` intervals, final metrics merged in.

    Pure and jit-able; ``jax.jit(jax.vmap(train, in_axes=(None, 0)))`` runs seeds.
    """
    state = init(config, key)
    state, metrics = run_evals(config, state, config.num_evals)
    return state, merge_metrics(metrics, final_metrics(config, state))
