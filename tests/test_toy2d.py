"""fdp_lite.toy2d: exact densities, grid products, metrics, correctors; and the 01/02 exercise checks."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from fdp_lite import toy2d as T
from fdp_lite.diffusion import NoiseSchedule
from fdp_lite.exercises import ExerciseError
from fdp_lite.exercises import ddpm as ex_ddpm
from fdp_lite.exercises import poe as ex_poe
from fdp_lite.exercises.solutions import ddpm as solutions_ddpm
from fdp_lite.exercises.solutions import poe as solutions_poe
from fdp_lite.toy2d import distributions, grid, mcmc, metrics

REPO = Path(__file__).resolve().parent.parent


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
    with pytest.raises(ValueError, match=r"covs, stds: got neither, expected exactly one"):
        T.GaussianMixture([[0.0, 0.0]])
    with pytest.raises(ValueError, match=r"covs, stds: got both"):
        T.GaussianMixture([[0.0, 0.0]], covs=torch.eye(2)[None], stds=[0.1])
    with pytest.raises(ValueError, match=r"log_probs: got an empty list, expected a non-empty list of callables"):
        T.product_on_grid([])
    with pytest.raises(ValueError, match=r"log_probs: got a list holding int, expected"):
        T.product_on_grid([T.Bar(), 3])
    with pytest.raises(ValueError, match=r"log_probs: got a product that is zero"):
        T.product_on_grid([lambda x: torch.full((x.shape[0],), -float("inf"))])
    with pytest.raises(ValueError, match=r"lim: got the window \(2.0, 3.0, 2.0, 3.0\), which holds none"):
        T.diffuse_grid(T.product_on_grid([T.Gaussian((0.0, 0.0), std=0.01)], lim=0.1, n=20), 1.0, lim=(2, 3, 2, 3))
    with pytest.raises(ValueError, match=r"eps_fns: got a list holding str, expected a non-empty list"):
        T.composed_eps([T.Bar().eps_fn(NoiseSchedule()), "eps"])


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


def test_sample_with_corrector_runs_its_langevin_steps_inside_schedule_sample():
    """K > 0: the same draws as schedule.sample with K ULA steps as its corrector (x_T drawn first)."""
    sched = NoiseSchedule()
    eps_fn = T.composed_eps([T.ring_of_gaussians().eps_fn(sched), T.Bar().eps_fn(sched)])
    eta = T.sigma2_steps(sched, 0.5)
    a = T.sample_with_corrector(eps_fn, sched, 40, sampler="ddim", num_steps=10, corrector_steps=2, step_size=eta,
                                generator=gen(17))
    g = gen(17)

    def corrector(x, t):
        for _ in range(2):
            x = T.ula_step(x, eps_fn, t, sched, eta, g)
        return x

    b = sched.sample(eps_fn, torch.randn(40, 2, generator=g), "ddim", 10, generator=g, corrector=corrector)
    assert torch.equal(a, b)


def test_sample_with_corrector_info_and_progress(capsys):
    sched = NoiseSchedule()
    ring = T.ring_of_gaussians()
    energy = ring.energy_fn(sched)
    x, info = T.sample_with_corrector(ring.eps_fn(sched), sched, 30, num_steps=5, corrector_steps=2, corrector="mala",
                                      energy_fn=energy, step_size=T.sigma2_steps(sched, 0.1), generator=gen(18),
                                      progress=True, return_info=True)
    assert x.shape == (30, 2) and 0 < info["accept_rate"] <= 1
    assert "ddpm+2xmala" in capsys.readouterr().err  # tqdm's bar, on stderr
    _, info = T.sample_with_corrector(ring.eps_fn(sched), sched, 30, num_steps=5, corrector_steps=1, generator=gen(18),
                                      return_info=True)
    assert info == {"accept_rate": None}  # ULA proposes nothing to accept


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
    for bad in (-1, 1.5, "2", True):
        with pytest.raises(ValueError, match=f"corrector_steps: got {bad!r}, expected an integer >= 0"):
            T.sample_with_corrector(eps, sched, 10, corrector="mala", corrector_steps=bad)
    with pytest.raises(ValueError, match="sampler: got 'euler'"):
        T.sample_with_corrector(eps, sched, 10, sampler="euler")
    with pytest.raises(ValueError, match="schedule: got int"):
        T.sample_with_corrector(eps, 100, 10)
    with pytest.raises(ValueError, match="n: got 0, expected an integer >= 1"):
        T.sample_with_corrector(eps, sched, 0)
    with pytest.raises(ValueError, match=r"num_steps: got 101, expected an integer in \[1, 100\]"):
        T.sample_with_corrector(eps, sched, 10, num_steps=101)
    with pytest.raises(ValueError, match="step_size: got -0.1"):
        T.ula_step(torch.zeros(3, 2), eps, 5, sched, -0.1)


# -- exercise checks -----------------------------------------------------------------------------
def test_ddpm_checks_accept_reference_and_reject_wrong(capsys):
    assert ex_ddpm.check_q_sample.strict_check(solutions_ddpm.q_sample)
    assert ex_ddpm.check_ddpm_step.strict_check(solutions_ddpm.ddpm_step)

    def no_sqrt(x0, t, noise, ab):
        a = ab[t].view(-1, *([1] * (x0.dim() - 1)))
        return a * x0 + (1 - a) * noise

    with pytest.raises(ExerciseError, match="square roots"):
        ex_ddpm.check_q_sample.strict_check(no_sqrt)

    def mean_only(eps, t, x_t, ab, noise):
        return solutions_ddpm.ddpm_step(eps, t, x_t, ab, torch.zeros_like(noise))

    with pytest.raises(ExerciseError, match="add σ_t"):
        ex_ddpm.check_ddpm_step.strict_check(mean_only)
    with pytest.raises(ExerciseError, match="raised"):
        ex_ddpm.check_ddpm_step.strict_check(lambda *a: 1 / 0)


def test_poe_checks_accept_reference_and_reject_wrong():
    assert ex_poe.check_product_of_gaussians.strict_check(solutions_poe.product_of_gaussians)
    assert ex_poe.check_composed_eps.strict_check(T.composed_eps)

    with pytest.raises(ExerciseError, match="precisions"):
        ex_poe.check_product_of_gaussians.strict_check(lambda m1, c1, m2, c2, w1, w2: ((m1 + m2) / 2, c1 + c2))

    def unweighted(m1, c1, m2, c2, w1, w2):
        return solutions_poe.product_of_gaussians(m1, c1, m2, c2)

    with pytest.raises(ExerciseError, match="weights"):
        ex_poe.check_product_of_gaussians.strict_check(unweighted)

    for k, words in enumerate(("the mean's precisions are weighted too", "multiply by the new covariance",
                               "not its covariance", "you divided by the weights", "not the inverse matrix")):
        def variant(m1, c1, m2, c2, w1, w2, k=k):  # the check's own list of usual mistakes
            return ex_poe._product_variants(m1, c1, m2, c2, w1, w2)[k][0]
        with pytest.raises(ExerciseError, match=words):
            ex_poe.check_product_of_gaussians.strict_check(variant)

    def normalized(fns, ws):
        return lambda x, t: sum(w * f(x, t) for w, f in zip(ws, fns)) / sum(ws)

    with pytest.raises(ExerciseError, match="do not normalize"):
        ex_poe.check_composed_eps.strict_check(normalized)


# -- layout: one concept per module, a world that knows no learner ----------------------------------
WORLD_MODULES = ["fdp_lite/toy2d/checks.py", "fdp_lite/toy2d/distributions.py", "fdp_lite/toy2d/grid.py",
                 "fdp_lite/toy2d/metrics.py", "fdp_lite/toy2d/mcmc.py", "fdp_lite/toy2d/__init__.py",
                 "fdp_lite/tasks2d.py"]


def test_the_2d_worlds_import_no_learner():
    """toy2d and tasks2d import no policy, network or training code (fdp_lite.policy2d is the glue)."""
    code = ("import sys, fdp_lite.toy2d, fdp_lite.tasks2d; "
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('fdp_lite'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert "fdp_lite.tasks2d" in out and "fdp_lite.toy2d.mcmc" in out
    learners = [m for m in out if m.split(".")[1:2] in (["policies"], ["nets"], ["train"], ["policy2d"], ["evaluate"])]
    assert not learners, learners


@pytest.mark.parametrize("path", WORLD_MODULES + ["fdp_lite/policy2d.py", "fdp_lite/exercises/ddpm.py",
                                                  "fdp_lite/exercises/poe.py", "fdp_lite/exercises/fdp.py"])
def test_fdp_lite_imports_sit_at_the_top_of_the_file(path):
    tree = ast.parse((REPO / path).read_text())
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in top:
            own = isinstance(node, ast.ImportFrom) and (node.level > 0 or (node.module or "").startswith("fdp_lite"))
            own = own or any(a.name.startswith("fdp_lite") for a in getattr(node, "names", []))
            assert not own, f"{path}:{node.lineno}: a function-local import of fdp_lite's own modules"


def test_the_package_reexports_every_public_name():
    for module in (distributions, grid, mcmc, metrics):
        for name in module.__all__:
            assert getattr(T, name) is getattr(module, name) and name in T.__all__, name
    assert sorted(T.__all__) == sorted(n for m in (distributions, grid, mcmc, metrics) for n in m.__all__)
    for gone in ("points_batch_fn", "policy_eps_fn"):  # moved to fdp_lite.policy2d
        assert not hasattr(T, gone)
