"""A trained policy in NumPy alone: read an exported policy file (``python -m lt_sac.export``) and
map a raw LiDAR scan, odometry and a goal to a velocity command (v, w), rebuilding exactly the
observation the policy was trained on. This module imports NumPy and nothing else (not JAX, not
brax, nothing of lt_sac that does): the robot's Python may have only NumPy (Debian's 1.24 works).

The policy file is an ``.npz`` (no pickles) holding each network's layers as arrays
(``actor/0/w``, ``actor/0/b``, ...; ``source/...`` and ``fusion/...`` where the policy has them;
``NAME/input_mean``, ``NAME/input_var`` where a network normalises its input), the policy's beam
angles (``observation/beam_angles``), and ``meta``, a UTF-8 JSON document (a uint8 array):
``format`` = ``FORMAT``, ``version`` = ``VERSION``, and

- ``policy``: ``combine`` is ``plain`` (``a = tanh(mu_actor(s))``), ``fusion`` (FPTM:
  ``a = w(s) tanh(mu_source(view(s))) + (1 - w(s)) tanh(mu_actor(s))`` with ``w(s)`` the sigmoid
  of the fusion network clamped to ``[w_min, w_max]``, or the constant ``fixed_weight``) or
  ``residual`` (``a = clip(tanh(mu_source(view(s))) + tanh(mu_actor(s)), -1, 1)``); ``mu`` is
  the first half of an MLP's output, the deterministic action of SAC's tanh-Gaussian.
- ``networks``: per network, ``layers`` (count), ``layer_norm`` (per layer: its pre-activation
  is normalised over its units, ``(h - mean) / sqrt(var + ln_eps)``, before the ReLU) and
  ``input_norm`` (its input's leading entries are standardised with the running statistics the
  policy was trained with, ``clip((x - mean) / sqrt(var + var_eps), -norm_clip, norm_clip)``);
  ``constants`` holds ``ln_eps``, ``var_eps``, ``norm_clip`` (``lt_sac.nn``, ``lt_sac.normalize``).
- ``observation``: ``mode`` (``raw`` or ``biom``), ``history`` (scans stacked, newest first),
  ``actions`` (past actions in the observation; absent: 0), ``progress`` (the progress memory's
  horizon H in control steps; absent or 0: no memory), ``source_history`` (how many scans
  the source actor sees: ``view(s)`` keeps the newest ``source_history`` scans' features,
  the entries after the scans up to the memories, and the memories the source sees),
  ``source_progress`` (whether the source sees the progress memory; absent: false, and
  ``view(s)`` drops its two entries), ``trail`` (the trail memory's horizon H;
  absent or 0: none), ``source_trail`` (whether the source sees it; absent: false),
  ``openings`` (raw: each scan's features end with its beams' openings; absent: false),
  ``source_openings`` (whether the source sees them; absent: false, and ``view(s)`` keeps each
  scan's ranges only), ``regions`` (BIOM: indices
  into the policy's beams per region; ``region_edges`` in degrees, for readers), ``range_min``,
  ``range_max`` (m), ``diagonal`` (m, the distance scale), ``v_max``, ``w_max`` (the velocity
  scales).
- ``action``: ``v_max`` (m/s), ``w_max`` (rad/s): ``v = (a0 + 1) / 2 v_max``, ``w = a1 w_max``;
  with ``half_track`` (m; absent or null: none) the actions are wheel-limited,
  ``v = (a0 + 1) / 2 max(v_max - half_track |w|, 0)`` (``envs.robot``).
- ``goal_radius`` (m), ``dt`` (s, the control period the policy was trained at), ``provenance``
  (where the policy came from; not read here).

The observation (``envs.observation``) is ``[scan features x history, actions x m, heading / pi,
distance / diagonal, v / v_max, w / w_max, progress memory, trail memory]``, the ``m`` past
actions this controller commanded (in [-1, 1], newest first; the stop action (-1, 0) before the
first, as at an episode's start); the progress memory (with ``progress`` H > 0) is ``min(n / H,
1)`` and ``(distance - best) / diagonal``, where ``best`` is the smallest distance to the goal
since the goal was set and ``n`` the scans since the distance last fell below it (0 at the first
scan); the trail memory (with ``trail`` H > 0) is the trail point ``p`` (the pose at the first
scan, then ``p <- p + (x - p) / H`` at every scan) in the robot's frame (forward, left) over
``range_max``, clipped to [-1, 1].
Scan features: ``raw``, the ranges at the policy's beams over ``range_max``, then with
``openings`` each beam's widest opening over ``range_max`` (the largest ``min`` of two
neighbouring scan beams' cleaned ranges over the pairs with a beam in its sector, the scan beams
nearest to it in angle; ``envs.observation``); ``biom``, per region
min, mean, 2 x population standard deviation and median of those ranges over ``range_max``. heading = angle to the goal minus yaw, wrapped to
[-pi, pi); (v, w) the velocity the robot drove over the last period (odometry's twist).

Scans arrive in any convention: beam ``i`` of a scan points at ``angle_min + i * angle_increment``
(rad, counter-clockwise from the sensor's heading; the increment may be negative; ``angle_max``
is never read, as the LDS-01 driver writes 2 pi there for 360 beams). Each policy beam takes the
scan beam nearest in angle (mod 2 pi); a policy beam farther than half an increment from every
scan beam (a scan of smaller field of view) reads as no return. Missing returns are mapped as
ROBOTIS' TurtleBot3 code maps them, ``+inf`` (Gazebo) -> ``range_max`` and ``NaN`` -> 0, with
the LDS-01 driver's ``0`` (its "no return", ``hls_lfcd_lds_driver``) read as ``range_max`` too;
then every range is clipped to ``[range_min, range_max]`` as the simulator's ray cast is (so a
NaN, and ``-inf``, read as an obstacle at ``range_min``).
"""
from __future__ import annotations

