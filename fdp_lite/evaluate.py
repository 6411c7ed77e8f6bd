"""Success rates on the arm tasks, with 95% Wilson intervals, evaluated in batch.

    result = evaluate(policy, "cube-red", episodes=40, seed=1000)    # a fdp_lite Policy
    result = evaluate("expert", "cube-red", episodes=40, seed=1000)  # the scripted experts

`evaluate` runs the N episodes' environments in lockstep: episode i is `make_env(task)` (or, for
a MetaWorld task, `fdp_lite.envs.metaworld_suite.MetaWorldEnv(task)`) reset
with seed + i, and every control chunk makes ONE policy call for all live episodes (the stacked
observation histories, (B, To, Do)), whose Ta actions each live environment then executes.
Episodes that end (success or time limit) drop out of the batch. The policy's history of To
observations starts with the first observation repeated, as in training (Diffusion Policy's
padding). The experts go through the same loop, one action per step.

Where the environments step: for a fdp_lite Policy without images and with no videos asked for,
in `workers` worker processes (`fdp_lite.vecenv`; default one per core, at most one per episode),
each executing its share of the live episodes' chunks, while the policy runs in this process once
per chunk for all live episodes. The same observation batches reach the policy in the same order
as in one process, so the results (successes, lengths, the noise drawn) are identical to
`workers=1`. With workers=1, and always for the experts, image policies, other agent objects and
video recording, every environment steps here, one after another. The environments (in this
process: `env_pool`; in workers: `vecenv.vector_env`) are built once per process and reused by
later evaluations.

`evaluate_sequential` plays the same episodes one at a time (a policy call per chunk per
episode); with a deterministic agent both give identical results. Policy sampling noise comes
from a torch generator seeded with `seed`, so a run is reproducible, but the batched and
sequential runs draw different noise for a stochastic policy.
"""
import math
import multiprocessing as mp
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from .checkpoint import load_checkpoint
from .envs import SUITE_ACTION_SPACES, check_action_space, check_suite_task, make_suite_env, make_suite_expert, suite_of
from .vecenv import check_workers, vector_env


