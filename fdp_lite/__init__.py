"""fdp_lite: Factorized Diffusion Policy, small enough for a laptop CPU.

The library behind the fdp-course notebooks, in layers (each imports only from its own layer or
those below; tests/test_layers.py checks it):

    core             budget, settings, paths, report, diffusion, nets, normalizer
    policies         policies (DP, FDP, SDP-style, MoDE-style), checkpoint
    worlds           toy2d, tasks2d, envs (the suites: arm tasks, MetaWorld), vecenv
    data             data (demonstrations, collection, windows)
    loops            train, evaluate, pipeline (one run), adapt, analysis, policy2d, bench, exercises
    studies          studies (the `reproduce` experiments, their results tables and job runner)
    pictures         viz (rerun plots, meshcat scenes and replays)
    face             cli (python -m fdp_lite ...), course (the course runner), grade

Importing the package imports nothing heavy (no torch): each module imports what it needs.
"""
__version__ = "0.1.0"


def device(name="auto"):
    """The course's device rule: 'auto' picks CUDA when present, else CPU; any other name as given."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)
