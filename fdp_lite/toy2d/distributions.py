"""2D distributions with an exact density, exact samples and an exact forward-diffused version.

- `Distribution2D`: the interface (`sample`, `log_prob`, `diffused`, `score`) and its diffusion
  views at a step t of a `NoiseSchedule` (`diffused_at`, `eps`, `eps_fn`, `energy_fn`);
- `GaussianMixture` (with `Gaussian`, `isotropic_gaussian`, `diagonal_gaussian`,
  `ring_of_gaussians`) and `Bar` (a uniform rectangle smoothed by a small Gaussian): each one's
  `diffused(ᾱ)` is the exact law of √ᾱ x_0 + √(1-ᾱ) ε, so each has an exact ε at every noise level;
- `product_of_gaussians`: the closed-form normalized product of Gaussians.

Points are float tensors of shape (N, 2); the score at step t is -ε / √(1-ᾱ_t).
"""
import math

import torch

from .checks import as_points, check_count, check_weights

LOG_2PI = math.log(2 * math.pi)

__all__ = ["Distribution2D", "GaussianMixture", "Gaussian", "Bar", "ring_of_gaussians", "isotropic_gaussian",
           "diagonal_gaussian", "product_of_gaussians"]


class Distribution2D:
    """A 2D density with exact `log_prob`, `sample`, and an exact forward-diffused version.

    Subclasses implement `sample(n, generator)`, `log_prob(x)` and `diffused(alpha_bar)`; `score` defaults
    to autograd of `log_prob`.
    """

    def sample(self, n, generator=None):
        raise NotImplementedError

    def log_prob(self, x):
        raise NotImplementedError

    def diffused(self, alpha_bar):
        """The exact law of √ᾱ x_0 + √(1-ᾱ) ε with x_0 from this distribution."""
        raise NotImplementedError

    def score(self, x):
        """∇_x log p(x) (autograd of `log_prob`)."""
        x = as_points(x, "x").detach().requires_grad_(True)
        with torch.enable_grad():
            (g,) = torch.autograd.grad(self.log_prob(x).sum(), x)
        return g

    # -- diffusion views ------------------------------------------------------------------------
    def diffused_at(self, t, schedule):
        return self.diffused(float(schedule.alpha_bar(t)))

    def eps(self, x, t, schedule):
        """The exact ε at step t: -√(1-ᾱ_t) ∇ log q_t(x)."""
        ab = float(schedule.alpha_bar(t))
        return -math.sqrt(1 - ab) * self.diffused(ab).score(x)

    def eps_fn(self, schedule):
        """`eps_fn(x, t)` of the exact diffused distribution: a denoiser with no training error."""
        return lambda x, t: self.eps(x, t, schedule)

    def energy_fn(self, schedule):
        """`energy_fn(x, t) = -log q_t(x)` (per point), for MALA."""
        return lambda x, t: -self.diffused_at(t, schedule).log_prob(x)


