"""Checks for notebook 01 (DDPM from scratch, 2D): the cosine schedule, forward noising, one
reverse DDPM step and one DDIM step.

    check_cosine_alphas_cumprod(fn)  cosine_alphas_cumprod(num_steps) -> ᾱ_t, t = 0..num_steps-1
    check_q_sample(q_sample)         q_sample(x0, t, noise, alphas_cumprod) -> x_t
    check_ddpm_step(ddpm_step)       ddpm_step(eps, t, x_t, alphas_cumprod, noise) -> x_{t-1}
    check_ddim_step(ddim_step)       ddim_step(eps, t, x_t, prev_t, alphas_cumprod) -> x_{prev_t}

Each is compared with `fdp_lite.diffusion.NoiseSchedule` on random inputs and edge cases (the
reverse steps without clipping the predicted clean sample, i.e. `NoiseSchedule(clip_sample=False)`).
"""
import math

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


# -- the cosine schedule ---------------------------------------------------------------------
def _cosine_f(s, offset=0.008):
    return math.cos((s + offset) / (1 + offset) * math.pi / 2) ** 2


def _cosine_direct(n, offset=0.008, normalize=True, cap=True):
    """ᾱ_t = f((t+1)/T)/f(0) in float64 (what a closed-form answer computes), the last step capped."""
    f0 = _cosine_f(0.0, offset) if normalize else 1.0
    ab = torch.tensor([_cosine_f((t + 1) / n, offset) / f0 for t in range(n)], dtype=torch.float64)
    if cap:  # β_{T-1} = min(1 - ᾱ_{T-1}/ᾱ_{T-2}, 0.999)
        before = ab[-2] if n > 1 else torch.tensor(1.0 if normalize else _cosine_f(0.0, offset), dtype=torch.float64)
        ab[-1] = torch.maximum(ab[-1], before * (1 - 0.999))
    return ab


def _schedule_close(got, want):
    """Both an absolute (1e-5) and a relative (1e-3) tolerance: ᾱ spans 1 down to ~1e-9."""
    got, want = got.double(), want.double()
    diff = (got - want).abs()
    return bool((diff <= 1e-5).all() and (diff <= 1e-3 * want.abs()).all())


def _schedule_hint(got, want, n):
    """The likely mistake behind a wrong ᾱ of the cosine schedule with n steps ('' if none fits)."""
    got = got.double()
    sched = NoiseSchedule(n, "squaredcos_cap_v2")
    betas = sched.betas.double()
    if _schedule_close(got, betas) or (n > 1 and _schedule_close(got, 1 - betas)):
        which = "β_t" if _schedule_close(got, betas) else "α_t = 1 - β_t"
        return (f" Hint: you returned {which}; ᾱ_t is the cumulative product of α_s = 1 - β_s over s ≤ t "
                f"(torch.cumprod(1 - betas, dim=0)).")
    if n > 1 and (abs(float(got[0]) - 1) < 1e-6 or _schedule_close(got[1:], want[:-1].double())):
        return (" Hint: off by one step: ᾱ_0 should already include the first step's noise, "
                "ᾱ_t = f((t+1)/T)/f(0) (β_t = 1 - f((t+1)/T)/f(t/T)), not f(t/T)/f(0).")
    head = lambda x: _schedule_close(got[:-1], x[:-1]) if n > 1 else False   # the capped last step aside
    if head(_cosine_direct(n, offset=0.0)):
        return " Hint: f(s) = cos²((s + 0.008)/1.008 · π/2): you left out the offset 0.008."
    if head(_cosine_direct(n, normalize=False)):
        return " Hint: ᾱ_t = f((t+1)/T)/f(0): divide by f(0) (it is not 1 with the offset), so that ᾱ starts from 1."
    if (n > 1 and _schedule_close(got[:-1], want[:-1].double())) or (n == 1 and float(got[0]) < 1e-6):
        return (f" Hint: only the last value is off ({float(got[-1]):.3g}, expected {float(want[-1]):.3g}): "
                "cap every β at 0.999, β_t = min(1 - f((t+1)/T)/f(t/T), 0.999); uncapped, the last β is 1 "
                "and ᾱ_{T-1} = 0.")
    if _schedule_close(got, NoiseSchedule(n, "linear").alphas_cumprod):
        return " Hint: that is the linear schedule's ᾱ; this exercise asks for the cosine one."
    return ""


