"""Arm tasks (dm_control, Kinova Jaco): registry, environments and scripted experts; and the
MetaWorld suite (`metaworld_suite`) behind the same environment interface.

    from fdp_lite.envs import TASKS, task_names, make_env, make_expert, OBS_LAYOUT
    env = make_env("cube-red", seed=0); expert = make_expert("cube-red", seed=0)
    obs = env.reset(seed=0); expert.reset(env)
    done = False
    while not done:
        obs, success, done, info = env.step(expert.act(env))
"""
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


def check_suite_task(name):
    """Return `name` if it is a task of either suite, else the ValueError of `suite_of`."""
    suite_of(name)
    return name


def make_suite_env(name, action_space="joint"):
    """The environment of a task of either suite (MetaWorld's has one action space: `action_space` is
    the arm tasks')."""
    return make_env(name, action_space=action_space) if suite_of(name) == "arm" else MetaWorldEnv(name)


def make_suite_expert(name, seed=None):
    """The scripted expert of a task of either suite."""
    return make_expert(name, seed=seed) if suite_of(name) == "arm" else MetaWorldExpert(name)


__all__ = ["TASKS", "TaskSpec", "task_names", "check_task", "make_env", "ArmEnv", "make_expert",
           "Expert", "PHASES", "OBS_LAYOUT", "OBS_DIM", "ACTION_DIM", "ACTION_SPACES", "METAWORLD_TASKS",
           "suite_of", "check_suite_task", "make_suite_env", "make_suite_expert"]