class GaussianMixture(Distribution2D):
    """Σ_k π_k N(μ_k, Σ_k) in 2D. `covs` (K, 2, 2), or `stds` (K,) isotropic, or `stds` (K, 2) diagonal."""

    def __init__(self, means, covs=None, stds=None, weights=None):
        means = torch.as_tensor(means, dtype=torch.float32)
        if means.dim() == 1:
            means = means[None]
        if means.dim() != 2 or means.shape[1] != 2:
            raise ValueError(f"means: got shape {tuple(means.shape)}, expected (K, 2)")
        k = means.shape[0]
        if (covs is None) == (stds is None):
            got = "neither" if covs is None else "both"
            raise ValueError(f"covs, stds: got {got}, expected exactly one of covs (K, 2, 2) or stds ((K,) or (K, 2))")
        if covs is None:
            stds = torch.as_tensor(stds, dtype=torch.float32)
            if stds.dim() == 0:
                stds = stds.expand(k)
            if stds.dim() == 1 and stds.shape[0] == k:
                stds = stds[:, None].expand(k, 2)
            if stds.shape != (k, 2) or (stds <= 0).any():
                raise ValueError(f"stds: got shape {tuple(stds.shape)}, "
                                 f"expected positive values of shape ({k},) or ({k}, 2)")
            covs = torch.diag_embed(stds**2)
        covs = torch.as_tensor(covs, dtype=torch.float32)
        if covs.dim() == 2:
            covs = covs[None].expand(k, 2, 2)
        if covs.shape != (k, 2, 2):
            raise ValueError(f"covs: got shape {tuple(covs.shape)}, expected ({k}, 2, 2)")
        if weights is None:
            weights = torch.full((k,), 1.0 / k)
        weights = torch.as_tensor(weights, dtype=torch.float32)
        if weights.shape != (k,) or (weights < 0).any() or weights.sum() <= 0:
            raise ValueError(f"weights: got {weights.tolist()}, expected {k} non-negative numbers with a positive sum")
        self.means = means.clone()
        self.covs = 0.5 * (covs + covs.transpose(-1, -2))
        self.weights = weights / weights.sum()
        self._chol = torch.linalg.cholesky(self.covs.double()).float()  # raises if not positive definite
        self._prec = torch.linalg.inv(self.covs.double()).float()
        self._logdet = torch.logdet(self.covs.double()).float()

    def __repr__(self):
        return f"GaussianMixture(K={len(self.weights)})"

    def sample(self, n, generator=None):
        n = check_count(n)
        comp = torch.multinomial(self.weights, n, replacement=True, generator=generator)
        z = torch.randn(n, 2, generator=generator)
        return self.means[comp] + torch.einsum("nij,nj->ni", self._chol[comp], z)

    def _component_log_probs(self, x):
        d = x[:, None, :] - self.means[None]  # (N, K, 2)
        m = torch.einsum("nki,kij,nkj->nk", d, self._prec, d)
        return -0.5 * (m + self._logdet + 2 * LOG_2PI) + self.weights.clamp_min(1e-38).log()

    def log_prob(self, x):
        x = as_points(x, "x")
        return torch.logsumexp(self._component_log_probs(x), dim=1)

    def score(self, x):
        """Analytic: Σ_k r_k(x) Σ_k⁻¹ (μ_k - x), with responsibilities r_k."""
        x = as_points(x, "x")
        r = torch.softmax(self._component_log_probs(x), dim=1)  # (N, K)
        d = self.means[None] - x[:, None, :]
        return torch.einsum("nk,kij,nkj->ni", r, self._prec, d)

    def diffused(self, alpha_bar):
        ab = float(alpha_bar)
        covs = ab * self.covs + (1 - ab) * torch.eye(2)
        return GaussianMixture(math.sqrt(ab) * self.means, covs=covs, weights=self.weights)

    def mean(self):
        return (self.weights[:, None] * self.means).sum(0)

    def cov(self):
        mu = self.mean()
        d = self.means - mu
        return (self.weights[:, None, None] * (self.covs + d[:, :, None] * d[:, None, :])).sum(0)


class Gaussian(GaussianMixture):
    """One Gaussian N(mean, cov) (`cov` (2, 2), or `std` scalar / (2,) for isotropic / diagonal)."""

    def __init__(self, mean, cov=None, std=None):
        mean = torch.as_tensor(mean, dtype=torch.float32).reshape(-1)
        if mean.shape != (2,):
            raise ValueError(f"mean: got shape {tuple(mean.shape)}, expected (2,)")
        if cov is not None:
            cov = torch.as_tensor(cov, dtype=torch.float32)
            if cov.shape != (2, 2):
                raise ValueError(f"cov: got shape {tuple(cov.shape)}, expected (2, 2)")
            super().__init__(mean[None], covs=cov[None])
        else:
            std = torch.as_tensor(1.0 if std is None else std, dtype=torch.float32).reshape(-1)
            if std.shape not in ((1,), (2,)):
                raise ValueError(f"std: got shape {tuple(std.shape)}, expected a scalar or (2,)")
            super().__init__(mean[None], stds=std.expand(2)[None])

    def __repr__(self):
        mean = [round(v, 4) for v in self.means[0].tolist()]
        cov = [[round(v, 5) for v in r] for r in self.covs[0].tolist()]
        return f"Gaussian(mean={mean}, cov={cov})"

    def diffused(self, alpha_bar):
        ab = float(alpha_bar)
        return Gaussian(math.sqrt(ab) * self.means[0], cov=ab * self.covs[0] + (1 - ab) * torch.eye(2))


