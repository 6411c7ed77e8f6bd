"""Upcycling and the adaptation strategies' parameter sets (fdp_lite.adapt)."""
import pytest
import torch

from fdp_lite.adapt import (
    STRATEGIES,
    Anchored,
    Gated,
    Rehearsed,
    fresh_router,
    gate_loss,
    most_used,
    pseudo_actions,
    retention_loss,
    trainable_parameters,
    upcycle,
)
from fdp_lite.checkpoint import load_checkpoint, save_checkpoint
from fdp_lite.policies import PolicyConfig, make_policy
from fdp_lite.train import fit

CFG = PolicyConfig(obs_dim=5, action_dim=3, width=32, depth=2, step_dim=16, unet_dims=(16, 32), router_hidden=32,
                   num_components=3)


def trained_fdp(cfg=CFG, seed=0):
    torch.manual_seed(seed)
    policy = make_policy("fdp", cfg).eval()
    # a router that says something (raw weights near 1/K each, as a trained raw router's), a fitted normalizer
    with torch.no_grad():
        for p in policy.router.parameters():
            p.add_(0.5 * torch.randn_like(p))
        if cfg.router_mode == "raw":
            last = policy.router.net[2]
            last.weight.mul_(0.05)
            last.bias.copy_(1 / cfg.num_components + 0.1 * torch.randn_like(last.bias))
    g = torch.Generator().manual_seed(seed)
    policy.normalizer.fit(obs=torch.randn(64, 5, generator=g) * 2, action=torch.randn(64, 3, generator=g) + 1)
    return policy


def obs(b=6, seed=1):
    return torch.randn(b, 2, 5, generator=torch.Generator().manual_seed(seed)) * 2


def batch_fn(g):
    return {"obs": torch.randn(16, 2, 5, generator=g), "action": torch.rand(16, 16, 3, generator=g) * 2 - 1}


@pytest.mark.parametrize("net,mode,prediction", [("mlp", "softmax", "epsilon"), ("mlp", "raw", "sample"),
                                                 ("unet", "softmax", "sample")])
def test_upcycling_preserves_the_function(net, mode, prediction):
    old = trained_fdp(CFG.replace(net=net, router_mode=mode, prediction=prediction))
    new = upcycle(old, source=1)
    assert new.num_components == 4 and new.config.added_components == 1
    o = obs()
    w_old, w_new = old.weights(o), new.weights(o)
    assert torch.allclose(w_new[:, [0, 2]], w_old[:, [0, 2]], atol=1e-6)  # the others keep their weight
    assert torch.allclose(w_new[:, 1], w_old[:, 1] / 2, atol=1e-6) and torch.allclose(w_new[:, 3], w_new[:, 1])
    for sampler, steps in (("ddim", 10), ("ddpm", 20)):
        a = old.sample(o, sampler=sampler, num_steps=steps, generator=torch.Generator().manual_seed(3))
        b = new.sample(o, sampler=sampler, num_steps=steps, generator=torch.Generator().manual_seed(3))
        assert torch.allclose(a, b, atol=1e-5), float((a - b).abs().max())


def test_upcycling_twice_and_through_a_checkpoint(tmp_path):
    old = trained_fdp()
    twice = upcycle(upcycle(old, source=0), source=3)  # copy the added component once more
    assert twice.num_components == 5 and twice.config.added_components == 2 and twice.added.members == 2
    back = load_checkpoint(save_checkpoint(tmp_path / "up.pt", twice), kind="fdp")
    o = obs()
    g = lambda: torch.Generator().manual_seed(4)  # noqa: E731
    assert torch.allclose(back.sample(o, generator=g()), old.sample(o, generator=g()), atol=1e-5)


def test_new_module_trains_only_the_added_component_and_the_router():
    old = trained_fdp()
    new = upcycle(old, source=2).train()
    params = trainable_parameters(new, "new_module")
    assert {id(p) for p in params} == {id(p) for p in [*new.added.parameters(), *new.router.parameters()]}
    before = {k: v.clone() for k, v in new.state_dict().items()}
    result = fit(new, batch_fn, 5, params=params, progress=False)
    after = result.ema.state_dict()
    for name, value in before.items():  # the original components (and the normalizer) bit for bit
        if name.startswith(("components.", "normalizer.")):
            assert torch.equal(after[name], value), name
    assert not torch.equal(after["added.out.weight"], before["added.out.weight"])  # the copy did train
    assert not torch.equal(after["router.net.2.weight"], before["router.net.2.weight"])


