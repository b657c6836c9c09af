"""Difficulty check: a scripted controller that ignores the LiDAR and drives at the goal (turn
rate proportional to the heading error, forward speed v_max cos(heading) when facing it, else
turn in place), on every arena with the success test's random starts and goals (1000 trials;
quick: 20). An arena where it already succeeds often is easy.

Beside it, how much the movers alone threaten: the share of trials in which a robot that stands
still at its start is hit by a mover within ``STILL_S`` seconds (about a policy's time to the goal
on (f)). The movers ignore the robot and it cannot reverse, so a policy has to keep out of their
way, not wait for them to pass.

And how much of that is avoidable: a planner that sees the movers (``oracle_planner``: each
mover's position and velocity, the env's ``oracle_inputs=("movers",)``, which no robot has; the
walls and statics from the sparse scan as the policy gets it). At every step it tries
``len(PLAN_SPEEDS) x PLAN_TURNS`` arcs of constant (v, w) for ``PLAN_STEPS`` steps, the movers extrapolated at their
present velocity, and drives the first step of the arc that keeps ``PLAN_MARGIN`` of clearance
and ends nearest the goal (none clear: the one whose closest approach is furthest). A lower bound
on what a policy that knew the traffic could reach, not a ceiling: its plans are short and its
movers move in straight lines.

    python -m experiments.scripted [--quick]
"""
from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.robot import integrate
from experiments.common import parser, setup, write_table, write_timing
from lt_sac.evaluation import summarize_trials
from lt_sac.rollout import Policy, run_trials

TURN_GAIN = 2.0
"""Commanded w = TURN_GAIN x heading error (rad/s per rad), clipped to w_max."""
STILL_S = 20.0
"""Seconds the standing robot waits (100 control steps at dt = 0.2 s)."""
PLAN_SPEEDS = (0.0, 0.25, 0.5, 0.75, 1.0)
"""Forward speeds of the planner's arcs, fractions of v_max."""
PLAN_TURNS = 9
"""Turn rates of its arcs, evenly spaced in [-w_max, w_max]."""
PLAN_STEPS = 15
"""Control steps of each arc (3 s at dt = 0.2 s)."""
PLAN_MARGIN = 0.05
"""Clearance (m) an arc must keep from every mover and scan point."""
MOVER_RADIUS = 0.16
"""The planner's radius of every mover (m): the largest of the arenas' (0.12-0.16)."""
COLUMNS = (("scenario", "arena", 0), ("trials", "trials", 0), ("S", "S", 2),
           ("S_low", "95% low", 2), ("S_high", "95% high", 2),
           ("collision_static", "coll. static", 2), ("collision_moving", "coll. moving", 2),
           ("timeout", "timeout", 2), ("still_hit", f"hit standing still, {STILL_S:.0f} s", 2),
           ("planner_S", "S, planner seeing the movers", 2),
           ("planner_low", "95% low", 2), ("planner_moving", "its coll. moving", 2))


def go_to_goal(env: envs.NavEnv):
    """``act(params, obs, hyper)`` of the scripted controller in ``env``: it reads only the
    heading entry of the observation (heading / pi, ``Observer.heading_index``)."""
    w_max, index = env.config.w_max, env.observer.heading_index

    def act(params, obs, hyper):
        heading = obs[..., index] * jnp.pi
        forward = 2.0 * jnp.maximum(jnp.cos(heading), 0.0) - 1.0  # action 0 maps [-1, 1] to [0, v_max]
        turn = jnp.clip(TURN_GAIN * heading / w_max, -1.0, 1.0)
        return jnp.stack([forward, turn], axis=-1)

    return act


def stand_still(env: envs.NavEnv):
    """``act`` of a robot that never moves: v = 0 (action 0 = -1), w = 0."""
    return lambda params, obs, hyper: jnp.broadcast_to(jnp.array([-1.0, 0.0]), obs.shape[:-1] + (2,))


def arc_poses(v: jnp.ndarray, w: jnp.ndarray, dt: float) -> tuple[jnp.ndarray, jnp.ndarray]:
    """x, y (K, PLAN_STEPS) (m) of the robot's poses after each of ``PLAN_STEPS`` steps of
    ``dt`` (s) at each of K constant (v, w) (m/s, rad/s), from the origin facing +x: the
    simulator's own motion model (``envs.robot.integrate``)."""
    def step(poses, _):
        poses = jax.vmap(integrate, (0, 0, None))(poses, jnp.stack([v, w], -1), dt)
        return poses, poses[:, :2]

    _, xy = jax.lax.scan(step, jnp.zeros((v.shape[0], 3)), None, length=PLAN_STEPS)  # (H, K, 2)
    return xy[..., 0].T, xy[..., 1].T


