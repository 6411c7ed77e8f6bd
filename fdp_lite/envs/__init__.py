"""The task suites (`Suite`, registered by name in `suite.REGISTRY`): the arm tasks (dm_control,
Kinova Jaco: `registry`, `arm`, `experts`, `arm_suite`) and the paper's MetaWorld tasks
(`metaworld_suite`), behind one environment interface.

    from fdp_lite.envs import resolve, make_env, make_expert
    suite, tasks = resolve("cube-red,reach")         # the Suite of these tasks (one suite)
    env = suite.make_env("cube-red"); expert = suite.make_expert("cube-red", seed=0)
    obs = env.reset(seed=0); expert.reset(env)
    done = False
    while not done:
        obs, success, done, info = env.step(expert.act(env))

`make_env`, `make_expert` and the arm modules import dm_control when first asked for; the suites,
the task names and the observation layout do not need it.
"""
from .registry import ACTION_DIM, ACTION_SPACES, OBS_DIM, OBS_LAYOUT, TASKS, TaskSpec, check_task, task_names  # noqa: F401
from .suite import REGISTRY, Suite, resolve, suite, suite_of_task, suites  # noqa: F401

_ARM = {"make_env": "arm", "ArmEnv": "arm", "make_expert": "experts", "Expert": "experts", "PHASES": "experts"}


def __getattr__(name):
    # the arm environments and experts import dm_control: only when asked for (arm_suite.load)
    if name in _ARM or name in ("arm", "experts"):
        from .arm_suite import load

        return getattr(load(_ARM[name]), name) if name in _ARM else load(name)
    raise AttributeError(f"module 'fdp_lite.envs' has no attribute {name!r}")


__all__ = ["Suite", "suite", "suites", "suite_of_task", "resolve", "REGISTRY", "TASKS", "TaskSpec", "task_names",
           "check_task", "OBS_LAYOUT", "OBS_DIM", "ACTION_DIM", "ACTION_SPACES", *_ARM]
