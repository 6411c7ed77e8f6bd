"""Intervals for success rates."""
import math

import numpy as np


def wilson_interval(successes, n, z=1.96):
    """The Wilson score interval (low, high) for `successes` out of `n` (95% for z = 1.96): how sure
    one trained policy's success rate is, from its episodes."""
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n: got {n!r}, expected an integer >= 1")
    if not 0 <= successes <= n:
        raise ValueError(f"successes: got {successes!r}, expected 0 <= successes <= n={n}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high
