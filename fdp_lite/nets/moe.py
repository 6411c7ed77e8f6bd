"""Mixture-of-experts residual MLP: each block's feed-forward layer is E experts, top-k gated.

`route_on="obs"` (SDP-style) gates on the observation features; `route_on="noise"` (MoDE-style)
gates on the noise-level (step) embedding only. Experts run densely (E is small) and are mixed
with sparse gates. After a forward pass, `balance_loss` holds the Switch-style load-balancing
term E · Σ_e mean(p_e) · frac(e), averaged over blocks.

`added_experts` of the E experts (the last ones) live in modules of their own (`fc1_added`,
`fc2_added`), so that upcycling (fdp_lite.adapt) can train them while the others stay frozen.
"""
import torch
import torch.nn.functional as F
from torch import nn

from .layers import BatchedLinear, SinusoidalPosEmb, StepEncoder, as_steps, mish

ROUTES = ("obs", "noise")


class Gate(nn.Module):
    """Linear(d, d/4) → GELU → Linear(d/4, E), last layer zero-initialised (uniform at start)."""

    def __init__(self, in_dim, num_experts):
        super().__init__()
        hidden = max(in_dim // 4, 8)
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.GELU(), nn.Linear(hidden, num_experts))
        nn.init.zeros_(self.net[2].weight)
        nn.init.zeros_(self.net[2].bias)

    def forward(self, x):
        return torch.softmax(self.net(x), dim=-1)


class MoEResMLP(nn.Module):
    def __init__(self, in_dim, cond_dim, width=256, depth=3, step_dim=64, num_experts=4, top_k=2,
                 route_on="obs", sample_in_training=False, renormalize=False, added_experts=0):
        super().__init__()
        if route_on not in ROUTES:
            raise ValueError(f"route_on: got {route_on!r}, expected one of {ROUTES}")
        if route_on == "obs" and cond_dim == 0:
            raise ValueError("cond_dim: got 0, expected > 0 for observation routing (route_on='obs')")
        self.route_on, self.top_k, self.num_experts = route_on, top_k, num_experts
        self.sample_in_training, self.renormalize = sample_in_training, renormalize
        e = num_experts
        self.step = StepEncoder(step_dim)
        self.pos = SinusoidalPosEmb(step_dim)
        self.inp = BatchedLinear(in_dim, width)
        self.film = nn.ModuleList(BatchedLinear(step_dim + cond_dim, 2 * width) for _ in range(depth))
        if not 0 <= added_experts < e:
            raise ValueError(f"added_experts: got {added_experts!r}, expected an integer in [0, {e})")
        self.fc1 = nn.ModuleList(BatchedLinear(width, width, e - added_experts) for _ in range(depth))
        self.fc2 = nn.ModuleList(BatchedLinear(width, width, e - added_experts) for _ in range(depth))
        self.fc1_added = nn.ModuleList(BatchedLinear(width, width, added_experts) for _ in range(depth)) \
            if added_experts else None
        self.fc2_added = nn.ModuleList(BatchedLinear(width, width, added_experts) for _ in range(depth)) \
            if added_experts else None
        gate_in = cond_dim if route_on == "obs" else step_dim
        self.gates = nn.ModuleList(Gate(gate_in, e) for _ in range(depth))
        self.out = BatchedLinear(width, in_dim)
        self.balance_loss = torch.zeros(())
        self.last_gates = []  # (B, E) sparse gates of each block, from the last forward

    def route(self, probs, generator=None):
        """Sparse gates (B, E): top-k (or, while training with sampling, k drawn from probs with `generator`)."""
        if self.training and self.sample_in_training:
            idx = torch.multinomial(probs, self.top_k, generator=generator)
        else:
            idx = probs.topk(self.top_k, dim=-1).indices
        chosen = torch.zeros_like(probs).scatter(-1, idx, 1.0)
        gates = probs * chosen
        if self.renormalize:
            gates = gates / gates.sum(-1, keepdim=True)
        frac = chosen.mean(0) / self.top_k
        return gates, self.num_experts * (probs.mean(0) * frac).sum()

    def forward(self, x, t, cond=None, generator=None):
        t = as_steps(t, x.shape[0], x.device)
        c = self.step(t)[0]
        if cond is not None and cond.shape[-1] > 0:
            c = torch.cat([c, cond], dim=-1)
        gate_in = cond if self.route_on == "obs" else self.pos(t)
        h = self.inp(x)[0]
        balance, self.last_gates = 0.0, []
        for i, (film, gate) in enumerate(zip(self.film, self.gates)):
            gates, bal = self.route(gate(gate_in), generator)
            balance, _ = balance + bal, self.last_gates.append(gates.detach())
            scale, shift = film(c)[0].chunk(2, dim=-1)
            z = self.experts(i, h, scale, shift)
            h = h + torch.einsum("be,ebw->bw", gates, z)
        self.balance_loss = balance / len(self.gates)
        return self.out(mish(F.layer_norm(h, h.shape[-1:])))[0]

    def experts(self, i, h, scale, shift):
        """Every expert of block i on h (B, width): (E, B, width), the added experts last."""
        def run(fc1, fc2):
            return fc2(mish(fc1(mish(F.layer_norm(h, h.shape[-1:]))) * (1 + scale) + shift))
        z = run(self.fc1[i], self.fc2[i])
        return z if self.fc1_added is None else torch.cat([z, run(self.fc1_added[i], self.fc2_added[i])])
