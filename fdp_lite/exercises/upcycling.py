"""Checks for notebooks 07 and 08: upcycling's router split, and which task a masked component hurts.

    check_upcycle_router(upcycle_router, policy=None)
        upcycle_router(weight (K, h), bias (K,), source, divisor) -> (weight (K+1, h), bias (K+1,))

The router's last layer maps hidden features to K logits, divided by `divisor` (softplus(θ_τ) +
0.01 with a learned temperature) before the softmax. Upcycling copies component `source` into a
new component K; the learner writes the new last layer so that the composed policy is unchanged:
the copy's row equals the source's, and both logits are lowered by log 2 (the bias by
divisor * log 2), so that the source and its copy share the source's old weight. The check
plugs the learner's layer into `fdp_lite.adapt.upcycle`'s policy and compares sampled chunks with
the old policy's, to 1e-5, on random FDPs and, when given, on `policy`.

    check_retention_term(retention_term, policy=None)
        retention_term(weights (B, K+1), pretrained_weights (B, K)) -> a scalar tensor

The retention term of "new_module_anchored" (fdp_lite.adapt.retention_loss): on old-task
observations, the mean cross-entropy from the pretrained router's weights to the adapted router's
weights of the K old components. The check compares it with the library's on upcycled random FDPs
whose routers were moved (and, when given, on `policy` upcycled), to 1e-5, and checks that it is
smallest where the adapted router gives the old components the pretrained weights.

    check_predict_most_hurt(predict_most_hurt)
        predict_most_hurt(weights {task: (K,) mean router weights}) -> [task per component]

The prediction rule of notebook 08: masking component i hurts most the task that leans on it
most, the task with the largest mean weight w_i.
"""
import math

import numpy as np
import torch

from ..adapt import retention_loss, upcycle
from ..policies import FactorizedDiffusionPolicy, PolicyConfig
from ._check import ExerciseError, exercise, expect, passed
from .solutions import upcycling as solutions

TOL = 1e-5


# ------------------------------------------------------------------ reference answers
# ------------------------------------------------------------------ wrong answers the hints recognise
def _router_variant(weight, bias, source, divisor, kind):
    b = bias.clone()
    if kind == "no split":
        pass
    elif kind == "copy only":
        copy = b[source:source + 1] - divisor * math.log(2)
        return torch.cat([weight, weight[source:source + 1]]), torch.cat([b, copy])
    elif kind == "no divisor":
        b[source] -= math.log(2)
    elif kind == "halved":
        w = weight.clone()
        w[source], b[source] = w[source] / 2, b[source] / 2
        return torch.cat([w, w[source:source + 1]]), torch.cat([b, b[source:source + 1]])
    return torch.cat([weight, weight[source:source + 1]]), torch.cat([b, b[source:source + 1]])


ROUTER_HINTS = {
    "no split": "the source and its copy each get the source's whole weight, so together they count twice: lower "
                "both logits by log 2 (the bias by divisor * log 2) so that they share it",
    "copy only": "you lowered only the copy's logit: the source keeps more than its share; lower both the source's "
                 "and the copy's by log 2",
    "no divisor": "the router divides its logits by `divisor` (τ = softplus(θ_τ) + 0.01) before the softmax: to "
                  "lower a logit by log 2, lower the bias by divisor * log 2",
    "halved": "halving the logits is what halves *raw* weights; under a softmax, lower both logits by log 2 instead",
}


def _random_fdps(seed):
    g = torch.Generator().manual_seed(seed)
    out = []
    for k, learn in ((2, True), (3, False), (4, True)):
        cfg = PolicyConfig(obs_dim=4, action_dim=2, n_obs_steps=2, horizon=8, n_action_steps=4, width=16, depth=1,
                           step_dim=8, router_hidden=8, num_components=k, learn_temperature=learn)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed + k)
            policy = FactorizedDiffusionPolicy(cfg).eval()
        with torch.no_grad():
            for p in policy.router.parameters():
                p.add_(torch.randn(p.shape, generator=g))
        policy.normalizer.fit(obs=torch.randn(64, 4, generator=g) * 2, action=torch.randn(64, 2, generator=g) + 1)
        out.append((policy, torch.randn(5, 2, 4, generator=g) * 2))
    return out


def _cases(seed, policy, batch):
    """The random FDPs with their observations, and `policy` (if given) with `batch` observations drawn
    inside its normalizer's range."""
    cases = _random_fdps(seed)
    if policy is not None:
        c = policy.config
        obs = policy.normalizer.unnormalize(
            torch.rand(batch, c.n_obs_steps, c.obs_dim, generator=torch.Generator().manual_seed(seed)) * 2 - 1, "obs")
        cases.append((policy.eval(), obs))
    return cases


