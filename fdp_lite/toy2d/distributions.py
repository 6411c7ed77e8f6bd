"""2D toy distributions with exact densities, sample-quality metrics and MCMC correctors.

Everything here is small enough to check by hand, and is what notebooks 01 and 02 use:

- distributions with `sample(n, generator)`, an exact `log_prob(x)` and an exact `diffused(alpha_bar)`
  (the law of √ᾱ x_0 + √(1-ᾱ) ε, i.e. the convolution with the forward kernel), so each has an exact
  diffused score and ε at every noise level: `GaussianMixture` (with `Gaussian`, `ring_of_gaussians`)
  and `Bar` (a uniform rectangle smoothed by a small Gaussian);
- `product_of_gaussians` (closed form), `product_on_grid` / `sample_grid` (exact normalized product
  of any log-densities on a grid, and samples from it);
- `energy_distance` and `mmd`: deterministic sample-quality numbers;
- composition and MCMC: `composed_eps` (Σ w_i ε_i), `ula_step`, `mala_step` and `sample_with_corrector`
  (reverse diffusion with K Langevin steps at each noise level, as in Du et al., "Reduce, Reuse,
  Recycle", 2023).

Conventions: points are float tensors of shape (N, 2); `eps_fn(x, t) -> ε` with an integer step t of a
`fdp_lite.diffusion.NoiseSchedule`; the score at step t is -ε / √(1-ᾱ_t).
"""
import math
from dataclasses import dataclass

import torch

from .diffusion import NoiseSchedule

LOG_2PI = math.log(2 * math.pi)

__all__ = [
    "Distribution2D", "GaussianMixture", "Gaussian", "Bar", "ring_of_gaussians", "isotropic_gaussian",
    "diagonal_gaussian", "product_of_gaussians", "GridDensity", "product_on_grid", "sample_grid", "diffuse_grid",
    "total_variation",
    "energy_distance", "mmd", "nearest_mode_spread", "fraction_near", "composed_eps", "composed_energy", "score_from_eps",
    "constant_steps", "sigma2_steps", "ula_step", "mala_step", "sample_with_corrector", "points_batch_fn",
    "policy_eps_fn",
]


# ----------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------
def _points(x, name, dim=2):
    """`x` as a float tensor of shape (N, dim), or a ValueError naming `name`."""
    if not torch.is_tensor(x):
        raise ValueError(f"{name}: got {type(x).__name__}, expected a torch tensor of shape (N, {dim})")
    if x.dim() != 2 or x.shape[1] != dim:
        raise ValueError(f"{name}: got shape {tuple(x.shape)}, expected (N, {dim})")
    if x.shape[0] == 0:
        raise ValueError(f"{name}: got 0 points, expected at least 1")
    return x if x.is_floating_point() else x.float()


def _count(n, name="n"):
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"{name}: got {n!r}, expected an integer >= 1")
    return n


def _weights(weights, k, name="weights"):
    if weights is None:
        return [1.0] * k
    weights = [float(w) for w in weights]
    if len(weights) != k:
        raise ValueError(f"{name}: got {len(weights)} weights, expected {k} (one per model)")
    return weights


# ----------------------------------------------------------------------------------------------
# distributions
# ----------------------------------------------------------------------------------------------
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
        x = _points(x, "x").detach().requires_grad_(True)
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
            raise ValueError("covs/stds: give exactly one of covs (K, 2, 2) or stds ((K,) or (K, 2))")
        if covs is None:
            stds = torch.as_tensor(stds, dtype=torch.float32)
            if stds.dim() == 0:
                stds = stds.expand(k)
            if stds.dim() == 1 and stds.shape[0] == k:
                stds = stds[:, None].expand(k, 2)
            if stds.shape != (k, 2) or (stds <= 0).any():
                raise ValueError(f"stds: got shape {tuple(stds.shape)}, expected positive values of shape ({k},) or ({k}, 2)")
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
        n = _count(n)
        comp = torch.multinomial(self.weights, n, replacement=True, generator=generator)
        z = torch.randn(n, 2, generator=generator)
        return self.means[comp] + torch.einsum("nij,nj->ni", self._chol[comp], z)

    def _component_log_probs(self, x):
        d = x[:, None, :] - self.means[None]  # (N, K, 2)
        m = torch.einsum("nki,kij,nkj->nk", d, self._prec, d)
        return -0.5 * (m + self._logdet + 2 * LOG_2PI) + self.weights.clamp_min(1e-38).log()

    def log_prob(self, x):
        x = _points(x, "x")
        return torch.logsumexp(self._component_log_probs(x), dim=1)

    def score(self, x):
        """Analytic: Σ_k r_k(x) Σ_k⁻¹ (μ_k - x), with responsibilities r_k."""
        x = _points(x, "x")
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
        return f"Gaussian(mean={[round(v, 4) for v in self.means[0].tolist()]}, cov={[[round(v, 5) for v in r] for r in self.covs[0].tolist()]})"

    def diffused(self, alpha_bar):
        ab = float(alpha_bar)
        return Gaussian(math.sqrt(ab) * self.means[0], cov=ab * self.covs[0] + (1 - ab) * torch.eye(2))


