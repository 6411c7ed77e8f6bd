"""The autograder: `python -m fdp_lite grade notebooks/NN_*.ipynb [--json]`.

It executes a learner's notebook in a fresh kernel (as the course runner does, its outputs in a
temporary build folder) with FDP_GRADE_FILE set, so that every exercise check the notebook runs
records its result there, and reports each of the notebook's exercises: passed, wrong (with
the check's hint), not attempted yet, or not run (its check cell was deleted, or the notebook
stopped before it). The exit code is 0 only when the notebook ran and every exercise passed.
`--check-references` (for the course's authors) also grades the course's reference answer at each
check, with the notebook's own arguments (a "reference" status per exercise).

Exercise cells are the code cells tagged `exercise`: each holds the stub(s) the learner fills in.
`fill_solutions` pastes the course's reference answers into them (the tests grade every notebook
that way once).
"""
import ast
import inspect
import json
import re
import tempfile
from pathlib import Path

from .course import run_notebook
from .exercises._check import CHECK_REFERENCES, GRADE_FILE, REGISTRY, for_notebook

TAG = "exercise"


def notebook_number(path):
    """'01' for notebooks/01_ddpm_from_scratch_2d.ipynb."""
    m = re.match(r"(\d\d)_", Path(path).name)
    if not m:
        raise ValueError(f"notebook: got {str(path)!r}, expected a course notebook named NN_*.ipynb")
    return m.group(1)


def exercise_cells(nb):
    """The code cells tagged `exercise`, with the names of the functions each defines."""
    found = []
    for cell in nb.cells:
        if cell.cell_type == "code" and TAG in cell.metadata.get("tags", []):
            names = [n.name for n in ast.parse(cell.source).body if isinstance(n, ast.FunctionDef)]
            found.append((cell, names))
    return found


def _imports(module):
    """The top-level import lines of a module's source (what a pasted answer needs)."""
    source = inspect.getsource(module)
    return [ast.get_source_segment(source, n) for n in ast.parse(source).body
            if isinstance(n, (ast.Import, ast.ImportFrom))]


def fill_solutions(nb):
    """Replace every exercise cell's stubs by the course's reference answers (in place); returns nb."""
    for cell, names in exercise_cells(nb):
        unknown = [n for n in names if n not in REGISTRY]
        if unknown or not names:
            raise ValueError(f"exercise cell `{cell.source.strip()[:40]}`: got functions {names}, "
                             f"expected names of registered exercises ({', '.join(REGISTRY)})")
        sols = [REGISTRY[n].solution for n in names]
        imports = list(dict.fromkeys(line for s in sols for line in _imports(inspect.getmodule(s))))
        cell.source = "\n".join(imports) + "\n\n\n" + "\n\n".join(inspect.getsource(s) for s in sols)
    return nb


def grade(path, budget="fast", out_dir=None, inline_plots=False, env=None, check_references=False):
    """Execute a notebook and collect its exercises' results.

    Returns {"notebook", "status" (the run's: ok / FAILED), "error", "seconds", "headline", "exercises":
    [{"exercise", "status", "message", "what"}], "passed": bool}. The executed notebook is written to
    `out_dir` (default: a temporary folder, removed). `inline_plots` and `env` (more variables for the
    kernel) go to the course runner, as in `run_notebook`. `check_references`: each row also gets
    "reference", {"status", "message"} of the reference answer at the same check (or not run).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"notebook: got {str(path)!r}, expected an existing .ipynb file")
    expected = for_notebook(notebook_number(path))
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        results = Path(tmp) / "results.jsonl"
        # the graded run writes its outputs (plots, pages, checkpoints) into the temporary folder:
        # grading leaves the learner's build/ alone, and two grades can run side by side
        run = run_notebook(path, budget, out_dir=Path(out_dir or tmp), inline_plots=inline_plots,
                           env={**(env or {}), GRADE_FILE: str(results), "FDP_BUILD_DIR": str(Path(tmp) / "build"),
                                **({CHECK_REFERENCES: "1"} if check_references else {})})
        got = {"answer": {}, "reference": {}}
        if results.exists():
            for line in results.read_text().splitlines():
                r = json.loads(line)
                got[r["of"]][r["exercise"]] = r  # the last run of a check counts
    not_run = {"status": "not run", "message": "its check did not run (cell deleted, or the notebook stopped "
                                               "before it)"}
    rows = []
    for ex in expected:
        r = got["answer"].get(ex.name, not_run)
        rows.append({"exercise": ex.name, "status": r["status"], "message": r["message"], "what": ex.what})
        if check_references:
            ref = got["reference"].get(ex.name, not_run)
            rows[-1]["reference"] = {"status": ref["status"], "message": ref["message"]}
    ok = run["status"] == "ok" and bool(rows) and all(r["status"] == "passed" for r in rows)
    return {"notebook": path.stem, "status": run["status"], "error": run["error"], "seconds": run["seconds"],
            "headline": run["headline"], "exercises": rows, "passed": ok}


def catalogue():
    """Every exercise of the course: notebook, name, what its check tries."""
    return [{"notebook": e.notebook, "exercise": e.name, "check tries": e.what}
            for e in sorted(REGISTRY.values(), key=lambda e: e.notebook)]

