"""Shared pieces of the exercise checks."""


class ExerciseError(AssertionError):
    """The learner's answer disagrees with the reference; the message says how."""


def passed(name, detail=""):
    """Print the success line every check ends with, and return True."""
    print(f"[ok] exercise '{name}' passed" + (f": {detail}" if detail else ""))
    return True


def expect(condition, name, message):
    if not condition:
        raise ExerciseError(f"exercise '{name}': {message}")
