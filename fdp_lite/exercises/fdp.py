"""Checks for notebook 03 (FDP's router on a 2D task): composing component ε with router weights,
the affine router normalisation, the composed ε with a mask, and Algorithm 1's training loss.

Each check runs the learner's function on random inputs and small random policies and compares it
with the library (`FactorizedDiffusionPolicy.eps_fn(..., weights=W)`, `Router(mode="affine")`,
`eps_fn(cond, mask=mask)`, `compute_loss` with the same noise and steps: its value and its
gradients), raising an ExerciseError with a hint when they disagree.
"""
import torch
from torch import nn

from ..policies import FactorizedDiffusionPolicy, PolicyConfig, Router
from ._check import ExerciseError, exercise, expect, passed
from .solutions import fdp as solutions

TOL = 1e-5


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
    return passed(f"{len(cases)} cases agree with FactorizedDiffusionPolicy.eps_fn to {TOL}")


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
    return passed(f"{len(cases)} cases agree with Router(mode='affine') to {TOL}")


# ------------------------------------------------------------------ exercise 3: the composed ε with a mask
def _small_fdp(k, obs_dim=2, n_obs=1, h=1, da=2, seed=0, **overrides):
    """A small FDP (FiLM MLP, softmax router with a learned temperature, ε prediction), seeded
    weights, the caller's RNG left alone."""
    cfg = PolicyConfig(obs_dim=obs_dim, action_dim=da, n_obs_steps=n_obs, horizon=h, n_action_steps=1, width=16,
                       depth=1, step_dim=8, router_hidden=8, num_components=k, router_mode="softmax",
                       **overrides)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return FactorizedDiffusionPolicy(cfg)


def _mask_cases(seed):
    """(component ε (K, B, H, Da), logits (B, K), mask (K,), expected (B, H, Da), label) from small random FDPs:
    random masks first, then an all-True mask, single-True masks and K = 1."""
    g = torch.Generator().manual_seed(seed)
    cases = []
    for j, (k, b, h, da, how) in enumerate([(4, 6, 1, 2, "random"), (5, 5, 2, 2, "random"), (3, 4, 3, 1, "random"),
                                            (4, 3, 1, 2, "all"), (4, 6, 1, 2, "one"), (3, 5, 2, 3, "one"),
                                            (1, 4, 1, 2, "all")]):
        policy = _small_fdp(k, h=h, da=da, seed=seed + 100 * j).eval()
        with torch.no_grad():  # spread the logits, so that the weights are far from uniform
            policy.router.net[-1].weight.mul_(1.0 + 4.0 * float(torch.rand(1, generator=g)))
        if how == "all":
            mask = torch.ones(k, dtype=torch.bool)
        elif how == "one":
            mask = torch.zeros(k, dtype=torch.bool)
            mask[int(torch.randint(0, k, (1,), generator=g))] = True
        else:  # a random mask with at least one component on and one off
            mask = torch.rand(k, generator=g) < 0.5
            mask[0], mask[-1] = True, False
            mask = mask[torch.randperm(k, generator=g)]
        obs = torch.randn(b, 1, 2, generator=g)
        x = torch.randn(b, h, da, generator=g)
        t = torch.randint(0, policy.config.num_train_steps, (b,), generator=g)
        with torch.no_grad():
            cond = policy.features(obs)
            cases.append((policy.component_eps(x, t, cond), policy.router.logits(cond), mask,
                          policy.eps_fn(cond, mask=mask)(x, t), f"{how} mask {mask.int().tolist()}"))
    return cases


def _mask_hint(got, eps, logits, mask):
    """Name the likely mistake: `got` against the usual wrong masked compositions."""
    if got.shape != eps.shape[1:]:
        return (f" Hint: component_eps is (K={eps.shape[0]}, B={eps.shape[1]}, ...), logits (B, K), mask (K,); "
                f"the result is one ε per sample: {tuple(eps.shape[1:])}.")
    off = float("-inf")
    compose = lambda w: torch.einsum("bk,kb...->b...", w, eps)
    wrong = [
        (torch.softmax(logits, -1) * mask, "you zeroed the switched-off weights after the softmax, so the rest "
                                           "no longer sum to 1: set their logits to −inf *before* the softmax, "
                                           "and the others renormalise."),
        (torch.softmax(logits.masked_fill(mask, off), -1), "the mask is inverted: True means the component is "
                                                           "on (kept), False switches it off."),
        (torch.softmax(logits * mask, -1), "a logit of 0 does not switch a component off (exp(0) = 1): use −inf."),
        (torch.softmax(logits.masked_fill(~mask, off), 0), "take the softmax over the components (the last dim of "
                                                           "logits), not over the batch."),
        (logits.masked_fill(~mask, 0.0), "the weights are the softmax of the masked logits, not the logits."),
        (torch.softmax(logits, -1), "the mask was ignored: components where mask is False must get weight 0."),
    ]
    if logits.shape[0] == logits.shape[1]:
        wrong.append((torch.softmax(logits.masked_fill(~mask[:, None], off), -1),
                      "mask has one entry per component: it lines up with the last dim of logits (B, K), "
                      "not with the batch."))
    for w, hint in wrong:
        alt = compose(w)
        if alt.shape == got.shape and torch.allclose(got, alt, atol=TOL, rtol=TOL, equal_nan=True):
            return " Hint: " + hint
    return ""