def wilson_interval(successes, n, z=1.96):
    """The Wilson score interval (low, high) for `successes` out of `n` (95% for z = 1.96)."""
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n: got {n!r}, expected an integer >= 1")
    if not 0 <= successes <= n:
        raise ValueError(f"successes: got {successes!r}, expected 0 <= successes <= n={n}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


# -- agents: what the evaluator asks for each chunk -----------------------------------------------
class PolicyAgent:
    """A fdp_lite policy, with a To-step observation history per episode (and, for a policy with
    `config.image_shape`, a To-step history of env.image_obs() camera images). `options` go to
    every predict_action call (e.g. {"component": 0}: one FDP component alone)."""

    def __init__(self, policy, seed=0, options=None):
        self.policy = policy.eval()
        self.options = dict(options or {})
        c = policy.config
        self.To, self.Ta = c.n_obs_steps, c.n_action_steps
        self.generator = torch.Generator(device=policy.device).manual_seed(seed)
        self.history = {}
        self.image_shape = tuple(getattr(c, "image_shape", ()) or ())
        self.images, self.envs = {}, {}  # image histories and environments, for image policies

    def check(self, env, task):
        c = self.policy.config
        if c.obs_dim != env.obs_dim or c.action_dim != env.action_dim:
            raise ValueError(f"checkpoint: got a policy with obs_dim {c.obs_dim}, action_dim {c.action_dim}, "
                             f"expected obs_dim {env.obs_dim}, action_dim {env.action_dim} for task {task!r} "
                             f"(of the {suite_of(task)} suite; a policy trained on another suite cannot run it)")
        if self.image_shape and self.image_shape != tuple(env.image_obs().shape):
            raise ValueError(f"checkpoint: got a policy with image_shape {self.image_shape}, expected "
                             f"{tuple(env.image_obs().shape)} (env.image_obs()) for task {task!r}")

    def reset(self, i, env, obs, seed):
        self.history[i] = deque([np.asarray(obs, np.float32)] * self.To, maxlen=self.To)
        if self.image_shape:
            self.envs[i] = env
            self.images[i] = deque([env.image_obs()] * self.To, maxlen=self.To)

    def observe(self, i, obs):
        self.history[i].append(np.asarray(obs, np.float32))
        if i in self.images:
            self.images[i].append(self.envs[i].image_obs())

    def plan(self, live, envs):
        """(B, Ta, Da) actions for the live episodes, from one policy call."""
        obs = torch.as_tensor(np.stack([np.stack(self.history[i]) for i in live]), device=self.policy.device)
        extra = {}  # the image history only for image policies: other predict_action signatures stay as they are
        if self.image_shape:
            extra["image"] = torch.as_tensor(np.stack([np.stack(self.images[i]) for i in live]),
                                             device=self.policy.device)
        with torch.no_grad():
            actions = self.policy.predict_action(obs, generator=self.generator, **extra, **self.options)
        return actions.cpu().numpy()


class ExpertAgent:
    """The task's scripted expert, one per episode (seeded like the episode), one action per plan."""

    def __init__(self, task):
        self.task = task
        self.experts = {}

    def check(self, env, task):
        pass

    def reset(self, i, env, obs, seed):
        self.experts[i] = make_suite_expert(self.task, seed=seed)
        self.experts[i].reset(env)

    def observe(self, i, obs):
        pass

    def plan(self, live, envs):
        return np.stack([np.asarray(self.experts[i].act(envs[i]), np.float32) for i in live])[:, None]


def make_agent(agent, task, seed, options=None):
    """The evaluator's agent for `agent`: 'expert', a fdp_lite Policy (sampled with `options`),
    or an object with this module's agent methods (check, reset, observe, plan)."""
    if isinstance(agent, str):
        if agent != "expert":
            raise ValueError(f"agent: got {agent!r}, expected a fdp_lite Policy or 'expert'")
        return ExpertAgent(task)
    if hasattr(agent, "predict_action") and hasattr(agent, "config"):
        return PolicyAgent(agent, seed, options)
    if options:
        raise ValueError(f"options: got {options!r}, expected none for an agent that is not a fdp_lite Policy")
    if hasattr(agent, "plan") and hasattr(agent, "reset"):
        return agent  # an agent object of this module's shape
    raise ValueError(f"agent: got {type(agent).__name__}, expected a fdp_lite Policy or 'expert'")


# -- the evaluators ---------------------------------------------------------------------------------
def evaluate(agent, task, episodes, seed=1000, video_dir=None, video_episodes=2, progress=True, options=None,
             workers=None):
    """Success of `agent` on `episodes` episodes of `task` (env seeds seed .. seed+episodes-1),
    all environments stepped in lockstep with one agent call per chunk for all live episodes.
    `options` go to every `predict_action` call of a policy: sampler, num_steps, and for FDP
    component, mask or weights (e.g. {"sampler": "ddpm", "num_steps": 100}).

    `workers`: how many processes step the environments of a fdp_lite Policy without images when
    no videos are asked for (None: one per core, `os.cpu_count()`, at most `episodes`; inside a
    multiprocessing worker, e.g. one of the studies' parallel jobs, None means 1). The policy runs in
    this process either way, and the results are identical for any `workers`. workers=1, experts,
    image policies, other agent objects and video recording step every environment in this process.

    Returns a dict: task, episodes, successes, success_rate, ci95 (low, high), episode_lengths,
    success (per episode), seeds, seconds, policy_calls, agent_seconds (the part of the seconds
    spent in the agent), videos (mp4 files of the first `video_episodes` episodes), workers (the
    processes that stepped the environments; 1: this one).
    """
    task, episodes, seed = _check_args(task, episodes, seed)
    if video_dir and video_episodes and suite_of(task) == "metaworld":
        raise ValueError(f"video_dir: got {str(video_dir)!r} for the MetaWorld task {task!r}, expected None "
                         f"(MetaWorld episodes are not recorded as videos yet)")
    workers = _workers(workers, episodes)
    start = time.perf_counter()
    agent_ = make_agent(agent, task, seed, options)
    recording = bool(video_dir) and video_episodes != 0
    if workers > 1 and type(agent_) is PolicyAgent and not agent_.image_shape and not recording:
        vec = vector_env(task, episodes, _action_space(agent, task), workers)
        return _run(agent_, task, list(range(episodes)), seed, None, lockstep=True, start=start, video_dir=None,
                    video_episodes=0, progress=progress, vec=vec)
    envs = env_pool(task, episodes, _action_space(agent, task))
    return _run(agent_, task, list(range(episodes)), seed, lambda i: envs[i],
                lockstep=True, start=start, video_dir=video_dir, video_episodes=video_episodes, progress=progress)


def evaluate_sequential(agent, task, episodes, seed=1000, video_dir=None, video_episodes=2, progress=True,
                        options=None):
    """The same episodes as `evaluate`, played one after another in one environment."""
    task, episodes, seed = _check_args(task, episodes, seed)
    start = time.perf_counter()
    env = env_pool(task, 1, _action_space(agent, task))[0]
    return _run(make_agent(agent, task, seed, options), task, list(range(episodes)), seed, lambda i: env,
                lockstep=False, start=start, video_dir=video_dir, video_episodes=video_episodes, progress=progress)


_POOL = {}


def env_pool(task, n, action_space=None):
    """n environments of `task` reading actions in `action_space`, built once per process and
    reused (every episode starts with reset(seed), which sets the whole state; building one takes
    ~60 ms)."""
    action_space = check_action_space(task, action_space)
    pool = _POOL.setdefault((task, action_space), [])
    while len(pool) < n:
        pool.append(make_suite_env(task, action_space=action_space))
    return pool[:n]


def _action_space(agent, task):
    """The action space a policy's actions are in (None for the experts: the suite's own); a
    ValueError when the task's suite has no such action space (a policy of the other suite)."""
    space = getattr(getattr(agent, "config", None), "action_space", None)
    suite = suite_of(task)
    if space is not None and space not in SUITE_ACTION_SPACES[suite]:
        raise ValueError(f"checkpoint: got a policy acting in the {space!r} action space, expected one of "
                         f"{', '.join(SUITE_ACTION_SPACES[suite])} for task {task!r} (of the {suite} suite; a policy "
                         f"trained on another suite cannot run it)")
    return space


def _workers(workers, episodes):
    """The number of processes to step `episodes` environments in (see `evaluate`)."""
    me = mp.current_process()
    if workers is None and mp.parent_process() is not None:
        workers = 1  # already one of several worker processes: more would only oversubscribe the cores
    workers = check_workers(workers, episodes)
    return 1 if me.daemon else workers  # a daemonic process may not start processes


def _check_args(task, episodes, seed):
    check_suite_task(task)
    if not isinstance(episodes, (int, np.integer)) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"episodes: got {episodes!r}, expected an integer >= 1")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: got {seed!r}, expected an integer >= 0")
    return task, int(episodes), int(seed)


