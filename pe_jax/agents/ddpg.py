"""DDPG for goal-conditioned tasks (Lillicrap et al. 2016), with the semantics of the HER
reference implementation (TianhongDai/hindsight-experience-replay), as pure functions.

Networks (3 x 256 ReLU by default, PyTorch ``nn.Linear`` init):

    actor   pi(x) = c + m * tanh(f(x)),            x = [norm(o), norm(g)]
    critic  Q(x, a) = f([x, (a - c) / m])

with ``m = (high - low)/2`` (``max_action``) and ``c = (high + low)/2`` (0 for a symmetric
box, as the reference). Losses on a batch (paper Eqs. 1-2):

    y        = clip(r + gamma Q'(x', pi'(x')), -1/(1-gamma), 0)            (no gradient)
    L_critic = mean (y - Q(x, a))^2
    L_actor  = -mean Q(x, pi(x)) + action_l2 * mean ((pi(x) - c)/m)^2

Both gradients are taken at the same parameters and applied with Adam (the reference steps
the actor, then the critic, with the actor's loss computed before the critic step). Targets:
``theta' <- polyak theta' + (1 - polyak) theta``, once per cycle.

Normaliser (reference ``normalizer``): running sums over every input seen, count starting at
1; ``mean = sum/count``, ``std = sqrt(max(eps^2, sumsq/count - mean^2))`` (``0, 1`` before the
first update), inputs clipped to
``±clip_obs`` before and ``±clip_range`` after ``(v - mean)/std``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

# --- networks ---------------------------------------------------------------------------


def _torch_bias_init(fan_in: int):
    bound = 1.0 / jnp.sqrt(float(fan_in))

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


# U(-1/sqrt(fan_in), 1/sqrt(fan_in)), as PyTorch's default nn.Linear weight init.
_torch_kernel_init = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


class MLP(nn.Module):
    """ReLU MLP with a linear output layer, PyTorch ``nn.Linear`` initialisation."""

    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """``x`` ``(..., d_in)`` to ``(..., out)``; ReLU after every hidden layer."""
        for h in self.hidden:
            x = nn.relu(
                nn.Dense(
                    h, kernel_init=_torch_kernel_init, bias_init=_torch_bias_init(x.shape[-1])
                )(x)
            )
        return nn.Dense(
            self.out, kernel_init=_torch_kernel_init, bias_init=_torch_bias_init(x.shape[-1])
        )(x)


class ActionBox(NamedTuple):
    """Action box as centre ``c`` and half-width ``m`` (``max_action``)."""

    centre: jax.Array  # (action_dim,)
    scale: jax.Array  # (action_dim,)
    low: jax.Array  # (action_dim,)
    high: jax.Array  # (action_dim,)


def action_box(low, high) -> ActionBox:
    """``ActionBox`` from the task's ``action_low``/``action_high``."""
    low = jnp.asarray(low, jnp.float32)
    high = jnp.asarray(high, jnp.float32)
    return ActionBox(centre=(high + low) / 2, scale=(high - low) / 2, low=low, high=high)


def actor_apply(net: MLP, params, x: jax.Array, box: ActionBox) -> jax.Array:
    """``pi(x) = c + m tanh(f(x))``."""
    return box.centre + box.scale * jnp.tanh(net.apply(params, x))


def critic_apply(net: MLP, params, x: jax.Array, a: jax.Array, box: ActionBox) -> jax.Array:
    """``Q(x, a) = f([x, (a - c)/m])``, shape ``(...)`` (last axis squeezed)."""
    return net.apply(params, jnp.concatenate([x, (a - box.centre) / box.scale], -1))[..., 0]


# --- normaliser -------------------------------------------------------------------------


class Normaliser(NamedTuple):
    """Running sums of the reference normaliser (count starts at 1)."""

    sum: jax.Array  # (dim,) float32
    sumsq: jax.Array  # (dim,) float32
    count: jax.Array  # () float32


def normaliser_init(dim: int) -> Normaliser:
    """Zero sums, count 1 (as the reference)."""
    return Normaliser(jnp.zeros((dim,), jnp.float32), jnp.zeros((dim,), jnp.float32), jnp.ones(()))


def normaliser_update(
    norm: Normaliser, v: jax.Array, weight: jax.Array | None = None
) -> Normaliser:
    """Add rows of ``v`` ``(n, dim)`` (optionally weighted 0/1) to the running sums."""
    w = jnp.ones(v.shape[:1], jnp.float32) if weight is None else weight.astype(jnp.float32)
    return Normaliser(
        sum=norm.sum + jnp.sum(w[:, None] * v, 0),
        sumsq=norm.sumsq + jnp.sum(w[:, None] * v**2, 0),
        count=norm.count + jnp.sum(w),
    )


