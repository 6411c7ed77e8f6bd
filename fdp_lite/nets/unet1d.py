"""ConditionalUnet1D in the Diffusion Policy style, with an optional member dimension.

Temporal U-Net over the action chunk (B, H, Da): residual blocks Conv1d → GroupNorm(8) → Mish
twice, FiLM from [step embedding, global condition] after the first; stride-2 down-sampling,
transposed-conv up-sampling with skip connections. With `members=K` the K networks are one
grouped network (groups=K): channel layout is member-contiguous.
"""
import torch
from torch import nn

from .layers import BatchedLinear, StepEncoder, as_steps, mish


class ConvBlock(nn.Module):
    def __init__(self, cin, cout, kernel, k):
        super().__init__()
        self.conv = nn.Conv1d(cin * k, cout * k, kernel, padding=kernel // 2, groups=k)
        self.norm = nn.GroupNorm(8 * k, cout * k)

    def forward(self, x):
        return mish(self.norm(self.conv(x)))


class ResBlock(nn.Module):
    def __init__(self, cin, cout, cond_dim, kernel, k):
        super().__init__()
        self.k, self.cout = k, cout
        self.block1, self.block2 = ConvBlock(cin, cout, kernel, k), ConvBlock(cout, cout, kernel, k)
        self.film = BatchedLinear(cond_dim, 2 * cout, k)
        self.skip = nn.Conv1d(cin * k, cout * k, 1, groups=k) if cin != cout else nn.Identity()

    def forward(self, x, c):  # x (B, K·cin, L), c (K, B, cond_dim)
        film = self.film(mish(c))  # (K, B, 2·cout)
        kk, b, _ = film.shape
        scale, shift = film.view(kk, b, 2, self.cout).permute(2, 1, 0, 3).reshape(2, b, kk * self.cout, 1)
        h = self.block1(x) * scale + shift
        return self.block2(h) + self.skip(x)


def _cat_members(a, b, k):
    """Concatenate two (B, K·C, L) tensors per member along channels."""
    B, _, L = a.shape
    return torch.cat([a.view(B, k, -1, L), b.view(B, k, -1, L)], dim=2).view(B, -1, L)


class ConditionalUnet1D(nn.Module):
    """ε_θ(x_t, t, cond): x (B, H, Da) → (B, H, Da), or (K, B, H, Da) with `members=K`."""

    def __init__(self, action_dim, cond_dim, down_dims=(64, 128, 256), kernel=5, step_dim=64, members=None):
        super().__init__()
        self.config = dict(action_dim=action_dim, cond_dim=cond_dim, down_dims=tuple(down_dims), kernel=kernel,
                           step_dim=step_dim)
        self.members = k = members or 1
        self.squeeze = members is None
        self.step = StepEncoder(step_dim, k)
        cdim = step_dim + cond_dim
        dims = [action_dim, *down_dims]
        self.down = nn.ModuleList()
        for i, (cin, cout) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == len(down_dims) - 1
            self.down.append(nn.ModuleList([
                ResBlock(cin, cout, cdim, kernel, k), ResBlock(cout, cout, cdim, kernel, k),
                nn.Conv1d(cout * k, cout * k, 3, 2, 1, groups=k) if not last else nn.Identity()]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([ResBlock(mid, mid, cdim, kernel, k), ResBlock(mid, mid, cdim, kernel, k)])
        self.up = nn.ModuleList()
        rev = list(reversed(down_dims))
        for cout, cin in zip(rev[1:], rev[:-1]):  # the first level's skip goes unused, as in Diffusion Policy
            self.up.append(nn.ModuleList([
                ResBlock(2 * cin, cout, cdim, kernel, k), ResBlock(cout, cout, cdim, kernel, k),
                nn.ConvTranspose1d(cout * k, cout * k, 4, 2, 1, groups=k)]))
        self.final = ConvBlock(down_dims[0], down_dims[0], kernel, k)
        self.head = nn.Conv1d(down_dims[0] * k, action_dim * k, 1, groups=k)

    def forward(self, x, t, cond=None):
        B, H, D = x.shape[-3:]
        k = self.members
        c = self.step(as_steps(t, B, x.device))
        if cond is not None and cond.shape[-1] > 0:
            c = torch.cat([c, cond.expand(k, *cond.shape[-2:])], dim=-1)
        # (B, H, D) shared by all members, or (K, B, H, D) one per member → (B, K·D, H)
        h = x.transpose(-1, -2)
        h = h.repeat(1, k, 1) if x.dim() == 3 else h.permute(1, 0, 2, 3).reshape(B, k * D, H)
        skips = []
        for res1, res2, down in self.down:
            h = res2(res1(h, c), c)
            skips.append(h)
            h = down(h)
        for block in self.mid:
            h = block(h, c)
        for res1, res2, up in self.up:
            h = res2(res1(_cat_members(h, skips.pop(), k), c), c)
            h = up(h)
        y = self.head(self.final(h)).view(B, k, D, H).permute(1, 0, 3, 2)  # (K, B, H, D)
        return y[0] if self.squeeze else y