def trained_moe(kind, seed=0):
    torch.manual_seed(seed)
    policy = make_policy(kind, CFG).eval()
    with torch.no_grad():
        for gate in policy.denoiser.gates:  # gates that prefer some experts (a fresh gate is uniform)
            gate.net[2].weight.normal_(0, 0.5)
            gate.net[2].bias.normal_(0, 1.0)
    return policy


@pytest.mark.parametrize("kind", ["sdp", "mode"])
def test_moe_upcycling_adds_two_experts_per_layer_and_trains_only_them(kind):
    old = trained_moe(kind)
    pairs = most_used(old, obs())
    assert len(pairs) == CFG.depth and all(len(set(p)) == 2 for p in pairs)
    new = upcycle(old, pairs)
    c = new.config
    assert c.num_experts == 6 and c.added_experts == 2 and new.denoiser.fc1_added[0].members == 2
    d_old, d_new = old.denoiser, new.denoiser
    gate_in = old.features(obs()) if kind == "sdp" else d_old.pos(torch.arange(c.num_train_steps))
    for i, pair in enumerate(pairs):
        p_old, p_new = d_old.gates[i](gate_in), d_new.gates[i](gate_in)
        others = [j for j in range(4) if j not in pair]
        assert torch.allclose(p_new[:, others], p_old[:, others], atol=1e-6)  # every expert's gate mass is kept
        for j, copy in zip(pair, (4, 5)):
            assert torch.allclose(p_new[:, j] + p_new[:, copy], p_old[:, j], atol=1e-6)
            assert torch.equal(d_new.fc1_added[i].weight[copy - 4], d_old.fc1[i].weight[j])  # a copy of its source
    params = trainable_parameters(new, "new_module")
    before = {k: v.clone() for k, v in new.state_dict().items()}
    after = fit(new.train(), batch_fn, 5, params=params, progress=False).ema.state_dict()
    for name, value in before.items():
        trained = "_added." in name or ".gates." in name
        assert torch.equal(after[name], value) != trained, name  # what trains moved, nothing else did


def test_strategies_choose_their_parameters():
    fdp = trained_fdp()
    n = lambda ps: sum(p.numel() for p in ps)  # noqa: E731
    assert n(trainable_parameters(fdp, "full")) == fdp.num_params()
    assert n(trainable_parameters(fdp, "router")) == sum(p.numel() for p in fdp.router.parameters())
    film = fdp.components.film
    assert n(trainable_parameters(fdp, "router_encoder")) == n(fdp.router.parameters()) + n(film.parameters())
    sdp = make_policy("sdp", CFG)
    gates = n(sdp.denoiser.gates.parameters())
    assert n(trainable_parameters(sdp, "router")) == gates
    assert n(trainable_parameters(sdp, "router_encoder")) == gates + n(sdp.denoiser.film.parameters())
    assert set(STRATEGIES) == {"full", "router", "router_encoder", "new_module", "new_module_paper",
                               "new_module_anchored", "new_module_gated", "full_distill", "full_replay"}
    assert trainable_parameters(fdp, "full_distill") == trainable_parameters(fdp, "full_replay") == list(
        fdp.parameters())
    up = upcycle(fdp, 0)
    assert trainable_parameters(up, "new_module_anchored") == trainable_parameters(up, "new_module")
    assert trainable_parameters(up, "new_module_paper") == trainable_parameters(up, "new_module")
    gated = upcycle(fdp, 1, gated=True)
    assert n(trainable_parameters(gated, "new_module_gated")) == n(gated.added.parameters()) + n(
        gated.router.gate.parameters())  # not the pretrained router


