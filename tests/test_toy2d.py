"""fdp_lite.toy2d: exact densities, grid products, metrics, correctors; and the 01/02 exercise checks."""

import pytest
import torch

from fdp_lite import toy2d as T
from fdp_lite.diffusion import NoiseSchedule
from fdp_lite.exercises import ExerciseError
from fdp_lite.exercises import ddpm as ex_ddpm
from fdp_lite.exercises import poe as ex_poe


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


# -- metrics -----------------------------------------------------------------------------------
def test_energy_distance_same_vs_shifted():
    ring = T.ring_of_gaussians()
    x, y = ring.sample(1500, gen(1)), ring.sample(1500, gen(2))
    same = T.energy_distance(x, y)
    shifted = T.energy_distance(x, y + torch.tensor([0.1, 0.0]))
    assert abs(same) < 2e-3
    assert shifted > 10 * max(abs(same), 1e-4) and shifted > 5e-3
    assert T.energy_distance(x, y) == same  # deterministic
    assert T.energy_distance(x, x, unbiased=False) == pytest.approx(0.0, abs=1e-12)
    assert T.energy_distance(x, y, unbiased=False) > 0


def test_mmd_same_vs_shifted():
    g = T.isotropic_gaussian((0, 0), 0.3)
    x, y = g.sample(800, gen(1)), g.sample(800, gen(2))
    same, shifted = T.mmd(x, y), T.mmd(x, y + 0.2)
    assert abs(same) < 5e-3 and shifted > 20 * max(abs(same), 1e-4)


@pytest.mark.parametrize("fn", [T.energy_distance, T.mmd])
def test_metric_bad_shape_names_argument(fn):
    x = torch.randn(10, 2)
    with pytest.raises(ValueError, match=r"x: got shape \(10, 3\), expected \(N, 2\)"):
        fn(torch.randn(10, 3), x)
    with pytest.raises(ValueError, match=r"y: got shape \(10,\), expected \(N, 2\)"):
        fn(x, torch.randn(10))
    with pytest.raises(ValueError, match=r"y: got list"):
        fn(x, [[0.0, 0.0]])


# -- exact densities ---------------------------------------------------------------------------
def test_densities_normalized_on_grid():
    for dist in (T.ring_of_gaussians(), T.Bar(), T.diagonal_gaussian((0.1, -0.2), (0.2, 0.1))):
        grid = T.product_on_grid([dist], lim=1.5, n=500)
        assert abs(grid.log_z) < 1e-3, dist  # ∫ p = 1 already


def test_bar_sampler_matches_its_density():
    bar = T.Bar()
    x = bar.sample(4000, gen(3))
    exact = T.sample_grid(T.product_on_grid([bar], lim=1.2, n=300), 4000, gen(4))
    assert abs(T.energy_distance(x, exact)) < 3e-3
    assert torch.allclose(x.var(0), bar.cov().diagonal(), rtol=0.08)


def test_product_on_grid_two_gaussians_matches_closed_form():
    a = T.Gaussian((0.3, -0.1), cov=[[0.04, 0.01], [0.01, 0.02]])
    b = T.Gaussian((-0.2, 0.2), std=(0.15, 0.3))
    for w in ([1.0, 1.0], [0.5, 2.0]):
        exact = T.product_of_gaussians([a, b], w)
        grid = T.product_on_grid([a, b], lim=1.0, n=400, weights=w)
        assert torch.allclose(grid.mean(), exact.means[0], atol=1e-4)
        assert torch.allclose(grid.cov(), exact.covs[0], atol=1e-4)
        s = T.sample_grid(grid, 20000, gen(5))
        assert torch.allclose(s.mean(0), exact.means[0], atol=5e-3)


def test_diffuse_grid_matches_exact_diffused_mixture():
    mix = T.GaussianMixture([[0.1, 0.2], [-0.3, 0.1]], stds=[0.05, 0.1], weights=[0.3, 0.7])
    grid = T.product_on_grid([mix], lim=1.5, n=300)
    for ab in (0.99, 0.5, 0.01):
        a = T.diffuse_grid(grid, ab, lim=3.0, n=200)
        b = T.product_on_grid([mix.diffused(ab)], lim=3.0, n=200)
        assert T.total_variation(a, b) < 1e-3, ab
    assert T.total_variation(grid, T.product_on_grid([T.Bar()], lim=1.5, n=300)) > 0.5
    with pytest.raises(ValueError, match="expected the grid of a"):
        T.total_variation(grid, T.product_on_grid([mix], lim=1.0, n=300))


