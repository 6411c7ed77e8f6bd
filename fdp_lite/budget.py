"""Run budgets: `fast` (tests, seconds), `course` (laptop CPU, minutes), `full` (the
largest: more data and steps, GPU recommended).

The budget is read from the FDP_BUDGET environment variable; step counts come from it, never
from edits. Notebooks read it once in their `parameters` cell:

    budget = fdp_lite.budget.current()
    steps = fdp_lite.budget.pick(fast=200, course=3000, full=20000)

The commands' sizes per budget are tables of rows (`row`): each suite's training and adaptation
tables (`fdp_lite.envs.suite("arm").budget`, `.adapt_budget`; a row per budget, plus named rows for
what a notebook trains live that is smaller than the command's row of the same budget).
"""
import os

BUDGETS = ("fast", "course", "full")
DEFAULT = "course"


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


def row(table, name):
    """The row called `name` (a budget or a named row) of a budget table such as a suite's
    `budget`, else a clear ValueError listing the rows."""
    if name not in table:
        raise ValueError(f"budget: got {name!r}, expected one of {', '.join(table)}")
    return table[name]
