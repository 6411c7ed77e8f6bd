"""Image observations (optional, off by default): the CNN encoder, image-conditioned DP and FDP
(shapes, a few training steps that lower the loss on a task whose action is the image's colour),
bad image input, checkpoints with the encoder, and the evaluator's image history."""
import pytest
import torch

from fdp_lite.checkpoint import load_checkpoint, save_checkpoint
from fdp_lite.nets import ImageEncoder
from fdp_lite.policies import PolicyConfig, make_policy
from fdp_lite.train import fit

IMG = (3, 84, 84)
CFG = PolicyConfig(obs_dim=4, action_dim=2, horizon=8, n_action_steps=4, width=64, depth=2, step_dim=16,
                   router_hidden=32, num_components=2, image_shape=IMG, image_features=32)


def colour_batch(b, generator, cfg=CFG):
    """Solid red or blue images (noisy, uint8); the action chunk is +0.8 for red, −0.8 for blue;
    the joints are noise, so only the image tells the action."""
    red = torch.rand(b, generator=generator) < 0.5
    rgb = torch.where(red[:, None], torch.tensor([200.0, 30.0, 30.0]), torch.tensor([30.0, 30.0, 200.0]))
    noise = torch.randn(b, cfg.n_obs_steps, *cfg.image_shape, generator=generator) * 10
    image = (rgb[:, None, :, None, None] + noise).clamp(0, 255).to(torch.uint8)
    action = torch.where(red, 0.8, -0.8)[:, None, None].expand(b, cfg.horizon, cfg.action_dim).clone()
    action += 0.05 * torch.randn(action.shape, generator=generator)
    obs = torch.randn(b, cfg.n_obs_steps, cfg.obs_dim, generator=generator)
    return {"obs": obs, "action": action, "image": image}


def mean_loss(policy, batch, draws=4):
    g = torch.Generator().manual_seed(123)
    with torch.no_grad():
        return sum(policy.compute_loss(batch, generator=g).item() for _ in range(draws)) / draws


def test_encoder_shapes_and_input_scaling():
    torch.manual_seed(0)
    enc = ImageEncoder(IMG, out_dim=16)
    x = torch.randint(0, 256, (5, *IMG), dtype=torch.uint8)
    y = enc(x)
    assert y.shape == (5, 16) and torch.isfinite(y).all()
    assert torch.allclose(enc(x.float() / 255), y, atol=1e-5)  # uint8 [0, 255] and float [0, 1] agree
    with pytest.raises(ValueError, match="image"):
        enc(torch.zeros(5, 3, 64, 64))


@pytest.mark.parametrize("kind", ["dp", "fdp"])
def test_image_policy_shapes(kind):
    torch.manual_seed(0)
    policy = make_policy(kind, CFG).eval()
    b = colour_batch(6, torch.Generator().manual_seed(0))
    To = CFG.n_obs_steps
    assert policy.cond_dim == To * (CFG.obs_dim + CFG.image_features)
    assert policy.features(b["obs"], b["image"]).shape == (6, policy.cond_dim)
    assert policy.sample(b["obs"], image=b["image"]).shape == (6, CFG.horizon, CFG.action_dim)
    assert policy.sample(b["obs"], sampler="ddpm", num_steps=5, image=b["image"].float() / 255).shape == (6, 8, 2)
    assert policy.predict_action(b["obs"], image=b["image"]).shape == (6, CFG.n_action_steps, CFG.action_dim)
    if kind == "fdp":  # the router sees the (detached) joint + image features
        w = policy.router(policy.features(b["obs"], b["image"]))
        assert w.shape == (6, CFG.num_components) and torch.allclose(w.sum(-1), torch.ones(6), atol=1e-5)


@pytest.mark.parametrize("kind", ["dp", "fdp"])
def test_a_few_training_steps_lower_the_loss(kind):
    """On 32 x 32 images (the encoder's code is the same at every size; 84 x 84 trains 7x slower)."""
    torch.manual_seed(0)
    cfg = CFG.replace(image_shape=(3, 32, 32))
    policy = make_policy(kind, cfg)
    start = [p.detach().clone() for p in policy.image_encoder.parameters()]
    held_out = colour_batch(64, torch.Generator().manual_seed(99), cfg)
    before = mean_loss(policy, held_out)
    result = fit(policy, lambda g: colour_batch(16, g, cfg), steps=30, lr=2e-3, warmup=3, progress=False)
    after = mean_loss(result.model, held_out)
    assert len(result.losses) == 30 and torch.isfinite(torch.tensor(result.losses)).all()
    assert after < 0.85 * before, (before, after)  # measured: ~1.1-1.2 → ~0.7-0.8 in 30 steps
    # the encoder is trained too: gradients reach it through the denoiser's condition
    assert all(p.grad is not None for p in result.model.image_encoder.parameters())
    assert any(not torch.equal(p, q) for p, q in zip(result.model.image_encoder.parameters(), start))


