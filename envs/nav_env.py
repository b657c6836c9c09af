"""``NavEnv``: the brax ``Env`` face over the pure simulator, with a cheap auto-reset and telemetry.

``step`` auto-resets: when an episode ends (goal, collision, stagnation or timeout) the returned
state is already the first state of a NEW episode (new scene from the pool, new start and goal, new
mover phases), ``done = 1`` marks the step, ``reward`` is the last step's reward, and ``info``
keeps ``terminated`` and ``truncation`` (timeout) apart with the finished episode's ``outcome``,
``episode_return`` and ``episode_length``. The reset is a pool gather plus a few mover candidates
(no while loop) and the scan is cast once per step, at the pose selected after the reset, so the
returned ``obs`` after a timeout is the new episode's: learners must not bootstrap through that one
transition (brax's SAC masks it the same way; ``lt_sac`` does).

Under ``jax.vmap`` every env computes its reset candidate each step (``where`` selects it); that
costs a gather and ``M x 8`` mover positions, far less than the scan.
"""
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from envs.brax_api import Env, State

from envs import fidelity, geodesic, lidar, observation, privileged, reward, robot
from envs.config import EnvConfig
from envs.scene import Movers, Scene, Slots, build_scene, mover_clearance, mover_positions, \
    slots_of, stack_scenes, static_clearance
from envs.scenarios import episode_pairs, goal_points, load_specs
from envs.worlds import random_specs

PHASE_CANDIDATES = 8
PHASE_TABLE = 256
METRIC_KEYS = tuple(f"reward_{t}" for t in reward.TERMS) + (
    "distance", "stagnation_count", "step_length", "clearance", "angular_velocity")
"""Per-step ``metrics``: reward terms, distance to goal (m), IBRM counter, the step's displacement
(m), the clearance between robot disc and nearest obstacle or wall (m), the executed w (rad/s);
an env with a proximity term has its ``reward_<term>`` too (``NavEnv.metric_keys``)."""


class SimState(NamedTuple):
    """Everything the simulator carries between steps (one env; leading axes when batched)."""

    pose: jnp.ndarray  # (3,) x m, y m, yaw rad
    goal: jnp.ndarray  # (2,) m
    vel: jnp.ndarray  # (2,) executed v m/s, w rad/s of the last period
    pending: jnp.ndarray  # (K, 2) the last K actions, newest first (latency, action_history; K >= 1)
    fidelity: fidelity.Fidelity  # this episode's sensor and actuator imperfections
    scene_id: jnp.ndarray  # () int32, index of this episode's scene in ``NavEnv.scenes``
    goal_id: jnp.ndarray  # () int32, index of the goal among the scene's goal points (the
    # geodesic reward reads that point's field), else 0
    scene_cdf: jnp.ndarray  # (S,) cumulative probabilities resets draw scenes from (weighted_scenes;
    # a curriculum writes them, lt_sac.curriculum), else (0,): uniform
    mover_offset: jnp.ndarray  # (M,) m, this episode's arc offsets
    step: jnp.ndarray  # () int32, steps taken in this episode
    distance: jnp.ndarray  # () m to the goal
    stuck: jnp.ndarray  # () int32, consecutive invalid steps (IBRM)
    best_distance: jnp.ndarray  # () m, the smallest distance to the goal of this episode so far
    since_best: jnp.ndarray  # () int32, steps since the distance last fell below best_distance
    trail: Optional[jnp.ndarray]  # (2,) m, the trail point (trail_memory), else None
    episode_return: jnp.ndarray  # () return so far
    history: jnp.ndarray  # (k, F) scan features, newest first
    episode: jnp.ndarray  # () int32, episodes started in this env
    key: jax.Array


def _wrap_angle(a):
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def _tree_where(cond, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(cond, x, y), a, b)