@exercise('03', solutions.masked_compose,
          "random small softmax FDPs (K = 1..5), random, all-True and single-True masks, against "
          "eps_fn(cond, mask=mask)")
def check_masked_compose(fn, seed=0):
    """fn(component_eps (K, B, H, Da), logits (B, K), mask (K,) bool) -> the composed ε (B, H, Da) with
    the softmax taken over the components that are on (logit −inf where mask is False).

    Compared with `FactorizedDiffusionPolicy.eps_fn(cond, mask=mask)` (the library's
    `Router(features, mask)`) of small random policies, to 1e-5."""
    name = "masked_compose"
    cases = _mask_cases(seed)
    for eps, logits, mask, want, label in cases:
        where = f"K={eps.shape[0]}, B={eps.shape[1]}, {label}"
        try:
            out = fn(eps.clone(), logits.clone(), mask.clone())
        except Exception as exc:
            hint = ""
            if "size" in str(exc) or "shape" in str(exc):
                hint = (" Hint: mask (K,) lines up with the last dim of logits (B, K) and the first dim of "
                        "component_eps (K, B, H, Da).")
            raise ExerciseError(f"exercise '{name}': {where}: your function raised {type(exc).__name__}: {exc}."
                                + hint) from exc
        expect(torch.is_tensor(out), name, f"{where}: your function returned {type(out).__name__}, "
                                           f"expected a torch tensor")
        got = out.detach().to(torch.float32)
        if not torch.isfinite(got).all():
            hint = _mask_hint(got, eps, logits, mask) or (
                " Hint: a softmax over a row whose logits are all −inf is NaN: only the components where mask is "
                "False get −inf (is the mask inverted, or applied along the batch?).")
            raise ExerciseError(f"exercise '{name}': {where}: your function returned NaN or inf values.{hint}")
        expect(_close(got, want), name, f"{where}: {_diff(got, want, 'eps_fn(cond, mask=mask)')}."
                                        + _mask_hint(got, eps, logits, mask))
    return passed(f"{len(cases)} cases (random, all-True and single-True masks) agree with "
                        f"eps_fn(cond, mask=mask) to {TOL}")


# ------------------------------------------------------------------ exercise 4: Algorithm 1's loss
def _loss_policy(k, obs_dim, n_obs, h, da, seed, num_train_steps=100):
    """A small FDP as the notebook's (ε prediction, softmax router, absolute actions, no images), with a
    random normalizer and a small learned observation encoder in front of its features, so that
    normalising the actions and detaching the router's input both change the loss or its gradients."""
    policy = _small_fdp(k, obs_dim=obs_dim, n_obs=n_obs, h=h, da=da, seed=seed, num_train_steps=num_train_steps)
    g = torch.Generator().manual_seed(seed + 1)
    policy.normalizer.fit(obs=torch.randn(64, obs_dim, generator=g) * 2 + 1,
                          action=torch.randn(64, da, generator=g) * 1.5 - 0.5)
    d = policy.cond_dim
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed + 2)
        policy.obs_encoder = nn.Linear(d, d)
    base = policy.features

    def features(obs, image=None, image_name="image"):  # what compute_loss and the learner both call
        return policy.obs_encoder(base(obs, image, image_name))

    policy.features = features
    return policy


def _draws(policy, b, seed, edges=False):
    """The noise (B, H, Da) and steps t (B,) that compute_loss draws from Generator().manual_seed(seed), in its
    order; with `edges`, the first seed from `seed` on whose steps include 0 and T-1."""
    c, big_t = policy.config, policy.config.num_train_steps
    while True:
        g = torch.Generator().manual_seed(seed)
        noise = torch.randn((b, c.horizon, c.action_dim), generator=g)
        t = torch.randint(0, big_t, (b,), generator=g)
        if not edges or (bool((t == 0).any()) and bool((t == big_t - 1).any())):
            return noise, t, seed
        seed += 1


