"""Denoisers, the four policies, the training loop and checkpoints: real properties, bad input."""
import re

import pytest
import torch

from fdp_lite.__main__ import main
from fdp_lite.checkpoint import FORMAT_VERSION, load_checkpoint, save_checkpoint
from fdp_lite.nets import ConditionalUnet1D, FiLMResMLP, stack_members, take_member
from fdp_lite.policies import PolicyConfig, Router, make_policy, match_params
from fdp_lite.train import fit

CFG = PolicyConfig(obs_dim=5, action_dim=3, width=32, depth=2, step_dim=16, unet_dims=(16, 32), router_hidden=32)


def batch(b=8, cfg=CFG):
    return {"obs": torch.randn(b, cfg.n_obs_steps, cfg.obs_dim),
            "action": torch.rand(b, cfg.horizon, cfg.action_dim) * 2 - 1}


@pytest.mark.parametrize("cls,kw,shape", [
    (FiLMResMLP, dict(in_dim=48, cond_dim=10, width=32, depth=2), (6, 48)),
    (ConditionalUnet1D, dict(action_dim=3, cond_dim=10, down_dims=(16, 32, 64)), (6, 16, 3)),
])
def test_batched_members_equal_a_loop(cls, kw, shape):
    torch.manual_seed(0)
    nets = [cls(**kw) for _ in range(4)]
    batched = stack_members(nets)
    x, t, c = torch.randn(*shape), torch.randint(0, 100, (6,)), torch.randn(6, 10)
    loop = torch.stack([n(x, t, c) for n in nets])
    assert torch.allclose(batched(x, t, c), loop, atol=1e-5)
    assert torch.allclose(take_member(batched, 3)(x, t, c), nets[3](x, t, c), atol=1e-6)


def test_fdp_composed_eps_is_router_weighted_sum_of_components():
    torch.manual_seed(0)
    policy = make_policy("fdp", CFG)
    b = batch()
    cond = policy.features(b["obs"])
    x, t = torch.randn(8, 16, 3), torch.randint(0, 100, (8,))
    w = policy.router(cond)
    singles = [take_member(policy.components, i) for i in range(4)]
    by_hand = sum(w[:, i, None, None] * singles[i](x.flatten(1), t, cond).view(8, 16, 3) for i in range(4))
    assert torch.allclose(policy.eps_fn(cond)(x, t), by_hand, atol=1e-5)
    assert torch.allclose(w.sum(-1), torch.ones(8), atol=1e-6)
    alone = policy.eps_fn(cond, component=2)(x, t)
    assert torch.allclose(alone, singles[2](x.flatten(1), t, cond).view(8, 16, 3), atol=1e-5)


def test_router_modes_and_masks():
    torch.manual_seed(0)
    f = torch.randn(7, 6)
    soft = Router(6, 4, 16, "softmax")
    w = soft(f, mask=[True, False, True, True])
    assert (w[:, 1] == 0).all() and torch.allclose(w.sum(-1), torch.ones(7))
    aff = Router(6, 4, 16, "affine")
    assert torch.allclose(aff(f).sum(-1), torch.ones(7), atol=1e-5)
    raw = Router(6, 4, 16, "raw", learn_temperature=False)
    assert torch.allclose(raw(f), raw.net(f))
    uni = Router(6, 4, 16, "uniform")  # the control: 1/K everywhere, nothing to train
    assert torch.equal(uni(f), torch.full((7, 4), 0.25)) and not list(uni.parameters())
    assert torch.allclose(uni(f, mask=[True, False, True, True]), torch.tensor([1 / 3, 0, 1 / 3, 1 / 3]).expand(7, 4))
    fdp, plain = make_policy("fdp", CFG.replace(router_mode="uniform")), make_policy("fdp", CFG)
    assert plain.num_params() - fdp.num_params() == sum(p.numel() for p in plain.router.parameters())


@pytest.mark.parametrize("kind", ["dp", "fdp", "sdp", "mode"])
def test_every_policy_has_the_interface(kind):
    torch.manual_seed(0)
    policy = make_policy(kind, CFG)
    loss = policy.compute_loss(batch())
    loss.backward()
    assert loss.dim() == 0 and torch.isfinite(loss)
    obs = torch.randn(3, 2, 5)
    assert policy.sample(obs, sampler="ddpm", num_steps=5).shape == (3, 16, 3)
    assert policy.predict_action(obs).shape == (3, 8, 3)


