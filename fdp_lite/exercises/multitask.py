"""Check for notebook 06 (multitask FDP on the arm tasks): Algorithm 2, FDP's sampling loop, by hand.

    check_sample_ddim(fdp_sample_ddim, policy=None)
        fdp_sample_ddim(policy, obs (B, To, Do), num_steps, generator) -> action chunks (B, H, Da)

The learner draws x_T from `generator` exactly as `Policy.sample` does
(`torch.randn((B, H, Da), generator=generator)`), computes the router weights ONCE from the
observation features, composes ε = Σ_i w_i ε_i from `policy.component_eps` at every DDIM
timestep -- by running `policy.schedule.sample(eps_fn, x_T, "ddim", num_steps)` (eta = 0), or a
hand-written loop of `policy.schedule.ddim_step` -- and finally maps the clean
sample back to data units with the policy's normalizer and to absolute actions with
`policy.absolute(obs, chunk)` (it adds back what relative action dims are relative to). The check
compares the result with
`policy.sample(obs, sampler="ddim", num_steps=..., generator=...)` for generators seeded alike, to
1e-5, on small random FDP policies (softmax, raw and affine routers; normalizers that are not the
identity) and, when given, on `policy` (e.g. the notebook's trained checkpoint).
"""
import math

import torch

from ..evaluate import wilson_interval
from ..policies import FactorizedDiffusionPolicy, PolicyConfig
from ..policies.base import Policy
from ._check import ExerciseError, exercise, expect, passed, refuse_calls
from .solutions import multitask as solutions

TOL = 1e-5


# ------------------------------------------------------------------ reference answer
# ------------------------------------------------------------------ wrong answers the hints recognise
# (a learner may write the loop by hand: these model its usual mistakes, loop ones included)
@torch.no_grad()
def _variant(policy, obs, num_steps, generator, compose="weighted", steps=None, prev_last=-1, unnormalize=True,
             step="ddim", clip_first=False, absolute=True):
    c = policy.config
    x = torch.randn((obs.shape[0], c.horizon, c.action_dim), generator=generator)
    cond = policy.features(obs)
    w = policy.router(cond)
    steps = policy.schedule.timesteps(num_steps) if steps is None else steps
    for i, t in enumerate(steps):
        prev_t = steps[i + 1] if i + 1 < len(steps) else prev_last
        e = policy.component_eps(x, t, cond)
        eps = {"weighted": lambda: torch.einsum("bk,kb...->b...", w, e), "sum": lambda: e.sum(0),
               "mean": lambda: e.mean(0), "first": lambda: e[0]}[compose]()
        if step == "ddim":
            x = policy.schedule.ddim_step(eps, t, x, prev_t)
        else:
            x = policy.schedule.ddpm_step(eps, t, x, prev_t=prev_t, noise=torch.zeros_like(x))
    x = policy.normalizer.unnormalize(x, "action") if unnormalize else x
    return policy.absolute(obs, x) if absolute and unnormalize else x


