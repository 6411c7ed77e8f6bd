"""Notebook 06's reference answer."""
import math

import torch


@torch.no_grad()
def fdp_sample_ddim(policy, obs, num_steps, generator):
    """Algorithm 2 with DDIM (eta = 0): the same numbers as policy.sample(obs, "ddim", num_steps, generator=...)."""
    c = policy.config
    obs = policy.check_obs(obs)
    x = torch.randn((obs.shape[0], c.horizon, c.action_dim), generator=generator, device=obs.device)  # x_T, first
    cond = policy.features(obs)                  # (B, To·Do) normalized observation features
    w = policy.router(cond)                      # (B, K): once per chunk

    def eps_fn(x_t, t):                          # Σ_i w_i ε_i
        return torch.einsum("bk,kb...->b...", w, policy.component_eps(x_t, t, cond))

    x = policy.schedule.sample(eps_fn, x, "ddim", num_steps)   # the library's reverse-diffusion loop
    return policy.absolute(obs, policy.normalizer.unnormalize(x, "action"))


def wilson_interval(successes, n, z=1.96):
    """The Wilson score interval (low, high) of a success rate: `successes` out of `n` trials, z = 1.96 for 95%.

    p = s/n; centre = (p + z²/2n) / (1 + z²/n); half = z √(p(1-p)/n + z²/4n²) / (1 + z²/n)."""
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)
