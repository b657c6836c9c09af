"""``EnvConfig``: every option of the navigation env, its default and where the default comes from.

Sources: [P] the paper (Table 1, Sec. 3-4), [T] the TurtleBot3 Burger / LDS-01 data sheets,
[D] the project's design decisions (README, "The simulator"), [O] our choice (documented here). All fields are static (hashable): the
env compiles once per config; one compiled step serves every scene of its pool.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional, Union

from envs import fidelity, lidar, observation, privileged, reward, scenarios, worlds

OUTCOMES = ("running", "success", "collision_static", "collision_moving", "timeout", "stagnation")
"""Episode outcome codes, ``info["outcome"]`` indexes this tuple (0 while the episode runs)."""
SUCCESS = OUTCOMES.index("success")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    scenario: str = "a"
    """[P] 'a'-'f' (Figure 4), 'random' (procedural pool), or several joined by commas, e.g. 'b,c':
    each episode draws one scene of the pool uniformly."""
    observation: str = "raw"
    """[P] 'raw' (sparse ranges, Table 1) or 'biom' (region statistics, Sec. 3.2)."""
    regions: str = "auto"
    """[P] BIOM region layout: 'static' (Fig. 3a), 'dynamic' (Fig. 3b), or 'auto' [O]: dynamic when
    any scene of the pool has movers, as the paper picks the layout per scenario."""
    region_edges: Optional[tuple] = None
    """[O] explicit BIOM regions ((lo, hi) degrees, ...) instead of ``regions``."""
    history: int = 1
    """[O] scans stacked in the observation (1 = the paper)."""
    action_history: int = 0
    """[O] past commanded actions in the observation, newest first (0 = the paper; with latency
    they are the commands not yet executed; envs.observation)."""
    progress_memory: int = 0
    """[O] the horizon H (control steps) of the progress memory in the observation: the steps
    since the distance to the goal last fell below its smallest value so far, over H, and how far
    it is above that value (0 = none, the paper's observation; envs.observation)."""
    trail_memory: int = 0
    """[O] the horizon H (control steps) of the trail memory in the observation: where the robot
    has been, an exponential average of its past positions (weight 1 / H per step), seen from the
    robot (its frame, over range_max) (0 = none; envs.observation)."""
    openings: bool = False
    """[O] per sparse beam, the widest opening of the full scan around it after the sparse ranges
    (raw only, a full circle): gaps that fall between the sparse beams (False = the paper's
    sparse beams; envs.observation)."""
    obs_beams: Optional[int] = None
    """[P] sparse beams the policy sees; None: 41 for raw (a 45-d state, Table 1), 60 for BIOM [O]."""
    reward: str = "plain"
    """[P] 'plain' (Eq. 13-16), 'ibrm' (plus Eq. 17-18), 'potential' or 'geodesic' [O] (the
    potential of the shortest-path distance, envs.geodesic); see envs.reward."""
    stagnation: Optional[bool] = None
    """[P] apply the IBRM stagnation rule; None: only for reward='ibrm'."""
    goal_reward: float = 8.0  # [P] Table 1
    collision_reward: float = -4.0  # [P] Table 1
    stuck_reward: float = -2.0  # [P] Table 1
    heading_weight: float = 0.1  # [P] Eq. 13
    heading_offset: float = 0.0
    """[O] subtracted from R_a = pi - |heading|; pi makes the heading term never positive (the
    correction of the creeping optimum, envs.reward)."""
    no_progress_reward: float = -0.5  # [P] Eq. 15
    eps_p: float = 0.1  # [P] Table 1
    eps_a: float = 0.1  # [P] Table 1
    eps_p_unit: str = "step"
    """[O] 'step' (eps_p in metres per step, the paper's text) or 'second' (m/s)."""
    stagnation_steps: int = 4  # [P] Table 1, N
    proximity_reward: float = 0.0
    """[O] reward per step at contact with the nearest obstacle (mover or wall), rising linearly to
    0 at ``proximity_margin`` of clearance; 0 (off) or negative (envs.reward)."""
    proximity_margin: float = 0.3  # [O] m
    mover_proximity_reward: float = 0.0
    """[O] the same penalty on the clearance to the nearest mover alone, 0 at
    ``mover_proximity_margin``; 0 (off) or negative (envs.reward)."""
    mover_proximity_margin: float = 0.5  # [O] m
    n_beams: int = 360  # [T] LDS-01
    fov: float = 2 * math.pi  # [T] LDS-01, radians
    range_min: float = 0.12  # [T] LDS-01, m
    range_max: float = 3.5  # [T][P] m
    lidar_noise: float = 0.0  # [D] Gaussian sigma (m); 0.01 is the LDS-01's accuracy
    dropout: float = 0.0
    """[O] probability that a beam returns nothing, read as range_max (envs.fidelity)."""
    dt: float = 0.2  # [D] control period, s (the LDS-01's 5 Hz scan)
    time_limit: float = 100.0  # [D] s per episode (500 steps at dt = 0.2)
    goal_radius: float = 0.2  # [D] m
    start_clearance: float = 0.35  # [D] m from walls and statics, for starts and goals
    mover_clearance: float = 0.6  # [D] m from mover surfaces at t = 0
    min_goal_distance: float = 2.0  # [D] m
    fixed_start: bool = False  # [P] one start per scene (envs.scenarios)
    fixed_goal: bool = False  # [P] one goal per scene too: the path-length test of Figure 8
    random_phase: bool = True  # [D] draw mover phases per episode; False: the scripted phases
    collision: str = "geometric"
    """[D] 'geometric' (robot disc vs shapes) or 'lidar' (min sparse beam < collision_range; this
    mode casts the scan twice when an episode ends, so it is slower)."""
    collision_range: float = 0.13  # [D] m, for collision='lidar'
    robot_radius: float = 0.105  # [T] m
    v_max: float = 0.22  # [T] m/s
    w_max: float = 2.84  # [T] rad/s
    wheel_coupling: bool = False  # [D] |v| + 0.08 |w| <= v_max
    wheel_limited_actions: bool = False
    """[O] actions span only the speeds the wheel-speed limit allows,
    ``v = (a0 + 1) / 2 max(v_max - 0.08 |w|, 0)`` (envs.robot): wheel coupling of any strength then
    changes nothing, and no policy learns to command a speed the Burger cannot drive."""
    accel_limits: Optional[tuple] = None  # [O] (m/s^2, rad/s^2), e.g. (0.5, 3.2); None: none
    latency: int = 0
    """[D] control steps between an action and its execution (True = 1: the previous step's)."""
    motor_noise: float = 0.0  # [O] relative sigma of (v, w)
    randomize: tuple = ()
    """[O] per-episode domain randomisation, ((name, lo, hi), ...) with name in lidar_noise,
    dropout, latency, motor_noise, coupling, accel: each episode draws that value uniformly from
    [lo, hi] instead of the static option's (envs.fidelity)."""
    random_circles: int = 3  # [O] static circles of a 'random' layout
    random_boxes: int = 3  # [O] static boxes of a 'random' layout
    random_movers: int = 2  # [O] movers of a 'random' layout
    worlds: str = "open"
    """[O] families of the 'random' pool (envs.worlds): open, walls, rooms, deadends, movers, or
    several joined by ',' (layouts cycle through them)."""
    difficulty: Union[float, tuple] = 0.5
    """[O] in [0, 1]: gap widths, wall, trap and mover counts (envs.worlds); or a range (lo, hi)
    from which each layout of the pool draws its own."""
    family_difficulty: tuple = ()
    """[O] ((family, difficulty), ...): those families' own difficulty (a number or a range) instead
    of ``difficulty``'s, e.g. (("movers", 1.0),)."""
    random_layouts: int = 32  # [O] size of the 'random' pool
    layout_seed: int = 0  # [O] NumPy seed of the 'random' pool
    weighted_scenes: bool = False
    """[O] resets draw the scene from ``SimState.scene_cdf`` (what a curriculum writes,
    lt_sac.curriculum) instead of uniformly."""
    episode_pairs: int = 1024  # [O] (start, goal) pairs per scene drawn at make time
    pair_seed: int = 0  # [O] NumPy seed of the pairs
    goals_per_scene: Optional[int] = None
    """[O] the pairs' goals are drawn from this many goal points per scene; None: each pair draws
    its own, except with reward='geodesic' (one distance field per goal point: 32)."""
    privileged: tuple = ()
    """[O] features of the state that only the critics see, in ``info["privileged"]``: names of
    envs.privileged (geodesic, fidelity, movers; geodesic needs reward='geodesic'); () for none."""
    oracle_inputs: tuple = ()
    """[O] a diagnostic: names of envs.privileged whose features end the policy's observation too
    (what a policy that saw them would reach; no robot has them, so a run that used them is not
    exported, lt_sac.export); () for none."""
    slots: Optional[tuple] = None
    """[O] (circles, boxes, movers, segments) padding; None: the least the pool needs. Equal
    slots let differently made envs share one compiled step."""

    def __post_init__(self):
        for name in self.scenario_names:
            if name not in scenarios.NAMES + ("random",):
                raise ValueError(f"scenario {name!r} is unknown; allowed: "
                                 f"{', '.join(scenarios.NAMES)}, random, or several joined by ','")
        for name in self.world_families:
            _choice("worlds", name, worlds.NAMES)
        worlds.family_ranges(self.difficulty, self.family_difficulty)
        _choice("observation", self.observation, observation.MODES)
        _choice("regions", self.regions, ("auto", "static", "dynamic"))
        _choice("reward", self.reward, reward.MODES)
        _choice("eps_p_unit", self.eps_p_unit, ("step", "second"))
        _choice("collision", self.collision, ("geometric", "lidar"))
        for name in ("n_beams", "history", "stagnation_steps", "episode_pairs", "random_layouts"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)} must be >= 1")
        for name in ("dt", "time_limit", "goal_radius", "range_max", "robot_radius", "v_max",
                     "w_max", "fov", "proximity_margin", "mover_proximity_margin"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} = {getattr(self, name)} must be > 0")
        for name in ("lidar_noise", "motor_noise", "latency", "action_history", "progress_memory",
                     "trail_memory",
                     "range_min", "start_clearance",
                     "mover_clearance", "min_goal_distance", "random_circles", "random_boxes",
                     "random_movers"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} = {getattr(self, name)} must be >= 0")
        for name in ("proximity_reward", "mover_proximity_reward"):
            if getattr(self, name) > 0:
                raise ValueError(f"{name} = {getattr(self, name)} must be <= 0 (a penalty)")
        if not 0 <= self.dropout <= 1:
            raise ValueError(f"dropout = {self.dropout} must be in [0, 1]")
        for name in ("latency", "progress_memory", "trail_memory"):
            if int(getattr(self, name)) != getattr(self, name):
                raise ValueError(f"{name} = {getattr(self, name)} must be whole control steps")
        if self.fov > 2 * math.pi + 1e-9:
            raise ValueError(f"fov = {self.fov} must be <= 2 pi")
        if not self.range_min < self.range_max:
            raise ValueError(f"range_min = {self.range_min} must be < range_max = {self.range_max}")
        if self.openings and not lidar.is_full_circle(self.fov):
            raise ValueError(f"openings = True needs a full circle (fov = 2 pi), not fov = "
                             f"{self.fov}")
        if not 1 <= self.sparse_beams <= self.n_beams:
            raise ValueError(f"obs_beams = {self.sparse_beams} must be in [1, n_beams = {self.n_beams}]")
        if self.start_clearance < self.robot_radius:
            raise ValueError(f"start_clearance = {self.start_clearance} must be >= robot_radius "
                             f"= {self.robot_radius}: starts inside obstacles")
        if self.accel_limits is not None and (len(self.accel_limits) != 2 or min(self.accel_limits) <= 0):
            raise ValueError(f"accel_limits = {self.accel_limits} must be two positive numbers or None")
        if self.goals_per_scene is not None and self.goals_per_scene < 1:
            raise ValueError(f"goals_per_scene = {self.goals_per_scene} must be >= 1 or None")
        for option in ("privileged", "oracle_inputs"):
            names = getattr(self, option)
            if isinstance(names, str):
                raise ValueError(f"{option} = {names!r} must be a list of names, e.g. "
                                 f'["geodesic", "fidelity"]')
            for name in names:
                _choice(option, name, privileged.NAMES)
            if len(set(names)) != len(names):
                raise ValueError(f"{option} = {names} names a feature twice")
            if "geodesic" in names and self.reward != "geodesic":
                raise ValueError(f"{option} 'geodesic' reads the fields of reward='geodesic', not "
                                 f"reward={self.reward!r}")
        if self.slots is not None and (len(self.slots) != 4 or min(self.slots) < 1):
            raise ValueError(f"slots = {self.slots} must be four positive integers or None")
        self.fidelity_spec()

    @property
    def scenario_names(self) -> tuple[str, ...]:
        return tuple(s.strip() for s in self.scenario.split(","))

    @property
    def world_families(self) -> tuple[str, ...]:
        return tuple(s.strip() for s in self.worlds.split(","))

    @property
    def sparse_beams(self) -> int:
        return self.obs_beams if self.obs_beams is not None else observation.DEFAULT_BEAMS[self.observation]

    @property
    def max_steps(self) -> int:
        return int(round(self.time_limit / self.dt))

    def fidelity_spec(self) -> fidelity.Spec:
        """The static ranges of the per-episode fidelity (``envs.fidelity``)."""
        return fidelity.spec_of(self)

    @property
    def goal_points(self) -> int:
        """Goal points per scene the pairs' goals come from (0: each pair draws its own)."""
        if self.goals_per_scene is not None:
            return self.goals_per_scene
        return GEODESIC_GOALS if self.reward == "geodesic" else 0

    @property
    def uses_stagnation(self) -> bool:
        return self.reward == "ibrm" if self.stagnation is None else self.stagnation

    def reward_params(self) -> reward.RewardParams:
        return reward.RewardParams(
            mode=self.reward, goal=self.goal_reward, collision=self.collision_reward,
            stuck=self.stuck_reward, heading_weight=self.heading_weight,
            heading_offset=self.heading_offset, no_progress=self.no_progress_reward,
            eps_p=self.eps_p, eps_a=self.eps_a, eps_p_unit=self.eps_p_unit,
            stagnation_steps=self.stagnation_steps, proximity=self.proximity_reward,
            proximity_margin=self.proximity_margin, mover_proximity=self.mover_proximity_reward,
            mover_proximity_margin=self.mover_proximity_margin)


GEODESIC_GOALS = 32
"""[O] goal points per scene of the geodesic reward: (S, 32, 60, 60) float32 fields, 0.46 MB a
scene."""


def _choice(name: str, value: str, allowed: tuple) -> None:
    if value not in allowed:
        raise ValueError(f"{name} {value!r} is unknown; allowed: {', '.join(allowed)}")
