"""Probes of the FetchReach IMGEP arms: what the trained policy does, and what it learnt from.

Usage::

    python -m experiments.diagnose run --arm pe_off --seeds 3 --stops 3000 10000 20000 \\
        --out diag_out [--set KEY=VALUE ...] [--physics mjx] [--name NAME]
    python -m experiments.diagnose plot --out diag_out --figures docs/figures/diagnosis
    python -m experiments.diagnose summary --out diag_out

``run`` trains ``--seeds`` vmapped seeds of Fig. 5's FetchReach arm ``--arm`` (``pe_off``:
``post_explore=0``; ``pe_on``: ``post_explore=1``; both on the flat transition ring that keeps
every transition, Fig. 5's PE off replay; the seeds are the sweep's, ``fold_in(fold_in(
key(0), 0), r)`` for repetition ``r``), evaluating every 1000 env steps as the sweep does, and
``--set KEY=VALUE`` overrides any other config field (a JSON value, e.g.
``--set updates_per_step=0.4``; ``--physics mjx`` adds ``("physics", "mjx")`` to
``task_options``). At each env-step count of ``--stops`` it saves
``<out>/<name>.stop<N>.npz`` with

* the evaluation curves so far (``m_*``: success, task success, entropy, grad steps, ...);
* full 50-step deterministic episodes toward the 125 evaluation goals and 100 goals of the
  task's own distribution (``ev_*``): distance to the goal after every step, actions, the
  actor's pre-``tanh`` outputs and the critic's ``Q(s, g, pi(s))`` along the way;
* a relabelled replay batch of 4096 transitions drawn as training draws them (``rb_*``):
  ``Q(s, g, a)``, the critic target, ``Q(s, g, pi(s))``, the actor's output and the distances
  of ``s`` and ``s'`` to the goal;
* the replay itself (``buf_*``: every transition so far, in order, with its episode's goal
  and the steps left to its episode's end), from which the training episodes' lengths, goals
  and outcomes are read.

``plot`` draws the figures of ``docs/diagnosis.md`` from those files; ``summary`` prints the
numbers it quotes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

TASK = "FetchReach-v4"
ARMS = {"pe_off": 0.0, "pe_on": 1.0}
N_OWN = 100  # episodes toward goals of the task's own distribution per probe
N_BATCH = 4096  # transitions in the replay probe
THRESH = 0.05  # FetchReach success threshold (m)


# --- config and seeds ---------------------------------------------------------------------


def make_config(arm: str, total_steps: int, overrides: dict):
    """Fig. 5's FetchReach config of ``arm`` on the transition ring, ``total_steps`` budget."""
    import pe_jax

    if arm not in ARMS:
        raise ValueError(f"--arm must be one of {sorted(ARMS)}, got {arm!r}")
    fields = dict(post_explore=ARMS[arm], replay="transitions", total_steps=total_steps)
    fields.update(overrides)
    return pe_jax.config(TASK, **fields)


def seed_keys(n: int, seed: int = 0, group: int = 0):
    """The sweep's run keys ``fold_in(fold_in(key(seed), group), r)``, ``r < n``."""
    import jax

    base = jax.random.key(seed)
    return jax.vmap(lambda r: jax.random.fold_in(jax.random.fold_in(base, group), r))(
        np.arange(n, dtype=np.uint32)
    )


def parse_set(items: list[str]) -> dict:
    """``["k=v", ...]`` to a dict, values parsed as JSON (lists become tuples)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            val = json.loads(v)
        except json.JSONDecodeError:
            val = v
        out[k] = _tuples(val)
    return out


def _tuples(v):
    """JSON lists to tuples, recursively (config fields are hashable)."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


# --- probes -------------------------------------------------------------------------------


