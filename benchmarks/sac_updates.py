"""SAC update throughput: gradient updates/s of ``lt_sac.sac.sac_update`` against the matmul
roofline and against brax's SAC, plus the cost of one replay insert into a full buffer.

Everything below is measured in one process, in one run, with the cells interleaved (every
repeat visits every cell once, round robin), so that background load on the machine hits all of
them alike. Each cell is compiled ahead of time (``lower().compile()``, compile time reported
apart), called once untimed, then timed ``--repeats`` times; a repeat is as many back-to-back
calls as fill ``--min-time`` seconds (the carry is donated from call to call) and the figure
reported is the median over repeats (min and max are in the JSON).

What is timed
-------------
roofline
    ``jax.jit(a @ b)`` on float32 (n, n) matrices, n in ``--matmul-sizes``; GFLOP/s = 2 n^3 / t.
    The roofline is the best of those sizes (the achievable matmul rate of this CPU in this run).
    The same rate at the update's own shapes ((256, 256) @ (256, 256)) is reported for reference.
update loop, ours (the trainer's inner loop)
    ``jax.jit(lax.scan)`` of ``--updates`` iterations of exactly what ``lt_sac.trainer``'s
    ``update`` does: split the key, ``replay_sample`` a batch of 256 from a full 100 k
    ``ReplayBuffer`` (obs 45, action 2), ``sac_update`` (critics, actor, temperature, Polyak);
    the diagnostics are averaged over the scan as the trainer does. Params, optimiser state and
    key are the donated carry; the buffer is a read-only argument (as in the trainer, where it is
    constant during the inner scan).
update loop, brax
    The same harness around brax 0.14.2's own SAC pieces: ``sac_networks.make_sac_networks``,
    ``sac_losses.make_losses``, ``gradients.gradient_update_fn`` and ``optax.adam``, assembled
    into ``sgd_step`` line for line as in ``brax/training/agents/sac/train.py`` (that function is a
    closure inside ``train()`` and not importable; only ``pmap_axis_name`` is None since there is
    no pmap here), preceded by ``UniformSamplingQueue.sample`` of 256 from a full 100 k buffer, as
    ``training_step`` does with ``grad_updates_per_step=1``. The buffer state is in the donated
    carry (its sampling key changes).
train loop (context, not a target)
    Whole training iterations on scenario (a) (``fast`` env options), 16 envs, one update per
    iteration, with the buffer in two states: "filling" (capacity 100 k after a 2,000-step
    prefill, so never full while timed) and "full" (capacity ``--loop-full-capacity``, 100 k,
    prefilled to the brim with random actions, so every insert goes into a full buffer, as in the
    long run of any training). Ours is ``make_trainer(...).chunk`` (jitted, donated) over
    ``--loop-iterations`` iterations (``learning_starts`` = the prefill); brax is
    ``brax.training.agents.sac.train`` with ``num_envs=16, grad_updates_per_step=1,
    min_replay_size=<prefill>, max_replay_size=<capacity>, num_evals=3``, i.e. two training epochs of
    ``--loop-iterations`` training steps each; its rate is the ``training/sps`` that brax itself
    reports for the second epoch (the first includes the compile), divided by 16 env steps per
    update. These cells run one after another (brax's ``train()`` is one call), not interleaved,
    so they are more exposed to changes of the machine's load than the cells above.
    brax 0.14.2's ``_init_training_state`` calls ``jax.device_put_replicated``, which
    jax 0.10 removed: this script restores it (``_restore_device_put_replicated``: stack the
    tree on a new leading device axis and ``device_put`` it) only when it is missing. NavEnv's
    ``step`` returns a fresh ``info`` dict, dropping the keys brax's ``EpisodeWrapper`` /
    ``AutoResetWrapper`` store there, so the brax env is ``NavEnv`` inside a three-line wrapper
    (``KeepInfo``) that merges the previous ``info`` / ``metrics`` keys back; brax's standard
    ``envs.training.wrap`` goes on top (its auto-reset runs on top of NavEnv's own).
insert into a full buffer
    ``jax.jit(lax.scan)`` over ``--inserts`` inserts of a batch of ``--insert-batch`` transitions
    (16 = the ``fast`` preset's envs; obs 45, action 2: 95 floats per transition on both sides),
    the buffer being the donated carry, starting and staying full. Ours: ``replay_insert``
    (scatter at ``(index + arange(n)) % capacity``). brax: ``UniformSamplingQueue.insert``, which
    once full rolls the whole buffer (``jnp.roll``) before every insert. Reported: ms per insert at
    each ``--buffer-sizes`` capacity.

FLOPs of one SAC update (counted analytically, matmuls only)
------------------------------------------------------------
A dense layer ``in -> out`` on a batch of B costs ``2 B in out`` FLOPs forward; its backward
costs ``2 B in out`` for the weight gradient plus ``2 B in out`` for the input gradient (the input
gradient of a first layer, whose input is data, is never formed). With obs size O, action size
A, hidden widths h_1..h_k, the actor is ``O -> h.. -> 2A`` (mean, log std) and each of the twin
critics is ``O + A -> h.. -> 1``. Let ``F_pi = sum_l 2 in_l out_l`` over the actor's layers and
``F_q`` the same for one critic, ``L_pi = 2 O h_1`` and ``L_q = 2 (O + A) h_1`` their first
layers. Per sample, ``sac_update`` runs:

===========================================  =========================
target: actor forward on s'                  F_pi
target: twin target critics forward on s'    2 F_q
critic loss: twin critics forward            2 F_q
critic loss: backward (weights + inputs)     2 F_q + (2 F_q - 2 L_q)
actor loss: actor forward                    F_pi
actor loss: twin critics forward             2 F_q
actor loss: critic backward (inputs only)    2 F_q
actor loss: actor backward                   F_pi + (F_pi - L_pi)
===========================================  =========================

total ``4 F_pi + 12 F_q - L_pi - 2 L_q`` per sample, times B. At O = 45, A = 2, hidden 256 x 2,
B = 256: F_pi = 156,160, F_q = 155,648, total 2,421,248 x 256 = 0.620 GFLOP per update; at
64 x 2: 54.3 MFLOP. (DESIGN's "about 0.8 GFLOP" is a rougher count: three passes per
differentiated network.) Elementwise work (activations, tanh-Gaussian, Adam over ~0.24 M
parameters, Polyak) is not counted: it is under 2% of the total at hidden 256. XLA's own
``cost_analysis()`` of one compiled ``sac_update`` (all ops) is reported next to the analytic
figure as a check. % of roofline = analytic FLOPs x updates/s / roofline GFLOP/s.

Targets (reported, not asserted): ours >= 80% of the roofline at hidden 256; ours >= 1.3 x
brax's updates/s (update loop, both sizes); the full-buffer insert cost of ours independent of
the buffer size (largest / smallest capacity <= 1.5 x).

    /work/venv/bin/python benchmarks/sac_updates.py            # full, ~15 min on 2 busy cores
    /work/venv/bin/python benchmarks/sac_updates.py --quick    # smoke (64 wide only), ~3 min

``--no-brax`` skips the brax cells, ``--no-train-loop`` the train-loop cells, ``--report JSON``
re-prints a saved result. The tables show the median repeat and the fastest ("best"); under
other load on the CPUs the fastest repeat is the closer estimate of the machine's speed, but the
targets are judged on the medians. Output: a table on
stdout, JSON at ``benchmarks/results/sac_updates.json`` (``--out``).
"""
from __future__ import annotations