def test_unet_fdp_trains_and_samples():
    torch.manual_seed(0)
    policy = make_policy("fdp", CFG.replace(net="unet"))
    policy.compute_loss(batch()).backward()
    assert policy.sample(torch.randn(2, 2, 5), num_steps=3).shape == (2, 16, 3)


def test_mode_routes_on_noise_level_only():
    torch.manual_seed(0)
    policy = make_policy("mode", CFG).eval()
    with torch.no_grad():
        for g in policy.denoiser.gates:  # give the gates something to say
            torch.nn.init.normal_(g.net[2].weight)
        x, t = torch.randn(8, 48), torch.full((8,), 37)
        policy.denoiser(x, t, torch.randn(8, 10))
        gates = policy.denoiser.last_gates[0]
    assert torch.allclose(gates, gates[:1].expand_as(gates))  # same step → same experts for any obs
    assert ((gates > 0).sum(-1) == 2).all() and torch.allclose(gates.sum(-1), torch.ones(8))
    assert policy.config.balance_weight == 0.01
    off = make_policy("mode", policy.config.replace(balance_weight=0.0))  # balancing can be turned off
    assert off.config.balance_weight == 0.0
    off.compute_loss(batch())
    assert off.aux_loss() == 0.0


def test_sdp_picks_top2_of_4_by_observation():
    torch.manual_seed(0)
    policy = make_policy("sdp", CFG).eval()
    with torch.no_grad():
        for g in policy.denoiser.gates:
            torch.nn.init.normal_(g.net[2].weight, std=3.0)
        policy.denoiser(torch.randn(64, 48), torch.full((64,), 5), torch.randn(64, 10))
    gates = policy.denoiser.last_gates[0]
    assert ((gates > 0).sum(-1) == 2).all()
    assert len({tuple((row > 0).tolist()) for row in gates}) > 1  # different observations, different experts


@pytest.mark.parametrize("kind", ["sdp", "mode"])
def test_moe_policy_can_be_trained_twice(kind):
    """fit deep-copies the model for its EMA: no graph tensor may stay on the module."""
    policy = make_policy(kind, CFG)
    for _ in range(2):
        fit(policy, lambda g: batch(), 2, progress=False)


def test_match_params_within_15_percent():
    fdp = make_policy("fdp", CFG)
    for kind in ("dp", "sdp", "mode"):
        n = make_policy(kind, match_params(kind, CFG, fdp)).num_params()
        assert abs(n - fdp.num_params()) / fdp.num_params() < 0.15, kind


def test_match_params_on_even_widths_matches_fdp_with_another_k():
    """How `reproduce arm-components` sizes its matched rows: FDP with K components at the even width
    whose parameter count is nearest the course FDP's (K = 4, width 128)."""
    sizes = dict(obs_dim=55, action_dim=7)
    base = PolicyConfig(**sizes, net="mlp", width=128, depth=3, num_components=4)
    target = make_policy("fdp", base).num_params()
    for k in (2, 7):
        w = match_params("fdp", base.replace(num_components=k), target, multiple=2).width
        n = make_policy("fdp", base.replace(num_components=k, width=w)).num_params()
        assert w % 2 == 0 and abs(n - target) < 0.01 * target and (w > 128) == (k < 4)


