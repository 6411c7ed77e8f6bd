"""FDP: K diffusion components composed by an observation-conditioned router.

ε(x, o, t) = Σ_i w_i(o) ε_i(x, o, t) — the score of Π p_i(a|o)^{w_i(o)}. The K components are
one K-member network, evaluated in a single batched call.

Composition is always in ε space: with "sample" prediction each component's clean-chunk estimate
x0_i is first turned into the ε_i it implies at that step, then Σ_i w_i ε_i is taken. That is exact
for every weight mode; when the weights sum to 1 it equals composing the x0_i (Σ_i w_i x0_i).
"""
import torch
import torch.nn.functional as F
from torch import nn

from ..policies.config import ROUTER_MODES
from .base import Policy

SUMS_TO_ONE = ("softmax", "uniform")  # router modes whose weights sum to 1


class Router(nn.Module):
    """Linear(in → hidden) → Mish → Linear(hidden → K); logits / (softplus(θ_τ) + 0.01), θ_τ learned, if so set.

    Modes: 'softmax' (weights ≥ 0, sum 1), 'raw' (the logits), 'affine' (logits − mean + 1/K), and
    'uniform' (w_i = 1/K whatever the observation, no network: the control that asks whether the
    router does anything; FDP is then an ensemble of K denoisers averaged).
    A boolean `mask` (K,) switches components off: logit −inf under softmax and uniform (the weight
    shared among the others), weight 0 otherwise.
    """

    def __init__(self, in_dim, num_components, hidden=256, mode="softmax", learn_temperature=True):
        super().__init__()
        if mode not in ROUTER_MODES:
            raise ValueError(f"mode: got {mode!r}, expected one of {ROUTER_MODES}")
        if not isinstance(num_components, int) or num_components < 1:
            raise ValueError(f"num_components: got {num_components!r}, expected an integer K >= 1")
        self.mode, self.num_components = mode, num_components
        if mode == "uniform":
            self.net, self.temperature = None, None
            return
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.Mish(), nn.Linear(hidden, num_components))
        self.temperature = nn.Parameter(torch.zeros(())) if learn_temperature else None

    def divisor(self):
        """What the logits are divided by: softplus(θ_τ) + 0.01 with a learned temperature θ_τ, else 1."""
        return F.softplus(self.temperature) + 0.01 if self.temperature is not None else 1.0

    def logits(self, features):
        if self.net is None:  # uniform
            return features.new_zeros(features.shape[0], self.num_components)
        return self.net(features) / self.divisor()

    def forward(self, features, mask=None):
        z = self.logits(features)
        k = self.num_components
        if mask is not None:
            mask = torch.as_tensor(mask, dtype=torch.bool, device=z.device)
            if mask.shape != (k,) or not mask.any():
                raise ValueError(f"mask: got {tuple(mask.tolist())}, expected K={k} booleans with at least one True")
        if self.mode in SUMS_TO_ONE:
            return torch.softmax(z if mask is None else z.masked_fill(~mask, float("-inf")), dim=-1)
        w = z if self.mode == "raw" else z - z.mean(-1, keepdim=True) + 1.0 / k
        return w if mask is None else w * mask


class GatedRouter(nn.Module):
    """The router of an FDP adapted with a gate (fdp_lite.adapt.upcycle(gated=True)): weights
    ((1 − g(o)) · w_old(o), g(o) · w_new(o)) for the old components and the added ones, where `old` is
    the pretrained router (kept frozen), g(o) = sigmoid(gate(o)) a small MLP of its own, and w_new = 1
    for one added component, or, when every old component was copied (`added` of them), the weights of
    `new`, a router of their own. Wherever g(o) = 0 the policy is exactly the pretrained one. Weights
    sum to 1 (the routers are softmax)."""

    mode = "softmax"

    def __init__(self, in_dim, num_components, hidden=256, learn_temperature=True, added=1):
        super().__init__()
        self.num_components = num_components
        self.old = Router(in_dim, num_components - added, hidden, "softmax", learn_temperature)
        self.gate = nn.Sequential(nn.Linear(in_dim, hidden), nn.Mish(), nn.Linear(hidden, 1))
        self.new = Router(in_dim, added, hidden, "softmax", learn_temperature) if added > 1 else None

    def gate_probability(self, features):
        """g(o): (B,), the added component's share."""
        return torch.sigmoid(self.gate(features)).squeeze(-1)

    def forward(self, features, mask=None):
        g = self.gate_probability(features)[:, None]
        w = torch.cat([(1 - g) * self.old(features), g if self.new is None else g * self.new(features)], -1)
        if mask is None:
            return w
        mask = torch.as_tensor(mask, dtype=torch.bool, device=w.device)
        if mask.shape != (self.num_components,) or not mask.any():
            raise ValueError(f"mask: got {tuple(mask.tolist())}, expected K={self.num_components} booleans with at "
                             f"least one True")
        w = w * mask
        return w / w.sum(-1, keepdim=True).clamp_min(1e-12)


