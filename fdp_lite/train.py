"""The training loop every notebook and command uses.

AdamW, cosine learning rate with linear warm-up, gradient clipping, an EMA copy of the
weights (Diffusion Policy's schedule: decay = 1 − (1 + step)^−power, capped at 0.9999),
a tqdm progress bar, and the loss streamed to a figure when one is given. Every random draw
(batches, noise, noise levels) comes from one torch generator seeded with `seed`: torch's
global random state is neither read nor changed.

`mode` says how each step is computed (the weights stay float32 in every mode):
  "fp32"          float32, AdamW's multi-tensor kernel: the default, as before these modes existed;
  "fused"         float32, AdamW's fused kernel (one pass over the weights; ~4x faster optimizer step)
                  and the EMA in one multi-tensor kernel;
  "bf16"          "fused", with the forward pass under CPU bfloat16 autocast (matrix products in bf16);
  "compile-bf16"  "bf16", with the loss compiled by torch.compile;
  "auto"          what `auto_mode` picks for this machine and run length.
`python -m fdp_lite bench --train-modes` measures all of them side by side (torch.compile alone,
without bf16, was slower than fp32 on the course's machine, so it is not offered).
"""
import copy
import functools
import json
import math
import os
import shutil
import sys
import time
import warnings
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm.auto import tqdm

from .settings import TRAIN_MODES

SAVE_EVERY_S = 120.0  # a resumable run saves its training state this often (`fit`'s state_file)
COMPILE_MIN_STEPS = 2000  # compiling costs ~20-40 s on a 2-core CPU: only worth it for runs this long


@functools.cache
def cpu_has_bf16():
    """Whether this CPU multiplies bfloat16 matrices natively (AMX-BF16 or AVX512-BF16), so that
    bf16 autocast is a speed-up and not an emulation (read from /proc/cpuinfo once: Linux only)."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read().split()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def can_compile():
    """Whether torch.compile's CPU backend can run here: Linux with a C++ compiler on the PATH."""
    return sys.platform.startswith("linux") and shutil.which(os.environ.get("CXX", "g++")) is not None


def auto_mode(steps, device="cpu"):
    """The mode for `steps` gradient steps on `device`: on a CPU with native bf16, "compile-bf16"
    for runs of COMPILE_MIN_STEPS or more (and a compiler), else "bf16"; "fused" on other CPUs;
    "fp32" on a GPU (not measured). Chosen by `bench --train-modes` and the arm-train-modes study
    (data/results/arm_train_modes.json): faster, with the same validation error and success."""
    if str(device) != "cpu":
        return "fp32"
    if not cpu_has_bf16():
        return "fused"
    return "compile-bf16" if steps >= COMPILE_MIN_STEPS and can_compile() else "bf16"


def resolve_mode(mode, steps, device="cpu"):
    if mode not in TRAIN_MODES:
        raise ValueError(f"mode: got {mode!r}, expected one of {', '.join(TRAIN_MODES)}")
    return auto_mode(steps, device) if mode == "auto" else mode


@dataclass
class FitResult:
    model: torch.nn.Module  # the trained weights
    ema: torch.nn.Module  # their exponential moving average (use this one to sample)
    losses: list = field(default_factory=list)
    seconds: float = 0.0
    mode: str = "fp32"  # how the steps were computed (see the module docstring)


def ema_decay(step, power=0.75, max_decay=0.9999):
    return 0.0 if step <= 0 else min(max_decay, 1 - (1 + step) ** -power)


def lr_factor(step, steps, warmup):
    if step < warmup:
        return (step + 1) / warmup
    return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, steps - warmup))))