@exercise('01', solutions.cosine_alphas_cumprod,
          'ᾱ_t of squaredcos_cap_v2 against NoiseSchedule(n).alphas_cumprod for n = 100, 10, 1000, 1, 2, 3 '
          'and 3 random n (1e-5 absolute and 1e-3 relative)')
def check_cosine_alphas_cumprod(cosine_alphas_cumprod, seed=0):
    """Compare cosine_alphas_cumprod(n) with NoiseSchedule(n, "squaredcos_cap_v2").alphas_cumprod."""
    name = "cosine_alphas_cumprod"
    g = torch.Generator().manual_seed(seed)
    ns = [100, 10, 1000, 1, 2, 3] + torch.randint(4, 500, (3,), generator=g).tolist()   # ordinary n first
    worst = 0.0
    for n in ns:
        want = NoiseSchedule(n, "squaredcos_cap_v2").alphas_cumprod
        got = _call(cosine_alphas_cumprod, name, n)
        expect(got.is_floating_point(), name, f"num_steps = {n}: got a tensor of dtype {got.dtype}, "
                                              "expected a float tensor")
        _compare(name, got, want, f"num_steps = {n}")
        if not _schedule_close(got, want):
            err = float((got.double() - want.double()).abs().max())
            t = int(((got.double() - want.double()).abs() / want.double()).argmax())
            raise ExerciseError(f"exercise '{name}': with num_steps = {n}, your ᾱ_{t} = {float(got[t]):.6g}, expected "
                                f"{float(want[t]):.6g} (the largest relative error; largest absolute error {err:.3g})."
                                + _schedule_hint(got, want, n))
        worst = max(worst, float(((got.double() - want.double()).abs() / want.double()).max()))
    return passed(f"num_steps = {', '.join(map(str, ns))} match NoiseSchedule(n).alphas_cumprod "
                        f"(max relative error {worst:.1e})")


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
            al = sched.alphas[t].view_as(ab)
            if torch.allclose(got, ab * x0 + (1 - ab) * noise, atol=ATOL):
                hint = " Hint: the coefficients are square roots: √ᾱ_t and √(1-ᾱ_t)."
            elif torch.allclose(got, al.sqrt() * x0 + (1 - al).sqrt() * noise, atol=ATOL):
                hint = (" Hint: that uses α_t = 1 - β_t, one step's factor; q_sample jumps from x0 to step t in one "
                        "go, with the cumulative ᾱ_t = alphas_cumprod[t].")
            elif torch.allclose(got, x0 + noise, atol=1e-3):
                hint = " Hint: x0 must be scaled down by √ᾱ_t while the noise is scaled by √(1-ᾱ_t)."
            raise ExerciseError(f"exercise '{name}': trial {i} (t = {t.tolist()[:5]}...) differs from the reference "
                                f"by up to {err:.3g} (tolerance {ATOL}).{hint}")
        worst = max(worst, err)
    return passed(f"{trials} random batches match NoiseSchedule.q_sample (max error {worst:.1e})")


def _alpha_for_alpha_bar(sched, eps, t, x_t):
    """DDPM's posterior mean with α_t where ᾱ_t belongs in the ε coefficient (noise-free part only)."""
    alpha, beta = sched.alphas[t], 1 - sched.alphas[t]
    return (x_t - beta / (1 - alpha).sqrt() * eps) / alpha.sqrt()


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
            elif torch.allclose(got, _alpha_for_alpha_bar(sched, eps, t, x_t) + (want - mean), atol=1e-4):  # same noise
                hint = (" Hint: the ε coefficient is β_t/√(1-ᾱ_t), with the cumulative ᾱ_t = alphas_cumprod[t], "
                        "not α_t = 1 - β_t.")
            raise ExerciseError(f"exercise '{name}': at t = {t} your step differs from the reference "
                                f"by up to {err:.3g}.{hint}")
        worst = max(worst, err)
    return passed(f"{len(ts)} random steps (t = 0 and 99 included) match NoiseSchedule.ddpm_step "
                        f"(max error {worst:.1e})")


