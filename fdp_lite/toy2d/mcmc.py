"""Composing diffusion models and correcting their samples with MCMC.

- `composed_eps` (Σ w_i ε_i) and `composed_energy` (-Σ w_i log q_t^i, for MALA);
- `score_from_eps`, and the Langevin step sizes `constant_steps` and `sigma2_steps`;
- `ula_step` and `mala_step`: one Langevin step targeting the density at one noise level;
- `sample_with_corrector`: reverse diffusion with K Langevin steps at each noise level, as in
  Du et al., "Reduce, Reuse, Recycle", 2023 (the loop is `NoiseSchedule.sample`'s).

`eps_fn(x, t) -> ε` takes points (N, 2) and an integer step t of a `fdp_lite.diffusion.NoiseSchedule`.
"""
import math

import torch
from tqdm.auto import tqdm

from ..diffusion import NoiseSchedule
from .checks import check_count, check_weights

__all__ = ["composed_eps", "composed_energy", "score_from_eps", "constant_steps", "sigma2_steps", "ula_step",
           "mala_step", "sample_with_corrector"]


def composed_eps(eps_fns, weights=None):
    """ε(x, t) = Σ_i w_i ε_i(x, t): the ε of Π_i q_t^i(x)^{w_i} (a sum of scores)."""
    eps_fns = list(eps_fns)
    if not eps_fns or not all(callable(f) for f in eps_fns):
        bad = next((f for f in eps_fns if not callable(f)), None)
        got = "an empty list" if not eps_fns else f"a list holding {type(bad).__name__}"
        raise ValueError(f"eps_fns: got {got}, expected a non-empty list of callables eps_fn(x, t) -> eps")
    weights = check_weights(weights, len(eps_fns))
    return lambda x, t: sum(w * f(x, t) for w, f in zip(weights, eps_fns))


def composed_energy(dists, schedule, weights=None):
    """energy_fn(x, t) = -Σ_i w_i log q_t^i(x) for exact `Distribution2D`s (MALA needs an energy)."""
    dists = list(dists)
    weights = check_weights(weights, len(dists))
    return lambda x, t: -sum(w * d.diffused_at(t, schedule).log_prob(x) for w, d in zip(weights, dists))


def score_from_eps(eps, t, schedule):
    """∇ log q_t = -ε / √(1-ᾱ_t)."""
    return -eps / (1 - schedule.alpha_bar(t)).sqrt()


def constant_steps(step_size):
    """The same Langevin step size η at every noise level."""
    return lambda t: float(step_size)


def sigma2_steps(schedule, scale):
    """η_t = scale · (1 - ᾱ_t): steps in units of the forward noise variance at that level."""
    return lambda t: float(scale * (1 - schedule.alpha_bar(t)))


def _step(step_size, t):
    eta = step_size(t) if callable(step_size) else float(step_size)
    if not eta > 0:
        raise ValueError(f"step_size: got {eta!r} at t={t}, expected a positive number")
    return eta


def ula_step(x, eps_fn, t, schedule, step_size, generator=None):
    """One unadjusted Langevin step targeting q_t: x + η ∇log q_t(x) + √(2η) z, with ∇log q_t = -ε/√(1-ᾱ_t).

    `step_size`: η (a number) or a callable t -> η.
    """
    eta = _step(step_size, t)
    with torch.no_grad():
        score = score_from_eps(eps_fn(x, t), t, schedule)
    z = torch.randn(x.shape, generator=generator, dtype=x.dtype)
    return x + eta * score + math.sqrt(2 * eta) * z


def _energy_and_grad(energy_fn, x, t):
    x = x.detach().requires_grad_(True)
    with torch.enable_grad():
        e = energy_fn(x, t)
        (g,) = torch.autograd.grad(e.sum(), x)
    return e.detach(), g


