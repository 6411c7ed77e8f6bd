"""The notebook 06 exercise check (Algorithm 2 by hand): accepts the reference and a hand-written
loop, rejects wrong answers with a hint; fast, on small random FDP policies."""
import pytest
import torch

from fdp_lite.exercises import ExerciseError
from fdp_lite.exercises import multitask as ex
from fdp_lite.exercises.solutions import multitask as solutions_multitask
from fdp_lite.policies import FactorizedDiffusionPolicy, PolicyConfig


def small_fdp(seed=0):
    cfg = PolicyConfig(obs_dim=4, action_dim=2, n_obs_steps=2, horizon=8, n_action_steps=4, width=16, depth=1,
                       step_dim=8, router_hidden=8, num_components=3)
    torch.manual_seed(seed)
    policy = FactorizedDiffusionPolicy(cfg).eval()
    g = torch.Generator().manual_seed(seed)
    policy.normalizer.fit(obs=torch.randn(50, 4, generator=g) * 2, action=torch.randn(50, 2, generator=g) + 1)
    return policy


def hand_written(policy, obs, num_steps, generator):  # the loop a learner would write
    B = obs.shape[0]
    x = torch.randn(B, policy.config.horizon, policy.config.action_dim, generator=generator)
    cond = policy.features(obs)
    w = policy.weights(obs)
    ts = policy.schedule.timesteps(num_steps)
    for i, t in enumerate(ts):
        eps_i = policy.component_eps(x, t, cond)
        eps = sum(w[:, k].view(B, 1, 1) * eps_i[k] for k in range(policy.num_components))
        x = policy.schedule.ddim_step(eps, t, x, ts[i + 1] if i + 1 < len(ts) else -1)
    return policy.absolute(obs, policy.normalizer.unnormalize(x, "action"))


def test_forgetting_relative_actions_gets_its_hint():
    def no_absolute(policy, obs, num_steps, generator):  # unnormalized, but still relative to the current pose
        return ex._variant(policy, obs, num_steps, generator, absolute=False)
    with pytest.raises(ExerciseError, match="relative to the current pose"):
        ex.check_sample_ddim.strict_check(no_absolute)


def test_accepts_the_reference_and_a_hand_written_loop():
    torch.set_num_threads(1)
    assert ex.check_sample_ddim.strict_check(solutions_multitask.fdp_sample_ddim)
    assert ex.check_sample_ddim.strict_check(hand_written, policy=small_fdp())


def test_calling_the_function_it_is_compared_with_is_refused():
    for call in (lambda p, o, n, g: p.sample(o, sampler="ddim", num_steps=n, generator=g),
                 lambda p, o, n, g: p.predict_action(o, sampler="ddim", num_steps=n, generator=g)):
        with pytest.raises(ExerciseError, match=r"calls fdp_lite\.policies\.base\.Policy\.\w+, the function it is "
                                                r"compared with"):
            ex.check_sample_ddim.strict_check(call)


def test_reference_equals_policy_sample():
    policy = small_fdp(1)
    obs = torch.randn(5, 2, 4)
    want = policy.sample(obs, sampler="ddim", num_steps=7, generator=torch.Generator().manual_seed(3))
    got = solutions_multitask.fdp_sample_ddim(policy, obs, 7, torch.Generator().manual_seed(3))
    assert torch.allclose(got, want, atol=1e-6)


@pytest.mark.parametrize("kwargs, hint", [
    (dict(unnormalize=False), "normalized"),
    (dict(compose="sum"), "plain sum"),
    (dict(compose="mean"), "average"),
    (dict(prev_last=0), "prev_t = -1"),
    (dict(step="ddpm"), "DDPM step"),
])
def test_rejects_wrong_answers_with_a_hint(kwargs, hint):
    with pytest.raises(ExerciseError, match=hint):
        ex.check_sample_ddim.strict_check(lambda p, o, n, g: ex._variant(p, o, n, g, **kwargs))


def test_rejects_a_wrong_shape_and_reports_a_crash():
    with pytest.raises(ExerciseError, match="shape"):
        ex.check_sample_ddim.strict_check(lambda p, o, n, g: solutions_multitask.fdp_sample_ddim(p, o, n, g)[:, :1])
    with pytest.raises(ExerciseError, match="raised ZeroDivisionError"):
        ex.check_sample_ddim.strict_check(lambda p, o, n, g: 1 / 0)


def test_fresh_noise_is_rejected():  # x_T not drawn from the given generator
    with pytest.raises(ExerciseError, match="draw x_T"):
        fresh = lambda p, o, n, g: solutions_multitask.fdp_sample_ddim(p, o, n, torch.Generator().manual_seed(12345))
        ex.check_sample_ddim.strict_check(fresh)


def test_rejects_a_non_fdp_policy():
    with pytest.raises(ValueError, match="FactorizedDiffusionPolicy"):
        ex.check_sample_ddim.strict_check(solutions_multitask.fdp_sample_ddim, policy=object())
