"""Notebook 01's reference answers."""
import torch


def q_sample(x0, t, noise, alphas_cumprod):
    """x_t = √ᾱ_t x_0 + √(1-ᾱ_t) ε, with ᾱ_t = alphas_cumprod[t] per row of the batch."""
    ab = alphas_cumprod[t].view(-1, *([1] * (x0.dim() - 1)))   # one ᾱ per row, broadcast over the rest
    return ab.sqrt() * x0 + (1 - ab).sqrt() * noise


def ddpm_step(eps, t, x_t, alphas_cumprod, noise):
    """x_{t-1} = (x_t - β_t/√(1-ᾱ_t) ε)/√α_t + σ_t z, σ_t² = β_t (1-ᾱ_{t-1})/(1-ᾱ_t); no noise at t = 0."""
    ab_t = alphas_cumprod[t]
    ab_prev = alphas_cumprod[t - 1] if t > 0 else torch.tensor(1.0)
    alpha_t = ab_t / ab_prev
    beta_t = 1 - alpha_t
    mean = (x_t - beta_t / (1 - ab_t).sqrt() * eps) / alpha_t.sqrt()
    if t == 0:
        return mean
    sigma_t = (beta_t * (1 - ab_prev) / (1 - ab_t)).sqrt()
    return mean + sigma_t * noise
