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
from .envs import resolve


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
    """The expert's episode of `task` (an arm or a MetaWorld task) from env seed `seed`, and FDP's
    router weights at each of its steps (on the To-step observation history, the first frame
    repeated at the start): {"weights" (T, K), "phases" [T names], "obs" (T, To, Do), "success"}."""
    suite = resolve([task])[0]
    env = suite.make_env(task, seed=seed, action_space=policy.config.action_space)
    ep = record_episode(env, suite.make_expert(task, seed=seed), seed)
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


def mutual_information(top, phases):
    """How much the router's top component says about the expert's phase (or any other label per
    step, e.g. the task): the plug-in estimate of I(top; phase) in nats from the counts of (top
    component, phase) over steps, and the same divided by the phase entropy H(phase) (0: nothing;
    1: the top component names the phase). {"nats", "fraction", "steps"}."""
    top, phases = np.asarray(top), np.asarray(phases)
    if top.ndim != 1 or top.shape != phases.shape or len(top) == 0:
        raise ValueError(f"top, phases: got shapes {top.shape} and {phases.shape}, expected one top component and "
                         f"one phase per step (equal, non-empty)")
    a, b = np.unique(top, return_inverse=True)[1], np.unique(phases, return_inverse=True)[1]
    joint = np.zeros((a.max() + 1, b.max() + 1))
    np.add.at(joint, (a, b), 1.0)
    joint /= joint.sum()
    outer = joint.sum(1, keepdims=True) * joint.sum(0, keepdims=True)
    nz = joint > 0
    mi = float((joint[nz] * np.log(joint[nz] / outer[nz])).sum())
    pb = joint.sum(0)
    h = float(-(pb * np.log(pb)).sum())
    return {"nats": mi, "fraction": mi / h if h > 0 else 0.0, "steps": int(len(top))}


def usage_profile(traces):
    """Each component's mean router weight in each (task, phase) of expert episodes: (keys, (K, F)),
    keys the F "task/phase" names in order of appearance. `traces`: {task: [router_trace(...), ...]}."""
    sums = {}
    for task, runs in traces.items():
        for tr in runs:
            for w, p in zip(tr["weights"], tr["phases"]):
                s = sums.setdefault(f"{task}/{p}", [0.0, 0])
                s[0], s[1] = s[0] + np.asarray(w, np.float64), s[1] + 1
    keys = list(sums)
    return keys, np.stack([sums[k][0] / sums[k][1] for k in keys], axis=1)


def matched_similarity(a, b):
    """Whether two FDPs' components play the same roles: the components of `b` matched to those of
    `a` (a permutation) so the mean correlation of their profiles (rows of (K, F) arrays, e.g.
    usage_profile or a masking matrix's drops) is highest. {"matched": that mean, "permutation":
    b's component for each of a's, "chance": the mean over every permutation} (K! of them)."""
    from itertools import permutations

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.ndim != 2 or a.shape != b.shape or a.shape[0] > 8:
        raise ValueError(f"a, b: got shapes {a.shape} and {b.shape}, expected two equal (K, F) profiles, K <= 8")
    za, zb = ((x - x.mean(1, keepdims=True)) / (x.std(1, keepdims=True) + 1e-12) for x in (a, b))
    corr = za @ zb.T / a.shape[1]  # (K, K): corr[i, j] between a's component i and b's j
    k = a.shape[0]
    scores = {p: float(np.mean(corr[np.arange(k), list(p)])) for p in permutations(range(k))}
    best = max(scores, key=scores.get)
    return {"matched": scores[best], "permutation": list(best), "chance": float(np.mean(list(scores.values())))}