def _hint(policy, obs, num_steps, seed, got):
    n, T = num_steps, policy.schedule.num_train_steps
    guesses = [
        (dict(unnormalize=False), "your chunk is still in the policy's normalized [-1, 1] units: map it back with "
                                  "policy.normalizer.unnormalize(x, 'action')"),
        (dict(absolute=False), "your chunk is relative to the current pose (config.action_relative_to): "
                               "turn it into absolute actions with policy.absolute(obs, chunk)"),
        (dict(compose="sum"), "that is the plain sum Σ ε_i: weight each component's ε by the router's w_i"),
        (dict(compose="mean"), "that is the average of the ε_i: weight each component's ε by the router's w_i "
                               "(policy.router(cond), computed once from the observation features)"),
        (dict(compose="first"), "that is component 0 alone: compose ε = Σ_i w_i ε_i over all K components"),
        (dict(prev_last=0), "after the last timestep, step to prev_t = -1 (ᾱ = 1, the clean sample), not to 0"),
        (dict(steps=list(reversed(range(n)))), f"the DDIM timesteps are spread over all {T} training steps: "
                                               f"use policy.schedule.timesteps(num_steps), not {n - 1}..0"),
        (dict(steps=list(range(0, T, T // n))), "the timesteps go down, from noise to data: "
                                                "policy.schedule.timesteps(num_steps) is already in that order"),
        (dict(step="ddpm"), "that is a (noise-free) DDPM step; use policy.schedule.ddim_step(eps, t, x, prev_t)"),
    ]
    for kwargs, hint in guesses:
        try:
            want = _variant(policy, obs, n, torch.Generator().manual_seed(seed), **kwargs)
        except Exception:
            continue
        if want.shape == got.shape and torch.allclose(want, got, atol=1e-4, rtol=1e-4):
            return " Hint: " + hint + "."
    return (" Hint: draw x_T first, exactly as Policy.sample does: torch.randn((B, H, Da), generator=generator); "
            "then w = policy.router(policy.features(obs)) once; then per timestep ε = Σ_i w_i ε_i and "
            "x = policy.schedule.ddim_step(ε, t, x, prev_t).")


# ------------------------------------------------------------------ the check
def _random_policies(seed):
    """Small FDPs (K = 1..4, three router modes, ε and x0 prediction, absolute and relative
    actions), with seeded weights and non-identity normalizers."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for k, do, da, to, h, ta, mode, extra in [
            (4, 5, 3, 2, 8, 4, "softmax", {}), (2, 3, 2, 1, 4, 2, "raw", {}), (3, 4, 1, 2, 6, 3, "affine", {}),
            (1, 2, 2, 1, 4, 4, "softmax", {}),
            (2, 4, 3, 2, 8, 4, "softmax", dict(prediction="sample", action_relative_to=(0, 2, -1)))]:
        cfg = PolicyConfig(obs_dim=do, action_dim=da, n_obs_steps=to, horizon=h, n_action_steps=ta, width=16,
                           depth=1, step_dim=8, router_hidden=8, num_components=k, router_mode=mode, **extra)
        with torch.random.fork_rng(devices=[]):  # seeded initial weights, the caller's RNG left alone
            torch.manual_seed(seed + 17 * k + do)
            policy = FactorizedDiffusionPolicy(cfg).eval()
        policy.normalizer.fit(obs=torch.randn(64, do, generator=g) * 3 + 1,
                              action=torch.randn(64, da, generator=g) * 2 - 0.5)
        obs = torch.randn(3 + k, to, do, generator=g) * 2
        out.append((policy, obs))
    return out


@exercise('06', solutions.fdp_sample_ddim,
          "random FDPs (softmax, raw, affine routers; non-identity normalizers) and the notebook's "
          "checkpoint, at 10 and 4 DDIM steps, against policy.sample")
def check_sample_ddim(fn, policy=None, num_steps=(10, 4), seed=0, batch=4):
    """fn(policy, obs, num_steps, generator) -> (B, H, Da), compared with
    policy.sample(obs, sampler="ddim", num_steps=n, generator=Generator().manual_seed(s)) to 1e-5."""
    name = "fdp_sample_ddim"
    cases = _random_policies(seed)
    if policy is not None:
        if not isinstance(policy, FactorizedDiffusionPolicy):
            raise ValueError(f"policy: got {type(policy).__name__}, expected a FactorizedDiffusionPolicy")
        c = policy.config
        obs = policy.normalizer.unnormalize(
            torch.rand(batch, c.n_obs_steps, c.obs_dim, generator=torch.Generator().manual_seed(seed)) * 2 - 1, "obs")
        cases.append((policy.eval(), obs))
    for j, (pol, obs) in enumerate(cases):
        c = pol.config
        for n in num_steps:
            s = seed + 1000 * j + n
            want = pol.sample(obs, sampler="ddim", num_steps=n, generator=torch.Generator().manual_seed(s))
            what = (f"{'the given policy' if policy is not None and j == len(cases) - 1 else 'a random FDP'} "
                    f"(K={pol.num_components}, router {c.router_mode}, obs {tuple(obs.shape)}, {n} DDIM steps)")
            try:
                with torch.no_grad():
                    out = refuse_calls(name, lambda: fn(pol, obs.clone(), n, torch.Generator().manual_seed(s)),
                                       Policy.sample, Policy.predict_action)
            except ExerciseError:
                raise
            except Exception as exc:
                raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc} "
                                    f"for {what}") from exc
            if not torch.is_tensor(out):
                raise ExerciseError(f"exercise '{name}': your function returned {type(out).__name__}, "
                                    f"expected a torch tensor (B, H, Da)")
            got = out.detach().to(torch.float32).cpu()
            expect(got.shape == want.shape, name, f"for {what}: got shape {tuple(got.shape)}, expected "
                   f"{tuple(want.shape)} = (B, H={c.horizon}, Da={c.action_dim}): one action chunk per observation")
            expect(torch.isfinite(got).all(), name, f"for {what}: your function returned NaN or inf values")
            err = float((got - want).abs().max())
            if err > TOL * max(1.0, float(want.abs().max())):
                raise ExerciseError(f"exercise '{name}': for {what}: max error {err:.3g} vs policy.sample "
                                    f"(expected <= {TOL})." + _hint(pol, obs, n, s, got))
    return passed(f"{len(cases)} policies x {len(num_steps)} step counts agree with "
                        f"policy.sample(sampler='ddim') to {TOL}")


def _wilson_hint(fn_out, s, n, z):
    """The likeliest mistake behind a wrong interval."""
    low, high = fn_out
    if z != 1.96 and all(math.isclose(g, w, abs_tol=1e-9) for g, w in zip(fn_out, wilson_interval(s, n, 1.96))):
        return f"that is the 95% interval (z = 1.96) although z = {z} was passed: use the z argument"
    p = s / n
    wald = z * math.sqrt(p * (1 - p) / n)
    if math.isclose(low, max(0.0, p - wald), abs_tol=1e-9) and math.isclose(high, min(1.0, p + wald), abs_tol=1e-9):
        return "that is the normal (Wald) interval p ± z√(p(1-p)/n); Wilson's is centred at (p + z²/2n)/(1 + z²/n)"
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    if math.isclose(low, max(0.0, centre - half), abs_tol=1e-9):
        return "divide both the centre and the half-width by 1 + z²/n"
    if not (0 <= low <= high <= 1):
        return "an interval of a probability lies in [0, 1], low <= high"
    return "centre = (p + z²/2n)/(1 + z²/n), half-width = z√(p(1-p)/n + z²/4n²)/(1 + z²/n)"


@exercise("06", solutions.wilson_interval,
          "every (successes, n) for n = 1..30 (0 and n successes included), random larger n, z = 1.96, 1, 2.576")
def check_wilson_interval(fn):
    """Compare fn(successes, n, z) -> (low, high) with fdp_lite.evaluate.wilson_interval, to 1e-9."""
    name = "wilson_interval"
    rng = torch.Generator().manual_seed(0)
    cases = [(s, n, 1.96) for n in range(1, 31) for s in range(n + 1)]
    cases += [(int(torch.randint(0, n + 1, (1,), generator=rng)), n, z)
              for n in (50, 100, 200, 1000) for z in (1.96, 1.0, 2.576)]
    for s, n, z in cases:
        want = wilson_interval(s, n, z)
        try:
            out = fn(s, n, z)
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc} "
                                f"for {s} successes of {n}, z = {z}") from exc
        expect(isinstance(out, (tuple, list)) and len(out) == 2, name,
               f"for {s}/{n}: got {out!r}, expected a pair (low, high)")
        got = tuple(float(v) for v in out)
        if not all(math.isclose(g, w, abs_tol=1e-9) for g, w in zip(got, want)):
            raise ExerciseError(f"exercise '{name}': for {s} successes of {n} (z = {z}) got "
                                f"({got[0]:.6f}, {got[1]:.6f}), expected ({want[0]:.6f}, {want[1]:.6f}). "
                                f"Hint: {_wilson_hint(got, s, n, z)}.")
    return passed(f"{len(cases)} (successes, n, z) agree with evaluate.wilson_interval")
