"""Scores of a policy and a run: Wilson intervals, Student-t intervals over seeds, the convergence
episode E_s, SPL, and UEM.

Convergence rule (the paper gives none): the training success curve is taken per chunk, smoothed
over a trailing window of at least ``window`` finished episodes; its final level ``F`` is the mean
of the smoothed curve over the last ``tail`` fraction of chunks. The run converges at the first
chunk after which the smoothed curve never again falls more than ``band`` below ``F``, provided
``F >= min_level``; E_s is the number of training episodes finished before that chunk. A run that
never converges gets ``max_episodes`` (the paper uses the maximum episode count), defaulting to all
episodes of the run.
"""
from __future__ import annotations

import functools
import math
from typing import Optional, Sequence

import numpy as np
from jax.scipy.special import betainc


def wilson_interval(successes: float, trials: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval (95% for z = 1.96) of a binomial proportion."""
    if trials <= 0:
        raise ValueError(f"trials = {trials} must be >= 1")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes = {successes} must be in [0, trials = {trials}]")
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@functools.lru_cache(maxsize=None)
def student_t_quantile(p: float, df: int) -> float:
    """The ``p`` quantile (0.5 < p < 1) of Student's t with ``df`` degrees of freedom, by bisection
    on its CDF, 1 - I_{df / (df + t^2)}(df / 2, 1 / 2) / 2 (the regularised incomplete beta).
    Cached: its 60 evaluations of the CDF cost about 30 ms, and a table asks for the same few
    (p, df) again and again."""
    if not 0.5 < p < 1 or df < 1:
        raise ValueError(f"p = {p} must be in (0.5, 1) and df = {df} >= 1")
    cdf = lambda t: 1.0 - 0.5 * float(betainc(df / 2.0, 0.5, df / (df + t * t)))
    lo, hi = 0.0, 1e3
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
    return 0.5 * (lo + hi)


def mean_ci95(values: Sequence[float]) -> tuple[float, float]:
    """(mean, half-width of the 95% Student-t interval) of the finite ``values`` (one per seed);
    the half-width is NaN with fewer than two, the mean NaN with none."""
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan"), float("nan")
    if len(x) == 1:
        return float(x[0]), float("nan")
    return float(x.mean()), student_t_quantile(0.975, len(x) - 1) * float(x.std(ddof=1)) / math.sqrt(len(x))


def cvar(values: Sequence[float], alpha: float = 0.1) -> float:
    """Conditional value at risk of ``values`` (e.g. per-layout success rates): the mean of the
    worst ``ceil(alpha n)`` of them (SFL's worst-alpha% levels)."""
    x = np.sort(np.asarray(values, float))
    if len(x) == 0 or not 0 < alpha <= 1:
        raise ValueError(f"cvar needs values and alpha in (0, 1]; got {len(x)} values, alpha {alpha}")
    return float(x[:math.ceil(alpha * len(x))].mean())


def smoothed_success(episodes: Sequence[float], successes: Sequence[float],
                     window: int = 100) -> np.ndarray:
    """Per chunk, the success rate over the trailing chunks that hold >= ``window`` episodes."""
    e, s = np.asarray(episodes, float), np.asarray(successes, float)
    out = np.zeros(len(e))
    for k in range(len(e)):
        j = k
        while j > 0 and e[j:k + 1].sum() < window:
            j -= 1
        out[k] = s[j:k + 1].sum() / max(e[j:k + 1].sum(), 1.0)
    return out


def convergence_episode(episodes: Sequence[float], successes: Sequence[float], window: int = 100,
                        band: float = 0.1, tail: float = 0.1, min_level: float = 0.5,
                        max_episodes: Optional[float] = None) -> tuple[float, bool]:
    """(E_s, converged) for per-chunk counts of finished ``episodes`` and ``successes``."""
    e = np.asarray(episodes, float)
    total = float(e.sum()) if max_episodes is None else float(max_episodes)
    if len(e) == 0:
        return total, False
    curve = smoothed_success(e, successes, window)
    n_tail = max(1, int(math.ceil(tail * len(curve))))
    level = float(curve[-n_tail:].mean())
    if level < min_level:
        return total, False
    below = np.nonzero(curve < level - band)[0]
    start = 0 if len(below) == 0 else int(below[-1]) + 1
    if start >= len(curve):
        return total, False
    return float(e[:start].sum()), True


def spl(success: np.ndarray, shortest: np.ndarray, path: np.ndarray) -> float:
    """Success weighted by path length (Anderson et al., 2018): mean of S l / max(p, l)."""
    s, l, p = (np.asarray(x, float) for x in (success, shortest, path))
    return float(np.mean(s * l / np.maximum(np.maximum(p, l), 1e-9)))


def uem(success: float, path_length: float, ret: float, convergence_episode: float,
        weights: Sequence[float] = (0.2, 0.2, 0.2, 0.4)) -> float:
    """The paper's unified metric: a S + b / (1 + L) + c R / (1 + |R|) + d / (1 + E_s)."""
    if len(weights) != 4 or abs(sum(weights) - 1.0) > 1e-6 or min(weights) < 0:
        raise ValueError(f"weights = {tuple(weights)} must be four non-negative numbers summing to 1")
    a, b, c, d = weights
    return (a * success + b / (1.0 + path_length) + c * ret / (1.0 + abs(ret))
            + d / (1.0 + convergence_episode))