def isotropic_gaussian(mean=(0.0, 0.0), std=1.0):
    return Gaussian(mean, std=float(std))


def diagonal_gaussian(mean=(0.0, 0.0), stds=(1.0, 1.0)):
    return Gaussian(mean, std=torch.as_tensor(stds, dtype=torch.float32))


def ring_of_gaussians(n_modes=8, radius=0.5, std=0.03):
    """`n_modes` equal Gaussians evenly spaced on a circle (Du et al.'s 2D demo: 8, radius 0.5, std 0.03)."""
    check_count(n_modes, "n_modes")
    angles = torch.arange(n_modes, dtype=torch.float64) * (2 * math.pi / n_modes)
    means = radius * torch.stack([angles.cos(), angles.sin()], dim=1)
    return GaussianMixture(means.float(), stds=torch.full((n_modes,), float(std)))


def _log_smoothed_box(u, half, s):
    """log of the 1D density of Uniform[-half, half] ⊛ N(0, s²): (Φ((half-|u|)/s) - Φ((-half-|u|)/s)) / 2half."""
    a = u.abs()
    hi = torch.special.log_ndtr((half - a) / s)
    lo = torch.special.log_ndtr((-half - a) / s)
    return hi + torch.log1p(-torch.exp(lo - hi).clamp(max=1 - 1e-12)) - math.log(2 * half)


class Bar(Distribution2D):
    """Uniform on [-w, w] × [-h, h], smoothed by N(0, s² I) so that it has a smooth exact log-density.

    Samples are uniform + Gaussian noise (exact). Du et al. use the bar |x| ≤ 0.2, |y| ≤ 1. Each axis is
    Uniform[-a, a] ⊛ N(0, s²), and diffusing keeps that form: a → √ᾱ a, s² → ᾱ s² + 1 - ᾱ.
    """

    def __init__(self, half_width=0.2, half_height=1.0, smooth=0.01):
        for name, v in (("half_width", half_width), ("half_height", half_height), ("smooth", smooth)):
            if not float(v) > 0:
                raise ValueError(f"{name}: got {v!r}, expected a positive number")
        self.half_width, self.half_height, self.smooth = float(half_width), float(half_height), float(smooth)

    def __repr__(self):
        return f"Bar(half_width={self.half_width:.4g}, half_height={self.half_height:.4g}, smooth={self.smooth:.4g})"

    def sample(self, n, generator=None):
        n = check_count(n)
        u = 2 * torch.rand(n, 2, generator=generator) - 1
        u = u * torch.tensor([self.half_width, self.half_height])
        return u + self.smooth * torch.randn(n, 2, generator=generator)

    def log_prob(self, x):
        x = as_points(x, "x")
        return (_log_smoothed_box(x[:, 0], self.half_width, self.smooth)
                + _log_smoothed_box(x[:, 1], self.half_height, self.smooth))

    def diffused(self, alpha_bar):
        ab = float(alpha_bar)
        r = math.sqrt(ab)
        return Bar(r * self.half_width, r * self.half_height, math.sqrt(ab * self.smooth**2 + 1 - ab))

    def mean(self):
        return torch.zeros(2)

    def cov(self):
        return torch.diag(torch.tensor([self.half_width**2 / 3, self.half_height**2 / 3]) + self.smooth**2)


def product_of_gaussians(gaussians, weights=None):
    """The normalized Π_i N(μ_i, Σ_i)^{w_i}: precision Λ = Σ w_i Σ_i⁻¹, mean Λ⁻¹ Σ w_i Σ_i⁻¹ μ_i."""
    gaussians = list(gaussians)
    for i, g in enumerate(gaussians):
        if not isinstance(g, Gaussian):
            raise ValueError(f"gaussians[{i}]: got {type(g).__name__}, expected a toy2d.Gaussian")
    weights = check_weights(weights, len(gaussians))
    prec = sum(w * g._prec[0].double() for w, g in zip(weights, gaussians))
    h = sum(w * g._prec[0].double() @ g.means[0].double() for w, g in zip(weights, gaussians))
    cov = torch.linalg.inv(prec)
    return Gaussian((cov @ h).float(), cov=cov.float())
