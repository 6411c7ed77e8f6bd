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
- "new_module": after `upcycle`, the added component (FDP) or experts (SDP, MoDE) and the
  router or gates; the original components and experts are not trained;
- "new_module_anchored" (FDP; beyond the paper): "new_module" plus a retention term on
  observations of the old tasks (no old actions): λ · CE(w_pre(o), w(o)[:K]), the cross-entropy
  from the pretrained router's weights to the adapted router's weights of the K old components
  (`Anchored`). Trained on new-task data alone the router also moves weight to the new component on
  old-task states, and the frozen old components no longer decide there: the old skills are lost.
  The term holds the old routing where the old tasks' states are, and leaves the new tasks' free;
- "new_module_gated" (FDP; beyond the paper): the new module behind a gate instead of a longer router:
  weights ((1 − g(o)) · w_pre(o), g(o)) with the pretrained router w_pre and every old component
  frozen, and a small gate network g trained, beside the diffusion loss on the new tasks, towards 1 on
  new-task observations and 0 on old-task ones (λ · binary cross-entropy, `Gated`): wherever g = 0
  the old policy is kept exactly (fdp_lite.policies.fdp.GatedRouter);
- "new_module_paper" (SDP, MoDE, FDP): the paper's "+ New Module" as literally as its text allows.
  The text says: new components "initialized by copying weights from randomly selected existing
  modules", and "only ε_new and the new router are updated". It leaves open which router that is:
  sparse upcycling (Komatsuzaki et al., 2023) starts a new, randomly initialized router, so
  this strategy does (`fresh_router`, seeded), and copies a component drawn at random (seeded),
  where "new_module" copies the most used one and keeps the pretrained router with one more output
  (function-preserving). SDP and MoDE keep their gates, extended as by "new_module" (the paper's MoE
  baselines keep their gating networks); their copied experts are drawn at random. Everything else
  (what trains, steps, data) is "new_module"'s;
- "full_distill" (every kind; beyond the paper): "full" plus λ times the policy's own diffusion loss on
  old-task observations paired with the pretrained policy's actions there (one chunk sampled per
  observation window before training: distillation through the pretrained policy's samples, the same
  old observations as "new_module_anchored", no old actions);
- "full_replay" (every kind; the rehearsal upper bound): "full" plus λ times the diffusion loss on the
  old tasks' demonstration windows, actions included (`Rehearsed` for both).

