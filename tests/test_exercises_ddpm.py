"""Notebook 01's two substantive exercise checks (cosine_alphas_cumprod, ddim_step): they accept the
reference and other correct ways of writing it, reject typical wrong answers with their hint, and
call a stub "not attempted" (going on with the reference); and plots.points2d_frames (the animated
reverse process)."""
import math

import numpy as np
import pytest
import torch

from fdp_lite.diffusion import NoiseSchedule, cosine_betas
from fdp_lite.exercises import ExerciseError
from fdp_lite.exercises import ddpm as ex
from fdp_lite.exercises.solutions import ddpm as solutions
from fdp_lite.viz import plots

f = lambda s, offset=0.008: math.cos((s + offset) / (1 + offset) * math.pi / 2) ** 2


def cosine_from_betas(n, offset=0.008, cap=0.999):
    """The cumulative product of capped betas, with the usual mistakes as switches."""
    betas = [1 - f((t + 1) / n, offset) / f(t / n, offset) for t in range(n)]
    betas = torch.tensor([min(b, cap) for b in betas], dtype=torch.float64)
    return torch.cumprod(1 - betas, 0).float()


def stub_cosine(num_steps):
    """The notebook's stub."""
    raise NotImplementedError  # YOUR CODE HERE


def stub_ddim(eps, t, x_t, prev_t, alphas_cumprod):
    """The notebook's stub."""
    raise NotImplementedError  # YOUR CODE HERE


# -- cosine_alphas_cumprod -----------------------------------------------------------------------
def test_cosine_reference_and_other_correct_answers_pass():
    assert "match" in ex.check_cosine_alphas_cumprod.strict_check(solutions.cosine_alphas_cumprod)

    def closed_form(n):  # ᾱ_t = f((t+1)/T)/f(0) in float64, the last step capped
        ab = torch.tensor([f((t + 1) / n) / f(0) for t in range(n)], dtype=torch.float64)
        ab[-1] = (ab[-2] if n > 1 else 1.0) * (1 - 0.999)
        return ab

    def float32_ops(n):  # torch ops in float32
        t = torch.arange(n, dtype=torch.float32)
        g = lambda s: torch.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
        return torch.cumprod(1 - (1 - g((t + 1) / n) / g(t / n)).clamp(max=0.999), 0)

    for answer in (closed_form, float32_ops, cosine_from_betas):
        ex.check_cosine_alphas_cumprod.strict_check(answer)


def test_reference_equals_the_library():
    for n in (1, 2, 100, 1000):
        assert torch.equal(solutions.cosine_alphas_cumprod(n), NoiseSchedule(n, "squaredcos_cap_v2").alphas_cumprod)


@pytest.mark.parametrize("answer, hint", [
    (lambda n: cosine_from_betas(n, offset=0.0), "offset 0.008"),
    (lambda n: cosine_from_betas(n, cap=2.0), "cap every β at 0.999"),
    (lambda n: torch.cat([torch.ones(1), cosine_from_betas(n)[:-1]]), "off by one step"),  # ∏ over s < t
    (lambda n: torch.tensor([f(t / n) / f(0) for t in range(n)]), "off by one step"),
    (lambda n: cosine_betas(n), r"returned β_t"),
    (lambda n: 1 - cosine_betas(n), r"returned α_t"),
    (lambda n: torch.tensor([f((t + 1) / n) for t in range(n)]), "divide by f\\(0\\)"),   # uncapped too
    (lambda n: torch.tensor([f((t + 1) / n, 0.0) for t in range(n)]), "offset 0.008"),   # closed form, no offset
    (lambda n: NoiseSchedule(n, "linear").alphas_cumprod, "linear schedule"),
])
def test_cosine_wrong_answers_get_their_hint(answer, hint):
    with pytest.raises(ExerciseError, match=hint):
        ex.check_cosine_alphas_cumprod.strict_check(answer)


def test_cosine_wrong_type_shape_and_crash():
    with pytest.raises(ExerciseError, match="expected a torch tensor"):
        ex.check_cosine_alphas_cumprod.strict_check(lambda n: [1.0] * n)
    with pytest.raises(ExerciseError, match="expected a float tensor"):
        ex.check_cosine_alphas_cumprod.strict_check(lambda n: torch.ones(n, dtype=torch.long))
    with pytest.raises(ExerciseError, match=r"got shape \(101,\), expected \(100,\)"):
        ex.check_cosine_alphas_cumprod.strict_check(lambda n: solutions.cosine_alphas_cumprod(n + 1))
    with pytest.raises(ExerciseError, match="raised ZeroDivisionError"):
        ex.check_cosine_alphas_cumprod.strict_check(lambda n: 1 / 0)


