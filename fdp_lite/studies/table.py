"""One results table per study run: `ResultsTable` resumes it, writes it atomically after every job,
keeps its wall time across resumed runs, and says where its checkpoints go."""
import functools
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from ..budget import check as check_budget
from ..paths import REPO, build_dir, write_json_atomic
from ..stats import wilson_interval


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

    def __init__(self, out, experiment, budget):
        """`out`: the table's path (None: build/results/<experiment, dashes as underscores>.json)."""
        self.experiment, self.budget = experiment, check_budget(budget)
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
        try:
            table = json.loads(self.path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return {}
        if table.get("experiment_id") != self.experiment or table.get("budget") != self.budget:
            return {}
        return table

    def header(self, **fields):
        """Start the table being written: the experiment, budget, these fields and the machine."""
        self.data = {"experiment_id": self.experiment, **fields, "budget": self.budget, "machine": machine_info()}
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

        def on_result(key, result):
            record(key, result)
            summarize(self.data)
            self.write()

        summarize(self.data)
        self.write()
        run_jobs(jobs, on_result, jobs_at_once, progress, executor, address)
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
    data = json.loads(Path(results_file).read_text())
    table = ResultsTable(results_file, data.get("experiment_id", "arm-multitask"), data.get("budget", "course"))
    rows = [r for r in data["policies"].get(kind, {}).get("per_seed", []) if r["seed"] == seed]
    candidates = [REPO / r["checkpoint"] for r in rows[:1]] + [table.checkpoint(f"{kind}_s{seed}.pt", keep=True)]
    return next((p for p in candidates if p.exists()), None)


def slug(name):
    """A file-name-safe form of a row name: lower case, non-alphanumerics as underscores."""
    return "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_")
