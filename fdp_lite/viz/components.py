"""Each FDP component's trajectory in meshcat: what every component plans alone, and what it does.

    policy = load_checkpoint("build/checkpoints/arm_fdp_s0.pt")
    env = make_env("cube-red", action_space=policy.config.action_space); env.reset(seed=0)
    chunks = components.component_chunks(policy, env, seed=0)  # label -> (H, Da) action chunk
    paths = components.component_paths(policy, env, chunks)     # label -> (H + 1, 3) hand path
    recs = components.component_rollouts(policy, "cube-red", 0)  # label -> Recording (replay.record_policy)
    info = components.components_html(policy, "cube-red", 0, "build/components.html")

The labels are "component 0" .. "component K-1" (each component alone: `component=i`, weight 1)
and "all (composed)" (the router's composition, plain `sample`). Label i keeps colour
PATH_COLORS[i] (replay.py's order) on every page; with K + 1 > 8 labels the colours repeat.

`components_html` writes two offline pages:
  <out>                 the task's scene at reset(seed) (not animated) with the hand path of one
                        chunk sampled per label, from the same noise (torch seed `seed`);
  <out stem>_rollouts.html  one animation playing the K + 1 closed-loop rollouts from reset(seed)
                        one after the other (in label order), with each rollout's hand path.

`python -m fdp_lite render --checkpoint PATH --task NAME --components [--seed S] --out PATH.html`
writes both pages and prints each rollout's success (fdp_lite.cli).
"""
import numpy as np
import torch

from ..envs import suite_of_task
from .replay import check_out, check_seed, record_policy, record_rollout, replay_html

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
    seed = check_seed(seed)
    c = policy.config
    obs = torch.as_tensor(np.stack([np.asarray(env.observation(), np.float32)] * c.n_obs_steps)[None],
                          device=policy.device)
    extra = {}  # the image history only for image policies
    if tuple(getattr(c, "image_shape", ()) or ()):
        extra["image"] = torch.as_tensor(np.stack([env.image_obs()] * c.n_obs_steps)[None], device=policy.device)
    policy.eval()
    chunks = {}
    for i, label in enumerate(component_labels(policy)):
        options = _options(i, label)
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


def component_rollouts(policy, task, seed=0, max_steps=None, env=None):
    """One closed-loop episode per label in `env` (an environment of `task` in the policy's action
    space, reset here; default: one is built) from reset(seed): each component alone,
    then the composition (replay.record_policy with options {"component": i}, then none: the
    receding horizon of evaluate.PolicyAgent, noise from a torch generator seeded with `seed` for
    every rollout). Stops at done or after `max_steps` control steps (default: the env's
    max_steps). Returns label -> Recording (qpos per control step, hand path, success).
    """
    if env is None:  # one env for every rollout
        env = suite_of_task(task).make_env(task, policy.config.action_space)
    return {label: record_policy(policy, task, seed, options=_options(i, label), max_steps=max_steps, env=env)
            for i, label in enumerate(component_labels(policy))}


def components_html(policy, task, seed=0, out="build/components.html", max_steps=None, suite=None):
    """Write the two pages described in the module docstring: <out> (one sampled chunk's hand
    path per label, over the scene at reset(seed)) and <out stem>_rollouts.html (the K + 1
    rollouts, animated one after the other, each with its hand path), label i in PATH_COLORS[i].

    Returns a dict: labels, paths (label -> sampled hand path (H + 1, 3)), chunks (label ->
    (H, Da)), rollout_paths (label -> (T + 1, 3)), colors (label -> rgb), success (label -> bool),
    steps (label -> control steps), recordings (label -> Recording), files ([<out>, rollouts page]).
    `suite`: the task's Suite, when the caller has resolved it.
    """
    labels = component_labels(policy)
    seed = check_seed(seed)
    out = check_out(out)
    rollouts_out = check_out(out.with_name(f"{out.stem}_rollouts.html"))

    env = suite_of_task(task, suite).make_env(task, policy.config.action_space)  # the task checked once, here
    env.reset(seed=seed)
    chunks = component_chunks(policy, env, seed)
    paths = component_paths(policy, env, chunks)
    still = record_rollout(env, None, task=task, seed=seed, max_steps=0)  # no step: the reset state alone
    chunks_page = replay_html(still, out, paths=paths, play=False, camera=CLOSE_CAMERA)

    recs = component_rollouts(policy, task, seed, max_steps, env)
    rollout_paths = {label: r.ee_path for label, r in recs.items()}
    rollouts_page = replay_html(list(recs.values()), rollouts_out, paths=rollout_paths)
    assert rollouts_page.colors == chunks_page.colors  # same labels in the same order: same colours
    return {"labels": labels, "paths": paths, "chunks": chunks, "rollout_paths": rollout_paths,
            "colors": chunks_page.colors, "success": {k: r.success for k, r in recs.items()},
            "steps": {k: r.steps for k, r in recs.items()}, "recordings": recs,
            "frames": rollouts_page.frames, "fps": rollouts_page.fps, "files": [out, rollouts_out]}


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


def _options(i, label):
    """The sample / predict_action options of label i: {"component": i}, none for the composition."""
    return {} if label == ALL_LABEL else {"component": i}