def normaliser_stats(norm: Normaliser, eps: float) -> tuple[jax.Array, jax.Array]:
    """``mean = sum/count``, ``std = sqrt(max(eps^2, sumsq/count - mean^2))``; before the
    first update (``count = 1``) ``mean = 0, std = 1``, the reference's initial statistics."""
    mean = norm.sum / norm.count
    std = jnp.sqrt(jnp.maximum(eps**2, norm.sumsq / norm.count - mean**2))
    return mean, jnp.where(norm.count > 1.0, std, 1.0)


def normalise(norm: Normaliser, v: jax.Array, eps: float, clip_range: float) -> jax.Array:
    """``clip((v - mean)/std, -clip_range, clip_range)``."""
    mean, std = normaliser_stats(norm, eps)
    return jnp.clip((v - mean) / std, -clip_range, clip_range)


# --- agent state ------------------------------------------------------------------------


class DDPGState(NamedTuple):
    """Parameters, targets, Adam moments and normalisers."""

    actor: dict  # flax params of the actor MLP
    critic: dict  # flax params of the critic MLP
    actor_target: dict
    critic_target: dict
    actor_opt: optax.OptState  # Adam moments
    critic_opt: optax.OptState
    o_norm: Normaliser  # (obs_dim,)
    g_norm: Normaliser  # (goal_dim,)


@dataclasses.dataclass(frozen=True)
class DDPGSpec:
    """Static facts the pure functions need (closed over, never passed as a jit argument)."""

    actor_net: MLP
    critic_net: MLP
    obs_dim: int
    goal_dim: int
    action_dim: int
    clip_obs: float
    clip_range: float
    norm_eps: float


def make_spec(
    hidden: Sequence[int],
    obs_dim: int,
    goal_dim: int,
    action_dim: int,
    clip_obs: float = 200.0,
    clip_range: float = 5.0,
    norm_eps: float = 0.01,
) -> DDPGSpec:
    """Networks and static constants for an agent of these sizes."""
    return DDPGSpec(
        actor_net=MLP(tuple(hidden), action_dim),
        critic_net=MLP(tuple(hidden), 1),
        obs_dim=obs_dim,
        goal_dim=goal_dim,
        action_dim=action_dim,
        clip_obs=clip_obs,
        clip_range=clip_range,
        norm_eps=norm_eps,
    )


_adam = optax.scale_by_adam()  # torch.optim.Adam defaults: betas (0.9, 0.999), eps 1e-8


def init(spec: DDPGSpec, key: jax.Array) -> DDPGState:
    """Fresh networks (targets equal to them), Adam moments at zero, empty normalisers."""
    k_a, k_c = jax.random.split(key)
    x = jnp.zeros((1, spec.obs_dim + spec.goal_dim), jnp.float32)
    actor = spec.actor_net.init(k_a, x)
    critic = spec.critic_net.init(k_c, jnp.zeros((1, x.shape[-1] + spec.action_dim), jnp.float32))
    return DDPGState(
        actor=actor,
        critic=critic,
        actor_target=actor,
        critic_target=critic,
        actor_opt=_adam.init(actor),
        critic_opt=_adam.init(critic),
        o_norm=normaliser_init(spec.obs_dim),
        g_norm=normaliser_init(spec.goal_dim),
    )


def preprocess(spec: DDPGSpec, state: DDPGState, obs: jax.Array, g: jax.Array) -> jax.Array:
    """Network input ``x = [norm(clip(o)), norm(clip(g))]``."""
    o = jnp.clip(obs, -spec.clip_obs, spec.clip_obs)
    g = jnp.clip(g, -spec.clip_obs, spec.clip_obs)
    return jnp.concatenate(
        [
            normalise(state.o_norm, o, spec.norm_eps, spec.clip_range),
            normalise(state.g_norm, g, spec.norm_eps, spec.clip_range),
        ],
        -1,
    )


def update_normalisers(spec: DDPGSpec, state: DDPGState, obs: jax.Array, g: jax.Array) -> DDPGState:
    """Add clipped ``obs`` ``(n, obs_dim)`` and goals ``g`` ``(n, goal_dim)`` to the sums."""
    o = jnp.clip(obs, -spec.clip_obs, spec.clip_obs)
    g = jnp.clip(g, -spec.clip_obs, spec.clip_obs)
    return state._replace(
        o_norm=normaliser_update(state.o_norm, o), g_norm=normaliser_update(state.g_norm, g)
    )


def act_deterministic(
    spec: DDPGSpec, state: DDPGState, obs: jax.Array, g: jax.Array, box: ActionBox
) -> jax.Array:
    """The greedy action ``pi(x)`` (evaluation)."""
    return actor_apply(spec.actor_net, state.actor, preprocess(spec, state, obs, g), box)


