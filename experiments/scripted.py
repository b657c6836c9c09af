"""Difficulty check: a scripted controller that ignores the LiDAR and drives at the goal (turn
rate proportional to the heading error, forward speed v_max cos(heading) when facing it, else
turn in place), on every arena with the success test's random starts and goals (1000 trials;
quick: 20). An arena where it already succeeds often is easy.

Beside it, how much the movers alone threaten: the share of trials in which a robot that stands
still at its start is hit by a mover within ``STILL_S`` seconds (about a policy's time to the goal
on (f)). The movers ignore the robot and it cannot reverse, so a policy has to keep out of their
way, not wait for them to pass.

    python -m experiments.scripted [--quick]
"""
from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from experiments.common import parser, setup, write_table, write_timing
from lt_sac.evaluation import summarize_trials
from lt_sac.rollout import Policy, run_trials

TURN_GAIN = 2.0
"""Commanded w = TURN_GAIN x heading error (rad/s per rad), clipped to w_max."""
STILL_S = 20.0
"""Seconds the standing robot waits (100 control steps at dt = 0.2 s)."""
COLUMNS = (("scenario", "arena", 0), ("trials", "trials", 0), ("S", "S", 2),
           ("S_low", "95% low", 2), ("S_high", "95% high", 2),
           ("collision_static", "coll. static", 2), ("collision_moving", "coll. moving", 2),
           ("timeout", "timeout", 2), ("still_hit", f"hit standing still, {STILL_S:.0f} s", 2))


def go_to_goal(w_max: float):
    """``act(params, obs, hyper)`` of the scripted controller: it reads only the heading entry of
    the observation (``obs[..., -4]`` = heading / pi)."""
    def act(params, obs, hyper):
        heading = obs[..., -4] * jnp.pi
        forward = 2.0 * jnp.maximum(jnp.cos(heading), 0.0) - 1.0  # action 0 maps [-1, 1] to [0, v_max]
        turn = jnp.clip(TURN_GAIN * heading / w_max, -1.0, 1.0)
        return jnp.stack([forward, turn], axis=-1)

    return act


def stand_still(params, obs, hyper):
    """``act`` of a robot that never moves: v = 0 (action 0 = -1), w = 0."""
    return jnp.broadcast_to(jnp.array([-1.0, 0.0]), obs.shape[:-1] + (2,))


def scripted_success(scenario: str, trials: int, seed: int = 0, act=None,
                     seconds: float | None = None) -> dict:
    """Success-test statistics (``lt_sac.evaluation.summarize_trials``) of the scripted controller,
    or of ``act``, over whole episodes or the first ``seconds`` of each."""
    env = envs.make(scenario)
    cfg = env.config
    policy = Policy(act or go_to_goal(cfg.w_max), None)
    steps = None if seconds is None else round(seconds / cfg.dt)
    result = jax.jit(lambda key: run_trials(env, policy, key, trials=trials, max_steps=steps))(
        jax.random.PRNGKey(seed))
    return summarize_trials(jax.tree_util.tree_map(np.asarray, result), cfg.dt)


def main(argv=None) -> int:
    args = parser(__doc__.split("\n")[0]).parse_args(argv)
    budget, out, _ = setup(args)
    t0 = time.time()
    trials = 20 if args.quick else 1000
    rows = []
    for s in budget.scenarios:
        r = scripted_success(s, trials)
        still = scripted_success(s, trials, act=stand_still, seconds=STILL_S)
        rows.append({"scenario": s, "trials": trials, "S": r["success"],
                     "S_low": r["success_ci95"][0], "S_high": r["success_ci95"][1],
                     **{k: r[k] for k in ("collision_static", "collision_moving", "timeout")},
                     "still_hit": still["collision_moving"]})
    write_table(rows, COLUMNS, out / "scripted", "Scripted go-to-goal controller (no LiDAR)")
    write_timing(out, "scripted", time.time() - t0)
    print(f"scripted: {out / 'scripted.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