class FactorizedDiffusionPolicy(Policy):
    kind = "fdp"

    def __init__(self, config):
        super().__init__(config)
        c = config
        self.components = self.make_denoiser(members=c.num_components - c.added_components)
        # components added by upcycling are a network of their own, so the original ones can stay frozen
        self.added = self.make_denoiser(members=c.added_components, width=c.added_width) if c.added_components \
            else None
        if c.gated:
            self.router = GatedRouter(self.cond_dim, c.num_components, c.router_hidden, c.learn_temperature,
                                      c.added_components)
        else:
            self.router = Router(self.cond_dim, c.num_components, c.router_hidden, c.router_mode, c.learn_temperature)

    @property
    def num_components(self):
        return self.components.members + (self.added.members if self.added is not None else 0)

    def weights(self, obs, mask=None, image=None):
        """Router weights (B, K) for raw observations (B, To, Do) (and images, if the policy uses them)."""
        return self.router(self.features(self.check_obs(obs), image), mask)

    def component_outputs(self, x, t, cond):
        """Every component's output (ε or x0, as config.prediction says): (K, B, H, Da), one batched
        call (two when components were added by upcycling: the original ones, then the added ones)."""
        out = self.run_denoiser(self.components, x, t, cond)
        if self.added is None:
            return out
        return torch.cat([out, self.run_denoiser(self.added, x, t, cond)])

    def component_eps(self, x, t, cond):
        """ε of every component: (K, B, H, Da), in one batched call (from x0_i for "sample" prediction)."""
        out = self.component_outputs(x, t, cond)
        return out if self.config.prediction == "epsilon" else self.schedule.eps_from_x0(x, out, t)

    def _weights(self, cond, mask, component, weights):
        if component is not None:
            if not 0 <= component < self.num_components:
                raise ValueError(f"component: got {component}, expected an index in [0, {self.num_components})")
            return None
        w = self.router(cond.detach(), mask) if weights is None else torch.as_tensor(weights, device=cond.device)
        if w.shape != (cond.shape[0], self.num_components):
            raise ValueError(f"weights: got shape {tuple(w.shape)}, "
                             f"expected (B={cond.shape[0]}, K={self.num_components})")
        return w

    def eps_fn(self, cond, mask=None, component=None, weights=None):
        """The composed ε = Σ_i w_i ε_i; weights are computed once per chunk (the router sees
        detached features).

        component=i: that component alone (weight 1); mask: a subset of components;
        weights: explicit (B, K) weights instead of the router's.
        """
        w = self._weights(cond, mask, component, weights)
        if w is None:
            return lambda x, t: self.component_eps(x, t, cond)[component]
        return lambda x, t: compose(w, self.component_eps(x, t, cond))

    def output_fn(self, cond, mask=None, component=None, weights=None):
        """The composed prediction in the config's space: Σ_i w_i ε_i, or the x0 that this ε
        implies, Σ_i w_i x0_i + (1 − Σ_i w_i) x_t / √ᾱ_t (the second term vanishes when the
        weights sum to 1). The training loss uses it."""
        w = self._weights(cond, mask, component, weights)
        if w is None:
            return lambda x, t: self.component_outputs(x, t, cond)[component]

        def composed(x, t):
            y = compose(w, self.component_outputs(x, t, cond))
            # the router's weights sum to 1: skip the (1 − Σ w) term, which would only add rounding error
            if self.config.prediction == "sample" and not (weights is None and self.router.mode in SUMS_TO_ONE):
                rest = (1 - w.sum(-1)).view(-1, *([1] * (x.dim() - 1)))
                y = y + rest * x / self.schedule.alpha_bar_like(t, x).sqrt()
            return y
        return composed


def compose(weights, outputs):
    """Σ_i w_i out_i per sample: weights (B, K), outputs (K, B, ...) → (B, ...)."""
    return (weights.T.reshape(*weights.T.shape, *[1] * (outputs.dim() - 2)) * outputs).sum(0)
