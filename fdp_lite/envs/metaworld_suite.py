"""MetaWorld v3 tasks (the paper's simulation benchmark) behind the arm tasks' environment interface.

    env = MetaWorldEnv("door-open")                  # reset(seed) -> obs (39,)
    obs = env.reset(seed=0)                          # step(a (4,)) -> (obs, success, done, info)
    expert = MetaWorldExpert("door-open")            # MetaWorld's scripted policy: expert.act(env)
    summary = collect_metaworld("door-open", 25)     # 25 successful expert episodes, as Demos

Tasks: the paper's six multitask tasks (MULTITASK) and four adaptation tasks (ADAPT), by their
MetaWorld names without the "-v3" suffix. Each task is one MetaWorld v3 environment from `MT1`.

Task variations: MetaWorld's own `Task` objects. `MT1(name, seed=b)` makes a fixed set of 50
(object and goal positions); episode seed s uses variation s % 50 of the set of seed s // 50, so
seeds 0..49 (demonstrations) and 100000.. (evaluation) see different positions, and the same seed
is always the same episode. `env.reset(seed=s)` seeds whatever else the environment draws.

Observation (39 numbers, MetaWorld's state vector, float32): hand position (3), gripper opening
(1), the first object's position and quaternion (7), a second object's (7, zeros when the task has
one object), the same 18 numbers one step earlier, and the goal position (3). No task id: every
number is a position or an opening in the scene, so a policy tells a task by where things are, as
it would from an image; the goal position is a point in space (where the door handle must go),
the same kind of number for every task, not a code naming the task.

Actions (4): the hand's position change (3) and the gripper command (1), in [-1, 1]. An episode
ends at success (`info["success"]`) or after MAX_STEPS steps (MetaWorld's own max_path_length).
"""
import time
import warnings
from pathlib import Path

import numpy as np

MULTITASK = ("door-open", "drawer-open", "assembly", "window-close", "peg-insert-side", "hammer")
ADAPT = ("door-close", "drawer-close", "disassemble", "window-open")
TASKS = MULTITASK + ADAPT
# MetaWorld's scripted policy for each task (metaworld.policies): mostly the task name in CamelCase
EXPERTS = {"door-open": "SawyerDoorOpenV3Policy", "drawer-open": "SawyerDrawerOpenV3Policy",
           "assembly": "SawyerAssemblyV3Policy", "window-close": "SawyerWindowCloseV3Policy",
           "peg-insert-side": "SawyerPegInsertionSideV3Policy", "hammer": "SawyerHammerV3Policy",
           "door-close": "SawyerDoorCloseV3Policy", "drawer-close": "SawyerDrawerCloseV3Policy",
           "disassemble": "SawyerDisassembleV3Policy", "window-open": "SawyerWindowOpenV3Policy"}
OBS_DIM, ACTION_DIM = 39, 4
VARIATIONS = 50  # the Task objects MetaWorld's MT1 makes per seed
MAX_STEPS = 500  # MetaWorld v3's max_path_length for these tasks


def check_metaworld_task(name):
    """Return `name` if it is one of the suite's MetaWorld tasks, else a ValueError listing them."""
    if name not in TASKS:
        raise ValueError(f"task: got {name!r}, expected a MetaWorld task: {', '.join(TASKS)}")
    return name


def split_of(name):
    """'pretrain' for the multitask tasks, 'adapt' for the adaptation tasks."""
    return "pretrain" if check_metaworld_task(name) in MULTITASK else "adapt"


_BENCHMARKS = {}


def _mt1(name, block):
    """MetaWorld's MT1 benchmark of `name` made with seed `block` (cached per process: ~0.7 s each)."""
    import metaworld

    key = (name, block)
    if key not in _BENCHMARKS:
        _BENCHMARKS[key] = metaworld.MT1(f"{name}-v3", seed=block)
    return _BENCHMARKS[key]


def variations(name, block):
    """MetaWorld's 50 Task objects of `name` made with seed `block`."""
    return _mt1(name, block).train_tasks


