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
"""
import ast
import functools
import inspect
import json
import os
import textwrap

# every exercise of the course, name -> wrapped check (filled in as the check modules are imported)
REGISTRY = {}
# FDP_GRADE_FILE: where `grade` collects the results of a notebook's checks (one JSON line each)
GRADE_FILE = "FDP_GRADE_FILE"
STATUSES = ("passed", "wrong", "not attempted")


class ExerciseError(AssertionError):
    """The learner's answer disagrees with the reference; the message says how."""


def passed(detail=""):
    """The success detail a strict check returns (printed by the notebook wrapper after 'passed')."""
    return detail


def expect(condition, name, message):
    if not condition:
        raise ExerciseError(f"exercise '{name}': {message}")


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


def record(name, status, message, notebook=None):
    """Append one result to FDP_GRADE_FILE, when `grade` has set it."""
    path = os.environ.get(GRADE_FILE)
    if path:
        with open(path, "a") as f:
            f.write(json.dumps({"exercise": name, "notebook": notebook, "status": status, "message": message}) + "\n")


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
            if is_stub(answer):
                status, message = "not attempted", "still the stub (raise NotImplementedError)"
            else:
                try:
                    detail = check(answer, *args, **kwargs)
                    status, message = "passed", detail or ""
                except ExerciseError as e:
                    if _not_implemented(e):
                        status, message = "not attempted", "it raised NotImplementedError"
                    else:
                        status, message = "wrong", str(e).removeprefix(f"exercise '{name}': ")
                except Exception as e:  # an answer so far off that the check itself could not use it
                    if _not_implemented(e):
                        status, message = "not attempted", "it raised NotImplementedError"
                    else:
                        status, message = "wrong", f"the check could not use your answer: {type(e).__name__}: {e}"
            record(name, status, message, notebook)
            if status == "passed":
                print(f"[ok] exercise '{name}' passed" + (f": {message}" if message else ""))
                return answer
            print(f"[{status if status == 'wrong' else 'not attempted yet'}] exercise '{name}': {message}\n"
                  f"     the notebook goes on with fdp_lite's reference answer "
                  f"(fdp_lite.exercises.solutions.{solution.__module__.rsplit('.', 1)[-1]}.{name})")
            return solution

        run.name, run.notebook, run.solution, run.what, run.strict_check = name, notebook, solution, what, check
        if name in REGISTRY:
            raise ValueError(f"exercise {name!r}: registered twice, expected one check per exercise")
        REGISTRY[name] = run
        return run
    return wrap


def for_notebook(notebook):
    """The exercises of one notebook ('01'), in the order their check modules define them."""
    return [c for c in REGISTRY.values() if c.notebook == notebook]