class Trainer:
    """One training run's state: AdamW with the warm-up + cosine schedule, gradient clipping, the EMA
    copy, the step mode. `step(batch, generator)` does one gradient step and returns the loss (a float).

    Parameters as in `fit`; `steps` is the run's length (for the schedule and "auto")."""

    def __init__(self, model, steps, lr=1e-3, warmup=None, weight_decay=1e-6, betas=(0.95, 0.999), grad_clip=1.0,
                 ema_power=0.75, params=None, mode="fp32"):
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps: got {steps!r}, expected an integer >= 1")
        self.model, self.grad_clip, self.ema_power, self.count = model, grad_clip, ema_power, 0
        self.mode = resolve_mode(mode, steps, _device(model))
        self.params = [p for p in (params if params is not None else model.parameters()) if p.requires_grad]
        if not self.params:
            raise ValueError("params: got no trainable parameters, expected at least one")
        warmup = min(500, steps // 10) if warmup is None else warmup
        self.opt = torch.optim.AdamW(self.params, lr=lr, betas=betas, weight_decay=weight_decay,
                                     **({"fused": True} if self.mode != "fp32" else {}))
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, lambda s: lr_factor(s, steps, max(1, warmup)))
        self.ema = copy.deepcopy(model).eval().requires_grad_(False)
        trained = {id(p) for p in self.params}  # the EMA follows only what trains: the rest stays bit for bit
        self.pairs = [(e, p) for e, p in zip(self.ema.parameters(), model.parameters()) if id(p) in trained]
        self.ema_tensors = [e for e, _ in self.pairs]  # the EMA's side and the live side, for one lerp
        self.live_tensors = [p.detach() for _, p in self.pairs]
        self.loss_fn, self.compiled = model.compute_loss, self.mode == "compile-bf16"
        if self.compiled:
            import torch._inductor.config as inductor

            # compile in this process: a pool of compile workers would only compete for the cores the
            # arm commands' jobs use (one each), and each of its processes prints torch.jit's deprecation
            inductor.compile_threads = 1
            self.loss_fn = torch.compile(model.compute_loss)
        bf16 = self.mode in ("bf16", "compile-bf16")
        self.autocast = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if bf16 else nullcontext

    def loss(self, batch, generator):
        with self.autocast():
            try:
                return self.loss_fn(batch, generator=generator)
            except Exception as e:  # a compiler that fails on the first step: go on uncompiled, and say so
                if not self.compiled or self.count > 0:
                    raise
                warnings.warn(f"torch.compile failed ({type(e).__name__}: {e}); training with mode 'bf16' instead",
                              stacklevel=3)
                self.loss_fn, self.mode, self.compiled = self.model.compute_loss, "bf16", False
                return self.loss_fn(batch, generator=generator)

    def step(self, batch, generator):
        compiling = self.compiled and self.count == 0
        with warnings.catch_warnings() if compiling else nullcontext():
            if compiling:  # compiling (this step's forward and backward) imports torch.jit, which warns of itself
                warnings.filterwarnings("ignore", message=".*torch.jit.script_method.*", category=DeprecationWarning)
            loss = self.loss(batch, generator)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"loss: got {loss.item()} at step {self.count}, expected a finite value")
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
        if self.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.params, self.grad_clip)
        self.opt.step()
        self.sched.step()
        with torch.no_grad():
            d = ema_decay(self.count, self.ema_power)
            if self.mode == "fp32":
                for e, p in self.pairs:
                    e.mul_(d).add_(p.detach(), alpha=1 - d)
            elif self.pairs:  # the same average, e + (1 - d)(p - e), in one multi-tensor kernel
                torch._foreach_lerp_(self.ema_tensors, self.live_tensors, 1 - d)
            for e, b in zip(self.ema.buffers(), self.model.buffers()):
                e.copy_(b)
        self.count += 1
        return loss.item()


