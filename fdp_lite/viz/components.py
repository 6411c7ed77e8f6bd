"""Each FDP component's trajectory in meshcat: what every component plans alone, and what it does.

    policy = load_checkpoint("build/checkpoints/arm_fdp_s0.pt")
    env = make_env("cube-red", action_space=policy.config.action_space); env.reset(seed=0)
    chunks = components.component_chunks(policy, env, seed=0)  # label -> (H, Da) action chunk
    paths = components.component_paths(policy, env, chunks)     # label -> (H + 1, 3) hand path
    recs = components.component_rollouts(policy, "cube-red", 0)  # label -> Recording
    info = components.components_html(policy, "cube-red", 0, "build/components.html")

The labels are "component 0" .. "component K-1" (each component alone: `component=i`, weight 1)
and "all (composed)" (the router's composition, plain `sample`). Label i keeps colour
PATH_COLORS[i] (replay.py's order) on every page; with K + 1 > 8 labels the colours repeat.

`components_html` writes two offline pages:
  <out>                 the arm scene at reset(seed) (not animated) with the hand path of one
                        chunk sampled per label, from the same noise (torch seed `seed`);
  <out stem>_rollouts.html  one animation playing the K + 1 closed-loop rollouts from reset(seed)
                        one after the other (in label order), with each rollout's hand path.

`python -m fdp_lite render --checkpoint PATH --task NAME --components [--seed S] --out build/x.html`
writes both pages and prints each rollout's success.
"""
from collections import deque

import numpy as np
import torch

from .replay import _seed, check_out, record_rollout, replay_html

ALL_LABEL = "all (composed)"
CLOSE_CAMERA = (0.45, -0.5, 0.4)  # nearer than a replay's default: a chunk's hand path spans only ~10-20 cm


def component_labels(policy):
    """["component 0", ..., "component K-1", "all (composed)"] for an FDP policy."""
    return [f"component {i}" for i in range(_check_fdp(policy).num_components)] + [ALL_LABEL]


def component_chunks(policy, env, seed=0):
    """One action chunk per label, sampled from `env`'s current (just reset) state.

    The observation history is the current observation repeated To times (as at an episode's
    start); every sample draws its noise from a fresh torch generator seeded with `seed`, so the
    chunks differ only by the components used. Returns label -> (H, Da) numpy chunk, absolute
    actions in the env's action space.
    """
    _check_fdp(policy)
    _check_env(policy, env)
    seed = _seed(seed)
    c = policy.config
    obs = torch.as_tensor(np.stack([np.asarray(env.observation(), np.float32)] * c.n_obs_steps)[None],
                          device=policy.device)
    extra = {}  # the image history only for image policies
    if tuple(getattr(c, "image_shape", ()) or ()):
        extra["image"] = torch.as_tensor(np.stack([env.image_obs()] * c.n_obs_steps)[None], device=policy.device)
    policy.eval()
    chunks = {}
    for i, label in enumerate(component_labels(policy)):
        options = {} if label == ALL_LABEL else {"component": i}
        generator = torch.Generator(device=policy.device).manual_seed(seed)
        with torch.no_grad():
            chunk = policy.sample(obs, generator=generator, **extra, **options)
        chunks[label] = chunk[0].cpu().numpy()
    return chunks


def component_paths(policy, env, chunks):
    """label -> the hand path (H + 1, 3) a chunk asks for: `env.ee_pos()` (where the hand is now)
    followed by env.hand_path(chunk). The whole chunk is drawn, its first To-1 steps included
    (those are the past steps that receding-horizon execution skips)."""
    _check_env(policy, env)
    if not isinstance(chunks, dict) or not chunks:
        raise ValueError(f"chunks: got {type(chunks).__name__}, expected a dict label -> (H, Da) chunk "
                         "(from component_chunks)")
    here = np.asarray(env.ee_pos(), dtype=float).reshape(1, 3)
    return {label: np.concatenate([here, env.hand_path(np.asarray(chunk))]) for label, chunk in chunks.items()}


def component_rollouts(policy, task, seed=0, max_steps=None):
    """One closed-loop episode per label in make_env(task) from reset(seed): each component alone,
    then the composition. Receding horizon as evaluate.PolicyAgent does it (a To-step observation
    history, the Ta executed actions of each chunk, then a new chunk), sampling noise from a torch
    generator seeded with `seed` for every rollout. Stops at done or after `max_steps` control
    steps (default: the env's max_steps). Returns label -> Recording (qpos per control step,
    hand path, success).
    """
    from ..envs.arm import make_env
    from ..envs.registry import check_task
    from ..evaluate import PolicyAgent

    labels = component_labels(policy)
    check_task(task)
    seed = _seed(seed)
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer))
                                  or max_steps < 1):
        raise ValueError(f"max_steps: got {max_steps!r}, expected an integer >= 1 or None")
    env = make_env(task, seed=seed, action_space=policy.config.action_space)
    recordings = {}
    for i, label in enumerate(labels):
        agent = PolicyAgent(policy, seed, options={} if label == ALL_LABEL else {"component": i})
        agent.check(env, task)
        recordings[label] = _rollout(env, agent, task, seed, max_steps)
    return recordings


