"""fdp_lite policies on the 2D worlds: the glue between `toy2d` / `tasks2d` and `fdp_lite.policies`.

The 2D worlds know no learner; this module does. A 2D point is a policy's action chunk of one
action (horizon = 1, action_dim = 2):

- on `toy2d`'s unconditional distributions there is no observation (obs_dim = 0):
  `points_batch_fn` turns points into training batches for `fdp_lite.train.fit`, and
  `policy_eps_fn` turns a trained policy back into an `eps_fn(x (N, 2), t)` for toy2d's samplers;
- on `tasks2d`'s conditional task the observation is one number c: `task_config` is the
  PolicyConfig for it, and `energy_scores` measures a policy's samples against exact ones.

    result = fit(make_policy("dp", config), policy2d.points_batch_fn(points, 256), steps=2000)
    eps_fn = policy2d.policy_eps_fn(result.ema)
    scores = policy2d.energy_scores(fdp_policy)      # {"grid", "per_obs", "mean"}
"""
import torch

from . import tasks2d
from .policies import PolicyConfig
from .tasks2d import check_obs_value
from .toy2d import energy_distance
from .toy2d.checks import as_points, check_count

__all__ = ["points_batch_fn", "policy_eps_fn", "task_config", "energy_scores"]


# ----------------------------------------------------------------------------------------------
# toy2d: a 2D point is a one-step action chunk with no observation
# ----------------------------------------------------------------------------------------------
def points_batch_fn(points, batch_size):
    """batch_fn(generator) for `fdp_lite.train.fit`: random rows of `points` (N, 2) as a policy batch
    {"obs": (B, 1, 0), "action": (B, 1, 2)} (no observation, a chunk of one action)."""
    points = as_points(points, "points")
    batch_size = check_count(batch_size, "batch_size")

    def batch_fn(generator):
        idx = torch.randint(0, points.shape[0], (batch_size,), generator=generator)
        return {"obs": torch.zeros(batch_size, 1, 0), "action": points[idx][:, None, :]}

    return batch_fn


def policy_eps_fn(policy):
    """eps_fn(x (N, 2), t) of an unconditional 2D policy (obs_dim=0, horizon=1, action_dim=2)."""
    c = getattr(policy, "config", None)
    if c is None or (c.obs_dim, c.horizon, c.action_dim) != (0, 1, 2):
        got = None if c is None else f"obs_dim={c.obs_dim}, horizon={c.horizon}, action_dim={c.action_dim}"
        raise ValueError(f"policy: got {got}, expected an unconditional 2D policy (obs_dim=0, horizon=1, action_dim=2)")
    norm = policy.normalizer
    if not (torch.all(norm.action_scale == 1) and torch.all(norm.action_offset == 0)):
        raise ValueError("policy: got a fitted action normalizer, expected the identity "
                         "(2D toy data already lies in [-1, 1])")
    inner = policy.eps_fn(torch.zeros(1, 0))
    return lambda x, t: inner(x[:, None, :], t)[:, 0, :]


# ----------------------------------------------------------------------------------------------
# tasks2d: one observation number c, an action point a
# ----------------------------------------------------------------------------------------------
def task_config(**overrides):
    """The PolicyConfig for `tasks2d`: To = H = Ta = 1, a small FiLM MLP (width 64, depth 2, step
    embedding 32), K = 4 components, a router of width 64. Any field can be overridden."""
    base = dict(obs_dim=tasks2d.OBS_DIM, action_dim=tasks2d.ACTION_DIM, n_obs_steps=1, horizon=1, n_action_steps=1,
                net="mlp", width=64, depth=2, step_dim=32, router_hidden=64, num_components=4,
                num_experts=4, top_k=2)
    base.update(overrides)
    return PolicyConfig(**base)


def energy_scores(policy, grid=None, n=256, seed=0, **sample_options):
    """Energy distance between a policy's samples and exact samples of `tasks2d`'s p(a | c), over a grid of c.

    `policy`: anything with `sample(obs, generator=..., **options)` returning (N, 1, 2) (every
    fdp_lite policy), or a callable `f(c, n, generator) -> (n, 2)` (e.g. `tasks2d.gaussian_baseline`).
    `grid`: observations (default `tasks2d.obs_grid(8)`); n samples per observation; `sample_options`
    go to `policy.sample` (e.g. component=0). Deterministic for a given seed.

    Returns {"grid": [c...], "per_obs": [energy distance per c], "mean": their mean}. The energy
    distance (`fdp_lite.toy2d.energy_distance`, unbiased) is 0 in expectation for a perfect policy.
    """
    grid = tasks2d.obs_grid(8) if grid is None else [check_obs_value(c, f"grid[{i}]") for i, c in enumerate(grid)]
    if not grid:
        raise ValueError("grid: got an empty sequence, expected at least one observation c in [-1, 1]")
    n = check_count(n)
    if n < 2:
        raise ValueError(f"n: got {n}, expected at least 2 samples per observation")
    has_sample = hasattr(policy, "sample") and hasattr(policy, "config")
    if not has_sample and not callable(policy):
        raise ValueError(f"policy: got {type(policy).__name__}, expected a policy with .sample "
                         "or a callable f(c, n, generator)")
    gen_model = torch.Generator().manual_seed(seed)
    gen_exact = torch.Generator().manual_seed(seed + 1)
    per_obs = []
    for c in grid:
        if has_sample:
            x = policy.sample(tasks2d.obs_tensor([c], repeat=n), generator=gen_model, **sample_options).reshape(n, -1)
        else:
            x = torch.as_tensor(policy(c, n, gen_model), dtype=torch.float32).reshape(n, -1)
        if x.shape != (n, 2):
            raise ValueError(f"policy: got samples of shape {tuple(x.shape)} per observation, expected ({n}, 2)")
        per_obs.append(energy_distance(x.float().cpu(), tasks2d.sample_given(c, n, gen_exact)))
    return {"grid": grid, "per_obs": per_obs, "mean": sum(per_obs) / len(per_obs)}
