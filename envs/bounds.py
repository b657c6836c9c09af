"""Elementwise bounds of a ``NavEnv`` observation: the boxes of its gymnax and Gymnasium faces.

The observation (``envs.observation.assemble``) is ``history`` scan features, the past actions,
then heading / pi, distance / arena diagonal, v / v_max and w / w_max, and the progress and trail
memories:

- scan features lie in [0, 1]: ranges (and openings, a min of two of them) are clipped to
  [range_min, range_max] and divided by range_max; BIOM's min, mean and median likewise, and its
  doubled standard deviation of values in [0, 1] is at most 1; a float32 mean of ranges all at
  range_max can round a few ulp above 1 (measured 1.0000001), so their bound is
  ``1 + ROUNDING``;
- heading is wrapped to [-pi, pi), so heading / pi is in [-1, 1];
- the robot never leaves the arena by more than one step, and goals keep ``start_clearance`` from
  the walls, so distance / diagonal is in [0, 1];
- v is clipped to [0, v_max]; w = a w_max with a in [-1, 1], unless motor noise scales it or
  acceleration limits step it (both can leave it a little past w_max): then w is unbounded;
- past actions are in [-1, 1]; the progress memory's count over its horizon is clipped to
  [0, 1], and the distance above the episode's smallest (which includes the current one) is in
  [0, 1] of the diagonal as the distance itself is; the trail memory is clipped to [-1, 1];
- the diagnostic ``oracle_inputs`` after them are left unbounded.
"""
from __future__ import annotations

import numpy as np

from envs.nav_env import NavEnv

TAIL = 4
"""Entries after the scan features: heading, distance, v, w."""
ROUNDING = 1e-4
"""Slack above 1 for the scan features: the float32 error of a mean over at most 360 beams is
below 360 ulp (2e-5)."""


def observation_bounds(nav: NavEnv) -> tuple[np.ndarray, np.ndarray]:
    """(low, high), each float32 (observation_size,), for ``nav``'s observation."""
    spec = nav.fidelity_spec
    w = np.inf if spec.on("motor_noise") or spec.on("accel") else 1.0
    actions = 2 * nav.observer.actions
    memory, trail = 2 * bool(nav.observer.progress), 2 * bool(nav.observer.trail)
    scan = nav.observer.size - TAIL - actions - memory - trail
    oracle = np.full(nav.observation_size - nav.observer.size, np.inf)
    low = np.concatenate([np.zeros(scan), np.full(actions, -1.0), [-1.0, 0.0, 0.0, -w],
                          np.zeros(memory), np.full(trail, -1.0), -oracle]).astype(np.float32)
    high = np.concatenate([np.full(scan, 1.0 + ROUNDING), np.ones(actions), [1.0, 1.0, 1.0, w],
                           np.ones(memory), np.ones(trail), oracle]).astype(np.float32)
    return low, high
