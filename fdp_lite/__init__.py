"""fdp_lite: Factorized Diffusion Policy, small enough for a laptop CPU.

The library behind the fdp-course notebooks: noise schedules and samplers (diffusion),
denoisers (nets), policies (DP, FDP, SDP-style, MoDE-style), the training loop (train),
checkpoints, plots (viz) and homework checks (exercises).
"""
import torch

__version__ = "0.1.0"


def device(name="auto"):
    """'auto' picks CUDA when present, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)