def isotropic_gaussian(mean=(0.0, 0.0), std=1.0):
    return Gaussian(mean, std=float(std))


def diagonal_gaussian(mean=(0.0, 0.0), stds=(1.0, 1.0)):
    return Gaussian(mean, std=torch.as_tensor(stds, dtype=torch.float32))


def ring_of_gaussians(n_modes=8, radius=0.5, std=0.03):
    """`n_modes` equal Gaussians evenly spaced on a circle (Du et al.'s 2D demo: 8, radius 0.5, std 0.03)."""
    _count(n_modes, "n_modes")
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
        n = _count(n)
        u = 2 * torch.rand(n, 2, generator=generator) - 1
        u = u * torch.tensor([self.half_width, self.half_height])
        return u + self.smooth * torch.randn(n, 2, generator=generator)

    def log_prob(self, x):
        x = _points(x, "x")
        return _log_smoothed_box(x[:, 0], self.half_width, self.smooth) + _log_smoothed_box(x[:, 1], self.half_height, self.smooth)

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
    weights = _weights(weights, len(gaussians))
    prec = sum(w * g._prec[0].double() for w, g in zip(weights, gaussians))
    h = sum(w * g._prec[0].double() @ g.means[0].double() for w, g in zip(weights, gaussians))
    cov = torch.linalg.inv(prec)
    return Gaussian((cov @ h).float(), cov=cov.float())


# ----------------------------------------------------------------------------------------------
# exact products on a grid
# ----------------------------------------------------------------------------------------------
@dataclass
class GridDensity:
    """A normalized density on an n×n grid of cells. `density[iy, ix]` (rows are y, ascending), so that
    Σ density · cell_area = 1. `extent` = (xmin, xmax, ymin, ymax)."""

    density: torch.Tensor
    xs: torch.Tensor
    ys: torch.Tensor
    extent: tuple
    log_z: float

    @property
    def cell_area(self):
        return float((self.xs[1] - self.xs[0]) * (self.ys[1] - self.ys[0]))

    def probs(self):
        """Cell probabilities (sum to 1)."""
        return self.density * self.cell_area

    def points(self):
        """Cell centres, (n*n, 2), in the same order as `probs().reshape(-1)`."""
        gy, gx = torch.meshgrid(self.ys, self.xs, indexing="ij")
        return torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=1)

    def mean(self):
        p = self.probs().reshape(-1).double()
        return (p[:, None] * self.points().double()).sum(0).float()

    def cov(self):
        """Covariance of the grid density (cells treated as uniform: + h²/12 on the diagonal)."""
        p = self.probs().reshape(-1).double()
        pts = self.points().double()
        d = pts - (p[:, None] * pts).sum(0)
        c = (p[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0)
        hx, hy = float(self.xs[1] - self.xs[0]), float(self.ys[1] - self.ys[0])
        return (c + torch.diag(torch.tensor([hx**2 / 12, hy**2 / 12], dtype=torch.float64))).float()

    def sample(self, n, generator=None):
        return sample_grid(self, n, generator)


def _extent(lim):
    if isinstance(lim, (int, float)):
        if not lim > 0:
            raise ValueError(f"lim: got {lim!r}, expected a positive number or (xmin, xmax, ymin, ymax)")
        return (-float(lim), float(lim), -float(lim), float(lim))
    lim = tuple(float(v) for v in lim)
    if len(lim) != 4 or not (lim[0] < lim[1] and lim[2] < lim[3]):
        raise ValueError(f"lim: got {lim!r}, expected a positive number or (xmin, xmax, ymin, ymax) with min < max")
    return lim


def product_on_grid(log_probs, lim=1.2, n=400, weights=None):
    """The exact normalized density ∝ Π_i p_i(x)^{w_i} on an n×n grid of cell centres over `lim`.

    `log_probs`: a list of callables (N, 2) -> (N,) or of `Distribution2D`s (their `log_prob` is used).
    `lim`: half-width of a square window, or (xmin, xmax, ymin, ymax). The mass outside the window is
    dropped; make the window cover the product's support.
    """
    fns = [lp.log_prob if isinstance(lp, Distribution2D) else lp for lp in log_probs]
    if not fns or not all(callable(f) for f in fns):
        raise ValueError("log_probs: expected a non-empty list of callables (N, 2) -> (N,) or Distribution2D objects")
    weights = _weights(weights, len(fns))
    n = _count(n)
    if n < 2:
        raise ValueError(f"n: got {n}, expected at least 2 cells per side")
    ext = _extent(lim)
    hx, hy = (ext[1] - ext[0]) / n, (ext[3] - ext[2]) / n
    xs = ext[0] + hx * (torch.arange(n, dtype=torch.float64) + 0.5)
    ys = ext[2] + hy * (torch.arange(n, dtype=torch.float64) + 0.5)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    pts = torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=1).float()
    with torch.no_grad():
        logp = sum(w * f(pts).double() for w, f in zip(weights, fns))
    if not torch.isfinite(logp).any():
        raise ValueError("log_probs: the product is zero (or not finite) everywhere on the grid")
    log_z = torch.logsumexp(logp, 0) + math.log(hx * hy)
    density = (logp - log_z).exp().reshape(n, n)
    return GridDensity(density.float(), xs.float(), ys.float(), ext, float(log_z))