class NavEnv(Env):
    """Differential-drive LiDAR navigation in a 6 m arena; options are the fields of ``EnvConfig``."""

    def __init__(self, scenario: str = "a", **options: Any):
        self.config = cfg = EnvConfig(scenario=scenario, **options)
        all_specs = load_specs()
        specs = []
        for name in cfg.scenario_names:
            if name == "random":
                specs += random_specs(cfg.random_layouts, cfg.world_families, cfg.difficulty,
                                      (cfg.random_circles, cfg.random_boxes, cfg.random_movers),
                                      cfg.layout_seed, cfg.robot_radius, cfg.start_clearance,
                                      per_family=cfg.family_difficulty)
            else:
                specs.append(all_specs[name])
        self.specs = specs
        self.slots = Slots(*cfg.slots) if cfg.slots is not None else slots_of(specs)
        scenes = [build_scene(s, self.slots) for s in specs]
        goals = [goal_points(sc, cfg.goal_points, cfg.start_clearance, cfg.pair_seed + i,
                             cfg.fixed_goal) if cfg.goal_points else None
                 for i, sc in enumerate(scenes)]
        self.pairs = jnp.asarray(np.stack([
            episode_pairs(sc, cfg.episode_pairs, cfg.start_clearance, cfg.min_goal_distance,
                          cfg.fixed_start, cfg.pair_seed + i, cfg.fixed_goal, goals[i])
            for i, sc in enumerate(scenes)]), jnp.float32)
        self.scenes = stack_scenes(scenes)
        if cfg.reward == "geodesic":  # (S, G, 2) goal points and (S, G, n, n) their fields
            self.goal_points = jnp.asarray(np.stack(goals), jnp.float32)
            self.geodesic_fields = jnp.asarray(np.stack([
                geodesic.distance_fields(sc, g, cfg.robot_radius) for sc, g in zip(scenes, goals)]))
            self.geodesic_origin = geodesic.grid_origin(float(self.scenes.half[0]))
            # (S, P) each pair's goal point: found once here, carried per episode (SimState.goal_id)
            gap = np.asarray(self.pairs)[:, :, None, 3:] - np.stack(goals)[:, None]  # (S, P, G, 2)
            self.pair_goal_ids = jnp.asarray(np.argmin(np.sum(gap ** 2, -1), axis=-1), jnp.int32)
        # Mover centres at PHASE_TABLE evenly spaced arc offsets: reset-time phase candidates.
        arcs = jnp.arange(PHASE_TABLE) / PHASE_TABLE
        self.phase_table = jax.jit(jax.vmap(lambda mv: jax.vmap(
            lambda a: mover_positions(mv, a * mv.length, jnp.zeros(())), out_axes=1)(arcs)))(self.scenes.movers)
        self.has_movers = any(len(s["dynamic"]) for s in specs)

        angles = lidar.beam_angles(cfg.n_beams, cfg.fov)
        self.sparse = lidar.sparse_indices(cfg.n_beams, cfg.sparse_beams, cfg.fov)
        self.angles = angles
        self._full_dirs = (jnp.asarray(np.cos(angles), jnp.float32), jnp.asarray(np.sin(angles), jnp.float32))
        self._sparse_dirs = tuple(d[self.sparse] for d in self._full_dirs)
        layout = cfg.regions if cfg.regions != "auto" else ("dynamic" if self.has_movers else "static")
        self.observer = observation.make_observer(cfg.observation, angles[self.sparse], layout,
                                                  cfg.region_edges, cfg.history, cfg.action_history,
                                                  cfg.progress_memory, cfg.trail_memory,
                                                  cfg.openings)
        self._opening_pairs = observation.opening_pairs(angles, self.sparse) \
            if cfg.openings else None
        self.reward_params = cfg.reward_params()
        self.fidelity_spec = cfg.fidelity_spec()
        self.diagonal = float(2 * np.sqrt(2) * self.scenes.half[0])

    # ----------------------------------------------------------------------------------- brax API
    @property
    def observation_size(self) -> int:
        return self.observer.size + privileged.size(self.config.oracle_inputs, self.slots.movers)

    @property
    def action_size(self) -> int:
        return 2

    @property
    def privileged_size(self) -> int:
        """Features of ``info["privileged"]`` (0: none)."""
        return privileged.size(self.config.privileged, self.slots.movers)

    @property
    def metric_keys(self) -> tuple[str, ...]:
        """The keys of this env's per-step ``metrics``: ``METRIC_KEYS``, and ``reward_<term>`` of
        each proximity term that is on."""
        extra = reward.term_names(self.reward_params)[len(reward.TERMS):]
        return METRIC_KEYS + tuple(f"reward_{t}" for t in extra)

    @property
    def backend(self) -> str:
        return "jax"

    def reset(self, rng: jax.Array) -> State:
        return self.reset_in(rng, None)

    def reset_in(self, rng: jax.Array, scene_id: Optional[jnp.ndarray]) -> State:
        """``reset`` with its first episode in scene ``scene_id`` of the pool (None: drawn as every
        episode's is); later episodes draw theirs."""
        key, k_episode = jax.random.split(rng)
        sim, centres = self._new_episode(k_episode, key, jnp.zeros((), jnp.int32),
                                         self._initial_cdf(), scene_id)
        sim, obs = self._observe(sim, centres, jnp.ones((), bool), None)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=sim, obs=obs, reward=zero, done=zero,
                     metrics={k: zero for k in self.metric_keys},
                     info={**self._info(zero, zero, 0, zero, 0, sim.scene_id),
                           **self._privileged_info(sim)})

    def step(self, state: State, action: jax.Array, auto_reset: bool = True) -> State:
        """One control period. ``auto_reset=False`` (a Python bool, static) keeps a finished
        episode's last state: the returned ``obs`` is then the terminal observation (what a
        Gymnasium env returns before ``reset``), and nothing of a new episode is computed."""
        cfg, sim = self.config, state.pipeline_state
        scene = self.scene(sim)
        key, k_episode = jax.random.split(sim.key)
        k_motor, k_noise = jax.random.fold_in(k_episode, 1), jax.random.fold_in(k_episode, 2)
        act = robot.sanitize_action(jnp.asarray(action, jnp.float32))
        spec, fid = self.fidelity_spec, sim.fidelity
        command, pending = fidelity.delay(sim.pending, act, fid.latency, spec)
        vel = robot.apply_actuators(robot.action_to_velocity(command, cfg.v_max, cfg.w_max,
                                                             cfg.wheel_limited_actions),
                                    sim.vel, k_motor, cfg.dt, cfg.v_max,
                                    *fidelity.actuator_options(fid, spec))
        pose = robot.integrate(sim.pose, vel, cfg.dt)
        step = sim.step + 1
        centres = mover_positions(scene.movers, sim.mover_offset, step * cfg.dt)
        d_static = static_clearance(scene, pose[0], pose[1])
        d_mover = mover_clearance(scene.movers, centres, pose[0], pose[1])
        if cfg.collision == "geometric":
            collided = jnp.minimum(d_static, d_mover) < cfg.robot_radius
        else:
            scan, _ = self._noisy_scan(scene, centres, pose, k_noise, sim.fidelity)
            collided = jnp.min(scan) < cfg.collision_range
        by_mover = collided & (d_mover < d_static)
        clearance = jnp.minimum(d_static, d_mover) - cfg.robot_radius

        distance = jnp.linalg.norm(sim.goal - pose[:2])
        reached = distance < cfg.goal_radius
        heading = _wrap_angle(jnp.arctan2(sim.goal[1] - pose[1], sim.goal[0] - pose[0]) - pose[2])
        if cfg.reward == "geodesic":
            d_prev = self._geodesic(sim, sim.pose)[0]
            d_now, path_heading = self._geodesic(sim, pose)
        else:
            d_prev, d_now, path_heading = sim.distance, distance, heading
        if cfg.uses_stagnation:
            invalid = reward.invalid_step(jnp.sum(jnp.abs(pose[:2] - sim.pose[:2])), vel,
                                          self.reward_params, cfg.dt)
            stuck_count = reward.stagnation_counter(sim.stuck, invalid)
        else:
            stuck_count = jnp.zeros((), jnp.int32)
        stuck = stuck_count >= self.reward_params.stagnation_steps
        terms = reward.reward_terms(self.reward_params, d_prev, d_now, path_heading, reached,
                                    collided, stuck, clearance, d_mover - cfg.robot_radius)
        rew = sum(terms.values())
        terminated = collided | reached | stuck
        truncated = (step >= cfg.max_steps) & ~terminated
        done = terminated | truncated
        outcome = jnp.select([collided & ~by_mover, collided, reached, stuck, truncated],
                             [2, 3, 1, 5, 4], 0).astype(jnp.int32)

        best, since_best = observation.next_best(sim.best_distance, sim.since_best, distance)
        trail = observation.next_trail(sim.trail, pose[:2], cfg.trail_memory) \
            if cfg.trail_memory else None
        stepped = sim._replace(pose=pose, vel=vel, pending=pending, step=step, distance=distance,
                               stuck=stuck_count, best_distance=best, since_best=since_best,
                               trail=trail,
                               episode_return=sim.episode_return + rew, key=key)
        if auto_reset:
            fresh, fresh_centres = self._new_episode(k_episode, key, sim.episode + 1, sim.scene_cdf)
            next_sim, new_episode = _tree_where(done, fresh, stepped), done
            next_centres = jnp.where(done, fresh_centres, centres)
        else:
            next_sim, next_centres, new_episode = stepped, centres, jnp.zeros((), bool)
        next_sim, obs = self._observe(next_sim, next_centres, new_episode, k_noise)

        f32 = jnp.float32
        metrics = {f"reward_{k}": v for k, v in terms.items()}
        metrics.update(distance=distance.astype(f32), stagnation_count=stuck_count.astype(f32),
                       step_length=jnp.linalg.norm(pose[:2] - sim.pose[:2]).astype(f32),
                       clearance=clearance.astype(f32),
                       angular_velocity=vel[1].astype(f32))
        info = self._info(terminated.astype(f32), truncated.astype(f32), outcome,
                          stepped.episode_return.astype(f32), step, sim.scene_id)
        info.update(self._privileged_info(next_sim))
        # Keep keys that wrappers (brax's EpisodeWrapper, AutoResetWrapper) store in info/metrics.
        return State(pipeline_state=next_sim, obs=obs, reward=rew.astype(f32),
                     done=done.astype(f32), metrics={**state.metrics, **metrics},
                     info={**state.info, **info})

    def mover_clearance(self, state: State) -> jnp.ndarray:
        """() m between the robot's disc and the nearest mover of an unbatched ``state`` at its
        time (inf without movers): the movers as its observation saw them."""
        sim, cfg = state.pipeline_state, self.config
        movers = self.scene(sim).movers
        centres = mover_positions(movers, sim.mover_offset, sim.step * cfg.dt)
        d = mover_clearance(movers, centres, sim.pose[0], sim.pose[1]) - cfg.robot_radius
        return jnp.where(jnp.any(movers.active), d, jnp.inf)  # padding movers sit far away

    def static_clearance(self, state: State) -> jnp.ndarray:
        """() m between the robot's disc and the nearest wall or static shape of an unbatched
        ``state`` (negative on a collision with one)."""
        sim = state.pipeline_state
        d = static_clearance(self.scene(sim), sim.pose[0], sim.pose[1])
        return d - self.config.robot_radius

    def scene(self, sim: SimState) -> Scene:
        """The ``Scene`` of ``sim``'s episode (an unbatched ``sim``)."""
        return self.scene_at(sim.scene_id)

    def scene_at(self, scene_id: jnp.ndarray) -> Scene:
        """Scene ``scene_id`` of the pool (a constant when the pool holds one scene)."""
        index = 0 if self.pairs.shape[0] == 1 else scene_id
        return jax.tree_util.tree_map(lambda x: x[index], self.scenes)

    # ----------------------------------------------------------------------------------- internals
    @staticmethod
    def _info(terminated, truncated, outcome, episode_return, episode_length, scene_id) -> dict:
        """``episode_scene``: the scene of the episode the step belongs to (the finished one's
        when ``done``), for per-scene counts."""
        return {"terminated": terminated, "truncation": truncated,
                "outcome": jnp.asarray(outcome, jnp.int32),
                "episode_return": episode_return,
                "episode_length": jnp.asarray(episode_length, jnp.int32),
                "episode_scene": jnp.asarray(scene_id, jnp.int32)}

    def _initial_cdf(self) -> jnp.ndarray:
        """``SimState.scene_cdf`` of a reset: uniform over the pool with ``weighted_scenes`` (a
        curriculum rewrites it), else (0,), which draws uniformly without it."""
        n_scenes = self.pairs.shape[0] if self.config.weighted_scenes else 0
        return (jnp.arange(n_scenes) + 1.0) / max(n_scenes, 1)

    def _geodesic(self, sim: SimState, pose: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        """The shortest-path distance (m) from ``pose`` to ``sim``'s goal (its goal point's field)
        and the heading (rad) of that path relative to ``pose``'s yaw."""
        field = self.geodesic_fields[sim.scene_id, sim.goal_id]
        d, grad = geodesic.read(field, pose[:2], self.geodesic_origin)
        straight = jnp.arctan2(sim.goal[1] - pose[1], sim.goal[0] - pose[0])
        # |grad| is ~1 along a distance field; below 0.5 only in the goal's cell: the straight line
        along = jnp.where(jnp.sum(grad ** 2) > 0.25, jnp.arctan2(-grad[1], -grad[0]), straight)
        return d, _wrap_angle(along - pose[2])

    def _privileged_info(self, sim: SimState) -> dict:
        """``{"privileged": (P,)}``, the critics' extra features of ``sim`` (``envs.privileged``),
        or {} without ``EnvConfig.privileged``."""
        names = self.config.privileged
        return {"privileged": self._privileged(sim, names)} if names else {}

    def _privileged(self, sim: SimState, names: tuple) -> jnp.ndarray:
        """The features of ``names`` (``envs.privileged``) of ``sim``, concatenated."""
        cfg = self.config
        movers, t = self.scene(sim).movers, sim.step * cfg.dt
        parts = {"fidelity": lambda: privileged.fidelity_features(sim.fidelity, self.fidelity_spec),
                 "geodesic": lambda: privileged.geodesic_features(*self._geodesic(sim, sim.pose),
                                                                 self.diagonal),
                 "movers": lambda: privileged.mover_features(
                     mover_positions(movers, sim.mover_offset, t),
                     mover_positions(movers, sim.mover_offset, t + cfg.dt), movers.active,
                     sim.pose, cfg.dt, cfg.range_max, cfg.v_max)}
        return jnp.concatenate([parts[n]() for n in names])

    def _noisy(self, key, scan, fid: fidelity.Fidelity):
        """``scan`` with the episode's noise and dropouts (none for ``key`` None: a reset)."""
        if key is None:
            return scan
        cfg = self.config
        return fidelity.corrupt_scan(key, scan, fid, self.fidelity_spec, cfg.range_min, cfg.range_max)

    def _noisy_scan(self, scene, centres, pose, key, fid: fidelity.Fidelity):
        """The sparse scan (S,) m at ``pose`` with the episode's noise and dropouts, and with
        ``openings`` the full scan (n_beams,) m it is taken from (else None), so that the
        observation and a LiDAR collision read the same ranges."""
        cfg = self.config
        if not cfg.openings:
            return self._noisy(key, lidar.cast_rays(scene, centres, pose, *self._sparse_dirs,
                                                    cfg.range_min, cfg.range_max), fid), None
        full = self._noisy(key, lidar.cast_rays(scene, centres, pose, *self._full_dirs,
                                                cfg.range_min, cfg.range_max), fid)
        return full[self.sparse], full

    def _new_episode(self, key: jax.Array, sim_key: jax.Array, episode, scene_cdf: jnp.ndarray,
                     scene_id: Optional[jnp.ndarray] = None) -> tuple[SimState, jnp.ndarray]:
        """The first state of an episode (scene, start, goal, mover phases) and the movers'
        centres; the scene is ``scene_id``, else drawn from ``scene_cdf`` ((0,): uniformly)."""
        cfg = self.config
        n_scenes, n_pairs = self.pairs.shape[:2]
        n_movers = self.slots.movers
        u = jax.random.uniform(key, (2 + n_movers,))  # one draw: scene, pair, mover phases
        if scene_id is not None:
            sid = jnp.asarray(scene_id, jnp.int32)
        elif scene_cdf.shape[-1]:
            sid = jnp.minimum(jnp.sum(scene_cdf < u[0] * scene_cdf[-1]), n_scenes - 1).astype(jnp.int32)
        else:
            sid = jnp.minimum((u[0] * n_scenes).astype(jnp.int32), n_scenes - 1)
        pid = jnp.minimum((u[1] * n_pairs).astype(jnp.int32), n_pairs - 1)
        pair = self.pairs[sid, pid]
        movers = self.scene_at(sid).movers
        if cfg.random_phase:
            offset, centres = _mover_phases(self.phase_table[sid], movers, u[2:], pair,
                                            cfg.mover_clearance)
        else:
            offset = jnp.zeros_like(movers.s0)
            centres = mover_positions(movers, offset, jnp.zeros(()))
        start, goal = pair[:3], pair[3:]
        geodesic_goal = cfg.reward == "geodesic"
        goal_id = self.pair_goal_ids[sid, pid] if geodesic_goal else jnp.zeros((), jnp.int32)
        k_hist = self.observer.history
        stop = jnp.array([-1.0, 0.0])  # the action of v = 0, w = 0
        distance = jnp.linalg.norm(goal - start[:2])
        sim = SimState(
            pose=start, goal=goal, vel=jnp.zeros(2),
            pending=jnp.tile(stop, (max(self.fidelity_spec.max_latency, cfg.action_history, 1), 1)),
            fidelity=fidelity.draw(jax.random.fold_in(key, 3), self.fidelity_spec),
            scene_id=sid, goal_id=goal_id, scene_cdf=scene_cdf, mover_offset=offset,
            step=jnp.zeros((), jnp.int32),
            distance=distance, stuck=jnp.zeros((), jnp.int32), best_distance=distance,
            since_best=jnp.zeros((), jnp.int32),
            trail=start[:2] if cfg.trail_memory else None,
            episode_return=jnp.zeros(()), history=jnp.zeros((k_hist, self.observer.scan_size)),
            episode=jnp.asarray(episode, jnp.int32), key=sim_key)
        return sim, centres

    def _observe(self, sim: SimState, centres, fresh, noise_key) -> tuple[SimState, jnp.ndarray]:
        """Cast the scan at ``sim``'s pose (the sparse beams; with ``openings`` the full scan
        too) and build the observation; ``fresh`` episodes fill their whole scan history with
        this scan."""
        cfg = self.config
        scan, full = self._noisy_scan(self.scene(sim), centres, sim.pose, noise_key, sim.fidelity)
        openings = None if full is None else observation.opening_ranges(full, self._opening_pairs)
        feat = observation.scan_features(self.observer, scan, cfg.range_max, openings)
        shifted = jnp.concatenate([feat[None], sim.history[:-1]], axis=0)
        history = jnp.where(fresh, jnp.broadcast_to(feat, sim.history.shape), shifted)
        heading = _wrap_angle(jnp.arctan2(sim.goal[1] - sim.pose[1], sim.goal[0] - sim.pose[0])
                              - sim.pose[2])
        actions = sim.pending[:cfg.action_history] if cfg.action_history else None
        progress = observation.progress_memory(
            sim.since_best, sim.distance, sim.best_distance, cfg.progress_memory,
            self.diagonal) if cfg.progress_memory else None
        trail = observation.trail_memory(sim.trail, sim.pose, cfg.range_max) \
            if cfg.trail_memory else None
        obs = observation.assemble(history, heading, sim.distance, sim.vel, self.diagonal,
                                   cfg.v_max, cfg.w_max, actions, progress, trail)
        if cfg.oracle_inputs:
            obs = jnp.concatenate([obs, self._privileged(sim, cfg.oracle_inputs)])
        return sim._replace(history=history), obs

    # ----------------------------------------------------------------------------------- viewers
    def telemetry(self, state: State) -> dict[str, jnp.ndarray]:
        """What a viewer needs, the scan cast at full resolution: ``pose`` (3,), ``goal`` (2,),
        ``ranges`` (n_beams,) m, ``angles`` (n_beams,) rad relative to the heading, ``circles``
        (C, 3), ``boxes`` (B, 6), ``circle_active``, ``box_active``, ``movers`` (M, 3) x, y, r,
        ``mover_active``, ``time`` s, ``step`` and ``episode``. A batched state gives leading axes."""
        sim = state.pipeline_state
        if sim.pose.ndim > 1:
            return jax.vmap(lambda s: self.telemetry(state.replace(pipeline_state=s)))(sim)
        cfg = self.config
        scene = self.scene(sim)
        t = sim.step * cfg.dt
        centres = mover_positions(scene.movers, sim.mover_offset, t)
        ranges = lidar.cast_rays(scene, centres, sim.pose, *self._full_dirs, cfg.range_min,
                                 cfg.range_max)
        return {"pose": sim.pose, "goal": sim.goal, "ranges": ranges,
                "angles": jnp.asarray(self.angles, jnp.float32), "circles": scene.circles,
                "boxes": scene.boxes, "circle_active": scene.circle_active,
                "box_active": scene.box_active,
                "movers": jnp.concatenate([centres, scene.movers.radius[:, None]], axis=1),
                "mover_active": scene.movers.active, "time": t, "step": sim.step,
                "scene_id": sim.scene_id,
                "episode": sim.episode}


def _mover_phases(table: jnp.ndarray, movers: Movers, u: jnp.ndarray, pair: jnp.ndarray,
                  clearance: float):
    """Per-mover arc offsets keeping every mover ``clearance`` from start and goal at t = 0 when
    possible. ``table`` (M, Q, 2) holds the centres at Q evenly spaced offsets; the candidates are
    ``PHASE_CANDIDATES`` of them, evenly spaced with a random shift ``u`` (M,) in [0, 1); the first
    that fits wins (else the one with the most room). Phases are thus multiples of L / Q."""
    n_table = table.shape[1]
    first = jnp.minimum((u * n_table).astype(jnp.int32), n_table - 1)
    cand = jnp.mod(first[:, None] + jnp.arange(PHASE_CANDIDATES) * (n_table // PHASE_CANDIDATES), n_table)
    centres = jnp.take_along_axis(table, cand[..., None], axis=1)  # (M, K, 2)
    room = jnp.minimum(jnp.linalg.norm(centres - pair[None, None, :2], axis=-1),
                       jnp.linalg.norm(centres - pair[None, None, 3:5], axis=-1)) - movers.radius[:, None]
    fits = room >= clearance
    pick = jnp.where(fits.any(axis=1), jnp.argmax(fits, axis=1), jnp.argmax(room, axis=1))
    rows = jnp.arange(cand.shape[0])
    return cand[rows, pick] * movers.length / n_table, centres[rows, pick]


def make(name: str = "a", **options: Any) -> NavEnv:
    """A ``NavEnv`` for scenario ``name`` ('a'-'f', 'random', or 'b,c'); ``options`` are
    ``EnvConfig`` fields. Raises ValueError naming any bad option value."""
    fields = {f.name for f in dataclasses.fields(EnvConfig)} - {"scenario"}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise ValueError(f"unknown env option(s) {unknown}; allowed: {sorted(fields)}")
    return NavEnv(name, **options)
