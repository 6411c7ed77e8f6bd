"""fdp_lite.diffusion against diffusers' reference schedulers, step by step."""
import pytest
import torch
from diffusers import DDIMScheduler, DDPMScheduler

from fdp_lite.diffusion import NoiseSchedule

CFG = dict(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True, prediction_type="epsilon")


def test_schedule_matches_diffusers():
    ref = DDPMScheduler(**CFG)
    ours = NoiseSchedule(100, "squaredcos_cap_v2")
    assert torch.allclose(ours.alphas_cumprod, ref.alphas_cumprod, atol=1e-7)
    x0, noise = torch.randn(8, 16, 3), torch.randn(8, 16, 3)
    t = torch.randint(0, 100, (8,))
    assert torch.allclose(ours.q_sample(x0, t, noise), ref.add_noise(x0, noise, t), atol=1e-5)


@pytest.mark.parametrize("clip", [True, False])
@pytest.mark.parametrize("num_steps", [100, 10])
def test_ddpm_step_matches_diffusers(clip, num_steps):
    ref = DDPMScheduler(**{**CFG, "clip_sample": clip})
    ref.set_timesteps(num_steps)
    ours = NoiseSchedule(100, clip_sample=clip)
    steps = ours.timesteps(num_steps)
    assert steps == ref.timesteps.tolist()
    for i, t in enumerate(steps):
        prev_t = steps[i + 1] if i + 1 < len(steps) else -1
        x, eps = 2 * torch.randn(4, 16, 2), torch.randn(4, 16, 2)
        expected = ref.step(eps, t, x, generator=torch.Generator().manual_seed(i)).prev_sample
        noise = torch.randn(x.shape, generator=torch.Generator().manual_seed(i))
        got = ours.ddpm_step(eps, t, x, prev_t=prev_t, noise=noise)
        assert torch.allclose(got, expected, atol=1e-5), f"t={t}"


@pytest.mark.parametrize("eta", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("num_steps", [10, 16, 100])
def test_ddim_step_matches_diffusers(eta, num_steps):
    ref = DDIMScheduler(**CFG)
    ref.set_timesteps(num_steps)
    ours = NoiseSchedule(100)
    steps = ours.timesteps(num_steps)
    assert steps == ref.timesteps.tolist()
    for i, t in enumerate(steps):
        prev_t = steps[i + 1] if i + 1 < len(steps) else -1
        x, eps = 2 * torch.randn(4, 16, 2), torch.randn(4, 16, 2)
        expected = ref.step(eps, t, x, eta=eta, generator=torch.Generator().manual_seed(i)).prev_sample
        noise = torch.randn(x.shape, generator=torch.Generator().manual_seed(i))
        got = ours.ddim_step(eps, t, x, prev_t, eta=eta, noise=noise)
        assert torch.allclose(got, expected, atol=1e-5), f"t={t}"


def test_full_chain_is_seeded_and_bounded():
    sched = NoiseSchedule(100)
    eps_fn = lambda x, t: 0.1 * x
    x_T = torch.randn(5, 2)
    runs = [sched.sample(eps_fn, x_T, "ddim", 10, eta=1.0, generator=torch.Generator().manual_seed(s))
            for s in (0, 0, 1)]
    assert torch.equal(runs[0], runs[1]) and not torch.equal(runs[0], runs[2])
    assert runs[0].abs().max() <= 1.0 + 1e-6  # the last step returns the clipped x0


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="beta_schedule"):
        NoiseSchedule(100, "cubic")
    with pytest.raises(ValueError, match="num_steps"):
        NoiseSchedule(100).timesteps(0)
    with pytest.raises(ValueError, match="sampler"):
        NoiseSchedule(100).sample(lambda x, t: x, torch.zeros(1, 2), sampler="euler")