def test_bad_image_input_is_a_clear_error():
    policy = make_policy("dp", CFG)
    b = colour_batch(4, torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match=r"image: got shape \(4, 2, 3, 64, 64\), expected \(B=4, To=2, 3, 84, 84\)"):
        policy.sample(b["obs"], image=torch.zeros(4, 2, 3, 64, 64))
    with pytest.raises(ValueError, match=r"image: got shape \(4, 3, 84, 84\)"):
        policy.predict_action(b["obs"], image=b["image"][:, 0])
    with pytest.raises(ValueError, match=r"image: got shape \(3, 2, 3, 84, 84\), expected \(B=4"):
        policy.sample(b["obs"], image=b["image"][:3])
    with pytest.raises(ValueError, match=r"image: got None, expected an image history"):
        policy.sample(b["obs"])
    with pytest.raises(ValueError, match=r"batch\['image'\]: got None"):
        policy.compute_loss({"obs": b["obs"], "action": b["action"]})
    with pytest.raises(ValueError, match="NaN"):
        policy.sample(b["obs"], image=torch.full((4, 2, *IMG), float("nan")))
    plain = make_policy("dp", CFG.replace(image_shape=()))
    with pytest.raises(ValueError, match=r"image: got an image, expected None"):
        plain.sample(b["obs"], image=b["image"])
    for bad in [(84, 84), (3, 8, 8), 84]:
        with pytest.raises(ValueError, match="image_shape"):
            CFG.replace(image_shape=bad)


def test_images_are_off_by_default():
    cfg = PolicyConfig(obs_dim=4, action_dim=2)
    assert cfg.image_shape == () and cfg.to_dict()["image_shape"] == ()
    policy = make_policy("fdp", cfg)
    assert not hasattr(policy, "image_encoder") and policy.cond_dim == 2 * 4
    assert not any(k.startswith("image_encoder") for k in policy.state_dict())


@pytest.mark.parametrize("kind", ["dp", "fdp"])
def test_checkpoint_round_trip_with_the_image_encoder(tmp_path, kind):
    torch.manual_seed(0)
    policy = make_policy(kind, CFG)
    with torch.no_grad():
        for p in policy.image_encoder.parameters():
            p.add_(0.1 * torch.randn_like(p))
    loaded = load_checkpoint(save_checkpoint(tmp_path / "img.pt", policy), kind=kind)
    assert loaded.config == policy.config and loaded.config.image_shape == IMG  # the list in the file is a tuple again
    b = colour_batch(3, torch.Generator().manual_seed(1))
    policy.eval()
    assert torch.allclose(loaded.features(b["obs"], b["image"]), policy.features(b["obs"], b["image"]))
    a = loaded.sample(b["obs"], image=b["image"], generator=torch.Generator().manual_seed(5))
    c = policy.sample(b["obs"], image=b["image"], generator=torch.Generator().manual_seed(5))
    assert torch.allclose(a, c, atol=1e-6)


def test_evaluator_keeps_an_image_history():
    from fdp_lite.envs.arm import make_env
    from fdp_lite.evaluate import PolicyAgent

    try:
        env = make_env("cube-red")
        obs = env.reset(seed=0)
        frame = env.image_obs()
    except Exception as e:  # no OpenGL context here
        pytest.skip(f"rendering unavailable: {e}")
    assert frame.shape == IMG and frame.dtype.name == "uint8"
    cfg = CFG.replace(obs_dim=env.obs_dim, action_dim=env.action_dim)
    agent = PolicyAgent(make_policy("dp", cfg))
    agent.check(env, "cube-red")
    agent.reset(0, env, obs, 0)
    actions = agent.plan([0], {0: env})
    assert actions.shape == (1, cfg.n_action_steps, env.action_dim)
    agent.observe(0, env.step(actions[0, 0])[0])
    assert len(agent.images[0]) == cfg.n_obs_steps and agent.images[0][-1].shape == IMG
    with pytest.raises(ValueError, match="image_shape"):
        PolicyAgent(make_policy("dp", cfg.replace(image_shape=(3, 64, 64)))).check(env, "cube-red")