def test_diffused_mixture_score_matches_autograd():
    ring = T.ring_of_gaussians()
    sched = NoiseSchedule()
    x = 0.7 * torch.randn(64, 2, generator=gen(6))
    for t in (0, 10, 50, 99):
        q = ring.diffused_at(t, sched)
        analytic = q.score(x)
        auto = T.Distribution2D.score(q, x)  # the base class: autograd of log_prob
        assert torch.allclose(analytic, auto, rtol=1e-3, atol=1e-3 * float(auto.abs().max())), t


def test_diffused_is_the_forward_kernel():
    """q_t from `diffused` equals the law of √ᾱ x0 + √(1-ᾱ) ε, for a mixture and for the bar."""
    sched = NoiseSchedule()
    t = 30
    for dist in (T.ring_of_gaussians(), T.Bar()):
        x0 = dist.sample(3000, gen(7))
        xt = sched.q_sample(x0, torch.full((3000,), t), torch.randn(3000, 2, generator=gen(8)))
        direct = dist.diffused_at(t, sched).sample(3000, gen(9))
        assert abs(T.energy_distance(xt, direct)) < 3e-3, dist


def test_log_prob_bad_input():
    with pytest.raises(ValueError, match=r"x: got shape \(5, 3\), expected \(N, 2\)"):
        T.Bar().log_prob(torch.zeros(5, 3))
    with pytest.raises(ValueError, match="weights: got 1 weights, expected 2"):
        T.product_on_grid([T.Bar(), T.ring_of_gaussians()], weights=[1.0])


# -- Langevin correctors ------------------------------------------------------------------------
def test_ula_recovers_gaussian():
    sched = NoiseSchedule()
    target = T.Gaussian((0.3, -0.2), std=(0.2, 0.1))
    t = 0
    q = target.diffused_at(t, sched)
    eps_fn = target.eps_fn(sched)
    x = torch.randn(4000, 2, generator=gen(10))
    g = gen(11)
    for _ in range(600):
        x = T.ula_step(x, eps_fn, t, sched, 1e-3, g)
    assert torch.allclose(x.mean(0), q.means[0], atol=0.01)
    assert torch.allclose(x.std(0), q.covs[0].diagonal().sqrt(), rtol=0.05)


def test_mala_accepts_and_recovers_gaussian():
    sched = NoiseSchedule()
    target = T.Gaussian((0.0, 0.5), std=0.1)
    energy = target.energy_fn(sched)
    x = torch.randn(2000, 2, generator=gen(12))
    g, rates = gen(13), []
    for _ in range(300):
        x, acc = T.mala_step(x, energy, 0, 5e-3, g)
        rates.append(float(acc.float().mean()))
    q = target.diffused_at(0, sched)
    assert 0.5 < sum(rates[-50:]) / 50 <= 1.0
    assert torch.allclose(x.mean(0), q.means[0], atol=0.01)
    assert torch.allclose(x.std(0), q.covs[0].diagonal().sqrt(), rtol=0.06)


def test_sample_with_corrector_k0_equals_schedule_sample():
    sched = NoiseSchedule()
    eps_fn = T.ring_of_gaussians().eps_fn(sched)
    a = T.sample_with_corrector(eps_fn, sched, 50, num_steps=10, generator=gen(14))
    g = gen(14)
    b = sched.sample(eps_fn, torch.randn(50, 2, generator=g), "ddpm", 10, generator=g)
    assert torch.equal(a, b)