def _run(agent, task, ids, seed, env_of, lockstep, start, video_dir, video_episodes, progress, vec=None):
    """Play the episodes `ids` (lockstep: all at once; else one after another) with environments
    env_of(i) stepped here, or, with `vec` (a vecenv.VecEnv, lockstep, no videos), in its workers."""
    agent.check(vec if vec is not None else env_of(ids[0]), task)
    recorders = {i: _Video(video_dir, task, seed + i) for i in ids[:video_episodes]} if video_dir else {}
    lengths, success = {}, {}
    policy_calls, plan_seconds = 0, 0.0
    bar = tqdm(total=len(ids), desc=f"eval {task}", disable=not progress, mininterval=1.0)
    groups = [ids] if lockstep else [[i] for i in ids]
    for group in groups:
        if vec is not None:
            envs = {}  # the environments are in the workers (a PolicyAgent needs none of them)
            first = vec.reset({i: seed + i for i in group})
            for i in group:
                agent.reset(i, None, first[i], seed + i)
        else:
            envs = {i: env_of(i) for i in group}
            for i in group:
                obs = envs[i].reset(seed=seed + i)
                agent.reset(i, envs[i], obs, seed + i)
                if i in recorders:
                    recorders[i].add(envs[i])
        live = list(group)
        while live:
            t0 = time.perf_counter()
            actions = agent.plan(live, envs)  # (B, n, Da)
            plan_seconds += time.perf_counter() - t0
            policy_calls += 1
            still = []
            if vec is not None:
                stepped = vec.step_chunks({i: actions[row] for row, i in enumerate(live)})
            for row, i in enumerate(live):
                if vec is not None:
                    observations, ok, done, t = stepped[i]
                    for obs in observations:
                        agent.observe(i, obs)
                else:
                    env = envs[i]
                    for a in actions[row]:
                        obs, ok, done, _ = env.step(a)
                        agent.observe(i, obs)
                        if i in recorders:
                            recorders[i].add(env)
                        if done:
                            break
                    t = env.t
                if done:
                    success[i], lengths[i] = bool(ok), int(t)
                    bar.update(1)
                else:
                    still.append(i)
            live = still
    bar.close()
    videos = [r.close() for r in recorders.values()]
    n, k = len(ids), sum(success.values())
    low, high = wilson_interval(k, n)
    return {"task": task, "episodes": n, "successes": k, "success_rate": k / n, "ci95": (low, high),
            "episode_lengths": [lengths[i] for i in ids], "success": [success[i] for i in ids],
            "seeds": [seed + i for i in ids], "seconds": round(time.perf_counter() - start, 3),
            "policy_calls": policy_calls, "agent_seconds": round(plan_seconds, 3),
            "videos": [str(v) for v in videos if v], "workers": vec.workers if vec is not None else 1}


class _Video:
    """Frames of one episode from env.render(), written as mp4 (OpenCV, 'mp4v')."""

    def __init__(self, directory, task, seed, size=(240, 320), fps=None):
        self.path = Path(directory) / f"{task}_seed{seed}.mp4"
        self.size, self.fps, self.writer = size, fps, None

    def add(self, env):
        import cv2

        frame = env.render(height=self.size[0], width=self.size[1])
        if self.writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fps = self.fps or max(1.0, round(1.0 / getattr(env, "control_dt", 0.05)))
            self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                          (self.size[1], self.size[0]))
        self.writer.write(cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR))

    def close(self):
        if self.writer is None:
            return None
        self.writer.release()
        return self.path


def load_agent(checkpoint):
    """'expert', or the policy stored at this checkpoint path."""
    if checkpoint == "expert":
        return "expert"
    try:
        return load_checkpoint(checkpoint)
    except FileNotFoundError as e:
        raise ValueError(f"--checkpoint: got {checkpoint!r}, expected 'expert' or an existing checkpoint file") from e