def test_bad_adaptation_requests_are_clear_errors():
    dp = make_policy("dp", CFG)
    with pytest.raises(ValueError, match=r"policy: got a 'dp' policy, expected an FDP, SDP or MoDE policy"):
        upcycle(dp)
    with pytest.raises(ValueError, match=r"source: got \[\(0, 0\), \(1, 2\)\], expected 2 pairs of distinct"):
        upcycle(make_policy("sdp", CFG), [(0, 0), (1, 2)])
    with pytest.raises(ValueError, match=r"source: got 0, expected 2 pairs"):
        upcycle(make_policy("mode", CFG), 0)
    with pytest.raises(ValueError, match=r"strategy: got 'router' for a 'dp' policy, expected 'full'"):
        trainable_parameters(dp, "router")
    with pytest.raises(ValueError, match=r"strategy: got 'new_module' for a 'fdp' policy with nothing added"):
        trainable_parameters(trained_fdp(), "new_module")
    with pytest.raises(ValueError, match=r"strategy: got 'lora', expected one of full, router"):
        trainable_parameters(trained_fdp(), "lora")
    with pytest.raises(ValueError, match=r"source: got 3, expected a component index in \[0, 3\)"):
        upcycle(trained_fdp(), source=3)
    with pytest.raises(ValueError, match=r"router_mode 'affine'"):
        upcycle(trained_fdp(CFG.replace(router_mode="affine")))
    with pytest.raises(ValueError, match=r"added_components: got 3, expected an integer in \[0, num_components=3\)"):
        CFG.replace(added_components=3)


def test_the_retention_term_is_the_cross_entropy_to_the_old_routing():
    pre = torch.tensor([[0.7, 0.2, 0.1], [0.1, 0.1, 0.8]])
    w = torch.tensor([[0.5, 0.2, 0.1, 0.2], [0.1, 0.05, 0.8, 0.05]])
    by_hand = -sum(float(pre[i] @ w[i, :3].log()) for i in range(2)) / 2
    assert abs(float(retention_loss(w, pre)) - by_hand) < 1e-6
    best = torch.cat([pre, torch.zeros(2, 1)], 1)  # the old weights, the new component none: the entropy of pre
    assert float(retention_loss(best, pre)) < float(retention_loss(w, pre))


def test_anchoring_keeps_the_old_routing_where_plain_new_module_moves_it():
    """The same new-task data and steps: with the retention term the added component keeps (almost) no
    weight on old-task observations; without it the router hands it weight there too."""
    old_obs, new_shift = obs(64, seed=5), torch.tensor([4.0, -4.0, 4.0, 0.0, 0.0])
    fdp = trained_fdp()
    new_batches = lambda g: {"obs": torch.randn(16, 2, 5, generator=g) + new_shift,  # noqa: E731
                             "action": torch.rand(16, 16, 3, generator=g) * 2 - 1}
    added = {}
    for strategy, weight in (("new_module", None), ("new_module_anchored", 1.0)):
        up = upcycle(fdp, 0)
        model = Anchored(up, fdp, old_obs, weight) if weight is not None else up
        fit(model, new_batches, 150, lr=3e-3, params=trainable_parameters(up, strategy), progress=False)
        with torch.no_grad():
            added[strategy] = float(up.weights(old_obs)[:, -1].mean())
    assert added["new_module_anchored"] < 0.5 * added["new_module"], added


def test_bad_retention_settings_are_clear_errors():
    fdp = trained_fdp()
    up = upcycle(fdp, 0)
    for weight in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"retention weight: got .*, expected a finite number >= 0"):
            Anchored(up, fdp, obs(), weight)
    with pytest.raises(ValueError, match=r"old_obs: got none, expected observations of the pretraining tasks"):
        Anchored(up, fdp, torch.zeros(0, 2, 5), 1.0)
    with pytest.raises(ValueError, match=r"strategy: got 'new_module_anchored' for a 'sdp' policy, expected an FDP"):
        trainable_parameters(make_policy("sdp", CFG), "new_module_anchored")


