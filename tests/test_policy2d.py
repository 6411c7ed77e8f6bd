"""fdp_lite.policy2d: the glue between the 2D worlds (toy2d, tasks2d) and the library's policies."""
import math

import pytest
import torch

from fdp_lite import policy2d, tasks2d, toy2d
from fdp_lite.policies import PolicyConfig, make_policy
from fdp_lite.train import fit


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def point_config(**overrides):
    base = dict(obs_dim=0, action_dim=2, n_obs_steps=1, horizon=1, n_action_steps=1, width=32, depth=1)
    return PolicyConfig(**{**base, **overrides})


# ------------------------------------------------------------------ toy2d: points as one-action chunks
def test_points_batch_fn_and_policy_eps_fn_shapes():
    pol = make_policy("dp", point_config())
    batch = policy2d.points_batch_fn(toy2d.Bar().sample(100, gen(0)), 16)(gen(1))
    assert batch["obs"].shape == (16, 1, 0) and batch["action"].shape == (16, 1, 2)
    assert torch.isfinite(pol.compute_loss(batch))
    eps = policy2d.policy_eps_fn(pol)(torch.zeros(7, 2), 3)
    assert eps.shape == (7, 2)


def test_policy_eps_fn_is_the_policys_sampler():
    """toy2d-style sampling with policy_eps_fn reproduces policy.sample draw for draw."""
    torch.manual_seed(0)
    pol = make_policy("dp", point_config())
    eps_fn = policy2d.policy_eps_fn(pol)
    g = gen(2)
    with torch.no_grad():
        a = pol.schedule.sample(eps_fn, torch.randn(20, 2, generator=g), "ddim", 10, generator=g)
        b = pol.sample(torch.zeros(20, 1, 0), sampler="ddim", num_steps=10, generator=gen(2))[:, 0]
    assert torch.allclose(a, b, atol=1e-6)


def test_glue_bad_input_is_named():
    with pytest.raises(ValueError, match="expected an unconditional 2D policy"):
        policy2d.policy_eps_fn(make_policy("dp", point_config(obs_dim=3)))
    with pytest.raises(ValueError, match="policy: got None"):
        policy2d.policy_eps_fn(object())
    with pytest.raises(ValueError, match=r"points: got shape \(5, 3\), expected \(N, 2\)"):
        policy2d.points_batch_fn(torch.zeros(5, 3), 4)
    with pytest.raises(ValueError, match=r"batch_size: got 0, expected an integer >= 1"):
        policy2d.points_batch_fn(torch.zeros(5, 2), 0)


# ------------------------------------------------------------------ tasks2d: config and sample quality
def test_task_config():
    cfg = policy2d.task_config(width=32)
    assert (cfg.obs_dim, cfg.action_dim, cfg.n_obs_steps, cfg.horizon, cfg.n_action_steps) == (1, 2, 1, 1, 1)
    assert (cfg.obs_dim, cfg.action_dim) == (tasks2d.OBS_DIM, tasks2d.ACTION_DIM)
    assert cfg.width == 32 and cfg.num_components == 4


def test_energy_scores_separate_exact_from_unimodal():
    exact = policy2d.energy_scores(lambda c, n, g: tasks2d.sample_given(c, n, g), n=256)
    gauss = policy2d.energy_scores(tasks2d.gaussian_baseline, n=256)
    assert abs(exact["mean"]) < 0.005 and len(exact["per_obs"]) == 8
    assert exact["grid"] == tasks2d.obs_grid(8)
    assert gauss["mean"] > 0.03
    assert policy2d.energy_scores(tasks2d.gaussian_baseline, n=256) == gauss  # deterministic for a seed


def test_energy_scores_bad_input_is_named():
    with pytest.raises(ValueError, match=r"grid: got an empty"):
        policy2d.energy_scores(tasks2d.gaussian_baseline, grid=[])
    with pytest.raises(ValueError, match=r"grid\[1\]: got 2.0"):
        policy2d.energy_scores(tasks2d.gaussian_baseline, grid=[0.0, 2.0])
    with pytest.raises(ValueError, match=r"n: got 1, expected at least 2"):
        policy2d.energy_scores(tasks2d.gaussian_baseline, n=1)
    with pytest.raises(ValueError, match=r"policy: got int"):
        policy2d.energy_scores(3)
    with pytest.raises(ValueError, match=r"policy: got samples of shape \(4, 3\) per observation, expected \(4, 2\)"):
        policy2d.energy_scores(lambda c, n, g: torch.zeros(n, 3), grid=[0.0], n=4)


def test_short_fdp_training_beats_untrained_and_the_gaussian():
    torch.manual_seed(0)
    policy = make_policy("fdp", policy2d.task_config())
    grid = tasks2d.obs_grid(4)
    before = policy2d.energy_scores(policy, grid=grid, n=256)["mean"]
    result = fit(policy, tasks2d.batch_fn(256), steps=400, lr=2e-3, progress=False)
    after = policy2d.energy_scores(result.ema, grid=grid, n=256)["mean"]
    gauss = policy2d.energy_scores(tasks2d.gaussian_baseline, grid=grid, n=256)["mean"]
    assert after < before / 3, (before, after)
    assert after < gauss, (after, gauss)
    # the FDP interface the notebook relies on: router weights and one component alone
    w = result.ema.weights(tasks2d.obs_tensor(grid))
    assert w.shape == (4, 4) and torch.allclose(w.sum(1), torch.ones(4), atol=1e-5)
    one = policy2d.energy_scores(result.ema, grid=grid, n=64, component=0)
    assert len(one["per_obs"]) == 4 and all(math.isfinite(v) for v in one["per_obs"])
