"""MetaWorld v3 tasks (the paper's simulation benchmark) behind the arm tasks' environment interface.

    env = MetaWorldEnv("door-open")                  # reset(seed) -> obs (39,)
    obs = env.reset(seed=0)                          # step(a (4,)) -> (obs, success, done, info)
    expert = MetaWorldExpert("door-open")            # MetaWorld's scripted policy: expert.act(env)
    METAWORLD                                        # the suite: tasks, budgets, recipe (fdp_lite.envs.Suite)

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
import pickle
import warnings
from pathlib import Path

import numpy as np

from ..settings import Recipe
from .suite import Suite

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
GOAL = slice(36, 39)  # the goal position's entries (recipe obs "no_goal" leaves them out)
VARIATIONS = 50  # the Task objects MetaWorld's MT1 makes per seed
MAX_STEPS = 500  # MetaWorld v3's max_path_length for these tasks


_VARIATIONS = {}


def variations(name, block):
    """MetaWorld's 50 Task objects of `name` made with seed `block` (its MT1 benchmark's train tasks).
    Making them resets the task's environment 50 times (~1 s), so they are kept per process and on
    disk, under build/cache/metaworld-<version>/ (made again when the file is missing)."""
    key = (name, block)
    if key not in _VARIATIONS:
        _VARIATIONS[key] = _made_or_read(name, block)
    return _VARIATIONS[key]


def _made_or_read(name, block):
    from importlib.metadata import version

    from ..paths import build_dir, replace_atomically

    path = build_dir("cache", f"metaworld-{version('metaworld')}") / f"{name}_{block}.pkl"
    try:
        return pickle.loads(path.read_bytes())
    except (OSError, EOFError, pickle.UnpicklingError):
        import metaworld

        tasks = metaworld.MT1(f"{name}-v3", seed=block).train_tasks
        replace_atomically(path, lambda tmp: Path(tmp).write_bytes(pickle.dumps(tasks)))
        return tasks


class MetaWorldEnv:
    """One MetaWorld v3 task with the evaluator's interface: reset(seed) -> obs, step(action) ->
    (obs, success, done, info), `t`, `obs_dim`, `action_dim`, `max_steps`."""

    obs_dim, action_dim, max_steps, action_space, suite = OBS_DIM, ACTION_DIM, MAX_STEPS, "delta", "metaworld"

    def __init__(self, name):
        self.name = METAWORLD.check_task(name)
        import metaworld

        self._env = metaworld.ALL_V3_ENVIRONMENTS[f"{name}-v3"]()  # the task's environment class (~0.15 s)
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

    def ee_action(self, action):
        """An action as an end-effector target (5,): MetaWorld's actions are hand moves already, so
        none (NaN; a demonstration file stores it for the arm tasks' "ee" action space)."""
        return np.full(5, np.nan, np.float32)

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

        self.name = METAWORLD.check_task(name)
        self.policy = getattr(policies, EXPERTS[name])()
        self.phase, self.mode = "scripted", 0

    def reset(self, env):
        pass

    def act(self, env):
        with warnings.catch_warnings():  # the policies warn when their gains exceed the action range
            warnings.simplefilter("ignore", UserWarning)
            # a copy: the door policies shift the handle position inside the array they are given
            return np.clip(self.policy.get_action(env.obs.copy()), -1.0, 1.0).astype(np.float32)


# MetaWorld's actions are relative already (the hand's position change), so "delta" is its one action
# representation; the arm recipe's other choices carry over (x0 prediction, task-balanced windows);
# no steps past success (a MetaWorld episode ends at success). Checked on validation seeds by
# `reproduce metaworld-recipe`.
RECIPE = Recipe(prediction="sample", action="delta", obs="all", gripper="raw", balance=True, settle=0)
RECIPE_REASON = "the arm recipe's choices where they apply; see data/results/metaworld_recipe.json"

# The paper's demonstration counts (25 per multitask task, 10 per adaptation task) and evaluation
# episodes (40 per multitask task, 60 per adaptation task); steps and batch as the arm course row. The
# paper does not print its training length; the full row trains 4x longer at twice the batch, for a GPU.
BUDGET = {
    "fast": dict(demos=3, steps=20, batch=32, eval_episodes=1, val_points=2),  # an untrained policy runs 500 steps
    "course": dict(demos=25, steps=12000, batch=128, eval_episodes=40, val_points=16),
    "full": dict(demos=25, steps=50000, batch=256, eval_episodes=40, val_points=25),
}
# The course row is what `reproduce metaworld-adapt-tuning` chose on MetaWorld's validation seeds
# (data/results/metaworld_adapt_tuning.json, remade on the version-3 demonstrations; its rule: the best mean
# new-task success over FDP new module, FDP full, DP full): 3000 steps at lr 1e-3 (0.958; 1000 steps at 1e-3:
# 0.946, at 1e-4: 0.825 and 0.925), one run per setting, so a weak choice. Version 2 had chosen the arm's
# 1000 steps at lr 1e-3.
ADAPT_BUDGET = {
    "fast": dict(steps=20, batch=32, lr=1e-3, val_points=2),
    "course": dict(steps=3000, batch=128, lr=1e-3, val_points=10),
    "full": dict(steps=3000, batch=256, lr=1e-3, val_points=20),
}
# The strategies that keep the old skills (fdp_lite.adapt.RETAINED) first ran untuned on MetaWorld
# (declared before their first MetaWorld result): λ = 1 (fdp_lite.pipeline.RETENTION) and the course
# row above, reading 25 demonstrations per old task. Then `reproduce metaworld-retention-tuning` chose
# λ on validation seeds (data/results/metaworld_retention_tuning.json, remade on the version-3
# demonstrations; the mean of the new and the old tasks): anchored λ = 0.1 (new 0.91, old 0.97; λ 1:
# 0.75, 1.00), gated λ = 1 (new 0.93, old 0.98; λ 0.1: 0.84, 0.98; λ 10 ties λ 1 and the smaller
# wins). Then `reproduce metaworld-adapt-tuning` gave each its own steps and learning rate
# (data/results/metaworld_adapt_tuning.json, version 3: the best mean of new-task and old-task success on
# validation seeds among 1000 steps at lr 1e-3 or 3e-3 and 2000 steps at 1e-3, one run each, training
# at most 2 minutes; the gated module with every component copied takes the gated module's).
RETENTION = {"new_module_anchored": 0.1, "new_module_gated": 1.0}
ADAPT_OWN = {"course": {"fdp/new_module_anchored": dict(steps=1000, lr=3e-3),
                        "fdp/new_module_gated": dict(steps=2000, lr=1e-3),
                        "fdp/full_distill": dict(steps=1000, lr=3e-3), "dp/full_distill": dict(steps=1000, lr=3e-3),
                        "fdp/full_replay": dict(steps=1000, lr=3e-3), "dp/full_replay": dict(steps=1000, lr=3e-3),
                        # trained too long at the shared 3000 steps (adapt_tuning.OWN_EXTRA), tuned the same way
                        "sdp/full_distill": dict(steps=1000, lr=1e-3), "mode/full_distill": dict(steps=2000, lr=1e-3)}}
# the adaptation study: the paper's 10 demonstrations and 60 episodes per new task; the old tasks'
# forgetting, beyond the paper, on 20
ADAPTATION = {"fast": dict(demos=(3,), episodes=3, old_episodes=2),
              "course": dict(demos=(10,), episodes=60, old_episodes=20),
              "full": dict(demos=(10,), episodes=60, old_episodes=40)}


class MetaWorldSuite(Suite):
    def make_env(self, task, action_space=None, seed=None):
        self.check_action_space(action_space)
        return MetaWorldEnv(task)

    def make_expert(self, task, seed=None, mode=None):
        if mode is not None:
            raise ValueError(f"mode: got {mode!r}, expected None (MetaWorld's experts have one way of doing each task)")
        return MetaWorldExpert(task)

    def policy_fields(self, recipe, obs_dim):
        r = self.check_recipe(recipe)
        return dict(prediction=r.prediction, action_space="delta", action_relative_to=(),
                    binary_action_dims=(ACTION_DIM - 1,) if r.gripper == "binary" else (),
                    obs_indices=() if r.obs == "all" else tuple(range(GOAL.start)))

    def demo_metadata(self):
        return {"variations_per_seed_block": VARIATIONS}


METAWORLD = MetaWorldSuite(
    name="metaworld", title="MetaWorld",
    tasks={**dict.fromkeys(MULTITASK, "pretrain"), **dict.fromkeys(ADAPT, "adapt")},
    obs_dim=OBS_DIM, action_spaces={"delta": ACTION_DIM}, recipe=RECIPE, recipe_reason=RECIPE_REASON,
    recipe_actions=("delta",), recipe_obs=("all", "no_goal"), budget=BUDGET, adapt_budget=ADAPT_BUDGET,
    adaptation=ADAPTATION, retention=RETENTION,
    adapt_own=ADAPT_OWN, multitask="one policy for the paper's 6 MetaWorld multitask tasks, no task id",
    camera=((0.7, 1.2, 0.6), (0.0, 0.6, 0.15)), collect_until=True, videos=False,
    # v3: each step's observation recorded before the expert reads it (MetaWorld's door-open and door-close
    # policies shift the handle position inside the array they are given; v2 stored the shifted one)
    demos_version=3)