import io
import json
import math
import zipfile
from typing import NamedTuple, Optional, Sequence

import numpy as np

FORMAT = "lt-sac-policy"
VERSION = 1
META = "meta"
COMBINES = ("plain", "fusion", "residual")
MODES = ("raw", "biom")
BURGER_V_MAX, BURGER_W_MAX = 0.22, 2.84
"""The TurtleBot3 Burger's limits (m/s, rad/s), which every command is clamped to by default."""
MEMORIES = ("progress", "trail")
"""The observation's memories (their horizons' keys in ``meta["observation"]``), two entries
each, last and in this order."""
TIE = 1e-4
"""rad: angles closer than this are equal when a scan beam is put in a sector (``opening_map``;
``envs.observation.TIE``)."""
STOP = np.array([-1.0, 0.0])
"""The action of v = 0, w = 0: what the past actions read before an episode's first command."""


class PolicyFileError(ValueError):
    """A policy file that cannot be used: unreadable, another format or version, inconsistent."""


class Network(NamedTuple):
    """An MLP (float64): per layer weights (in, out), bias (out,) and whether its pre-activation
    is layer-normalised; the statistics (mean, var) of its input's leading entries, or None."""

    weights: list
    biases: list
    layer_norm: list
    input_mean: Optional[np.ndarray]
    input_var: Optional[np.ndarray]

    @property
    def sizes(self) -> tuple[int, int]:
        return self.weights[0].shape[0], self.weights[-1].shape[1]


class Policy(NamedTuple):
    """An exported policy: its metadata, its networks (``actor`` always; ``source`` and
    ``fusion`` where ``combine`` needs them), its beams and BIOM regions."""

    meta: dict
    actor: Network
    source: Optional[Network]
    fusion: Optional[Network]
    beam_angles: np.ndarray  # (P,) rad, counter-clockwise from the heading
    regions: tuple  # BIOM: per region, indices into the P beams

    @property
    def openings(self) -> bool:
        """Whether each scan's features end with its beams' openings (raw only)."""
        return bool(self.meta["observation"].get("openings", False))

    @property
    def scan_size(self) -> int:
        """Features per scan."""
        raw = self.meta["observation"]["mode"] == "raw"
        return len(self.beam_angles) * (1 + self.openings) if raw else 4 * len(self.regions)

    @property
    def actions(self) -> int:
        """Past actions in the observation."""
        return int(self.meta["observation"].get("actions", 0))

    @property
    def progress(self) -> int:
        """The progress memory's horizon H (control steps; 0: no memory)."""
        return int(self.meta["observation"].get("progress", 0))

    @property
    def trail(self) -> int:
        """The trail memory's horizon H (control steps; 0: no memory)."""
        return int(self.meta["observation"].get("trail", 0))

    @property
    def obs_size(self) -> int:
        return (self.scan_size * self.meta["observation"]["history"] + 2 * self.actions + 4
                + 2 * len(self.memories()))

    def memories(self, source: bool = False) -> list[str]:
        """The ``MEMORIES`` the policy's observation holds, in order; ``source``: only those its
        source actor sees."""
        obs = self.meta["observation"]
        return [m for m in MEMORIES
                if getattr(self, m) > 0 and (not source or obs.get(f"source_{m}"))]


