"""Success rates on the tasks of either suite (the arm tasks, MetaWorld), with 95% Wilson
intervals, evaluated in batch.

    result = evaluate(policy, "cube-red", episodes=40, seed=1000)    # a fdp_lite Policy
    result = evaluate("expert", "door-open", episodes=40, seed=1000)  # the scripted experts

The task's suite (`fdp_lite.envs.Suite`) is resolved once, in `evaluate` / `evaluate_sequential`
(or given by the caller, `suite=`), and passed down: it builds the environments
(`suite.make_env(task, action_space)`) and the experts (`suite.make_expert`). `evaluate` runs the N
episodes' environments in lockstep: episode i is reset with seed + i, and every control chunk
makes ONE policy call for all live episodes (the stacked observation histories, (B, To, Do)),
whose Ta actions each live environment then executes. Episodes that end (success or time limit)
drop out of the batch. The policy's history of To observations starts with the first observation
repeated, as in training (Diffusion Policy's padding). The experts go through the same loop, one
action per step.

One loop (`_run`) plays every evaluation through the `reset` / `step_chunks` interface of
`fdp_lite.vecenv`: a `VecEnv` (environments in worker processes) or a `LocalVecEnv` (environments
here, with hooks for video frames and camera images). For a fdp_lite Policy without images and with
no videos asked for, the environments step in `workers` worker processes (default one per core, at
most one per episode), each executing its share of the live episodes' chunks, while the policy
runs in this process once per chunk for all live episodes. The same observation batches reach the
policy in the same order as in one process, so the results (successes, lengths, the noise drawn)
are identical to `workers=1`. With workers=1, and always for the experts, image policies, other
agent objects and video recording, every environment steps here, one after another. The
environments (in this process: `env_pool`; in workers: `vecenv.vector_env`) are built once per
process and reused by later evaluations.

`evaluate_sequential` plays the same episodes one at a time on one environment (a policy call per
chunk per episode); with a deterministic agent both give identical results. Policy sampling noise
comes from a torch generator seeded with `seed`, so a run is reproducible, but the batched and
sequential runs draw different noise for a stochastic policy.
"""
import multiprocessing as mp
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from .checkpoint import load_checkpoint
from .envs import suite_of_task
from .settings import MAX_EPISODES
from .stats import wilson_interval  # noqa: F401  (evaluate's intervals; imported from here by the exercises)
from .vecenv import LocalVecEnv, check_workers, vector_env


# -- agents: what the evaluator asks for each chunk -----------------------------------------------
class PolicyAgent:
    """A fdp_lite policy, with a To-step observation history per episode (and, for a policy with
    `config.image_shape`, a To-step history of env.image_obs() camera images). `options` go to
    every predict_action call (e.g. {"component": 0}: one FDP component alone). `suite`: the task's
    Suite, for the messages of `check` (None: the suite of the task checked)."""

    def __init__(self, policy, seed=0, options=None, suite=None):
        self.policy = policy.eval()
        self.options = dict(options or {})
        c = policy.config
        self.To, self.Ta = c.n_obs_steps, c.n_action_steps
        self.generator = torch.Generator(device=policy.device).manual_seed(seed)
        self.suite = suite
        self.history = {}
        self.image_shape = tuple(getattr(c, "image_shape", ()) or ())
        self.images, self.envs, self.frames = {}, {}, {}  # image histories, environments, images watched

    def check(self, env, task):
        """A ValueError unless the policy fits `env` (an environment, or a VecEnv: obs_dim and action_dim)."""
        c = self.policy.config
        if c.obs_dim != env.obs_dim or c.action_dim != env.action_dim:
            suite = suite_of_task(task, self.suite)
            raise ValueError(f"checkpoint: got a policy with obs_dim {c.obs_dim}, action_dim {c.action_dim}, "
                             f"expected obs_dim {env.obs_dim}, action_dim {env.action_dim} for task {task!r} "
                             f"(of the {suite.name} suite; a policy trained on another suite cannot run it)")
        if self.image_shape and self.image_shape != tuple(env.image_obs().shape):
            raise ValueError(f"checkpoint: got a policy with image_shape {self.image_shape}, expected "
                             f"{tuple(env.image_obs().shape)} (env.image_obs()) for task {task!r}")

    def reset(self, i, env, obs, seed):
        self.history[i] = deque([np.asarray(obs, np.float32)] * self.To, maxlen=self.To)
        if self.image_shape:
            self.envs[i], self.frames[i] = env, deque()
            self.images[i] = deque([env.image_obs()] * self.To, maxlen=self.To)

    def watch(self, i, env):
        """The evaluator's hook on in-process environments (a LocalVecEnv hook), called with episode i's
        env after its reset and after each action it executes: an image policy keeps env.image_obs()
        then, for the observe(i, obs) of that step (reset(i, ...) drops what came before it)."""
        if i in self.frames:
            self.frames[i].append(env.image_obs())

    def observe(self, i, obs):
        """The observation after one executed action (and its image: the one watched, else env.image_obs() now)."""
        self.history[i].append(np.asarray(obs, np.float32))
        if i in self.images:
            frames = self.frames[i]
            self.images[i].append(frames.popleft() if frames else self.envs[i].image_obs())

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


