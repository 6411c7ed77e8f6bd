"""One results table per study run: `ResultsTable` resumes it, writes it atomically after every job,
keeps its wall time across resumed runs, and says where its checkpoints go. It never overwrites
results it did not make: a file at its path that does not parse, or holds another experiment, budget
or settings, stops the run with a `ResultsError` (unless told to overwrite)."""
import functools
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from ..budget import check as check_budget
from ..paths import REPO, build_dir, check_writable, write_json_atomic
from ..stats import wilson_interval

# what to do about a results file a run will not resume (the command's flags)
CHOOSE = "it is left as it is: choose another path with --out, or pass --overwrite to start a new table there"
# the header fields that say how a table's results were made: a run resumes a table only when these agree
# settings a run may extend or reorder: a table whose list is a part of this run's is resumed (its rows are kept)
EXTENDABLE = ("demos_per_task",)
SETTINGS = ("budget_settings", "policy_settings", "recipe", "tasks", "settings", "new_tasks", "old_tasks", "batch",
            "demos_per_task", "policy", "base", "steps", "mode", "modes", "seed", "pretrained_results", "old_data")


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a study: the message says what was kept and the command that resumes."""


class ResultsError(ValueError):
    """A results file a run will not read, resume or overwrite (the message names it and what to do)."""


def read_table(path, flag="--out"):
    """The results table at `path` ({} when there is none); a ResultsError naming the file (as the
    value of `flag`) when it does not parse or is not a results table."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        return {}
    except IsADirectoryError:
        raise ResultsError(f"{flag} {path}: a folder, expected a results JSON file") from None
    try:
        table = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ResultsError(f"{flag} {path}: does not parse as JSON ({e}: cut short?)") from None
    if not isinstance(table, dict) or "experiment_id" not in table:
        raise ResultsError(f"{flag} {path}: not a results table (no experiment_id)")
    return table


class ResultsTable:
    """The results JSON of one experiment at one budget.

    `old` is the table already at the path for the same experiment and budget (a resumed run;
    else {}); `data` is the table being written, starting with `header(...)`'s fields. `write()`
    stores it atomically with its wall time (this run's seconds plus those of the runs it resumed).

    Checkpoints (`checkpoint(name, keep)`): for a table in a `results/` folder, a kept (committed)
    checkpoint goes to the `checkpoints/<experiment>/` folder beside it (data/results/x.json ->
    data/checkpoints/<experiment>/), any other to build/checkpoints/<experiment>/; for a table
    anywhere else, every checkpoint goes beside the table.
    """

    def __init__(self, out, experiment, budget, overwrite=False):
        """`out`: the table's path (None: build/results/<experiment, dashes as underscores>.json);
        `overwrite`: start a new table there whatever the file at the path holds."""
        self.experiment, self.budget, self.overwrite = experiment, check_budget(budget), overwrite
        self.path = Path(out) if out else build_dir("results") / f"{self.folder}.json"
        self.data = {}
        self._start = time.perf_counter()

    @functools.cached_property
    def old(self):
        """Read when first asked for (a table only asked where its checkpoints go is not read), and
        at the latest by the first `write`, so it is always the table as it was before this run."""
        return self._load()

    @property
    def _seconds_before(self):
        return self.old.get("wall_seconds", 0.0)

    def _load(self):
        check_writable(self.path, "--out")  # a run's first look at its table: before any job
        if self.overwrite:
            return {}
        try:
            table = read_table(self.path)
        except ResultsError as e:
            raise ResultsError(f"{e}; {CHOOSE}") from None
        if table and (table["experiment_id"], table.get("budget")) != (self.experiment, self.budget):
            raise ResultsError(f"--out {self.path}: holds the {table['experiment_id']} table at budget "
                               f"{table.get('budget')}, not {self.experiment} at budget {self.budget}; {CHOOSE}")
        return table

    def header(self, **fields):
        """Start the table being written: the experiment, budget, these fields and the machine. A
        table at the path made with other SETTINGS is a ResultsError (an EXTENDABLE list may grow)."""
        self.data = {"experiment_id": self.experiment, **fields, "budget": self.budget, "machine": machine_info()}
        as_saved = json.loads(json.dumps(fields))  # tuples as lists, as the file has them
        differ = [k for k in SETTINGS if k in fields and k in self.old and self.old[k] != as_saved[k]
                  and not (k in EXTENDABLE and isinstance(self.old[k], list) and isinstance(as_saved[k], list)
                           and set(self.old[k]) <= set(as_saved[k]))]
        if differ:
            shown = "; ".join(f"{k}: {_short(self.old[k])} there, {_short(fields[k])} here" for k in differ)
            raise ResultsError(f"--out {self.path}: made with other settings than this run's ({shown}); {CHOOSE}")
        return self.data

    def write(self):
        self.data["wall_seconds"] = round(self._seconds_before + time.perf_counter() - self._start, 1)
        write_json_atomic(self.path, self.data)
        return self.data

    def run(self, jobs, record, summarize=None, jobs_at_once=2, progress=True, executor="local", address=None):
        """Run `jobs` ({key: job}, `studies.runner`); as each finishes, `record(key, result)` puts
        its result into `data`, `summarize(data)` updates what is computed from the rows, and the
        table is written. Returns the final table."""
        from .runner import run_jobs

        summarize = summarize or (lambda data: None)
        finished = []

        def on_result(key, result):
            record(key, result)
            finished.append(key)
            summarize(self.data)
            self.write()

        summarize(self.data)
        self.write()
        try:
            run_jobs(jobs, on_result, jobs_at_once, progress, executor, address)
        except KeyboardInterrupt:
            raise Interrupted(f"{len(finished)} of the {len(jobs)} jobs of this run finished and are kept in "
                              f"{self.path} (with every row it had before); resume with: "
                              f"{self.data.get('command', 'the same command')}") from None
        summarize(self.data)
        return self.write()

    @property
    def folder(self):
        return self.experiment.replace("-", "_")

    def checkpoint(self, name, keep=False):
        """The path of checkpoint file `name` (see the class docstring)."""
        if self.path.parent.name != "results":
            return self.path.parent / name
        if keep:
            return self.path.parent.parent / "checkpoints" / self.folder / name
        return build_dir("checkpoints", self.folder) / name


