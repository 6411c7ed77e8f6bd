"""What FDP's components and router do (notebook 08).

    sims, steps = component_similarity(policy, obs)   # (S, K, K): cosine similarity of the ε_i at each DDIM level
    trace = router_trace(policy, "cube-red", seed)    # the router's weights along an expert episode, with its phases
    phase_entropy(trace)                              # {phase: mean entropy of the weights} (nats)

The router sees the observation only, so its weights along an episode can be read on the
scripted expert's own episode (the states a good policy visits), where every step has a phase
(fdp_lite.envs.PHASES: approach, grasp, carry, place, hold).
"""
import numpy as np
import torch
import torch.nn.functional as F

from .data.collection import record_episode
from .envs import make_env, make_expert


@torch.no_grad()
def component_similarity(policy, obs, seed=0):
    """Pairwise cosine similarity of the components' ε predictions along DDIM sampling from
    observations `obs` (N, To, Do): (S, K, K) for the S levels (averaged over the N chunks), and
    the S steps t. The chain follows the composed ε (the policy's own sampling)."""
    obs = policy.check_obs(obs)
    c = policy.config
    cond = policy.features(obs)
    composed = policy.eps_fn(cond)
    sims, steps = [], []

    def traced(x, t):
        e = F.normalize(policy.component_eps(x, t, cond).flatten(2), dim=-1)  # (K, N, H·Da), unit length
        sims.append(torch.einsum("ind,jnd->nij", e, e).mean(0))
        steps.append(int(t))
        return composed(x, t)

    x_T = torch.randn((obs.shape[0], c.horizon, c.action_dim), generator=torch.Generator().manual_seed(seed))
    policy.schedule.sample(traced, x_T, "ddim", c.num_inference_steps)
    return torch.stack(sims).cpu().numpy(), steps


@torch.no_grad()
def router_trace(policy, task, seed):
    """The expert's episode of `task` from env seed `seed`, and FDP's router weights at each of
    its steps (on the To-step observation history, the first frame repeated at the start):
    {"weights" (T, K), "phases" [T names], "obs" (T, To, Do), "success"}."""
    env = make_env(task, seed=seed, action_space=policy.config.action_space)
    ep = record_episode(env, make_expert(task, seed=seed), seed)
    to = policy.config.n_obs_steps
    idx = np.clip(np.arange(len(ep["obs"]))[:, None] + np.arange(-(to - 1), 1)[None, :], 0, None)
    obs = torch.as_tensor(ep["obs"][idx], dtype=torch.float32, device=policy.device)
    return {"weights": policy.weights(obs).cpu().numpy(), "phases": ep["phases"], "obs": obs.cpu().numpy(),
            "success": ep["success"]}


def entropy(weights):
    """The entropy (nats) of each row of router weights (…, K); log K is uniform, 0 one-hot."""
    w = np.clip(np.asarray(weights, np.float64), 1e-12, None)
    return -(w * np.log(w)).sum(-1)


def phase_entropy(trace):
    """{phase: mean weight entropy over the trace's steps in that phase}, phases in episode order."""
    h, phases = entropy(trace["weights"]), np.asarray(trace["phases"])
    return {p: float(h[phases == p].mean()) for p in dict.fromkeys(trace["phases"])}
