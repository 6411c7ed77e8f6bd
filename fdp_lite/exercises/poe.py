"""Checks for notebook 02 (product of experts, 2D).

    check_product_of_gaussians(fn)  fn(mu1, cov1, mu2, cov2, w1, w2) -> (mean, cov) of the normalized
                                    N(mu1, cov1)^w1 · N(mu2, cov2)^w2
    check_composed_eps(fn)          fn(eps_fns, weights) -> eps_fn(x, t) = Σ_i w_i ε_i(x, t)

The references are `fdp_lite.toy2d.product_of_gaussians` and `fdp_lite.toy2d.composed_eps`.
"""
import torch

from .. import toy2d
from ._check import ExerciseError, exercise, expect, passed
from .solutions import poe as solutions


def _library_product(mu1, cov1, mu2, cov2, w1=1.0, w2=1.0):
    """The closed form, from the library: toy2d.product_of_gaussians."""
    g = toy2d.product_of_gaussians([toy2d.Gaussian(mu1, cov=cov1), toy2d.Gaussian(mu2, cov=cov2)], [w1, w2])
    return g.means[0], g.covs[0]


def _random_cov(g, scale):
    a = torch.randn(2, 2, generator=g) * scale
    return a @ a.T + 0.05 * scale**2 * torch.eye(2)


@exercise('02', solutions.product_of_gaussians,
          '20 random Gaussian pairs, half of them with weights, against the closed form')
def check_product_of_gaussians(fn, trials=20, seed=0):
    """Compare fn(mu1, cov1, mu2, cov2, w1, w2) -> (mean (2,), cov (2, 2)) with the closed form."""
    name = "product_of_gaussians"
    g = torch.Generator().manual_seed(seed)
    worst = 0.0
    for i in range(trials):
        mu1, mu2 = torch.randn(2, generator=g), torch.randn(2, generator=g)
        cov1, cov2 = _random_cov(g, 0.5), _random_cov(g, 0.3)
        if i < trials // 2:
            w1, w2 = 1.0, 1.0
        else:
            w1, w2 = (float(torch.rand(1, generator=g)) * 2 + 0.2, float(torch.rand(1, generator=g)) * 2 + 0.2)
        try:
            out = fn(mu1.clone(), cov1.clone(), mu2.clone(), cov2.clone(), w1, w2)
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc}") from exc
        expect(isinstance(out, (tuple, list)) and len(out) == 2, name,
               f"expected a pair (mean, cov), got {type(out).__name__}")
        mean, cov = (torch.as_tensor(v, dtype=torch.float32) for v in out)
        expect(mean.shape == (2,) and cov.shape == (2, 2), name,
               f"got mean of shape {tuple(mean.shape)} and cov of shape {tuple(cov.shape)}, expected (2,) and (2, 2)")
        want_mean, want_cov = _library_product(mu1, cov1, mu2, cov2, w1, w2)
        err = max(float((mean - want_mean).abs().max()), float((cov - want_cov).abs().max()))
        if err > 1e-4 * max(1.0, float(want_cov.abs().max()), float(want_mean.abs().max())):
            hint = ""
            if torch.allclose(cov, (cov1 + cov2) / (w1 + w2), atol=1e-4) or torch.allclose(cov, cov1 + cov2, atol=1e-4):
                hint = " Hint: a product adds precisions (inverse covariances), not covariances."
            elif torch.allclose(mean, (w1 * mu1 + w2 * mu2) / (w1 + w2), atol=1e-4):
                hint = " Hint: the mean is precision-weighted: Λ⁻¹(w1 Σ1⁻¹ μ1 + w2 Σ2⁻¹ μ2), not a plain average."
            elif i >= trials // 2 and torch.allclose(cov, _library_product(mu1, cov1, mu2, cov2)[1],
                                                     atol=1e-4):
                hint = " Hint: the weights w1, w2 multiply each precision: N^w has precision w Σ⁻¹."
            raise ExerciseError(f"exercise '{name}': trial {i} (w = {w1:.2f}, {w2:.2f}) differs from the closed form "
                                f"by up to {err:.3g}.{hint}")
        worst = max(worst, err)
    return passed(name, f"{trials} random pairs (half of them weighted) match the closed form (max error {worst:.1e})")


@exercise('02', solutions.composed_eps,
          '1 to 3 models, weights summing to more, less and exactly 1, negative ones included')
def check_composed_eps(fn, seed=0):
    """fn(eps_fns, weights) must return eps_fn(x, t) = Σ_i w_i ε_i(x, t), for any number of models."""
    name = "composed_eps"
    g = torch.Generator().manual_seed(seed)
    mats = [torch.randn(2, 2, generator=g) for _ in range(3)]
    fns = [lambda x, t, m=m: x @ m + 0.01 * t for m in mats]
    cases = [(fns[:2], [1.0, 1.0]), (fns[:2], [0.5, 0.5]), (fns, [2.0, -1.0, 0.3]), (fns[:1], [1.7])]
    for k, (eps_fns, weights) in enumerate(cases):
        try:
            composed = fn(list(eps_fns), list(weights))
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc}") from exc
        expect(callable(composed), name, f"expected a function eps_fn(x, t), got {type(composed).__name__}")
        for t in (0, 37, 99):
            x = torch.randn(16, 2, generator=g)
            want = toy2d.composed_eps(eps_fns, weights)(x, t)
            got = composed(x.clone(), t)
            expect(torch.is_tensor(got) and got.shape == want.shape, name,
                   f"case {k}: expected a tensor of shape {tuple(want.shape)}, "
                   f"got {getattr(got, 'shape', type(got).__name__)}")
            if not torch.allclose(got, want, atol=1e-5):
                hint = ""
                if torch.allclose(got, want / sum(weights), atol=1e-5):
                    hint = " Hint: do not normalize by Σ w_i; the weights are exponents of the product."
                raise ExerciseError(f"exercise '{name}': case {k} ({len(eps_fns)} models, weights {weights}) "
                                    f"at t = {t} "
                                    f"differs from Σ w_i ε_i(x, t).{hint}")
    return passed(name, f"{len(cases)} compositions (1 to 3 models, weights summing to more, less and exactly 1) match")
