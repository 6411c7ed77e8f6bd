"""The 2D toy world: distributions with exact densities, exact grid products, sample-quality metrics
and MCMC correctors, small enough to check by hand (notebooks 01 and 02).

One concept per module, each re-exported here (`toy2d.GaussianMixture(...)`):

- `distributions`: `Distribution2D`, `GaussianMixture`, `Gaussian`, `Bar`, `ring_of_gaussians`, ...,
  each with an exact `log_prob`, exact samples and an exact `diffused(ᾱ)`; `product_of_gaussians`;
- `grid`: `GridDensity`, `product_on_grid`, `sample_grid`, `diffuse_grid`, `total_variation`;
- `metrics`: `energy_distance`, `mmd`, `nearest_mode_spread`, `fraction_near`;
- `mcmc`: `composed_eps`, `composed_energy`, `ula_step`, `mala_step`, `sample_with_corrector`, ...;
- `checks`: the input checks the 2D modules share.

Conventions: points are float tensors of shape (N, 2); `eps_fn(x, t) -> ε` with an integer step t of a
`fdp_lite.diffusion.NoiseSchedule`; the score at step t is -ε / √(1-ᾱ_t). This world knows no learner:
`fdp_lite.policy2d` connects it to the library's policies.
"""
from .distributions import (
    Bar,
    Distribution2D,
    Gaussian,
    GaussianMixture,
    diagonal_gaussian,
    isotropic_gaussian,
    product_of_gaussians,
    ring_of_gaussians,
)
from .grid import GridDensity, diffuse_grid, product_on_grid, sample_grid, total_variation
from .mcmc import (
    composed_energy,
    composed_eps,
    constant_steps,
    mala_step,
    sample_with_corrector,
    score_from_eps,
    sigma2_steps,
    ula_step,
)
from .metrics import energy_distance, fraction_near, mmd, nearest_mode_spread

__all__ = [
    "Distribution2D", "GaussianMixture", "Gaussian", "Bar", "ring_of_gaussians", "isotropic_gaussian",
    "diagonal_gaussian", "product_of_gaussians",
    "GridDensity", "product_on_grid", "sample_grid", "diffuse_grid", "total_variation",
    "energy_distance", "mmd", "nearest_mode_spread", "fraction_near",
    "composed_eps", "composed_energy", "score_from_eps", "constant_steps", "sigma2_steps", "ula_step", "mala_step",
    "sample_with_corrector",
]
