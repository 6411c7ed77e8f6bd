"""Every policy on one interface: compute_loss(batch), sample(obs, ...), predict_action(obs_history)."""
from .base import Policy  # noqa: F401
from .config import PolicyConfig  # noqa: F401
from .dp import DiffusionPolicy
from .fdp import FactorizedDiffusionPolicy, Router  # noqa: F401
from .moe import MoDEPolicy, SDPPolicy

POLICIES = {"dp": DiffusionPolicy, "fdp": FactorizedDiffusionPolicy, "sdp": SDPPolicy, "mode": MoDEPolicy}
DEFAULT_BALANCE = {"mode": 0.01}  # MoDE's load-balancing weight from scratch; every other kind: 0


def make_policy(kind, config):
    """A policy of this kind ('dp', 'fdp', 'sdp', 'mode') from a PolicyConfig."""
    if kind not in POLICIES:
        raise ValueError(f"kind: got {kind!r}, expected one of {sorted(POLICIES)}")
    if config.balance_weight is None:
        config = config.replace(balance_weight=DEFAULT_BALANCE.get(kind, 0.0))
    return POLICIES[kind](config)


def match_params(kind, config, target, multiple=1):
    """A copy of `config` whose width gives `kind` the parameter count closest to `target`
    (an int, or a policy whose count to match), the MLP width a multiple of `multiple`. For 'unet'
    the widths scale together (multiples of 8)."""
    target = target.num_params() if hasattr(target, "num_params") else int(target)

    def count(scale):
        return make_policy(kind, _scaled(config, scale, multiple)).num_params()

    lo, hi = 0.05, 8.0
    for _ in range(30):  # parameter count grows with width: bisect on the scale
        mid = (lo * hi) ** 0.5
        lo, hi = (mid, hi) if count(mid) < target else (lo, mid)
    best = min((lo, hi), key=lambda s: abs(count(s) - target))
    return _scaled(config, best, multiple)


def _scaled(config, scale, multiple=1):
    if config.net == "mlp":
        return config.replace(width=max(8, multiple * int(round(config.width * scale / multiple))))
    return config.replace(unet_dims=tuple(max(8, 8 * int(round(d * scale / 8))) for d in config.unet_dims))
