"""Notebook 09's reference answer."""
import numpy as np


def hand_path(hand, chunk, action_scale=0.01):
    """Where a MetaWorld action chunk (H, 4) moves the hand from `hand` (3,): each action's move,
    clipped to [-1, 1] and scaled by `action_scale`, added up step by step. Returns (H, 3)."""
    moves = np.clip(np.asarray(chunk, float)[:, :3], -1.0, 1.0) * action_scale
    return np.asarray(hand, float)[None] + np.cumsum(moves, axis=0)
