"""A 2D "policy" problem whose action distribution is multimodal and changes with the observation.

The observation is one number c ∈ [-1, 1] (think: where an object sits on a line); the action is a
point a ∈ R² (think: where to reach). Given c, the action is drawn from a mixture of Gaussians with
standard deviation `STD` = 0.05 whose arrangement depends on c, in two regimes:

- **ring** (c < 0): four equally likely modes on a circle of radius 0.6, rotated by the angle
  (π/4)(c + 1): a "+" at c = -1, turning towards an "×" as c approaches 0;
- **pair** (c ≥ 0): two equally likely modes at (±(0.2 + 0.4 c), 0.3 - 0.6 c): close together and
  high at c = 0, far apart and low at c = 1.

So a policy must be multimodal, must move its modes with the observation, and changes behaviour
abruptly at c = 0: something an observation-conditioned router can specialise on. Every mode
centre lies within 0.6 of 0 in each coordinate, so actions stay inside the policies' [-1, 1]
action box (8 standard deviations of margin) and the identity normalizer is the right one.

Shapes follow the course's policy convention with To = 1 observation step and an action chunk of
H = 1: `sample` returns obs (n, 1, 1) and action (n, 1, 2); `sample_given` returns exact
conditional samples as points (n, 2), the format of `fdp_lite.toy2d.energy_distance`.

This module is the world only; it knows no learner. `fdp_lite.policy2d` holds the policy side:

    obs, action = tasks2d.sample(512, generator)
    result = fit(make_policy("fdp", policy2d.task_config()), tasks2d.batch_fn(256), steps=2000)
    policy2d.energy_scores(result.ema)["mean"]   # mean energy distance over an observation grid
"""
import math

import torch

from .toy2d.checks import check_count

OBS_DIM = 1  # Do: the observation is one number c
ACTION_DIM = 2  # Da: the action is a point in the plane
STD = 0.05  # standard deviation of every mode
RADIUS = 0.6  # radius of the ring regime
REGIMES = ("ring", "pair")

__all__ = ["OBS_DIM", "ACTION_DIM", "STD", "RADIUS", "REGIMES", "regime", "modes", "sample", "sample_given",
           "obs_tensor", "obs_grid", "batch_fn", "gaussian_baseline"]


# ----------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------
def _generator(generator, name="generator"):
    if generator is not None and not isinstance(generator, torch.Generator):
        raise ValueError(f"{name}: got {type(generator).__name__}, expected a torch.Generator or None")
    return generator


def check_obs_value(obs_value, name="obs_value"):
    """One observation c as a float: a number, or a tensor/array with one element of shape
    (), (1,), (1, 1) or (1, 1, 1) (the (To=1, Do=1) observation of one sample, with or without batch)."""
    if isinstance(obs_value, bool):
        raise ValueError(f"{name}: got a bool, expected a number c in [-1, 1]")
    if isinstance(obs_value, (int, float)):
        c = float(obs_value)
    else:
        try:
            t = torch.as_tensor(obs_value, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError):
            raise ValueError(f"{name}: got {type(obs_value).__name__}, expected a number c in [-1, 1] "
                             "(or a tensor of shape (), (1,), (1, 1) or (1, 1, 1))") from None
        if t.numel() != 1 or t.dim() > 3:
            raise ValueError(f"{name}: got shape {tuple(t.shape)}, expected one observation: a number c in [-1, 1] "
                             "or a tensor of shape (), (1,), (1, 1) or (1, 1, 1); for a batch, call once per value")
        c = float(t.reshape(()))
    if not math.isfinite(c) or not -1.0 <= c <= 1.0:
        raise ValueError(f"{name}: got {c!r}, expected a number c in [-1, 1]")
    return c


# ----------------------------------------------------------------------------------------------
# the task
# ----------------------------------------------------------------------------------------------
def regime(obs_value):
    """'ring' for c < 0, 'pair' for c ≥ 0."""
    return "ring" if check_obs_value(obs_value) < 0 else "pair"