def explore_action(
    key: jax.Array,
    pi: jax.Array,
    box: ActionBox,
    noise_eps: jax.Array,
    random_eps: jax.Array,
) -> jax.Array:
    """Reference exploration: ``a = clip(pi + noise_eps m N(0, I))``; with probability
    ``random_eps`` replaced by a uniform action in the box."""
    k_n, k_u, k_b = jax.random.split(key, 3)
    a = pi + noise_eps * box.scale * jax.random.normal(k_n, pi.shape)
    a = jnp.clip(a, box.low, box.high)
    rand = jax.random.uniform(k_u, pi.shape, minval=box.low, maxval=box.high)
    use_rand = jax.random.bernoulli(k_b, random_eps, pi.shape[:-1])[..., None]
    return jnp.where(use_rand, rand, a)


class Batch(NamedTuple):
    """Preprocessed learning batch."""

    x_tm1: jax.Array  # (B, obs_dim + goal_dim) normalised [o, g]
    a_tm1: jax.Array  # (B, action_dim)
    r_t: jax.Array  # (B,)
    x_t: jax.Array  # (B, obs_dim + goal_dim) normalised [o', g]


def make_batch(spec: DDPGSpec, state: DDPGState, tr) -> Batch:
    """A :class:`Batch` from replayed transitions (``pe_jax.replay.Transitions``)."""
    return Batch(
        x_tm1=preprocess(spec, state, tr.obs, tr.g),
        a_tm1=tr.actions,
        r_t=tr.r,
        x_t=preprocess(spec, state, tr.obs_next, tr.g),
    )


def critic_target(
    spec: DDPGSpec, state: DDPGState, batch: Batch, gamma: jax.Array, box: ActionBox
) -> jax.Array:
    """``y = clip(r + gamma Q'(x', pi'(x')), -1/(1-gamma), 0)`` (no gradient)."""
    a_t = actor_apply(spec.actor_net, state.actor_target, batch.x_t, box)
    q_t = critic_apply(spec.critic_net, state.critic_target, batch.x_t, a_t, box)
    y = batch.r_t + gamma * q_t
    return jax.lax.stop_gradient(jnp.clip(y, -1.0 / (1.0 - gamma), 0.0))


def critic_loss(
    critic_params, spec: DDPGSpec, batch: Batch, y: jax.Array, box: ActionBox
) -> jax.Array:
    """``L_critic = mean (y - Q(x, a))^2``."""
    q_tm1 = critic_apply(spec.critic_net, critic_params, batch.x_tm1, batch.a_tm1, box)
    return jnp.mean((y - q_tm1) ** 2)


def actor_loss(
    actor_params,
    critic_params,
    spec: DDPGSpec,
    batch: Batch,
    action_l2: jax.Array,
    box: ActionBox,
) -> jax.Array:
    """``L_actor = -mean Q(x, pi(x)) + action_l2 mean ((pi(x) - c)/m)^2``."""
    a = actor_apply(spec.actor_net, actor_params, batch.x_tm1, box)
    q = critic_apply(spec.critic_net, critic_params, batch.x_tm1, a, box)
    return -jnp.mean(q) + action_l2 * jnp.mean(((a - box.centre) / box.scale) ** 2)


def _adam_step(params, opt_state, grads, lr):
    updates, opt_state = _adam.update(grads, opt_state, params)
    params = jax.tree.map(lambda p, u: p - lr * u, params, updates)
    return params, opt_state


def update(
    spec: DDPGSpec,
    state: DDPGState,
    batch: Batch,
    *,
    gamma: jax.Array,
    action_l2: jax.Array,
    lr_actor: jax.Array,
    lr_critic: jax.Array,
    box: ActionBox,
) -> tuple[DDPGState, jax.Array, jax.Array]:
    """One gradient step on actor and critic (Adam), gradients at the current parameters.

    Returns:
      ``(state, actor_loss, critic_loss)``.
    """
    y = critic_target(spec, state, batch, gamma, box)
    l_a, g_a = jax.value_and_grad(actor_loss)(
        state.actor, state.critic, spec, batch, action_l2, box
    )
    l_c, g_c = jax.value_and_grad(critic_loss)(state.critic, spec, batch, y, box)
    actor, actor_opt = _adam_step(state.actor, state.actor_opt, g_a, lr_actor)
    critic, critic_opt = _adam_step(state.critic, state.critic_opt, g_c, lr_critic)
    state = state._replace(actor=actor, critic=critic, actor_opt=actor_opt, critic_opt=critic_opt)
    return state, l_a, l_c


def soft_update_targets(state: DDPGState, polyak: jax.Array) -> DDPGState:
    """``theta' <- polyak theta' + (1 - polyak) theta`` for actor and critic."""

    def avg(t, p):
        return polyak * t + (1.0 - polyak) * p

    return state._replace(
        actor_target=jax.tree.map(avg, state.actor_target, state.actor),
        critic_target=jax.tree.map(avg, state.critic_target, state.critic),
    )


def params_finite(state: DDPGState) -> jax.Array:
    """True iff every actor and critic parameter is finite."""
    leaves = jax.tree.leaves((state.actor, state.critic))
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
