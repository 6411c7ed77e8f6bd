"""The arm-task registry: names, splits (pretrain / adapt), one-line descriptions, and the observation
layout and action sizes every task shares (no dm_control needed).

Six tasks share one scene family (a Kinova Jaco arm and hand at a table, as dm_control ships
them) and one observation / action layout, so one multitask policy can serve all of them with
no task id.  The split mirrors the paper (pretrain cube-red + hang-low, adapt to cube-blue +
hang-high): here cube-red, place-low, reach and stack pretrain; cube-blue and place-high are held
out for adaptation.  Every task is identifiable from its observation alone (which bricks are
present, the target's position and height, the target's colour feature): see `fdp_lite.envs.arm`.
"""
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

# the observation every task shares (55 numbers; fdp_lite.envs.arm explains each) and the action spaces
OBS_LAYOUT = {
    "arm_qpos": slice(0, 6),
    "hand_qpos": slice(6, 9),
    "pinch_pos": slice(9, 12),
    "hand_yaw": slice(12, 13),
    "red": slice(13, 19),
    "blue": slice(19, 25),
    "pad": slice(25, 32),
    "pedestal": slice(32, 36),
    "marker": slice(36, 40),
    "rel_red": slice(40, 43),
    "rel_blue": slice(43, 46),
    "rel_pad": slice(46, 49),
    "rel_pedestal": slice(49, 52),
    "rel_marker": slice(52, 55),
}
OBS_DIM = 55
ACTION_SPACES = {"joint": 7, "ee": 5}  # absolute joint targets + gripper; end-effector target + gripper
ACTION_DIM = ACTION_SPACES["joint"]


def task_names(split=None):
    """The task names (registry order), all of them or those of one split."""
    if split is not None and split not in SPLITS:
        raise ValueError(f"split: got {split!r}, expected one of: {', '.join(SPLITS)}")
    return [n for n, s in TASKS.items() if split is None or s.split == split]


def check_task(name):
    """Return `name` if it is a known task, else raise ValueError listing the known ones."""
    if name not in TASKS:
        raise ValueError(f"task: got {name!r}, expected an arm task: {', '.join(TASKS)}")  # as the arm Suite says
    return name
