"""The peer of ``benchmarks/sac_updates.py``: brax 0.14's SAC pieces in the same harness.

brax's ``sgd_step`` is a closure inside ``brax.training.agents.sac.train.train()`` and cannot be
imported, so ``update_cell`` assembles it from brax's own ``make_sac_networks``, ``make_losses``,
``gradient_update_fn`` and ``optax.adam`` line for line as that file does (only
``pmap_axis_name`` is None: no pmap here), after ``UniformSamplingQueue.sample``, as its
``training_step`` does with ``grad_updates_per_step=1``. ``insert_cell`` times
``UniformSamplingQueue.insert`` into a full buffer, ``train_loop`` brax's whole ``train()``.
Every function takes its data as our transition dict (``obs``, ``action``, ``reward``,
``next_obs``, ``terminated``, ``truncated``: leading axis the transitions), so both sides see the
same numbers. Method: ``benchmarks/README.md``.
"""
from __future__ import annotations

import functools
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import optax
from brax.envs.base import Wrapper
from brax.training import gradients, replay_buffers, types
from brax.training.acme import running_statistics, specs
from brax.training.agents.sac import losses as sac_losses
from brax.training.agents.sac import networks as sac_networks
from brax.training.agents.sac import train as sac_train

import envs
from harness import Cell, compile_ahead, fresh
from lt_sac import make_config


def restore_device_put_replicated() -> bool:
    """brax 0.14.2's SAC calls ``jax.device_put_replicated``, removed in jax 0.10: put it back
    (a tree with a new leading axis of len(devices), on the first device). True if patched."""
    if hasattr(jax, "device_put_replicated"):
        return False

    def device_put_replicated(x, devices):
        stacked = jax.tree_util.tree_map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
        return jax.device_put(stacked, devices[0])

    jax.device_put_replicated = device_put_replicated
    return True


def transitions(t: dict[str, jnp.ndarray]) -> types.Transition:
    """Our transition dict as brax's ``Transition`` (discount = 1 - terminated)."""
    return types.Transition(observation=t["obs"], action=t["action"], reward=t["reward"],
                            discount=1.0 - t["terminated"], next_observation=t["next_obs"],
                            extras={"state_extras": {"truncation": t["truncated"]},
                                    "policy_extras": {}})


def full_buffer(data: dict[str, jnp.ndarray], batch: int):
    """``(UniformSamplingQueue, state)`` holding exactly ``data`` (capacity = its length), full,
    sampling ``batch`` transitions at a time."""
    capacity = data["obs"].shape[0]
    one = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape[1:], x.dtype), data)
    rb = replay_buffers.UniformSamplingQueue(max_replay_size=capacity,
                                             dummy_data_sample=transitions(one),
                                             sample_batch_size=batch)
    state = rb.init(jax.random.key(7))
    flat = jax.jit(lambda d: rb._flatten_fn(transitions(d)))(data)
    if flat.shape != state.data.shape:
        raise ValueError(f"flattened buffer {flat.shape} != brax's {state.data.shape}")
    state = state.replace(data=flat, insert_position=jnp.asarray(capacity, jnp.int32),
                          sample_position=jnp.zeros((), jnp.int32))
    return rb, state