import argparse
from _common import int_list  # benchmarks/ is on sys.path when run as a script
import functools
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout without an editable install
    sys.path.insert(0, str(ROOT))

DEFAULT_OUT = ROOT / "benchmarks" / "results" / "sac_updates.json"
OBS, ACT = 45, 2
FULL = dict(hidden=(256, 64), batch=256, updates=(200, 500), repeats=5, min_time=1.0,
            matmul_sizes=(1024, 2048), buffer_sizes=(100_000, 1_000_000), inserts=(2000, 20),
            insert_batch=16, loop_iterations=500, sample_buffer=100_000,
            loop_full_capacity=100_000)
QUICK = dict(hidden=(64,), batch=256, updates=(50,), repeats=2, min_time=0.1,
             matmul_sizes=(1024,), buffer_sizes=(10_000, 100_000), inserts=(200, 10),
             insert_batch=16, loop_iterations=40, sample_buffer=10_000,
            loop_full_capacity=10_000)
TARGET_ROOFLINE = 0.80
TARGET_VS_BRAX = 1.3
TARGET_INSERT_RATIO = 1.5


# ------------------------------------------------------------------------------------ FLOPs
def update_flops(obs: int, act: int, hidden: tuple, batch: int) -> dict:
    """Analytic matmul FLOPs of one ``sac_update`` (see the module docstring)."""
    def dense(sizes):
        return sum(2 * a * b for a, b in zip(sizes[:-1], sizes[1:]))

    f_pi = dense((obs, *hidden, 2 * act))
    f_q = dense((obs + act, *hidden, 1))
    l_pi, l_q = 2 * obs * hidden[0], 2 * (obs + act) * hidden[0]
    per_sample = 4 * f_pi + 12 * f_q - l_pi - 2 * l_q
    return dict(per_update=per_sample * batch, per_sample=per_sample, actor_forward=f_pi,
                critic_forward=f_q)


# ------------------------------------------------------------------------------------ harness
class Cell:
    """One timed thing: ``call(carry) -> carry`` (compiled, donating), ``ops`` per call."""

    def __init__(self, name: str, call, carry, ops: int, compile_s: float, **meta):
        self.name, self.call, self.carry, self.ops, self.compile_s = name, call, carry, ops, compile_s
        self.meta = meta
        self.per_op, self.cpu_share, self.load = [], [], []
        self.calls = 1
        self.error = None

    def warm(self, min_time: float) -> None:
        t0 = time.perf_counter()
        self.carry = jax.block_until_ready(self.call(self.carry))
        self.warm_s = time.perf_counter() - t0
        self.calls = max(1, math.ceil(min_time / max(self.warm_s, 1e-6)))

    def repeat(self) -> None:
        load0, cpu0, t0 = os.getloadavg()[0], time.process_time(), time.perf_counter()
        for _ in range(self.calls):
            self.carry = self.call(self.carry)
        jax.block_until_ready(self.carry)
        dt = time.perf_counter() - t0
        self.per_op.append(dt / (self.calls * self.ops))
        # This process's CPU seconds per wall second (about the cores it got) and the 1-min load
        # average: other work on the machine shows up as a low cpu_share at a high load.
        self.cpu_share.append((time.process_time() - cpu0) / dt)
        self.load.append((load0, os.getloadavg()[0]))

    def result(self) -> dict:
        if self.error:
            return dict(name=self.name, error=self.error, **self.meta)
        per = sorted(self.per_op)
        return dict(name=self.name, seconds_per_op=statistics.median(per), seconds_per_op_min=per[0],
                    seconds_per_op_max=per[-1], rate_per_s=1.0 / statistics.median(per),
                    ops_per_call=self.ops, calls_per_repeat=self.calls, compile_s=self.compile_s,
                    warmup_s=self.warm_s, cpu_share=statistics.median(self.cpu_share),
                    loadavg_1min=[min(x[0] for x in self.load), max(x[1] for x in self.load)],
                    **self.meta)