def sample_grid(density_grid, n, generator=None):
    """Exact samples of a `GridDensity`: a cell with its probability, then uniform within the cell."""
    if not isinstance(density_grid, GridDensity):
        raise ValueError(f"density_grid: got {type(density_grid).__name__}, expected a GridDensity (from product_on_grid)")
    n = _count(n)
    p = density_grid.probs().reshape(-1).double()
    idx = torch.multinomial(p, n, replacement=True, generator=generator)
    nx = len(density_grid.xs)
    iy, ix = idx // nx, idx % nx
    hx = float(density_grid.xs[1] - density_grid.xs[0])
    hy = float(density_grid.ys[1] - density_grid.ys[0])
    jitter = torch.rand(n, 2, generator=generator) - 0.5
    return torch.stack([density_grid.xs[ix] + hx * jitter[:, 0], density_grid.ys[iy] + hy * jitter[:, 1]], dim=1)


def diffuse_grid(density_grid, alpha_bar, lim=None, n=None):
    """The exact forward-diffused density of a `GridDensity`: q(x) = Σ_cells p_cell N(x; √ᾱ c, (1-ᾱ) I).

    Evaluated on a new n×n grid over `lim` (defaults: the source grid's), and renormalized there.
    The Gaussian kernel is separable, so this is two matrix products.
    """
    if not isinstance(density_grid, GridDensity):
        raise ValueError(f"density_grid: got {type(density_grid).__name__}, expected a GridDensity (from product_on_grid)")
    ab = float(alpha_bar)
    if not 0 < ab <= 1:
        raise ValueError(f"alpha_bar: got {alpha_bar!r}, expected a number in (0, 1]")
    ext = density_grid.extent if lim is None else _extent(lim)
    n = len(density_grid.xs) if n is None else _count(n)
    hx, hy = (ext[1] - ext[0]) / n, (ext[3] - ext[2]) / n
    xs = ext[0] + hx * (torch.arange(n, dtype=torch.float64) + 0.5)
    ys = ext[2] + hy * (torch.arange(n, dtype=torch.float64) + 0.5)
    var = max(1 - ab, 1e-12)

    def kernel(targets, sources):
        d = targets[:, None] - math.sqrt(ab) * sources[None, :].double()
        return torch.exp(-0.5 * d**2 / var) / math.sqrt(2 * math.pi * var)

    q = kernel(ys, density_grid.ys) @ density_grid.probs().double() @ kernel(xs, density_grid.xs).T
    mass = float(q.sum() * hx * hy)
    if not mass > 0:
        raise ValueError(f"lim: the window {ext} holds none of the diffused mass, expected it to cover the density")
    return GridDensity((q / mass).float(), xs.float(), ys.float(), ext, math.log(mass))


def total_variation(a, b):
    """½ Σ |p_a - p_b| · cell_area between two `GridDensity`s on the same grid (0 = equal, 1 = disjoint)."""
    for name, g in (("a", a), ("b", b)):
        if not isinstance(g, GridDensity):
            raise ValueError(f"{name}: got {type(g).__name__}, expected a GridDensity")
    if a.density.shape != b.density.shape or a.extent != b.extent:
        raise ValueError(f"b: got a {tuple(b.density.shape)} grid over {b.extent}, expected the grid of a: "
                         f"{tuple(a.density.shape)} over {a.extent}")
    return float(0.5 * (a.probs().double() - b.probs().double()).abs().sum())