`upcycle` of an FDP is function-preserving: the copy and its source split the source's weight in
two (softmax: both logits lowered by log 2; raw weights: both halved), so before any training the
composed prediction, and every sampled chunk, equals the old policy's. `upcycle` of an SDP or MoDE
adds two experts per MoE layer, copies of two of that layer's experts, splitting their gate
probability the same way; the gate mass of every original expert is kept, but top-k routing may
now pick a source and its copy together, so the function is only nearly preserved.
"""
import math

import torch

from .nets import stack_members, take_member
from .policies import FactorizedDiffusionPolicy, make_policy

STRATEGIES = ("full", "router", "router_encoder", "new_module", "new_module_paper", "new_module_anchored",
              "new_module_gated", "full_distill", "full_replay")
# the strategies that read old-task data, and what each reads of the old tasks
READS = {"new_module_anchored": "observations", "new_module_gated": "observations", "full_distill": "observations",
         "full_replay": "observations and actions"}
RETAINED = tuple(READS)
FDP_ONLY = ("new_module_anchored", "new_module_gated")  # retention through FDP's router
ROUTED = ("fdp", "sdp", "mode")  # the kinds with a router or gates


def upcycle(policy, source=0, gated=False, width=None, seed=0):
    """A copy of `policy` with added modules, routed so that the function is (nearly) unchanged.
    `gated` (FDP, none added yet): the added component behind a gate (GatedRouter: the pretrained
    router kept as it is, the gate starting at g = 1/2 everywhere), not a router with one more output.
    `width` (FDP, MLP components): the added component's width; another width than the policy's
    cannot be a copy, so it is drawn anew (PyTorch's initialisation under `seed`), routed as a copy
    of `source` would be: the function is no longer preserved. `source="all"` (gated only): the added
    module is a copy of every component, its share g split among them by a copy of the pretrained
    router (GatedRouter.new): the function is unchanged whatever g is.

    FDP: one more component, a copy of component `source` (an index); the original components
    stay in `policy.components` (config.added_components counts the added ones).
    SDP / MoDE: two more experts per MoE layer, copies of `source[i]` (two expert indices) in
    layer i; config.added_experts counts the added ones per layer."""
    if getattr(policy, "kind", None) in ("sdp", "mode"):
        return _upcycle_experts(policy, source)
    if not isinstance(policy, FactorizedDiffusionPolicy):
        raise ValueError(f"policy: got a {getattr(policy, 'kind', type(policy).__name__)!r} policy, expected an "
                         f"FDP, SDP or MoDE policy (one with components or experts to add to)")
    k = policy.num_components
    copy_all = gated and source == "all"
    if not copy_all and (isinstance(source, bool) or not isinstance(source, int) or not 0 <= source < k):
        raise ValueError(f"source: got {source!r}, expected a component index in [0, {k})"
                         + (", or 'all'" if gated else " ('all' needs gated=True)"))
    if policy.router.mode not in ("softmax", "raw"):
        raise ValueError(f"policy: got router_mode {policy.router.mode!r}, expected 'softmax' or 'raw' "
                         f"(upcycling splits a component's weight in two)")
    c = policy.config
    fresh = width is not None and width != c.width
    if fresh and (c.added_components or c.net != "mlp" or isinstance(width, bool) or not isinstance(width, int)
                  or width < 1 or copy_all):
        raise ValueError(f"width: got {width!r} for a {c.net!r} FDP with {c.added_components} added components, "
                         f"expected None or {c.width}, or another integer width for the first component added to "
                         f"an MLP FDP")
    if gated:
        if c.added_components or c.gated:
            raise ValueError(f"gated: got a policy with {c.added_components} added components, expected one with "
                             f"none (a gate hands its share to the added ones)")
        if policy.router.mode != "softmax":
            raise ValueError(f"policy: got router_mode {policy.router.mode!r}, expected 'softmax' (a gate shares "
                             f"out the weights of a softmax router)")
    n_added = k if copy_all else 1
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        new = make_policy("fdp", c.replace(num_components=k + n_added, added_components=c.added_components + n_added,
                                           gated=gated, added_width=width if fresh else c.added_width))
    added = new.added.state_dict() if fresh else None  # the fresh component, as drawn
    if gated:  # the pretrained router as the gate's `old` one; the gate network as made
        state = {name: v for name, v in policy.state_dict().items() if not name.startswith("router.")}
        state.update({f"router.old.{name}": v for name, v in policy.router.state_dict().items()})
        state.update({f"router.gate.{name}": v for name, v in new.router.gate.state_dict().items()})
        with torch.no_grad():
            state["router.gate.2.weight"] = torch.zeros_like(state["router.gate.2.weight"])
            state["router.gate.2.bias"] = torch.zeros_like(state["router.gate.2.bias"])
        if copy_all:  # every component copied, and the pretrained router to share g out among the copies
            state.update({f"router.new.{name}": v for name, v in policy.router.state_dict().items()})
            added = policy.components.state_dict()
        state.update({f"added.{name}": v for name, v in (added or stack_members([take_member(
            policy.components, source)]).state_dict()).items()})
        new.load_state_dict(state)
        new.extra = dict(getattr(policy, "extra", {}))
        return new.to(policy.device).eval()
    state = {name: v for name, v in policy.state_dict().items() if not name.startswith(("added.", "router.net.2."))}
    singles = [take_member(policy.added, i) for i in range(policy.added.members)] if policy.added is not None else []
    if fresh:
        state.update({f"added.{name}": v for name, v in added.items()})
    else:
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
    if strategy in ("full", "full_distill", "full_replay"):
        return list(policy.parameters())
    if kind not in ROUTED:
        raise ValueError(f"strategy: got {strategy!r} for a {kind!r} policy, expected 'full' (a {kind!r} policy has "
                         f"no router)")
    if strategy in FDP_ONLY and kind != "fdp":
        raise ValueError(f"strategy: got {strategy!r} for a {kind!r} policy, expected an FDP policy (its retention "
                         f"works through FDP's router)")
    if strategy == "new_module_gated":
        if not policy.config.gated:
            raise ValueError("strategy: got 'new_module_gated' for an FDP without a gate, expected a policy after "
                             "fdp_lite.adapt.upcycle(policy, source, gated=True)")
        new = policy.router.new
        return list(policy.added.parameters()) + list(policy.router.gate.parameters()) + (
            list(new.parameters()) if new is not None else [])
    if strategy.startswith("new_module"):
        if kind == "fdp" and policy.added is not None:
            return list(policy.added.parameters()) + list(policy.router.parameters())
        if kind != "fdp" and policy.config.added_experts:
            d = policy.denoiser
            return list(d.fc1_added.parameters()) + list(d.fc2_added.parameters()) + list(d.gates.parameters())
        raise ValueError(f"strategy: got 'new_module' for a {kind!r} policy with nothing added, expected a policy "
                         f"after fdp_lite.adapt.upcycle")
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


def check_retention(weight, name="retention"):
    """The retention term's weight λ as a float, if it is a finite number >= 0 (else a ValueError)."""
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not math.isfinite(weight) or weight < 0:
        raise ValueError(f"{name}: got {weight!r}, expected a finite number >= 0")
    return float(weight)


def retention_loss(weights, pretrained_weights):
    """λ's term of "new_module_anchored": the mean cross-entropy −Σ_k w_pre,k log w_k from the pretrained
    router's weights (B, K) to the adapted router's weights (B, K + added) restricted to the K old
    components; it is smallest when the adapted router gives the old components the pretrained weights
    and the added ones none."""
    k = pretrained_weights.shape[-1]
    return -(pretrained_weights * torch.log(weights[:, :k].clamp_min(1e-8))).sum(-1).mean()


class Anchored(torch.nn.Module):
    """What "new_module_anchored" trains: `policy`'s loss on a new-task batch, plus `weight` (λ) times
    `retention_loss` on a batch of old-task observations (drawn from `old_obs` (N, To, Do) with the
    training generator, the new batch's size), against the router weights of `pretrained` (frozen).
    `fdp_lite.train.fit` trains it; `.policy` is the adapted policy."""

    def __init__(self, policy, pretrained, old_obs, weight):
        super().__init__()
        check_retention(weight, "retention weight")
        if old_obs is None or len(old_obs) == 0:
            raise ValueError("old_obs: got none, expected observations of the pretraining tasks (the retention term "
                             "needs them)")
        self.policy, self.weight = policy, float(weight)
        self.old_obs = policy.check_obs(torch.as_tensor(old_obs, dtype=torch.float32), "old_obs")
        with torch.no_grad():
            self.register_buffer("old_weights", pretrained.weights(self.old_obs))  # computed once: it is frozen

    def compute_loss(self, batch, generator=None):
        loss = self.policy.compute_loss(batch, generator)
        rows = torch.randint(0, len(self.old_obs), (batch["obs"].shape[0],), generator=generator)
        return loss + self.weight * retention_loss(self.policy.weights(self.old_obs[rows]), self.old_weights[rows])


def gate_loss(new_gate, old_gate):
    """λ's term of "new_module_gated": the binary cross-entropy of the gate g towards 1 on new-task
    observations (`new_gate`, (B,)) and towards 0 on old-task ones (`old_gate`, (B,)), the mean of the two."""
    eps = 1e-6
    return -0.5 * (torch.log(new_gate.clamp(eps, 1)).mean() + torch.log((1 - old_gate).clamp(eps, 1)).mean())


class Gated(torch.nn.Module):
    """What "new_module_gated" trains: `policy`'s (a gated FDP's) loss on a new-task batch, plus `weight`
    (λ) times `gate_loss` of its gate on that batch's observations and on a batch of old-task
    observations `old_obs` (N, To, Do), drawn with the training generator. `.policy` is the adapted policy."""

    def __init__(self, policy, old_obs, weight):
        super().__init__()
        check_retention(weight, "retention weight")
        if not getattr(policy.config, "gated", False):
            raise ValueError("policy: got an FDP without a gate, expected one after fdp_lite.adapt.upcycle(..., "
                             "gated=True)")
        if old_obs is None or len(old_obs) == 0:
            raise ValueError("old_obs: got none, expected observations of the pretraining tasks (the gate's term "
                             "needs them)")
        self.policy, self.weight = policy, float(weight)
        self.old_obs = policy.check_obs(torch.as_tensor(old_obs, dtype=torch.float32), "old_obs")

    def gate(self, obs):
        return self.policy.router.gate_probability(self.policy.features(self.policy.check_obs(obs)))

    def compute_loss(self, batch, generator=None):
        loss = self.policy.compute_loss(batch, generator)
        rows = torch.randint(0, len(self.old_obs), (batch["obs"].shape[0],), generator=generator)
        return loss + self.weight * gate_loss(self.gate(batch["obs"]), self.gate(self.old_obs[rows]))


def fresh_router(policy, seed=0):
    """`policy` (an FDP) with its router's weights drawn anew (PyTorch's default initialisation, under
    `seed`), the temperature reset: what "new_module_paper" trains from. In place; returns `policy`."""
    if getattr(policy, "kind", None) != "fdp":
        return policy  # SDP / MoDE: their gates are kept (extended by upcycling), as the paper's MoE baselines do
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        for m in policy.router.modules():
            if isinstance(m, torch.nn.Linear):
                m.reset_parameters()
    if getattr(policy.router, "temperature", None) is not None:
        with torch.no_grad():
            policy.router.temperature.zero_()
    return policy


def random_source(policy, seed=0):
    """What "new_module_paper" copies: a component (FDP) drawn uniformly under `seed`, or for SDP /
    MoDE two distinct experts per MoE layer."""
    g = torch.Generator().manual_seed(seed)
    if policy.kind == "fdp":
        return int(torch.randint(0, policy.num_components, (1,), generator=g))
    e = policy.config.num_experts
    return [tuple(int(j) for j in torch.randperm(e, generator=g)[:2]) for _ in policy.denoiser.gates]


class Rehearsed(torch.nn.Module):
    """What "full_distill" and "full_replay" train: `policy`'s loss on a new-task batch plus `weight` (λ)
    times its loss on a batch of the old windows {"obs" (N, To, Do), "action" (N, H, Da)} (drawn with the
    training generator, the new batch's size): demonstration actions (replay) or the pretrained policy's
    sampled ones (distill, `pseudo_actions`). `.policy` is the adapted policy."""

    def __init__(self, policy, old, weight):
        super().__init__()
        check_retention(weight, "retention weight")
        if old is None or len(old.get("obs", ())) == 0:
            raise ValueError("old: got no windows, expected windows of the pretraining tasks")
        self.policy, self.old, self.weight = policy, old, float(weight)

    def compute_loss(self, batch, generator=None):
        loss = self.policy.compute_loss(batch, generator)
        rows = torch.randint(0, len(self.old["obs"]), (batch["obs"].shape[0],), generator=generator)
        return loss + self.weight * self.policy.compute_loss({k: v[rows] for k, v in self.old.items()}, generator)


@torch.no_grad()
def pseudo_actions(pretrained, obs, seed=0, batch=1024):
    """The pretrained policy's action chunk (N, H, Da) for each observation window (N, To, Do), sampled
    with its own sampler (a generator seeded with `seed`): what "full_distill" trains the old tasks on."""
    g = torch.Generator().manual_seed(seed)
    return torch.cat([pretrained.sample(obs[i:i + batch], generator=g) for i in range(0, len(obs), batch)])


@torch.no_grad()
def least_used(policy, obs):
    """FDP's component with the smallest mean router weight on observations `obs` (an index)."""
    return int(policy.weights(obs).mean(0).argmin())


@torch.no_grad()
def most_used(policy, obs):
    """What `upcycle` should copy for observations `obs` (N, To, Do) of the new tasks: FDP's
    component with the largest mean router weight (an index); for SDP / MoDE, the two experts of
    each MoE layer with the largest mean gate probability (MoDE's gates see the noise level only:
    averaged over every step)."""
    if policy.kind == "fdp":
        return int(policy.weights(obs).mean(0).argmax())
    if policy.kind not in ("sdp", "mode"):
        raise ValueError(f"policy: got a {policy.kind!r} policy, expected an FDP, SDP or MoDE policy")
    d = policy.denoiser
    if policy.kind == "sdp":
        gate_in = policy.features(policy.check_obs(obs))
    else:
        gate_in = d.pos(torch.arange(policy.config.num_train_steps, device=policy.device))
    return [tuple(int(j) for j in gate(gate_in).mean(0).topk(2).indices) for gate in d.gates]


def _member_of(policy, i):
    """(network, member index) of FDP component i: the original components first, then the added ones."""
    n = policy.components.members
    return (policy.components, i) if i < n else (policy.added, i - n)



def _upcycle_experts(policy, sources):
    d, c = policy.denoiser, policy.config
    e, depth = c.num_experts, len(d.gates)
    pairs = [tuple(s) for s in sources] if isinstance(sources, (list, tuple)) else None
    if pairs is None or len(pairs) != depth or any(len(s) != 2 or len(set(s)) != 2 or
                                                   any(not 0 <= j < e for j in s) for s in pairs):
        raise ValueError(f"source: got {sources!r}, expected {depth} pairs of distinct expert indices in [0, {e}), "
                         f"one pair per MoE layer")
    new = make_policy(policy.kind, c.replace(num_experts=e + 2, added_experts=c.added_experts + 2))
    state = {k: v for k, v in policy.state_dict().items()
             if not k.startswith(("denoiser.fc1_added.", "denoiser.fc2_added."))}
    for i, pair in enumerate(pairs):
        for fc in ("fc1", "fc2"):  # every expert of the layer (original ones, then added), plus the two copies
            layers = [getattr(d, fc)[i]] + ([getattr(d, f"{fc}_added")[i]] if c.added_experts else [])
            for name in ("weight", "bias"):
                every = torch.cat([getattr(m, name).detach() for m in layers])
                state[f"denoiser.{fc}_added.{i}.{name}"] = torch.cat([every[e - c.added_experts:], every[list(pair)]])
        last = f"denoiser.gates.{i}.net.2."
        w, b = state[last + "weight"].clone(), state[last + "bias"].clone()
        b[list(pair)] -= math.log(2)  # a source and its copy share the source's gate probability
        state[last + "weight"], state[last + "bias"] = torch.cat([w, w[list(pair)]]), torch.cat([b, b[list(pair)]])
    new.load_state_dict(state)
    new.extra = dict(getattr(policy, "extra", {}))
    return new.to(policy.device).eval()
