"""Confidence intervals for success rates: one policy's episodes, and several seeds of a config.

    wilson_interval(k, n)             # one seed: k successes of n episodes (Wilson score interval)
    t_interval(rates)                 # seeds: mean rate +- t_{K-1} * sd / sqrt(K)
    bootstrap_interval(outcomes)      # seeds: resample seeds, then episodes within each seed
    mcnemar_test(a, b)                # paired: two conditions or policies on the same states

The across-seed intervals answer "what would another training run give": the t interval uses the
K per-seed rates only (wide for K = 3: t_{0.975, 2} = 4.30); the hierarchical bootstrap also counts
the episode noise inside each seed, and with few seeds it is too narrow (it cannot see seed
variation that the K seeds did not show), so tables report both.

The paired test compares two sets of episodes run on the same states (two conditions of one
policy, e.g. "occluded" and "occluded_no_touch", or two policies under one condition): only the
discordant states (a success in one and a failure in the other) say anything about a difference,
and under "no difference" each is equally likely to go either way, so the exact two-sided p-value
is that of a fair-coin binomial test on them (McNemar's exact test).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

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
    # at 0 (n) successes the lower (upper) bound is exactly 0 (1): centre and half are then equal,
    # and their rounded difference (e.g. 1.4e-17 for 0 / 24) would put p outside its own interval
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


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


def bootstrap_interval(
    outcomes: Sequence[Sequence[bool]], level: float = 0.95, n_boot: int = 10000, seed: int = 0
) -> tuple[float, float]:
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


def mcnemar_exact_p(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p-value from the discordant counts: the probability, under a fair
    coin over the n = a_only + b_only discordant pairs, of a split at least as uneven as the
    observed one, min(1, 2 P(X <= min(a_only, b_only))) with X ~ Binomial(n, 1/2); 1 when n = 0."""
    for name, v in (("a_only", a_only), ("b_only", b_only)):
        if isinstance(v, bool) or int(v) != v or v < 0:
            raise ValueError(f"{name} must be a count (int >= 0), got {v!r}")
    a, b = int(a_only), int(b_only)
    n = a + b
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, j) for j in range(min(a, b) + 1)) / 2.0**n  # exact in integers, then scaled
    return min(1.0, 2.0 * tail)


def mcnemar_test(a: Sequence[bool], b: Sequence[bool]) -> dict:
    """McNemar's exact test of two paired sets of outcomes: a[i] and b[i] are the successes of
    the same state (and sampling noise) under the two conditions or policies compared.

    Returns {"n": pairs, "both", "a_only", "b_only", "neither": the 2 x 2 counts, "rate_a",
    "rate_b", "diff": rate_a - rate_b, "p_value": `mcnemar_exact_p(a_only, b_only)`}.
    """
    x, y = np.asarray(a), np.asarray(b)
    if x.ndim != 1 or x.shape != y.shape or x.size == 0:
        raise ValueError(
            f"a and b must be 1-D sequences of the same non-zero length (paired outcomes), "
            f"got shapes {x.shape} and {y.shape}"
        )
    for name, v in (("a", x), ("b", y)):
        if not np.all((v == 0) | (v == 1)):
            raise ValueError(f"{name} must hold successes (bools or 0/1), got values {np.unique(v).tolist()}")
    x, y = x.astype(bool), y.astype(bool)
    a_only, b_only = int(np.sum(x & ~y)), int(np.sum(~x & y))
    return {
        "n": int(x.size),
        "both": int(np.sum(x & y)),
        "a_only": a_only,
        "b_only": b_only,
        "neither": int(np.sum(~x & ~y)),
        "rate_a": float(x.mean()),
        "rate_b": float(y.mean()),
        "diff": float(x.mean() - y.mean()),
        "p_value": mcnemar_exact_p(a_only, b_only),
    }


def paired_episodes(a: Sequence[dict], b: Sequence[dict], key=("index",)) -> tuple[list, list]:
    """The successes of two lists of per-episode results (`evaluate`'s dicts) paired by `key`
    (default the state's index; tables pair by (seed, index)): (a's, b's) over the keys both have,
    in a's order. A key that repeats within a list is an error."""

    def by_key(episodes, which):
        out = {}
        for e in episodes:
            k = tuple(e[f] for f in key)
            if k in out:
                raise ValueError(f"{which} holds two episodes with {dict(zip(key, k))}: cannot pair them")
            out[k] = bool(e["success"])
        return out

    ka, kb = by_key(a, "a"), by_key(b, "b")
    common = [k for k in ka if k in kb]
    return [ka[k] for k in common], [kb[k] for k in common]


def _normal_quantile(q: float) -> float:
    if abs(q - 0.975) < 1e-12:
        return Z95
    from scipy import stats

    return float(stats.norm.ppf(q))