# ----------------------------------------------------------------------------------------------
# sample-quality metrics (deterministic: no randomness inside)
# ----------------------------------------------------------------------------------------------
def _mean_pairwise(a, b, fn, exclude_diagonal, chunk=2048):
    total = torch.zeros((), dtype=torch.float64)
    for i in range(0, a.shape[0], chunk):
        blk = fn(torch.cdist(a[i:i + chunk], b))
        if exclude_diagonal:
            j = torch.arange(blk.shape[0])
            blk[j, i + j] = 0.0
        total += blk.sum()
    count = a.shape[0] * b.shape[0] - (a.shape[0] if exclude_diagonal else 0)
    return total / count


def energy_distance(x, y, unbiased=True):
    """Squared energy distance 2E|X-Y| - E|X-X'| - E|Y-Y'| between two samples (N, 2) and (M, 2).

    Zero exactly when the distributions agree; with `unbiased=True` (U-statistics inside each sample)
    its expectation is 0 for two samples of one distribution, so it can come out slightly negative.
    Computed in float64, in chunks, with no randomness: the same inputs give the same number.
    """
    x = _points(x, "x").double()
    y = _points(y, "y").double()
    if unbiased and (x.shape[0] < 2 or y.shape[0] < 2):
        raise ValueError(f"x, y: got {x.shape[0]} and {y.shape[0]} points, expected at least 2 each for the unbiased estimate")
    ident = lambda d: d
    xy = _mean_pairwise(x, y, ident, False)
    xx = _mean_pairwise(x, x, ident, unbiased)
    yy = _mean_pairwise(y, y, ident, unbiased)
    return float(2 * xy - xx - yy)


def mmd(x, y, bandwidths=(0.02, 0.05, 0.1, 0.2, 0.5)):
    """Squared maximum mean discrepancy with a sum of Gaussian kernels exp(-|a-b|²/2h²), unbiased."""
    x = _points(x, "x").double()
    y = _points(y, "y").double()
    bandwidths = [float(h) for h in bandwidths]
    if not bandwidths or min(bandwidths) <= 0:
        raise ValueError(f"bandwidths: got {bandwidths}, expected a non-empty list of positive numbers")
    if x.shape[0] < 2 or y.shape[0] < 2:
        raise ValueError(f"x, y: got {x.shape[0]} and {y.shape[0]} points, expected at least 2 each")
    k = lambda d: sum(torch.exp(-(d**2) / (2 * h * h)) for h in bandwidths)
    return float(_mean_pairwise(x, x, k, True) + _mean_pairwise(y, y, k, True) - 2 * _mean_pairwise(x, y, k, False))


def nearest_mode_spread(x, modes, within=None):
    """Root-mean-square distance of each point to its nearest mode: how sharp a sample is.

    With `within`, only points closer than that to some mode count (the width of the modes, not
    the stragglers between them); see `fraction_near` for how many those are.
    """
    x = _points(x, "x")
    modes = _points(torch.as_tensor(modes, dtype=torch.float32), "modes")
    d = torch.cdist(x, modes).min(dim=1).values
    if within is not None:
        d = d[d < within]
        if d.numel() == 0:
            return float("nan")
    return float(d.pow(2).mean().sqrt())


def fraction_near(x, modes, radius):
    """The fraction of points within `radius` of some mode."""
    x = _points(x, "x")
    modes = _points(torch.as_tensor(modes, dtype=torch.float32), "modes")
    return float((torch.cdist(x, modes).min(dim=1).values < radius).float().mean())


# ----------------------------------------------------------------------------------------------
# composition and MCMC correctors
# ----------------------------------------------------------------------------------------------
def composed_eps(eps_fns, weights=None):
    """ε(x, t) = Σ_i w_i ε_i(x, t): the ε of Π_i q_t^i(x)^{w_i} (a sum of scores)."""
    eps_fns = list(eps_fns)
    if not eps_fns or not all(callable(f) for f in eps_fns):
        raise ValueError("eps_fns: expected a non-empty list of callables eps_fn(x, t) -> eps")
    weights = _weights(weights, len(eps_fns))
    return lambda x, t: sum(w * f(x, t) for w, f in zip(weights, eps_fns))