def test_training_beats_untrained_on_a_bimodal_task():
    """FDP trained briefly puts its samples on the two modes y = ±0.5; untrained it does not."""
    cfg = PolicyConfig(obs_dim=1, action_dim=2, n_obs_steps=1, horizon=1, n_action_steps=1, width=64, depth=2,
                       router_hidden=32)

    def batch_fn(g):
        c = torch.rand(256, 1, 1, generator=g) * 2 - 1
        side = (torch.randint(0, 2, (256, 1, 1), generator=g) * 2 - 1).float()
        return {"obs": c, "action": torch.cat([c, 0.5 * side], -1) + 0.03 * torch.randn(256, 1, 2, generator=g)}

    def mode_error(policy):
        obs = torch.full((400, 1, 1), 0.3)
        a = policy.sample(obs, num_steps=10, generator=torch.Generator().manual_seed(1))[:, 0]
        return ((a[:, 1].abs() - 0.5).abs().mean() + (a[:, 0] - 0.3).abs().mean()).item()

    torch.manual_seed(0)
    policy = make_policy("fdp", cfg)
    before = mode_error(policy)
    result = fit(policy, batch_fn, 400, lr=3e-3, progress=False)
    after = mode_error(result.ema)
    assert after < 0.1 < before, (before, after)
    assert sum(result.losses[-40:]) < sum(result.losses[:40])


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    policy = make_policy("fdp", CFG)
    policy.normalizer.fit(obs=torch.randn(100, 5) * 3, action=torch.randn(100, 3))
    path = save_checkpoint(tmp_path / "p.pt", policy, extra={"note": "test"})
    loaded = load_checkpoint(path)
    obs = torch.randn(2, 2, 5)
    g = lambda: torch.Generator().manual_seed(0)
    assert torch.equal(loaded.sample(obs, generator=g()), policy.eval().sample(obs, generator=g()))
    assert loaded.extra == {"note": "test"}


# -- bad input: a clear error naming the argument, what was given and what was expected --------

def test_wrong_observation_shape():
    policy = make_policy("dp", CFG)
    with pytest.raises(ValueError, match=r"obs: got shape \(3, 2, 4\), expected \(B, To=2, obs_dim=5\)"):
        policy.sample(torch.randn(3, 2, 4))


def test_wrong_action_shape():
    policy = make_policy("fdp", CFG)
    b = batch()
    b["action"] = b["action"][:, :8]
    with pytest.raises(ValueError, match=r"batch\['action'\]: got shape \(8, 8, 3\), expected \(B, H=16"):
        policy.compute_loss(b)


def test_nan_in_batch():
    policy = make_policy("sdp", CFG)
    b = batch()
    b["obs"][0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"batch\['obs'\]: got 1 NaN/inf values, expected finite"):
        policy.compute_loss(b)


def test_unknown_router_mode():
    with pytest.raises(ValueError, match=r"router_mode: got 'sparsemax', expected one of"):
        CFG.replace(router_mode="sparsemax")
    with pytest.raises(ValueError, match=r"mode: got 'sparsemax'"):
        Router(4, 2, mode="sparsemax")


def test_k_below_one():
    with pytest.raises(ValueError, match=r"num_components: got 0, expected an integer K >= 1"):
        CFG.replace(num_components=0)


def test_checkpoint_of_another_format_version(tmp_path):
    path = save_checkpoint(tmp_path / "p.pt", make_policy("dp", CFG))
    ckpt = torch.load(path, weights_only=True)
    ckpt["format_version"] = FORMAT_VERSION + 1
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match=rf"got format_version {FORMAT_VERSION + 1}, expected {FORMAT_VERSION}"):
        load_checkpoint(path)


def test_checkpoint_of_another_policy_kind(tmp_path):
    path = save_checkpoint(tmp_path / "p.pt", make_policy("dp", CFG))
    with pytest.raises(ValueError, match=r"kind: got a 'dp' checkpoint .* expected 'fdp'"):
        load_checkpoint(path, kind="fdp")


# -- the prediction target: ε or the clean chunk x0 ("sample") --------------------------------------
SAMPLE_CFG = CFG.replace(prediction="sample")


