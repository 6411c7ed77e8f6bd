"""Each course notebook executed once per test session and variant, for every test that checks a run
(tests/test_notebooks.py; tests/test_browser.py's exported page):

- `committed`: the notebook as committed (every exercise a stub), graded through the command a learner
  runs, `python -m fdp_lite grade NB --check-references` (its table; exit code 1): each check also
  grades the course's reference answer there, with the notebook's own arguments; the executed
  notebook kept;
- `answered` (notebook 00 only, ANSWERED: the grader's pass path end to end): a copy with the course's
  reference answers pasted into its exercise cells, up to the check of its last exercise (the rest
  runs in the committed variant), graded with `--json` (exit code 0 when every exercise passed).
  That the pasted cells of every other notebook define answers that pass is tested in-process
  (tests/test_notebooks.py), and the checks on the notebooks' own arguments by the committed runs.

Each run is the command (with the grade options a test needs) in one of two worker processes, so runs
go on in the background while other tests run: the session's `notebook_runs` fixture
(tests/conftest.py) starts them at the beginning, in the order the tests will ask for them, one at a
time while the tests use the other core (none while a module that uses both cores runs: BUSY_MODULES
in conftest), two at a time while a test waits for one. Notebook 03's committed run keeps its rerun
viewers inline, at the viewer asset JupyterLab gets by default (serve-local): the saved-notebook size
test reads that run.

After the notebooks, the same scheduler starts the long tests marked `background` (even beside the
browser tests), in a `pytest` of their own per group (`background(group=N)`; FDP_IN_BACKGROUND=1;
tests/conftest.py): one group on the core the notebooks leave free while the session's other tests go
on, both once the session waits for them; each such test in the session waits for and reports its
outcome there. The session ends with a timeline of these runs.
"""
import contextlib
import io
import json
import multiprocessing
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import nbformat

ANSWERED = ("00_tools_tour",)  # the notebooks also run with the reference answers pasted in
BACKGROUND = "background"  # the first part of the key of each group of background tests' run (after the notebooks)
REPO = Path(__file__).resolve().parent.parent


def variants(stem):
    return ("committed", "answered") if stem in ANSWERED else ("committed",)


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
    answered: Graded = None  # ANSWERED notebooks only