def modes(obs_value):
    """The mode centres of p(a | c): a (4, 2) tensor in the ring regime, (2, 2) in the pair regime."""
    c = check_obs_value(obs_value)
    if c < 0:
        angle = math.pi / 4 * (c + 1) + torch.arange(4, dtype=torch.float64) * (math.pi / 2)
        return (RADIUS * torch.stack([angle.cos(), angle.sin()], dim=1)).float()
    dx, y = 0.2 + 0.4 * c, 0.3 - 0.6 * c
    return torch.tensor([[-dx, y], [dx, y]], dtype=torch.float32)


def _modes_batch(c):
    """Mode centres for a batch of observations c (n,): (n, 4, 2), the pair regime repeating its two modes."""
    angle = math.pi / 4 * (c[:, None] + 1) + torch.arange(4, dtype=c.dtype) * (math.pi / 2)
    ring = RADIUS * torch.stack([angle.cos(), angle.sin()], dim=-1)
    dx, y = 0.2 + 0.4 * c, 0.3 - 0.6 * c
    sign = torch.tensor([-1.0, 1.0, -1.0, 1.0], dtype=c.dtype)
    pair = torch.stack([sign * dx[:, None], y[:, None].expand(-1, 4)], dim=-1)
    return torch.where((c < 0)[:, None, None], ring, pair)


def _draw(c, generator):
    """One action per observation c (n,): a uniformly chosen mode plus N(0, STD² I) noise: (n, 2)."""
    n = c.shape[0]
    pick = torch.randint(0, 4, (n,), generator=generator)  # 4 equally likely slots (2 × 2 in the pair regime)
    centre = _modes_batch(c)[torch.arange(n), pick]
    return centre + STD * torch.randn(n, 2, generator=generator)


def sample(n, generator=None):
    """n (observation, action) pairs: c ~ Uniform[-1, 1], a ~ p(a | c).

    Returns obs (n, To=1, Do=1) and action (n, H=1, Da=2), float32.
    """
    n, generator = check_count(n), _generator(generator)
    c = 2 * torch.rand(n, generator=generator) - 1
    return c.view(n, 1, 1), _draw(c, generator).view(n, 1, 2)


def sample_given(obs_value, n, generator=None):
    """n exact samples of p(a | c) for one observation c, as points (n, 2)."""
    c = check_obs_value(obs_value)
    n, generator = check_count(n), _generator(generator)
    return _draw(torch.full((n,), c), generator)


def gaussian_baseline(obs_value, n, generator=None):
    """n samples of the single Gaussian with the mean and covariance of p(a | c): (n, 2).

    A unimodal policy at its best; any model of the modes should beat it."""
    c = check_obs_value(obs_value)
    n, generator = check_count(n), _generator(generator)
    m = modes(c).double()
    mean = m.mean(0)
    d = m - mean
    cov = d.T @ d / len(m) + STD**2 * torch.eye(2, dtype=torch.float64)
    z = torch.randn(n, 2, generator=generator, dtype=torch.float64)
    return (mean + z @ torch.linalg.cholesky(cov).T).float()


def obs_tensor(values, repeat=1):
    """A batch of observations (len(values)·repeat, To=1, Do=1) from numbers c, each repeated `repeat` times."""
    if isinstance(values, (int, float)) and not isinstance(values, bool):
        values = [values]
    cs = [check_obs_value(v, f"values[{i}]") for i, v in enumerate(values)]
    if not cs:
        raise ValueError("values: got an empty sequence, expected at least one observation c in [-1, 1]")
    repeat = check_count(repeat, "repeat")
    return torch.tensor(cs, dtype=torch.float32).repeat_interleave(repeat).view(-1, 1, 1)


def obs_grid(n=8):
    """n observations: the centres of n equal cells of [-1, 1] (for n = 8: ±0.125, ±0.375, ...)."""
    n = check_count(n)
    return [-1 + (2 * i + 1) / n for i in range(n)]


def batch_fn(batch_size=256):
    """A `batch_fn(generator) -> {"obs", "action"}` for `fdp_lite.train.fit`, drawing fresh samples each step."""
    batch_size = check_count(batch_size, "batch_size")

    def draw(generator=None):
        obs, action = sample(batch_size, generator)
        return {"obs": obs, "action": action}

    return draw
