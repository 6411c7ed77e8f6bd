"""Scripted experts (stub: holds the home pose; the real state machines follow)."""
import numpy as np

from .registry import check_task


class Expert:
    def __init__(self, name, seed=None):
        self.name = check_task(name)
        self.seed = seed
        self.mode = 0

    def reset(self, env):
        self.mode = 0

    def act(self, env):
        from . import arm
        return np.r_[arm.HOME_QPOS, -1.0]


def make_expert(name, seed=None):
    return Expert(name, seed=seed)