def _with_router(policy, source, weight, bias):
    new = upcycle(policy, source)
    with torch.no_grad():
        new.router.net[2].weight.copy_(weight)
        new.router.net[2].bias.copy_(bias)
    return new


# ------------------------------------------------------------------ the checks
@exercise('07', solutions.upcycle_router,
          'random FDPs (K = 1..4, learned and fixed temperature) and the arm checkpoint: '
          'sampled chunks unchanged to 1e-5')
def check_upcycle_router(fn, policy=None, seed=0):
    """fn(weight, bias, source, divisor) -> (weight, bias) of the upcycled router's last layer; the
    upcycled policy must sample the old policy's chunks (same noise) to 1e-5."""
    name = "upcycle_router"
    cases = _cases(seed, policy, 4)
    for j, (pol, obs) in enumerate(cases):
        k = pol.num_components
        last = pol.router.net[2]
        divisor = float(torch.as_tensor(pol.router.divisor()).detach())
        for source in sorted({0, k - 1}):
            what = (f"{'the given policy' if policy is not None and j == len(cases) - 1 else 'a random FDP'} "
                    f"(K={k}, source {source}, divisor {divisor:.3f})")
            w0, b0 = last.weight.detach().clone(), last.bias.detach().clone()
            try:
                out = fn(w0.clone(), b0.clone(), source, divisor)
            except Exception as exc:
                raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc} "
                                    f"for {what}") from exc
            expect(isinstance(out, tuple) and len(out) == 2 and all(torch.is_tensor(x) for x in out), name,
                   f"for {what}: got {type(out).__name__}, expected a (weight, bias) pair of tensors")
            w, b = out
            expect(tuple(w.shape) == (k + 1, w0.shape[1]) and tuple(b.shape) == (k + 1,), name,
                   f"for {what}: got shapes {tuple(w.shape)}, {tuple(b.shape)}, expected ({k + 1}, {w0.shape[1]}) "
                   f"and ({k + 1},): one more row, for the new component K={k}")
            expect(torch.equal(w[k], w0[source]) or torch.allclose(w[k], w[source]), name,
                   f"for {what}: the new row {k} must be a copy of the source's row {source}")
            g = lambda: torch.Generator().manual_seed(seed + 31 * j + source)  # noqa: E731
            want = pol.sample(obs, generator=g())
            got = _with_router(pol, source, w, b).sample(obs, generator=g())
            err = float((got - want).abs().max())
            if err > TOL * max(1.0, float(want.abs().max())):
                hint = next((h for kind, h in ROUTER_HINTS.items()
                             if all(torch.allclose(x, y, atol=1e-6) for x, y in
                                    zip(_router_variant(w0, b0, source, divisor, kind), (w, b)))),
                            "the composed prediction must not change: Σ_i w_i ε_i before = after")
                raise ExerciseError(f"exercise '{name}': for {what}: the upcycled policy's chunks differ from the "
                                    f"old policy's by {err:.3g} (expected <= {TOL}). Hint: {hint}.")
            with torch.no_grad():  # the function is preserved; now the copy must be alive: half the source's weight
                before, after = pol.weights(obs), _with_router(pol, source, w, b).weights(obs)
            half = before[:, source] / 2
            if not (torch.allclose(after[:, source], half, atol=1e-5) and torch.allclose(after[:, k], half, atol=1e-5)):
                raise ExerciseError(
                    f"exercise '{name}': for {what}: the chunks are unchanged, but the source and its copy get "
                    f"weights {float(after[0, source]):.3g} and {float(after[0, k]):.3g} (first observation), expected "
                    f"{float(half[0]):.3g} each: the two must share the source's weight "
                    f"{float(before[0, source]):.3g}. "
                    f"Hint: a copy with (almost) no weight leaves the function alone but gets (almost) no gradient, so "
                    f"adaptation could never train it; give both logits the same value, log 2 below the source's.")
    return passed(f"{len(cases)} policies: the upcycled policy samples the old policy's chunks to {TOL}")


RETENTION_HINTS = {
    "sum": "that is the sum over the batch: take the mean over the B observations",
    "reversed": "that is the cross-entropy the other way round, -sum_k w_k log w_pre,k: the pretrained weights are "
                "the target, so they multiply the log of the adapted ones",
    "sign": "the cross-entropy is minus sum_k w_pre,k log w_k (log of a weight is negative, the term positive)",
    "renormalised": "you renormalised the K old weights to sum to 1: then moving weight to the added component "
                    "costs nothing; use the adapted weights as they are",
}