def fit(model, batch_fn, steps, lr=1e-3, warmup=None, weight_decay=1e-6, betas=(0.95, 0.999), grad_clip=1.0,
        ema_power=0.75, params=None, figure=None, seed=0, progress=True, desc="train", log_every=10,
        callback=None, callback_every=None, mode="fp32", state_file=None, save_every=SAVE_EVERY_S, state_extra=None,
        state_key=None):
    """Train `model` (anything with `compute_loss(batch)`) for `steps` gradient steps.

    batch_fn(generator) -> batch draws one batch, and `model.compute_loss(batch, generator)` its
    noise; `params` limits what is trained (default: all parameters that require grad); `figure`
    (e.g. a `fdp_lite.viz.plots.Figure`) receives the loss through `figure.log_scalar(name, value, step)`;
    `callback(step, result)` runs every `callback_every` steps and after the last (e.g. validation);
    `mode`: one of TRAIN_MODES (the module docstring).

    `state_file`: the run's training state (weights, EMA, optimizer and schedule, the generator, the
    losses, the step, and the lists or dicts of `state_extra`, e.g. a validation log the callback
    fills) is saved there every `save_every` seconds, and a run that finds one there, saved by a run of
    the same length, mode and `state_key` (anything JSON-like that names the run: its settings), goes
    on from it: the same weights, bit for bit, as a run never cut off (in the fp32 and fused modes).
    The file is removed when the run ends.
    """
    trainer = Trainer(model, steps, lr, warmup, weight_decay, betas, grad_clip, ema_power, params, mode)
    gen = torch.Generator().manual_seed(seed)
    result = FitResult(model, trainer.ema, mode=trainer.mode)
    key = {"steps": steps, "mode": trainer.mode, "run": state_key}
    first, before = _resume(state_file, trainer, gen, result, key, state_extra)
    start = saved = time.perf_counter()
    model.train()
    bar = tqdm(range(first, steps), desc=desc + ("" if trainer.mode == "fp32" else f" [{trainer.mode}]"),
               disable=not progress, mininterval=1.0, initial=first, total=steps)
    for step in bar:
        value = trainer.step(batch_fn(gen), gen)
        result.losses.append(value)
        result.mode = trainer.mode
        if step % log_every == 0 or step == steps - 1:
            bar.set_postfix(loss=f"{value:.4f}", refresh=False)
            if figure is not None:
                figure.log_scalar("loss", value, step)
        if callback is not None and ((step + 1) % (callback_every or steps) == 0 or step == steps - 1):
            callback(step + 1, result)
        if state_file is not None and step < steps - 1 and time.perf_counter() - saved >= save_every:
            _save_state(state_file, trainer, gen, result, key, state_extra, before + time.perf_counter() - start)
            saved = time.perf_counter()
    model.eval()
    result.seconds = before + time.perf_counter() - start
    if state_file is not None:
        Path(state_file).unlink(missing_ok=True)
    return result


def _save_state(path, trainer, gen, result, key, extra, seconds):
    from .paths import replace_atomically

    state = {"format": "fdp_lite-train-state-1", "key": json.dumps(key, sort_keys=True), "step": trainer.count,
             "model": trainer.model.state_dict(), "ema": trainer.ema.state_dict(), "opt": trainer.opt.state_dict(),
             "sched": trainer.sched.state_dict(), "generator": gen.get_state(), "losses": list(result.losses),
             "seconds": seconds, "extra": copy.deepcopy(extra or {})}
    replace_atomically(path, lambda tmp: torch.save(state, tmp))


def _resume(path, trainer, gen, result, key, extra):
    """(the first step to run, the seconds already spent): from the state at `path` when there is
    one of this run (`key`: its length, mode and settings), else (0, 0)."""
    if path is None or not Path(path).exists():
        return 0, 0.0
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # a state cut short: start again, and say so
        warnings.warn(f"{path}: training state unreadable ({type(e).__name__}); starting from step 0", stacklevel=3)
        return 0, 0.0
    if not isinstance(state, dict) or state.get("format") != "fdp_lite-train-state-1" or \
            state.get("key") != json.dumps(key, sort_keys=True):
        warnings.warn(f"{path}: training state of another run; starting from step 0", stacklevel=3)
        return 0, 0.0
    trainer.model.load_state_dict(state["model"])
    trainer.ema.load_state_dict(state["ema"])
    trainer.opt.load_state_dict(state["opt"])
    trainer.sched.load_state_dict(state["sched"])
    gen.set_state(state["generator"])
    trainer.count = state["step"]
    result.losses[:] = state["losses"]
    for name, value in (extra or {}).items():  # in place: the caller holds these
        saved = state["extra"].get(name, type(value)())
        if isinstance(value, list):
            value[:] = saved
        else:
            value.clear()
            value.update(saved)
    print(f"resuming from step {trainer.count} of {key['steps']} ({path})", flush=True)
    return trainer.count, state["seconds"]


def _device(model):
    p = next(iter(model.parameters()), None)
    return p.device if p is not None else "cpu"
