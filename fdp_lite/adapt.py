"""Adapting a pretrained policy to new tasks: which parameters train, and upcycling.

    policy = upcycle(fdp, source=0)           # FDP with one more component, a copy of component 0
    params = trainable_parameters(policy, "new_module")   # the added component + the router

Strategies (`STRATEGIES`), as in the paper's adaptation study:
- "full": every parameter (DP, SDP, MoDE, FDP);
- "router": the routing only: FDP's router, the MoE baselines' gates (SDP, MoDE, FDP);
- "router_encoder": the routing and the observation encoder. With state observations the
  observation enters the denoisers only through the FiLM layers (every parameter under a `film`
  module: step embedding and observation features -> a block's scale and shift), so those are
  the encoder, together with the image encoder when the policy has one;
- "new_module": FDP after `upcycle`: the added component(s) and the router; the original
  components are not trained.

`upcycle` is function-preserving: the copy and its source split the source's weight in two
(softmax: both logits lowered by log 2; raw weights: both halved), so before any training the
composed prediction, and every sampled chunk, equals the old policy's.
"""
import math

import torch

from .nets import stack_members, take_member
from .policies import FactorizedDiffusionPolicy, make_policy

STRATEGIES = ("full", "router", "router_encoder", "new_module")
ROUTED = ("fdp", "sdp", "mode")  # the kinds with a router or gates


def upcycle(policy, source=0):
    """A copy of FDP `policy` with one more component, a copy of component `source`, routed so
    that the composition is unchanged; the original components are left in `policy.components`
    (config.added_components counts the added ones)."""
    if not isinstance(policy, FactorizedDiffusionPolicy):
        raise ValueError(f"policy: got a {getattr(policy, 'kind', type(policy).__name__)!r} policy, expected an "
                         f"FDP ('fdp'): only FDP has components to add to")
    k = policy.num_components
    if isinstance(source, bool) or not isinstance(source, int) or not 0 <= source < k:
        raise ValueError(f"source: got {source!r}, expected a component index in [0, {k})")
    if policy.router.mode not in ("softmax", "raw"):
        raise ValueError(f"policy: got router_mode {policy.router.mode!r}, expected 'softmax' or 'raw' "
                         f"(upcycling splits a component's weight in two)")
    c = policy.config
    new = make_policy("fdp", c.replace(num_components=k + 1, added_components=c.added_components + 1))
    state = {name: v for name, v in policy.state_dict().items() if not name.startswith(("added.", "router.net.2."))}
    singles = [take_member(policy.added, i) for i in range(policy.added.members)] if policy.added is not None else []
    copied = take_member(*_member_of(policy, source))
    state.update({f"added.{name}": v for name, v in stack_members(singles + [copied]).state_dict().items()})
    w, b = policy.router.net[2].weight.detach().clone(), policy.router.net[2].bias.detach().clone()
    if policy.router.mode == "softmax":  # z_j/T - log 2 for the source and its copy: their weights halve
        with torch.no_grad():
            b[source] -= float(policy.router.divisor()) * math.log(2)
    else:  # raw weights are the logits: halve them
        w[source], b[source] = w[source] / 2, b[source] / 2
    state["router.net.2.weight"] = torch.cat([w, w[source:source + 1]])
    state["router.net.2.bias"] = torch.cat([b, b[source:source + 1]])
    new.load_state_dict(state)
    new.extra = dict(getattr(policy, "extra", {}))
    return new.to(policy.device).eval()


def trainable_parameters(policy, strategy):
    """The parameters `strategy` trains in `policy` (a list, for fdp_lite.train.fit's `params`)."""
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy: got {strategy!r}, expected one of {', '.join(STRATEGIES)}")
    kind = policy.kind
    if strategy == "full":
        return list(policy.parameters())
    if kind not in ROUTED:
        raise ValueError(f"strategy: got {strategy!r} for a {kind!r} policy, expected 'full' (a {kind!r} policy has "
                         f"no router)")
    if strategy == "new_module":
        if kind != "fdp" or policy.added is None:
            raise ValueError(f"strategy: got 'new_module' for a {kind!r} policy with no added component, expected "
                             f"an FDP after fdp_lite.adapt.upcycle")
        return list(policy.added.parameters()) + list(policy.router.parameters())
    routing = list(policy.router.parameters()) if kind == "fdp" else list(policy.denoiser.gates.parameters())
    if strategy == "router":
        return routing
    if kind == "fdp":
        nets = [policy.components] + ([policy.added] if policy.added is not None else [])
    else:
        nets = [policy.denoiser]
    encoder = [p for net in nets for name, p in net.named_parameters() if "film" in name.split(".")]
    if getattr(policy, "image_encoder", None) is not None:
        encoder += list(policy.image_encoder.parameters())
    return routing + encoder


def _member_of(policy, i):
    """(network, member index) of FDP component i: the original components first, then the added ones."""
    n = policy.components.members
    return (policy.components, i) if i < n else (policy.added, i - n)

