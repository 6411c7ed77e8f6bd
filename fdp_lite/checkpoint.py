"""One checkpoint file per policy: format version, kind, config, weights (normalizer included).

Loaded with `torch.load(..., weights_only=True)`: nothing but tensors and plain containers.
"""
from pathlib import Path

import torch

from .policies import POLICIES, PolicyConfig, make_policy

FORMAT_VERSION = 1


def save_checkpoint(path, policy, extra=None):
    """Write `policy` (use the EMA copy) to `path`; `extra` is a dict of plain values (e.g. metrics)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format_version": FORMAT_VERSION, "kind": policy.kind, "config": policy.config.to_dict(),
                "state_dict": {k: v.detach().cpu() for k, v in policy.state_dict().items()},
                "extra": extra or {}}, path)
    return path


def load_checkpoint(path, kind=None, device="cpu"):
    """The policy stored at `path` (in eval mode). `kind`, if given, must match the stored one."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"path: got {str(path)!r}, expected an existing checkpoint file")
    ckpt = torch.load(path, map_location=device, weights_only=True)
    if not isinstance(ckpt, dict) or "format_version" not in ckpt:
        raise ValueError(f"checkpoint {path}: got no 'format_version', expected an fdp_lite checkpoint")
    if ckpt["format_version"] != FORMAT_VERSION:
        raise ValueError(f"checkpoint {path}: got format_version {ckpt['format_version']!r}, "
                         f"expected {FORMAT_VERSION}")
    if ckpt["kind"] not in POLICIES:
        raise ValueError(f"checkpoint {path}: got policy kind {ckpt['kind']!r}, expected one of {sorted(POLICIES)}")
    if kind is not None and ckpt["kind"] != kind:
        raise ValueError(f"kind: got a {ckpt['kind']!r} checkpoint at {path}, expected {kind!r}")
    policy = make_policy(ckpt["kind"], PolicyConfig.from_dict(ckpt["config"]))
    policy.load_state_dict(ckpt["state_dict"])
    policy.extra = ckpt["extra"]
    return policy.to(device).eval()
