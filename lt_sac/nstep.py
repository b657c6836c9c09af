"""n-step returns drawn from the flat replay buffer (FastTD3 uses n = 3), episode ends respected.

The trainer inserts the ``N = num_envs`` transitions of one iteration as consecutive rows, so the
next transition of the env in row ``r`` sits in row ``(r + N) mod C`` (``C`` the capacity, a
multiple of ``N``). A window starts at a row with at least ``n - 1`` newer iterations written
after it (drawn uniformly among those), and holds that env's transitions ``k = 0 .. n - 1``, with
rewards ``r_k``, ``terminated`` ``d_k`` and ``truncated`` (timeout) ``u_k``. The episode of step 0
lasts while no earlier step of the window ended (``alive_k = prod_{j<k} (1 - d_j) (1 - u_j)``;
after an end the env auto-reset, so later steps belong to another episode). Step ``k``'s reward
counts when ``use_k = alive_k (1 - u_k)``:

- no end within the window: ``L = n`` rewards, bootstrap from ``s'`` of step ``n - 1``;
- a termination at step ``e`` (goal, collision, the IBRM stop): ``L = e + 1`` rewards, no
  bootstrap (``terminated = 1``);
- a timeout at step ``e > 0``: ``L = e`` rewards and the bootstrap from ``s'`` of step ``e - 1``,
  the last observation of the episode that the buffer holds (the timeout's own ``s'`` is already
  the next episode's), so a timeout never cuts the bootstrap; a timeout at step 0 leaves
  ``truncated = 1``, and the critic loss drops the window as it drops a 1-step timeout.

The batch is ``obs``, ``action`` of step 0, ``reward = sum_{k<L} gamma^k r_k``, ``next_obs`` of
step ``L - 1``, ``terminated``, ``truncated`` and ``steps = L``, the power of the bootstrap's
discount (``lt_sac.sac.sac_update``: ``y = reward + gamma^steps (1 - terminated) V(next_obs)``).
Privileged features (``state``, ``next_state``), when the buffer has them, go with the window's
``obs`` and ``next_obs``. The soft value of the intermediate states is not added (as in FastTD3
and n-step SAC variants):
the return is that of the behaviour policy for ``L`` steps.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from lt_sac.replay import ReplayBuffer


def window_rows(buffer: ReplayBuffer, key: jax.Array, batch_size: int, n: int,
                num_envs: int) -> jnp.ndarray:
    """Rows (batch_size, n) of ``batch_size`` windows of ``n`` consecutive transitions of one env,
    each starting ``n - 1`` or more iterations before the newest."""
    span = (n - 1) * num_envs
    age = span + jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size - span, 1))
    return windows(jnp.mod(buffer.index - 1 - age, buffer.capacity), n, num_envs, buffer.capacity)


def windows(start: jnp.ndarray, n: int, num_envs: int, capacity: int) -> jnp.ndarray:
    """Rows (B, n) of the windows of ``n`` consecutive transitions of one env starting at the rows
    ``start`` (B,)."""
    return jnp.mod(start[:, None] + num_envs * jnp.arange(n), capacity)


def nstep_batch(data: dict, rows: jnp.ndarray, gamma: jnp.ndarray) -> dict:
    """The n-step batch (see the module docstring) of the windows ``rows`` (B, n) of ``data``."""
    r, d, u = (data[k][rows] for k in ("reward", "terminated", "truncated"))
    ended = jnp.maximum(d, u)
    alive = jnp.concatenate([jnp.ones_like(ended[:, :1]), jnp.cumprod(1.0 - ended, axis=1)[:, :-1]],
                            axis=1)
    use = alive * (1.0 - u)
    steps = jnp.sum(use, axis=1)
    discount = gamma ** jnp.arange(rows.shape[1], dtype=jnp.float32)
    last = jnp.maximum(steps.astype(jnp.int32) - 1, 0)
    first, end = rows[:, 0], jnp.take_along_axis(rows, last[:, None], axis=1)[:, 0]
    batch = {"obs": data["obs"][first], "action": data["action"][first],
             "reward": jnp.sum(use * discount * r, axis=1), "next_obs": data["next_obs"][end],
             "terminated": jnp.sum(alive * d, axis=1), "truncated": u[:, 0], "steps": steps}
    if "state" in data:  # the privileged features go with their observations
        batch.update(state=data["state"][first], next_state=data["next_state"][end])
    if "teach" in data:  # the distillation gate of the first transition (lt_sac.trainer)
        batch["teach"] = data["teach"][first]
    return batch


def nstep_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int, n: int, num_envs: int,
                 gamma: jnp.ndarray) -> dict:
    """``batch_size`` n-step transitions drawn uniformly from the complete windows."""
    return nstep_batch(buffer.data, window_rows(buffer, key, batch_size, n, num_envs), gamma)
