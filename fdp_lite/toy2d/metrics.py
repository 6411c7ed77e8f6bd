"""Sample-quality numbers for 2D point clouds, deterministic (no randomness inside).

- `energy_distance` and `mmd`: how far two samples' distributions are apart;
- `nearest_mode_spread` and `fraction_near`: how sharp a sample is around known mode centres.
"""
import torch

from .checks import as_points

__all__ = ["energy_distance", "mmd", "nearest_mode_spread", "fraction_near"]


def _mean_pairwise(a, b, fn, exclude_diagonal, chunk=2048):
    total = torch.zeros((), dtype=torch.float64)
    for i in range(0, a.shape[0], chunk):
        blk = fn(torch.cdist(a[i:i + chunk], b))
        if exclude_diagonal:
            j = torch.arange(blk.shape[0])
            blk[j, i + j] = 0.0
        total += blk.sum()
    count = a.shape[0] * b.shape[0] - (a.shape[0] if exclude_diagonal else 0)
    return total / count


def energy_distance(x, y, unbiased=True):
    """Squared energy distance 2E|X-Y| - E|X-X'| - E|Y-Y'| between two samples (N, 2) and (M, 2).

    Zero exactly when the distributions agree; with `unbiased=True` (U-statistics inside each sample)
    its expectation is 0 for two samples of one distribution, so it can come out slightly negative.
    Computed in float64, in chunks, with no randomness: the same inputs give the same number.
    """
    x = as_points(x, "x").double()
    y = as_points(y, "y").double()
    if unbiased and (x.shape[0] < 2 or y.shape[0] < 2):
        raise ValueError(f"x, y: got {x.shape[0]} and {y.shape[0]} points, "
                         "expected at least 2 each for the unbiased estimate")
    ident = lambda d: d
    xy = _mean_pairwise(x, y, ident, False)
    xx = _mean_pairwise(x, x, ident, unbiased)
    yy = _mean_pairwise(y, y, ident, unbiased)
    return float(2 * xy - xx - yy)


def mmd(x, y, bandwidths=(0.02, 0.05, 0.1, 0.2, 0.5)):
    """Squared maximum mean discrepancy with a sum of Gaussian kernels exp(-|a-b|²/2h²), unbiased."""
    x = as_points(x, "x").double()
    y = as_points(y, "y").double()
    bandwidths = [float(h) for h in bandwidths]
    if not bandwidths or min(bandwidths) <= 0:
        raise ValueError(f"bandwidths: got {bandwidths}, expected a non-empty list of positive numbers")
    if x.shape[0] < 2 or y.shape[0] < 2:
        raise ValueError(f"x, y: got {x.shape[0]} and {y.shape[0]} points, expected at least 2 each")
    k = lambda d: sum(torch.exp(-(d**2) / (2 * h * h)) for h in bandwidths)
    return float(_mean_pairwise(x, x, k, True) + _mean_pairwise(y, y, k, True) - 2 * _mean_pairwise(x, y, k, False))


def nearest_mode_spread(x, modes, within=None):
    """Root-mean-square distance of each point to its nearest mode: how sharp a sample is.

    With `within`, only points closer than that to some mode count (the width of the modes, not
    the stragglers between them); see `fraction_near` for how many those are.
    """
    x = as_points(x, "x")
    modes = as_points(torch.as_tensor(modes, dtype=torch.float32), "modes")
    d = torch.cdist(x, modes).min(dim=1).values
    if within is not None:
        d = d[d < within]
        if d.numel() == 0:
            return float("nan")
    return float(d.pow(2).mean().sqrt())


def fraction_near(x, modes, radius):
    """The fraction of points within `radius` of some mode."""
    x = as_points(x, "x")
    modes = as_points(torch.as_tensor(modes, dtype=torch.float32), "modes")
    return float((torch.cdist(x, modes).min(dim=1).values < radius).float().mean())
