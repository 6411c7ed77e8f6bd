"""The per-chunk work (issue 12) changes no output: FiLM's feature part and the step embeddings
computed once per chunk, float reverse-step coefficients, functional residual blocks.

Held to the outputs of the library before these changes (tests/policy_outputs.py, run at
commit b2666c4) and to the uncached path of the same policy."""
from pathlib import Path

import pytest
import torch
from policy_outputs import cases, outputs

from fdp_lite.nets import FiLMResMLP
from fdp_lite.policies import make_policy

REFERENCE = torch.load(Path(__file__).parent / "data" / "policy_outputs_b2666c4.pt")


@pytest.mark.parametrize("name", sorted(cases()))
def test_outputs_equal_those_before_the_per_chunk_caching(name):
    kind, cfg, batch, options = cases()[name]
    now, before = outputs(kind, cfg, batch, **options), REFERENCE[name]
    assert torch.allclose(now["sample"], before["sample"], atol=1e-5, rtol=0), name
    assert torch.allclose(now["loss"], before["loss"], atol=1e-5, rtol=0), name


def test_cached_chunk_equals_every_step_computed_in_full():
    kind, cfg, _, _ = cases()["fdp_arm_ddim"]
    torch.manual_seed(0)
    policy = make_policy(kind, cfg).eval()
    obs = torch.randn(5, cfg.n_obs_steps, cfg.obs_dim)
    x_T = torch.randn(5, cfg.horizon, cfg.action_dim)
    cond = policy.features(obs)
    steps = policy.schedule.timesteps(cfg.num_inference_steps)
    with torch.no_grad():
        full = policy.schedule.sample(policy.eps_fn(cond), x_T, "ddim", cfg.num_inference_steps)
        with policy.chunk(cond, steps):
            net = policy.components
            assert net._chunk is not None and set(net._chunk[1]) == set(steps)
            cached = policy.schedule.sample(policy.eps_fn(cond), x_T, "ddim", cfg.num_inference_steps)
            other = cond.clone()  # another tensor: not the chunk's features, so computed in full
            x = torch.randn(5, cfg.horizon, cfg.action_dim)
            assert torch.equal(policy.component_outputs(x, steps[0], other),
                               policy.component_outputs(x, torch.tensor(steps[0]), cond))
        assert net._chunk is None
    assert torch.allclose(cached, full, atol=1e-5, rtol=0)
    assert not torch.equal(cached, x_T)


def test_chunk_context_nests_and_restores():
    net = FiLMResMLP(6, 4, width=16, depth=2, step_dim=8, members=3)
    a, b = torch.randn(2, 4), torch.randn(2, 4)
    with net.chunk(a, [9, 0]):
        with net.chunk(b, [5]):
            assert net._chunk[0] is b
        assert net._chunk[0] is a
    assert net._chunk is None
