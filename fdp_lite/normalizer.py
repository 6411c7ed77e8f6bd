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


def fit_normalizer(policy_or_normalizer, data):
    """Fit the min/max normalizer (data -> [-1, 1]) to demonstrations; returns it.

    `data`: a Demos (its obs and action arrays) or a SequenceDataset (its episodes' obs, its
    action space's actions). Given a policy, its own normalizer is fitted, so checkpoints carry it.
    A policy with relative actions (`config.action_relative_to`) needs a SequenceDataset: it is
    fitted on the relative chunks of every window, whose range depends on the windows.
    """
    norm = getattr(policy_or_normalizer, "normalizer", policy_or_normalizer)
    if not isinstance(norm, Normalizer):
        raise ValueError(f"policy_or_normalizer: got {type(policy_or_normalizer).__name__}, "
                         f"expected a policy or a fdp_lite.normalizer.Normalizer")
    windowed = hasattr(data, "gather") and hasattr(data, "demos")
    if not windowed and not (hasattr(data, "obs") and hasattr(data, "action")):
        raise ValueError(f"demos: got {type(data).__name__}, expected a Demos or a SequenceDataset")
    obs = data.demos.obs if windowed else data.obs
    action = data.action
    if norm.obs_scale.numel() != obs.shape[-1] or norm.action_scale.numel() != action.shape[-1]:
        raise ValueError(f"demos: got obs_dim {obs.shape[-1]}, action_dim {action.shape[-1]}, expected the "
                         f"normalizer's {norm.obs_scale.numel()}, {norm.action_scale.numel()}")
    config = getattr(policy_or_normalizer, "config", None)
    if config is not None and config.action_relative_to:
        if not windowed:
            raise ValueError("demos: got raw demonstrations, expected a SequenceDataset for a policy with "
                             "relative actions (their range depends on the windows)")
        windows = data.gather(torch.arange(len(data)))
        action = policy_or_normalizer.relative(windows["obs"], windows["action"])
    return norm.fit(obs=obs, action=action)