# -- one DDIM step -----------------------------------------------------------------------------
def _ddim_formula(eps, x_t, a_t, a_prev, roots=(True, True, True, True), sign=-1.0):
    """x0 = (x_t + sign·r1(1-a_t) ε)/r0(a_t); x_prev = r2(a_prev) x0 + r3(1-a_prev) ε (r = √ or none)."""
    r = [torch.sqrt if use else (lambda v: v) for use in roots]
    x0 = (x_t + sign * r[1](1 - a_t) * eps) / r[0](a_t)
    return r[2](a_prev) * x0 + r[3](1 - a_prev) * eps


def _ddim_hint(got, eps, t, prev_t, x_t, sched, close):
    """The likely mistake behind a wrong DDIM step ('' if none fits)."""
    ab = sched.alphas_cumprod
    a_t, a_prev = sched.alpha_bar(t), sched.alpha_bar(prev_t)
    alphas = sched.alphas
    al_t, al_prev = alphas[t], (alphas[prev_t] if prev_t >= 0 else torch.tensor(1.0))
    x0_pred = _ddim_formula(eps, x_t, a_t, torch.tensor(1.0))
    f = lambda at, ap, **kw: close(_ddim_formula(eps, x_t, at, ap, **kw))
    if close(x_t):
        return (" Hint: your step returned x_t unchanged: x_prev's coefficients use ᾱ_prev (ᾱ of prev_t), "
                "not ᾱ_t: x_prev = √ᾱ_prev x0_pred + √(1-ᾱ_prev) ε.")
    if prev_t >= 0 and close(x0_pred):
        return (" Hint: you returned x0_pred; DDIM puts it back at the noise level of prev_t: "
                "x_prev = √ᾱ_prev x0_pred + √(1-ᾱ_prev) ε.")
    if prev_t == -1:
        for wrong, what in ((ab[-1], "alphas_cumprod[-1], which in Python is the LAST step's ᾱ"),
                            (torch.tensor(0.0), "0"), (ab[0], "alphas_cumprod[0]")):
            if f(a_t, wrong):
                return (f" Hint: at prev_t = -1 you took ᾱ_prev = {what}; use ᾱ_{{-1}} = 1, so that the last step "
                        "lands on x0_pred.")
    if prev_t >= 0 and t >= 1 and prev_t != t - 1 and f(a_t, ab[t - 1]):
        return (" Hint: your step goes to t - 1; DDIM jumps from t to the given prev_t: use ᾱ_prev = "
                "alphas_cumprod[prev_t].")
    if close(a_prev.sqrt() * x0_pred + (1 - a_t).sqrt() * eps):
        return " Hint: ᾱ_t used where ᾱ_prev is needed: ε's coefficient is √(1-ᾱ_prev)."
    if close(a_t.sqrt() * x0_pred + (1 - a_prev).sqrt() * eps):
        return " Hint: ᾱ_t used where ᾱ_prev is needed: x0_pred's coefficient is √ᾱ_prev."
    if f(a_prev, a_prev) or f(a_prev, a_t):
        return " Hint: x0_pred = (x_t - √(1-ᾱ_t) ε)/√ᾱ_t uses ᾱ of t, the step x_t is at (not ᾱ_prev)."
    if f(al_t, al_prev) or f(al_t, a_prev) or f(a_t, al_prev):
        return (" Hint: use ᾱ (alphas_cumprod, the product of α_s = 1 - β_s over s ≤ t), not α_t = ᾱ_t/ᾱ_{t-1}.")
    names = ("ᾱ_t", "1-ᾱ_t", "ᾱ_prev", "1-ᾱ_prev")
    for mask in range(15):  # every pattern of missing square roots
        roots = tuple(bool(mask >> i & 1) for i in range(4))
        if f(a_t, a_prev, roots=roots):
            missing = ", ".join(f"√({n})" for n, r in zip(names, roots) if not r)
            return f" Hint: missing square root(s): {missing}. Every coefficient is a square root."
    if f(a_t, a_prev, sign=1.0):
        return " Hint: x0_pred subtracts the noise: x0_pred = (x_t - √(1-ᾱ_t) ε)/√ᾱ_t."
    if t > 0 and close(sched.ddpm_step(eps, t, x_t, prev_t=prev_t, noise=torch.zeros_like(x_t))):
        return (" Hint: that is DDPM's posterior mean; DDIM (η = 0) re-noises x0_pred with the same ε: "
                "x_prev = √ᾱ_prev x0_pred + √(1-ᾱ_prev) ε.")
    if close(a_prev.sqrt() * x0_pred.clamp(-1, 1) + (1 - a_prev).sqrt() * eps):
        return (" Hint: you clipped x0_pred to [-1, 1]; this step does not clip (the check compares with "
                "NoiseSchedule(clip_sample=False)): clipping is an option of the library's sampler, section 5.")
    return ""


