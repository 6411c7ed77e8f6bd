"""Checks for notebook 03 (FDP's router on a 2D task): composing component ε with router weights,
and the affine router normalisation.

Each check runs the learner's function on random inputs and compares it with the library
(`FactorizedDiffusionPolicy.eps_fn(..., weights=W)` and `Router(mode="affine")`) to 1e-5, raising
an ExerciseError with a hint when they disagree.
"""
import torch
from torch import nn

from ..policies import FactorizedDiffusionPolicy, PolicyConfig, Router
from ._check import ExerciseError, exercise, expect, passed
from .solutions import fdp as solutions

TOL = 1e-5


# ------------------------------------------------------------------ reference answers
# ------------------------------------------------------------------ helpers
def _call(fn, name, *args):
    try:
        out = fn(*args)
    except Exception as exc:
        shapes = ", ".join(str(tuple(a.shape)) for a in args)
        raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc} "
                            f"(inputs of shapes {shapes})") from exc
    if not torch.is_tensor(out):
        raise ExerciseError(f"exercise '{name}': your function returned {type(out).__name__}, expected a torch tensor")
    return out.detach().to(torch.float32)


def _close(a, b):
    return a.shape == b.shape and bool(torch.allclose(a, b, atol=TOL, rtol=TOL))


def _diff(got, want, against):
    """How `got` differs from `want`: its shape, or its largest error."""
    if got.shape != want.shape:
        return f"got shape {tuple(got.shape)}, expected {tuple(want.shape)}"
    return f"max error {float((got - want).abs().max()):.3g} vs {against} (expected <= {TOL})"


# ------------------------------------------------------------------ exercise 1: composed ε
def _compose_cases(seed):
    """(component ε (K, B, H, Da), weights (B, K), expected (B, H, Da)) from a real FDP policy."""
    g = torch.Generator().manual_seed(seed)
    cases = []
    for k, b, h, da, mode in [(4, 6, 1, 2, "softmax"), (3, 5, 4, 2, "raw"), (1, 3, 1, 2, "softmax"),
                              (4, 4, 2, 3, "affine"), (2, 7, 3, 1, "raw")]:
        cfg = PolicyConfig(obs_dim=2, action_dim=da, n_obs_steps=1, horizon=h, n_action_steps=1, width=16,
                           depth=1, step_dim=8, router_hidden=8, num_components=k, router_mode=mode)
        with torch.random.fork_rng(devices=[]):  # seeded initial weights, the caller's RNG left alone
            torch.manual_seed(seed + k * 100 + b)
            policy = FactorizedDiffusionPolicy(cfg).eval()
        obs = torch.randn(b, 1, 2, generator=g)
        x = torch.randn(b, h, da, generator=g)
        t = torch.randint(0, cfg.num_train_steps, (b,), generator=g)
        with torch.no_grad():
            cond = policy.features(obs)
            eps = policy.component_eps(x, t, cond)  # (K, B, H, Da)
            if mode == "softmax":
                w = torch.softmax(torch.randn(b, k, generator=g), dim=-1)
            else:  # raw / affine weights can be negative and need not sum to 1
                w = torch.randn(b, k, generator=g)
            want = policy.eps_fn(cond, weights=w)(x, t)
        cases.append((eps, w, want))
    return cases


def _compose_hint(got, eps, w, want):
    k, b = w.shape[1], w.shape[0]
    if got.shape == eps.shape:
        return " Hint: you returned one ε per component; sum them over the component dimension (dim 0)."
    if got.shape != want.shape:
        return (f" Hint: component_eps is (K={k}, B={b}, ...) and weights is (B={b}, K={k}); "
                f"the result has one ε per sample: {tuple(want.shape)}.")
    wb = w.T.reshape(k, b, *([1] * (eps.dim() - 2)))
    if _close(got, eps.sum(0)):
        return " Hint: that is the plain sum Σ ε_i; multiply each component's ε by its weight first."
    if _close(got, eps.mean(0)):
        return " Hint: that is the average of the ε_i; weight each one by w_i (the weights are the router's)."
    if _close(got, (wb * eps).mean(0)):
        return " Hint: sum the weighted ε_i over components; do not average them."
    if _close(got, (torch.softmax(w, -1).T.reshape(wb.shape) * eps).sum(0)):
        return " Hint: the weights are given as they are (they may already be normalised); do not softmax them."
    if b == k and _close(got, (w.reshape(k, b, *([1] * (eps.dim() - 2))) * eps).sum(0)):
        return " Hint: weights[b, i] is component i's weight for sample b; you used weights[i, b]."
    return ""


