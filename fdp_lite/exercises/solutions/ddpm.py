"""Notebook 01's reference answers."""
import math

import torch


def cosine_alphas_cumprod(num_steps):
    """ᾱ_t (t = 0..T-1, T = num_steps) of the cosine schedule squaredcos_cap_v2, a float tensor (T,):
    f(s) = cos²((s + 0.008)/1.008 · π/2), β_t = min(1 - f((t+1)/T)/f(t/T), 0.999), ᾱ_t = ∏_{s≤t} (1 - β_s)."""
    T = num_steps
    f = lambda s: math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = torch.tensor([min(1 - f((t + 1) / T) / f(t / T), 0.999) for t in range(T)])
    return torch.cumprod(1 - betas, dim=0)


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


def ddim_step(eps, t, x_t, prev_t, alphas_cumprod):
    """x0_pred = (x_t - √(1-ᾱ_t) ε)/√ᾱ_t, then x_prev = √ᾱ_prev x0_pred + √(1-ᾱ_prev) ε (η = 0),
    ᾱ_prev = alphas_cumprod[prev_t], and ᾱ_{-1} = 1 for prev_t = -1 (the step lands on x0_pred)."""
    ab_t = alphas_cumprod[t]
    ab_prev = alphas_cumprod[prev_t] if prev_t >= 0 else torch.tensor(1.0)   # not alphas_cumprod[-1]!
    x0_pred = (x_t - (1 - ab_t).sqrt() * eps) / ab_t.sqrt()
    return ab_prev.sqrt() * x0_pred + (1 - ab_prev).sqrt() * eps