def _ddim_cases(trials, g):
    """(schedule, t, prev_t, shape): ordinary steps first, then the edges, then random ones."""
    fixed = [("squaredcos_cap_v2", 50, 40, (16, 2)), ("linear", 90, 80, (8, 2)),
             ("squaredcos_cap_v2", 30, 20, (4, 8, 3)),
             ("squaredcos_cap_v2", 0, -1, (8, 2)), ("squaredcos_cap_v2", 9, -1, (5, 2)),
             ("linear", 99, -1, (3, 2)), ("squaredcos_cap_v2", 99, -1, (6, 4, 2)),
             ("squaredcos_cap_v2", 99, 89, (1, 2)), ("linear", 99, 0, (7, 2)),
             ("squaredcos_cap_v2", 99, 0, (7, 16, 2)), ("squaredcos_cap_v2", 60, 10, (32, 2)),
             ("linear", 1, 0, (9, 2)), ("squaredcos_cap_v2", 2, 1, (2, 3, 5))]
    cases = list(fixed)
    for i in range(max(0, trials - len(fixed))):
        t = int(torch.randint(1, 100, (1,), generator=g))
        prev_t = int(torch.randint(-1, t, (1,), generator=g))
        b = int(torch.randint(1, 33, (1,), generator=g))
        shape = (b, 2) if i % 2 else (b, int(torch.randint(1, 9, (1,), generator=g)), 2)
        cases.append(("squaredcos_cap_v2" if i % 3 else "linear", t, prev_t, shape))
    return cases


@exercise('01', solutions.ddim_step,
          '24 DDIM steps (η = 0) against NoiseSchedule.ddim_step: prev_t = -1, t = 99, jumps like 99 → 0, '
          '(B, 2) and (B, H, D), cosine and linear')
def check_ddim_step(ddim_step, trials=24, seed=0):
    """Compare ddim_step(eps, t, x_t, prev_t, alphas_cumprod) (NoiseSchedule.ddim_step's order) with
    NoiseSchedule(clip_sample=False).ddim_step."""
    name = "ddim_step"
    g = torch.Generator().manual_seed(seed)
    schedules = {s: NoiseSchedule(100, s, clip_sample=False) for s in ("squaredcos_cap_v2", "linear")}
    worst, passed_any = 0.0, False
    cases = _ddim_cases(trials, g)
    for kind, t, prev_t, shape in cases:
        sched = schedules[kind]
        x_t = 1.5 * torch.randn(shape, generator=g)
        eps = torch.randn(shape, generator=g)
        want = sched.ddim_step(eps, t, x_t, prev_t)
        got = _call(ddim_step, name, eps.clone(), t, x_t.clone(), prev_t, sched.alphas_cumprod.clone())
        where = f"t = {t} → prev_t = {prev_t} ({kind} schedule, x_t of shape {tuple(shape)})"
        err = _compare(name, got, want, where)
        scale = max(1.0, float(want.abs().max()))
        if err > 1e-4 * scale:
            close = lambda x: (x.shape == got.shape
                               and torch.allclose(got, x.to(got.dtype), rtol=1e-4, atol=1e-4 * scale))
            hint = _ddim_hint(got, eps, t, prev_t, x_t, sched, close)
            if not hint and prev_t == -1 and passed_any:
                hint = (" Hint: the steps to prev_t ≥ 0 passed; at prev_t = -1 take ᾱ_prev = ᾱ_{-1} = 1 "
                        "(the step lands on x0_pred).")
            raise ExerciseError(f"exercise '{name}': at {where} your step differs from the reference "
                                f"by up to {err:.3g}.{hint}")
        passed_any = True
        worst = max(worst, err / scale)
    return passed(f"{len(cases)} steps (prev_t = -1, t = 99 and jumps such as 99 → 0 included) match "
                        f"NoiseSchedule.ddim_step (max relative error {worst:.1e})")