def oracle_planner(env: envs.NavEnv):
    """``act(params, obs, hyper)`` of the planner (module docstring) in ``env``, a raw-scan env
    with ``oracle_inputs=("movers",)``: obs (..., D) is the 41-beam scan / range_max, heading /
    pi, distance / diagonal, v / v_max, w / w_max, then per mover slot (x, y) / range_max and
    (vx, vy) / v_max in the robot's frame (0 for empty slots)."""
    cfg = env.config
    beams = env.observer.scan_size
    observer = env.observer
    if observer.heading_index != beams or observer.size != beams + 4 or observer.openings:
        raise ValueError("the planner reads one raw scan, heading, distance, v and w before the "
                         "movers: no history, past actions, memories or openings")
    angles = jnp.asarray(env.angles[env.sparse], jnp.float32)
    v = jnp.repeat(jnp.asarray(PLAN_SPEEDS), PLAN_TURNS) * cfg.v_max
    w = jnp.tile(jnp.linspace(-1.0, 1.0, PLAN_TURNS), len(PLAN_SPEEDS)) * cfg.w_max
    t = cfg.dt * jnp.arange(1, PLAN_STEPS + 1)  # (H,) s
    x, y = arc_poses(v, w, cfg.dt)
    action = jnp.stack([2.0 * v / cfg.v_max - 1.0, w / cfg.w_max], axis=-1)  # (K, 2)

    def plan(obs):
        ranges = obs[:beams] * cfg.range_max
        heading, distance = obs[beams] * jnp.pi, obs[beams + 1] * env.diagonal
        movers = obs[beams + 4:].reshape(-1, 4)
        present = jnp.any(movers != 0.0, axis=-1)
        points = jnp.stack([ranges * jnp.cos(angles), ranges * jnp.sin(angles)], -1)  # (B, 2)
        to_points = jnp.hypot(x[..., None] - points[:, 0], y[..., None] - points[:, 1])
        static_room = jnp.min(to_points, axis=(1, 2)) - cfg.robot_radius
        mx = movers[:, 0] * cfg.range_max + movers[:, 2] * cfg.v_max * t[:, None]  # (H, M)
        my = movers[:, 1] * cfg.range_max + movers[:, 3] * cfg.v_max * t[:, None]
        gap = jnp.hypot(x[..., None] - mx, y[..., None] - my) - cfg.robot_radius - MOVER_RADIUS
        mover_room = jnp.min(jnp.where(present, gap, jnp.inf), axis=(1, 2))
        room = jnp.minimum(static_room, mover_room)  # (K,) closest approach along each arc
        goal = distance * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
        left = jnp.hypot(x[:, -1] - goal[0], y[:, -1] - goal[1])
        score = jnp.where(room > PLAN_MARGIN, -left, room - 1e3)
        return action[jnp.argmax(score)]

    def act(params, obs, hyper):
        return jax.vmap(plan)(obs.reshape(-1, obs.shape[-1])).reshape(obs.shape[:-1] + (2,))

    return act


def scripted_success(scenario: str, trials: int, seed: int = 0, controller=go_to_goal,
                     seconds: float | None = None, **options) -> dict:
    """Success-test statistics (``lt_sac.evaluation.summarize_trials``) of ``controller`` (one of
    this module's, ``controller(env)`` gives its ``act``) in ``envs.make(scenario, **options)``,
    over whole episodes or the first ``seconds`` of each."""
    env = envs.make(scenario, **options)
    cfg = env.config
    policy = Policy(controller(env), None)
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
        still = scripted_success(s, trials, controller=stand_still, seconds=STILL_S)
        planned = scripted_success(s, trials, controller=oracle_planner, oracle_inputs=("movers",))
        rows.append({"scenario": s, "trials": trials, "S": r["success"],
                     "S_low": r["success_ci95"][0], "S_high": r["success_ci95"][1],
                     **{k: r[k] for k in ("collision_static", "collision_moving", "timeout")},
                     "still_hit": still["collision_moving"], "planner_S": planned["success"],
                     "planner_low": planned["success_ci95"][0],
                     "planner_moving": planned["collision_moving"]})
    write_table(rows, COLUMNS, out / "scripted", "Scripted go-to-goal controller (no LiDAR)")
    write_timing(out, "scripted", time.time() - t0)
    print(f"scripted: {out / 'scripted.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