def composed_energy(dists, schedule, weights=None):
    """energy_fn(x, t) = -Σ_i w_i log q_t^i(x) for exact `Distribution2D`s (MALA needs an energy)."""
    dists = list(dists)
    weights = _weights(weights, len(dists))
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
    that level), then one DDPM/DDIM step t → prev_t. With K = 0 this is `schedule.sample`, draw for draw.
    `corrector`: "ula" (uses `eps_fn` only) or "mala" (needs `energy_fn(x, t) -> (N,)`, e.g.
    `composed_energy`). `step_size`: η (number) or callable t -> η (see `constant_steps`, `sigma2_steps`).
    Returns the samples (n, dim), and with `return_info` also {"accept_rate": ...} (MALA).
    """
    if not isinstance(schedule, NoiseSchedule):
        raise ValueError(f"schedule: got {type(schedule).__name__}, expected a fdp_lite.diffusion.NoiseSchedule")
    if corrector not in ("ula", "mala"):
        raise ValueError(f"corrector: got {corrector!r}, expected 'ula' or 'mala'")
    if corrector == "mala" and corrector_steps > 0 and energy_fn is None:
        raise ValueError("energy_fn: got None, expected energy_fn(x, t) -> (N,) energies: MALA needs an energy, not only ε")
    if isinstance(corrector_steps, bool) or not isinstance(corrector_steps, int) or corrector_steps < 0:
        raise ValueError(f"corrector_steps: got {corrector_steps!r}, expected an integer >= 0")
    if sampler not in ("ddpm", "ddim"):
        raise ValueError(f"sampler: got {sampler!r}, expected 'ddpm' or 'ddim'")
    n = _count(n)
    steps = schedule.timesteps(num_steps)
    x = torch.randn(n, dim, generator=generator)
    accepted, proposed = 0, 0
    it = steps
    if progress:
        from tqdm.auto import tqdm
        it = tqdm(steps, desc=f"{sampler}+{corrector_steps}x{corrector}" if corrector_steps else sampler, leave=False)
    with torch.no_grad():
        for i, t in enumerate(it):
            for _ in range(corrector_steps):
                if corrector == "ula":
                    x = ula_step(x, eps_fn, t, schedule, step_size, generator)
                else:
                    x, acc = mala_step(x, energy_fn, t, step_size, generator)
                    accepted += int(acc.sum())
                    proposed += acc.numel()
            prev_t = steps[i + 1] if i + 1 < len(steps) else -1
            eps = eps_fn(x, t)
            noise = torch.randn(x.shape, generator=generator, dtype=x.dtype)
            if sampler == "ddpm":
                x = schedule.ddpm_step(eps, t, x, prev_t=prev_t, noise=noise)
            else:
                x = schedule.ddim_step(eps, t, x, prev_t, noise=noise)
    if return_info:
        return x, {"accept_rate": accepted / proposed if proposed else None}
    return x


# ----------------------------------------------------------------------------------------------
# glue to the library's policies: a 2D point is a one-step action chunk with no observation
# ----------------------------------------------------------------------------------------------
def points_batch_fn(points, batch_size):
    """batch_fn(generator) for `fdp_lite.train.fit`: random rows of `points` (N, 2) as a policy batch
    {"obs": (B, 1, 0), "action": (B, 1, 2)} (no observation, a chunk of one action)."""
    points = _points(points, "points")
    batch_size = _count(batch_size, "batch_size")

    def batch_fn(generator):
        idx = torch.randint(0, points.shape[0], (batch_size,), generator=generator)
        return {"obs": torch.zeros(batch_size, 1, 0), "action": points[idx][:, None, :]}

    return batch_fn


def policy_eps_fn(policy):
    """eps_fn(x (N, 2), t) of an unconditional 2D policy (obs_dim=0, horizon=1, action_dim=2)."""
    c = getattr(policy, "config", None)
    if c is None or (c.obs_dim, c.horizon, c.action_dim) != (0, 1, 2):
        got = None if c is None else f"obs_dim={c.obs_dim}, horizon={c.horizon}, action_dim={c.action_dim}"
        raise ValueError(f"policy: got {got}, expected an unconditional 2D policy (obs_dim=0, horizon=1, action_dim=2)")
    norm = policy.normalizer
    if not (torch.all(norm.action_scale == 1) and torch.all(norm.action_offset == 0)):
        raise ValueError("policy: got a fitted action normalizer, expected the identity (2D toy data already lies in [-1, 1])")
    inner = policy.eps_fn(torch.zeros(1, 0))
    return lambda x, t: inner(x[:, None, :], t)[:, 0, :]
