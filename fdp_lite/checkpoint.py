"""One checkpoint file per policy: format version, kind, config, weights (normalizer included).

Loaded with `torch.load(..., weights_only=True)`: nothing but tensors and plain containers.
"""
from pathlib import Path

import torch
from torch.overrides import TorchFunctionMode

from .paths import replace_atomically
from .policies import POLICIES, PolicyConfig, make_policy

FORMAT_VERSION = 1
KEYS = ("kind", "config", "state_dict", "extra")  # besides format_version


def save_checkpoint(path, policy, extra=None):
    """Write `policy` (use the EMA copy) to `path`; `extra` is a dict of plain values (e.g. metrics).
    The file is written to a temporary name and renamed, so a run cut off mid-write leaves no
    truncated checkpoint behind."""
    blob = {"format_version": FORMAT_VERSION, "kind": policy.kind, "config": policy.config.to_dict(),
            "state_dict": {k: v.detach().cpu() for k, v in policy.state_dict().items()}, "extra": extra or {}}
    return replace_atomically(path, lambda tmp: torch.save(blob, tmp))


def load_checkpoint(path, kind=None, device="cpu"):
    """The policy stored at `path` (in eval mode). `kind`, if given, must match the stored one."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"path: got {str(path)!r}, expected an existing checkpoint file")
    if path.is_dir():
        raise ValueError(f"checkpoint {path}: got a folder, expected a checkpoint file (the .pt file that "
                         f"`python -m fdp_lite train` or `adapt` writes)")
    try:
        ckpt = torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # truncated / corrupted files fail inside torch's zip or unpickler
        raise ValueError(f"checkpoint {path}: got a file torch cannot read ({type(e).__name__}: "
                         f"{str(e).split('.')[0] if str(e) else 'no message'}), expected an fdp_lite checkpoint: "
                         f"it may be truncated or corrupted; train it again") from None
    if not isinstance(ckpt, dict) or "format_version" not in ckpt:
        raise ValueError(f"checkpoint {path}: got no 'format_version', expected an fdp_lite checkpoint")
    if ckpt["format_version"] != FORMAT_VERSION:
        raise ValueError(f"checkpoint {path}: got format_version {ckpt['format_version']!r}, "
                         f"expected {FORMAT_VERSION}")
    missing = [k for k in KEYS if k not in ckpt]
    if missing:
        raise ValueError(f"checkpoint {path}: got no {', '.join(map(repr, missing))}, expected an fdp_lite checkpoint "
                         f"with {', '.join(KEYS)}: train it again")
    if ckpt["kind"] not in POLICIES:
        raise ValueError(f"checkpoint {path}: got policy kind {ckpt['kind']!r}, expected one of {sorted(POLICIES)}")
    if kind is not None and ckpt["kind"] != kind:
        raise ValueError(f"kind: got a {ckpt['kind']!r} checkpoint at {path}, expected {kind!r}")
    try:
        config = PolicyConfig.from_dict(ckpt["config"])
    except (TypeError, ValueError) as e:  # a hand-edited config: a key missing, a bad value
        raise ValueError(f"checkpoint {path}: got an invalid config ({e})") from None
    with _WeightsOnMeta():  # the shapes the config asks for, allocating nothing however large they are
        want = {k: tuple(v.shape) for k, v in make_policy(ckpt["kind"], config).state_dict().items()}
    got = {k: tuple(v.shape) for k, v in ckpt["state_dict"].items()}
    if got != want:
        name = next(k for k in [*want, *got] if got.get(k) != want.get(k))
        raise ValueError(f"checkpoint {path}: the weights do not match the config ({name}: got "
                         f"{_shape(got.get(name))}, expected {_shape(want.get(name))} from the config); train it again")
    policy = make_policy(ckpt["kind"], config)
    policy.load_state_dict(ckpt["state_dict"])
    policy.extra = ckpt["extra"]
    return policy.to(device).eval()


class _WeightsOnMeta(TorchFunctionMode):
    """Within it, torch.empty (how every layer makes its weights) makes tensors on the meta device: a
    policy built there has its real shapes and takes no memory. (Not torch.device("meta"): that would
    put the noise schedule there too, whose values the policy reads when it is built.)"""

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if func is torch.empty:
            kwargs = {**(kwargs or {}), "device": "meta"}
        return func(*args, **(kwargs or {}))


def _shape(shape):
    return "no tensor" if shape is None else f"shape {shape}"