def fresh(tree):
    """A copy of ``tree`` with every leaf in its own buffer: a donated carry must not hold one
    buffer twice (``sac_init`` and brax's init both set the target critics to the critics' arrays)."""
    return jax.tree_util.tree_map(lambda x: jnp.array(x, copy=True), tree)


def compiled(fn, *args, donate=(0,)):
    t0 = time.perf_counter()
    c = jax.jit(fn, donate_argnums=donate).lower(*args).compile()
    return c, time.perf_counter() - t0


def run_cells(cells: list, repeats: int, min_time: float, label: str) -> None:
    live = []
    for c in cells:
        if c.error:
            continue
        try:
            c.warm(min_time)
            live.append(c)
        except Exception as exc:  # keep the other cells
            c.error = f"{type(exc).__name__}: {exc}"
            print(f"  {c.name}: warm-up failed: {c.error}", flush=True)
    for r in range(repeats):
        for c in live:
            c.repeat()
        print(f"  {label}: repeat {r + 1}/{repeats} done", flush=True)


# ------------------------------------------------------------------------------------ roofline
def matmul_cell(n: int) -> Cell:
    ka, kb = jax.random.split(jax.random.key(n))
    a = jax.random.normal(ka, (n, n), jnp.float32)
    b = jax.random.normal(kb, (n, n), jnp.float32)
    # carry = (a, b): each call computes a @ b and feeds a scaled copy back as `a`, so XLA
    # cannot skip a call and the values stay bounded.
    def step(carry):
        a, b = carry
        c = a @ b
        return c * (1.0 / jnp.sqrt(jnp.float32(n))) , b
    call, cs = compiled(step, (a, b))
    return Cell(f"matmul {n}", call, (a, b), 1, cs, kind="matmul", n=n, flops=2 * n ** 3)


# ------------------------------------------------------------------------------------ ours
def transition_example():
    z = jnp.zeros(())
    return {"obs": jnp.zeros(OBS), "action": jnp.zeros(ACT), "reward": z, "next_obs": jnp.zeros(OBS),
            "terminated": z, "truncated": z}


def random_transitions(key, n: int) -> dict:
    k = jax.random.split(key, 5)
    return {"obs": jax.random.normal(k[0], (n, OBS)),
            "action": jax.random.uniform(k[1], (n, ACT), minval=-1, maxval=1),
            "reward": jax.random.normal(k[2], (n,)),
            "next_obs": jax.random.normal(k[3], (n, OBS)),
            "terminated": (jax.random.uniform(k[4], (n,)) < 0.01).astype(jnp.float32),
            "truncated": jnp.zeros((n,), jnp.float32)}


def full_ours_buffer(capacity: int, key):
    from lt_sac.replay import ReplayBuffer

    data = jax.jit(random_transitions, static_argnums=1)(key, capacity)
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.asarray(capacity, jnp.int32))


def ours_update_cell(hidden: tuple, batch: int, updates: int, capacity: int) -> tuple[Cell, dict]:
    from lt_sac.config import make_config
    from lt_sac.replay import replay_sample
    from lt_sac.sac import gaussian_agent, sac_init, sac_update

    hyper = make_config("fast").hyper()
    agent = gaussian_agent(OBS, ACT, hidden)
    params, opt = sac_init(jax.random.key(0), agent, OBS, ACT, hidden, hyper)
    buffer = full_ours_buffer(capacity, jax.random.key(1))
    target_entropy = -float(ACT)

    def loop(carry, buffer, hyper):  # lt_sac.trainer's inner `update` scan, verbatim in effect
        params, opt, key = carry
        key, k_upd = jax.random.split(key)

        def update(c, k):
            params, opt = c
            k_batch, k_loss = jax.random.split(k)
            b = replay_sample(buffer, k_batch, batch)
            params, opt, diag = sac_update(params, opt, b, k_loss, hyper, agent, target_entropy, None)
            return (params, opt), diag

        (params, opt), diag = jax.lax.scan(update, (params, opt), jax.random.split(k_upd, updates))
        return (params, opt, key), {k: jnp.mean(v) for k, v in diag.items()}

    carry = fresh((params, opt, jax.random.key(2)))
    c, cs = compiled(loop, carry, buffer, hyper)
    # XLA's count for one update (all ops), as a check of the analytic count.
    one = jax.jit(lambda p, o, b, k: sac_update(p, o, b, k, hyper, agent, target_entropy))
    b0 = jax.tree_util.tree_map(lambda d: d[:batch], buffer.data)
    xla = _xla_flops(one, params, opt, b0, jax.random.key(3))
    cell = Cell(f"ours {hidden[0]}x{len(hidden)}", lambda cr: c(cr, buffer, hyper)[0], carry,
                updates, cs, kind="update", impl="ours", hidden=list(hidden), batch=batch,
                buffer_capacity=capacity)
    return cell, dict(xla_flops_per_update=xla)


def _xla_flops(fn, *args):
    try:
        ca = fn.lower(*args).compile().cost_analysis()
        ca = ca[0] if isinstance(ca, (list, tuple)) else ca
        return float(ca.get("flops")) if ca and "flops" in ca else None
    except Exception:
        return None


# ------------------------------------------------------------------------------------ brax
def _restore_device_put_replicated() -> bool:
    """brax 0.14.2's SAC calls ``jax.device_put_replicated``, removed in jax 0.10: put it back
    (a tree with a new leading axis of len(devices), on the first device). True if patched."""
    if hasattr(jax, "device_put_replicated"):
        return False

    def device_put_replicated(x, devices):
        stacked = jax.tree_util.tree_map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
        return jax.device_put(stacked, devices[0])

    jax.device_put_replicated = device_put_replicated
    return True