class Command(NamedTuple):
    """A velocity command: ``v`` (m/s), ``w`` (rad/s); ``reason`` is None when the policy drove,
    else why the command is zero; ``action`` (2,) in [-1, 1] and ``observation`` (obs_size,)
    when the policy drove."""

    v: float
    w: float
    reason: Optional[str] = None
    action: Optional[np.ndarray] = None
    observation: Optional[np.ndarray] = None


# ----------------------------------------------------------------------------------- the file
def _network(arrays: dict, name: str, spec: dict) -> Network:
    n = spec["layers"]
    weights = [arrays[f"{name}/{i}/w"].astype(np.float64) for i in range(n)]
    biases = [arrays[f"{name}/{i}/b"].astype(np.float64) for i in range(n)]
    norm = spec["input_norm"]
    net = Network(weights, biases, [bool(x) for x in spec["layer_norm"]],
                  arrays[f"{name}/input_mean"].astype(np.float64) if norm else None,
                  arrays[f"{name}/input_var"].astype(np.float64) if norm else None)
    if n < 1 or len(net.layer_norm) != n or net.layer_norm[-1]:
        raise ValueError(f"{name}: {n} layers with layer_norm {net.layer_norm} (hidden layers only)")
    for k, (w, b) in enumerate(zip(weights, biases)):
        if w.ndim != 2 or b.shape != (w.shape[1],) or (k and w.shape[0] != weights[k - 1].shape[1]):
            raise ValueError(f"{name} layer {k} has shapes {w.shape}, {b.shape}")
    if norm and not (net.input_mean.ndim == 1 and net.input_var.shape == net.input_mean.shape
                     and net.input_mean.size <= net.sizes[0] and (net.input_var >= 0).all()):
        raise ValueError(f"{name}: input statistics of shapes {net.input_mean.shape}, "
                         f"{net.input_var.shape} for {net.sizes[0]} inputs")
    return net


