"""Arm tasks (dm_control, Kinova Jaco): registry, environments and scripted experts; and the
MetaWorld suite (`metaworld_suite`) behind the same environment interface.

    from fdp_lite.envs import TASKS, task_names, make_env, make_expert, OBS_LAYOUT
    env = make_env("cube-red", seed=0); expert = make_expert("cube-red", seed=0)
    obs = env.reset(seed=0); expert.reset(env)
    done = False
    while not done:
        obs, success, done, info = env.step(expert.act(env))
"""
from . import metaworld_suite
from .arm import ACTION_DIM, ACTION_SPACES, OBS_DIM, OBS_LAYOUT, ArmEnv, make_env  # noqa: F401
from .experts import PHASES, Expert, make_expert  # noqa: F401
from .metaworld_suite import TASKS as METAWORLD_TASKS  # noqa: F401
from .metaworld_suite import MetaWorldEnv, MetaWorldExpert, check_metaworld_task  # noqa: F401
from .registry import TASKS, TaskSpec, check_task, task_names  # noqa: F401


def suite_of(name):
    """'arm' or 'metaworld': the suite a task name belongs to (a ValueError listing both suites' tasks)."""
    if name in TASKS:
        return "arm"
    if name in METAWORLD_TASKS:
        return "metaworld"
    raise ValueError(f"task: got {name!r}, expected an arm task ({', '.join(TASKS)}) or a MetaWorld task "
                     f"({', '.join(METAWORLD_TASKS)})")


SUITES = ("arm", "metaworld")


def suite_tasks(suite, split):
    """The task names of `suite` ("arm" or "metaworld") in `split` ("pretrain": the multitask tasks,
    "adapt": the held-out ones)."""
    if suite not in SUITES:
        raise ValueError(f"suite: got {suite!r}, expected one of {', '.join(SUITES)}")
    if suite == "arm":
        return task_names(split)
    if split not in ("pretrain", "adapt"):
        raise ValueError(f"split: got {split!r}, expected 'pretrain' or 'adapt'")
    return list(metaworld_suite.MULTITASK if split == "pretrain" else metaworld_suite.ADAPT)


def split_of(name):
    """'pretrain' or 'adapt' (arm tasks: also 'extra'): the split of a task of either suite."""
    return TASKS[name].split if suite_of(name) == "arm" else metaworld_suite.split_of(name)


def check_suite_task(name):
    """Return `name` if it is a task of either suite, else the ValueError of `suite_of`."""
    suite_of(name)
    return name


SUITE_ACTION_SPACES = {"arm": tuple(ACTION_SPACES), "metaworld": ("delta",)}  # the first: a suite's default


def make_suite_env(name, action_space=None):
    """The environment of a task of either suite, reading actions in `action_space` (one of the
    suite's SUITE_ACTION_SPACES; None: its first, "joint" for the arm tasks, "delta" for MetaWorld)."""
    suite = suite_of(name)
    action_space = check_action_space(name, action_space)
    return make_env(name, action_space=action_space) if suite == "arm" else MetaWorldEnv(name)


def check_action_space(name, action_space):
    """`action_space` (None: the suite's default) if task `name`'s suite has it, else a ValueError."""
    spaces = SUITE_ACTION_SPACES[suite_of(name)]
    if action_space is None:
        return spaces[0]
    if action_space not in spaces:
        raise ValueError(f"action_space: got {action_space!r} for task {name!r} (the {suite_of(name)} suite), "
                         f"expected one of {', '.join(spaces)}")
    return action_space


def make_suite_expert(name, seed=None):
    """The scripted expert of a task of either suite."""
    return make_expert(name, seed=seed) if suite_of(name) == "arm" else MetaWorldExpert(name)


__all__ = ["TASKS", "TaskSpec", "task_names", "check_task", "make_env", "ArmEnv", "make_expert",
           "Expert", "PHASES", "OBS_LAYOUT", "OBS_DIM", "ACTION_DIM", "ACTION_SPACES", "METAWORLD_TASKS",
           "suite_of", "check_suite_task", "make_suite_env", "make_suite_expert", "SUITE_ACTION_SPACES", "SUITES",
           "suite_tasks", "split_of", "check_action_space"]
