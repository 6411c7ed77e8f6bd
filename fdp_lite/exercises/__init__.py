"""Homework checks. Each notebook's exercises live in one module here; a check runs the
learner's function against the library's reference on random inputs and raises an
AssertionError with a hint when they disagree. `predict.reveal` sets a learner's written-down
prediction beside what the run measured.
"""
from . import data, ddpm, fdp, metaworld, multitask, poe, policy, predict, tools, upcycling  # noqa: F401
from ._check import ExerciseError, passed  # noqa: F401
