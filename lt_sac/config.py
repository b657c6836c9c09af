"""``TrainConfig``: every setting of a training run, the presets, and how an algorithm picks its env.

Static fields (shapes, counts, which algorithm) are hashable and fixed per compile; the numeric
ones listed in ``SWEEPABLE`` become a traced ``sac.Hyper``, so one compile can vmap over them.
Sources: [P] the paper (Table 1), [O] our choice, [M] chosen by measurement (README, "Presets").
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import jax.numpy as jnp

from lt_sac.curriculum import CURRICULA
from lt_sac.fusion import TRANSFER_ALGOS
from lt_sac.sac import Hyper

ALGOS = ("sac", "l-sac") + TRANSFER_ALGOS
LAYER_NORMS = ("none", "critic", "actor", "both")
DISTILL_WHERE = ("everywhere", "movers")
SWEEPABLE = ("lr", "gamma", "tau", "init_alpha", "w_min", "w_max", "distill",
             "target_entropy_per_dim")
PROGRAMS = ("init", "chunk", "evaluation")
"""The programs a run compiles (``lt_sac.sweep.Sweep``), which ``quick_compile`` can name."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    scenario: str = "a"
    """Arena: 'a'-'f', 'random', or several joined by ',' (envs.make)."""
    algo: str = "sac"
    """[P] 'sac' (raw scan, plain reward), 'l-sac' (BIOM), 't-sac' (FPTM, raw), 'lt-sac' (FPTM +
    BIOM + IBRM), 'ft-sac', 'f-sac' (initialised from the pretrained run; f-sac freezes the first
    ``frozen_layers``), 'zero-shot' (the pretrained policy, no training), 'residual' [O],
    'distill' [O] (a new actor distilled towards the pretrained one where the critics prefer its
    action; lt_sac.fusion). Transfer algorithms need ``pretrained``."""
    pretrained: Optional[str] = None
    """Run folder of the source run (an ordinary ``python -m lt_sac.train`` run)."""
    source_env: tuple = ()
    """The source run's observation options as ((name, value), ...), copied from its config when
    the transfer config is made (``lt_sac.runfolder.with_source``), so that this config describes
    its env without reading the source folder. ft-sac, f-sac, zero-shot and residual observe what
    their source observed."""
    pretrained_run: int = 0
    """Which run of the source sweep to transfer from."""
    frozen_layers: int = 1
    """f-sac: leading layers of actor and critics kept frozen (1: the input layer)."""
    preset: str = "fast"
    """'fast' (the quickest configuration to 0.9 success on (a) of the first measurements, which
    every committed experiment records; the field defaults are its values), 'recipe' (``fast``
    with the reward and the learner options that won in experiments/recipe.py), 'geodesic' (the
    recipe on the geodesic potential, whose path the critics see), 'proximity' (geodesic
    with a penalty near obstacles), 'cautious' (proximity with collision -30), 'prioritised' (the
    CLI's default: cautious with prioritised replay, its snapshot every 8 updates, and gamma 0.98)
    or 'paper' (Table 1)."""
    env: tuple = ()
    """Extra env options as ((name, value), ...), applied after the algorithm's and preset's."""
    num_envs: int = 16
    """Environments stepped together each iteration."""
    total_steps: int = 200_000
    """Environment steps over all envs (prefill included); rounded up to whole chunks."""
    episodes: Optional[int] = None
    """Stop once this many training episodes have finished (checked between chunks)."""
    chunk_iterations: int = 500
    """Iterations per compiled chunk; the host reports, evaluates and checkpoints between chunks."""
    learning_starts: int = 2_000
    """Environment steps of uniformly random actions before the first update."""
    updates_per_iteration: int = 1
    """Gradient updates per iteration (one iteration steps every env once)."""
    batch_size: int = 256  # [P]
    buffer_size: int = 100_000
    """Replay capacity in transitions (Table 1: 50,000; more with many envs)."""
    hidden: tuple = (64, 64)
    """Hidden layer widths of actor and critics (paper: 256, 256)."""
    lr: float = 1e-3  # [P] 1e-4 in the paper preset
    lr_end: float = 1.0
    """[O] Learning rate at the last iteration as a fraction of ``lr``, reached linearly over the
    run's ``num_chunks * chunk_iterations`` learning iterations (1: constant, as in the paper)."""
    gamma: float = 0.99  # [P]
    tau: float = 0.005  # [P]
    init_alpha: float = 0.2  # [P]
    target_entropy_per_dim: float = -1.0
    """[P] the temperature's target entropy (nats) per action dimension: the target is this times
    dim(A); at -1 it is the paper's -dim(A) (the target entropy of its Eq. (7), from Haarnoja et
    al. 2018, "Soft Actor-Critic Algorithms and Applications"). Below log 2 = 0.693, the entropy
    of a uniform action on [-1, 1], the most a squashed policy can have."""
    w_min: float = 0.0  # fusion clamp (transfer algorithms)
    w_max: float = 1.0
    distill: float = 0.2
    """[O] algo 'distill': weight of the Q-filtered distillation term relative to the critics'
    mean |Q| (``lt_sac.sac.distillation_loss``; 0.2 on the squared distance summed over the 2
    action dimensions is TD3+BC's alpha = 2.5 on their mean)."""
    distill_where: str = "everywhere"
    """[O] algo 'distill': where the term applies beside the critics' filter: 'everywhere', or
    'movers' (only on the transitions of layouts with moving obstacles: a movers specialist's
    domain; an ``envs.NavEnv`` pool's scenes)."""
    distill_within: Optional[float] = None
    """[O] algo 'distill': the term applies only to the transitions from states within this
    clearance (m) of a mover (``envs.NavEnv.mover_clearance``), on top of ``distill_where``; None:
    wherever ``distill_where`` puts it."""
    distill_statics_beyond: Optional[float] = None
    """[O] algo 'distill': the term applies only to the transitions from states whose walls and
    static shapes are all beyond this clearance (m) (``envs.NavEnv.static_clearance``), on top of
    ``distill_where`` and ``distill_within``: with both, only where what is near is a mover, so
    that a movers specialist's answer to a close mover is not taught for a close wall; None: no
    such condition."""
    distill_filter: bool = True
    """[O] algo 'distill': the critics' filter on the term (Nair et al., 2018); False: the term
    applies on every row where ``distill_where``, ``distill_within`` and
    ``distill_statics_beyond`` put it (behaviour cloning of the teacher)."""
    teacher_envs: int = 0
    """[O] algo 'distill': of the ``num_envs`` training envs, the first ``teacher_envs`` act with
    the frozen teacher's deterministic action wherever the term applies (``distill_where``,
    ``distill_within``, ``distill_statics_beyond``), so that the replay holds the teacher's own
    trajectories and the critics learn what its actions are worth (a guide policy, as in
    jump-start RL, Uchendu et al., 2023); 0: the student acts in every env."""
    distill_init: bool = False
    """[O] algo 'distill': the student's actor and critics start as the source's (ft-sac's start,
    so its hidden sizes, observation and critics' inputs must be the source's) instead of new
    ones; the teacher stays the frozen source."""
    max_grad_norm: Optional[float] = None
    """Global-norm gradient clipping; None: off."""
    layer_norm: str = "none"
    """[O] Parameter-free layer normalisation after every hidden layer (before the ReLU) of the
    'critic's, the 'actor', 'both' or 'none' (BRO, SimBa; ``lt_sac.nn``). Transfer runs: new
    critics may have it; their actors are built by ``lt_sac.fusion`` and ft-sac / f-sac inherit
    the source's networks as they are."""
    obs_norm: bool = False
    """[O] Standardise observations with running statistics (``lt_sac.normalize``), carried in
    ``TrainState.obs_stats``, updated with every observation acted on (prefill included), frozen
    at evaluation. sac / l-sac only: a transfer run's source networks normalise with the source's
    own statistics (``lt_sac.runfolder.load_pretrained``)."""
    n_step: int = 1
    """[O] Rewards summed per critic target, episode ends respected (``lt_sac.nstep``; FastTD3
    uses 3); 1: one-step TD. Needs ``buffer_size`` a multiple of ``num_envs``."""
    priority_alpha: float = 0.0
    """[O] Prioritised replay (``lt_sac.priority``; Schaul et al., 2016, use 0.6): each row is
    drawn in proportion to its last |TD error| to this power; 0: uniform replay (the paper's).
    Static (it sets which sampler is compiled and how priorities are stored)."""
    priority_beta: float = 0.4
    """[O] The importance weights' exponent in the critics' loss with ``priority_alpha`` > 0 (0: no
    correction, 1: the full one; Schaul et al. anneal it from 0.4 to 1, here it is constant)."""
    priority_every: int = 1
    """[O] Updates between the prioritised draws' snapshots of the priorities (``lt_sac.priority``:
    1, the method as written, one pass over the buffer per update; k, one per k updates, the
    draws between reading priorities up to k - 1 updates old)."""
    actor_every: int = 1
    """[O] Critic updates per actor and temperature update (TD3 delays the policy by 2); must
    divide ``chunk_iterations * updates_per_iteration``."""
    crossq: bool = False
    """[O] CrossQ (``lt_sac.sac``): batch renormalisation in the critics, the current and next
    state-action pairs through them as one batch, no target critics (``tau`` unused)."""
    policy_average: float = 0.0
    """[O] What acts at evaluation, recording and export: 0, the actor as last updated; in
    (0, 1), an exponential moving average of its parameters, ``avg <- avg + (1 -
    policy_average) (actor - avg)`` after every learning iteration, started at the actor after
    the prefill (0.999: about the last 1000 iterations; related to the uniform weight averaging
    of Nikishin et al., "Improving Stability in Deep Reinforcement Learning with Weight
    Averaging", 2018). The envs act with the actor being trained, and training is unchanged by
    it (``TrainState.actor_average``; ``lt_sac.trainer.policy_params``). On (f) at 0.999: no
    measurable difference (experiments/README.md, "On top of collision -30")."""
    curriculum: str = "uniform"
    """[O] how training resets pick a layout of the pool: 'uniform', or 'learnability' (p (1 - p)
    from per-layout success counts carried in ``TrainState``, ``lt_sac.curriculum``)."""
    curriculum_mix: float = 0.2
    """[O] share of the uniform distribution in the learnability curriculum's."""
    curriculum_decay: float = 0.999
    """[O] per-iteration decay of the curriculum's counts (a memory of 1000 iterations)."""
    seeds: int = 1
    """Independent runs vmapped in one compile (seed, seed + 1, ...)."""
    seed: int = 0
    eval_every: int = 2
    """Chunks between deterministic evaluations (0: only at the end)."""
    eval_trials: int = 100
    record_episodes: int = 2
    """Deterministic episodes of the first run recorded to episodes.mcap at the end (0: none)."""
    checkpoint_every: int = 1
    """Chunks between checkpoints."""
    cpu_devices: Optional[int] = None
    """[O] JAX devices the host CPU is split into (``jax_num_cpu_devices``, set by
    ``lt_sac.sweep.use_cpu_devices`` before JAX's first operation); the sweep's runs are sharded
    over them, each device's share on a thread of its own. None: JAX's own count (one, unless
    XLA_FLAGS forces more). What five devices for five seeds gain on 2 cores:
    ``benchmarks/cpu_devices.py`` (README, "Sweeps, devices, clusters"). The floating-point
    results differ with the count, so a run is reproduced only with the same value. No effect on
    a GPU's devices."""
    quick_compile: tuple = ()
    """[M] programs of ``PROGRAMS`` compiled at XLA's backend optimisation level 0: they compile
    in 24-41% less CPU time and run slower (the chunk 2.3x, the evaluation 4.6x;
    ``benchmarks/results/compile_levels.json``), and their floating-point results differ from the
    default compile's, so a run is reproduced only with the same value. ``python -m lt_sac.train``
    names init, which runs once (``lt_sac.train.CLI_DEFAULTS``; README, "Presets")."""

    def __post_init__(self):
        if self.algo not in ALGOS:
            raise ValueError(f"algo {self.algo!r} is unknown; allowed: {', '.join(ALGOS)}")
        if self.algo in TRANSFER_ALGOS and self.pretrained is None:
            raise ValueError(f"algo {self.algo!r} transfers a pretrained run: give pretrained "
                             f"= RUN_DIR (--pretrained)")
        if self.preset not in PRESETS:
            raise ValueError(f"preset {self.preset!r} is unknown; allowed: {', '.join(PRESETS)}")
        for name in ("num_envs", "total_steps", "chunk_iterations", "updates_per_iteration",
                     "batch_size", "buffer_size", "seeds", "eval_trials", "checkpoint_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} = {value!r} must be an integer >= 1")
        if self.cpu_devices is not None and (not isinstance(self.cpu_devices, int)
                                             or self.cpu_devices < 1):
            raise ValueError(f"cpu_devices = {self.cpu_devices!r} must be an integer >= 1 or None")
        for name in ("learning_starts", "eval_every", "record_episodes"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} = {getattr(self, name)!r} must be >= 0")
        if self.episodes is not None and self.episodes < 1:
            raise ValueError(f"episodes = {self.episodes} must be >= 1 or None")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden = {self.hidden!r} must be one or more positive widths")
        if self.buffer_size < self.num_envs:
            raise ValueError(f"buffer_size = {self.buffer_size} must be >= num_envs = {self.num_envs}")
        if self.learning_starts > self.total_steps:
            raise ValueError(f"learning_starts = {self.learning_starts} must be <= total_steps "
                             f"= {self.total_steps}")
        if not self.lr > 0:
            raise ValueError(f"lr = {self.lr} must be > 0")
        if not 0 <= self.lr_end <= 1:
            raise ValueError(f"lr_end = {self.lr_end} must be in [0, 1] (a fraction of lr)")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"gamma = {self.gamma} must be in [0, 1)")
        if not 0 < self.tau <= 1:
            raise ValueError(f"tau = {self.tau} must be in (0, 1]")
        if not self.init_alpha > 0:
            raise ValueError(f"init_alpha = {self.init_alpha} must be > 0")
        if not -math.inf < self.target_entropy_per_dim < math.log(2.0):
            raise ValueError(f"target_entropy_per_dim = {self.target_entropy_per_dim} must be "
                             "finite and below log 2 = 0.693 (a uniform action on [-1, 1])")
        if not 0 <= self.w_min <= self.w_max <= 1:
            raise ValueError(f"fusion clamp w_min = {self.w_min}, w_max = {self.w_max} must "
                             f"satisfy 0 <= w_min <= w_max <= 1")
        if not self.distill >= 0:
            raise ValueError(f"distill = {self.distill} must be >= 0")
        if self.distill_where not in DISTILL_WHERE:
            raise ValueError(f"distill_where = {self.distill_where!r} is unknown; allowed: "
                             f"{', '.join(DISTILL_WHERE)}")
        if not (isinstance(self.teacher_envs, int) and 0 <= self.teacher_envs < self.num_envs):
            raise ValueError(f"teacher_envs = {self.teacher_envs!r} must be an integer in [0, "
                             f"num_envs = {self.num_envs}): the student acts in the others")
        for name in ("distill_within", "distill_statics_beyond"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise ValueError(f"{name} = {getattr(self, name)} must be > 0 (m) or None")
        for name, default in (("distill_where", "everywhere"), ("distill_within", None),
                              ("distill_statics_beyond", None),
                              ("distill_init", False), ("distill_filter", True),
                              ("teacher_envs", 0)):
            if getattr(self, name) != default and self.algo != "distill":
                raise ValueError(f"{name} = {getattr(self, name)!r} applies to algo 'distill', "
                                 f"not {self.algo!r}")
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise ValueError(f"max_grad_norm = {self.max_grad_norm} must be > 0 or None")
        if not isinstance(self.quick_compile, tuple) or \
                any(p not in PROGRAMS for p in self.quick_compile):
            raise ValueError(f"quick_compile = {self.quick_compile!r} must be a list of programs "
                             f"out of {', '.join(PROGRAMS)}")
        self._check_recipe()

    def _check_recipe(self) -> None:
        """Validate the learner options (layer_norm, obs_norm, n_step, priority_alpha,
        priority_beta, priority_every, actor_every, crossq, policy_average, curriculum)."""
        if self.layer_norm not in LAYER_NORMS:
            raise ValueError(f"layer_norm = {self.layer_norm!r} is unknown; allowed: "
                             f"{', '.join(LAYER_NORMS)}")
        for name in ("n_step", "actor_every", "priority_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} = {value!r} must be an integer >= 1")
        if self.n_step > 1:
            if self.buffer_size % self.num_envs:
                raise ValueError(f"n_step = {self.n_step} reads each env's transitions every "
                                 f"num_envs rows: buffer_size = {self.buffer_size} must be a "
                                 f"multiple of num_envs = {self.num_envs}")
            if self.learning_starts < self.n_step * self.num_envs:
                raise ValueError(f"n_step = {self.n_step} needs learning_starts >= n_step * "
                                 f"num_envs = {self.n_step * self.num_envs} (a full window before "
                                 f"the first update); got {self.learning_starts}")
        if not (isinstance(self.priority_alpha, (int, float)) and self.priority_alpha >= 0):
            raise ValueError(f"priority_alpha = {self.priority_alpha!r} must be a number >= 0 "
                             f"(0: uniform replay)")
        if not (isinstance(self.priority_beta, (int, float)) and 0 <= self.priority_beta <= 1):
            raise ValueError(f"priority_beta = {self.priority_beta!r} must be in [0, 1]")
        if self.priority_alpha > 0:
            kept = self.num_envs * ((self.n_step - 1) + (0 if self.priority_every == 1 else
                                    -(-self.priority_every // self.updates_per_iteration)))
            if self.buffer_size <= kept:
                raise ValueError(f"buffer_size = {self.buffer_size} leaves no row to draw: "
                                 f"prioritised replay keeps {kept} rows out of its draws (the "
                                 f"n-step windows' newest and, with priority_every = "
                                 f"{self.priority_every}, the rows about to be overwritten); it "
                                 f"must be > {kept}")
        if (self.chunk_iterations * self.updates_per_iteration) % self.actor_every:
            raise ValueError(f"actor_every = {self.actor_every} must divide chunk_iterations * "
                             f"updates_per_iteration = "
                             f"{self.chunk_iterations * self.updates_per_iteration}")
        if not 0 <= self.policy_average < 1:
            raise ValueError(f"policy_average = {self.policy_average} must be in [0, 1) (0: the "
                             f"last actor acts; else the running average's weight on itself)")
        if self.curriculum not in CURRICULA:
            raise ValueError(f"curriculum = {self.curriculum!r} is unknown; allowed: "
                             f"{', '.join(CURRICULA)}")
        if not 0 < self.curriculum_mix <= 1:
            raise ValueError(f"curriculum_mix = {self.curriculum_mix} must be in (0, 1]")
        if not 0 < self.curriculum_decay <= 1:
            raise ValueError(f"curriculum_decay = {self.curriculum_decay} must be in (0, 1]")
        preset_reward = PRESET_ENV[self.preset].get("reward")
        if ALGO_ENV[self.algo].get("reward") == "ibrm" and preset_reward not in (None, "ibrm") \
                and "reward" not in dict(self.env):
            raise ValueError(f"preset {self.preset!r} trains with the {preset_reward!r} reward, which "
                             f"would replace {self.algo}'s IBRM: use preset 'fast' or 'paper' (the "
                             f"paper's algorithms as defined), or set the env option reward")
        if self.crossq and self.critic_layer_norm:
            raise ValueError(f"crossq renormalises the critics' batches: layer_norm = "
                             f"{self.layer_norm!r} must leave the critics out ('none' or 'actor')")
        if self.crossq and self.starts_from_source:
            raise ValueError(f"crossq builds its own critics; algo {self.algo!r}"
                             + (" with distill_init" if self.distill_init else "")
                             + " starts from the source's")
        privileged = self.env_options().get("privileged")
        if self.algo in ("ft-sac", "f-sac") and privileged:
            raise ValueError(f"env option privileged = {list(privileged)} (preset {self.preset!r} "
                             f"or env) needs critics of their own; algo {self.algo!r} starts from "
                             f"the source's: use preset 'recipe', or set privileged = []")
        if self.algo in TRANSFER_ALGOS:
            if self.obs_norm:
                raise ValueError(f"obs_norm applies to sac and l-sac; algo {self.algo!r} acts "
                                 f"through its source's networks, which keep the source's own "
                                 f"statistics")
            own_critics = not self.starts_from_source
            allowed = ("none", "critic") if own_critics else ("none",)
            if self.layer_norm not in allowed:
                raise ValueError(f"layer_norm = {self.layer_norm!r} is not available to algo "
                                 f"{self.algo!r} (allowed: {', '.join(allowed)}): its actor is "
                                 f"built by lt_sac.fusion" + ("" if own_critics else
                                 " and its networks are the source's, as they are"))

    @property
    def starts_from_source(self) -> bool:
        """Whether the trained networks start as the source's (ft-sac, f-sac, distill_init)."""
        return self.algo in ("ft-sac", "f-sac") or self.distill_init

    @property
    def actor_layer_norm(self) -> bool:
        return self.layer_norm in ("actor", "both")

    @property
    def critic_layer_norm(self) -> bool:
        return self.layer_norm in ("critic", "both")

    @property
    def prefill_iterations(self) -> int:
        return math.ceil(self.learning_starts / self.num_envs)

    @property
    def num_chunks(self) -> int:
        remaining = max(self.total_steps - self.prefill_iterations * self.num_envs, 1)
        return math.ceil(remaining / (self.num_envs * self.chunk_iterations))

    @property
    def learning_iterations(self) -> int:
        """Iterations of the whole run after the prefill (the length of the lr schedule)."""
        return self.num_chunks * self.chunk_iterations

    @property
    def steps_per_chunk(self) -> int:
        return self.num_envs * self.chunk_iterations

    def hyper(self) -> Hyper:
        return Hyper(*(jnp.asarray(getattr(self, f), jnp.float32) for f in SWEEPABLE))

    def env_options(self) -> dict[str, Any]:
        """Options for ``envs.make``: the algorithm's, then the preset's, then ``env``."""
        options = dict(ALGO_ENV[self.algo])
        if self.algo in INHERIT_OBSERVATION:
            options.update(dict(self.source_env))
        options.update(PRESET_ENV[self.preset])
        options.update(dict(self.env))
        if self.curriculum != "uniform":
            options["weighted_scenes"] = True
        return options

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["env"] = [list(kv) for kv in self.env]
        d["source_env"] = [list(kv) for kv in self.source_env]
        d["hidden"] = list(self.hidden)
        d["quick_compile"] = list(self.quick_compile)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
        d = dict(d)
        for name in ("env", "source_env"):
            d[name] = tuple((k, hashable(v)) for k, v in d.get(name, ()))
        d["hidden"] = tuple(d.get("hidden", (64, 64)))
        d["quick_compile"] = tuple(d.get("quick_compile", ()))
        return cls(**d)


def hashable(v):
    """``v`` with every list, nested too, made a tuple."""
    return tuple(hashable(x) for x in v) if isinstance(v, list) else v


ALGO_ENV = {
    "sac": {"observation": "raw", "reward": "plain"},
    "l-sac": {"observation": "biom", "reward": "plain"},
    "t-sac": {"observation": "raw", "reward": "plain"},
    "lt-sac": {"observation": "biom", "reward": "ibrm"},
    "ft-sac": {"reward": "plain"},
    "f-sac": {"reward": "plain"},
    "zero-shot": {"reward": "plain"},
    "residual": {"reward": "plain"},
    "distill": {"observation": "raw", "reward": "plain"},
}
INHERIT_OBSERVATION = ("ft-sac", "f-sac", "zero-shot", "residual")
"""Algorithms that see what their pretrained run saw (its observation options)."""

FAST = dict(num_envs=16, hidden=(64, 64), lr=1e-3, batch_size=256, buffer_size=100_000,
            updates_per_iteration=1, learning_starts=2_000, total_steps=200_000,
            chunk_iterations=500)
"""[M] see README "Presets": the quickest configuration found to 0.9 success on (a)."""

RECIPE = dict(FAST, n_step=3)
"""[M] the learner of the ``recipe``, ``geodesic``, ``proximity`` and ``cautious`` presets."""
PRIORITISED = dict(RECIPE, gamma=0.98, priority_alpha=0.6, priority_every=8)
"""[M] the learner of the ``prioritised`` preset: the recipe's with prioritised replay (a snapshot
every 8 updates) and gamma 0.98."""
RECIPE_ENV = {"heading_offset": math.pi, "reward": "potential", "collision_reward": -10.0}
GEODESIC_ENV = {**RECIPE_ENV, "reward": "geodesic", "goals_per_scene": 1024,
                "privileged": ("geodesic",)}
PROXIMITY_ENV = {**GEODESIC_ENV, "proximity_reward": -0.2, "proximity_margin": 0.3}

PRESETS: dict[str, dict[str, Any]] = {
    "fast": FAST,
    # [M] see README "Recipe" (experiments/recipe.py): fast's networks, envs, update-to-data
    # ratio and schedule, with 3-step returns (and the reward of PRESET_ENV["recipe"]).
    "recipe": RECIPE,
    # [M] see README "Presets": the recipe's learner, trained on the geodesic potential with the
    # path given to the critics (experiments/recipe.py, best-geodesic-critic).
    "geodesic": RECIPE,
    # [M] see README "Presets": geodesic with a proximity penalty (experiments/recipe.py,
    # best-geodesic-critic-proximity).
    "proximity": RECIPE,
    # [M] see README "Presets": proximity with collision -30 (experiments/recipe.py,
    # proximity-400k-collision-30, proximity-collision-30).
    "cautious": RECIPE,
    # [M] see README "Presets": cautious with prioritised replay and gamma 0.98 (experiments/recipe.py,
    # proximity-400k-collision-30-priority-gamma-0.98, with a snapshot per update), its snapshot
    # every 8 updates (benchmarks/learning.py on (f), (c), (a)).
    "prioritised": PRIORITISED,
    # [P] Table 1: hidden 256 x 2, lr 1e-4, batch 256, gamma 0.99, tau 0.005, alpha 0.2, 50,000.
    "paper": dict(num_envs=1, hidden=(256, 256), lr=1e-4, batch_size=256, buffer_size=50_000,
                  updates_per_iteration=1, learning_starts=2_000, total_steps=600_000,
                  chunk_iterations=5_000),
}

PRESET_ENV: dict[str, dict[str, Any]] = {
    # [M] the heading correction (envs.reward): without it SAC learns to creep and time out.
    "fast": {"heading_offset": math.pi},
    # [M] the heading correction, progress as a potential (envs.reward) and collision -10
    # (experiments.best: every failure on (c) and (f) is a collision); with 3-step returns.
    "recipe": RECIPE_ENV,
    # [M] the recipe's, with the shortest-path potential (envs.geodesic; a goal point per episode
    # pair, so goals are drawn as without it) and its length and direction seen by the critics
    # only (envs.privileged): the policy's inputs are the recipe's.
    "geodesic": GEODESIC_ENV,
    # [M] geodesic's, with a penalty per step near any obstacle (envs.reward: -0.2 at contact, 0
    # from 0.3 m of clearance on).
    "proximity": PROXIMITY_ENV,
    # [M] proximity's, a collision costing -30 instead of -10: on (f), where every failure is a
    # mover's collision, pooled success 0.938 -> 0.962 at 400 k env steps (5 seeds vmapped),
    # 0.938-0.950 -> 0.955-0.977 one seed per process in 120 s.
    "cautious": {**PROXIMITY_ENV, "collision_reward": -30.0},
    # [M] cautious's.
    "prioritised": {**PROXIMITY_ENV, "collision_reward": -30.0},
    # [P] the reward exactly as written.
    "paper": {},
}


def make_config(preset: str = "fast", **overrides: Any) -> TrainConfig:
    """A ``TrainConfig`` from ``preset``'s values with ``overrides`` on top (any field)."""
    if preset not in PRESETS:
        raise ValueError(f"preset {preset!r} is unknown; allowed: {', '.join(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown config field(s) {unknown}; allowed: {sorted(fields)}")
    values = dict(PRESETS[preset])
    values.update(overrides)
    if isinstance(values.get("env"), dict):
        values["env"] = tuple(sorted(values["env"].items()))
    return TrainConfig(preset=preset, **values)
