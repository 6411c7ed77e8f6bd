"""Checks for notebook 02 (product of experts, 2D).

    check_product_of_gaussians(fn)  fn(mu1, cov1, mu2, cov2, w1, w2) -> (mean, cov) of the normalized
                                    N(mu1, cov1)^w1 · N(mu2, cov2)^w2
    check_composed_eps(fn)          fn(eps_fns, weights) -> eps_fn(x, t) = Σ_i w_i ε_i(x, t)
    check_ula_step(fn)              fn(x, eps_fn, t, schedule, eta, z) -> x + η ∇log q_t(x) + √(2η) z

The references are `fdp_lite.toy2d.product_of_gaussians`, `fdp_lite.toy2d.composed_eps` and
`fdp_lite.toy2d.ula_step` (given the same noise z).
"""
import math

import torch

from .. import toy2d
from ..diffusion import NoiseSchedule
from ._check import ExerciseError, exercise, expect, passed
from .solutions import poe as solutions


def _library_product(mu1, cov1, mu2, cov2, w1=1.0, w2=1.0):
    """The closed form, from the library: toy2d.product_of_gaussians."""
    g = toy2d.product_of_gaussians([toy2d.Gaussian(mu1, cov=cov1), toy2d.Gaussian(mu2, cov=cov2)], [w1, w2])
    return g.means[0], g.covs[0]


def _random_cov(g, scale):
    a = torch.randn(2, 2, generator=g) * scale
    return a @ a.T + 0.05 * scale**2 * torch.eye(2)


def _product_variants(mu1, cov1, mu2, cov2, w1, w2):
    """((mean, cov), hint) of the usual wrong products (the covariance-sum and plain-average ones are
    named before these)."""
    inv = torch.linalg.inv
    p1, p2 = inv(cov1), inv(cov2)
    cov = inv(w1 * p1 + w2 * p2)
    div = inv(p1 / w1 + p2 / w2)
    e1, e2 = 1 / cov1, 1 / cov2  # element-wise "inverses"
    return [
        ((cov @ (p1 @ mu1 + p2 @ mu2), cov),
         "the covariance is right; the mean's precisions are weighted too: Λ⁻¹(w1 Σ1⁻¹ μ1 + w2 Σ2⁻¹ μ2)"),
        ((w1 * p1 @ mu1 + w2 * p2 @ mu2, cov),
         "the covariance is right; the mean is Λ⁻¹ times w1 Σ1⁻¹ μ1 + w2 Σ2⁻¹ μ2: multiply by the new covariance"),
        ((cov @ (w1 * cov1 @ mu1 + w2 * cov2 @ mu2), cov),
         "the covariance is right; the mean weighs each μ by its precision Σ⁻¹, not its covariance Σ"),
        ((div @ (p1 @ mu1 / w1 + p2 @ mu2 / w2), div),
         "you divided by the weights: N^w has precision w Σ⁻¹ (w times, so a larger w sharpens)"),
        ((inv(w1 * e1 + w2 * e2) @ (w1 * e1 @ mu1 + w2 * e2 @ mu2), inv(w1 * e1 + w2 * e2)),
         "1 / Σ element by element is not the inverse matrix: use torch.linalg.inv(Σ)"),
    ]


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
            else:
                hint = next((" Hint: " + h for (m, c), h in _product_variants(mu1, cov1, mu2, cov2, w1, w2)
                             if torch.allclose(mean, m, atol=1e-4) and torch.allclose(cov, c, atol=1e-4)), "")
            raise ExerciseError(f"exercise '{name}': trial {i} (w = {w1:.2f}, {w2:.2f}) differs from the closed form "
                                f"by up to {err:.3g}.{hint}")
        worst = max(worst, err)
    return passed(f"{trials} random pairs (half of them weighted) match the closed form (max error {worst:.1e})")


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
    return passed(f"{len(cases)} compositions (1 to 3 models, weights summing to more, less and exactly 1) match")


# ------------------------------------------------------------------ exercise 3: one ULA step
def _ula_cases(seed):
    """(schedule, eps_fn, t, η, x, noise seed): t = 0, a middle step and the last one, η from 1e-4 to 0.5,
    an exact Gaussian ε and a nonlinear one that depends on t, 1 to 64 points."""
    g = torch.Generator().manual_seed(seed)
    cosine, linear = NoiseSchedule(100, "squaredcos_cap_v2"), NoiseSchedule(50, "linear")
    m = torch.randn(2, 2, generator=g)

    def bent(x, t):  # any ε(x, t) will do: a nonlinear one that depends on t
        return torch.tanh(x @ m) + 0.02 * t

    gauss = toy2d.Gaussian((0.2, -0.1), std=(0.3, 0.1))
    cases = []
    for schedule, eps_fn, t, eta, n in [(cosine, gauss.eps_fn(cosine), 0, 1e-4, 16), (cosine, bent, 0, 1e-3, 5),
                                        (cosine, gauss.eps_fn(cosine), 50, 1e-2, 64), (cosine, bent, 99, 0.5, 8),
                                        (cosine, gauss.eps_fn(cosine), 99, 0.1, 1), (linear, bent, 25, 0.05, 7),
                                        (linear, gauss.eps_fn(linear), 49, 0.3, 32), (linear, bent, 0, 2e-4, 3)]:
        x = torch.randn(n, 2, generator=g) * 0.5
        cases.append((schedule, eps_fn, t, eta, x, int(torch.randint(0, 2**31 - 1, (1,), generator=g))))
    return cases


