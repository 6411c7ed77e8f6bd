"""The training loop every notebook and command uses.

AdamW, cosine learning rate with linear warm-up, gradient clipping, an EMA copy of the
weights (Diffusion Policy's schedule: decay = 1 − (1 + step)^−power, capped at 0.9999),
a tqdm progress bar, and the loss streamed to a figure when one is given. Every random draw
(batches, noise, noise levels) comes from one torch generator seeded with `seed`: torch's
global random state is neither read nor changed.
"""
import copy
import math
import time
from dataclasses import dataclass, field

import torch
from tqdm.auto import tqdm


@dataclass
class FitResult:
    model: torch.nn.Module  # the trained weights
    ema: torch.nn.Module  # their exponential moving average (use this one to sample)
    losses: list = field(default_factory=list)
    seconds: float = 0.0


def ema_decay(step, power=0.75, max_decay=0.9999):
    return 0.0 if step <= 0 else min(max_decay, 1 - (1 + step) ** -power)


def lr_factor(step, steps, warmup):
    if step < warmup:
        return (step + 1) / warmup
    return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, steps - warmup))))


def fit(model, batch_fn, steps, lr=1e-3, warmup=None, weight_decay=1e-6, betas=(0.95, 0.999), grad_clip=1.0,
        ema_power=0.75, params=None, figure=None, seed=0, progress=True, desc="train", log_every=10,
        callback=None, callback_every=None):
    """Train `model` (anything with `compute_loss(batch)`) for `steps` gradient steps.

    batch_fn(generator) -> batch draws one batch, and `model.compute_loss(batch, generator)` its
    noise; `params` limits what is trained (default: all parameters that require grad); `figure`
    (e.g. a `fdp_lite.viz.plots.Figure`) receives the loss through `figure.log_scalar(name, value, step)`;
    `callback(step, result)` runs every `callback_every` steps and after the last (e.g. validation).
    """
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps: got {steps!r}, expected an integer >= 1")
    gen = torch.Generator().manual_seed(seed)
    params = [p for p in (params if params is not None else model.parameters()) if p.requires_grad]
    if not params:
        raise ValueError("params: got no trainable parameters, expected at least one")
    warmup = min(500, steps // 10) if warmup is None else warmup
    opt = torch.optim.AdamW(params, lr=lr, betas=betas, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, steps, max(1, warmup)))
    ema = copy.deepcopy(model).eval().requires_grad_(False)
    trained = {id(p) for p in params}  # the EMA follows only what trains: the rest stays bit for bit as it was
    pairs = [(e, p) for e, p in zip(ema.parameters(), model.parameters()) if id(p) in trained]
    result = FitResult(model, ema)
    start = time.perf_counter()
    model.train()
    bar = tqdm(range(steps), desc=desc, disable=not progress, mininterval=1.0)
    for step in bar:
        loss = model.compute_loss(batch_fn(gen), generator=gen)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"loss: got {loss.item()} at step {step}, expected a finite value")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if grad_clip:
            torch.nn.utils.clip_grad_norm_(params, grad_clip)
        opt.step()
        sched.step()
        with torch.no_grad():
            d = ema_decay(step, ema_power)
            for e, p in pairs:
                e.mul_(d).add_(p.detach(), alpha=1 - d)
            for e, b in zip(ema.buffers(), model.buffers()):
                e.copy_(b)
        value = loss.item()
        result.losses.append(value)
        if step % log_every == 0 or step == steps - 1:
            bar.set_postfix(loss=f"{value:.4f}", refresh=False)
            if figure is not None:
                figure.log_scalar("loss", value, step)
        if callback is not None and ((step + 1) % (callback_every or steps) == 0 or step == steps - 1):
            callback(step + 1, result)
    model.eval()
    result.seconds = time.perf_counter() - start
    return result