def brax_dummy_transition():
    from brax.training import types

    dummy_obs, dummy_action = jnp.zeros((OBS,)), jnp.zeros((ACT,))
    return types.Transition(observation=dummy_obs, action=dummy_action, reward=0.0, discount=0.0,
                            next_observation=dummy_obs,
                            extras={"state_extras": {"truncation": 0.0}, "policy_extras": {}})


def brax_transitions(key, n: int):
    from brax.training import types

    t = random_transitions(key, n)
    return types.Transition(observation=t["obs"], action=t["action"], reward=t["reward"],
                            discount=1.0 - t["terminated"], next_observation=t["next_obs"],
                            extras={"state_extras": {"truncation": t["truncated"]},
                                    "policy_extras": {}})


def full_brax_buffer(capacity: int, batch: int, key):
    from brax.training import replay_buffers

    rb = replay_buffers.UniformSamplingQueue(max_replay_size=capacity,
                                             dummy_data_sample=brax_dummy_transition(),
                                             sample_batch_size=batch)
    state = rb.init(jax.random.key(7))
    flat = jax.jit(lambda k: rb._flatten_fn(brax_transitions(k, capacity)))(key)
    assert flat.shape == state.data.shape, (flat.shape, state.data.shape)
    state = state.replace(data=flat, insert_position=jnp.asarray(capacity, jnp.int32),
                          sample_position=jnp.zeros((), jnp.int32))
    return rb, state


def brax_update_cell(hidden: tuple, batch: int, updates: int, capacity: int,
                     lr: float = 1e-3, discounting: float = 0.99, tau: float = 0.005) -> Cell:
    import optax
    from brax.training import gradients, types
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.sac import losses as sac_losses
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac.train import TrainingState

    sac_network = sac_networks.make_sac_networks(observation_size=OBS, action_size=ACT,
                                                 preprocess_observations_fn=lambda x, y: x,
                                                 hidden_layer_sizes=hidden)
    alpha_optimizer = optax.adam(learning_rate=3e-4)
    policy_optimizer = optax.adam(learning_rate=lr)
    q_optimizer = optax.adam(learning_rate=lr)
    alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
        sac_network=sac_network, reward_scaling=1.0, discounting=discounting, action_size=ACT)
    alpha_update = gradients.gradient_update_fn(alpha_loss, alpha_optimizer, pmap_axis_name=None)
    critic_update = gradients.gradient_update_fn(critic_loss, q_optimizer, pmap_axis_name=None)
    actor_update = gradients.gradient_update_fn(actor_loss, policy_optimizer, pmap_axis_name=None)

    # brax/training/agents/sac/train.py, sgd_step, line for line.
    def sgd_step(carry, transitions):
        training_state, key = carry
        key, key_alpha, key_critic, key_actor = jax.random.split(key, 4)
        alpha_loss, alpha_params, alpha_optimizer_state = alpha_update(
            training_state.alpha_params, training_state.policy_params,
            training_state.normalizer_params, transitions, key_alpha,
            optimizer_state=training_state.alpha_optimizer_state)
        alpha = jnp.exp(training_state.alpha_params)
        critic_loss, q_params, q_optimizer_state = critic_update(
            training_state.q_params, training_state.policy_params,
            training_state.normalizer_params, training_state.target_q_params, alpha, transitions,
            key_critic, optimizer_state=training_state.q_optimizer_state)
        actor_loss, policy_params, policy_optimizer_state = actor_update(
            training_state.policy_params, training_state.normalizer_params,
            training_state.q_params, alpha, transitions, key_actor,
            optimizer_state=training_state.policy_optimizer_state)
        new_target_q_params = jax.tree_util.tree_map(lambda x, y: x * (1 - tau) + y * tau,
                                                     training_state.target_q_params, q_params)
        metrics = {"critic_loss": critic_loss, "actor_loss": actor_loss, "alpha_loss": alpha_loss,
                   "alpha": jnp.exp(alpha_params)}
        new_training_state = TrainingState(
            policy_optimizer_state=policy_optimizer_state, policy_params=policy_params,
            q_optimizer_state=q_optimizer_state, q_params=q_params,
            target_q_params=new_target_q_params,
            gradient_steps=training_state.gradient_steps + 1,
            env_steps=training_state.env_steps, alpha_optimizer_state=alpha_optimizer_state,
            alpha_params=alpha_params, normalizer_params=training_state.normalizer_params)
        return (new_training_state, key), metrics

    # brax's _init_training_state, without the replication.
    key_policy, key_q = jax.random.split(jax.random.PRNGKey(0))
    log_alpha = jnp.asarray(0.0, dtype=jnp.float32)
    policy_params = sac_network.policy_network.init(key_policy)
    q_params = sac_network.q_network.init(key_q)
    ts = TrainingState(
        policy_optimizer_state=policy_optimizer.init(policy_params), policy_params=policy_params,
        q_optimizer_state=q_optimizer.init(q_params), q_params=q_params, target_q_params=q_params,
        gradient_steps=types.UInt64(hi=0, lo=0), env_steps=types.UInt64(hi=0, lo=0),
        alpha_optimizer_state=alpha_optimizer.init(log_alpha), alpha_params=log_alpha,
        normalizer_params=running_statistics.init_state(specs.Array((OBS,), jnp.dtype("float32"))))
    rb, buf = full_brax_buffer(capacity, batch, jax.random.key(1))

    def loop(carry):  # training_step minus the env step: sample, then the scanned sgd_step
        def one(c, _):
            ts, key, buf = c
            buf, transitions = rb.sample(buf)
            (ts, key), metrics = sgd_step((ts, key), transitions)
            return (ts, key, buf), metrics

        carry, metrics = jax.lax.scan(one, carry, None, updates)
        return carry, jax.tree_util.tree_map(jnp.mean, metrics)

    carry = fresh((ts, jax.random.PRNGKey(2), buf))
    c, cs = compiled(loop, carry)
    return Cell(f"brax {hidden[0]}x{len(hidden)}", lambda cr: c(cr)[0], carry, updates, cs,
                kind="update", impl="brax", hidden=list(hidden), batch=batch,
                buffer_capacity=capacity)