class NoisyAgent:
    """An agent (e.g. a PolicyAgent) that sees every observation with Gaussian noise of standard
    deviation `sigma` added to each number (in the observation's own units: m, rad, flags), drawn from
    its own seeded stream: a robustness check of what a policy does with imperfect state estimates.
    The environment and its success are untouched."""

    def __init__(self, agent, sigma, seed=0):
        if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or not np.isfinite(sigma) or sigma < 0:
            raise ValueError(f"sigma: got {sigma!r}, expected a finite number >= 0")
        self.agent, self.sigma = agent, float(sigma)
        self.rng = np.random.default_rng(seed)
        self.config = getattr(getattr(agent, "policy", None), "config", None)  # the policy's action space

    def _noisy(self, obs):
        obs = np.asarray(obs, np.float32)
        return (obs + self.rng.normal(0.0, self.sigma, obs.shape)).astype(np.float32) if self.sigma else obs

    def check(self, env, task):
        self.agent.check(env, task)

    def reset(self, i, env, obs, seed):
        self.agent.reset(i, env, self._noisy(obs), seed)

    def observe(self, i, obs):
        self.agent.observe(i, self._noisy(obs))

    def plan(self, live, envs):
        return self.agent.plan(live, envs)


class ExpertAgent:
    """The task's scripted expert (`suite.make_expert`; None: the task's suite), one per episode
    (seeded like the episode), one action per plan."""

    def __init__(self, task, suite=None):
        self.suite = suite_of_task(task, suite)
        self.task = self.suite.check_task(task)
        self.experts = {}

    def check(self, env, task):
        pass

    def reset(self, i, env, obs, seed):
        self.experts[i] = self.suite.make_expert(self.task, seed=seed)
        self.experts[i].reset(env)

    def observe(self, i, obs):
        pass

    def plan(self, live, envs):
        return np.stack([np.asarray(self.experts[i].act(envs[i]), np.float32) for i in live])[:, None]


def make_agent(agent, task, seed, options=None, suite=None):
    """The evaluator's agent for `agent`: 'expert', a fdp_lite Policy (sampled with `options`),
    or an object with this module's agent methods: check(env, task); reset(i, env, obs, seed) at
    the start of episode i (env: None when the environments step in worker processes); plan(live,
    envs) -> (B, k, Da), the next actions of the live episodes; observe(i, obs) for each action
    executed, once the chunk has been stepped; and optionally watch(i, env), called with the
    environment after each action it executes in this process. `suite`: the task's Suite."""
    if isinstance(agent, str):
        if agent != "expert":
            raise ValueError(f"agent: got {agent!r}, expected a fdp_lite Policy or 'expert'")
        return ExpertAgent(task, suite)
    if hasattr(agent, "predict_action") and hasattr(agent, "config"):
        return PolicyAgent(agent, seed, options, suite)
    if options:
        raise ValueError(f"options: got {options!r}, expected none for an agent that is not a fdp_lite Policy")
    if hasattr(agent, "plan") and hasattr(agent, "reset"):
        return agent  # an agent object of this module's shape
    raise ValueError(f"agent: got {type(agent).__name__}, expected a fdp_lite Policy or 'expert'")