def make_probe(config):
    """``probe(state, key) -> dict`` of arrays for one seed (vmap it over seeds)."""
    import jax
    import jax.numpy as jnp

    import envs
    from pe_jax import replay
    from pe_jax.agents import ddpg

    task = envs.make(config.task, **dict(config.task_options))
    gd = int(task.goal_dim)
    spec = ddpg.make_spec(
        config.hidden,
        int(task.observation_size),
        gd,
        int(task.action_size),
        config.clip_obs,
        config.clip_range,
        config.norm_eps,
    )
    box = ddpg.action_box(task.action_low, task.action_high)
    eval_goals = jnp.asarray(task.eval_goals, jnp.float32).reshape(-1, gd)
    n_set = eval_goals.shape[0]

    def actor_pre(agent, x):
        return spec.actor_net.apply(agent.actor, x)

    def episode(agent, key, goal, own):
        s0 = task.reset(key)
        g = jnp.where(own, s0.info["desired_goal"].astype(jnp.float32), goal)

        def step(s, _):
            x = ddpg.preprocess(spec, agent, s.obs, g)
            pre = actor_pre(agent, x)
            a = box.centre + box.scale * jnp.tanh(pre)
            q = ddpg.critic_apply(spec.critic_net, agent.critic, x, a, box)
            nxt = task.step(s, a)
            d = jnp.linalg.norm(nxt.info["achieved_goal"] - g)
            return nxt, (d, a, pre, q)

        _, (d, a, pre, q) = jax.lax.scan(step, s0, None, length=config.go_limit)
        d0 = jnp.linalg.norm(s0.info["achieved_goal"] - g)
        return g, d0, d, a, pre, q

    def probe(state, key):
        agent = state.agent
        k_ev, k_rb = jax.random.split(key)
        goals = jnp.concatenate([eval_goals, jnp.zeros((N_OWN, gd), jnp.float32)], 0)
        own = jnp.arange(n_set + N_OWN) >= n_set
        g, d0, d, a, pre, q = jax.vmap(lambda k, gg, o: episode(agent, k, gg, o))(
            jax.random.split(k_ev, n_set + N_OWN), goals, own
        )
        draw = replay.batch_sampler(state.buffer, N_BATCH, config.future_p, task.success)
        tr = draw(k_rb)
        batch = ddpg.make_batch(spec, agent, tr)
        q_data = ddpg.critic_apply(spec.critic_net, agent.critic, batch.x_tm1, tr.actions, box)
        y = ddpg.critic_target(spec, agent, batch, config.gamma, box)
        pre_b = actor_pre(agent, batch.x_tm1)
        pi_b = box.centre + box.scale * jnp.tanh(pre_b)
        q_pi = ddpg.critic_apply(spec.critic_net, agent.critic, batch.x_tm1, pi_b, box)
        return {
            "ev_goal": g,
            "ev_own": own,
            "ev_d0": d0,
            "ev_dist": d,
            "ev_action": a,
            "ev_pre": pre,
            "ev_q": q,
            "rb_q": q_data,
            "rb_y": y,
            "rb_r": tr.r,
            "rb_qpi": q_pi,
            "rb_pre": pre_b,
            "rb_pi": pi_b,
            "rb_action": tr.actions,
            "rb_d_before": jnp.linalg.norm(tr.obs[:, :gd] - tr.g, axis=-1),
            "rb_d_after": jnp.linalg.norm(tr.ag_next - tr.g, axis=-1),
        }

    return probe


# --- run ----------------------------------------------------------------------------------


