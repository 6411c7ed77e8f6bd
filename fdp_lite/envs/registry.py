"""The arm-task registry: names, splits (pretrain / adapt) and one-line descriptions.

Six tasks share one scene family (a Kinova Jaco arm and hand at a table, as dm_control ships
them) and one observation / action layout, so one multitask policy can serve all of them with
no task id.  The split mirrors the paper (pretrain cube-red + hang-low, adapt to cube-blue +
hang-high): here cube-red, place-low, reach and stack pretrain; cube-blue and place-high are held
out for adaptation.  Every task is identifiable from its observation alone (which bricks are
present, the target's position and height, the target's colour feature): see `fdp_lite.envs.arm`.
"""
import json
from collections import namedtuple

TaskSpec = namedtuple("TaskSpec", ["name", "split", "description"])

TASKS = {
    "cube-red": TaskSpec("cube-red", "pretrain",
                         "red and blue bricks on the table; put the red brick on the red pad"),
    "place-low": TaskSpec("place-low", "pretrain",
                          "one brick; place it on top of a low pedestal (5 cm)"),
    "reach": TaskSpec("reach", "pretrain",
                      "no bricks; bring the pinch site to a green target in the air"),
    "stack": TaskSpec("stack", "pretrain",
                      "red and blue bricks; stack the red brick on the blue one"),
    "cube-blue": TaskSpec("cube-blue", "adapt",
                          "red and blue bricks on the table; put the blue brick on the blue pad"),
    "place-high": TaskSpec("place-high", "adapt",
                           "one brick; place it on top of a high pedestal (15 cm)"),
}

SPLITS = ("pretrain", "adapt")


def task_names(split=None):
    """The task names (registry order), all of them or those of one split."""
    if split is not None and split not in SPLITS:
        raise ValueError(f"split: got {split!r}, expected one of: {', '.join(SPLITS)}")
    return [n for n, s in TASKS.items() if split is None or s.split == split]


def check_task(name):
    """Return `name` if it is a known task, else raise ValueError listing the known ones."""
    if name not in TASKS:
        raise ValueError(f"task: got {name!r}, expected one of: {', '.join(TASKS)}")
    return name


def task_table():
    """One dict per task: name, split, description, obs_dim, action_dim."""
    from .arm import OBS_DIM, ACTION_DIM
    return [dict(name=t.name, split=t.split, description=t.description,
                 obs_dim=OBS_DIM, action_dim=ACTION_DIM) for t in TASKS.values()]


def tasks_command(args):
    """`python -m fdp_lite tasks [--json]`: each task with its split and sizes."""
    rows = task_table()
    if getattr(args, "json", False):
        from .arm import OBS_LAYOUT, CONTROL_DT, MAX_STEPS
        print(json.dumps(dict(tasks=rows,
                              splits={s: task_names(s) for s in SPLITS},
                              obs_layout={k: [v.start, v.stop] for k, v in OBS_LAYOUT.items()},
                              control_dt=CONTROL_DT, max_steps=MAX_STEPS), indent=2))
    else:
        for r in rows:
            print(f"{r['name']:<12} {r['split']:<9} obs {r['obs_dim']:>3}  action {r['action_dim']}  "
                  f"{r['description']}")
    return 0
