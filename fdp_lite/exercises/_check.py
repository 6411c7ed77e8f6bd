"""Shared pieces of the exercise checks, and how a notebook runs one.

A check is written strict: it raises an `ExerciseError` with a hint when the learner's function
disagrees with the reference. `@exercise(notebook, solution)` wraps it for the notebooks: the
wrapped check prints one of

    [ok] exercise 'q_sample' passed: ...
    [wrong] exercise 'q_sample': ... Hint: ...
    [not attempted yet] exercise 'q_sample': ...

records the result (for `python -m fdp_lite grade`), and returns the function the notebook goes
on with: the learner's when it passed, else the course's reference answer (`solution`), so a
notebook runs top to bottom with no exercise done. `strict=True` raises instead (the tests).
With FDP_CHECK_REFERENCES=1 (`grade --check-references`, for the course's authors) each check also
runs on the reference answer, with the notebook's own arguments, and records that result too; its
random draws leave the notebook's random streams as they were.
"""
import ast
import contextlib
import functools
import inspect
import json
import os
import sys
import textwrap

# every exercise of the course, name -> wrapped check (filled in as the check modules are imported)
REGISTRY = {}
# FDP_GRADE_FILE: where `grade` collects the results of a notebook's checks (one JSON line each)
GRADE_FILE = "FDP_GRADE_FILE"
STATUSES = ("passed", "wrong", "not attempted")
# FDP_CHECK_REFERENCES=1: every check also grades the reference answer (recorded with "of": "reference")
CHECK_REFERENCES = "FDP_CHECK_REFERENCES"


class ExerciseError(AssertionError):
    """The learner's answer disagrees with the reference; the message says how."""


def passed(detail=""):
    """The success detail a strict check returns (printed by the notebook wrapper after 'passed')."""
    return detail


def expect(condition, name, message):
    if not condition:
        raise ExerciseError(f"exercise '{name}': {message}")


def refuse_calls(name, call, *compared_with):
    """`call()`, watching which Python functions it enters: an ExerciseError when it runs one of
    `compared_with` (the library function an exercise is checked against: calling it is not an
    answer), else what `call()` returned."""
    codes = {getattr(inspect.unwrap(f), "__code__", None) for f in compared_with} - {None}  # past decorators
    seen = []

    def watch(frame, event, arg):
        if event == "call" and frame.f_code in codes:
            seen.append(f"{frame.f_globals.get('__name__', '?')}.{frame.f_code.co_qualname}")

    old = sys.getprofile()
    sys.setprofile(watch)
    try:
        out = call()
    finally:
        sys.setprofile(old)
    if seen:
        raise ExerciseError(f"exercise '{name}': your function calls {seen[0]}, the function it is compared with; "
                            f"calling it is not an answer: write the steps yourself")
    return out


def is_stub(fn):
    """True for a function whose body (after its docstring) only raises NotImplementedError."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    except (OSError, TypeError, SyntaxError):
        return False
    node = tree.body[0] if tree.body else None
    if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
        return False
    body = node.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]  # the docstring
    if len(body) != 1 or not isinstance(body[0], ast.Raise) or body[0].exc is None:
        return False
    exc = body[0].exc.func if isinstance(body[0].exc, ast.Call) else body[0].exc
    return isinstance(exc, ast.Name) and exc.id == "NotImplementedError"


def _not_implemented(exc):
    """True when a NotImplementedError is the cause of `exc` (a stub, or a helper left unwritten)."""
    while exc is not None:
        if isinstance(exc, NotImplementedError):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def record(name, status, message, notebook=None, of="answer"):
    """Append one result (`of` the learner's answer, or the reference) to FDP_GRADE_FILE, when `grade`
    has set it."""
    path = os.environ.get(GRADE_FILE)
    if path:
        with open(path, "a") as f:
            f.write(json.dumps({"exercise": name, "notebook": notebook, "status": status, "message": message,
                                "of": of}) + "\n")


def judge(check, answer, args, kwargs, name):
    """(status, message) of a strict check on `answer`: passed, wrong (with the check's hint) or not
    attempted (a stub, or NotImplementedError raised inside)."""
    if is_stub(answer):
        return "not attempted", "still the stub (raise NotImplementedError)"
    try:
        return "passed", check(answer, *args, **kwargs) or ""
    except ExerciseError as e:
        if _not_implemented(e):
            return "not attempted", "it raised NotImplementedError"
        return "wrong", str(e).removeprefix(f"exercise '{name}': ")
    except Exception as e:  # an answer so far off that the check itself could not use it
        if _not_implemented(e):
            return "not attempted", "it raised NotImplementedError"
        return "wrong", f"the check could not use your answer: {type(e).__name__}: {e}"


@contextlib.contextmanager
def _random_streams_kept():
    """Python's, NumPy's and (when loaded) torch's global random states restored on the way out."""
    import random
    import sys

    import numpy as np

    torch = sys.modules.get("torch")
    states = random.getstate(), np.random.get_state(), torch.random.get_rng_state() if torch else None
    try:
        yield
    finally:
        random.setstate(states[0])
        np.random.set_state(states[1])
        if torch:
            torch.random.set_rng_state(states[2])


def exercise(notebook, solution, what):
    """Register a strict check as notebook `notebook`'s exercise whose reference answer is
    `solution` (its name is the exercise's); `what` says in a line what the check tries."""
    def wrap(check):
        name = solution.__name__

        @functools.wraps(check)
        def run(answer, *args, strict=False, **kwargs):
            if strict:
                check(answer, *args, **kwargs)
                return answer
            status, message = judge(check, answer, args, kwargs, name)
            if os.environ.get(CHECK_REFERENCES) == "1":
                with _random_streams_kept():
                    record(name, *judge(check, run.solution, args, kwargs, name), notebook, of="reference")
            record(name, status, message, notebook)
            if status == "passed":
                print(f"[ok] exercise '{name}' passed" + (f": {message}" if message else ""))
                return answer
            print(f"[{status if status == 'wrong' else 'not attempted yet'}] exercise '{name}': {message}\n"
                  f"     the notebook goes on with fdp_lite's reference answer "
                  f"(fdp_lite.exercises.solutions.{solution.__module__.rsplit('.', 1)[-1]}.{name})")
            return run.solution

        run.name, run.notebook, run.solution, run.what, run.strict_check = name, notebook, solution, what, check
        if name in REGISTRY:
            raise ValueError(f"exercise {name!r}: registered twice, expected one check per exercise")
        REGISTRY[name] = run
        return run
    return wrap


def for_notebook(notebook):
    """The exercises of one notebook ('01'), in the order their check modules define them."""
    return [c for c in REGISTRY.values() if c.notebook == notebook]