def test_rehearsal_adds_the_weighted_loss_of_the_old_windows():
    """Rehearsed's loss is the new batch's loss plus λ times the loss of old windows (the same generator
    draws both); distillation's old actions are the pretrained policy's own samples."""
    dp = make_policy("dp", CFG.replace(horizon=16)).eval()
    dp.normalizer.fit(obs=torch.randn(64, 5), action=torch.randn(64, 3))
    old_obs = obs(32, seed=7)
    old = {"obs": old_obs, "action": pseudo_actions(dp, old_obs, seed=1)}
    assert old["action"].shape == (32, 16, 3) and torch.equal(old["action"], pseudo_actions(dp, old_obs, seed=1))
    new = batch_fn(torch.Generator().manual_seed(3))
    zero, one = Rehearsed(dp, old, 0.0), Rehearsed(dp, old, 1.0)
    with torch.no_grad():
        plain = float(dp.compute_loss(new, torch.Generator().manual_seed(4)))
        assert abs(float(zero.compute_loss(new, torch.Generator().manual_seed(4))) - plain) < 1e-6
        assert float(one.compute_loss(new, torch.Generator().manual_seed(4))) > plain
    with pytest.raises(ValueError, match=r"retention weight: got -0.5, expected a finite number >= 0"):
        Rehearsed(dp, old, -0.5)
    with pytest.raises(ValueError, match=r"old: got no windows"):
        Rehearsed(dp, {"obs": torch.zeros(0, 2, 5), "action": torch.zeros(0, 16, 3)}, 1.0)


def test_a_gated_fdp_is_the_pretrained_policy_where_the_gate_is_shut(tmp_path):
    """upcycle(gated=True): weights ((1 − g) w_pre, g), the pretrained router kept as it is; with g = 0 the
    composed noise is the pretrained policy's exactly, and the gate goes through a checkpoint."""
    fdp = trained_fdp()
    gated = upcycle(fdp, 1, gated=True)
    o = obs(8, seed=2)
    w, w_pre = gated.weights(o), fdp.weights(o)
    assert torch.allclose(w[:, :3], 0.5 * w_pre, atol=1e-6) and torch.allclose(w[:, 3], torch.full((8,), 0.5))
    with torch.no_grad():
        gated.router.gate[2].bias.fill_(-60.0)  # g = sigmoid(-60): shut
    x, t = torch.randn(8, 16, 3), torch.randint(0, 100, (8,))
    assert torch.allclose(gated.eps_fn(gated.features(o))(x, t), fdp.eps_fn(fdp.features(o))(x, t), atol=1e-6)
    save_checkpoint(tmp_path / "g.pt", gated, extra={})
    again = load_checkpoint(tmp_path / "g.pt")
    assert again.config.gated and torch.equal(again.weights(o), gated.weights(o))
    with pytest.raises(ValueError, match=r"gated: got a policy with 1 added components, expected one with none"):
        upcycle(upcycle(fdp, 0), 0, gated=True)


def test_a_gated_copy_of_every_component_is_the_pretrained_policy_whatever_the_gate(tmp_path):
    """upcycle(source="all", gated=True): the added module is a copy of each of the K components, g split
    among them by a copy of the pretrained router, so the composed noise is the pretrained policy's
    for any gate; it trains the copies, their router and the gate, and goes through a checkpoint."""
    fdp = trained_fdp()
    gated = upcycle(fdp, "all", gated=True)
    assert gated.num_components == 6 and gated.config.added_components == 3
    with torch.no_grad():
        gated.router.gate[2].weight.normal_(0, 3.0)  # g anywhere in (0, 1), other at each observation
    o, x, t = obs(8, seed=3), torch.randn(8, 16, 3), torch.randint(0, 100, (8,))
    g = gated.router.gate_probability(gated.features(o))
    assert g.min() < 0.3 and g.max() > 0.7
    assert torch.allclose(gated.eps_fn(gated.features(o))(x, t), fdp.eps_fn(fdp.features(o))(x, t), atol=1e-5)
    n = lambda ps: sum(p.numel() for p in ps)  # noqa: E731
    params = trainable_parameters(gated, "new_module_gated")
    assert n(params) == n(fdp.components.parameters()) + n(gated.router.gate.parameters()) + n(fdp.router.parameters())
    save_checkpoint(tmp_path / "all.pt", gated, extra={})
    assert torch.equal(load_checkpoint(tmp_path / "all.pt").weights(o), gated.weights(o))
    with pytest.raises(ValueError, match=r"source: got 'all', expected a component index in \[0, 3\) \('all' needs"):
        upcycle(fdp, "all")