def mala_step(x, energy_fn, t, step_size, generator=None):
    """One Metropolis-adjusted Langevin step targeting exp(-E(x, t)); needs the energy, not just ε.

    Returns (x_new, accepted) with `accepted` a bool tensor (N,). The proposal is the ULA move
    x' = x - η∇E + √(2η) z, accepted with probability min(1, π(x')q(x|x') / π(x)q(x'|x)).
    """
    eta = _step(step_size, t)
    e0, g0 = _energy_and_grad(energy_fn, x, t)
    z = torch.randn(x.shape, generator=generator, dtype=x.dtype)
    prop = x - eta * g0 + math.sqrt(2 * eta) * z
    e1, g1 = _energy_and_grad(energy_fn, prop, t)
    log_q_fwd = -((prop - x + eta * g0) ** 2).sum(1) / (4 * eta)
    log_q_bwd = -((x - prop + eta * g1) ** 2).sum(1) / (4 * eta)
    log_alpha = (e0 - e1) + log_q_bwd - log_q_fwd
    u = torch.rand(x.shape[0], generator=generator, dtype=x.dtype)
    accept = u.log() < log_alpha
    return torch.where(accept[:, None], prop.detach(), x), accept


def sample_with_corrector(eps_fn, schedule, n, sampler="ddpm", num_steps=None, corrector_steps=0, step_size=1e-3,
                          generator=None, corrector="ula", energy_fn=None, dim=2, progress=False, return_info=False):
    """Reverse diffusion from x_T ~ N(0, I), with `corrector_steps` MCMC steps at each noise level.

    At each inference step t (descending): K Langevin steps targeting q_t (the composed model's density at
    that level), then one DDPM/DDIM step t → prev_t. The loop is `schedule.sample`'s, with the Langevin
    steps as its `corrector`; with K = 0 this is `schedule.sample`, draw for draw.
    `corrector`: "ula" (uses `eps_fn` only) or "mala" (needs `energy_fn(x, t) -> (N,)`, e.g.
    `composed_energy`). `step_size`: η (number) or callable t -> η (see `constant_steps`, `sigma2_steps`).
    Random draws, all from `generator`: x_T, then per level the corrector's and the step's noise.
    Returns the samples (n, dim), and with `return_info` also {"accept_rate": ...} (MALA; None otherwise).
    """
    if not isinstance(schedule, NoiseSchedule):
        raise ValueError(f"schedule: got {type(schedule).__name__}, expected a fdp_lite.diffusion.NoiseSchedule")
    if corrector not in ("ula", "mala"):
        raise ValueError(f"corrector: got {corrector!r}, expected 'ula' or 'mala'")
    if isinstance(corrector_steps, bool) or not isinstance(corrector_steps, int) or corrector_steps < 0:
        raise ValueError(f"corrector_steps: got {corrector_steps!r}, expected an integer >= 0")
    if corrector == "mala" and corrector_steps > 0 and energy_fn is None:
        raise ValueError("energy_fn: got None, expected energy_fn(x, t) -> (N,) energies: "
                         "MALA needs an energy, not only ε")
    if sampler not in ("ddpm", "ddim"):
        raise ValueError(f"sampler: got {sampler!r}, expected 'ddpm' or 'ddim'")
    n, dim = check_count(n), check_count(dim, "dim")
    levels = len(schedule.timesteps(num_steps))  # checks num_steps before anything is drawn
    accepted, proposed = 0, 0

    def langevin(x, t):
        nonlocal accepted, proposed
        for _ in range(corrector_steps):
            if corrector == "ula":
                x = ula_step(x, eps_fn, t, schedule, step_size, generator)
            else:
                x, acc = mala_step(x, energy_fn, t, step_size, generator)
                accepted += int(acc.sum())
                proposed += acc.numel()
        return x

    bar = None
    if progress:
        bar = tqdm(total=levels, desc=f"{sampler}+{corrector_steps}x{corrector}" if corrector_steps else sampler,
                   leave=False)
    try:
        x_T = torch.randn(n, dim, generator=generator)
        with torch.no_grad():
            x = schedule.sample(eps_fn, x_T, sampler, num_steps, generator=generator,
                                callback=None if bar is None else lambda t, x: bar.update(1),
                                corrector=langevin if corrector_steps else None)
    finally:
        if bar is not None:
            bar.close()
    if return_info:
        return x, {"accept_rate": accepted / proposed if proposed else None}
    return x