# ------------------------------------------------------------------------------------ train loop
def ours_train_loop(hidden: tuple, iterations: int, repeats: int, capacity: int = 100_000,
                    prefill: int = 2_000) -> dict:
    from lt_sac.config import make_config
    from lt_sac.trainer import make_trainer

    cfg = make_config("fast", hidden=tuple(hidden), chunk_iterations=iterations,
                      buffer_size=capacity, num_envs=16, learning_starts=prefill,
                      total_steps=max(200_000, prefill))
    trainer = make_trainer(cfg)
    hyper = cfg.hyper()
    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(trainer.init)(jax.random.key(0), hyper))
    init_s = time.perf_counter() - t0
    chunk, cs = compiled(trainer.chunk, state, hyper)
    times = []
    state, _ = chunk(state, hyper)  # warm-up
    jax.block_until_ready(state)
    load0 = os.getloadavg()[0]
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, m = chunk(state, hyper)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    s = statistics.median(times)
    return dict(impl="ours", hidden=list(hidden), num_envs=16, iterations_per_call=iterations,
                updates_per_s=iterations / s, env_steps_per_s=16 * iterations / s,
                seconds_per_call=s, compile_s=cs, init_s=init_s, repeats=repeats,
                buffer_capacity=capacity, prefill_env_steps=cfg.prefill_iterations * 16,
                buffer="full" if cfg.prefill_iterations * 16 >= capacity else "filling",
                loadavg_1min=[load0, os.getloadavg()[0]],
                note="make_trainer(fast, scenario a).chunk: env step + insert + sample + update")


