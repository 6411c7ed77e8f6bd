"""Writes tests/data/policy_outputs_b2666c4.pt: sampled chunks and training losses of small untrained policies
(fixed seeds), the reference that tests/test_chunk_cache.py holds later versions to (1e-5).

It was run on the library as of commit b2666c4, before the per-chunk caching of issue 12:
    git worktree add /tmp/b2666c4 b2666c4
    cd /tmp/b2666c4 && PYTHONPATH=. python /path/to/tests/policy_outputs.py OUT.pt
"""
import sys

import torch

from fdp_lite.envs import suite
from fdp_lite.pipeline import policy_config
from fdp_lite.policies import PolicyConfig, make_policy

SIZES = dict(obs_dim=55, action_dim=7)


def outputs(kind, cfg, batch, **options):
    """A policy made with torch.manual_seed(0): its sampled chunks for `batch` random observations
    and its training loss on 8 random pairs, all from fixed generators."""
    torch.manual_seed(0)
    policy = make_policy(kind, cfg).eval()
    obs = torch.randn(batch, cfg.n_obs_steps, cfg.obs_dim, generator=torch.Generator().manual_seed(1))
    chunk = policy.sample(obs, generator=torch.Generator().manual_seed(2), **options)
    policy.train()
    action = torch.rand(8, cfg.horizon, cfg.action_dim, generator=torch.Generator().manual_seed(3)) * 2 - 1
    train_obs = obs[:8] if batch >= 8 else torch.randn(8, cfg.n_obs_steps, cfg.obs_dim,
                                                       generator=torch.Generator().manual_seed(4))
    loss = policy.compute_loss({"obs": train_obs, "action": action}, generator=torch.Generator().manual_seed(5))
    return {"sample": chunk, "loss": loss.detach()}


def cases():
    """name -> (kind, config, batch, sample options)."""
    fdp = policy_config("fdp", SIZES, suite("arm"))
    return {
        "fdp_arm_ddim": ("fdp", fdp, 9, {}),
        "fdp_arm_ddpm": ("fdp", fdp, 3, {"sampler": "ddpm"}),
        "fdp_arm_ddim_eta1": ("fdp", fdp, 3, {"eta": 1.0}),
        "fdp_arm_component1": ("fdp", fdp, 3, {"component": 1}),
        "fdp_arm_mask": ("fdp", fdp, 3, {"mask": [True, False, True, False]}),
        "dp_arm_ddim": ("dp", policy_config("dp", SIZES, suite("arm")), 9, {}),
        "fdp_eps_affine": ("fdp", fdp.replace(prediction="epsilon", router_mode="affine", action_relative_to=()), 4,
                           {}),
        "fdp_added": ("fdp", fdp.replace(num_components=5, added_components=1), 4, {}),
        "sdp_arm": ("sdp", policy_config("sdp", SIZES, suite("arm")), 4, {}),
        "fdp_unet": ("fdp", PolicyConfig(obs_dim=5, action_dim=2, net="unet", unet_dims=(16, 32), num_components=2), 3,
                     {}),
    }


if __name__ == "__main__":
    torch.set_num_threads(1)
    torch.save({name: outputs(kind, cfg, batch, **opts) for name, (kind, cfg, batch, opts) in cases().items()},
               sys.argv[1])
