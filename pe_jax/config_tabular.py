"""Config of the tabular IMGEP (MiniGrid tasks, PROTOCOL §1–2).

``pe_jax.config("MiniGrid-FourRooms-v0", eps=0.3)`` builds a :class:`TabularConfig` through
:meth:`TabularConfig.for_task`. Fields that set shapes or loop lengths are static (pytree aux
data); the float hyper-parameters and the on/off switch of post-exploration are array leaves, so
``jax.vmap`` sweeps them and both arms of the comparison are one compiled program::

    cfg = pe_jax.config("MiniGrid-FourRooms-v0")
    train = jax.jit(jax.vmap(lambda pe, k: pe_jax.train(cfg.replace(post_explore=pe), k)))
    state, metrics = train(jnp.array([0.0, 1.0]), jax.random.split(key, 2))
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from flax import struct

from pe_jax.fields import (
    Bool,
    Bounds,
    Choice,
    Int,
    check_budget,
    is_concrete,
    leaf,
    static,
    validate,
)
from pe_jax.rules import RULE_NAMES

#: Paper / PROTOCOL §2 settings per task: (go limit T, budget, evaluation interval, layout).
PAPER_TASKS: dict[str, tuple[int, int, int, str]] = {
    "MiniGrid-FourRooms-v0": (100, 500_000, 10_000, "paper"),
    "MiniGrid-LavaCrossingS9N1-v0": (324, 50_000, 1_000, "drawn"),
    "MiniGrid-LavaGapS7-v0": (196, 20_000, 400, "drawn"),
}

ACTION_SETS = ("native", "absolute")
LAYOUTS = ("paper", "drawn")
TIE_BREAKS = ("random", "first")


def _task_defaults(task: str) -> tuple[int, int, int, str]:
    """``(T, total_steps, eval_every, layout)`` for any registered MiniGrid id.

    The paper's three tasks use PROTOCOL §2. Other ids: ``T`` = MiniGrid's ``max_steps``
    (``4·size²``), budgets like the paper's task of the same family (LavaGap 20k, Crossing 50k
    per 81 cells, scaled with the number of cells), 50 evaluation points, a drawn layout.
    """
    if task in PAPER_TASKS:
        return PAPER_TASKS[task]
    import envs

    t = envs.make(task)
    T = int(t.max_steps)
    if "LavaGap" in task:
        total = 20_000
    else:
        total = int(round(50_000 * t.n_cells / 81 / 1000)) * 1000
    return T, total, total // 50, "drawn"


@functools.cache
def _extra_actions(task: str) -> tuple[int, ...]:
    """The MiniGrid actions task ``task`` adds to the movement actions (``()`` on most)."""
    import envs

    return tuple(getattr(envs.make(task), "extra_actions", ()))


@struct.dataclass
class TabularConfig:
    """Tabular IMGEP with post-exploration and hindsight (the paper's Algorithm 1, tabular).

    Static fields (pytree aux data; changing one recompiles):
      task: MiniGrid id (``envs.registered()``).
      total_steps: budget of environment steps (every step counts: the goal-space
        initialisation episode, go steps and post-exploration steps).
      eval_every: evaluation interval in env steps; ``num_evals = total_steps // eval_every``.
      go_limit: go time limit ``T`` (also the length of the goal-space initialisation episode
        and of each evaluation rollout).
      actions: ``"native"`` (MiniGrid's left/right/forward, Q indexed by ``(x, y, dir)``) or
        ``"absolute"`` (four moves E/S/W/N, one env step each; Q indexed by ``(x, y)``, since
        the direction no longer affects any outcome). Tasks with ``extra_actions`` (MultiRoom:
        toggle) add them after these and index Q by their own tabular state
        (``task.tabular_index``: MultiRoom's ``(x, y, dir, door bits)``); they take
        ``"native"`` only.
      pe_rule: when and how long to post-explore (:data:`pe_jax.rules.PE_RULES`);
        ``"fixed"`` is the paper's ``ceil(p_pe · l)`` after every reached goal; ``"none"``
        never; adaptive rules ``"quantile"``, ``"frontier"``, ``"novelty"``
        (:mod:`pe_jax.adaptive`).
      max_pe_len: static upper bound of the post-exploration length; the rollout has fixed
        length ``go_limit + max_pe_len``. Default ``ceil(p_pe · go_limit)``.
      layout: ``"paper"`` (FourRooms: PROTOCOL's fixed board, MiniGrid ``reset(seed=11)``) or
        ``"drawn"`` (one board drawn by the task's generator from ``layout_seed``, fixed for
        the run).
      evaluate: run the evaluations (``False`` skips them; metrics ``success`` are then NaN;
        used by the throughput benchmark).
      sweep_width: parallel slots of the Q-sweep (:func:`pe_jax.agents.tabular_q.sweep`);
        changes the speed only, never the result.
      sweep_chunk: sweep iterations per round of the training loop (a seed with a long
        sweep keeps sweeping over rounds while vmapped seeds start new episodes); speed only.

    Array leaves (vmap-able):
      eps: ε of the ε-greedy go policy (paper: 0, 0.1, 0.3; default 0.1).
      alpha: learning rate α (paper: 0.1).
      gamma: discount γ (paper: 0.99).
      tau: goal-sampling temperature, ``p(g) ∝ (1/n(g))^τ`` (paper: 0).
      p_pe: post-exploration fraction, ``n_pe = ceil(p_pe · l)`` (paper: 0.5).
      her_fraction: hindsight fraction, ``round(her_fraction · L)`` relabelled states
        (paper: 0.5).
      post_explore: post-exploration on (non-zero) or off (0); a leaf, so both arms share one
        compiled program.
      layout_seed: integer seed of the drawn board,
        ``layout = task.draw_layout(jax.random.key(layout_seed))`` (seeds 0..9 give the ten
        lava boards; ignored for ``layout="paper"``).
      pe_quantile: ``q`` of ``pe_rule="quantile"``: post-explore only if the share of the goal
        space less visited than the goal is below ``q`` (in [0, 1]; 1 = fixed, 0 = none;
        default 0.5).
      pe_frontier: ``κ`` of ``pe_rule="frontier"``: post-explore only if the goal has at least
        ``κ`` free unvisited neighbour cells (≥ 0; 0 = fixed, > 4 = none; default 1).
      pe_beta: ``β`` of ``pe_rule="novelty"``: ``n_pe = ceil(p_pe · l · min(c, (n̄/n(g))^β))``
        with ``n̄`` the geometric-mean visit count of the goal space (≥ 0; 0 = fixed;
        default 0.5).
      pe_scale_cap: ``c`` of ``pe_rule="novelty"``, the largest factor over the fixed length
        (≥ 0; default 2; with ``pe_rule="novelty"`` the default ``max_pe_len`` is
        ``ceil(p_pe · max(1, c) · go_limit)``).

    Replication assumptions (RA; PROTOCOL §2 plus the ones the protocol leaves open):
      * ``layout="paper"`` for FourRooms (PROTOCOL's board); ``"drawn"`` from
        ``layout_seed`` for the lava tasks.
      * ``actions="native"``; ``go_limit`` T = 100 / 324 / 196; budgets 500k / 50k / 20k with
        50 evaluations (FourRooms / LavaCrossingS9N1 / LavaGapS7).
      * ``tie_break="random"``: greedy ties broken uniformly at random, in the go phase and in
        evaluation (``"first"``: lowest action index).
      * ``count_start=True``: the start state of every episode (and of the initialisation
        episode) is added to the visit counts, like every state reached by a step.
      * ``her_unique=False``: relabelled *states* are drawn; two drawn states in the same cell
        give two sweeps for that goal (``True``: one sweep per distinct relabelled cell).
      * Fixed by the code (not options): the goal-space initialisation episode (uniform random
        actions, ``go_limit`` steps, stopping at a terminal state) only seeds the goal space
        and counts (no learning); MiniGrid's truncation flag is ignored (the episode length is
        set by ``go_limit`` and the post-exploration length; ``go_limit`` equals MiniGrid's
        ``max_steps`` on the paper's tasks); the Q-sweep of the sampled goal runs before the
        hindsight sweeps; the visit-count state passed to the post-exploration rule includes the
        go phase just finished (Algorithm 1, line 4 before line 5); an evaluation interval
        ends at the first episode end with ``env_steps >= k · eval_every`` (episodes are not
        cut at the boundary).
    """

    task: str = static("MiniGrid-FourRooms-v0")
    total_steps: int = static(500_000, Int(1))
    eval_every: int = static(10_000, Int(1, "total_steps"))
    go_limit: int = static(100, Int(1))
    actions: str = static("native", Choice(ACTION_SETS))
    pe_rule: str = static("fixed", Choice(RULE_NAMES))
    max_pe_len: int = static(50, Int(0))
    layout: str = static("paper", Choice(LAYOUTS))
    tie_break: str = static("random", Choice(TIE_BREAKS))
    count_start: bool = static(True, Bool())
    her_unique: bool = static(False, Bool())
    evaluate: bool = static(True, Bool())
    sweep_width: int = static(4, Int(1))
    sweep_chunk: int = static(200, Int(1))
    # hi_open: tau, p_pe, pe_beta = inf give NaN probabilities, infinite or NaN lengths
    eps: Any = leaf(0.1, Bounds(0.0, 1.0))
    alpha: Any = leaf(0.1, Bounds(0.0, 1.0))
    gamma: Any = leaf(0.99, Bounds(0.0, 1.0))
    tau: Any = leaf(0.0, Bounds(0.0, math.inf, hi_open=True))
    p_pe: Any = leaf(0.5, Bounds(0.0, math.inf, hi_open=True))
    her_fraction: Any = leaf(0.5, Bounds(0.0, 1.0))
    post_explore: Any = leaf(1.0, Bounds(0.0, 1.0))
    layout_seed: Any = leaf(0, Bounds(0.0, 2.0**31 - 1, integer=True))
    pe_quantile: Any = leaf(0.5, Bounds(0.0, 1.0))
    pe_frontier: Any = leaf(1.0, Bounds(0.0, math.inf))
    pe_beta: Any = leaf(0.5, Bounds(0.0, math.inf, hi_open=True))
    pe_scale_cap: Any = leaf(2.0, Bounds(0.0, math.inf))

    def __post_init__(self):
        import envs

        if self.task not in envs.registered() or not self.task.startswith("MiniGrid-"):
            raise ValueError(f"config field 'task': not a MiniGrid task: {self.task!r}")
        validate(self)
        check_budget(self.total_steps, self.eval_every)
        if self.layout == "paper" and self.task != "MiniGrid-FourRooms-v0":
            raise ValueError(
                f"config field 'layout': 'paper' exists only for MiniGrid-FourRooms-v0, "
                f"not {self.task!r}; use 'drawn'"
            )
        if self.actions == "absolute" and _extra_actions(self.task):
            raise ValueError(
                f"config field 'actions': 'absolute' is not available on {self.task!r}: its "
                f"extra actions {_extra_actions(self.task)} act on the cell ahead, so the "
                "direction is part of the state; use 'native'"
            )
        fixed_len = self.pe_rule in ("fixed", "quantile", "frontier")  # n_pe = ceil(p_pe · l)
        if fixed_len and is_concrete(self.p_pe):
            need = math.ceil(float(np.max(np.asarray(self.p_pe, np.float64))) * self.go_limit)
            if need > self.max_pe_len:
                raise ValueError(
                    f"config field 'p_pe': ceil(p_pe * go_limit) = {need} exceeds "
                    f"max_pe_len = {self.max_pe_len}; raise max_pe_len"
                )

    @classmethod
    def for_task(cls, task: str, **overrides: Any) -> TabularConfig:
        """The paper's config for MiniGrid id ``task`` with ``overrides`` applied.

        Defaults (PROTOCOL §2): FourRooms ``T=100``, 500k steps, evaluation every 10k, the
        paper's board; LavaCrossingS9N1 ``T=324``, 50k, 1k; LavaGapS7 ``T=196``, 20k, 400;
        other MiniGrid ids: see :func:`_task_defaults`. ``max_pe_len`` defaults to
        ``ceil(max(p_pe) · go_limit)``.

        Raises:
          ValueError: a bad value (the message names the field).
        """
        if not str(task).startswith("MiniGrid-"):  # before _task_defaults builds the task
            raise ValueError(f"config field 'task': not a MiniGrid task: {task!r}")
        T, total, every, layout = _task_defaults(task)
        kw: dict[str, Any] = dict(
            task=task, go_limit=T, total_steps=total, eval_every=every, layout=layout
        )
        kw.update(overrides)
        if "max_pe_len" not in kw:
            p_pe = kw.get("p_pe", cls.p_pe)
            if is_concrete(p_pe):
                p_max = float(np.max(np.asarray(p_pe, np.float64)))
                if kw.get("pe_rule") == "novelty":  # lengths up to pe_scale_cap × the fixed one
                    cap = np.asarray(kw.get("pe_scale_cap", cls.pe_scale_cap), np.float64)
                    p_max *= max(1.0, float(np.max(cap)))
                if np.isfinite(p_max) and p_max >= 0:
                    kw["max_pe_len"] = math.ceil(p_max * int(kw["go_limit"]))
                else:
                    kw["max_pe_len"] = int(kw["go_limit"])
            else:
                kw["max_pe_len"] = int(kw["go_limit"])
        return cls(**kw)

    @property
    def num_evals(self) -> int:
        """Number of evaluation points, ``total_steps // eval_every``."""
        return self.total_steps // self.eval_every

    @property
    def rollout_len(self) -> int:
        """Fixed rollout length ``L_max = go_limit + max_pe_len`` of one episode."""
        return self.go_limit + self.max_pe_len

    @property
    def pe_slot_len(self) -> int:
        """Post-exploration steps an episode can hold: ``max_pe_len`` (rules are clipped to it)."""
        return self.max_pe_len

    def pe_fixed_len(self, go_len: Any) -> Any:
        """The fixed rule's length before rounding, float32: ``p_pe · l`` for ``l`` go steps
        (``n_pe = ceil(p_pe · l)``, paper Table 4)."""
        import jax.numpy as jnp

        return jnp.asarray(self.p_pe, jnp.float32) * jnp.asarray(go_len, jnp.float32)

    @property
    def n_base_actions(self) -> int:
        """Movement actions of the agent: 3 native (left, right, forward) or 4 absolute moves."""
        return 3 if self.actions == "native" else 4

    @property
    def n_actions(self) -> int:
        """Actions of the agent: the movement actions (:attr:`n_base_actions`), then the task's
        ``extra_actions`` (MultiRoom: toggle), agent action ``n_base_actions + i`` being
        MiniGrid action ``extra_actions[i]``."""
        return self.n_base_actions + len(_extra_actions(self.task))

    @property
    def n_dirs(self) -> int:
        """Directions in the Q-table state index: 4 (native) or 1 (absolute)."""
        return 4 if self.actions == "native" else 1
