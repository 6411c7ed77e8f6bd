"""What every policy shares: shapes, checks, normalization, the loss, sampling, action chunks.

A policy implements `output_fn(cond, **options)`, returning the function (x_t, t) -> its
denoiser's output for a batch of observation features `cond`, in the space `config.prediction`
names: ε ("epsilon") or the clean chunk x0 ("sample"). Samplers always take ε: `eps_fn` turns an
x0 prediction into the ε it implies at that step. Everything else is here.

Actions (config): `action_relative_to` makes chosen action dims relative to an observation dim
at the chunk's current step (e.g. joint targets minus the current joints); the policy learns and
samples the relative chunk, and `sample` adds the reference back, so callers always see absolute
actions. `binary_action_dims` are snapped to -1 / +1 when sampled. `obs_indices` picks the
observation dims the denoisers see.

Image observations (optional, off by default): with `config.image_shape = (3, 84, 84)` the policy
owns `image_encoder` (a small CNN) and takes an image history (B, To, 3, 84, 84), uint8 or float
in [0, 1], beside the joints: `compute_loss({"obs", "action", "image"})`, `sample(obs, image=...)`,
`predict_action(obs, image=...)`, `features(obs, image)`; the features are then
[normalized joints (To·Do), image features (To·image_features)].
"""
from contextlib import ExitStack

import torch
import torch.nn.functional as F
from torch import nn

from ..diffusion import NoiseSchedule
from ..nets import ConditionalUnet1D, FiLMResMLP, ImageEncoder
from ..normalizer import Normalizer