def _short(value, n=100):
    text = json.dumps(value)
    return text if len(text) <= n else text[:n] + "..."


def matching_table(path, experiment, budget, flag="--pretrained"):
    """The table at `path` when it is `experiment` at `budget` (a table a study reuses rows of), else
    {}; a ResultsError naming the file and `flag` when it does not parse."""
    table = read_table(path, flag)
    return table if (table.get("experiment_id"), table.get("budget")) == (experiment, budget) else {}


def machine_info():
    import torch

    return {"cpu_count": os.cpu_count(), "threads_per_job": 1, "python": platform.python_version(),
            "torch": torch.__version__, "platform": platform.platform()}


def pooled(entries):
    """Per task, success pooled over entries (one per seed: {task: {"successes", "episodes",
    "success_rate"}}) with its Wilson interval, and the mean of the entries' rates."""
    tasks = {}
    for task in entries[0]:
        s = sum(e[task]["successes"] for e in entries)
        n = sum(e[task]["episodes"] for e in entries)
        tasks[task] = {"success_rate": s / n, "successes": s, "episodes": n,
                       "ci95_pooled": [round(x, 3) for x in wilson_interval(s, n)],
                       "mean_over_seeds": float(np.mean([e[task]["success_rate"] for e in entries]))}
    return tasks


def results_checkpoint(results_file, kind, seed=0):
    """The checkpoint of (kind, seed) of a multitask results file (either suite): the one its row
    names (a repository-relative path), else the one where the table keeps its checkpoints; None
    when neither exists."""
    data = read_table(results_file, "--pretrained")
    if not data:
        raise FileNotFoundError(f"--pretrained {results_file}: no such results table")
    table = ResultsTable(results_file, data.get("experiment_id", "arm-multitask"), data.get("budget", "course"))
    rows = [r for r in data["policies"].get(kind, {}).get("per_seed", []) if r["seed"] == seed]
    candidates = [REPO / r["checkpoint"] for r in rows[:1]] + [table.checkpoint(f"{kind}_s{seed}.pt", keep=True)]
    return next((p for p in candidates if p.exists()), None)


def slug(name):
    """A file-name-safe form of a row name: lower case, non-alphanumerics as underscores."""
    return "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_")
