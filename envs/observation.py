"""Observations: the raw sparse scan (plain SAC) and BIOM region statistics (L-SAC), paper Sec. 3.2.

An observation is ``[scan features x history, actions x action_history, heading, distance, v,
w, progress memory, trail memory]``, every entry in about [-1, 1]:

- ``raw``: the sparse beams' ranges divided by the maximum range (41 beams by default: 45 values
  with the four below, as Table 1).
- ``openings`` (raw only) appends to each scan's features, per sparse beam, the widest opening
  of the full scan around it, over ``range_max``: the longest range that two neighbouring beams
  of the full scan (360 on the LDS-01) both reach, over the neighbouring pairs with a beam in the
  sparse beam's sector (the full scan's beams nearest to it; on a tie, in both). A gap
  in a wall that falls between two sparse beams (8.8 degrees apart at 41 beams: a 0.45 m gap 3 m
  away spans 8.6) shows there; one dropped beam (read as ``range_max``) does not open a pair.
- ``biom``: the sparse beams (60 by default, 6 degrees apart) split into angular regions and, per
  region, min, mean, standard deviation and median of the ranges (Eq. 12), each divided by the
  maximum range (the standard deviation, at most half of it, times 2). ``static`` regions are finer
  in front of the robot (Figure 3a): edges at +-12, +-30, +-54, +-90 degrees and one region behind
  (90 to 270); ``dynamic`` regions are eight equal 45-degree sectors, the first centred ahead
  (Figure 3b). Both give 8 regions, 32 features, a 36-d observation. Regions are (lo, hi) degrees
  counter-clockwise from the heading, hi > lo, and may span the +-180 seam (e.g. (90, 270)).
- heading = angle to the goal minus yaw, wrapped to [-pi, pi), divided by pi; distance to the goal
  divided by the arena diagonal; the previous executed (v / v_max, w / w_max).
- ``history = k`` stacks the scan features of the last k steps, newest first, so that movers can be
  seen moving (k = 1: the paper's single scan).
- ``action_history = m`` adds the last m actions commanded (each (a0, a1) in [-1, 1], newest
  first; the stop action (-1, 0) before an episode's first): with latency, the commands not yet
  executed, the state a delayed system otherwise hides (m = 0: the paper's observation).
- ``progress = H`` appends two entries after ``w``, a memory of the episode's progress that a
  memoryless policy otherwise lacks (is this detour new, or has it been circling?): the control
  steps since the distance to the goal last fell below its smallest value so far, over H (clipped
  to 1), and how far it now is above that smallest value, over the arena diagonal (H = 0: none).
  Both come from odometry and the goal alone, so a robot rebuilds them (``lt_sac.controller``).
- ``trail = H`` appends two entries last, a memory of where the robot has been (along a wall
  with its gap out of sight, which side has it searched?): the trail point, an exponential
  average of the robot's positions since the episode began (the start, then ``p <- p + (x - p) /
  H`` after every step), as a vector from the robot in its own frame (forward, left) over
  ``range_max``, clipped to [-1, 1] (H = 0: none). Odometry alone rebuilds it.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

STATIC_REGIONS = ((-90, -54), (-54, -30), (-30, -12), (-12, 12), (12, 30), (30, 54), (54, 90),
                  (90, 270))
DYNAMIC_REGIONS = tuple((-22.5 + 45 * k, 22.5 + 45 * k) for k in range(8))
DEFAULT_BEAMS = {"raw": 41, "biom": 60}
TIE = 1e-4
"""rad: a full-scan beam this much nearer to one sparse beam than to another is as near to both
(a tie of the simulator's exact grid survives a LaserScan's float32 angle increment)."""
MODES = ("raw", "biom")


class Observer(NamedTuple):
    """Static description of an observation: which beams it needs and how features are made."""

    mode: str
    regions: tuple[np.ndarray, ...]  # beam indices (into the sparse scan) of each BIOM region
    scan_size: int  # features per scan
    history: int
    actions: int = 0  # past actions in the observation (action_history)
    progress: int = 0  # the progress memory's horizon, control steps (0: no memory)
    trail: int = 0  # the trail memory's horizon, control steps (0: no memory)
    openings: bool = False  # raw: each scan's features end with its beams' openings

    @property
    def heading_index(self) -> int:
        """Where heading / pi sits: after the scans and the past actions."""
        return self.scan_size * self.history + 2 * self.actions

    @property
    def size(self) -> int:
        return (self.scan_size * self.history + 2 * self.actions + 4 + 2 * bool(self.progress)
                + 2 * bool(self.trail))


def region_members(angles: np.ndarray, regions: Sequence[tuple[float, float]]) -> tuple[np.ndarray, ...]:
    """Indices of the beams at ``angles`` (rad) that fall in each region (degrees, [lo, hi)).

    Raises ValueError unless every beam lies in exactly one region and no region is empty."""
    deg = np.rad2deg(angles)
    members = []
    for lo, hi in regions:
        if not hi > lo or hi - lo > 360:
            raise ValueError(f"region {(lo, hi)} must have lo < hi <= lo + 360 (degrees)")
        members.append(np.nonzero(np.mod(deg - lo + 1e-9, 360.0) < hi - lo)[0])
    count = np.zeros(len(angles), int)
    for m in members:
        count[m] += 1
    if (count != 1).any():
        bad = np.round(deg[count != 1], 2).tolist()
        raise ValueError(f"regions {list(regions)} must cover the field of view once; beams at "
                         f"{bad} degrees are in {sorted(set(count[count != 1].tolist()))} regions")
    empty = [r for r, m in zip(regions, members) if len(m) == 0]
    if empty:
        raise ValueError(f"regions {empty} contain no beam; use wider regions or more beams")
    return tuple(members)


def make_observer(mode: str, angles: np.ndarray, layout: str = "static",
                  regions: Sequence[tuple[float, float]] | None = None, history: int = 1,
                  actions: int = 0, progress: int = 0, trail: int = 0,
                  openings: bool = False) -> Observer:
    """An ``Observer`` for the sparse beams at ``angles`` (rad) with ``actions`` past actions, a
    progress memory of horizon ``progress`` steps and a trail memory of horizon ``trail`` steps
    (0: none), and with ``openings`` (raw only) the beams' openings after their ranges."""
    if mode not in MODES:
        raise ValueError(f"observation {mode!r} is unknown; allowed: {', '.join(MODES)}")
    if history < 1:
        raise ValueError(f"history {history} must be >= 1")
    if actions < 0:
        raise ValueError(f"action_history {actions} must be >= 0")
    if progress < 0:
        raise ValueError(f"progress_memory {progress} must be >= 0")
    if trail < 0:
        raise ValueError(f"trail_memory {trail} must be >= 0")
    if mode == "raw":
        return Observer("raw", (), len(angles) * (1 + bool(openings)), history, actions, progress,
                        trail, bool(openings))
    if openings:
        raise ValueError("openings = True needs observation = 'raw' (BIOM's regions summarise "
                         "their beams already)")
    if regions is None:
        if layout not in ("static", "dynamic"):
            raise ValueError(f"region layout {layout!r} is unknown; allowed: static, dynamic")
        regions = STATIC_REGIONS if layout == "static" else DYNAMIC_REGIONS
    members = region_members(angles, regions)
    return Observer("biom", members, 4 * len(members), history, actions, progress, trail)


