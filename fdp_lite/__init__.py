"""fdp_lite: Factorized Diffusion Policy, small enough for a laptop CPU.

The library behind the fdp-course notebooks, in layers (each imports only from its own layer or
those below; tests/test_layers.py checks it):

    core             budget, paths, report, diffusion, nets, normalizer
    policies         policies (DP, FDP, SDP-style, MoDE-style), checkpoint
    worlds and data  toy2d, tasks2d, envs (the arm tasks), data (demonstrations, windows)
    loops            train, evaluate, experiments, adapt, policy2d, bench, exercises
    pictures         viz (rerun plots, meshcat scenes and replays)
    face             cli (python -m fdp_lite ...), course (the course runner)
"""
import torch

__version__ = "0.1.0"


def device(name="auto"):
    """The course's device rule: 'auto' picks CUDA when present, else CPU; any other name as given."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)
