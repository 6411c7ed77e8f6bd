"""FiLM-conditioned residual MLP denoiser over a flattened action chunk."""
import torch
import torch.nn.functional as F
from torch import nn

from .layers import BatchedLinear, StepEncoder, as_steps, mish


class FiLMResMLP(nn.Module):
    """ε_θ(x_t, t, cond): x (B, in_dim) → (B, in_dim), or (K, B, in_dim) with `members=K`.

    Each residual block: h + W2·mish(FiLM(W1·mish(norm(h)))), with FiLM scale and shift
    computed from [step embedding, cond]. `members=K` runs K independent copies at once.
    """

    def __init__(self, in_dim, cond_dim, width=256, depth=3, step_dim=64, members=None):
        super().__init__()
        self.config = dict(in_dim=in_dim, cond_dim=cond_dim, width=width, depth=depth, step_dim=step_dim)
        self.members = members or 1
        self.squeeze = members is None
        k = self.members
        self.step = StepEncoder(step_dim, k)
        self.inp = BatchedLinear(in_dim, width, k)
        self.fc1 = nn.ModuleList(BatchedLinear(width, width, k) for _ in range(depth))
        self.film = BatchedLinear(step_dim + cond_dim, 2 * width * depth, k)  # every block's FiLM at once
        self.fc2 = nn.ModuleList(BatchedLinear(width, width, k) for _ in range(depth))
        self.out = BatchedLinear(width, in_dim, k)

    def forward(self, x, t, cond=None):
        c = self.step(as_steps(t, x.shape[-2], x.device))  # (K, B, step_dim)
        if cond is not None and cond.shape[-1] > 0:
            c = torch.cat([c, cond.expand(self.members, *cond.shape[-2:])], dim=-1)
        h = self.inp(x)
        films = self.film(c).chunk(2 * len(self.fc1), dim=-1)
        for i, (fc1, fc2) in enumerate(zip(self.fc1, self.fc2)):
            scale, shift = films[2 * i], films[2 * i + 1]
            z = fc1(mish(F.layer_norm(h, h.shape[-1:])))
            h = h + fc2(mish(z * (1 + scale) + shift))
        y = self.out(mish(F.layer_norm(h, h.shape[-1:])))
        return y[0] if self.squeeze else y
