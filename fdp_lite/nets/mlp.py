"""FiLM-conditioned residual MLP denoiser over a flattened action chunk."""
from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch import nn

from .layers import BatchedLinear, StepEncoder, as_steps, mish


class FiLMResMLP(nn.Module):
    """ε_θ(x_t, t, cond): x (B, in_dim) → (B, in_dim), or (K, B, in_dim) with `members=K`.

    Each residual block: h + W2·mish(FiLM(W1·mish(norm(h)))), with FiLM scale and shift
    computed from [step embedding, cond]. `members=K` runs K independent copies at once.

    FiLM is linear in [step embedding, cond], so it splits into a part from the features and a part
    from the step: `chunk(cond, steps)` computes both once for a chunk's fixed inference steps, and
    inside it each denoising step only runs the residual blocks (same outputs to float rounding).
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
        self._chunk = None  # (cond, {step: FiLM}, layers()) inside `chunk`

    def forward(self, x, t, cond=None):
        if self._chunk is not None and cond is self._chunk[0] and not torch.is_tensor(t) and t in self._chunk[1]:
            return self.run_blocks(x, self._chunk[1][t], self._chunk[2])
        c = self.step(as_steps(t, x.shape[-2], x.device))  # (K, B, step_dim)
        if cond is not None and cond.shape[-1] > 0:
            c = torch.cat([c, cond.expand(self.members, *cond.shape[-2:])], dim=-1)
        return self.run_blocks(x, self._blocks_film(self.film(c)))

    def run_blocks(self, x, films, layers=None):
        """The residual blocks on x (B, in_dim), given every block's FiLM as (depth, 2, K, B, width):
        [i, 0] is block i's 1 + scale, [i, 1] its shift. Written with torch functions on the layers'
        tensors (`layers()`), which at batch 1 is ~20% faster than calling the layer modules."""
        (w_in, b_in), blocks, (w_out, b_out) = layers or self.layers()
        h = torch.baddbmm(b_in, x.expand(self.members, *x.shape) if x.dim() == 2 else x, w_in)
        for (w1, b1, w2, b2), (scale1, shift) in zip(blocks, films):
            z = torch.baddbmm(b1, mish(F.layer_norm(h, h.shape[-1:])), w1)
            h = torch.baddbmm(h + b2, mish(torch.addcmul(shift, z, scale1)), w2)
        y = torch.baddbmm(b_out, mish(F.layer_norm(h, h.shape[-1:])), w_out)
        return y[0] if self.squeeze else y

    def layers(self):
        """The weights and biases run_blocks uses: (inp, [(fc1, fc2) per block], out)."""
        return ((self.inp.weight, self.inp.bias),
                [(a.weight, a.bias, b.weight, b.bias) for a, b in zip(self.fc1, self.fc2)],
                (self.out.weight, self.out.bias))

    def _blocks_film(self, film):
        """FiLM outputs (..., K, B, 2·width·depth) → (..., depth, 2, K, B, width), with 1 added to the scales."""
        depth, width = len(self.fc1), self.config["width"]
        f = film.unflatten(-1, (depth, 2, width)).movedim((-3, -2), (-5, -4))
        return f + torch.tensor([1.0, 0.0], device=f.device).view(2, 1, 1, 1)

    @contextmanager
    def chunk(self, cond, steps):
        """While inside, a call with exactly these features `cond` (the same tensor object) at one of
        the integer `steps` reuses FiLM's feature part and the step embeddings, computed here once."""
        d, w = self.config["step_dim"], self.film.weight
        emb = self.step(torch.as_tensor(list(steps), device=w.device))  # (K, n, step_dim)
        per_step = torch.bmm(emb, w[:, :d]).transpose(0, 1).unsqueeze(2)  # (n, K, 1, F)
        base = self.film.bias
        if cond is not None and cond.shape[-1] > 0:
            base = torch.baddbmm(base, cond.expand(self.members, *cond.shape[-2:]), w[:, d:])  # (K, B, F)
        table = self._blocks_film(base + per_step)  # (n, depth, 2, K, B, width)
        parts = [p.unbind(0) for p in table.movedim(0, 2).flatten(0, 1).unbind(0)]  # 2·depth × n views
        films = {t: [(parts[2 * i][j], parts[2 * i + 1][j]) for i in range(len(self.fc1))] for j, t in enumerate(steps)}
        outer, self._chunk = self._chunk, (cond, films, self.layers())
        try:
            yield self
        finally:
            self._chunk = outer
