"""Intervals for success rates: one run's episodes (Wilson), and across training runs (t)."""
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


# two-sided 95% Student-t quantiles t_{0.975, df} for df = 1 .. 30 (beyond: the normal's 1.96 is
# within 2% of them)
T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def run_interval(values):
    """A policy's mean over training runs (one value per run: its success rate) with the 95%
    t-interval across runs: {"mean", "low", "high", "runs", "std"}. How sure the *training recipe's*
    success is: the spread between runs (other seeds: other demonstrations, initial weights, batches)
    is part of it, which a Wilson interval pooled over one run's episodes leaves out. With one run
    there is no spread to measure: low and high are None."""
    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or len(x) < 1 or not np.isfinite(x).all():
        raise ValueError(f"values: got {values!r}, expected one finite number per run (at least one)")
    mean = float(x.mean())
    if len(x) == 1:
        return {"mean": mean, "low": None, "high": None, "runs": 1, "std": None}
    std = float(x.std(ddof=1))
    half = (T975[len(x) - 2] if len(x) - 1 <= len(T975) else 1.96) * std / math.sqrt(len(x))
    return {"mean": mean, "low": mean - half, "high": mean + half, "runs": len(x), "std": std}


def paired_difference(a, b):
    """The mean difference a − b between two policies over paired runs (run i of each trained on the
    same seed's data, or adapted from the same pretrained checkpoint, and scored on the same
    evaluation episodes), with the 95% t-interval of the per-pair differences (`run_interval`).
    Pairing removes what the two runs share (the seed's demonstrations, the episodes' start states),
    so the interval is narrower than the two policies' own intervals suggest."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"a, b: got {len(a)} and {len(b)} runs, expected the same runs of both (paired by seed)")
    return run_interval(a - b)