# -- ddim_step -----------------------------------------------------------------------------------
def ddim_variant(ab_t=lambda ab, t: ab[t], ab_prev=lambda ab, t, p: ab[p] if p >= 0 else torch.tensor(1.0),
                 roots=True, second_line=True):
    """A DDIM step built from the equation, with one of the usual mistakes switched in."""
    r = torch.sqrt if roots else (lambda v: v)

    def step(eps, t, x_t, prev_t, alphas_cumprod):
        a_t, a_prev = ab_t(alphas_cumprod, t), ab_prev(alphas_cumprod, t, prev_t)
        x0 = (x_t - r(1 - a_t) * eps) / r(a_t)
        return r(a_prev) * x0 + r(1 - a_prev) * eps if second_line else x0
    return step


def alpha(ab, t):  # α_t = ᾱ_t / ᾱ_{t-1}
    return ab[t] / ab[t - 1] if t > 0 else ab[0]


def test_ddim_reference_and_a_rewritten_step_pass():
    assert "match" in ex.check_ddim_step.strict_check(solutions.ddim_step)

    def rewritten(eps, t, x_t, prev_t, ab):  # the same step, as x_t and ε coefficients, in float64
        a, p = ab[t].double(), (ab[prev_t].double() if prev_t >= 0 else torch.tensor(1.0, dtype=torch.float64))
        return ((p / a).sqrt() * x_t + ((1 - p).sqrt() - (p * (1 - a) / a).sqrt()) * eps).float()
    ex.check_ddim_step.strict_check(rewritten)


def test_reference_ddim_loop_equals_schedule_sample():
    sched = NoiseSchedule(100, clip_sample=False)
    eps_fn = lambda x, t: torch.tanh(x) * (t + 1) / 100  # any ε model
    x_T = torch.randn(50, 2, generator=torch.Generator().manual_seed(0))
    ts = sched.timesteps(10)
    x = x_T
    for i, t in enumerate(ts):
        x = solutions.ddim_step(eps_fn(x, t), t, x, ts[i + 1] if i + 1 < len(ts) else -1, sched.alphas_cumprod)
    assert torch.allclose(x, sched.sample(eps_fn, x_T, "ddim", num_steps=10), atol=1e-5)


@pytest.mark.parametrize("answer, hint", [
    (ddim_variant(ab_prev=lambda ab, t, p: ab[t]), "returned x_t unchanged"),
    (ddim_variant(ab_prev=lambda ab, t, p: ab[p]), r"prev_t = -1 you took ᾱ_prev = alphas_cumprod\[-1\]"),
    (ddim_variant(ab_prev=lambda ab, t, p: ab[p] if p >= 0 else torch.tensor(0.0)), r"use ᾱ_\{-1\} = 1"),
    (ddim_variant(ab_t=alpha, ab_prev=lambda ab, t, p: alpha(ab, p) if p >= 0 else torch.tensor(1.0)),
     "not α_t"),
    (ddim_variant(roots=False), r"missing square root\(s\): √\(ᾱ_t\), √\(1-ᾱ_t\), √\(ᾱ_prev\), √\(1-ᾱ_prev\)"),
    (ddim_variant(ab_prev=lambda ab, t, p: ab[t - 1] if t > 0 else torch.tensor(1.0)), "goes to t - 1"),
    (ddim_variant(second_line=False), "returned x0_pred"),
    (ddim_variant(ab_prev=lambda ab, t, p: ab[p] if p >= 0 else torch.tensor(0.5)),  # no specific hint fits
     "the steps to prev_t ≥ 0 passed"),
])
def test_ddim_wrong_answers_get_their_hint(answer, hint):
    with pytest.raises(ExerciseError, match=hint):
        ex.check_ddim_step.strict_check(answer)


def test_ddim_mixed_coefficients_and_sign_get_their_hint():
    def mixed(eps, t, x_t, prev_t, ab):  # √(1-ᾱ_t) where √(1-ᾱ_prev) belongs
        a_t, a_p = ab[t], (ab[prev_t] if prev_t >= 0 else torch.tensor(1.0))
        x0 = (x_t - (1 - a_t).sqrt() * eps) / a_t.sqrt()
        return a_p.sqrt() * x0 + (1 - a_t).sqrt() * eps

    def plus(eps, t, x_t, prev_t, ab):
        a_t, a_p = ab[t], (ab[prev_t] if prev_t >= 0 else torch.tensor(1.0))
        x0 = (x_t + (1 - a_t).sqrt() * eps) / a_t.sqrt()
        return a_p.sqrt() * x0 + (1 - a_p).sqrt() * eps

    def ddpm_mean(eps, t, x_t, prev_t, ab):
        return NoiseSchedule(100, "linear" if ab[0] > 0.9999 else "squaredcos_cap_v2", clip_sample=False).ddpm_step(
            eps, t, x_t, prev_t=prev_t, noise=torch.zeros_like(x_t))

    for answer, hint in ((mixed, "ε's coefficient is √\\(1-ᾱ_prev\\)"), (plus, "subtracts the noise"),
                         (ddpm_mean, "DDPM's posterior mean")):
        with pytest.raises(ExerciseError, match=hint):
            ex.check_ddim_step.strict_check(answer)


