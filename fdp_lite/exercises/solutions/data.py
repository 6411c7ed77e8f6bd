"""Notebook 04's reference answer."""
import numpy as np


def window_episode(obs, action, To, H, Ta):
    """One episode (obs (L, Do), action (L, Da)) -> (obs windows (N, To, Do), action windows (N, H, Da)):
    one window per start s = -(To-1) .. L-H+Ta-1 (at least one, for an episode shorter than H), steps
    outside the episode clamped to 0 .. L-1."""
    L = len(obs)
    starts = np.arange(-(To - 1), max(L - H + Ta, -(To - 1) + 1))    # s = -(To-1) .. L-H+Ta-1, at least one
    idx = np.clip(starts[:, None] + np.arange(H)[None, :], 0, L - 1)  # (N, H) steps, clamped = padded
    return obs[idx[:, :To]], action[idx]


def minmax_scale_offset(x, eps=1e-4):
    """x: (N, D) data. Returns (scale (D,), offset (D,)) with x·scale + offset in [-1, 1] per dimension:
    min -> -1, max -> +1; a dimension whose half-range (max - min)/2 is <= eps keeps scale 1 and is
    shifted so that its value maps to 0."""
    x = np.asarray(x, dtype=np.float64)
    lo, hi = x.min(0), x.max(0)
    half = (hi - lo) / 2
    scale = np.where(half > eps, 1 / np.maximum(half, eps), 1.0)
    return scale, -(lo + half) * scale