def bitonic_sort(values: jnp.ndarray, axis: int = -1) -> jnp.ndarray:
    """``values`` sorted along ``axis``, whose length must be a power of two.

    A bitonic sorting network: log2(n) (log2(n) + 1) / 2 stages of elementwise min/max between
    the two halves of reshaped blocks, so it vectorises under ``vmap`` (``jnp.sort`` runs row by
    row on CPU) and needs no gather. The axes after ``axis`` stay innermost, so sorting a short
    axis of a (..., n, N) array runs on vectors of length N."""
    axis = axis % values.ndim
    n, lead, trail = values.shape[axis], values.shape[:axis], values.shape[axis + 1:]
    if n & (n - 1):
        raise ValueError(f"bitonic_sort needs a power-of-two length, got {n}")
    x, k = values, 2
    while k <= n:
        j = k // 2
        while j >= 1:
            halves = x.reshape(lead + (n // (2 * j), 2, j) + trail)
            a = jax.lax.index_in_dim(halves, 0, axis + 1, keepdims=False)
            b = jax.lax.index_in_dim(halves, 1, axis + 1, keepdims=False)
            lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
            ascending = ((np.arange(n // (2 * j)) * 2 * j) & k == 0).reshape((-1, 1) + (1,) * len(trail))
            if not ascending.all():
                lo, hi = jnp.where(ascending, lo, hi), jnp.where(ascending, hi, lo)
            x = jnp.stack([lo, hi], axis=axis + 1).reshape(values.shape)
            j //= 2
        k *= 2
    return x


def _padded_size(n: int) -> int:
    return 1 << (n - 1).bit_length()


def _beams_first_statistics(ranges: jnp.ndarray, members: Sequence[np.ndarray]) -> jnp.ndarray:
    """(R, 4, N) statistics of ``ranges`` (N, B), computed with the N scans innermost."""
    sizes = [_padded_size(len(idx)) for idx in members]
    groups = {p: [r for r, q in enumerate(sizes) if q == p] for p in sorted(set(sizes))}
    order = [r for rs in groups.values() for r in rs]
    offsets = np.cumsum([0] + [sizes[r] for r in order])
    layout = np.zeros((offsets[-1], ranges.shape[-1]), np.float32)
    pad = np.full((offsets[-1], 1), np.inf, np.float32)
    for r, start in zip(order, offsets):
        idx = members[r]
        layout[start + np.arange(len(idx)), idx] = 1.0
        pad[start:start + len(idx)] = 0.0
    grouped = jnp.einsum("pb,nb->pn", jnp.asarray(layout), ranges,
                         precision=jax.lax.Precision.HIGHEST) + pad

    blocks, begin = [], 0
    for p, rs in groups.items():
        n = np.array([len(members[r]) for r in rs])[:, None, None]  # (G, 1, 1)
        ranked = bitonic_sort(grouped[begin:begin + p * len(rs)].reshape(len(rs), p, -1), axis=1)
        begin += p * len(rs)
        position = np.arange(p)[None, :, None]
        valid = position < n  # the region's beams, sorted first
        mean = jnp.sum(jnp.where(valid, ranked, 0.0), axis=1, keepdims=True) / n
        var = jnp.sum(jnp.where(valid, jnp.square(ranked - mean), 0.0), axis=1) / n[:, 0]
        middle = (position == (n - 1) // 2) | (position == n // 2)
        median = jnp.sum(jnp.where(middle, ranked, 0.0), axis=1) / middle.sum(axis=1)
        blocks.append(jnp.stack([ranked[:, 0], mean[:, 0], jnp.sqrt(var), median], axis=1))
    return jnp.concatenate(blocks, axis=0)[np.argsort(order)]  # regions back in their order


def region_statistics(ranges: jnp.ndarray, members: Sequence[np.ndarray]) -> jnp.ndarray:
    """(..., R, 4) min, mean, population standard deviation and median of ``ranges`` (..., B) in
    each region.

    One matrix product (exact: a one-hot matrix) lays the beams out region by region, each region
    padded with +inf to a power of two; regions of the same padded size form one (G, p) block,
    sorted by ``bitonic_sort``, from which all four statistics are read with constant masks (the
    +inf pads sort last), so the cost is per block, not per region. The product also makes XLA
    materialise the scan once: read by slices or gathers directly, XLA fuses the whole ray cast
    into every consumer and recomputes it for each (BIOM steps were 5-30x slower than raw).

    The work runs with the scans innermost, (beams, scans), so every min/max acts on vectors as
    long as the batch: under ``vmap`` (a ``custom_vmap`` rule) the batch of scans is computed in
    one call rather than scan by scan, which was 1.7-2.4x slower (beams innermost leaves vectors
    of 1-32 lanes)."""
    @jax.custom_batching.custom_vmap
    def statistics(scans: jnp.ndarray) -> jnp.ndarray:
        flat = scans.reshape(-1, scans.shape[-1])
        stats = jnp.transpose(_beams_first_statistics(flat, members), (2, 0, 1))
        return stats.reshape(scans.shape[:-1] + stats.shape[1:])

    @statistics.def_vmap
    def _batched(axis_size: int, in_batched: list[bool], scans: jnp.ndarray):
        return (region_statistics(scans, members), True) if in_batched[0] else (statistics(scans), False)

    return statistics(ranges)


def opening_pairs(angles: np.ndarray, sparse: np.ndarray) -> np.ndarray:
    """(S, P) indices of the neighbouring pairs (pair ``j``: beams ``j`` and ``j + 1``, the last
    and the first) of a full circle's beams at ``angles`` (N,) rad with a beam in each sparse
    beam's sector (``sparse`` (S,) indices into them), padded by repeating a pair. A beam as near
    to two sparse beams as to either (within ``TIE``) is in both sectors."""
    n = len(angles)
    gap = np.abs(np.mod(angles[:, None] - angles[np.asarray(sparse)][None, :] + np.pi, 2 * np.pi)
                 - np.pi)
    member = gap <= gap.min(axis=1, keepdims=True) + TIE  # (N, S)
    pairs = np.arange(n)
    in_sector = member[pairs] | member[(pairs + 1) % n]  # (pairs, S)
    lists = [pairs[in_sector[:, k]] for k in range(len(sparse))]
    width = max(len(x) for x in lists)
    return np.stack([np.concatenate([x, np.full(width - len(x), x[0])]) for x in lists])


def opening_ranges(ranges: jnp.ndarray, pairs: np.ndarray) -> jnp.ndarray:
    """(S,) the widest opening (m) of each sparse beam's sector of the full scan ``ranges`` (N,)
    m: the largest of ``min(r_j, r_(j+1))`` over its ``pairs`` (``opening_pairs``)."""
    pair_min = jnp.minimum(ranges, jnp.roll(ranges, -1))
    return jnp.max(pair_min[pairs], axis=-1)


def scan_features(observer: Observer, ranges: jnp.ndarray, range_max: float,
                  openings: jnp.ndarray | None = None) -> jnp.ndarray:
    """(scan_size,) normalised features of one sparse scan ``ranges`` (m), followed by its beams'
    ``openings`` (m; ``opening_ranges``) where the observer has them."""
    if observer.mode == "raw":
        return ranges / range_max if openings is None else \
            jnp.concatenate([ranges, openings]) / range_max
    stats = region_statistics(ranges, observer.regions) / range_max
    return (stats * jnp.array([1.0, 1.0, 2.0, 1.0])).reshape(-1)


def progress_memory(since_best: jnp.ndarray, distance: jnp.ndarray, best: jnp.ndarray,
                    horizon: int, diagonal: float) -> jnp.ndarray:
    """(2,) the progress memory's entries: ``since_best`` steps over ``horizon`` (clipped to 1),
    and ``distance`` above the episode's ``best`` (m) over ``diagonal``."""
    return jnp.stack([jnp.minimum(since_best / horizon, 1.0), (distance - best) / diagonal])


def next_best(best: jnp.ndarray, since_best: jnp.ndarray,
              distance: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The smallest distance (m) so far and the steps since it fell, after a step to ``distance``:
    a distance below ``best`` restarts the count."""
    closer = distance < best
    return jnp.where(closer, distance, best), jnp.where(closer, 0, since_best + 1)


def next_trail(trail: jnp.ndarray, xy: jnp.ndarray, horizon: int) -> jnp.ndarray:
    """The trail point (2,) m after a step to the position ``xy`` (2,) m: ``trail + (xy - trail)
    / horizon``."""
    return trail + (xy - trail) / horizon


def trail_memory(trail: jnp.ndarray, pose: jnp.ndarray, range_max: float) -> jnp.ndarray:
    """(2,) the trail memory's entries: the trail point (2,) m seen from ``pose`` (x, y, yaw),
    (forward, left) over ``range_max``, clipped to [-1, 1]."""
    dx, dy = trail[0] - pose[0], trail[1] - pose[1]
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    return jnp.clip(jnp.stack([c * dx + s * dy, c * dy - s * dx]) / range_max, -1.0, 1.0)


def assemble(history: jnp.ndarray, heading: jnp.ndarray, distance: jnp.ndarray,
             vel: jnp.ndarray, diagonal: float, v_max: float, w_max: float,
             actions: jnp.ndarray | None = None, progress: jnp.ndarray | None = None,
             trail: jnp.ndarray | None = None) -> jnp.ndarray:
    """The observation from the scan-feature ``history`` (k, F), the past ``actions`` (m, 2)
    (None: none), heading (rad), distance (m), the executed (v, w), and the ``progress`` and
    ``trail`` memories' (2,) entries (None: none)."""
    tail = jnp.stack([heading / jnp.pi, distance / diagonal, vel[0] / v_max, vel[1] / w_max])
    parts = [history.reshape(-1)] + ([actions.reshape(-1)] if actions is not None else []) + [tail]
    return jnp.concatenate(parts + [m for m in (progress, trail) if m is not None])