def parse_policy(arrays: dict, name: str = "policy") -> Policy:
    """The ``Policy`` in ``arrays`` (the file's contents by key); ``PolicyFileError`` naming
    ``name`` and what is wrong when they are not a policy of this ``FORMAT`` and ``VERSION``."""
    if META not in arrays:
        raise PolicyFileError(f"{name} has no '{META}' entry: not an lt-sac policy file")
    try:
        meta = json.loads(arrays[META].tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PolicyFileError(f"{name}: its metadata is not JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise PolicyFileError(f"{name} is not an lt-sac policy file (format "
                              f"{meta.get('format') if isinstance(meta, dict) else None!r}, "
                              f"expected {FORMAT!r})")
    if meta.get("version") != VERSION:
        raise PolicyFileError(f"{name} has format version {meta.get('version')!r}; this "
                              f"controller reads version {VERSION} only: export it again with "
                              f"this version of lt_sac")
    try:
        nets = {k: _network(arrays, k, spec) for k, spec in meta["networks"].items()}
        policy = Policy(meta, nets["actor"], nets.get("source"), nets.get("fusion"),
                        arrays["observation/beam_angles"].astype(np.float64).reshape(-1),
                        tuple(np.asarray(r, np.int64) for r in meta["observation"]["regions"]))
        _check(policy)
    except (KeyError, TypeError, IndexError, ValueError, AttributeError) as e:
        raise PolicyFileError(f"{name} is inconsistent: {type(e).__name__} {e}") from None
    return policy


def _check(policy: Policy) -> None:
    """Raise ValueError unless the networks and the observation layout fit together."""
    meta, obs = policy.meta, policy.meta["observation"]
    combine = meta["policy"]["combine"]
    if combine not in COMBINES or obs["mode"] not in MODES:
        raise ValueError(f"combine {combine!r} / mode {obs['mode']!r} unknown; allowed "
                         f"{COMBINES} / {MODES}")
    if (policy.source is None) != (combine == "plain"):
        raise ValueError(f"a {combine} policy {'has no' if combine == 'plain' else 'needs a'} "
                         f"source actor")
    if combine == "fusion" and policy.fusion is None and meta["policy"].get("fixed_weight") is None:
        raise ValueError("a fusion policy needs a fusion network or a fixed weight")
    half_track = meta["action"].get("half_track")
    if half_track is not None and not (isinstance(half_track, (int, float))
                                       and 0 <= half_track < math.inf):
        raise ValueError(f"action half_track {half_track!r} must be null or a length >= 0 (m)")
    beams = len(policy.beam_angles)
    if (obs["mode"] == "biom") != bool(policy.regions):
        raise ValueError(f"mode {obs['mode']!r} with {len(policy.regions)} regions")
    for r in policy.regions:
        if r.ndim != 1 or len(r) == 0 or r.min() < 0 or r.max() >= beams:
            raise ValueError(f"region {r.tolist()} must hold indices into the {beams} beams")
    for memory in MEMORIES:
        horizon = getattr(policy, memory)
        if horizon < 0 or (obs.get(f"source_{memory}") and not horizon):
            raise ValueError(f"{memory} {horizon} with source_{memory} "
                             f"{obs.get(f'source_{memory}')}: a horizon >= 0, and a source sees a "
                             f"memory only where the policy has one")
    if (policy.openings and obs["mode"] != "raw") or (obs.get("source_openings")
                                                      and not policy.openings):
        raise ValueError(f"openings {policy.openings} with mode {obs['mode']!r} and "
                         f"source_openings {obs.get('source_openings')}: openings need a raw "
                         f"scan, and a source sees them only where the policy has them")
    expected = {"actor": (policy.obs_size, 4), "fusion": (policy.obs_size, 2),
                "source": (len(source_index(policy)), 4)}
    for name, sizes in expected.items():
        net = getattr(policy, name)
        if net is not None and net.sizes != sizes:
            raise ValueError(f"{name} maps {net.sizes[0]} -> {net.sizes[1]} values; the "
                             f"observation needs {sizes[0]} -> {sizes[1]}")


def load_policy(path) -> Policy:
    """The policy in the file at ``path``; ``PolicyFileError`` naming the file when it is
    missing, corrupt, of another format or version, or inconsistent."""
    try:
        with open(path, "rb") as f:
            data = f.read()
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise PolicyFileError(f"policy file {path} does not exist") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise PolicyFileError(f"policy file {path} is corrupt or unreadable: {e}") from None
    return parse_policy(arrays, f"policy file {path}")


# ----------------------------------------------------------------------------------- networks
def mlp(net: Network, x: np.ndarray, constants: dict) -> np.ndarray:
    """``x`` (..., in) through the network: input statistics, then ReLU between layers (layer
    normalisation first where marked), none after the last."""
    if net.input_mean is not None:
        d = net.input_mean.size
        z = (x[..., :d] - net.input_mean) / np.sqrt(net.input_var + constants["var_eps"])
        clip = constants["norm_clip"]
        x = np.concatenate([np.clip(z, -clip, clip), x[..., d:]], axis=-1)
    last = len(net.weights) - 1
    for i, (w, b, norm) in enumerate(zip(net.weights, net.biases, net.layer_norm)):
        x = x @ w + b
        if i < last:
            if norm:
                x = (x - x.mean(axis=-1, keepdims=True)) / np.sqrt(
                    x.var(axis=-1, keepdims=True) + constants["ln_eps"])
            x = np.maximum(x, 0.0)
    return x


def deterministic_action(net: Network, x: np.ndarray, constants: dict) -> np.ndarray:
    """``tanh`` of the mean (the first half of the output) of a tanh-Gaussian actor."""
    out = mlp(net, x, constants)
    return np.tanh(out[..., : out.shape[-1] // 2])


def source_index(policy: Policy) -> np.ndarray:
    """The indices of the observation entries its source actor sees, ``view(s)``: the newest
    ``source_history`` scans' features (each scan's ranges without their openings where the
    source has none), everything after the scans up to the memories, and the two entries of each
    memory the source sees."""
    spec = policy.meta["observation"]
    size, scans = policy.scan_size, policy.scan_size * spec["history"]
    seen = size // 2 if policy.openings and not spec.get("source_openings") else size
    memories = policy.memories()
    end = policy.obs_size - 2 * len(memories)  # the memories' entries, two each, in order
    return np.concatenate([k * size + np.arange(seen) for k in range(spec["source_history"])]
                          + [np.arange(scans, end)]
                          + [end + 2 * memories.index(m) + np.arange(2)
                             for m in policy.memories(source=True)])


def act(policy: Policy, obs: np.ndarray) -> np.ndarray:
    """The deterministic action (..., 2) in [-1, 1] of ``policy`` for observations (..., obs_size)."""
    meta, constants = policy.meta, policy.meta["constants"]
    a_own = deterministic_action(policy.actor, obs, constants)
    combine = meta["policy"]["combine"]
    if combine == "plain":
        return a_own
    a_source = deterministic_action(policy.source, obs[..., source_index(policy)], constants)
    if combine == "residual":
        return np.clip(a_source + a_own, -1.0, 1.0)
    fixed = meta["policy"].get("fixed_weight")
    if fixed is not None:
        w = np.full_like(a_own, fixed)
    else:
        w = np.clip(1.0 / (1.0 + np.exp(-mlp(policy.fusion, obs, constants))),
                    meta["policy"]["w_min"], meta["policy"]["w_max"])
    return w * a_source + (1.0 - w) * a_own


def velocity(policy: Policy, action: np.ndarray) -> tuple[float, float]:
    """(v m/s, w rad/s) of an action in [-1, 1]^2, as the simulator maps it (``envs.robot``)."""
    a, spec = np.clip(action, -1.0, 1.0), policy.meta["action"]
    w = float(a[1] * spec["w_max"])
    top = spec["v_max"] - (spec.get("half_track") or 0.0) * abs(w)
    return float((a[0] + 1.0) * 0.5 * max(top, 0.0)), w


# ----------------------------------------------------------------------------------- the scan
def wrap_angle(a):
    """Angles wrapped to [-pi, pi)."""
    return np.mod(np.asarray(a, np.float64) + math.pi, 2 * math.pi) - math.pi


def beam_map(angles: np.ndarray, count: int, angle_min: float,
             angle_increment: float) -> tuple[np.ndarray, np.ndarray]:
    """For each of the policy's beam ``angles`` (P,) (rad), the index of the nearest beam (mod
    2 pi) of a scan of ``count`` beams at ``angle_min + i * angle_increment``, and whether that
    beam is within half an increment (P,) bool. ValueError on a scan layout that is no layout."""
    if count < 1 or not (math.isfinite(angle_min) and math.isfinite(angle_increment)) \
            or angle_increment == 0.0:
        raise ValueError(f"a scan of {count} beams from angle_min {angle_min} by angle_increment "
                         f"{angle_increment} rad: needs >= 1 beam and a finite, nonzero increment")
    scan = angle_min + np.arange(count) * float(angle_increment)
    gap = np.abs(wrap_angle(scan[None, :] - np.asarray(angles, np.float64)[:, None]))
    index = np.argmin(gap, axis=1)
    covered = gap[np.arange(len(index)), index] <= 0.5 * abs(angle_increment) + 1e-9
    return index, covered


def clean_ranges(ranges: np.ndarray, range_min: float, range_max: float) -> np.ndarray:
    """Ranges (m) with missing returns mapped (+inf and 0 -> ``range_max``, NaN -> 0) and then
    clipped to ``[range_min, range_max]``."""
    r = np.asarray(ranges, np.float64)
    out = np.where(np.isnan(r), 0.0, r)
    out = np.where(np.isposinf(r) | (r == 0.0), range_max, out)
    return np.clip(out, range_min, range_max)


def opening_map(angles: np.ndarray, count: int, angle_min: float,
                angle_increment: float) -> tuple[np.ndarray, np.ndarray]:
    """The neighbouring beam pairs (Q, 2) of a scan of ``count`` beams at ``angle_min + i *
    angle_increment`` (the last and the first too when it spans a full circle), and which of the
    policy's beam ``angles`` (P,) sectors each pair has a beam in (Q, P) bool; a scan beam is in
    the sector of the policy beams nearest to it in angle (mod 2 pi), all of them on a tie (within
    ``TIE`` rad, as the simulator)."""
    scan = angle_min + np.arange(count) * float(angle_increment)
    gap = np.abs(wrap_angle(scan[:, None] - np.asarray(angles, np.float64)[None, :]))
    member = gap <= gap.min(axis=1, keepdims=True) + TIE
    full = count * abs(angle_increment) >= 2 * math.pi - 0.5 * abs(angle_increment)
    first = np.arange(count if full and count > 1 else count - 1)
    pairs = np.stack([first, (first + 1) % count], axis=1)
    return pairs, member[pairs[:, 0]] | member[pairs[:, 1]]


def opening_ranges(ranges: np.ndarray, pairs: np.ndarray, in_sector: np.ndarray,
                   range_max: float) -> np.ndarray:
    """(P,) the widest opening (m) of each policy beam's sector of a scan's cleaned ``ranges``
    (N,): the largest ``min`` of a pair's two ranges over its pairs (``opening_map``);
    ``range_max`` (no return) for a sector without a pair."""
    pair_min = np.minimum(ranges[pairs[:, 0]], ranges[pairs[:, 1]])
    widest = np.where(in_sector, pair_min[:, None], -np.inf).max(axis=0, initial=-np.inf)
    return np.where(np.isfinite(widest), widest, range_max)


def scan_features(policy: Policy, ranges: np.ndarray,
                  openings: Optional[np.ndarray] = None) -> np.ndarray:
    """(scan_size,) features of the ranges (P,) (m, cleaned) at the policy's beams, followed by
    their ``openings`` (P,) m (``opening_ranges``) where the policy has them."""
    obs = policy.meta["observation"]
    if obs["mode"] == "raw":
        both = ranges if openings is None else np.concatenate([ranges, openings])
        return both / obs["range_max"]
    stats = np.array([[r.min(), r.mean(), r.std(), np.median(r)]
                      for r in (ranges[idx] for idx in policy.regions)])
    return (stats / obs["range_max"] * np.array([1.0, 1.0, 2.0, 1.0])).reshape(-1)


def observation(policy: Policy, history: np.ndarray, pose: np.ndarray, vel: np.ndarray,
                goal: np.ndarray, actions: Optional[np.ndarray] = None,
                progress: Optional[tuple[int, float]] = None,
                trail: Optional[np.ndarray] = None) -> np.ndarray:
    """The observation from scan-feature ``history`` (history, scan_size), newest first, the past
    ``actions`` (m, 2), newest first (None: none), pose (x m, y m, yaw rad), the driven (v m/s,
    w rad/s) and the goal (x, y) m, all in one frame, ``progress`` (the scans since the
    distance last fell below its smallest value, that value in m; None: no memory) and the
    ``trail`` point (x, y) m in that frame (None: no memory)."""
    obs = policy.meta["observation"]
    dx, dy = goal[0] - pose[0], goal[1] - pose[1]
    heading, distance = wrap_angle(math.atan2(dy, dx) - pose[2]), math.hypot(dx, dy)
    tail = [heading / math.pi, distance / obs["diagonal"], vel[0] / obs["v_max"],
            vel[1] / obs["w_max"]]
    if progress is not None:
        since, best = progress
        tail += [min(since / policy.progress, 1.0), (distance - best) / obs["diagonal"]]
    if trail is not None:
        tx, ty = trail[0] - pose[0], trail[1] - pose[1]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        tail += list(np.clip(np.array([c * tx + s * ty, c * ty - s * tx]) / obs["range_max"],
                             -1.0, 1.0))
    past = [] if actions is None else [np.asarray(actions, np.float64).reshape(-1)]
    return np.concatenate([np.asarray(history, np.float64).reshape(-1), *past, tail])


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw (rad) of a quaternion (rotation about z of a planar pose)."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


# ----------------------------------------------------------------------------------- the loop
class Controller:
    """The policy in a control loop: ``step`` per scan returns a ``Command``. It keeps the scan
    history (filled with the first scan after ``reset``, as the simulator fills it at an
    episode's start), the progress memory's count and smallest distance and the trail point,
    and refuses, with a zero command and a reason, a scan without any valid return (every range
    inf, NaN or 0: a sensor fault, or nothing within range_max), a non-finite pose or velocity,
    no goal, and a reached goal; each refusal restarts the history, the past actions of the
    observation (which then read as stops) and the memories.
    Commands are clamped to ``v_limit``, ``w_limit`` (the Burger's by default)."""

    def __init__(self, policy: Policy, v_limit: float = BURGER_V_MAX, w_limit: float = BURGER_W_MAX):
        self.policy, self.v_limit, self.w_limit = policy, v_limit, w_limit
        self._maps: dict = {}
        self.reset()

    def reset(self) -> None:
        """Forget the scan history, the past actions and the memories (a new goal: a new
        episode)."""
        self.history: Optional[np.ndarray] = None
        self.actions = np.tile(STOP, (self.policy.actions, 1))
        self.since_best, self.best_distance = 0, math.inf
        self.trail: Optional[np.ndarray] = None

    def beams(self, count: int, angle_min: float, angle_increment: float):
        """``beam_map`` of the policy's beams for this scan layout, and its ``opening_map`` where
        the policy has openings (else None) (cached per layout)."""
        layout = (count, float(angle_min), float(angle_increment))
        if layout not in self._maps:
            self._maps[layout] = (*beam_map(self.policy.beam_angles, *layout),
                                  opening_map(self.policy.beam_angles, *layout)
                                  if self.policy.openings else None)
        return self._maps[layout]

    def _refuse(self, reason: str) -> Command:
        self.reset()
        return Command(0.0, 0.0, reason)

    def step(self, ranges: Sequence[float], angle_min: float, angle_increment: float,
             pose: Sequence[float], vel: Sequence[float], goal: Optional[Sequence[float]]) -> Command:
        """The command for one scan: ``ranges`` (N,) m at ``angle_min + i * angle_increment``
        rad, the robot's ``pose`` (x, y, yaw) and driven ``vel`` (v, w) from odometry, the
        ``goal`` (x, y) in the odometry frame (None: no goal)."""
        meta, obs = self.policy.meta, self.policy.meta["observation"]
        raw = np.asarray(ranges, np.float64).reshape(-1)
        valid = np.isfinite(raw) & (raw > 0.0)
        if not valid.any():
            return self._refuse(f"scan has no valid return (all {raw.size} ranges inf, NaN or 0)")
        try:
            index, covered, openings = self.beams(raw.size, angle_min, angle_increment)
        except ValueError as e:
            return self._refuse(f"scan layout is unusable ({e})")
        pose, vel = np.asarray(pose, np.float64), np.asarray(vel, np.float64)
        if not (np.isfinite(pose).all() and np.isfinite(vel).all()):
            return self._refuse(f"odometry is not finite (pose {pose.tolist()}, velocity "
                                f"{vel.tolist()})")
        if goal is None:
            return self._refuse("no goal")
        goal = np.asarray(goal, np.float64)
        if not np.isfinite(goal).all():
            return self._refuse(f"goal is not finite ({goal.tolist()})")
        distance = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
        if distance < meta["goal_radius"]:
            return self._refuse(f"goal reached ({distance:.3f} m < {meta['goal_radius']} m)")
        cleaned = clean_ranges(raw, obs["range_min"], obs["range_max"])
        ranges_at = np.where(covered, cleaned[index], obs["range_max"])
        widest = None if openings is None else np.where(  # a beam off the scan: no return
            covered, opening_ranges(cleaned, *openings, obs["range_max"]), obs["range_max"])
        features = scan_features(self.policy, ranges_at, widest)
        if self.history is None:
            self.history = np.broadcast_to(features, (obs["history"], features.size)).copy()
            self.trail = pose[:2].copy() if self.policy.trail else None
        else:
            self.history = np.concatenate([features[None], self.history[:-1]], axis=0)
            if self.policy.trail:
                self.trail = self.trail + (pose[:2] - self.trail) / self.policy.trail
        closer = distance < self.best_distance  # always at the first scan (best is inf)
        self.since_best = 0 if closer else self.since_best + 1
        self.best_distance = min(distance, self.best_distance)
        o = observation(self.policy, self.history, pose, vel, goal, self.actions,
                        (self.since_best, self.best_distance) if self.policy.progress else None,
                        self.trail)
        a = act(self.policy, o)
        pushed = np.concatenate([np.clip(a, -1.0, 1.0)[None], self.actions])
        self.actions = pushed[:self.policy.actions]
        v, w = velocity(self.policy, a)
        return Command(float(np.clip(v, -self.v_limit, self.v_limit)),
                       float(np.clip(w, -self.w_limit, self.w_limit)), None, a, o)