class NotebookRuns:
    """The notebooks' graded runs, made in the background from the start (see the module docstring), in
    two worker processes (spawned: each imports the course's modules once, for all its runs)."""

    def __init__(self, stems, root, background=None):
        self.root, self.order = Path(root), [(s, v) for s in stems for v in variants(s)]
        # node ids by group, each group run by one pytest of its own: key (BACKGROUND, "tests N")
        self.background = {(BACKGROUND, f"tests {g}"): ids for g, ids in sorted((background or {}).items())}
        self.procs = []
        self.order += list(self.background)
        self.done, self.started = {}, set()
        self.t0, self.times = time.perf_counter(), {}  # key: (started, finished), seconds from t0
        self.running = self.waiting = self.paused = 0
        self.cond = threading.Condition()
        self.closed = False
        self.pool = ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn"))
        threading.Thread(target=self._schedule, daemon=True).start()

    def get(self, stem):
        """Notebook `stem`'s runs; waits for them (its runs go first, two at a time meanwhile)."""
        keys = [(stem, v) for v in variants(stem)]
        with self.cond:
            self.order += [k for k in keys if k not in self.started and k not in self.order]  # unplanned
            self.order.sort(key=lambda k: k[0] != stem)  # stable: this notebook's runs first
            self.waiting += 1
            self.cond.notify_all()
            while not all(k in self.done for k in keys):
                self.cond.wait()
            self.waiting -= 1
        runs = {v: self.done[(stem, v)] for v in variants(stem)}
        for r in runs.values():
            if isinstance(r, Exception):
                raise r
        return Runs(**runs)

    def background_result(self, nodeid):
        """The background pytest's outcome of test `nodeid`: {"outcome", "longrepr"}; waits for that run."""
        key = next(k for k, ids in self.background.items() if nodeid in ids)
        with self.cond:
            if key not in self.started:
                self.order.sort(key=lambda k: k != key)
            self.waiting += 1
            self.cond.notify_all()
            while key not in self.done:
                self.cond.wait()
            self.waiting -= 1
        done = self.done[key]
        if isinstance(done, Exception):
            raise done
        return done.get(nodeid) or {"outcome": "failed", "longrepr": "no report of this test from the background "
                                                                     f"pytest; its output ends:\n{done['output']}"}

    @contextlib.contextmanager
    def paused_while(self):
        """No new notebook run starts meanwhile (unless a test waits for one): for tests that use both
        cores."""
        with self.cond:
            self.paused += 1
        try:
            yield
        finally:
            with self.cond:
                self.paused -= 1
                self.cond.notify_all()

    def timeline(self):
        """One line per run: when it started and how long it took (the session's critical path)."""
        return [f"{stem} {variant}: started at {start:.0f} s, took {end - start:.1f} s" if end is not None
                else f"{stem} {variant}: started at {start:.0f} s, not finished"
                for (stem, variant), (start, end) in sorted(self.times.items(), key=lambda kv: kv[1][0])]

    def close(self):
        with self.cond:
            self.closed, self.order = True, []
            self.cond.notify_all()
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
        self.pool.shutdown(wait=True, cancel_futures=True)

    def _schedule(self):
        with self.cond:
            while not self.closed:
                if self.order and self._may_start(self.order[0]):
                    key = self.order.pop(0)
                    self.started.add(key)
                    self.times[key] = (time.perf_counter() - self.t0, None)
                    self.running += 1
                    if key[0] == BACKGROUND:  # a subprocess, watched by a thread (close() can kill it)
                        threading.Thread(target=self._background_tests, args=(key,), daemon=True).start()
                    else:
                        self.pool.submit(_graded, *key, self.root).add_done_callback(partial(self._finished, key))
                else:
                    self.cond.wait()

    def _may_start(self, key):
        """Two runs while a test waits for one; else one; none while a module that uses both cores runs
        (paused), but for one group of background tests alone: once the notebooks are done the session
        waits for them, and the browser tests' time limits allow a run beside them (they pass beside two
        training jobs)."""
        if self.waiting:
            return self.running < 2
        if self.paused:
            return key[0] == BACKGROUND and self.running == 0
        return self.running < 1

    def _background_tests(self, key):
        """`pytest NODEIDS` of group `key` with FDP_IN_BACKGROUND=1 (tests/conftest.py runs them there as
        usual and writes each phase's report to FDP_BACKGROUND_REPORT): {nodeid: {"outcome", "longrepr"},
        "output": its tail}."""
        name = key[1].replace(" ", "_")
        report, log = self.root / f"background_{name}.jsonl", self.root / f"background_{name}.log"
        env = {**os.environ, "FDP_IN_BACKGROUND": "1", "FDP_BACKGROUND_REPORT": str(report)}
        result = {}
        try:
            with open(log, "w") as out:
                proc = subprocess.Popen([sys.executable, "-m", "pytest", "-q", *self.background[key]], cwd=REPO,
                                        env=env, stdout=out, stderr=subprocess.STDOUT)
                with self.cond:
                    self.procs.append(proc)
                proc.wait()
            for line in report.read_text().splitlines() if report.exists() else []:
                r = json.loads(line)
                now = result.setdefault(r["nodeid"], {"outcome": "passed", "longrepr": ""})
                if r["outcome"] != "passed" and now["outcome"] != "failed":  # a failed phase wins over a skip
                    now.update(outcome=r["outcome"], longrepr=r["longrepr"])
            result["output"] = log.read_text()[-3000:]
        except Exception as e:  # kept: the background tests fail with it
            result = e
        future = Future()
        future.set_result(result)
        self._finished(key, future)

    def _finished(self, key, future):
        try:
            result = future.result()
        except Exception as e:  # kept: the notebook's tests fail with it
            result = e
        with self.cond:
            self.done[key] = result
            self.times[key] = (self.times[key][0], time.perf_counter() - self.t0)
            self.running -= 1
            self.cond.notify_all()


def up_to_the_last_check(nb):
    """The notebook up to the cell that checks its last exercise (the code cell after it). What follows
    runs in the committed variant, on the same definitions: a stub's check hands the notebook the
    reference answer, the code the answered variant has pasted in."""
    from fdp_lite.grade import exercise_cells

    last = max(nb.cells.index(cell) for cell, _ in exercise_cells(nb))
    check = next(i for i in range(last + 1, len(nb.cells)) if nb.cells[i].cell_type == "code")
    assert ".check_" in nb.cells[check].source, f"cell {check} does not check the last exercise"
    nb.cells = nb.cells[:check + 1]
    return nb


def _graded(stem, variant, root):
    """In a worker: `python -m fdp_lite grade ...` on one variant, its grade() given the variant's options;
    what the command printed, its exit code and grade's result."""
    import fdp_lite.grade
    from fdp_lite.__main__ import main
    from fdp_lite.course import notebooks

    path, work = notebooks(stem)[0], root / stem / variant
    out_dir = work / "executed"
    out_dir.mkdir(parents=True)
    options = {"out_dir": out_dir}
    if variant == "answered":
        filled = work / path.name
        nbformat.write(up_to_the_last_check(fdp_lite.grade.fill_solutions(nbformat.read(path, as_version=4))), filled)
        argv = ["grade", str(filled), "--json"]
    else:
        options.update(COMMITTED_OPTIONS.get(fdp_lite.grade.notebook_number(path), {}))
        argv = ["grade", str(path), "--check-references"]
    real_grade, result, printed = fdp_lite.grade.grade, {}, io.StringIO()

    def keeping(notebook, budget="fast", **given):  # what the command calls: grade(args.notebook, args.budget, ...)
        result.update(real_grade(notebook, budget, **given, **options))
        return result

    fdp_lite.grade.grade = keeping
    try:
        with contextlib.redirect_stdout(printed):  # one run at a time in this process
            code = main(argv)
    finally:
        fdp_lite.grade.grade = real_grade
    return Graded(code, printed.getvalue(), dict(result), out_dir / path.name)
