"""Config of the deep-RL agent: DDPG + HER ('future') inside the IMGEP loop (replication §3).

``pe_jax.config("FetchReach-v4", **overrides)`` builds a :class:`DeepConfig` through
:meth:`DeepConfig.for_task`. Shapes, loop lengths and switches that change the program are
static (pytree aux data); float hyper-parameters are array leaves, so seeds and
hyper-parameters vmap together, and post-exploration on/off (``post_explore``, a leaf) is the
same compiled program.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from flax import struct

from pe_jax.fields import (
    Bool,
    Bounds,
    Choice,
    Int,
    Real,
    check_budget,
    check_int,
    is_concrete,
    leaf,
    static,
    validate,
)
from pe_jax.rules import RULE_NAMES

EVAL_SUCCESS = ("last", "any")
GO_PHASES = ("until_reached", "full_episode")
REPLAYS = ("slots", "transitions")  # see pe_jax.replay

# Paper Table 5 plus the protocol's RAs (go limit, budgets, evaluation success rule).
_TASK_DEFAULTS: dict[str, dict[str, Any]] = {
    "FetchReach-v4": dict(
        tau=0.0,
        random_eps=0.01,
        noise_eps=0.01,
        n_pe=30,
        n_bins=20,
        batch_size=16,
        go_limit=50,
        total_steps=50_000,
        eval_every=1_000,
        eval_success="last",
    ),
    "PointUMaze-v1": dict(
        tau=0.01,
        random_eps=0.1,
        noise_eps=0.1,
        n_pe=50,
        n_bins=100,
        batch_size=2,
        go_limit=100,
        total_steps=500_000,
        eval_every=10_000,
        eval_success="any",
    ),
}
# beyond the paper: the other point mazes with PointUMaze's Table 5 values; n_bins, go_limit
# and the budget scaled from the U maze's (see the fields n_bins, go_limit, total_steps)
_MAZE_SCALED = {
    "Point4Rooms-v1": dict(n_bins=233, go_limit=200, total_steps=3_000_000, eval_every=60_000),
    "PointLongCorridor-v1": dict(
        n_bins=233, go_limit=300, total_steps=1_500_000, eval_every=30_000
    ),
}
for _name, _scaled in _MAZE_SCALED.items():
    _TASK_DEFAULTS[_name] = {**_TASK_DEFAULTS["PointUMaze-v1"], **_scaled}


@struct.dataclass
class DeepConfig:
    """DDPG + HER ('future') with goal exploration and post-exploration.

    Static fields (set shapes or loop lengths; changing one recompiles):
      task: task id (``"FetchReach-v4"``, ``"PointUMaze-v1"``, ``"Point4Rooms-v1"``,
        ``"PointLongCorridor-v1"``, or any registered continuous task with the
        :mod:`envs.base` contract).
      total_steps: budget of environment steps; every step counts (go, post-exploration,
        goal-space initialisation episode). RA: FetchReach 50k, PointUMaze 500k (every 10k).
        Point4Rooms 3M (every 60k) and PointLongCorridor 1.5M (every 30k), beyond the paper:
        the U maze's 500k per 7 free cells scaled to their 40 and 19 free cells (2.86M,
        1.36M), rounded up to 50 evaluations as the U maze's.
      eval_every: evaluation interval in environment steps; training runs whole cycles until
        ``env_steps >= (i + 1) * eval_every``, then evaluates (RA: a cycle is never split, so
        an evaluation point can be passed by less than one cycle; ``env_steps`` records the
        actual count).
      go_limit: go time limit ``T`` (RA: 50 FetchReach, 100 PointUMaze). With ``imgep=False``
        it is the episode length (every episode runs ``go_limit`` steps, as the reference).
        Point4Rooms 200, PointLongCorridor 300 (beyond the paper): the travel distance sets
        it, the U maze's 100 steps for the 6 cells (24 units) of the shortest path from the
        start to its farthest free cell, scaled to their farthest cells, 12 and 18 cells away
        (the evaluation goals fill every free cell, so the farthest one must be reachable).
      n_pe: post-exploration steps after the goal is reached (paper Table 5).
      n_bins: bins per goal dimension over the task's goal box (paper Table 5: 20 FetchReach,
        100 PointUMaze, bins 0.12 wide over its 12 × 12 box). Point4Rooms and
        PointLongCorridor 233 (beyond the paper): the U maze's bin width over their 28-unit x
        extent (28/233 = 0.1202; 28/0.12 is no integer); Point4Rooms' box is square, so its
        bins are 0.1202 in y too, PointLongCorridor's y extent of 16 gets bins of 0.069 (one
        ``n_bins`` for both dimensions).
      batch_size: transitions per gradient step (paper Table 5, RA: taken literally; the
        reference default, used by the benchmark, is 256).
      replay_k: 'future' relabelling ratio, relabel probability ``1 - 1/(1 + k)``.
      hidden: hidden layer sizes of actor and critic (reference: 3 x 256 ReLU).
      n_rollouts_per_cycle: episodes collected per cycle, in parallel (reference: 2).
      n_batches: gradient steps per cycle (reference: 40).
      updates_per_step: ``None`` (default, the reference): every cycle ends with one learning
        block (``n_batches`` gradient steps and one soft target update). A number ``r > 0``
        paces the blocks by environment steps instead (beyond the paper): after a cycle the
        agent runs as many blocks as bring its gradient steps to
        ``n_batches * floor(r * env_steps / n_batches)``, none if it is there already. The
        reference ties learning to episodes, so an arm with short episodes (PE off on
        FetchReach: 3.5 steps) takes many more gradient steps per env step than one with long
        ones; with the same ``r`` both arms learn at the same rate per env step (the
        reference DDPG + HER's own rate: ``n_batches / (n_rollouts_per_cycle * go_limit)``).
      buffer_size: replay capacity in transitions (reference 1e6; default ``min(1e6,
        total_steps)``).
      buffer_slack: RA: the buffer holds ``ceil(buffer_slack * buffer_size / slot_len)``
        fixed-length episode slots (``slot_len = go_limit + n_pe`` with ``imgep``, else
        ``go_limit``). Goal-directed episodes stop early, so a slot is often only partly
        used; default 2 with ``imgep`` (1 without). When full, the oldest episode is
        overwritten (RA: FIFO; the reference overwrites random slots, which it never reaches
        at these budgets). Only with ``replay="slots"``.
      replay: the replay's layout (beyond the paper). ``"slots"`` (default; Fig. 5's
        recorded results but FetchReach PE off's): episodes in fixed-length slots, as above;
        with short episodes the slots fill up long before ``buffer_size`` transitions (PE
        off on FetchReach: 3.5 steps in 80-step slots), unless ``buffer_slack`` is raised.
        ``"transitions"``: one FIFO ring of ``buffer_transitions`` rows (``buffer_size``; by
        default every transition of the run), so ``buffer_size`` is the capacity in
        transitions whatever the episode lengths (:class:`pe_jax.replay.FlatBuffer`). Until
        either overwrites anything, both replay the same batches from the same key.
      imgep: ``True``: goals drawn from the binned goal space, go phase ends when the goal is
        reached, then post-exploration; ``False``: plain DDPG + HER on the task's own goals
        (the reference algorithm), full-length episodes.
      go_phase: when the go phase of a goal-directed episode ends (imgep only; the protocol
        leaves it open, RA). ``"until_reached"`` (default; Fig. 5's recorded results): at the
        first step that reaches the goal, a terminal state or ``go_limit`` steps.
        ``"full_episode"``: the roll-out always runs ``go_limit`` steps (or until a terminal
        state), as the reference HER roll-out does, and the goal counts as reached if any of
        its steps reached it; post-exploration then follows it (Algorithm 1: roll-out, then
        "if g is reached", post-explore). With ``imgep=False`` episodes are full-length either
        way. Adaptive rules decide at the first step that reaches the goal.
      pe_rule: when/how long to post-explore; ``"fixed"``: ``n_pe`` steps every time the goal
        is reached (paper); ``"none"``: never; adaptive rules ``"quantile"``, ``"frontier"``,
        ``"novelty"`` on the bins (:func:`pe_jax.rules.decide`; RA: decided from the
        bin counts before the episode and the bin of the achieved goal that reached the goal).
      max_pe_len: post-exploration slot of an episode (default ``n_pe``; with
        ``pe_rule="novelty"`` ``ceil(n_pe · max(1, pe_scale_cap))``); adaptive lengths are
        clipped to it.
      clip_obs: clip of raw observations and goals before normalising (reference 200).
      clip_range: clip of normalised inputs (reference 5).
      norm_eps: normaliser's minimum std (reference 0.01).
      eval_success: ``"last"``: an evaluation episode succeeds if the goal is within the
        threshold at its last step (FetchReach, as the reference); ``"any"``: at any step
        (PointUMaze and the other point mazes, where reaching ends the episode). RA
        (replication §3).
      n_test_rollouts: episodes on the task's own goal distribution per evaluation
        (reference: 10).
      eval_goal_set: evaluate on the task's ``eval_goals`` (RA: default on; the benchmark
        turns it off to match the reference's per-epoch work; ``success`` is then NaN).
      task_options: ``((name, value), ...)`` passed to ``envs.make(task, **options)`` (e.g.
        ``(("contacts", "none"),)`` for FetchReach); default none: the task's defaults.
      early_stop: loop structure of the episodes (beyond the paper). ``True`` (default): a
        rollout is a ``while_loop`` that stops once its episode is over, and an
        ``eval_success="any"`` evaluation episode once it has succeeded; ``False``: the
        reference fixed-length scans (every slot step computed, the tail discarded). The same
        computation (bitwise where the task's step compiles to the same floats in both loop
        structures, see :mod:`pe_jax.imgep_deep`).

    Array leaves (vmap-able):
      lr_actor, lr_critic: Adam step sizes (paper Table 5: 0.001).
      gamma: discount (0.98). Critic target clipped to ``[-1/(1-gamma), 0]``.
      polyak: target averaging ``theta' <- polyak theta' + (1 - polyak) theta``, once per
        cycle (reference 0.95).
      action_l2: actor penalty ``action_l2 * mean((a / max_action)^2)`` (reference 1.0).
      random_eps: probability of a uniform random action in the go phase (paper Table 5).
      noise_eps: Gaussian action noise, std ``noise_eps * max_action`` (paper Table 5).
      tau: goal-sampling temperature, ``p(bin) ∝ (1/n)^tau`` over visited bins (Table 5).
      post_explore: 1.0 on, 0.0 off (a leaf: both arms share one compiled program).
      pe_quantile, pe_frontier, pe_beta, pe_scale_cap: parameters of the adaptive rules, as in
        :class:`pe_jax.config_tabular.TabularConfig` (defaults 0.5, 1, 0.5, 2; the fixed
        length is ``n_pe``; a bin has ``2 · goal_dim`` neighbour bins).

    RAs not tied to a single field (see docs/replication.md):
      * Goal-space initialisation (imgep only): one episode of the uniform random policy of
        length ``go_limit`` (the first cycle, whose other episode slots stay empty), counted
        in the budget, its states counted in the bins, stored in the replay with its last
        achieved goal as the desired goal, and learnt from like any cycle.
      * Every state of an episode (start state included) adds one count to its bin; achieved
        goals outside the goal box count in the nearest edge bin.
      * Goals: a visited bin drawn by ``p(bin)``, then a point uniform in that bin.
      * Variable-length episodes are stored in fixed-length slots with their valid length
        (or, with ``replay="transitions"``, as their valid steps in a ring of transitions);
        replayed transitions are uniform over all stored valid transitions and 'future'
        goals are drawn from the valid part of the same episode only.
      * Post-exploration actions are uniform over the action box; they are stored and
        relabelled like go steps. Task termination ends an episode; truncation by the task's
        own step limit is ignored (the rollout length is ours). Critic targets never stop
        at termination (as the reference).
      * Actions with an asymmetric box use ``max_action = (high - low)/2`` around the centre
        ``(high + low)/2`` (actor ``centre + max_action tanh``; critic input and L2 penalty
        on ``(a - centre)/max_action``); for a symmetric box this is the reference.
      * Evaluation: deterministic actor, ``go_limit`` steps per goal; ``success`` over the
        task's ``eval_goals``, ``task_success`` over ``n_test_rollouts`` episodes of the
        task's own goals.
      * Network init as PyTorch ``nn.Linear`` (uniform ``±1/sqrt(fan_in)``), as the
        reference.
    """

    task: str = static()
    total_steps: int = static(check=Int(1))
    eval_every: int = static(check=Int(1, "total_steps"))
    go_limit: int = static(check=Int(1))
    n_pe: int = static(check=Int(0))
    n_bins: int = static(check=Int(1))
    batch_size: int = static(check=Int(1))
    replay_k: int = static(4, Int(0))
    hidden: tuple[int, ...] = static((256, 256, 256))
    n_rollouts_per_cycle: int = static(2, Int(1))
    n_batches: int = static(40, Int(0))
    updates_per_step: float | None = static(
        None, Real(0.0, lo_open=True, hi_open=True, optional=True)
    )
    buffer_size: int | None = static(None, Int(1, optional=True))
    buffer_slack: float | None = static(None, Real(0.0, lo_open=True, hi_open=True, optional=True))
    replay: str = static("slots", Choice(REPLAYS))
    imgep: bool = static(True, Bool())
    go_phase: str = static("until_reached", Choice(GO_PHASES))
    pe_rule: str = static("fixed", Choice(RULE_NAMES))
    max_pe_len: int | None = static(None, Int(0, optional=True))
    clip_obs: float = static(200.0, Real(0.0, lo_open=True))
    clip_range: float = static(5.0, Real(0.0, lo_open=True))
    norm_eps: float = static(0.01, Real(0.0, lo_open=True))
    eval_success: str = static("last", Choice(EVAL_SUCCESS))
    n_test_rollouts: int = static(10, Int(1))
    eval_goal_set: bool = static(True, Bool())
    task_options: tuple[tuple[str, Any], ...] = static(())
    early_stop: bool = static(True, Bool())

    # hi_open: an infinite step size, L2 weight or noise scale makes every parameter or
    # action NaN / inf after the first update; (1/n)^inf is computed as exp(-inf · 0) = NaN
    lr_actor: Any = leaf(1e-3, Bounds(0.0, math.inf, hi_open=True))
    lr_critic: Any = leaf(1e-3, Bounds(0.0, math.inf, hi_open=True))
    gamma: Any = leaf(0.98, Bounds(0.0, 1.0, hi_open=True))
    polyak: Any = leaf(0.95, Bounds(0.0, 1.0))
    action_l2: Any = leaf(1.0, Bounds(0.0, math.inf, hi_open=True))
    random_eps: Any = leaf(0.01, Bounds(0.0, 1.0))
    noise_eps: Any = leaf(0.01, Bounds(0.0, math.inf, hi_open=True))
    tau: Any = leaf(0.0, Bounds(0.0, math.inf, hi_open=True))
    post_explore: Any = leaf(1.0, Bounds(0.0, 1.0))
    pe_quantile: Any = leaf(0.5, Bounds(0.0, 1.0))
    pe_frontier: Any = leaf(1.0, Bounds(0.0, math.inf))
    pe_beta: Any = leaf(0.5, Bounds(0.0, math.inf, hi_open=True))
    pe_scale_cap: Any = leaf(2.0, Bounds(0.0, math.inf))

    @classmethod
    def for_task(cls, task_name: str, **overrides: Any) -> DeepConfig:
        """The paper's config for ``task_name`` (Table 5 + replication §3), with overrides.

        Tasks without a defaults row (e.g. a test task) take FetchReach's values.
        """
        base = dict(_TASK_DEFAULTS.get(task_name, _TASK_DEFAULTS["FetchReach-v4"]))
        base.update(overrides)
        return cls(task=task_name, **base)  # __post_init__ fills the novelty rule's slot

    def __post_init__(self) -> None:
        import envs

        if self.task not in envs.registered():
            raise ValueError(f"config field 'task': unknown task {self.task!r}")
        if self.task.startswith("MiniGrid-"):
            raise ValueError(
                f"config field 'task': {self.task!r} is a gridworld; its config is "
                f"TabularConfig (pe_jax.config picks it)"
            )
        validate(self)
        check_budget(self.total_steps, self.eval_every)
        if not isinstance(self.hidden, tuple) or not self.hidden:
            raise ValueError(f"config field 'hidden' must be a non-empty tuple, got {self.hidden}")
        for h in self.hidden:
            check_int("hidden", h, 1)
        if self.updates_per_step is not None and self.n_batches < 1:
            raise ValueError(
                "config field 'updates_per_step' needs n_batches >= 1 (the block size)"
            )
        if self.replay == "transitions" and self.buffer_slack is not None:
            raise ValueError(
                "config field 'buffer_slack' sizes episode slots and has no effect with "
                "replay='transitions' (whose capacity is buffer_size transitions); drop it"
            )
        if not isinstance(self.task_options, tuple) or not all(
            isinstance(o, tuple) and len(o) == 2 and isinstance(o[0], str)
            for o in self.task_options
        ):
            raise ValueError(
                f"config field 'task_options' must be a tuple of (name, value) pairs, "
                f"got {self.task_options!r}"
            )
        try:  # static data: hashed by jit and by the task cache
            hash(self.task_options)
        except TypeError:
            raise ValueError(
                f"config field 'task_options' must hold hashable values (a tuple, not a list), "
                f"got {self.task_options!r}"
            ) from None
        if self.max_pe_len is None and self.pe_rule == "novelty" and is_concrete(self.pe_scale_cap):
            # the documented default slot of the novelty rule (for ``for_task``, ``replace``
            # and direct construction alike)
            cap = np.asarray(self.pe_scale_cap, np.float64)
            if not np.all(np.isfinite(cap)):
                raise ValueError(
                    f"config field 'pe_scale_cap' must be finite unless max_pe_len is given, "
                    f"got {self.pe_scale_cap!r}"
                )
            slot = math.ceil(self.n_pe * max(1.0, float(np.max(cap))))
            object.__setattr__(self, "max_pe_len", slot)
        if self.max_pe_len is not None and self.pe_rule == "fixed" and self.max_pe_len < self.n_pe:
            # the fixed rule is not clipped to the slot (adaptive rules are)
            raise ValueError(
                f"config field 'max_pe_len' = {self.max_pe_len} is below n_pe = {self.n_pe} "
                f"with pe_rule='fixed'; raise max_pe_len"
            )

    # --- derived values (computed, never written back) ----------------------------------
    @property
    def num_evals(self) -> int:
        """Number of evaluation points: ``total_steps // eval_every``."""
        return self.total_steps // self.eval_every

    @property
    def slot_len(self) -> int:
        """Fixed rollout length of one episode: ``go_limit + pe_slot_len`` (imgep) or
        ``go_limit``."""
        return self.go_limit + self.pe_slot_len if self.imgep else self.go_limit

    @property
    def pe_slot_len(self) -> int:
        """Post-exploration steps an episode slot holds: ``max_pe_len``, default ``n_pe``."""
        return self.n_pe if self.max_pe_len is None else self.max_pe_len

    def pe_fixed_len(self, go_len: Any) -> Any:
        """The fixed rule's length, float32: ``n_pe`` whatever the go length (paper Table 5)."""
        import jax.numpy as jnp

        del go_len
        return jnp.full((), self.n_pe, jnp.float32)

    @property
    def buffer_episodes(self) -> int:
        """Episode slots of the replay buffer (see ``buffer_size``, ``buffer_slack``)."""
        size = self.buffer_size if self.buffer_size is not None else min(10**6, self.total_steps)
        slack = self.buffer_slack if self.buffer_slack is not None else (2.0 if self.imgep else 1.0)
        return max(self.n_rollouts_per_cycle + 1, math.ceil(slack * size / self.slot_len))

    @property
    def buffer_transitions(self) -> int:
        """Rows of the ``replay="transitions"`` ring: ``buffer_size``, default ``min(1e6,
        total_steps + n_rollouts_per_cycle * slot_len)`` (every transition of a run, its last
        cycle's overshoot of the budget included), at least one cycle's
        ``n_rollouts_per_cycle * slot_len``."""
        cycle = self.n_rollouts_per_cycle * self.slot_len
        size = (
            self.buffer_size
            if self.buffer_size is not None
            else min(10**6, self.total_steps + cycle)
        )
        return max(size, cycle)

    @property
    def future_p(self) -> float:
        """Probability that a replayed goal is relabelled: ``1 - 1/(1 + replay_k)``."""
        return 1.0 - 1.0 / (1.0 + self.replay_k)
