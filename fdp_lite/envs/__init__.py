"""Arm tasks (dm_control, Kinova Jaco): registry, environments and scripted experts.

    from fdp_lite.envs import TASKS, task_names, make_env, make_expert, OBS_LAYOUT
    env = make_env("cube-red", seed=0); expert = make_expert("cube-red", seed=0)
    obs = env.reset(seed=0); expert.reset(env)
    done = False
    while not done:
        obs, success, done, info = env.step(expert.act(env))
"""
from .arm import ACTION_DIM, ACTION_SPACES, OBS_DIM, OBS_LAYOUT, ArmEnv, make_env  # noqa: F401
from .experts import PHASES, Expert, make_expert  # noqa: F401
from .registry import TASKS, TaskSpec, check_task, task_names  # noqa: F401

__all__ = ["TASKS", "TaskSpec", "task_names", "check_task", "make_env", "ArmEnv", "make_expert",
           "Expert", "PHASES", "OBS_LAYOUT", "OBS_DIM", "ACTION_DIM", "ACTION_SPACES"]