def run(args) -> None:
    """Train, probing at each stop; one npz per stop."""
    import jax

    import pe_jax

    overrides = parse_set(args.set)
    if args.physics is not None:
        opts = dict(overrides.get("task_options", ()))
        opts["physics"] = args.physics
        overrides["task_options"] = tuple(sorted(opts.items()))
    stops = sorted(set(int(s) for s in args.stops))
    config = make_config(args.arm, stops[-1], overrides)
    if config.eval_every != 1000:
        raise ValueError("diagnose expects eval_every 1000 (the sweep's FetchReach interval)")
    bad = [s for s in stops if s % config.eval_every]
    if bad:
        raise ValueError(f"--stops must be multiples of eval_every {config.eval_every}: {bad}")
    tr = pe_jax.trainer(config)
    name = args.name or args.arm
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = seed_keys(args.seeds)

    init = jax.jit(jax.vmap(lambda k: tr.init(config, k)))
    interval = jax.jit(jax.vmap(lambda s: tr.run_evals(config, s, 1)), donate_argnums=0)
    probe = jax.jit(jax.vmap(make_probe(config)))
    state = init(keys)
    curves: dict[str, list] = {}
    t0 = time.time()
    for i in range(stops[-1] // config.eval_every):
        state, m = interval(state)
        m = jax.device_get(m)
        for k, v in m.items():
            curves.setdefault(k, []).append(np.asarray(v)[:, 0])
        print(
            f"[{name}] eval {i + 1}: env_steps {np.asarray(m['env_steps'])[:, 0].tolist()} "
            f"success {np.round(np.asarray(m['success'])[:, 0], 2).tolist()} "
            f"grad_steps {np.asarray(m['grad_steps'])[:, 0].tolist()} "
            f"({time.time() - t0:.0f} s)",
            flush=True,
        )
        if (i + 1) * config.eval_every in stops:
            probe_keys = jax.random.split(jax.random.key(args.probe_seed), args.seeds)
            p = jax.device_get(probe(state, probe_keys))
            buf = jax.device_get(state.buffer)
            n = int(np.max(np.asarray(buf.size)))
            rec = {f"m_{k}": np.stack(v, 1) for k, v in curves.items()}
            rec.update({k: np.asarray(v) for k, v in p.items()})
            for f in buf.data._fields:
                rec[f"buf_{f}"] = np.asarray(getattr(buf.data, f))[:, :n]
            rec["buf_size"] = np.asarray(buf.size)
            rec["counts"] = np.asarray(state.counts)
            rec["start_ag"] = np.asarray(_start_ag(config, probe_keys[0]))
            rec["goal_low"] = np.asarray(_task_attr(config, "goal_low"))
            rec["goal_high"] = np.asarray(_task_attr(config, "goal_high"))
            meta = dict(
                arm=args.arm,
                name=name,
                seeds=args.seeds,
                stop=(i + 1) * config.eval_every,
                overrides={k: v for k, v in overrides.items()},
                wall_s=time.time() - t0,
            )
            path = out / f"{name}.stop{(i + 1) * config.eval_every}.npz"
            tmp = path.with_suffix(".tmp.npz")
            np.savez_compressed(tmp, __meta__=json.dumps(meta), **rec)
            tmp.replace(path)
            print(f"[{name}] wrote {path}", flush=True)


def _task_attr(config, attr):
    import envs

    return getattr(envs.make(config.task, **dict(config.task_options)), attr)


def _start_ag(config, key):
    """The achieved goal at reset (FetchReach's gripper start: the same for every key)."""
    import envs

    task = envs.make(config.task, **dict(config.task_options))
    return task.reset(key).info["achieved_goal"]


# --- analysis (numpy only) ----------------------------------------------------------------


def load(out: Path) -> dict[tuple[str, int], dict]:
    """``{(name, stop): arrays}`` of every probe file under ``out``."""
    res = {}
    for p in sorted(out.glob("*.stop*.npz")):
        if p.name.endswith(".tmp.npz"):
            continue
        d = np.load(p, allow_pickle=False)
        meta = json.loads(str(d["__meta__"]))
        rec = {k: d[k] for k in d.files if k != "__meta__"}
        rec["meta"] = meta
        res[(meta["name"], int(meta["stop"]))] = rec
    return res


def episodes(rec: dict, seed: int) -> dict:
    """Training episodes of one seed from its replay rows (in order, none overwritten).

    Returns per episode: ``start`` (row = env steps before it), ``length``, ``go_len`` (steps to
    the first one within the threshold of the episode's goal; ``length`` if never), ``reached``,
    ``goal_dist`` (distance of its goal from the start position).
    """
    n = int(rec["buf_size"][seed])
    left = rec["buf_left"][seed, :n]
    ag = rec["buf_ag_next"][seed, :n]
    g = rec["buf_g"][seed, :n]
    prev = np.concatenate([[1], left[:-1]])
    starts = np.nonzero(prev == 1)[0]
    lengths = left[starts]
    hit = np.linalg.norm(ag - g, axis=-1) < THRESH
    ep_id = np.repeat(np.arange(len(starts)), lengths)[:n]
    first = np.full(len(starts), -1)
    idx = np.nonzero(hit)[0]
    # first hit per episode
    seen = {}
    for i in idx:
        e = ep_id[i]
        if e not in seen:
            seen[e] = i - starts[e] + 1
    for e, v in seen.items():
        first[e] = v
    reached = first > 0
    go_len = np.where(reached, first, lengths)
    goal_dist = np.linalg.norm(g[starts] - rec["start_ag"], axis=-1)
    return dict(start=starts, length=lengths, go_len=go_len, reached=reached, goal_dist=goal_dist)


def replay_own_goal(rec: dict) -> dict:
    """Per-seed shares of the replay's rows (with their episode's own goal, not relabelled)
    whose state is within the threshold of that goal (``inside``), and of rows that start
    inside and end outside (``exits``: the transitions that show leaving a goal costs)."""
    inside, exits = [], []
    for s in range(rec["buf_size"].shape[0]):
        n = int(rec["buf_size"][s])
        g = rec["buf_g"][s, :n]
        gd = g.shape[-1]
        d_before = np.linalg.norm(rec["buf_obs"][s, :n, :gd] - g, axis=-1)
        d_after = np.linalg.norm(rec["buf_ag_next"][s, :n] - g, axis=-1)
        inside.append(np.mean(d_before < THRESH))
        exits.append(np.mean((d_before < THRESH) & (d_after >= THRESH)))
    return dict(inside=np.array(inside), exits=np.array(exits))


def eval_stats(rec: dict) -> dict:
    """Per-seed statistics of the probe's 50-step deterministic episodes."""
    d = rec["ev_dist"]  # (S, G, T)
    inside = d < THRESH
    ever = inside.any(-1)
    last = inside[..., -1]
    T = d.shape[-1]
    first = np.where(ever, inside.argmax(-1) + 1, T + 1)
    own = rec["ev_own"][0]
    amax = np.abs(rec["ev_action"][..., :3]).max(-1)  # (S, G, T)
    out = {}
    for split, mask in (("set", ~own), ("own", own)):
        out[split] = dict(
            last=last[:, mask].mean(1),
            ever=ever[:, mask].mean(1),
            leave=(ever & ~last)[:, mask].mean(1),
            first=np.array(
                [
                    np.median(first[s, mask][ever[s, mask]]) if ever[s, mask].any() else np.nan
                    for s in range(d.shape[0])
                ]
            ),
            d_last=np.median(d[:, mask, -1], 1),
            d_min=np.median(d[:, mask].min(-1), 1),
            d_10=np.median(d[:, mask, 9], 1),
            out_late=(inside[..., 9] & ~last)[:, mask].mean(1),
            in_late=(~inside[..., 9] & last)[:, mask].mean(1),
            never=(~ever)[:, mask].mean(1),
            never_min_d=np.array(
                [
                    np.median(d[s, mask].min(-1)[~ever[s, mask]])
                    if (~ever[s, mask]).any()
                    else np.nan
                    for s in range(d.shape[0])
                ]
            ),
            fail_d_last=np.array(
                [
                    np.median(d[s, mask, -1][~last[s, mask]]) if (~last[s, mask]).any() else np.nan
                    for s in range(d.shape[0])
                ]
            ),
        )
    out["amax_inside"] = np.array(
        [amax[s][inside[s]].mean() if inside[s].any() else np.nan for s in range(d.shape[0])]
    )
    out["sat"] = (np.abs(rec["ev_action"][..., :3]) > 0.99).mean((1, 2, 3))
    return out


def replay_stats(rec: dict, gamma: float = 0.98) -> dict:
    """Per-seed statistics of the replay probe batch."""
    lo = -1.0 / (1.0 - gamma)
    q, y, qpi = rec["rb_q"], rec["rb_y"], rec["rb_qpi"]
    at_goal = rec["rb_d_before"] < THRESH
    return dict(
        q_mean=q.mean(1),
        q_min=q.min(1),
        q_max=q.max(1),
        q_out=((q > 0.0) | (q < lo)).mean(1),
        td=np.sqrt(((q - y) ** 2).mean(1)),
        qpi_mean=qpi.mean(1),
        sat=(np.abs(rec["rb_pi"][..., :3]) > 0.99).mean((1, 2)),
        pre_abs=np.abs(rec["rb_pre"][..., :3]).mean((1, 2)),
        pi_abs=np.abs(rec["rb_pi"][..., :3]).mean((1, 2)),
        at_goal=at_goal.mean(1),
        r0=(rec["rb_r"] == 0).mean(1),
    )


def fmt(x) -> str:
    """``mean [min, max]`` over seeds."""
    x = np.asarray(x, float)
    return f"{np.nanmean(x):.3g} [{np.nanmin(x):.3g}, {np.nanmax(x):.3g}]"


def summary(args) -> None:
    """Print the numbers of docs/diagnosis.md."""
    res = load(Path(args.out))
    for (name, stop), rec in sorted(res.items()):
        S = rec["ev_dist"].shape[0]
        print(f"== {name} @ {stop} env steps ({S} seeds) ==")
        m_s = rec["m_success"][:, -1]
        m_t = rec["m_task_success"][:, -1]
        env = rec["m_env_steps"][:, -1]
        gs = rec["m_grad_steps"][:, -1]
        print(f"  sweep eval success (last step)   {fmt(m_s)}   task success {fmt(m_t)}")
        print(f"  entropy {fmt(rec['m_entropy'][:, -1])}  grad steps/env step {fmt(gs / env)}")
        ev = eval_stats(rec)
        for split in ("set", "own"):
            e = ev[split]
            print(
                f"  [{split}] success last {fmt(e['last'])}  ever {fmt(e['ever'])}  "
                f"reach-then-leave {fmt(e['leave'])}  first-reach step {fmt(e['first'])}  "
                f"median final dist {fmt(e['d_last'])}"
            )
            print(
                f"        median dist: min {fmt(e['d_min'])} step 10 {fmt(e['d_10'])} "
                f"step 50 {fmt(e['d_last'])}; inside at 10, outside at 50 {fmt(e['out_late'])}; "
                f"outside at 10, inside at 50 {fmt(e['in_late'])}"
            )
            print(
                f"        never within threshold {fmt(e['never'])} (median closest approach "
                f"{fmt(e['never_min_d'])}); failures' median distance at step 50 "
                f"{fmt(e['fail_d_last'])}"
            )
        print(
            f"  |a| while inside threshold {fmt(ev['amax_inside'])}  "
            f"eval action saturation {fmt(ev['sat'])}"
        )
        rb = replay_stats(rec)
        print(
            f"  replay: Q mean {fmt(rb['q_mean'])} min {fmt(rb['q_min'])} max {fmt(rb['q_max'])}"
            f" outside [-50,0] {fmt(rb['q_out'])} TD rms {fmt(rb['td'])}"
        )
        print(
            f"  replay: |pi| {fmt(rb['pi_abs'])} |pre-tanh| {fmt(rb['pre_abs'])} "
            f"sat {fmt(rb['sat'])} s-at-goal {fmt(rb['at_goal'])} r=0 {fmt(rb['r0'])}"
        )
        ex = (rec["rb_d_before"] < THRESH) & (rec["rb_d_after"] >= THRESH)
        own_g = replay_own_goal(rec)
        print(
            f"  replayed batch: inside -> outside transitions {fmt(ex.mean(1))}; replay rows with "
            f"their own goal: state inside {fmt(own_g['inside'])}, inside -> outside "
            f"{fmt(own_g['exits'])}"
        )
        L, G, R, GD = [], [], [], []
        lo = max(0, stop - 1000)
        for s in range(S):
            ep = episodes(rec, s)
            w = (ep["start"] >= lo) & (ep["start"] > 0)
            L.append(ep["length"][w].mean())
            G.append(ep["go_len"][w].mean())
            R.append(ep["reached"][w].mean())
            GD.append(np.median(ep["goal_dist"][w]))
        print(
            f"  training episodes in the last 1000 steps: length {fmt(L)} go length {fmt(G)} "
            f"reached {fmt(R)} median goal distance from start {fmt(GD)}"
        )


def plot(args) -> None:
    """Figures of docs/diagnosis.md from the probe files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = load(Path(args.out))
    fig_dir = Path(args.figures)
    fig_dir.mkdir(parents=True, exist_ok=True)
    names = sorted({n for n, _ in res})
    colors = {"pe_off": "tab:orange", "pe_on": "tab:blue"}
    style = {}
    for i, n in enumerate(names):
        style[n] = colors.get(n, f"C{i + 2}")

    # 1. distance to goal over the 50 evaluation steps, per stop
    for name in names:
        stops = sorted(s for n, s in res if n == name)
        fig, axes = plt.subplots(1, len(stops), figsize=(4 * len(stops), 3.2), sharey=True)
        axes = np.atleast_1d(axes)
        for ax, stop in zip(axes, stops, strict=True):
            rec = res[(name, stop)]
            own = rec["ev_own"][0]
            d = rec["ev_dist"][:, ~own]  # (S, 125, T)
            t = np.arange(1, d.shape[-1] + 1)
            flat = d.reshape(-1, d.shape[-1])
            for q, a in ((50, 1.0), (25, 0.5), (75, 0.5), (90, 0.3)):
                ax.plot(
                    t,
                    np.percentile(flat, q, 0),
                    color=style[name],
                    alpha=a,
                    label=f"{q}th pct" if stop == stops[0] else None,
                )
            ax.axhline(THRESH, color="k", ls="--", lw=0.8)
            ax.set_title(f"{name}, {stop // 1000}k env steps")
            ax.set_xlabel("evaluation step")
            ax.set_yscale("log")
        axes[0].set_ylabel("distance to goal (m)")
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(fig_dir / f"distance_over_time_{name}.png", dpi=110)
        plt.close(fig)

    # 2. success last vs ever vs reach-then-leave over stops
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for name in names:
        stops = sorted(s for n, s in res if n == name)
        st = [eval_stats(res[(name, s)])["set"] for s in stops]
        x = np.array(stops) / 1000
        for key, ls in (("last", "-"), ("ever", ":")):
            y = np.array([e[key] for e in st])
            axes[0].errorbar(
                x,
                y.mean(1),
                yerr=y.std(1),
                ls=ls,
                marker="o",
                color=style[name],
                label=f"{name}: {'at step 50' if key == 'last' else 'at any step'}",
            )
        y = np.array([e["leave"] for e in st])
        axes[1].errorbar(x, y.mean(1), yerr=y.std(1), marker="o", color=style[name], label=name)
    axes[0].set_xlabel("env steps (k)")
    axes[0].set_ylabel("success on the 125 evaluation goals")
    axes[0].legend(fontsize=7)
    axes[1].set_xlabel("env steps (k)")
    axes[1].set_ylabel("reached, then outside at step 50")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(fig_dir / "reach_and_leave.png", dpi=110)
    plt.close(fig)

    # 3. success by goal distance from start, per stop
    fig, axes = plt.subplots(1, len(names), figsize=(4.5 * len(names), 3.4), squeeze=False)
    edges = np.array([0.0, 0.1, 0.15, 0.2, 0.3])
    for ax, name in zip(axes[0], names, strict=True):
        stops = sorted(s for n, s in res if n == name)
        for j, stop in enumerate(stops):
            rec = res[(name, stop)]
            own = rec["ev_own"][0]
            d0 = rec["ev_d0"][:, ~own]
            last = rec["ev_dist"][:, ~own, -1] < THRESH
            b = np.digitize(d0, edges) - 1
            y = [last[b == k].mean() if (b == k).any() else np.nan for k in range(len(edges) - 1)]
            ax.plot(
                range(len(y)),
                y,
                marker="o",
                label=f"{stop // 1000}k",
                alpha=0.4 + 0.6 * (j + 1) / len(stops),
                color=style[name],
            )
        ax.set_xticks(range(len(edges) - 1))
        ax.set_xticklabels([f"{a:.2f}-{b:.2f}" for a, b in zip(edges[:-1], edges[1:])])
        ax.set_xlabel("goal distance from the start (m)")
        ax.set_ylabel("success at step 50")
        ax.set_title(name)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(fig_dir / "success_by_distance.png", dpi=110)
    plt.close(fig)

    # 4. training goals' distance from the start, and episode lengths, over training
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for name in names:
        last_stop = max(s for n, s in res if n == name)
        rec = res[(name, last_stop)]
        S = rec["ev_dist"].shape[0]
        bins = np.arange(0, last_stop + 1, 1000)
        gd50, gd90, len_all = [], [], []
        for s in range(S):
            ep = episodes(rec, s)
            k = np.digitize(ep["start"], bins) - 1
            win = [(k == i) & (ep["start"] > 0) for i in range(len(bins) - 1)]
            gd50.append([np.median(ep["goal_dist"][w]) for w in win])
            gd90.append([np.percentile(ep["goal_dist"][w], 90) for w in win])
            len_all.append([ep["length"][w].mean() for w in win])
        x = (bins[:-1] + 500) / 1000
        axes[0].plot(x, np.mean(gd50, 0), marker=".", color=style[name], label=f"{name}: median")
        axes[0].plot(x, np.mean(gd90, 0), ls=":", color=style[name], label=f"{name}: 90th pct")
        axes[1].plot(x, np.mean(len_all, 0), marker=".", color=style[name], label=name)
        own = rec["ev_own"][0]
        ev_d = rec["ev_d0"][0, ~own]
    axes[0].axhline(np.median(ev_d), color="k", ls="--", lw=0.8, label="evaluation goals: median")
    axes[0].set_xlabel("env steps (k)")
    axes[0].set_ylabel("training goals: distance from start (m)")
    axes[1].set_xlabel("env steps (k)")
    axes[1].set_ylabel("mean training episode length (steps)")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(fig_dir / "training_episodes.png", dpi=110)
    plt.close(fig)

    # 5. evaluation curves (with the recorded Fig. 5 FetchReach curves, if given)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    rec_dir = Path(args.recorded) if args.recorded else None
    if rec_dir is not None and rec_dir.is_dir():
        for arm, color in (("pe_off", "tab:orange"), ("pe_on", "tab:blue")):
            files = sorted(rec_dir.glob(f"{TASK}__{arm}*.npz"))
            if not files:
                continue
            succ = np.concatenate([np.load(f)["success"] for f in files], 0)
            env = np.concatenate([np.load(f)["env_steps"] for f in files], 0)
            axes[0].plot(
                env.mean(0) / 1000,
                succ.mean(0),
                color=color,
                ls="--",
                lw=1,
                label=f"{arm}, recorded Fig. 5 ({succ.shape[0]} seeds)",
            )
    for name in names:
        last_stop = max(s for n, s in res if n == name)
        rec = res[(name, last_stop)]
        x = rec["m_env_steps"].mean(0) / 1000
        S = rec["m_success"].shape[0]
        axes[0].plot(
            x, rec["m_success"].mean(0), color=style[name], marker=".", label=f"{name} ({S} seeds)"
        )
        axes[1].plot(
            x,
            rec["m_grad_steps"].mean(0) / rec["m_env_steps"].mean(0),
            color=style[name],
            marker=".",
            label=name,
        )
    axes[0].set_ylabel("success (evaluation goals)")
    axes[1].set_ylabel("gradient steps / env step (cumulative)")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.set_xlabel("env steps (k)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(fig_dir / "curves.png", dpi=110)
    plt.close(fig)
    print(f"figures in {fig_dir}")


def main(argv: list[str] | None = None) -> None:
    """Command line: ``run``, ``plot`` or ``summary``."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.diagnose",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train and probe")
    r.add_argument("--arm", default="pe_off", choices=sorted(ARMS))
    r.add_argument("--seeds", type=int, default=3)
    r.add_argument(
        "--probe-seed", type=int, default=1, help="seed of the probes' evaluation episodes"
    )
    r.add_argument("--stops", type=int, nargs="+", default=[3000, 10000, 20000])
    r.add_argument("--out", default="diag_out")
    r.add_argument("--name", default=None, help="file prefix (default: the arm)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    r.add_argument(
        "--physics",
        default=None,
        help="FetchReach physics (envs.make's physics=: 'mjx', 'warp', 'c' or 'auto'); default: "
        "the task's",
    )
    p = sub.add_parser("plot", help="figures from the probe files")
    p.add_argument("--out", default="diag_out")
    p.add_argument("--figures", default="docs/figures/diagnosis")
    p.add_argument(
        "--recorded",
        default="docs/recorded/sweep/fig5",
        help="folder of the recorded Fig. 5 results drawn for reference ('' for none)",
    )
    s = sub.add_parser("summary", help="print the numbers")
    s.add_argument("--out", default="diag_out")
    args = ap.parse_args(argv)
    {"run": run, "plot": plot, "summary": summary}[args.cmd](args)


if __name__ == "__main__":
    main(sys.argv[1:])