class Policy(nn.Module):
    kind = None

    def __init__(self, config):
        super().__init__()
        self.config = config
        self.schedule = NoiseSchedule(config.num_train_steps, config.beta_schedule, config.clip_sample)
        self.normalizer = Normalizer(config.obs_dim, config.action_dim)
        if config.image_shape:
            self.image_encoder = ImageEncoder(config.image_shape, config.image_features)

    # -- shapes and checks ------------------------------------------------------------
    @property
    def cond_dim(self):
        c = self.config
        return c.n_obs_steps * (len(c.obs_indices or range(c.obs_dim)) + (c.image_features if c.image_shape else 0))

    @property
    def device(self):
        return next(self.parameters()).device

    def check_obs(self, obs, name="obs"):
        c = self.config
        return self._checked(obs, name, {"To": c.n_obs_steps, "obs_dim": c.obs_dim})

    def check_action(self, action, name="action"):
        c = self.config
        return self._checked(action, name, {"H": c.horizon, "action_dim": c.action_dim})

    def check_image(self, image, name="image", batch=None):
        """An image history (B, To, C, H, W) as a tensor on the policy's device (uint8 stays uint8,
        anything else becomes float32), or a ValueError saying why not."""
        c = self.config
        expected = f"(B{'' if batch is None else '=' + str(batch)}, To={c.n_obs_steps}, " \
                   f"{', '.join(map(str, c.image_shape))})"
        if not c.image_shape:
            raise ValueError(f"{name}: got an image, expected None: this policy has no image encoder "
                             f"(config.image_shape is empty)")
        if image is None:
            raise ValueError(f"{name}: got None, expected an image history {expected}: this policy was "
                             f"built with image_shape={c.image_shape}")
        if not torch.is_tensor(image):
            try:
                image = torch.as_tensor(image)
            except Exception as e:
                raise ValueError(f"{name}: got {type(image).__name__}, expected a tensor or array {expected}") from e
        image = image.to(self.device) if image.dtype == torch.uint8 else image.to(self.device, torch.float32)
        if image.dim() != 5 or tuple(image.shape[1:]) != (c.n_obs_steps, *c.image_shape) or \
                (batch is not None and image.shape[0] != batch):
            raise ValueError(f"{name}: got shape {tuple(image.shape)}, expected {expected}")
        if image.dtype != torch.uint8:
            _check_finite(image, name)
        return image

    def _checked(self, x, name, dims):
        """x as a finite float tensor of shape (B, *dims.values()), or a ValueError saying why not."""
        x = _as_float(x, name, self.device)
        if x.dim() != 3 or tuple(x.shape[1:]) != tuple(dims.values()):
            expected = ", ".join(f"{k}={v}" for k, v in dims.items())
            raise ValueError(f"{name}: got shape {tuple(x.shape)}, expected (B, {expected})")
        _check_finite(x, name)
        return x

    def features(self, obs, image=None, image_name="image"):
        """Observation features the denoisers are conditioned on: normalized, flattened (B, To·Do);
        with an image encoder, the encoded image history (B, To, C, H, W) is appended:
        (B, To·(Do + image_features))."""
        state = self.normalizer.normalize(obs, "obs")
        if self.config.obs_indices:
            state = state[..., list(self.config.obs_indices)]
        state = state.flatten(1)
        if not self.config.image_shape and image is None:
            return state
        image = self.check_image(image, image_name, batch=obs.shape[0])
        encoded = self.image_encoder(image.flatten(0, 1)).view(obs.shape[0], -1)  # (B, To·F)
        return torch.cat([state, encoded], dim=-1)

    # -- denoiser plumbing ------------------------------------------------------------
    def make_denoiser(self, members=None, width=None):
        """The denoising network (`members` independent copies; `width`: the MLP's, default config.width)."""
        c = self.config
        if c.net == "mlp":
            return FiLMResMLP(c.horizon * c.action_dim, self.cond_dim, width or c.width, c.depth, c.step_dim, members)
        return ConditionalUnet1D(c.action_dim, self.cond_dim, c.unet_dims, c.kernel, c.step_dim, members)

    def run_denoiser(self, net, x, t, cond, **kwargs):
        """Apply a denoiser to x (B, H, Da); returns (B, H, Da) or (K, B, H, Da). `kwargs` go to
        the network (e.g. MoDE's routing generator)."""
        if self.config.net == "unet":
            return net(x, t, cond, **kwargs)
        y = net(x.flatten(-2), t, cond, **kwargs)
        return y.unflatten(-1, (self.config.horizon, self.config.action_dim))

    def output_fn(self, cond, **options):
        """(x_t, t) -> the denoiser's output (ε or x0, as config.prediction says) for features `cond`."""
        raise NotImplementedError

    def loss_output(self, x_t, t, cond, generator=None):
        """The denoiser's output in the training loss: what sampling uses, unless a policy draws
        randomness in training (MoDE's sampled routing), from `generator`."""
        return self.output_fn(cond)(x_t, t)

    def eps_fn(self, cond, **options):
        """(x_t, t) -> ε, the noise estimate the samplers take (from an x0 prediction if need be)."""
        f = self.output_fn(cond, **options)
        if self.config.prediction == "epsilon":
            return f
        return lambda x, t: self.schedule.eps_from_x0(x, f(x, t), t)

    def action_reference(self, obs):
        """(B, 1, Da): what relative action dims are relative to (the obs at the chunk's current
        step, To-1), 0 for absolute dims; None when every dim is absolute."""
        idx = self.config.action_relative_to
        if not idx:
            return None
        idx_t = torch.as_tensor([max(i, 0) for i in idx], device=obs.device)
        keep = torch.as_tensor([i >= 0 for i in idx], device=obs.device, dtype=obs.dtype)
        return (obs[:, -1, idx_t] * keep).unsqueeze(1)

    def relative(self, obs, action):
        """Absolute action chunks (B, H, Da) -> the chunks the denoiser learns (relative dims made relative)."""
        ref = self.action_reference(obs)
        return action if ref is None else action - ref

    def absolute(self, obs, action):
        """The inverse of `relative`, then binary dims snapped to -1 / +1: what `sample` returns."""
        ref = self.action_reference(obs)
        action = action if ref is None else action + ref
        dims = list(self.config.binary_action_dims)
        if dims:
            action = action.clone()
            action[..., dims] = torch.where(action[..., dims] >= 0, 1.0, -1.0)
        return action

    def aux_loss(self):
        """Extra loss terms from the last forward pass (e.g. MoE load balancing)."""
        return 0.0

    # -- the interface ------------------------------------------------------------------
    def compute_loss(self, batch, generator=None):
        """Algorithm 1's loss: ||ε − ε_θ(√ᾱ a + √(1−ᾱ) ε, o, t)||² on a batch {"obs", "action"}
        (and "image" (B, To, C, H, W) for a policy with an image encoder); with "sample"
        prediction the target is the clean chunk: ||a − x0_θ(...)||²."""
        for key in ("obs", "action"):
            if key not in batch:
                raise ValueError(f"batch: got keys {sorted(batch)}, expected 'obs' and 'action'")
        obs = self.check_obs(batch["obs"], "batch['obs']")
        action = self.check_action(batch["action"], "batch['action']")
        if obs.shape[0] != action.shape[0]:
            raise ValueError(f"batch: got {obs.shape[0]} observations and {action.shape[0]} actions, expected equal")
        x0 = self.normalizer.normalize(self.relative(obs, action), "action")
        noise = torch.randn(x0.shape, generator=generator, device=x0.device)
        t = torch.randint(0, self.schedule.num_train_steps, (x0.shape[0],), generator=generator, device=x0.device)
        cond = self.features(obs, batch.get("image"), "batch['image']")
        out = self.loss_output(self.schedule.q_sample(x0, t, noise), t, cond, generator)
        return F.mse_loss(out, noise if self.config.prediction == "epsilon" else x0) + self.aux_loss()

    @torch.no_grad()
    def sample(self, obs, sampler=None, num_steps=None, eta=0.0, generator=None, *, image=None, **options):
        """Action chunks (B, H, Da) in data units, by reverse diffusion (Algorithm 2).
        `image`: the image history (B, To, C, H, W), for a policy with an image encoder."""
        obs = self.check_obs(obs)
        c = self.config
        sampler = sampler or c.sampler
        num_steps = num_steps or (c.num_inference_steps if sampler == "ddim" else c.num_train_steps)
        x_T = torch.randn((obs.shape[0], c.horizon, c.action_dim), generator=generator, device=obs.device)
        cond = self.features(obs, image)
        with self.chunk(cond, self.schedule.timesteps(num_steps)):
            x0 = self.schedule.sample(self.eps_fn(cond, **options), x_T, sampler, num_steps, eta, generator)
        return self.absolute(obs, self.normalizer.unnormalize(x0, "action"))

    def chunk(self, cond, steps):
        """A context in which the denoisers compute once what every step of one chunk shares (for the
        FiLM MLPs: FiLM's part from the features `cond` and the step embeddings of `steps`)."""
        stack = ExitStack()
        for net in self.modules():
            if isinstance(net, FiLMResMLP):
                stack.enter_context(net.chunk(cond, steps))
        return stack

    def predict_action(self, obs_history, image=None, **options):
        """The executed slice chunk[To−1 : To−1+Ta] of a sampled chunk: (B, Ta, Da).
        `image`: the image history (B, To, C, H, W), for a policy with an image encoder."""
        c = self.config
        chunk = self.sample(obs_history, image=image, **options)
        return chunk[:, c.n_obs_steps - 1: c.n_obs_steps - 1 + c.n_action_steps]

    def num_params(self):
        return sum(p.numel() for p in self.parameters())


def _as_float(x, name, device):
    if not torch.is_tensor(x):
        try:
            x = torch.as_tensor(x, dtype=torch.float32)
        except Exception as e:
            raise ValueError(f"{name}: got {type(x).__name__}, expected a float tensor or array") from e
    return x.to(device=device, dtype=torch.float32)


def _check_finite(x, name):
    if not torch.isfinite(x).all():
        bad = (~torch.isfinite(x)).sum().item()
        raise ValueError(f"{name}: got {bad} NaN/inf values, expected finite values")