def _loss_variant(policy, obs, action, noise, t, normalize=True, features=True, weights="router",
                  noising="sqrt", target="noise", reduce="mean"):
    """Algorithm 1's loss with one of the usual mistakes (no gradients): which one, the arguments say."""
    with torch.no_grad():
        x0 = policy.normalizer.normalize(action, "action") if normalize else action
        cond = policy.features(obs) if features else obs.flatten(1)
        ab = policy.schedule.alphas_cumprod[t].view(-1, 1, 1)
        x_t = {"sqrt": ab.sqrt() * x0 + (1 - ab).sqrt() * noise, "no_sqrt_ab": x0 + (1 - ab).sqrt() * noise,
               "variances": ab * x0 + (1 - ab) * noise, "swapped": (1 - ab).sqrt() * x0 + ab.sqrt() * noise}[noising]
        eps = policy.component_eps(x_t, t, cond)
        k = eps.shape[0]
        w = {"router": policy.router(cond), "logits": policy.router.logits(cond),
             "ones": torch.ones(x0.shape[0], k), "uniform": torch.full((x0.shape[0], k), 1.0 / k)}[weights]
        err = (torch.einsum("bk,kb...->b...", w, eps) - (noise if target == "noise" else x0)) ** 2
        return {"mean": err.mean(), "sum": err.sum(), "per_sample": err.flatten(1).sum(1).mean()}[reduce]


_LOSS_MISTAKES = [
    (dict(weights="ones"), "that is Σ_i ε_i with no weights: compose Σ_i w_i ε_i with w = policy.router(...)."),
    (dict(weights="uniform"), "that is the plain average of the ε_i: weight each component by the router's w_i(o)."),
    (dict(weights="logits"), "policy.router.logits gives the logits; the weights are policy.router(...) "
                             "(their softmax)."),
    (dict(target="x0"), "this policy predicts the noise: compare Σ_i w_i ε_i with ε (noise), not with the clean "
                        "action."),
    (dict(noising="no_sqrt_ab"), "noise the action as a_t = √ᾱ_t a + √(1−ᾱ_t) ε: the clean action is scaled by "
                                 "√ᾱ_t."),
    (dict(noising="variances"), "a_t = √ᾱ_t a + √(1−ᾱ_t) ε takes the square roots of ᾱ_t and 1−ᾱ_t."),
    (dict(noising="swapped"), "a_t = √ᾱ_t a + √(1−ᾱ_t) ε: you swapped the two factors."),
    (dict(reduce="sum"), "average the squared error over the batch and every action entry (.mean() or "
                         "F.mse_loss), do not sum it."),
    (dict(reduce="per_sample"), "average over every action entry too, not only over the batch: .mean() of the "
                                "squared error."),
    (dict(normalize=False), "the policy learns normalised actions: x0 = policy.normalizer.normalize(action, "
                            "'action') before noising."),
    (dict(features=False), "condition on policy.features(obs) (the normalised, encoded observation), not on the "
                           "raw observation."),
]


def _loss_cases(seed):
    """(policy, obs, action, noise, t, draw seed): the notebook's shapes (To = H = 1, Do = 1, Da = 2, K = 4) and
    others, including a 5-step schedule whose steps include t = 0 and t = T-1."""
    g = torch.Generator().manual_seed(seed)
    cases = []
    for j, (k, do, n_obs, h, da, b, steps) in enumerate([(4, 1, 1, 1, 2, 32, 100), (3, 3, 2, 2, 2, 16, 100),
                                                         (1, 2, 1, 3, 1, 8, 100), (2, 1, 1, 1, 2, 24, 5)]):
        policy = _loss_policy(k, do, n_obs, h, da, seed + 10 * j, steps)
        obs = torch.randn(b, n_obs, do, generator=g) * 2 + 1
        action = torch.randn(b, h, da, generator=g) * 1.5 - 0.5
        noise, t, draw_seed = _draws(policy, b, seed + 1000 * j, edges=steps < 10)
        cases.append((policy, obs, action, noise, t, draw_seed))
    return cases


def _grads(policy):
    return {n: (p.grad.detach().clone() if p.grad is not None else torch.zeros_like(p))
            for n, p in policy.named_parameters()}