@pytest.mark.parametrize("mode", ["softmax", "raw", "affine", "uniform"])
def test_fdp_sample_prediction_composes_in_eps_space(mode):
    torch.manual_seed(0)
    policy = make_policy("fdp", SAMPLE_CFG.replace(router_mode=mode))
    b = batch()
    cond = policy.features(b["obs"])
    x = torch.randn(8, 16, 3)
    w = policy.router(cond)
    for t in (3, 50, 97):
        x0_i = policy.component_outputs(x, t, cond)                    # (K, B, H, Da): clean-chunk estimates
        eps_i = policy.schedule.eps_from_x0(x, x0_i, t)               # each turned into ε at this step
        composed = torch.einsum("bk,kb...->b...", w, eps_i)
        assert torch.allclose(policy.eps_fn(cond)(x, t), composed, atol=1e-4, rtol=1e-4)
        # the loss's x0 is the x0 this composed ε implies, for every weight mode
        implied = policy.schedule.x0_from_eps(x, composed, t)
        assert torch.allclose(policy.output_fn(cond)(x, t), implied, atol=1e-3, rtol=1e-3)
        if mode != "raw":  # weights that sum to 1: composing ε equals composing x0
            assert torch.allclose(w.sum(-1), torch.ones(8), atol=1e-5)
            assert torch.allclose(implied, torch.einsum("bk,kb...->b...", w, x0_i), atol=1e-3)
    if mode == "raw":  # and when they do not, it does not
        assert not torch.allclose(policy.output_fn(cond)(x, 50),
                                  torch.einsum("bk,kb...->b...", w, policy.component_outputs(x, 50, cond)), atol=1e-3)


@pytest.mark.parametrize("kind", ["dp", "fdp", "sdp", "mode"])
def test_sample_prediction_loss_targets_the_clean_chunk(kind):
    torch.manual_seed(0)
    policy = make_policy(kind, SAMPLE_CFG).eval()  # eval: MoDE's experts are not drawn at random
    b = batch()
    g = torch.Generator().manual_seed(3)
    loss = policy.compute_loss(b, generator=g)
    # by hand, with the same draws: the network's x0 estimate against the normalized clean chunk
    g = torch.Generator().manual_seed(3)
    x0 = policy.normalizer.normalize(b["action"], "action")
    noise = torch.randn(x0.shape, generator=g)
    t = torch.randint(0, 100, (8,), generator=g)
    cond = policy.features(b["obs"])
    pred = policy.output_fn(cond)(policy.schedule.q_sample(x0, t, noise), t)
    assert abs(loss.item() - (torch.mean((pred - x0) ** 2) + policy.aux_loss()).item()) < 1e-5
    chunk = policy.sample(b["obs"], num_steps=4)
    assert chunk.shape == (8, 16, 3) and torch.isfinite(chunk).all()


def test_sample_prediction_learns_a_conditional_chunk_faster_than_epsilon():
    """On chunks that are a function of the observation, x0 prediction fits far better in the
    same few steps (the arm-learning issue's finding, in miniature)."""
    def data(g):
        obs = torch.rand(64, 2, 5, generator=g) * 2 - 1
        action = obs[:, -1, :3, None].transpose(1, 2).expand(64, 16, 3) * torch.linspace(0.2, 1, 16)[None, :, None]
        return {"obs": obs, "action": action}
    errs = {}
    for pred in ("epsilon", "sample"):
        torch.manual_seed(0)
        policy = make_policy("dp", CFG.replace(prediction=pred, width=64))
        res = fit(policy, data, 300, lr=3e-3, seed=0, progress=False)
        test = data(torch.Generator().manual_seed(99))
        errs[pred] = torch.mean((res.ema.sample(test["obs"], generator=torch.Generator().manual_seed(0))
                                 - test["action"]) ** 2).item()
    assert errs["sample"] < 0.5 * errs["epsilon"], errs


def test_relative_actions_and_binary_dims():
    torch.manual_seed(0)
    cfg = CFG.replace(action_relative_to=(0, 1, -1), binary_action_dims=(2,), obs_indices=(0, 2, 4))
    policy = make_policy("dp", cfg)
    obs = torch.randn(4, 2, 5)
    action = torch.randn(4, 16, 3)
    rel = policy.relative(obs, action)
    assert torch.allclose(rel[..., 0], action[..., 0] - obs[:, -1, None, 0])
    assert (torch.allclose(rel[..., 1], action[..., 1] - obs[:, -1, None, 1])
            and torch.equal(rel[..., 2], action[..., 2]))
    assert policy.cond_dim == 2 * 3
    # sample() returns absolute actions: a zero-output denoiser plus a centred normalizer gives the reference
    out = policy.sample(obs, num_steps=2)
    assert set(out[..., 2].unique().tolist()) <= {-1.0, 1.0}
    # a config that names dims which do not exist is refused
    with pytest.raises(ValueError, match="action_relative_to"):
        CFG.replace(action_relative_to=(0, 9, -1))
    with pytest.raises(ValueError, match="prediction: got 'v'"):
        CFG.replace(prediction="v")
    with pytest.raises(ValueError, match="obs_indices"):
        CFG.replace(obs_indices=(0, 0))


