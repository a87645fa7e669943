"""Confidence intervals for success rates: one policy's episodes, and several seeds of a config.

    wilson_interval(k, n)             # one seed: k successes of n episodes (Wilson score interval)
    t_interval(rates)                 # seeds: mean rate +- t_{K-1} * sd / sqrt(K)
    bootstrap_interval(outcomes)      # seeds: resample seeds, then episodes within each seed

The across-seed intervals answer "what would another training run give": the t interval uses the
K per-seed rates only (wide for K = 3: t_{0.975, 2} = 4.30); the hierarchical bootstrap also counts
the episode noise inside each seed, and with few seeds it is too narrow (it cannot see seed
variation that the K seeds did not show), so tables report both.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

Z95 = 1.959963984540054  # the standard normal's 0.975 quantile


def _check_level(level: float) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")


def wilson_interval(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (successes / n): the interval of p
    for which |successes/n - p| <= z * sqrt(p (1 - p) / n), which stays inside [0, 1] and is not
    empty at 0 or n successes (unlike the normal approximation)."""
    _check_level(level)
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"n must be a positive number of episodes, got {n!r}")
    if int(successes) != successes or not 0 <= successes <= n:
        raise ValueError(f"successes must be an int in [0, n={n}], got {successes!r}")
    z = _normal_quantile(0.5 + level / 2)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def t_interval(rates: Sequence[float], level: float = 0.95) -> tuple[float, float] | None:
    """mean +- t_{(1+level)/2, K-1} * sd / sqrt(K) over the K per-seed rates (clipped to [0, 1]);
    None for fewer than 2 seeds (no spread to estimate)."""
    _check_level(level)
    r = np.asarray(rates, np.float64)
    if r.ndim != 1:
        raise ValueError(f"rates must be a 1-D sequence, got shape {r.shape}")
    if len(r) < 2:
        return None
    from scipy import stats
    half = stats.t.ppf(0.5 + level / 2, len(r) - 1) * r.std(ddof=1) / math.sqrt(len(r))
    m = float(r.mean())
    return max(0.0, m - half), min(1.0, m + half)


def bootstrap_interval(outcomes: Sequence[Sequence[bool]], level: float = 0.95, n_boot: int = 10000,
                       seed: int = 0) -> tuple[float, float]:
    """Percentile interval of the mean success rate over seeds by a two-level bootstrap: each
    resample draws K seeds with replacement, then each drawn seed's episodes with replacement,
    and takes the mean of those seeds' rates. `outcomes`: per seed, its episodes' successes.
    Reproducible (`seed`)."""
    _check_level(level)
    per_seed = [np.asarray(o, np.float64) for o in outcomes]
    if not per_seed or any(o.ndim != 1 or o.size == 0 for o in per_seed):
        raise ValueError("outcomes must hold at least one seed, each with at least one episode")
    rng = np.random.default_rng(seed)
    k = len(per_seed)
    means = np.zeros(n_boot)
    picks = rng.integers(0, k, (n_boot, k))
    for j in range(k):  # seed j's episodes resampled for every draw (used where it was drawn)
        o = per_seed[j]
        rates = rng.binomial(o.size, o.mean(), (n_boot, k)) / o.size  # = resampling o's episodes
        means += np.where(picks == j, rates, 0.0).sum(axis=1)
    means /= k
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def _normal_quantile(q: float) -> float:
    if abs(q - 0.975) < 1e-12:
        return Z95
    from scipy import stats
    return float(stats.norm.ppf(q))
