"""Checks for notebook 01 (DDPM from scratch, 2D): forward noising and one reverse DDPM step.

    check_q_sample(q_sample)    q_sample(x0, t, noise, alphas_cumprod) -> x_t
    check_ddpm_step(ddpm_step)  ddpm_step(eps, t, x_t, alphas_cumprod, noise) -> x_{t-1}

Both are compared with `fdp_lite.diffusion.NoiseSchedule` on random inputs (the DDPM step
without clipping the predicted clean sample, i.e. `NoiseSchedule(clip_sample=False)`).
"""
import torch

from ..diffusion import NoiseSchedule
from ._check import ExerciseError, exercise, expect, passed
from .solutions import ddpm as solutions

ATOL = 1e-5


def _call(fn, name, *args):
    try:
        out = fn(*args)
    except ExerciseError:
        raise
    except Exception as exc:
        raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc}") from exc
    expect(torch.is_tensor(out), name, f"expected a torch tensor, got {type(out).__name__}")
    return out


def _compare(name, got, want, what):
    expect(got.shape == want.shape, name, f"{what}: got shape {tuple(got.shape)}, expected {tuple(want.shape)}")
    expect(torch.isfinite(got).all(), name, f"{what}: got NaN/inf values, expected finite ones")
    err = float((got - want).abs().max())
    return err


@exercise('01', solutions.q_sample,
          '20 random batches (points and action chunks, cosine and linear schedules, t = 0 and t = 99)')
def check_q_sample(q_sample, trials=20, seed=0):
    """Compare the learner's q_sample(x0, t, noise, alphas_cumprod) with NoiseSchedule.q_sample."""
    name = "q_sample"
    g = torch.Generator().manual_seed(seed)
    worst = 0.0
    for i in range(trials):
        sched = NoiseSchedule(100, "squaredcos_cap_v2" if i % 2 == 0 else "linear")
        b = int(torch.randint(1, 65, (1,), generator=g))
        shape = (b, 2) if i % 3 else (b, 4, 3)  # 2D points, and also action chunks
        x0 = torch.randn(shape, generator=g)
        noise = torch.randn(shape, generator=g)
        t = torch.randint(0, 100, (b,), generator=g)
        if i == 0:
            t[0] = 0
            t[-1] = 99
        want = sched.q_sample(x0, t, noise)
        got = _call(q_sample, name, x0.clone(), t.clone(), noise.clone(), sched.alphas_cumprod.clone())
        err = _compare(name, got, want, f"trial {i}, x0 of shape {tuple(shape)}")
        if err > ATOL:
            ab = sched.alphas_cumprod[t].view(-1, *([1] * (x0.dim() - 1)))
            hint = ""
            if torch.allclose(got, ab * x0 + (1 - ab) * noise, atol=ATOL):
                hint = " Hint: the coefficients are square roots: √ᾱ_t and √(1-ᾱ_t)."
            elif torch.allclose(got, x0 + noise, atol=1e-3):
                hint = " Hint: x0 must be scaled down by √ᾱ_t while the noise is scaled by √(1-ᾱ_t)."
            raise ExerciseError(f"exercise '{name}': trial {i} (t = {t.tolist()[:5]}...) differs from the reference "
                                f"by up to {err:.3g} (tolerance {ATOL}).{hint}")
        worst = max(worst, err)
    return passed(name, f"{trials} random batches match NoiseSchedule.q_sample (max error {worst:.1e})")


@exercise('01', solutions.ddpm_step,
          '24 random steps against NoiseSchedule.ddpm_step, t = 0 (no noise) and t = 99 included')
def check_ddpm_step(ddpm_step, trials=24, seed=0):
    """Compare ddpm_step(eps, t, x_t, alphas_cumprod, noise) with NoiseSchedule(clip_sample=False).ddpm_step."""
    name = "ddpm_step"
    g = torch.Generator().manual_seed(seed)
    sched = NoiseSchedule(100, clip_sample=False)
    ts = [0, 1, 99, 50] + torch.randint(0, 100, (trials - 4,), generator=g).tolist()
    worst = 0.0
    for i, t in enumerate(ts):
        shape = (int(torch.randint(1, 33, (1,), generator=g)), 2)
        x_t = 1.5 * torch.randn(shape, generator=g)
        eps = torch.randn(shape, generator=g)
        noise = torch.randn(shape, generator=g)
        want = sched.ddpm_step(eps, t, x_t, noise=noise)
        got = _call(ddpm_step, name, eps.clone(), t, x_t.clone(), sched.alphas_cumprod.clone(), noise.clone())
        err = _compare(name, got, want, f"t = {t}")
        if err > 1e-4 * max(1.0, float(want.abs().max())):
            mean = sched.ddpm_step(eps, t, x_t, noise=torch.zeros_like(noise))
            hint = ""
            if t > 0 and torch.allclose(got, mean, atol=1e-4):
                hint = " Hint: for t > 0 add σ_t·noise, σ_t² = β_t(1-ᾱ_{t-1})/(1-ᾱ_t)."
            elif t == 0 and not torch.allclose(got, mean, atol=1e-4):
                hint = " Hint: at t = 0 the step adds no noise (ᾱ_{-1} = 1) and returns the mean."
            elif torch.allclose(got - mean, (1 - sched.alphas[t]).sqrt() * noise, atol=1e-4):
                hint = " Hint: the noise's std is the posterior one, √(β_t(1-ᾱ_{t-1})/(1-ᾱ_t)), not √β_t."
            raise ExerciseError(f"exercise '{name}': at t = {t} your step differs from the reference "
                                f"by up to {err:.3g}.{hint}")
        worst = max(worst, err)
    return passed(name, f"{len(ts)} random steps (t = 0 and 99 included) match NoiseSchedule.ddpm_step "
                        f"(max error {worst:.1e})")