def test_prediction_round_trips_through_a_checkpoint(tmp_path):
    policy = make_policy("fdp", SAMPLE_CFG.replace(action_relative_to=(0, -1, -1)))
    back = load_checkpoint(save_checkpoint(tmp_path / "p.pt", policy))
    assert back.config == policy.config and back.config.prediction == "sample"
    obs = torch.randn(2, 2, 5)
    a = policy.sample(obs, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(a, back.sample(obs, generator=torch.Generator().manual_seed(0)), atol=1e-6)


def test_truncated_checkpoint_is_a_clear_error(tmp_path):
    path = save_checkpoint(tmp_path / "p.pt", make_policy("dp", CFG))
    blob = path.read_bytes()
    path.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(ValueError, match=r"checkpoint .*p\.pt: got a file torch cannot read .* truncated or corrupted"):
        load_checkpoint(path)
    assert not list(tmp_path.glob(".*.tmp"))  # the atomic write left no temporary file


def broken_checkpoints(tmp_path, obs_dim=5, action_dim=3):
    """{name: (path, what the error says)}: a file of each way a checkpoint can be broken."""
    path = save_checkpoint(tmp_path / "p.pt", make_policy("dp", CFG.replace(obs_dim=obs_dim, action_dim=action_dim)))
    ckpt = torch.load(path, weights_only=True)
    files = {"mismatch": ({**ckpt, "config": {**ckpt["config"], "width": 64}},
                          r"the weights do not match the config \(denoiser\.inp\.weight: got shape \(1, \d+, 32\), "
                          r"expected shape \(1, \d+, 64\) from the config\); train it again"),
             "no_state_dict": ({k: v for k, v in ckpt.items() if k != "state_dict"},
                               r"got no 'state_dict', expected an fdp_lite checkpoint with kind, config, state_dict"),
             # ~64 TB of weights: refused from the shapes alone (allocating them would fail with a RuntimeError)
             "huge": ({**ckpt, "config": {**ckpt["config"], "width": 2_000_000}},
                      r"the weights do not match the config \(.*expected shape \(1, \d+, 2000000\)"),
             "bad_config": ({**ckpt, "config": {**ckpt["config"], "depth": 0}},
                            r"got an invalid config \(depth: got 0, expected")}
    for name, (blob, _) in files.items():
        torch.save(blob, tmp_path / f"{name}.pt")
    (tmp_path / "folder.pt").mkdir()
    return {**{name: (tmp_path / f"{name}.pt", message) for name, (_, message) in files.items()},
            "folder": (tmp_path / "folder.pt", r"got a folder, expected a checkpoint file")}


def test_broken_checkpoints_are_clear_errors_naming_the_file(tmp_path):
    for name, (path, message) in broken_checkpoints(tmp_path).items():
        with pytest.raises(ValueError, match=rf"^checkpoint {re.escape(str(path))}: {message}") as e:
            load_checkpoint(path)
        assert "\n" not in str(e.value), name


def test_broken_checkpoints_are_one_line_usage_errors(tmp_path, capsys):
    for name, (path, message) in broken_checkpoints(tmp_path, obs_dim=55, action_dim=7).items():
        with pytest.raises(SystemExit) as e:
            main(["eval", "--checkpoint", str(path), "--tasks", "reach", "--episodes", "1"])
        assert e.value.code == 2, name
        last = capsys.readouterr().err.strip().splitlines()[-1]
        assert re.search(rf"^python -m fdp_lite: error: checkpoint {re.escape(str(path))}: {message}", last), last


def test_mish_equals_torch_mish():
    import torch.nn.functional as F

    from fdp_lite.nets.layers import mish

    x = (torch.randn(4, 64, 32) * 8).requires_grad_(True)
    assert torch.allclose(mish(x), F.mish(x), atol=1e-5)
    g_ours, = torch.autograd.grad(mish(x).sum(), x)
    g_torch, = torch.autograd.grad(F.mish(x).sum(), x)
    assert torch.allclose(g_ours, g_torch, atol=1e-4)
