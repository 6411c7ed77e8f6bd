"""Noise schedule, forward noising and the two reverse steps (DDPM ancestral, DDIM).

The reverse steps take ε; a denoiser that predicts the clean sample x0 instead ("sample"
prediction) is turned into ε with `eps_from_x0` (ε and x0 are affine in each other at a fixed
step). The formulas follow Ho et al. (DDPM) and Song et al. (DDIM);
the defaults (100 training steps, `squaredcos_cap_v2` betas, `fixed_small` variance,
clip of the predicted clean sample to [-1, 1], "leading" timestep spacing) are Diffusion
Policy's, and tests check each step against diffusers' schedulers to 1e-5.
"""
import math

import torch

BETA_SCHEDULES = ("squaredcos_cap_v2", "linear")
SAMPLERS = ("ddpm", "ddim")


def cosine_betas(num_steps, max_beta=0.999):
    """Betas of the cosine schedule (Nichol & Dhariwal): alpha_bar(s) = cos²((s + 0.008)/1.008 · π/2)."""
    alpha_bar = lambda s: math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = [min(1 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta) for i in range(num_steps)]
    return torch.tensor(betas, dtype=torch.float32)


class NoiseSchedule:
    """A discrete diffusion of `num_train_steps` steps: x_t = √ᾱ_t x_0 + √(1-ᾱ_t) ε."""

    def __init__(self, num_train_steps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True, clip_range=1.0):
        if not isinstance(num_train_steps, int) or num_train_steps < 1:
            raise ValueError(f"num_train_steps: got {num_train_steps!r}, expected an integer >= 1")
        if beta_schedule == "squaredcos_cap_v2":
            self.betas = cosine_betas(num_train_steps)
        elif beta_schedule == "linear":
            self.betas = torch.linspace(1e-4, 0.02, num_train_steps, dtype=torch.float32)
        else:
            raise ValueError(f"beta_schedule: got {beta_schedule!r}, expected one of {BETA_SCHEDULES}")
        self.num_train_steps = num_train_steps
        self.beta_schedule = beta_schedule
        self.clip_sample = clip_sample
        self.clip_range = clip_range
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = torch.cumprod(self.alphas, dim=0)
        self._ab_list = self.alphas_cumprod.tolist()  # ᾱ_t as Python floats, for the reverse steps

    # -- helpers -------------------------------------------------------------------------
    def alpha_bar(self, t):
        """ᾱ_t; t < 0 means 'before the first step' (ᾱ = 1)."""
        return self.alphas_cumprod[t] if t >= 0 else torch.tensor(1.0)

    def timesteps(self, num_steps=None):
        """Descending inference timesteps, evenly spaced from 0 ('leading' spacing)."""
        n = self.num_train_steps if num_steps is None else num_steps
        if not isinstance(n, int) or not 1 <= n <= self.num_train_steps:
            raise ValueError(f"num_steps: got {num_steps!r}, expected an integer in [1, {self.num_train_steps}]")
        ratio = self.num_train_steps // n
        return [i * ratio for i in reversed(range(n))]

    def q_sample(self, x0, t, noise):
        """Forward noising: x_t for a batch of clean samples x0 (B, ...) at integer steps t (B,)."""
        ab = self.alpha_bar_like(t, x0)
        return ab.sqrt() * x0 + (1 - ab).sqrt() * noise

    def alpha_bar_like(self, t, x):
        """ᾱ_t for an integer step or a (B,) tensor of steps, shaped to broadcast against x."""
        if torch.is_tensor(t) and t.dim() > 0:
            return self.alphas_cumprod.to(x.device)[t].view(-1, *([1] * (x.dim() - 1)))
        return self.alpha_bar(int(t)).to(x.device)

    def _roots(self, t, x):
        """(√ᾱ_t, √(1-ᾱ_t)): Python floats for an integer step (no tensor work per denoising step),
        tensors shaped to broadcast against x for a (B,) tensor of steps."""
        if torch.is_tensor(t) and t.dim() > 0:
            ab = self.alpha_bar_like(t, x)
            return ab.sqrt(), (1 - ab).sqrt()
        ab = self._ab_float(t)
        return math.sqrt(ab), math.sqrt(1 - ab)

    def eps_from_x0(self, x_t, x0, t):
        """The ε that x_t and a predicted clean sample x0 imply at step t (int or (B,) steps)."""
        a, s = self._roots(t, x_t)
        return (x_t - a * x0) / s

    def x0_from_eps(self, x_t, eps, t):
        """The clean sample (unclipped) that x_t and ε imply at step t (int or (B,) steps)."""
        a, s = self._roots(t, x_t)
        return (x_t - s * eps) / a

    def predict_x0(self, x_t, eps, t):
        """The clean sample implied by ε at step t, clipped when `clip_sample`."""
        x0 = self.x0_from_eps(x_t, eps, t)
        return x0.clamp(-self.clip_range, self.clip_range) if self.clip_sample else x0

    # -- reverse steps -------------------------------------------------------------------
    def ddpm_step(self, eps, t, x_t, prev_t=None, noise=None):
        """One ancestral step x_t → x_prev (posterior mean + fixed_small variance)."""
        prev_t = t - 1 if prev_t is None else prev_t
        ab_t, ab_prev = self._ab_float(t), self._ab_float(prev_t)
        alpha_t = ab_t / ab_prev
        beta_t = 1 - alpha_t
        x0 = self.predict_x0(x_t, eps, t)
        mean = (math.sqrt(ab_prev) * beta_t / (1 - ab_t)) * x0 + (math.sqrt(alpha_t) * (1 - ab_prev) / (1 - ab_t)) * x_t
        if t > 0:
            var = max((1 - ab_prev) / (1 - ab_t) * beta_t, 1e-20)
            noise = torch.randn_like(x_t) if noise is None else noise
            mean = mean + math.sqrt(var) * noise
        return mean

    def ddim_step(self, eps, t, x_t, prev_t, eta=0.0, noise=None):
        """One DDIM step x_t → x_prev_t; eta=0 is deterministic, eta=1 matches DDPM's variance."""
        ab_t, ab_prev = self._ab_float(t), self._ab_float(prev_t)
        x0 = self.predict_x0(x_t, eps, t)
        std = eta * math.sqrt((1 - ab_prev) / (1 - ab_t) * (1 - ab_t / ab_prev))
        x_prev = math.sqrt(ab_prev) * x0 + math.sqrt(max(1 - ab_prev - std**2, 0.0)) * eps
        if eta > 0:
            noise = torch.randn_like(x_t) if noise is None else noise
            x_prev = x_prev + std * noise
        return x_prev

    def _ab_float(self, t):
        """ᾱ_t of an integer step as a Python float (1 before the first step, t < 0)."""
        return self._ab_list[int(t)] if int(t) >= 0 else 1.0

    def sample(self, eps_fn, x_T, sampler="ddpm", num_steps=None, eta=0.0, generator=None, callback=None,
               corrector=None):
        """Run the reverse chain from x_T with `eps_fn(x_t, t) -> ε`. Returns x_0.

        The one reverse-diffusion loop of the library. Two per-level hooks:
        `corrector(x_t, t) -> x_t` runs at each noise level before its reverse step (e.g. Langevin
        steps targeting that level's density); `callback(t, x)` sees every new sample after the
        step (e.g. for a plot). Random draws per level, in order: the corrector's, then the step's
        noise from `generator`.
        """
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler: got {sampler!r}, expected one of {SAMPLERS}")
        steps = self.timesteps(num_steps)
        x = x_T
        for i, t in enumerate(steps):
            prev_t = steps[i + 1] if i + 1 < len(steps) else -1
            if corrector is not None:
                x = corrector(x, t)
            eps = eps_fn(x, t)
            noise = torch.randn(x.shape, generator=generator, device=x.device, dtype=x.dtype)
            if sampler == "ddpm":
                x = self.ddpm_step(eps, t, x, prev_t=prev_t, noise=noise)
            else:
                x = self.ddim_step(eps, t, x, prev_t, eta=eta, noise=noise)
            if callback is not None:
                callback(t, x)
        return x