def test_corrector_reduces_composition_bias():
    """Ring × bar with exact expert scores: ULA at each level moves samples closer to the exact product."""
    sched = NoiseSchedule()
    ring, bar = T.ring_of_gaussians(), T.Bar()
    eps = T.composed_eps([ring.eps_fn(sched), bar.eps_fn(sched)])
    exact = T.sample_grid(T.product_on_grid([ring, bar], lim=1.2, n=400), 1000, gen(15))
    plain = T.sample_with_corrector(eps, sched, 1000, num_steps=20, generator=gen(16))
    fixed = T.sample_with_corrector(eps, sched, 1000, num_steps=20, corrector_steps=5,
                                    step_size=T.sigma2_steps(sched, 1.0), generator=gen(16))
    assert T.energy_distance(fixed, exact) < 0.7 * T.energy_distance(plain, exact)


def test_corrector_bad_input():
    sched = NoiseSchedule()
    eps = T.ring_of_gaussians().eps_fn(sched)
    with pytest.raises(ValueError, match="energy_fn: got None"):
        T.sample_with_corrector(eps, sched, 10, corrector="mala", corrector_steps=1)
    with pytest.raises(ValueError, match="corrector: got 'hmc'"):
        T.sample_with_corrector(eps, sched, 10, corrector="hmc")
    with pytest.raises(ValueError, match="step_size: got -0.1"):
        T.ula_step(torch.zeros(3, 2), eps, 5, sched, -0.1)


# -- exercise checks -----------------------------------------------------------------------------
def test_ddpm_checks_accept_reference_and_reject_wrong(capsys):
    assert ex_ddpm.check_q_sample(ex_ddpm.reference_q_sample)
    assert ex_ddpm.check_ddpm_step(ex_ddpm.reference_ddpm_step)

    def no_sqrt(x0, t, noise, ab):
        a = ab[t].view(-1, *([1] * (x0.dim() - 1)))
        return a * x0 + (1 - a) * noise

    with pytest.raises(ExerciseError, match="square roots"):
        ex_ddpm.check_q_sample(no_sqrt)

    def mean_only(eps, t, x_t, ab, noise):
        return ex_ddpm.reference_ddpm_step(eps, t, x_t, ab, torch.zeros_like(noise))

    with pytest.raises(ExerciseError, match="add σ_t"):
        ex_ddpm.check_ddpm_step(mean_only)
    with pytest.raises(ExerciseError, match="raised"):
        ex_ddpm.check_ddpm_step(lambda *a: 1 / 0)


def test_poe_checks_accept_reference_and_reject_wrong():
    assert ex_poe.check_product_of_gaussians(ex_poe.reference_product_of_gaussians)
    assert ex_poe.check_composed_eps(T.composed_eps)

    with pytest.raises(ExerciseError, match="precisions"):
        ex_poe.check_product_of_gaussians(lambda m1, c1, m2, c2, w1, w2: ((m1 + m2) / 2, c1 + c2))

    def unweighted(m1, c1, m2, c2, w1, w2):
        return ex_poe.reference_product_of_gaussians(m1, c1, m2, c2)

    with pytest.raises(ExerciseError, match="weights"):
        ex_poe.check_product_of_gaussians(unweighted)

    def normalized(fns, ws):
        return lambda x, t: sum(w * f(x, t) for w, f in zip(ws, fns)) / sum(ws)

    with pytest.raises(ExerciseError, match="do not normalize"):
        ex_poe.check_composed_eps(normalized)


# -- glue to the policies ----------------------------------------------------------------------
def test_policy_glue_shapes():
    from fdp_lite.policies import PolicyConfig, make_policy

    pol = make_policy("dp", PolicyConfig(obs_dim=0, action_dim=2, n_obs_steps=1, horizon=1, n_action_steps=1, width=32, depth=1))
    batch = T.points_batch_fn(T.Bar().sample(100, gen(0)), 16)(gen(1))
    assert batch["obs"].shape == (16, 1, 0) and batch["action"].shape == (16, 1, 2)
    assert torch.isfinite(pol.compute_loss(batch))
    eps = T.policy_eps_fn(pol)(torch.zeros(7, 2), 3)
    assert eps.shape == (7, 2)
    with pytest.raises(ValueError, match="expected an unconditional 2D policy"):
        T.policy_eps_fn(make_policy("dp", PolicyConfig(obs_dim=3, action_dim=2, n_obs_steps=1, horizon=1, n_action_steps=1, width=32, depth=1)))