def _grad_hint(got, want):
    """Which parameters' gradients differ, and what that says."""
    def group(n):
        return n.split(".")[0]   # components, router, obs_encoder

    bad = sorted({group(n) for n in want if not torch.allclose(got[n], want[n], atol=1e-6,
                                                                rtol=1e-4)})
    zero = {grp for grp in ("components", "router", "obs_encoder")
            if all(float(got[n].abs().max()) == 0 for n in got if group(n) == grp)}
    if "router" in zero:
        return (" Hint: the router got no gradient: keep the weights in the graph (no torch.no_grad(), no "
                ".detach() on w): one backward pass trains the components and the router together.")
    if "components" in zero:
        return " Hint: the components got no gradient: do not detach their ε or compute it under torch.no_grad()."
    if bad == ["obs_encoder"] and "obs_encoder" in zero:
        return (" Hint: the observation encoder got no gradient at all: you detached the features for every use. "
                "Detach them only where the router reads them (router(cond.detach())); the components must see "
                "cond itself, so that the encoder trains through them.")
    if bad == ["obs_encoder"]:
        return (" Hint: only the observation encoder's gradient differs: the router must see cond.detach(), so "
                "that its gradient does not flow into the observation features.")
    return f" (the gradients of {', '.join(bad)} differ)" if bad else ""


@exercise('03', solutions.fdp_loss,
          "small random FDPs (K = 1..4, To, H, Da up to 3, random normalizers, steps 0 and T-1 included): value "
          "and every parameter's gradient against compute_loss with the same noise and steps")
def check_fdp_loss(fn, seed=0):
    """fn(policy, obs (B, To, Do), action (B, H, Da), noise (B, H, Da), t (B,)) -> Algorithm 1's loss (a scalar).

    For small random FDPs of the notebook's kind (ε prediction, softmax router, absolute actions,
    no images; a random normalizer and a small learned observation encoder added), the value and
    the gradient of every parameter (components, router, encoder; one backward pass) must match
    `policy.compute_loss({"obs", "action"}, generator)` whose generator draws this very noise and t."""
    name = "fdp_loss"
    cases = _loss_cases(seed)
    for policy, obs, action, noise, t, draw_seed in cases:
        c = policy.config
        where = (f"K={c.num_components}, B={obs.shape[0]}, To={c.n_obs_steps}, Do={c.obs_dim}, H={c.horizon}, "
                 f"Da={c.action_dim}, T={c.num_train_steps}")
        policy.zero_grad(set_to_none=True)
        want = policy.compute_loss({"obs": obs, "action": action}, generator=torch.Generator().manual_seed(draw_seed))
        want.backward()
        want_grads = _grads(policy)
        policy.zero_grad(set_to_none=True)
        try:
            got = fn(policy, obs.clone(), action.clone(), noise.clone(), t.clone())
        except Exception as exc:
            raise ExerciseError(f"exercise '{name}': {where}: your function raised "
                                f"{type(exc).__name__}: {exc}") from exc
        expect(torch.is_tensor(got), name, f"{where}: your function returned {type(got).__name__}, "
                                           f"expected a torch tensor (the loss)")
        expect(got.numel() == 1, name, f"{where}: expected one number (a 0-dim tensor), got shape "
                                       f"{tuple(got.shape)}. Hint: average the squared error over the batch and "
                                       f"every action entry.")
        expect(torch.isfinite(got).all(), name, f"{where}: your loss is NaN or inf")
        value, target = float(got.detach()), float(want.detach())
        if abs(value - target) > 1e-5 * max(1.0, abs(target)):
            hint = ""
            for kwargs, text in _LOSS_MISTAKES:
                alt = float(_loss_variant(policy, obs, action, noise, t, **kwargs))
                if abs(value - alt) <= 1e-5 * max(1.0, abs(alt)):
                    hint = " Hint: " + text
                    break
            raise ExerciseError(f"exercise '{name}': {where}: your loss is {value:.6g}, compute_loss gives "
                                f"{target:.6g} with the same noise and steps.{hint}")
        expect(got.requires_grad, name, f"{where}: the value is right but your loss has no gradient. Hint: do not "
                                        f"compute it under torch.no_grad() or detach it: loss.backward() trains the "
                                        f"policy.")
        got.sum().backward()
        got_grads = _grads(policy)
        policy.zero_grad(set_to_none=True)
        for n, w in want_grads.items():
            g = got_grads[n]
            if not torch.allclose(g, w, atol=1e-6, rtol=1e-4):
                raise ExerciseError(f"exercise '{name}': {where}: the value matches, but the gradient of {n} "
                                    f"differs from compute_loss's by up to {float((g - w).abs().max()):.3g}."
                                    + _grad_hint(got_grads, want_grads))
    return passed(f"{len(cases)} random FDPs: value and every parameter's gradient match compute_loss "
                        f"with the same noise and steps")
