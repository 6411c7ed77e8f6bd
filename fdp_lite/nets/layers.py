"""Building blocks with a leading *member* dimension, so K networks run as one.

Every parameter here is laid out member-first along dim 0 (a linear layer's weight is
(K, in, out); a grouped convolution's K·C channels are member-contiguous), which means K
single networks stack into one K-member network by concatenating each parameter along
dim 0 (`stack_members`), and one member is a slice (`take_member`).
"""
import math

import torch
import torch.nn.functional as F
from torch import nn


def mish(x):
    """Mish, x · tanh(softplus(x)), written out: the same function as F.mish (to 1e-6), and on
    the CPU about twice as fast forward + backward as torch's own kernel (measured on this
    course's 2-core machine: 1.0 vs 2.3 ms on a (4, 256, 128) tensor), which matters because
    every denoiser block calls it twice."""
    return x * torch.tanh(F.softplus(x))


class BatchedLinear(nn.Module):
    """K independent linear layers: x (B, in) or (K, B, in) → (K, B, out)."""

    def __init__(self, in_dim, out_dim, members=1):
        super().__init__()
        self.in_dim, self.out_dim, self.members = in_dim, out_dim, members
        bound = 1 / math.sqrt(in_dim) if in_dim > 0 else 0.0  # nn.Linear's default init
        self.weight = nn.Parameter(torch.empty(members, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x):
        if x.dim() == 2:  # shared input: a view repeated for every member (torch.matmul's broadcast is slower)
            x = x.expand(self.members, *x.shape)
        return torch.baddbmm(self.bias, x, self.weight)


class SinusoidalPosEmb(nn.Module):
    """Transformer-style embedding of the integer diffusion step."""

    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, t):
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device) * (-math.log(10000) / (half - 1)))
        angles = t.float()[:, None] * freqs[None]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class StepEncoder(nn.Module):
    """Step → sinusoidal(d) → Linear(d, 4d) → Mish → Linear(4d, d), per member: (K, B, d)."""

    def __init__(self, dim, members=1):
        super().__init__()
        self.pos = SinusoidalPosEmb(dim)
        self.fc1 = BatchedLinear(dim, 4 * dim, members)
        self.fc2 = BatchedLinear(4 * dim, dim, members)

    def forward(self, t):
        return self.fc2(mish(self.fc1(self.pos(t))))


def as_steps(t, batch, device):
    """Diffusion steps as a LongTensor (B,), from an int or a tensor."""
    if not torch.is_tensor(t):
        t = torch.tensor(t, device=device)
    t = t.to(device=device, dtype=torch.long)
    return t.expand(batch) if t.dim() == 0 else t


def stack_members(nets):
    """One K-member network made of K single (members=1) networks of the same config."""
    if not nets:
        raise ValueError("nets: got an empty list, expected at least one network")
    out = type(nets[0])(**{**nets[0].config, "members": sum(n.members for n in nets)})
    params = [dict(n.named_parameters()) for n in nets]
    with torch.no_grad():
        for name, p in out.named_parameters():
            p.copy_(torch.cat([ps[name] for ps in params], dim=0))
    return out


def take_member(net, i):
    """Member i of a K-member network, as a single network (a copy)."""
    if not 0 <= i < net.members:
        raise ValueError(f"i: got {i}, expected a member index in [0, {net.members})")
    out = type(net)(**{**net.config, "members": None})
    with torch.no_grad():
        for (name, p), (_, src) in zip(out.named_parameters(), net.named_parameters()):
            p.copy_(src.chunk(net.members, dim=0)[i])
    return out
