"""Each course notebook executed once per test session and variant, for every test that checks a run
(tests/test_notebooks.py; tests/test_browser.py's exported page):

- `committed`: the notebook as committed (every exercise a stub), graded through the command a learner
  runs, `python -m fdp_lite grade NB` (its table; exit code 1), the executed notebook kept;
- `answered`: a copy with the course's reference answers pasted into its exercise cells, graded with
  `--json` (exit code 0 when every exercise passed).

The two variants of a notebook run side by side, one kernel per core, on first use; what each printed
is kept apart (a thread's prints go to its own buffer). Notebook 03's committed run keeps its rerun
viewers inline, at the viewer asset JupyterLab gets by default (serve-local): the saved-notebook size
test reads that run.
"""
import io
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import nbformat
import pytest

import fdp_lite.grade
from fdp_lite.__main__ import main
from fdp_lite.course import notebooks

# grade options of a notebook's committed run, beyond the command's (notebook, budget)
COMMITTED_OPTIONS = {"03": {"inline_plots": True, "env": {"RERUN_NOTEBOOK_ASSET": "serve-local"}}}


@dataclass
class Graded:
    """One run through `python -m fdp_lite grade`: its exit code and printed output, grade's result
    dict, and the executed notebook."""
    code: int
    out: str
    result: dict
    executed: Path

    def output_text(self):
        """The text of every stream output of the executed notebook's code cells."""
        nb = nbformat.read(self.executed, as_version=4)
        return "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)


@dataclass
class Runs:
    committed: Graded
    answered: Graded


_RUNS = {}  # notebook stem -> Runs, or the exception its runs raised


def executed(stem, tmp_path_factory):
    """Notebook `stem`'s two graded runs (made on the first call of the session)."""
    if stem not in _RUNS:
        try:
            _RUNS[stem] = _run_both(notebooks(stem)[0], tmp_path_factory.mktemp(stem))
        except Exception as e:  # kept: the notebook's other tests fail the same way, without a rerun
            _RUNS[stem] = e
    if isinstance(_RUNS[stem], Exception):
        raise _RUNS[stem]
    return _RUNS[stem]


class _ThreadStdout(io.TextIOBase):
    """sys.stdout while the variants run: a registered thread's prints go to its own buffer."""

    def __init__(self, fallback):
        self.fallback, self.buffers = fallback, {}

    def write(self, text):
        return self.buffers.get(threading.get_ident(), self.fallback).write(text)

    def flush(self):
        self.fallback.flush()


def _run_both(path, root):
    filled = root / "answered" / path.name
    filled.parent.mkdir()
    nbformat.write(fdp_lite.grade.fill_solutions(nbformat.read(path, as_version=4)), filled)
    number = fdp_lite.grade.notebook_number(path)
    jobs = {"committed": (path, ["grade", str(path)], root / "committed", COMMITTED_OPTIONS.get(number, {})),
            "answered": (filled, ["grade", str(filled), "--json"], root / "answered-executed", {})}
    options = {str(nb): {"out_dir": out, **extra} for nb, _, out, extra in jobs.values()}
    for _, _, out, _ in jobs.values():
        out.mkdir()
    results, real_grade = {}, fdp_lite.grade.grade

    def keeping(notebook, budget="fast"):  # what the command calls: grade(args.notebook, args.budget)
        results[str(notebook)] = result = real_grade(notebook, budget, **options[str(notebook)])
        return result

    stdout = _ThreadStdout(sys.stdout)

    def command(argv):
        buffer = stdout.buffers[threading.get_ident()] = io.StringIO()
        try:
            return main(argv), buffer.getvalue()
        finally:
            del stdout.buffers[threading.get_ident()]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(fdp_lite.grade, "grade", keeping)
        mp.setattr(sys, "stdout", stdout)
        with ThreadPoolExecutor(2) as pool:
            futures = {name: pool.submit(command, argv) for name, (_, argv, _, _) in jobs.items()}
            done = {name: f.result() for name, f in futures.items()}
    return Runs(**{name: Graded(code, text, results[str(nb)], out / path.name)
                   for name, (nb, _, out, _) in jobs.items() for code, text in [done[name]]})