def test_the_gate_learns_to_open_on_new_tasks_and_stay_shut_on_old_ones():
    old_obs, new_shift = obs(64, seed=5), torch.tensor([4.0, -4.0, 4.0, 0.0, 0.0])
    gated = upcycle(trained_fdp(), 0, gated=True)
    new_batches = lambda g: {"obs": torch.randn(16, 2, 5, generator=g) + new_shift,  # noqa: E731
                             "action": torch.rand(16, 16, 3, generator=g) * 2 - 1}
    model = Gated(gated, old_obs, 1.0)
    fit(model, new_batches, 200, lr=3e-3, params=trainable_parameters(gated, "new_module_gated"), progress=False)
    with torch.no_grad():
        g_old, g_new = model.gate(old_obs), model.gate(obs(64, seed=6) + new_shift)
    assert g_old.mean() < 0.2 and g_new.mean() > 0.8, (g_old.mean(), g_new.mean())  # from 0.5 and 0.5
    # the loss by hand: binary cross-entropy towards 1 on new observations, 0 on old ones
    a, b = torch.tensor([0.9, 0.6]), torch.tensor([0.2, 0.1])
    by_hand = -0.5 * ((torch.log(a[0]) + torch.log(a[1])) / 2 + (torch.log(1 - b[0]) + torch.log(1 - b[1])) / 2)
    assert torch.allclose(gate_loss(a, b), by_hand)


def test_bad_gate_requests_are_clear_errors():
    fdp = trained_fdp()
    with pytest.raises(ValueError, match=r"strategy: got 'new_module_gated' for a 'dp' policy, expected 'full'"):
        trainable_parameters(make_policy("dp", CFG), "new_module_gated")
    with pytest.raises(ValueError, match=r"strategy: got 'new_module_gated' for an FDP without a gate"):
        trainable_parameters(upcycle(fdp, 0), "new_module_gated")
    with pytest.raises(ValueError, match=r"policy: got an FDP without a gate"):
        Gated(upcycle(fdp, 0), obs(), 1.0)
    with pytest.raises(ValueError, match=r"old_obs: got none, expected observations of the pretraining tasks"):
        Gated(upcycle(fdp, 0, gated=True), torch.zeros(0, 2, 5), 1.0)
    with pytest.raises(ValueError, match=r"retention weight: got -1.0, expected a finite number >= 0"):
        Gated(upcycle(fdp, 0, gated=True), obs(), -1.0)
    with pytest.raises(ValueError, match=r"gated: got True with added_components=0"):
        CFG.replace(gated=True)


def test_the_papers_new_module_starts_from_a_new_router():
    """"new_module_paper": a seeded random component copied, and a router drawn anew (seeded): unlike
    "new_module", the upcycled policy no longer routes as the pretrained one."""
    fdp = trained_fdp()
    o = obs(8, seed=3)
    a, b = fresh_router(upcycle(fdp, 0), seed=4), fresh_router(upcycle(fdp, 0), seed=4)
    assert torch.equal(a.weights(o), b.weights(o))  # seeded
    kept = upcycle(fdp, 0).weights(o)
    assert not torch.allclose(a.weights(o), kept, atol=1e-3)
    assert torch.allclose(upcycle(fdp, 0).weights(o)[:, 1:3], fdp.weights(o)[:, 1:3], atol=1e-6)


def test_a_new_module_of_another_width_is_drawn_anew_and_seeded(tmp_path):
    fdp = trained_fdp()
    wide, again = upcycle(fdp, 1, width=48, seed=3), upcycle(fdp, 1, width=48, seed=3)
    assert wide.config.added_width == 48 and wide.added.members == 1
    assert all(torch.equal(a, b) for a, b in zip(wide.state_dict().values(), again.state_dict().values()))
    assert sum(p.numel() for p in wide.added.parameters()) > sum(p.numel() for p in upcycle(fdp, 1).added.parameters())
    save_checkpoint(tmp_path / "w.pt", wide, extra={})
    assert load_checkpoint(tmp_path / "w.pt").config.added_width == 48
    assert upcycle(fdp, 1, width=CFG.width).config.added_width is None  # the same width: a copy
    with pytest.raises(ValueError, match=r"width: got 48 for a 'mlp' FDP with 1 added components"):
        upcycle(wide, 0, width=48)
    with pytest.raises(ValueError, match=r"added_width: got 48 with added_components=0"):
        CFG.replace(added_width=48)