def components_html(policy, task, seed=0, out="build/components.html", max_steps=None):
    """Write the two pages described in the module docstring: <out> (one sampled chunk's hand
    path per label, over the scene at reset(seed)) and <out stem>_rollouts.html (the K + 1
    rollouts, animated one after the other, each with its hand path), label i in PATH_COLORS[i].

    Returns a dict: labels, paths (label -> sampled hand path (H + 1, 3)), chunks (label ->
    (H, Da)), rollout_paths (label -> (T + 1, 3)), colors (label -> rgb), success (label -> bool),
    steps (label -> control steps), recordings (label -> Recording), files ([<out>, rollouts page]).
    """
    from ..envs.arm import make_env
    from ..envs.registry import check_task

    labels = component_labels(policy)
    check_task(task)
    seed = _seed(seed)
    out = check_out(out)
    rollouts_out = check_out(out.with_name(f"{out.stem}_rollouts.html"))

    env = make_env(task, seed=seed, action_space=policy.config.action_space)
    env.reset(seed=seed)
    chunks = component_chunks(policy, env, seed)
    paths = component_paths(policy, env, chunks)
    still = record_rollout(env, None, task=task, seed=seed, max_steps=0)  # no step: the reset state alone
    replay_html(still, out, paths=paths, play=False, camera=CLOSE_CAMERA)
    colors = replay_html.last["colors"]

    recs = component_rollouts(policy, task, seed, max_steps)
    rollout_paths = {label: r.ee_path for label, r in recs.items()}
    replay_html(list(recs.values()), rollouts_out, paths=rollout_paths)
    assert replay_html.last["colors"] == colors  # same labels in the same order: same colours
    return {"labels": labels, "paths": paths, "chunks": chunks, "rollout_paths": rollout_paths,
            "colors": colors, "success": {k: r.success for k, r in recs.items()},
            "steps": {k: r.steps for k, r in recs.items()}, "recordings": recs,
            "frames": replay_html.last["frames"], "fps": replay_html.last["fps"], "files": [out, rollouts_out]}


def components_command(args):
    """`python -m fdp_lite render --checkpoint PATH --task NAME --components [--seed S] --out build/x.html`."""
    from ..checkpoint import load_checkpoint
    from ..envs.registry import check_task

    check_task(args.task)
    seed = _seed(args.seed, "--seed")
    out = check_out(args.out, "--out")
    try:
        policy = load_checkpoint(args.checkpoint)
    except FileNotFoundError as e:
        raise ValueError(f"--checkpoint: got {args.checkpoint!r}, expected an existing checkpoint file") from e
    info = components_html(policy, args.task, seed, out)
    chunks_page, rollouts_page = info["files"]
    print(f"{chunks_page}: one sampled chunk's hand path per label ({len(info['labels'])} labels; task {args.task}, "
          f"seed {seed}), {chunks_page.stat().st_size / 1e6:.1f} MB")
    print(f"{rollouts_page}: the {len(info['labels'])} rollouts one after the other, {info['frames']} frames at "
          f"{info['fps']} fps, {rollouts_page.stat().st_size / 1e6:.1f} MB")
    for label in info["labels"]:
        rgb = tuple(round(c, 2) for c in info["colors"][label])
        print(f"{label}: success {info['success'][label]}, {info['steps'][label]} steps, path rgb{rgb}")
    return 0


# ---------------------------------------------------------------- helpers


def _check_fdp(policy):
    kind = getattr(policy, "kind", None)
    if kind != "fdp" or not hasattr(policy, "num_components"):
        raise ValueError(f"policy: got a {kind!r} policy, expected an FDP ('fdp') checkpoint (only FDP has "
                         "components to show one by one; train one with `python -m fdp_lite train --policy fdp`)")
    return policy


def _check_env(policy, env):
    c = policy.config
    space = getattr(c, "action_space", "joint")
    if getattr(env, "action_space", "joint") != space or env.action_dim != c.action_dim or env.obs_dim != c.obs_dim:
        raise ValueError(f"env: got an env with obs_dim {env.obs_dim}, action_dim {env.action_dim}, action space "
                         f"{getattr(env, 'action_space', 'joint')!r}, expected the policy's obs_dim {c.obs_dim}, "
                         f"action_dim {c.action_dim}, action space {space!r} (make_env(task, action_space="
                         f"{space!r}))")


def _rollout(env, agent, task, seed, max_steps):
    """One episode from env.reset(seed): a chunk from `agent` whenever the last one's actions are
    spent, every new observation added to its history; recorded by record_rollout."""
    agent.reset(0, env, env.reset(seed=seed))
    queue = deque()

    def act(_):
        if not queue:
            queue.extend(agent.plan([0], {0: env})[0])  # (Ta, Da)
        return queue.popleft()

    return record_rollout(_Observed(env, lambda obs: agent.observe(0, obs)), act, task=task, seed=seed,
                          max_steps=max_steps)


class _Observed:
    """`env`, whose step() also hands each new observation to `observe`."""

    def __init__(self, env, observe):
        self._env, self._observe = env, observe

    def __getattr__(self, name):
        return getattr(self._env, name)

    def step(self, action):
        obs, success, done, info = self._env.step(action)
        self._observe(obs)
        return obs, success, done, info
