"""The input checks the 2D worlds share (`toy2d`, `tasks2d`, `policy2d`).

Each returns its argument (converted where that is harmless) or raises a ValueError in the
project's style: `name: got X, expected Y`.
"""
import torch


def as_points(x, name, dim=2):
    """`x` as a float tensor of shape (N, dim), or a ValueError naming `name`."""
    if not torch.is_tensor(x):
        raise ValueError(f"{name}: got {type(x).__name__}, expected a torch tensor of shape (N, {dim})")
    if x.dim() != 2 or x.shape[1] != dim:
        raise ValueError(f"{name}: got shape {tuple(x.shape)}, expected (N, {dim})")
    if x.shape[0] == 0:
        raise ValueError(f"{name}: got 0 points, expected at least 1")
    return x if x.is_floating_point() else x.float()


def check_count(n, name="n"):
    """`n` if it is an integer >= 1 (not a bool), else a ValueError naming `name`."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"{name}: got {n!r}, expected an integer >= 1")
    return n


def check_weights(weights, k, name="weights"):
    """`k` weights as floats (all 1.0 when `weights` is None), else a ValueError naming `name`."""
    if weights is None:
        return [1.0] * k
    weights = [float(w) for w in weights]
    if len(weights) != k:
        raise ValueError(f"{name}: got {len(weights)} weights, expected {k} (one per model)")
    return weights
