"""Exact densities on a grid: products of any log-densities, their samples, their forward diffusion.

- `GridDensity`: a normalized density on an n×n grid of cells (mean, covariance, exact samples);
- `product_on_grid`: the normalized Π_i p_i(x)^{w_i} of any log-densities (or `Distribution2D`s);
- `sample_grid`: exact samples of a `GridDensity`;
- `diffuse_grid`: its exact forward-diffused density at a given ᾱ;
- `total_variation`: the distance between two densities on the same grid.
"""
import math
from dataclasses import dataclass

import torch

from .checks import check_count, check_weights
from .distributions import Distribution2D

__all__ = ["GridDensity", "product_on_grid", "sample_grid", "diffuse_grid", "total_variation"]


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
        bad = next((f for f in fns if not callable(f)), None)
        got = "an empty list" if not fns else f"a list holding {type(bad).__name__}"
        raise ValueError(f"log_probs: got {got}, expected a non-empty list of callables (N, 2) -> (N,) "
                         "or Distribution2D objects")
    weights = check_weights(weights, len(fns))
    n = check_count(n)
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
        raise ValueError(f"log_probs: got a product that is zero (or not finite) everywhere on the grid over {ext}, "
                         "expected a window that holds some of its mass")
    log_z = torch.logsumexp(logp, 0) + math.log(hx * hy)
    density = (logp - log_z).exp().reshape(n, n)
    return GridDensity(density.float(), xs.float(), ys.float(), ext, float(log_z))


def sample_grid(density_grid, n, generator=None):
    """Exact samples of a `GridDensity`: a cell with its probability, then uniform within the cell."""
    if not isinstance(density_grid, GridDensity):
        raise ValueError(f"density_grid: got {type(density_grid).__name__}, "
                         "expected a GridDensity (from product_on_grid)")
    n = check_count(n)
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
        raise ValueError(f"density_grid: got {type(density_grid).__name__}, "
                         "expected a GridDensity (from product_on_grid)")
    ab = float(alpha_bar)
    if not 0 < ab <= 1:
        raise ValueError(f"alpha_bar: got {alpha_bar!r}, expected a number in (0, 1]")
    ext = density_grid.extent if lim is None else _extent(lim)
    n = len(density_grid.xs) if n is None else check_count(n)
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
        raise ValueError(f"lim: got the window {ext}, which holds none of the diffused mass, "
                         "expected it to cover the density")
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
