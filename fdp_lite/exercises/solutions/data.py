"""Notebook 04's reference answer."""
import numpy as np


def window_episode(obs, action, To, H, Ta):
    """One episode (obs (T, Do), action (T, Da)) -> (obs windows (N, To, Do), action windows (N, H, Da)):
    one window per start s = -(To-1) .. T-H+Ta-1, steps outside the episode clamped to 0 .. T-1."""
    T = len(obs)
    starts = np.arange(-(To - 1), T - H + Ta)                        # s = -(To-1) .. T-H+Ta-1
    idx = np.clip(starts[:, None] + np.arange(H)[None, :], 0, T - 1)  # (N, H) steps, clamped = padded
    return obs[idx[:, :To]], action[idx]