def test_ddim_wrong_shape_and_crash():
    with pytest.raises(ExerciseError, match="shape"):
        ex.check_ddim_step.strict_check(lambda eps, t, x, p, ab: solutions.ddim_step(eps, t, x, p, ab)[:1])
    with pytest.raises(ExerciseError, match="raised ZeroDivisionError"):
        ex.check_ddim_step.strict_check(lambda *a: 1 / 0)


# -- the notebook's path: a stub is "not attempted" and the notebook goes on with the reference -----
@pytest.mark.parametrize("check, stub, solution", [
    (ex.check_cosine_alphas_cumprod, stub_cosine, solutions.cosine_alphas_cumprod),
    (ex.check_ddim_step, stub_ddim, solutions.ddim_step),
])
def test_stub_is_not_attempted_and_the_reference_is_returned(check, stub, solution, capsys):
    assert check(stub) is solution
    out = capsys.readouterr().out
    assert "[not attempted yet]" in out and "stub" in out
    assert check(solution) is solution and "[ok]" in capsys.readouterr().out


def test_a_wrong_answer_in_the_notebook_prints_its_hint(capsys):
    assert ex.check_cosine_alphas_cumprod(cosine_betas) is solutions.cosine_alphas_cumprod
    out = capsys.readouterr().out
    assert "[wrong]" in out and "Hint:" in out


# -- plots.points2d_frames -------------------------------------------------------------------------
def test_points2d_frames_logs_one_frame_per_step(tmp_path, monkeypatch):
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    frames = [torch.randn(30, 2) * (1 - i / 10) for i in range(11)]
    fig = plots.points2d_frames("reverse", frames, reference=np.zeros((4, 2)))
    assert len(fig._ops) == 11 + 1  # one log per frame, and the static reference
    path = fig.save()
    assert path.read_bytes()[:4] == b"RRF2" and path.stat().st_size > 11 * 30 * 8
    fig2 = plots.points2d_frames("reverse2", frames[:3], steps=[0, 5, 9])
    assert len(fig2._ops) == 3


@pytest.mark.parametrize("frames, steps, message", [
    ([], None, "frames: got an empty sequence"),
    ([np.zeros((3, 3))], None, r"frames\[0\]: got an array of shape \(3, 3\), expected an \(N, 2\) array"),
    ([np.zeros((3, 2))] * 2, [0], r"steps: got 1 steps, expected one per frame \(2\)"),
    ([np.zeros((3, 2))] * 2, [3, 3], "steps: got .* expected strictly increasing integers"),
])
def test_points2d_frames_rejects_bad_input(frames, steps, message):
    with pytest.raises(ValueError, match=message):
        plots.points2d_frames("bad", frames, steps=steps)


def _alpha(ab, t):  # one step's α_t = ᾱ_t / ᾱ_{t-1}, element-wise for a tensor t
    prev = torch.where(t > 0, ab[(t - 1).clamp(min=0)], torch.ones_like(ab[t]))
    return ab[t] / prev


def test_alpha_for_alpha_bar_and_a_clipped_ddim_step_get_their_hint():
    def q_alpha(x0, t, noise, ab):  # one step's α_t where the jump to step t needs ᾱ_t
        al = _alpha(ab, t).view(-1, *([1] * (x0.dim() - 1)))
        return al.sqrt() * x0 + (1 - al).sqrt() * noise

    def ddpm_alpha(eps, t, x_t, ab, noise):  # β_t/√(1-α_t) where β_t/√(1-ᾱ_t) belongs
        al = _alpha(ab, torch.tensor(t))
        ab_prev = ab[t - 1] if t > 0 else torch.tensor(1.0)
        mean = (x_t - (1 - al) / (1 - al).sqrt() * eps) / al.sqrt()
        return mean if t == 0 else mean + ((1 - al) * (1 - ab_prev) / (1 - ab[t])).sqrt() * noise

    def ddim_clipped(eps, t, x_t, prev_t, ab):
        a_t, a_p = ab[t], (ab[prev_t] if prev_t >= 0 else torch.tensor(1.0))
        x0 = ((x_t - (1 - a_t).sqrt() * eps) / a_t.sqrt()).clamp(-1, 1)
        return a_p.sqrt() * x0 + (1 - a_p).sqrt() * eps

    for check, answer, hint in ((ex.check_q_sample, q_alpha, "the cumulative ᾱ_t = alphas_cumprod"),
                                (ex.check_ddpm_step, ddpm_alpha, r"β_t/√\(1-ᾱ_t\), with the cumulative ᾱ_t"),
                                (ex.check_ddim_step, ddim_clipped, "you clipped x0_pred")):
        with pytest.raises(ExerciseError, match=hint):
            check.strict_check(answer)
