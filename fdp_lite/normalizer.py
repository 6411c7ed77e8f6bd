"""Per-dimension min/max normalizer to [-1, 1] for observations and actions.

It lives inside the policy (as buffers), so it is saved in every checkpoint. Until `fit` is
called it is the identity.
"""
import torch
from torch import nn


class Normalizer(nn.Module):
    def __init__(self, obs_dim, action_dim):
        super().__init__()
        for name, dim in (("obs", obs_dim), ("action", action_dim)):
            self.register_buffer(f"{name}_scale", torch.ones(dim))
            self.register_buffer(f"{name}_offset", torch.zeros(dim))

    @torch.no_grad()
    def fit(self, obs=None, action=None, eps=1e-4):
        """Set the statistics from data: obs (..., Do), action (..., Da); either may be None."""
        for name, x in (("obs", obs), ("action", action)):
            if x is None:
                continue
            x = torch.as_tensor(x, dtype=torch.float32).reshape(-1, getattr(self, f"{name}_scale").numel())
            lo, hi = x.min(0).values, x.max(0).values
            half = (hi - lo) / 2
            scale = torch.where(half > eps, 1 / half.clamp(min=eps), torch.ones_like(half))
            getattr(self, f"{name}_scale").copy_(scale)
            getattr(self, f"{name}_offset").copy_(-(lo + half) * scale)
        return self

    def normalize(self, x, name):
        return x * getattr(self, f"{name}_scale") + getattr(self, f"{name}_offset")

    def unnormalize(self, x, name):
        return (x - getattr(self, f"{name}_offset")) / getattr(self, f"{name}_scale")
