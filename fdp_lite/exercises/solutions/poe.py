"""Notebook 02's reference answers."""
import math

import torch


def product_of_gaussians(mu1, cov1, mu2, cov2, w1=1.0, w2=1.0):
    """Precisions add (weighted): Λ = w1 Σ1⁻¹ + w2 Σ2⁻¹, mean = Λ⁻¹ (w1 Σ1⁻¹ μ1 + w2 Σ2⁻¹ μ2)."""
    prec1, prec2 = torch.linalg.inv(cov1), torch.linalg.inv(cov2)
    cov = torch.linalg.inv(w1 * prec1 + w2 * prec2)
    mean = cov @ (w1 * prec1 @ mu1 + w2 * prec2 @ mu2)
    return mean, cov


def composed_eps(eps_fns, weights):
    """The function ε(x, t) = Σ_i w_i ε_i(x, t), for any number of models."""
    return lambda x, t: sum(w * f(x, t) for w, f in zip(weights, eps_fns))


def ula_step(x, eps_fn, t, schedule, eta, z):
    """One ULA step targeting q_t: x + η ∇log q_t(x) + √(2η) z, with ∇log q_t(x) = −ε(x, t) / √(1 − ᾱ_t)."""
    score = -eps_fn(x, t) / (1 - schedule.alphas_cumprod[t]).sqrt()
    return x + eta * score + math.sqrt(2 * eta) * z