class MetaWorldEnv:
    """One MetaWorld v3 task with the evaluator's interface: reset(seed) -> obs, step(action) ->
    (obs, success, done, info), `t`, `obs_dim`, `action_dim`, `max_steps`."""

    obs_dim, action_dim, max_steps, action_space, suite = OBS_DIM, ACTION_DIM, MAX_STEPS, "delta", "metaworld"

    def __init__(self, name):
        self.name = check_metaworld_task(name)
        self._env = _mt1(name, 0).train_classes[f"{name}-v3"]()  # the task's environment class (~0.15 s)
        self.t, self.success, self.obs, self.variation = 0, False, None, None

    def reset(self, seed):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: got {seed!r}, expected an integer >= 0")
        block, index = divmod(int(seed), VARIATIONS)
        self._env.set_task(variations(self.name, block)[index])
        obs, _ = self._env.reset(seed=int(seed))
        self.t, self.success, self.variation = 0, False, (block, index)
        self.obs = np.asarray(obs, np.float32)
        return self.obs

    def step(self, action):
        a = np.asarray(action, np.float64)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action: got shape {a.shape}, expected ({ACTION_DIM},) (hand position change (3) + "
                             f"gripper (1))")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action: got non-finite values {a.tolist()}, expected finite numbers")
        obs, _, _, truncated, info = self._env.step(np.clip(a, -1.0, 1.0))
        self.t += 1
        self.obs = np.asarray(obs, np.float32)
        self.success = bool(info["success"])
        done = self.success or truncated or self.t >= MAX_STEPS
        return self.obs, self.success, done, {"t": self.t, "task": self.name}

    def ee_pos(self):
        """The hand's position (3,), from the observation."""
        return self.obs[:3].copy()

    def observation(self):
        """The current observation (39,), as reset / step returned it."""
        return self.obs.copy()

    def hand_path(self, chunk):
        """(H, 3): where a chunk of actions (H, 4) moves the hand: MetaWorld adds action[:3] times
        its action_scale (1 cm) to the hand's mocap target each step, and the hand follows it."""
        moves = np.clip(np.asarray(chunk, float)[:, :3], -1.0, 1.0) * self.action_scale
        return self.ee_pos().astype(float)[None] + np.cumsum(moves, axis=0)

    @property
    def action_scale(self):
        """Metres the hand's target moves per unit of an action's move (MetaWorld's, 0.01)."""
        return float(self._env.action_scale)

    @property
    def model(self):
        """The MuJoCo model (mujoco.MjModel), for drawing the scene (fdp_lite.viz)."""
        return self._env.model

    @property
    def data(self):
        """The MuJoCo state (mujoco.MjData)."""
        return self._env.data

    @property
    def control_dt(self):
        """Seconds of simulated time per step (MetaWorld's frame skip x the physics time step)."""
        return float(self._env.dt)


class MetaWorldExpert:
    """MetaWorld's scripted policy for a task, acting on the env's current observation."""

    def __init__(self, name):
        import metaworld.policies as policies

        self.name = check_metaworld_task(name)
        self.policy = getattr(policies, EXPERTS[name])()
        self.phase, self.mode = "scripted", 0

    def reset(self, env):
        pass

    def act(self, env):
        with warnings.catch_warnings():  # the policies warn when their gains exceed the action range
            warnings.simplefilter("ignore", UserWarning)
            return np.clip(self.policy.get_action(env.obs), -1.0, 1.0).astype(np.float32)


def collect_metaworld(task, episodes, seed=0, out=None, max_tries=None, progress=True):
    """`episodes` successful expert episodes of `task`, trying env seeds seed, seed+1, ... and
    keeping only the successful ones, at most `max_tries` tries (default 2 × episodes): a ValueError
    if the expert cannot produce that many. Writes them to `out` (.npz, `fdp_lite.data` format) if
    given. Returns a summary with the expert's own success rate (the Demos under "demos")."""
    from tqdm.auto import tqdm

    from ..data.demos import Demos, save_demos

    check_metaworld_task(task)
    for name, value, low in (("episodes", episodes, 1), ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name}: got {value!r}, expected an integer >= {low}")
    max_tries = 2 * episodes if max_tries is None else max_tries
    if out is not None and Path(out).suffix != ".npz":
        raise ValueError(f"out: got {str(out)!r}, expected a path ending in .npz")
    start = time.perf_counter()
    env, expert = MetaWorldEnv(task), MetaWorldExpert(task)
    kept, tried = [], 0
    bar = tqdm(total=episodes, desc=f"collect {task}", disable=not progress, mininterval=1.0)
    while len(kept) < episodes and tried < max_tries:
        s = seed + tried
        tried += 1
        obs, done, o, a, ee = env.reset(seed=s), False, [], [], []
        while not done:
            action = expert.act(env)
            o.append(obs)
            a.append(action)
            ee.append(env.ee_pos())
            obs, ok, done, _ = env.step(action)
        if ok:
            kept.append({"obs": np.stack(o), "action": np.stack(a), "ee_pos": np.stack(ee), "seed": s})
            bar.update(1)
    bar.close()
    if len(kept) < episodes:
        raise ValueError(f"collect {task}: the expert succeeded in {len(kept)} of {tried} episodes (seeds {seed}.."
                         f"{seed + tried - 1}), expected {episodes} successful ones within max_tries={max_tries}")
    summary = {"task": task, "episodes_tried": tried, "successes": len(kept), "expert_success_rate": len(kept) / tried,
               "transitions": int(sum(len(e["obs"]) for e in kept)),
               "mean_length": float(np.mean([len(e["obs"]) for e in kept])), "seed": seed,
               "modes": {0: len(kept)},  # one expert mode (the arm tasks' summary counts several)
               "seconds": round(time.perf_counter() - start, 2), "out": None}
    meta = {"suite": "metaworld", "max_steps": MAX_STEPS, "variations_per_seed_block": VARIATIONS,
            "collected": {k: summary[k] for k in ("task", "episodes_tried", "successes", "seed", "seconds")}}
    demos = Demos(obs=np.concatenate([e["obs"] for e in kept]), action=np.concatenate([e["action"] for e in kept]),
                  ee_pos=np.concatenate([e["ee_pos"] for e in kept]),
                  episode_ends=np.cumsum([len(e["obs"]) for e in kept]), tasks=[task] * len(kept),
                  modes=[0] * len(kept), seeds=[e["seed"] for e in kept], metadata=meta)
    if out is not None:
        demos.path = str(save_demos(demos, out))
        summary["out"] = demos.path
    summary["demos"] = demos
    return summary