# -- the evaluators ---------------------------------------------------------------------------------
def evaluate(agent, task, episodes, seed=1000, video_dir=None, video_episodes=2, progress=True, options=None,
             workers=None, suite=None):
    """Success of `agent` on `episodes` episodes of `task` (env seeds seed .. seed+episodes-1),
    all environments stepped in lockstep with one agent call per chunk for all live episodes.
    `options` go to every `predict_action` call of a policy: sampler, num_steps, and for FDP
    component, mask or weights (e.g. {"sampler": "ddpm", "num_steps": 100}). `suite`: the task's
    Suite (or its name) when the caller has it; None: the suite of `task`.

    `workers`: how many processes step the environments of a fdp_lite Policy without images when
    no videos are asked for (None: one per core, `os.cpu_count()`, at most `episodes`; inside a
    multiprocessing worker, e.g. one of the studies' parallel jobs, None means 1). The policy runs in
    this process either way, and the results are identical for any `workers`. workers=1, experts,
    image policies, other agent objects and video recording step every environment in this process.

    Returns a dict: task, episodes, successes, success_rate, ci95 (low, high), episode_lengths,
    success (per episode), seeds, seconds, policy_calls, agent_seconds (the part of the seconds
    spent in the agent), videos (mp4 files of the first `video_episodes` episodes; the arm tasks
    only), workers (the processes that stepped the environments; 1: this one).
    """
    suite, task, episodes, seed = _check_args(task, episodes, seed, suite, video_dir, video_episodes)
    workers = _workers(workers, episodes)
    start = time.perf_counter()
    agent_ = make_agent(agent, task, seed, options, suite)
    space = _action_space(agent, suite, task)
    videos = _videos(video_dir, task, seed, list(range(episodes))[:video_episodes])
    if workers > 1 and type(agent_) is PolicyAgent and not agent_.image_shape and not videos:
        vec = vector_env(task, episodes, space, workers, suite)
    else:
        vec = LocalVecEnv(env_pool(task, episodes, space, suite, progress), _hooks(agent_, videos))
    return _run(agent_, vec, _Plan(seed, episodes, episodes, progress, start, videos))


def evaluate_sequential(agent, task, episodes, seed=1000, video_dir=None, video_episodes=2, progress=True,
                        options=None, suite=None):
    """The same episodes as `evaluate`, played one after another in one environment (`suite`: as for
    `evaluate`)."""
    suite, task, episodes, seed = _check_args(task, episodes, seed, suite, video_dir, video_episodes)
    start = time.perf_counter()
    env = env_pool(task, 1, _action_space(agent, suite, task), suite)[0]
    agent_ = make_agent(agent, task, seed, options, suite)
    videos = _videos(video_dir, task, seed, list(range(episodes))[:video_episodes])
    vec = LocalVecEnv(dict.fromkeys(range(episodes), env), _hooks(agent_, videos))  # every episode on one env
    return _run(agent_, vec, _Plan(seed, episodes, 1, progress, start, videos))


_POOL = {}
# environments a process keeps built at once, over every task: MetaWorld's hold 20-40 MB each (a job
# with 240 of them: 9.3 GB resident; 6 tasks x 100 episodes kept at once: killed out of memory beside a
# second job on 24 GB); beyond the limit, the pools of the other tasks are dropped before this task's
# are built (building one takes ~60 ms)
POOL_LIMIT = 120


def env_pool(task, n, action_space=None, suite=None, progress=False):
    """n environments of `task` (`suite.make_env`; None: the task's suite) reading actions in
    `action_space`, built once per process and reused (every episode starts with reset(seed), which
    sets the whole state; building one takes ~60 ms); at most POOL_LIMIT kept over all tasks (the
    other tasks' pools are dropped first). `progress`: a bar while more than 20 are built."""
    suite = suite_of_task(task, suite)
    action_space = suite.check_action_space(action_space)
    key = (suite.check_task(task), action_space)
    if sum(len(v) for k, v in _POOL.items() if k != key) + max(n, len(_POOL.get(key, []))) > POOL_LIMIT:
        for other in [k for k in _POOL if k != key]:
            del _POOL[other]
    pool = _POOL.setdefault(key, [])
    for _ in tqdm(range(n - len(pool)), desc=f"build {task} environments", mininterval=1.0,
                  disable=not progress or n - len(pool) <= 20):
        pool.append(suite.make_env(task, action_space=action_space))
    return pool[:n]


def _action_space(agent, suite, task):
    """The action space a policy's actions are in (None for the experts: the suite's own); a
    ValueError when the task's suite has no such action space (a policy of the other suite)."""
    space = getattr(getattr(agent, "config", None), "action_space", None)
    if space is not None and space not in suite.action_spaces:
        raise ValueError(f"checkpoint: got a policy acting in the {space!r} action space, expected one of "
                         f"{', '.join(suite.action_spaces)} for task {task!r} (of the {suite.name} suite; a policy "
                         f"trained on another suite cannot run it)")
    return space


