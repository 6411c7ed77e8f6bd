"""Run budgets: `fast` (tests, seconds), `course` (laptop CPU, minutes), `full` (paper scale).

The budget is read from the FDP_BUDGET environment variable; step counts come from it, never
from edits. Notebooks read it once in their `parameters` cell:

    budget = fdp_lite.budget.current()
    steps = fdp_lite.budget.pick(fast=200, course=3000, full=20000)

The arm experiments (`python -m fdp_lite train` / `reproduce`, and notebook 06) read their sizes
from one table, ARM_BUDGET: a row per budget, plus named rows for what a notebook trains live
that is smaller than the command's row of the same budget.
"""
import os

BUDGETS = ("fast", "course", "full")
DEFAULT = "course"

# Arm-task training and evaluation sizes: demonstrations per task, gradient steps, batch,
# evaluation episodes per task, validation-MSE measurements per run. Why the course row is what
# it is: beside ARM_RECIPE in fdp_lite.experiments.
ARM_BUDGET = {
    "fast": dict(demos=3, steps=20, batch=32, eval_episodes=3, val_points=2),
    "course": dict(demos=200, steps=12000, batch=128, eval_episodes=40, val_points=16),
    "full": dict(demos=500, steps=50000, batch=256, eval_episodes=100, val_points=25),
    # notebook 06's live FDP at the course budget: a few minutes on a laptop, not the command's
    # six; the notebook analyses the committed `course` checkpoints beside it
    "course-live": dict(demos=50, steps=1500, batch=128, eval_episodes=10, val_points=16),
}


# MetaWorld (`--suite metaworld`): the paper's demonstration counts (25 per multitask task, 10 per
# adaptation task) and evaluation episodes (40 per multitask task, 60 per adaptation task); steps
# and batch as the arm course row (why: beside METAWORLD_RECIPE in fdp_lite.experiments). The paper
# does not print its training length; the full row trains 4x longer at twice the batch, for a GPU.
METAWORLD_BUDGET = {
    "fast": dict(demos=3, steps=20, batch=32, eval_episodes=1, val_points=2),  # an untrained policy runs 500 steps
    "course": dict(demos=25, steps=12000, batch=128, eval_episodes=40, val_points=16),
    "full": dict(demos=25, steps=50000, batch=256, eval_episodes=40, val_points=25),
}
# The course row is the arm tasks' choice; `reproduce metaworld-adapt-tuning` on MetaWorld's validation seeds
# (data/results/metaworld_adapt_tuning.json) picked the same: 1000 steps at lr 1e-3 (mean new-task success
# 0.958 over FDP new module, FDP full, DP full; 3000 steps at 1e-3: 0.929; at 1e-4: 0.746 and 0.850).
METAWORLD_ADAPT_BUDGET = {
    "fast": dict(steps=20, batch=32, lr=1e-3, val_points=2),
    "course": dict(steps=1000, batch=128, lr=1e-3, val_points=10),
    "full": dict(steps=3000, batch=256, lr=1e-3, val_points=20),
}


def check(name):
    """Return `name` if it is a known budget, else raise a clear ValueError."""
    if name not in BUDGETS:
        raise ValueError(f"budget: got {name!r}, expected one of {', '.join(BUDGETS)}")
    return name


def current():
    """The budget named by FDP_BUDGET (default 'course')."""
    return check(os.environ.get("FDP_BUDGET", DEFAULT))


def pick(fast, course, full, budget=None):
    """The value for the current (or given) budget."""
    return {"fast": fast, "course": course, "full": full}[check(budget or current())]


# Adapting a pretrained arm policy to new tasks (`python -m fdp_lite adapt`): gradient steps, batch,
# learning rate, validation-MSE measurements. The course row was chosen on validation seeds by
# `reproduce arm-adapt-tuning` (data/results/arm_adapt_tuning.json; FDP new module, FDP full and DP
# full, 10 demos per new task): 1000 steps at lr 1e-3 had the best mean new-task success (0.50;
# 3000 steps at 1e-3: 0.48; at 1e-4: 0.41 and 0.13) and is 3x cheaper. The full row is not tuned.
ADAPT_BUDGET = {
    "fast": dict(steps=20, batch=32, lr=1e-3, val_points=2),
    "course": dict(steps=1000, batch=128, lr=1e-3, val_points=10),
    "full": dict(steps=3000, batch=256, lr=1e-3, val_points=20),
}


def row(table, name):
    """The row called `name` (a budget or a named row) of a budget table such as ARM_BUDGET, else
    a clear ValueError listing the rows."""
    if name not in table:
        raise ValueError(f"budget: got {name!r}, expected one of {', '.join(table)}")
    return table[name]
