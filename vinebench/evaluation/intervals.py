"""95 % intervals of the figures an evaluation reports: Wilson for a rate, percentile bootstrap for a mean."""

from __future__ import annotations

import math

import numpy as np

#: z of a two-sided 95 % normal interval
Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float] | None:
    """Wilson score interval of a success rate ``successes / n`` (None when n is 0)."""
    if n == 0:
        return None
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def bootstrap_mean_interval(values, rng: np.random.Generator, resamples: int = 2000,
                            level: float = 0.95) -> tuple[float, float] | None:
    """Percentile bootstrap interval of the mean of ``values`` (resampled with ``rng``; None when empty)."""
    x = np.asarray(values, float)
    if x.size == 0:
        return None
    means = x[rng.integers(0, x.size, size=(resamples, x.size))].mean(axis=1)
    tail = (1.0 - level) / 2.0
    return float(np.quantile(means, tail)), float(np.quantile(means, 1.0 - tail))