def _workers(workers, episodes):
    """The number of processes to step `episodes` environments in (see `evaluate`)."""
    me = mp.current_process()
    if workers is None and mp.parent_process() is not None:
        workers = 1  # already one of several worker processes: more would only oversubscribe the cores
    workers = check_workers(workers, episodes)
    return 1 if me.daemon else workers  # a daemonic process may not start processes


def _check_args(task, episodes, seed, suite, video_dir, video_episodes):
    """(the Suite, task, episodes, seed), checked: the suite resolved here, once, for all below."""
    suite = suite_of_task(task, suite)
    suite.check_task(task)
    if not isinstance(episodes, (int, np.integer)) or isinstance(episodes, bool) or not 1 <= episodes <= MAX_EPISODES:
        raise ValueError(f"episodes: got {episodes!r}, expected an integer from 1 to {MAX_EPISODES}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: got {seed!r}, expected an integer >= 0")
    if video_dir and video_episodes and not suite.videos:
        raise ValueError(f"video_dir: got {str(video_dir)!r} for the {suite.title} task {task!r}, expected None "
                         f"({suite.title} episodes are not recorded as videos yet)")
    return suite, task, int(episodes), int(seed)


@dataclass
class _Plan:
    """What `_run` plays: episode i (0 .. n-1) from env seed seed + i, `at_once` episodes at a time
    (n: all in lockstep; 1: one after another); `start`: when the evaluation began (its seconds);
    `videos`: episode -> _Video, fed by the vec env's hooks (see `_hooks`), closed at the end."""
    seed: int
    n: int
    at_once: int
    progress: bool = False
    start: float = field(default_factory=time.perf_counter)
    videos: dict = field(default_factory=dict)


def _run(agent, vec, plan):
    """Play `plan`'s episodes with `agent` on `vec` (a vecenv.VecEnv or LocalVecEnv: episode i on its
    environment i), group after group of `plan.at_once` episodes in lockstep, and return `evaluate`'s dict."""
    ids = list(range(plan.n))
    agent.check(vec.envs.get(0, vec), vec.task)  # an environment here, else the VecEnv (its dims)
    lengths, success = {}, {}
    policy_calls, plan_seconds = 0, 0.0
    bar = tqdm(total=plan.n, desc=f"eval {vec.task}", disable=not plan.progress, mininterval=1.0)
    for group in (ids[k:k + plan.at_once] for k in range(0, plan.n, plan.at_once)):
        envs = {i: vec.envs.get(i) for i in group}  # None where the environments are in workers
        first = vec.reset({i: plan.seed + i for i in group})
        for i in group:
            agent.reset(i, envs[i], first[i], plan.seed + i)
        live = group
        while live:
            t0 = time.perf_counter()
            actions = agent.plan(live, envs)  # (B, k, Da)
            plan_seconds += time.perf_counter() - t0
            policy_calls += 1
            stepped = vec.step_chunks({i: actions[row] for row, i in enumerate(live)})
            for i in live:
                observations, ok, done, t = stepped[i]
                for obs in observations:
                    agent.observe(i, obs)
                if done:
                    success[i], lengths[i] = ok, t
                    bar.update(1)
            live = [i for i in live if i not in success]
    bar.close()
    videos = [v.close() for v in plan.videos.values()]
    k = sum(success.values())
    low, high = wilson_interval(k, plan.n)
    return {"task": vec.task, "episodes": plan.n, "successes": k, "success_rate": k / plan.n, "ci95": (low, high),
            "episode_lengths": [lengths[i] for i in ids], "success": [success[i] for i in ids],
            "seeds": [plan.seed + i for i in ids], "seconds": round(time.perf_counter() - plan.start, 3),
            "policy_calls": policy_calls, "agent_seconds": round(plan_seconds, 3),
            "videos": [str(v) for v in videos if v], "workers": vec.workers}


def _videos(video_dir, task, seed, ids):
    """episode -> _Video of the episodes `ids` recorded to `video_dir` (none without one)."""
    return {i: _Video(video_dir, task, seed + i) for i in ids} if video_dir else {}


def _hooks(agent, videos):
    """The LocalVecEnv hooks of an evaluation: the agent's watch (image policies) and the video frames."""
    hooks = [agent.watch] if callable(getattr(agent, "watch", None)) else []
    if videos:
        hooks.append(lambda i, env: videos[i].add(env) if i in videos else None)
    return hooks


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