def update_cell(hidden: tuple[int, ...], batch: int, updates: int, data: dict[str, jnp.ndarray],
                lr: float = 1e-3, discounting: float = 0.99, tau: float = 0.005) -> Cell:
    """``updates`` scanned iterations of sample-then-``sgd_step`` from a full buffer of ``data``;
    the training state, key and buffer state (its sampling key changes) are the donated carry."""
    obs_size, act_size = data["obs"].shape[-1], data["action"].shape[-1]
    sac_network = sac_networks.make_sac_networks(observation_size=obs_size, action_size=act_size,
                                                 preprocess_observations_fn=lambda x, y: x,
                                                 hidden_layer_sizes=hidden)
    alpha_optimizer = optax.adam(learning_rate=3e-4)
    policy_optimizer = optax.adam(learning_rate=lr)
    q_optimizer = optax.adam(learning_rate=lr)
    alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
        sac_network=sac_network, reward_scaling=1.0, discounting=discounting, action_size=act_size)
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
        new_training_state = sac_train.TrainingState(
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
    ts = sac_train.TrainingState(
        policy_optimizer_state=policy_optimizer.init(policy_params), policy_params=policy_params,
        q_optimizer_state=q_optimizer.init(q_params), q_params=q_params, target_q_params=q_params,
        gradient_steps=types.UInt64(hi=0, lo=0), env_steps=types.UInt64(hi=0, lo=0),
        alpha_optimizer_state=alpha_optimizer.init(log_alpha), alpha_params=log_alpha,
        normalizer_params=running_statistics.init_state(
            specs.Array((obs_size,), jnp.dtype("float32"))))
    rb, buf = full_buffer(data, batch)

    def loop(carry):  # training_step minus the env step: sample, then the scanned sgd_step
        def one(c, _):
            ts, key, buf = c
            buf, batch_transitions = rb.sample(buf)
            (ts, key), metrics = sgd_step((ts, key), batch_transitions)
            return (ts, key, buf), metrics

        carry, metrics = jax.lax.scan(one, carry, None, updates)
        return carry, jax.tree_util.tree_map(jnp.mean, metrics)

    carry = fresh((ts, jax.random.PRNGKey(2), buf))
    compiled, compile_s = compile_ahead(loop, carry)
    return Cell(f"brax {hidden[0]}x{len(hidden)}", lambda cr: compiled(cr)[0], carry, updates,
                compile_s, kind="update", impl="brax", hidden=list(hidden), batch=batch,
                buffer_capacity=data["obs"].shape[0])


def insert_cell(data: dict[str, jnp.ndarray], inserts: dict[str, jnp.ndarray]) -> Cell:
    """``UniformSamplingQueue.insert`` of each batch of ``inserts`` (leading axes: insert, batch)
    into a buffer kept full of ``data``, scanned, the buffer state being the donated carry."""
    rb, buf = full_buffer(data, 256)
    xs = jax.vmap(transitions)(inserts)
    count, batch = inserts["obs"].shape[:2]
    capacity = data["obs"].shape[0]

    def loop(buf, xs):
        return jax.lax.scan(lambda b, x: (rb.insert(b, x), None), buf, xs)[0]

    compiled, compile_s = compile_ahead(loop, buf, xs)
    return Cell(f"brax insert {capacity}", lambda b: compiled(b, xs), buf, count, compile_s,
                kind="insert", impl="brax", capacity=capacity, batch=batch,
                buffer_mb=buf.data.nbytes / 2 ** 20)


class KeepInfo(Wrapper):
    """NavEnv.step builds a fresh info/metrics dict; keep the keys brax's wrappers add."""

    def step(self, state, action):
        n = self.env.step(state, action)
        return n.replace(info={**state.info, **n.info}, metrics={**state.metrics, **n.metrics})


def train_loop(hidden: tuple[int, ...], iterations: int, capacity: int = 100_000,
               prefill: int = 2_000, num_envs: int = 16) -> dict[str, Any]:
    """``brax.training.agents.sac.train`` on scenario (a) with the ``fast`` preset's env options:
    two training epochs of ``iterations`` steps of ``num_envs`` envs and one update each, after a
    ``prefill``; the rate is the ``training/sps`` brax reports for the second epoch (the first
    includes the compile) over ``num_envs`` env steps per update."""
    patched = restore_device_put_replicated()
    raw = envs.make("a", **make_config("fast").env_options())
    epochs = []

    def progress(step, metrics):
        epochs.append(dict(env_steps=int(step),
                           sps=float(metrics.get("training/sps", float("nan")))))

    prefill_env_steps = -(-prefill // num_envs) * num_envs
    num_timesteps = prefill_env_steps + 2 * num_envs * iterations
    t0, load0 = time.perf_counter(), os.getloadavg()[0]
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
    return dict(impl="brax", hidden=list(hidden), num_envs=num_envs,
                iterations_per_call=iterations, updates_per_s=sps / num_envs, env_steps_per_s=sps,
                seconds_per_call=iterations * num_envs / sps,
                first_epoch_s_with_compile=num_envs * iterations / train_epochs[0]["sps"],
                total_train_call_s=total, buffer_capacity=capacity,
                prefill_env_steps=prefill_env_steps,
                buffer="full" if prefill_env_steps >= capacity else "filling",
                device_put_replicated_patched=patched, loadavg_1min=[load0, os.getloadavg()[0]],
                note=f"brax.training.agents.sac.train, 2nd epoch's training/sps / {num_envs}")