def brax_train_loop(hidden: tuple, iterations: int, capacity: int = 100_000,
                    prefill: int = 2_000) -> dict:
    from brax.envs.base import Wrapper
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac_train

    import envs
    from lt_sac.config import make_config

    class KeepInfo(Wrapper):
        """NavEnv.step builds a fresh info/metrics dict; keep the keys brax's wrappers add."""

        def step(self, state, action):
            n = self.env.step(state, action)
            return n.replace(info={**state.info, **n.info}, metrics={**state.metrics, **n.metrics})

    patched = _restore_device_put_replicated()
    cfg = make_config("fast")
    raw = envs.make("a", **cfg.env_options())
    epochs = []

    def progress(step, metrics):
        epochs.append(dict(env_steps=int(step), wall=time.perf_counter(),
                           sps=float(metrics.get("training/sps", float("nan"))),
                           walltime=float(metrics.get("training/walltime", float("nan")))))

    num_envs = 16
    prefill_env_steps = -(-prefill // num_envs) * num_envs
    num_timesteps = prefill_env_steps + 2 * num_envs * iterations
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    sac_train.train(environment=KeepInfo(raw), num_timesteps=num_timesteps,
                    episode_length=raw.config.max_steps, num_envs=num_envs, num_eval_envs=16,
                    learning_rate=1e-3, discounting=0.99, seed=0, batch_size=256, num_evals=3,
                    tau=0.005, min_replay_size=prefill, max_replay_size=capacity,
                    grad_updates_per_step=1,
                    network_factory=functools.partial(sac_networks.make_sac_networks,
                                                      hidden_layer_sizes=tuple(hidden)),
                    progress_fn=progress)
    total = time.perf_counter() - t0
    train_epochs = [e for e in epochs if e["env_steps"] > 0]
    if len(train_epochs) < 2:
        raise RuntimeError(f"brax reported {len(train_epochs)} training epochs, expected 2")
    sps = train_epochs[1]["sps"]
    first_s = 2 * num_envs * iterations / 2 / train_epochs[0]["sps"]
    return dict(impl="brax", hidden=list(hidden), num_envs=num_envs,
                iterations_per_call=iterations, updates_per_s=sps / num_envs, env_steps_per_s=sps,
                seconds_per_call=iterations * num_envs / sps,
                first_epoch_s_with_compile=first_s, total_train_call_s=total,
                buffer_capacity=capacity, prefill_env_steps=prefill_env_steps,
                buffer="full" if prefill_env_steps >= capacity else "filling",
                device_put_replicated_patched=patched,
                loadavg_1min=[load0, os.getloadavg()[0]],
                note="brax.training.agents.sac.train, 2nd epoch's training/sps / 16")


# ------------------------------------------------------------------------------------ inserts
def ours_insert_cell(capacity: int, inserts: int, n: int) -> Cell:
    from lt_sac.replay import replay_insert

    buf = full_ours_buffer(capacity, jax.random.key(capacity))
    xs = jax.jit(lambda k: jax.vmap(lambda kk: random_transitions(kk, n))(jax.random.split(k, inserts)))(
        jax.random.key(5))

    def loop(buf, xs):
        return jax.lax.scan(lambda b, x: (replay_insert(b, x), None), buf, xs)[0]

    c, cs = compiled(loop, buf, xs)
    return Cell(f"ours insert {capacity}", lambda b: c(b, xs), buf, inserts, cs, kind="insert",
                impl="ours", capacity=capacity, batch=n,
                buffer_mb=sum(x.nbytes for x in jax.tree_util.tree_leaves(buf.data)) / 2 ** 20)


def brax_insert_cell(capacity: int, inserts: int, n: int) -> Cell:
    rb, buf = full_brax_buffer(capacity, 256, jax.random.key(capacity))
    xs = jax.jit(lambda k: jax.vmap(lambda kk: brax_transitions(kk, n))(jax.random.split(k, inserts)))(
        jax.random.key(5))

    def loop(buf, xs):
        return jax.lax.scan(lambda b, x: (rb.insert(b, x), None), buf, xs)[0]

    c, cs = compiled(loop, buf, xs)
    return Cell(f"brax insert {capacity}", lambda b: c(b, xs), buf, inserts, cs, kind="insert",
                impl="brax", capacity=capacity, batch=n, buffer_mb=buf.data.nbytes / 2 ** 20)


# ------------------------------------------------------------------------------------ report
def build(args) -> dict:
    t_start = time.perf_counter()
    meta = dict(jax=jax.__version__, device=str(jax.devices()[0]), backend=jax.default_backend(),
                cpu_count=os.cpu_count(), python=platform.python_version(),
                machine=platform.machine(), processor=_cpu_model(), commit=git_commit(),
                date=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                argv=sys.argv[1:], quick=args.quick, repeats=args.repeats, min_time=args.min_time,
                batch=args.batch, obs_size=OBS, action_size=ACT,
                loadavg_start=list(os.getloadavg()))
    try:
        import brax
        meta["brax"] = brax.__version__
    except Exception as exc:
        meta["brax"] = f"unavailable: {exc}"

    # -- roofline + update loops, interleaved
    cells = []
    for n in args.matmul_sizes:
        cells.append(matmul_cell(n))
    small = matmul_cell(256)
    small.name, small.meta["reference_only"] = "matmul 256", True
    cells.append(small)
    for h, u in zip(args.hidden, args.updates):
        hidden = (h, h)
        f = update_flops(OBS, ACT, hidden, args.batch)
        print(f"compiling update loops, hidden {h}x2 ({f['per_update'] / 1e6:.1f} MFLOP/update)",
              flush=True)
        try:
            cell, extra = ours_update_cell(hidden, args.batch, u, args.sample_buffer)
            cell.meta.update(flops_per_update=f["per_update"], **extra)
        except Exception as exc:
            cell = Cell(f"ours {h}x2", None, None, u, 0.0, kind="update", impl="ours",
                        hidden=list(hidden), batch=args.batch)
            cell.error = f"{type(exc).__name__}: {exc}"
            traceback.print_exc()
        cells.append(cell)
        if not args.no_brax:
            try:
                cell = brax_update_cell(hidden, args.batch, u, args.sample_buffer)
                cell.meta.update(flops_per_update_ours=f["per_update"])
            except Exception as exc:
                cell = Cell(f"brax {h}x2", None, None, u, 0.0, kind="update", impl="brax",
                            hidden=list(hidden), batch=args.batch)
                cell.error = f"{type(exc).__name__}: {exc}"
                traceback.print_exc()
            cells.append(cell)
    run_cells(cells, args.repeats, args.min_time, "roofline + update loops")
    res = [c.result() for c in cells]
    mm = [r for r in res if r["kind"] == "matmul" and "error" not in r]
    updates = [r for r in res if r["kind"] == "update"]
    roofline, roof_name, roofline_best = derive(mm, updates)
    del cells

    # -- train loops
    loops = []
    if not args.no_train_loop:
        # "filling": 100 k buffer after a 2,000-step prefill (never full while timed);
        # "full": capacity --loop-full-capacity, prefilled to the brim, so every insert is into a
        # full buffer (brax then rolls the whole buffer every iteration).
        modes = [("filling", 100_000, 2_000), ("full", args.loop_full_capacity, args.loop_full_capacity)]
        for mode, cap, prefill in modes:
            for h in args.hidden:
                for fn in ([ours_train_loop] + ([] if args.no_brax else [brax_train_loop])):
                    name = fn.__name__.split("_")[0]
                    print(f"train loop {name} {h}x2, {args.loop_iterations} iterations, buffer {mode} "
                          f"({cap:,})", flush=True)
                    try:
                        if fn is ours_train_loop:
                            row = fn((h, h), args.loop_iterations, max(2, args.repeats // 2), cap, prefill)
                        else:
                            row = fn((h, h), args.loop_iterations, cap, prefill)
                    except Exception as exc:
                        traceback.print_exc()
                        row = dict(impl=name, hidden=[h, h], error=f"{type(exc).__name__}: {exc}")
                    row.update(mode=mode, buffer_capacity=cap)
                    loops.append(row)

    # -- inserts, interleaved
    icells = []
    for cap in args.buffer_sizes:
        print(f"compiling inserts, capacity {cap}", flush=True)
        for impl, fn, k in (("ours", ours_insert_cell, args.inserts[0]),
                            ("brax", brax_insert_cell, args.inserts[1])):
            if impl == "brax" and args.no_brax:
                continue
            try:
                icells.append(fn(cap, k, args.insert_batch))
            except Exception as exc:
                traceback.print_exc()
                c = Cell(f"{impl} insert {cap}", None, None, k, 0.0, kind="insert", impl=impl,
                         capacity=cap, batch=args.insert_batch)
                c.error = f"{type(exc).__name__}: {exc}"
                icells.append(c)
    run_cells(icells, args.repeats, args.min_time, "inserts")
    inserts = [c.result() for c in icells]
    for r in inserts:
        if "error" not in r:
            r["ms_per_insert"] = 1e3 * r["seconds_per_op"]
    del icells

    meta["loadavg_end"] = list(os.getloadavg())
    meta["wall_s"] = time.perf_counter() - t_start
    result = dict(meta=meta, roofline_gflops=roofline, roofline_from=roof_name,
                  roofline_gflops_best=roofline_best, matmul=mm, updates=updates,
                  train_loop=loops, inserts=inserts)
    result["targets"] = targets(result)
    return result


def derive(mm: list, updates: list) -> tuple:
    """GFLOP/s, updates/s and % of roofline from the timings, from the median repeat and (the
    ``_best`` fields) from the fastest one, which is less sensitive to other load on the CPUs."""
    for r in mm:
        r["gflops"] = r["flops"] / r["seconds_per_op"] / 1e9
        r["gflops_best"] = r["flops"] / r["seconds_per_op_min"] / 1e9
    cands = [r for r in mm if not r.get("reference_only")]
    roof = max(cands, key=lambda r: r["gflops"])
    roofline_best = max(r["gflops_best"] for r in cands)
    for r in updates:
        if "error" in r:
            continue
        f = r.get("flops_per_update", r.get("flops_per_update_ours"))
        r["updates_per_s"] = 1.0 / r["seconds_per_op"]
        r["updates_per_s_best"] = 1.0 / r["seconds_per_op_min"]
        r["ms_per_update"] = 1e3 * r["seconds_per_op"]
        r["gflops"] = f * r["updates_per_s"] / 1e9
        r["gflops_best"] = f * r["updates_per_s_best"] / 1e9
        r["pct_roofline"] = 100 * r["gflops"] / roof["gflops"]
        r["pct_roofline_best"] = 100 * r["gflops_best"] / roofline_best
    return roof["gflops"], roof["name"], roofline_best


def _get(rows, **match):
    for r in rows:
        if all(r.get(k) == v for k, v in match.items()) and "error" not in r:
            return r
    return None


def targets(result: dict) -> list:
    out = []
    ups, ins = result["updates"], result["inserts"]
    for h in sorted({r["hidden"][0] for r in ups}, reverse=True):
        o = _get(ups, impl="ours", hidden=[h, h])
        b = _get(ups, impl="brax", hidden=[h, h])
        if h == 256:
            pct = o["pct_roofline"] if o else None
            out.append(dict(target="ours % of matmul roofline, hidden 256x2",
                            threshold=100 * TARGET_ROOFLINE, measured=pct,
                            measured_best=o.get("pct_roofline_best") if o else None,
                            met=None if pct is None else pct >= 100 * TARGET_ROOFLINE))
        ratio = o["updates_per_s"] / b["updates_per_s"] if o and b else None
        best = o["updates_per_s_best"] / b["updates_per_s_best"] if o and b else None
        out.append(dict(target=f"ours / brax updates/s, update loop, hidden {h}x2",
                        threshold=TARGET_VS_BRAX, measured=ratio, measured_best=best,
                        met=None if ratio is None else ratio >= TARGET_VS_BRAX))
    caps = sorted({r["capacity"] for r in ins})
    if len(caps) >= 2:
        lo, hi = _get(ins, impl="ours", capacity=caps[0]), _get(ins, impl="ours", capacity=caps[-1])
        ratio = hi["seconds_per_op"] / lo["seconds_per_op"] if lo and hi else None
        best = hi["seconds_per_op_min"] / lo["seconds_per_op_min"] if lo and hi else None
        out.append(dict(target=f"ours full-buffer insert, {caps[-1]:,} / {caps[0]:,} cost",
                        threshold=TARGET_INSERT_RATIO, measured=ratio, measured_best=best,
                        direction="<=", met=None if ratio is None else ratio <= TARGET_INSERT_RATIO))
    return out


def print_report(result: dict) -> None:
    m = result["meta"]
    print()
    print(f"SAC update throughput; jax {m['jax']}, brax {m['brax']} on {m['device']} "
          f"({m['cpu_count']} CPUs, {m['processor']}); median of {m['repeats']} interleaved repeats, "
          f"compile excluded")
    print()
    print("matmul roofline (float32, jit(a @ b))")
    for r in result["matmul"]:
        tag = " <- roofline" if r["name"] == result["roofline_from"] else (
            " (update's layer shape, reference)" if r.get("reference_only") else "")
        print(f"  n = {r['n']:>5}: {r['gflops']:6.1f} GFLOP/s median, {r['gflops_best']:6.1f} best "
              f"({1e3 * r['seconds_per_op']:.2f} ms){tag}")
    print()
    print(f"update loop (replay sample + one SAC update, scanned), batch {m['batch']}, obs {OBS}, "
          f"action {ACT}")
    head = (f"{'impl':<5} {'hidden':>7} | {'updates/s':>9} {'ms/upd':>7} {'MFLOP':>7} {'XLA MFLOP':>9} "
            f"{'GFLOP/s':>8} {'%roof':>6} | {'best u/s':>8} {'%roof':>6} | {'cpu':>4} {'load':>9} "
            f"{'compile':>7}")
    print(head)
    print("-" * len(head))
    for r in result["updates"]:
        hid = f"{r['hidden'][0]}x{len(r['hidden'])}"
        if "error" in r:
            print(f"{r['impl']:<5} {hid:>7} | error: {r['error']}")
            continue
        f = r.get("flops_per_update", r.get("flops_per_update_ours"))
        xla = r.get("xla_flops_per_update")
        print(f"{r['impl']:<5} {hid:>7} | {r['updates_per_s']:9.1f} {r['ms_per_update']:7.2f} "
              f"{f / 1e6:7.1f} {(xla / 1e6 if xla else float('nan')):9.1f} {r['gflops']:8.1f} "
              f"{r['pct_roofline']:5.1f}% | {r['updates_per_s_best']:8.1f} {r['pct_roofline_best']:5.1f}% | "
              f"{r['cpu_share']:4.2f} "
              f"{r['loadavg_1min'][0]:4.1f}-{r['loadavg_1min'][1]:<4.1f} {r['compile_s']:6.1f}s")
    print("  (brax's MFLOP column is ours' count at the same sizes; brax does one extra actor "
          "forward for its alpha loss. 'best': the fastest repeat, against the fastest roofline "
          "repeat)")
    if result["train_loop"]:
        print()
        print("train loop on scenario (a), 16 envs, 1 update per iteration (env step + insert + "
              "sample + update)")
        head = (f"{'impl':<5} {'hidden':>7} {'buffer':>16} | {'updates/s':>9} {'env-steps/s':>11} "
                f"{'ours/brax':>9} | note")
        print(head)
        print("-" * len(head))
        for r in result["train_loop"]:
            hid = f"{r['hidden'][0]}x{len(r['hidden'])}"
            buf = f"{r.get('mode', 'filling')} {r.get('buffer_capacity', 100_000) // 1000}k"
            if "error" in r:
                print(f"{r['impl']:<5} {hid:>7} {buf:>16} | error: {r['error']}")
                continue
            other = _get(result["train_loop"], impl="brax", hidden=r["hidden"],
                         mode=r.get("mode")) if r["impl"] == "ours" else None
            ratio = f"{r['updates_per_s'] / other['updates_per_s']:.2f}x" if other else ""
            print(f"{r['impl']:<5} {hid:>7} {buf:>16} | {r['updates_per_s']:9.1f} "
                  f"{r['env_steps_per_s']:11.0f} {ratio:>9} | {r['note']}")
    print()
    print(f"insert of {result['inserts'][0]['batch'] if result['inserts'] else '-'} transitions "
          f"into a FULL buffer (scanned, donated)")
    head = f"{'impl':<5} {'capacity':>10} {'MiB':>6} | {'ms/insert':>10} {'min':>9} {'max':>9}"
    print(head)
    print("-" * len(head))
    for r in result["inserts"]:
        if "error" in r:
            print(f"{r['impl']:<5} {r['capacity']:>10,} | error: {r['error']}")
            continue
        print(f"{r['impl']:<5} {r['capacity']:>10,} {r['buffer_mb']:6.0f} | {r['ms_per_insert']:10.4f} "
              f"{1e3 * r['seconds_per_op_min']:9.4f} {1e3 * r['seconds_per_op_max']:9.4f}")
    print()
    print("targets (reported, not asserted; judged on the medians)")
    for t in result["targets"]:
        d = t.get("direction", ">=")
        got = "-" if t["measured"] is None else f"{t['measured']:.2f}"
        best = "" if t.get("measured_best") is None else f"  (best repeats: {t['measured_best']:.2f})"
        met = "n/a" if t["met"] is None else ("MET" if t["met"] else "NOT MET")
        print(f"  {t['target']:<52} {d} {t['threshold']:>5}: {got:>7}  {met:<7}{best}")
    print()
    print(f"load average (1 min) at start {m['loadavg_start'][0]:.1f}, at end {m['loadavg_end'][0]:.1f} "
          f"on {m['cpu_count']} CPUs (cpu = this process's CPU-seconds per wall second while timed)")
    print(f"wall time {m['wall_s']:.0f} s; JSON: {m['out']}")


# ------------------------------------------------------------------------------------ main
def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="smoke run (explicit flags override)")
    p.add_argument("--hidden", type=int_list, help=f"hidden widths (2 layers each), default {FULL['hidden']}")
    p.add_argument("--updates", type=int_list, help=f"updates per scanned call, one per --hidden, "
                                                    f"default {FULL['updates']}")
    p.add_argument("--batch", type=int, help=f"batch size, default {FULL['batch']}")
    p.add_argument("--repeats", type=int, help=f"timed repeats (median), default {FULL['repeats']}")
    p.add_argument("--min-time", type=float, help=f"seconds per repeat at least, default {FULL['min_time']}")
    p.add_argument("--matmul-sizes", type=int_list, help=f"roofline matmul sizes, default {FULL['matmul_sizes']}")
    p.add_argument("--sample-buffer", type=int, help=f"capacity of the sampled buffer, default {FULL['sample_buffer']}")
    p.add_argument("--buffer-sizes", type=int_list, help=f"insert capacities, default {FULL['buffer_sizes']}")
    p.add_argument("--inserts", type=int_list, help=f"inserts per call (ours, brax), default {FULL['inserts']}")
    p.add_argument("--insert-batch", type=int, help=f"transitions per insert, default {FULL['insert_batch']}")
    p.add_argument("--loop-iterations", type=int, help=f"train-loop iterations per call/epoch, "
                                                       f"default {FULL['loop_iterations']}")
    p.add_argument("--loop-full-capacity", type=int, help="buffer capacity (and prefill) of the "
                   f"full-buffer train loops, default {FULL['loop_full_capacity']}")
    p.add_argument("--no-brax", action="store_true", help="skip brax")
    p.add_argument("--no-train-loop", action="store_true", help="skip the train-loop cells")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON path, default {DEFAULT_OUT}")
    p.add_argument("--report", type=Path, metavar="JSON", help="only print the tables of a saved JSON")
    args = p.parse_args(argv)
    if args.report:
        return args
    base = QUICK if args.quick else FULL
    for name, v in base.items():
        if getattr(args, name) is None:
            setattr(args, name, v)
    if len(args.updates) == 1:
        args.updates = args.updates * len(args.hidden)
    if len(args.updates) != len(args.hidden):
        p.error("--updates needs one value, or one per --hidden width")
    if len(args.inserts) == 1:
        args.inserts = args.inserts * 2
    if args.repeats < 1 or args.min_time < 0 or args.batch < 1:
        p.error("--repeats and --batch must be >= 1, --min-time >= 0")
    return args


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def git_commit() -> str | None:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "lt_sac"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return (head + ("+dirty lt_sac/" if dirty else "")) or None
    except Exception:
        return None


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.report:
        result = json.loads(args.report.read_text())
        derive(result["matmul"], result["updates"])
        result["targets"] = targets(result)
        print_report(result)
        return 0
    result = build(args)
    result["meta"]["out"] = str(args.out)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2, default=_json_default) + "\n")
    print_report(result)
    return 0


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


if __name__ == "__main__":
    sys.exit(main())