def _retention_variant(w, w_pre, kind):
    k = w_pre.shape[-1]
    if kind == "sum":
        return -(w_pre * torch.log(w[:, :k])).sum()
    if kind == "reversed":
        return -(w[:, :k] * torch.log(w_pre)).sum(-1).mean()
    if kind == "sign":
        return (w_pre * torch.log(w[:, :k])).sum(-1).mean()
    old = w[:, :k] / w[:, :k].sum(-1, keepdim=True)
    return -(w_pre * torch.log(old)).sum(-1).mean()


@exercise('07', solutions.retention_term,
          'upcycled random FDPs with moved routers (K = 2..4) and the arm checkpoint: the library\'s term to 1e-5')
def check_retention_term(fn, policy=None, seed=0):
    """fn(weights (B, K+1), pretrained_weights (B, K)) -> the retention term, against
    fdp_lite.adapt.retention_loss on upcycled policies whose routers moved."""
    name = "retention_term"
    cases = _cases(seed, policy, 6)
    g = torch.Generator().manual_seed(seed + 7)
    for j, (pol, obs) in enumerate(cases):
        k = pol.num_components
        with torch.no_grad():
            w_pre = pol.weights(obs)
            same = fn(upcycle(pol, 0).weights(obs), w_pre)  # before training: the split source's weight
            for scale in (0.5, 0.2, 0.1, 0.05, 0.02, 0.01):  # a router that moved, no weight near 0 (log 0)
                up = upcycle(pol, 0)
                for p in up.router.parameters():
                    p.add_(scale * torch.randn(p.shape, generator=g))
                w = up.weights(obs)
                if float(w[:, :k].min()) > 1e-6:
                    break
        what = f"{'the given policy' if policy is not None and j == len(cases) - 1 else 'a random FDP'} " \
               f"(K={pol.num_components} + 1 added, B={len(obs)})"
        try:
            got = fn(w.clone(), w_pre.clone())
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc} for "
                                f"{what}") from exc
        expect(torch.is_tensor(got) and got.numel() == 1, name,
               f"for {what}: got {type(got).__name__}, expected a scalar tensor (the mean over the batch)")
        want = retention_loss(w, w_pre)
        if not torch.allclose(got.reshape(()), want, atol=TOL, rtol=TOL):
            hint = next((h for kind, h in RETENTION_HINTS.items()
                         if torch.allclose(_retention_variant(w, w_pre, kind), got.reshape(()), atol=1e-6)),
                        "-(w_pre * log w[:, :K]).sum over components, then the mean over the batch")
            raise ExerciseError(f"exercise '{name}': for {what}: got {float(got):.6g}, expected {float(want):.6g}. "
                                f"Hint: {hint}.")
        expect(float(fn(torch.cat([w_pre, torch.zeros(len(w_pre), 1)], -1), w_pre)) <= float(same) + TOL, name,
               f"for {what}: the term must be smallest where the old components keep the pretrained weights")
    return passed(f"{len(cases)} policies: the library's retention term to {TOL}")


@exercise('08', solutions.predict_most_hurt,
          '6 random weight tables (K = 2..5, 2..4 tasks)')
def check_predict_most_hurt(fn, seed=0):
    """fn({task: (K,) mean weights}) -> [task per component], against the reference on random weights."""
    name = "predict_most_hurt"
    rng = np.random.default_rng(seed)
    for trial in range(6):
        k, n = int(rng.integers(2, 6)), int(rng.integers(2, 5))
        weights = {f"task{t}": rng.dirichlet(np.ones(k)) for t in range(n)}
        want = solutions.predict_most_hurt(weights)
        try:
            got = fn({t: w.copy() for t, w in weights.items()})
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': your function raised {type(exc).__name__}: {exc}") from exc
        expect(isinstance(got, (list, tuple)) and len(got) == k, name,
               f"got {got!r}, expected a list of {k} task names, one per component (K={k}, {n} tasks)")
        if list(got) != want:
            tasks = list(weights)
            w = np.stack([weights[t] for t in tasks])
            if list(got) == [tasks[j] for j in w.argmin(0)]:
                hint = "that is the task that leans on each component *least*: take the largest weight"
            elif len(got) == n and list(got) == [f"component {i}" for i in w.argmax(1)]:
                hint = "that is each task's most used component; the question is the other way round"
            else:
                hint = "for component i, compare weights[task][i] across the tasks; take the task where it is largest"
            shown = {t: np.round(v, 2).tolist() for t, v in weights.items()}
            raise ExerciseError(f"exercise '{name}': for weights {shown} got {list(got)}, expected {want}. "
                                f"Hint: {hint}.")
    return passed("6 random weight tables agree with the rule 'the task with the largest w_i'")