@exercise('03', solutions.compose_eps,
          'random small FDPs (K = 1..4; softmax, raw and affine weights) against eps_fn(cond, weights=W)')
def check_compose(fn, seed=0):
    """fn(component_eps (K, B, H, Da), weights (B, K)) -> the composed ε (B, H, Da) = Σ_i w_i ε_i.

    Compared with `FactorizedDiffusionPolicy.eps_fn(cond, weights=W)` of small random policies
    (softmax, raw and affine weights; K = 1..4), to 1e-5."""
    name = "compose_eps"
    cases = _compose_cases(seed)
    for eps, w, want in cases:
        got = _call(fn, name, eps.clone(), w.clone())
        expect(torch.isfinite(got).all(), name, "your function returned NaN or inf values")
        expect(_close(got, want), name,
               f"for K={w.shape[1]}, B={w.shape[0]}, ε of shape {tuple(eps.shape[2:])}: "
               f"{_diff(got, want, 'the library composed ε')}." + _compose_hint(got, eps, w, want))
    return passed(name, f"{len(cases)} cases agree with FactorizedDiffusionPolicy.eps_fn to {TOL}")


# ------------------------------------------------------------------ exercise 2: affine router weights
def _library_affine(logits):
    """The library Router in affine mode applied to given logits (its network replaced by the identity)."""
    k = logits.shape[-1]
    router = Router(k, k, hidden=1, mode="affine", learn_temperature=False)
    router.net = nn.Identity()
    with torch.no_grad():
        return router(logits)


def _affine_hint(got, logits):
    k = logits.shape[-1]
    if got.shape != logits.shape:
        return f" Hint: one weight per component and sample: shape {tuple(logits.shape)}."
    if _close(got, torch.softmax(logits, -1)):
        return " Hint: that is softmax; the affine mode uses no exponentials, only a shift of the logits."
    if _close(got, logits - logits.mean(-1, keepdim=True)):
        return f" Hint: those weights sum to 0; add 1/K (= {1 / k:.4g}) so that they sum to 1."
    if _close(got, logits - logits.mean() + 1.0 / k):
        return " Hint: take the mean of each sample's K logits (along the last dimension), not of the whole batch."
    if _close(got, logits / logits.sum(-1, keepdim=True)):
        return " Hint: dividing by the sum breaks when logits sum to ~0; shift them instead: z − mean(z) + 1/K."
    sums = got.sum(-1)
    if not torch.allclose(sums, torch.ones_like(sums), atol=1e-4):
        return f" Hint: each row should sum to 1 (yours sum to {sums[:3].tolist()}...)."
    return ""


@exercise('03', solutions.affine_weights,
          "random logits (K = 1..6), logits summing to 0 and equal logits, against Router(mode='affine')")
def check_affine(fn, seed=0):
    """fn(logits (B, K)) -> FDP's affine weights, logits − mean + 1/K per row.

    Compared with `Router(mode="affine")` on random logits, to 1e-5."""
    name = "affine_weights"
    g = torch.Generator().manual_seed(seed)
    cases = [torch.randn(b, k, generator=g) * s for b, k, s in [(5, 4, 1.0), (3, 2, 3.0), (8, 6, 0.5), (2, 1, 1.0)]]
    cases.append(torch.tensor([[1.0, -1.0, 0.0], [2.0, 2.0, 2.0]]))  # logits summing to 0; equal logits
    for logits in cases:
        want = _library_affine(logits)
        got = _call(fn, name, logits.clone())
        expect(torch.isfinite(got).all(), name,
               f"for logits {tuple(logits.shape)} your function returned NaN or inf values."
               + _affine_hint(got.nan_to_num(), logits))
        expect(_close(got, want), name,
               f"for logits of shape {tuple(logits.shape)}: {_diff(got, want, 'Router(mode=affine)')}."
               + _affine_hint(got, logits))
    return passed(name, f"{len(cases)} cases agree with Router(mode='affine') to {TOL}")