def _ula_hint(got, x, eps, z, eta, sigma, want):
    """Name the likely mistake: `got` against the usual wrong versions of x + η s + √(2η) z, s = −ε/σ."""
    s = -eps / sigma
    tol = 1e-5 * max(1.0, float(want.abs().max()))
    wrong = [
        (x - eta * s + math.sqrt(2 * eta) * z, "the score is ∇log q_t = −ε/√(1−ᾱ_t), with a minus sign: you moved "
                                               "along +ε/√(1−ᾱ_t), away from the data."),
        (x + eta * s + math.sqrt(eta) * z, "the noise term is √(2η) z, not √η z (too little noise: the samples "
                                           "end up too narrow)."),
        (x + eta * s + eta * z, "the noise term is √(2η) z, not η z: its variance is 2η."),
        (x + 0.5 * eta * s + math.sqrt(eta) * z, "that is the (η/2, √η) convention; this course's step is "
                                                 "x + η ∇log q_t + √(2η) z."),
        (x - eta * eps + math.sqrt(2 * eta) * z, "you forgot the 1/√(1−ᾱ_t) factor: the score is −ε/√(1−ᾱ_t), "
                                                 "not −ε."),
        (x - eta * eps / sigma**2 + math.sqrt(2 * eta) * z, "divide ε by √(1−ᾱ_t) (the noise std at level t), "
                                                            "not by 1−ᾱ_t."),
        (x + eta * s, "add the noise term √(2η) z: without it this is gradient ascent on log q_t, not Langevin."),
        (x + math.sqrt(2 * eta) * z, "the drift η ∇log q_t(x) is missing: only noise was added."),
    ]
    for alt, hint in wrong:
        if (got - alt).abs().max() <= tol:
            return " Hint: " + hint
    return ""


@exercise('02', solutions.ula_step,
          "8 cases: t = 0, middle and last steps of two schedules, η from 1e-4 to 0.5, against toy2d.ula_step "
          "with the same z")
def check_ula_step(fn, seed=0):
    """fn(x (N, 2), eps_fn, t, schedule, eta, z (N, 2)) -> x + η ∇log q_t(x) + √(2η) z, ∇log q_t = −ε/√(1−ᾱ_t).

    Compared with the library's `toy2d.ula_step`, whose noise is drawn from a generator seeded so
    that it equals the z the learner's function is given."""
    name = "ula_step"
    cases = _ula_cases(seed)
    worst = 0.0
    for k, (schedule, eps_fn, t, eta, x, zseed) in enumerate(cases):
        z = torch.randn(x.shape, generator=torch.Generator().manual_seed(zseed))
        want = toy2d.ula_step(x, eps_fn, t, schedule, eta, generator=torch.Generator().manual_seed(zseed))
        where = f"case {k} (t = {t} of {schedule.num_train_steps}, η = {eta:g}, {x.shape[0]} points)"
        x_in, z_in = x.clone(), z.clone()
        try:
            got = fn(x_in, eps_fn, t, schedule, eta, z_in)
            again = fn(x.clone(), eps_fn, t, schedule, eta, z.clone())
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': {where}: your function raised "
                                f"{type(exc).__name__}: {exc}") from exc
        expect(torch.is_tensor(got) and got.shape == x.shape, name,
               f"{where}: expected a tensor of shape {tuple(x.shape)} (the moved points), "
               f"got {getattr(got, 'shape', type(got).__name__)}")
        expect(torch.equal(x_in, x) and torch.equal(z_in, z), name,
               f"{where}: your function changed its input x or z in place; return a new tensor instead.")
        got, again = got.detach().to(torch.float32), again.detach().to(torch.float32)
        expect(torch.isfinite(got).all(), name, f"{where}: your function returned NaN or inf values.")
        expect(torch.equal(got, again), name,
               f"{where}: two calls with the same x and z gave different points. Hint: use the noise z you are "
               f"given (do not draw your own), so that the step is the library's, draw for draw.")
        err = float((got - want).abs().max())
        if err > 1e-5 * max(1.0, float(want.abs().max())):
            with torch.no_grad():
                eps = eps_fn(x, t)
            sigma = (1 - schedule.alphas_cumprod[t]).sqrt()
            raise ExerciseError(f"exercise '{name}': {where}: differs from toy2d.ula_step by up to {err:.3g}."
                                + _ula_hint(got, x, eps, z, eta, sigma, want))
        worst = max(worst, err)
    return passed(f"{len(cases)} cases (t = 0 to the last step, η from 1e-4 to 0.5) match toy2d.ula_step "
                        f"given the same z (max error {worst:.1e})")
