"""`reproduce arm-new-module-tuning`: how FDP's anchored and gated new modules learn the new tasks,
on validation seeds: which component they copy, their width, and the demonstrations per new task.

Declared before its first result: seed 0's pretrained FDP of the arm multitask table adapted with
"new_module_anchored" at its own setting and λ (`Suite.adapt_own`, `Suite.retention`), reading the
observations of OLD_DEMOS demonstrations per old task; ROWS changes one thing each from the base row
(the most used component copied, the components' width, 10 demonstrations per new task). A new
module of another width than the components' cannot be a copy: it is drawn anew
(fdp_lite.adapt.upcycle), so those rows change the initialisation too. Beside them, FDP `full` (no
old data) at the same numbers of demonstrations, the bar the anchored module should reach. Scored on
validation seeds (VAL_SEED ..), 20 episodes per new task and 10 per old task. The gated rows were
added after the others had run, declared before their own first result: the gated module at its
own setting and λ, with the most used component copied or with every component copied (a second
FDP behind the gate, its share split by a copy of the router: fdp_lite.adapt.upcycle(source="all")),
at 10 and 100 demonstrations per new task. The new tasks are
reported one by one (`cube-blue` shares `cube-red`'s scene and conflicts with it, `place-high` does
not). Resumable like the other studies.
"""
from ..paths import repo_relative
from ..pipeline import EVAL_SEED, OLD_DEMOS, VAL_SEED
from .adapt_tuning import start
from .adaptation import pretrained_checkpoint, run_entries, same, summarize_row
from .jobs import AdaptJob

BASE = {"strategy": "new_module_anchored", "copy": "most_used", "new_width": None, "demos": 10}
ROWS = {
    "anchored, base": {},
    "anchored, least used copied": {"copy": "least_used"},
    "anchored, new width 256 (drawn anew)": {"new_width": 256},
    "anchored, new width 512 (drawn anew)": {"new_width": 512},
    "anchored, 25 demos": {"demos": 25},
    "anchored, 100 demos": {"demos": 100},
    "full, 10 demos": {"strategy": "full"},
    "full, 25 demos": {"strategy": "full", "demos": 25},
    "full, 100 demos": {"strategy": "full", "demos": 100},
    "gated, base": {"strategy": "new_module_gated"},
    "gated, every component copied": {"strategy": "new_module_gated", "copy": "all"},
    "gated, 100 demos": {"strategy": "new_module_gated", "demos": 100},
    "gated, every component copied, 100 demos": {"strategy": "new_module_gated", "copy": "all", "demos": 100},
}
STUDY = {"episodes": 20, "old_episodes": 10, "old_demos": OLD_DEMOS}
FAST = dict(episodes=2, old_episodes=1, old_demos=2, demos={10: 3, 25: 4, 100: 5}, widths={256: 24, 512: 40})


def reproduce(budget="course", out=None, suite="arm", pretrained=None, jobs_at_once=2, progress=True, command=None,
              executor="local", address=None, overwrite=False):
    suite, experiment, table, pretrained, new_tasks, old_tasks = start("new-module-tuning", suite, budget, out,
                                                                       pretrained, overwrite)
    fast = budget == "fast"
    study = {**STUDY, **({k: v for k, v in FAST.items() if k in STUDY} if fast else {})}
    data = table.header(
        experiment=f"{experiment}: the anchored and gated new modules' copy, width and demonstrations, on validation "
                   "seeds",
        command=command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --out {table.path}",
        pretrained_results=repo_relative(pretrained), old_data={"demos_per_task": study["old_demos"],
                                                                "reads": "observations"},
        validation=f"{study['episodes']} episodes per new task and {study['old_episodes']} per old task on env seeds "
                   f"{VAL_SEED}.. (never the evaluation seeds {EVAL_SEED}..)", rows={})
    ckpt = pretrained_checkpoint(pretrained, "fdp", 0, suite)
    jobs = {}
    for name, change in ROWS.items():
        row = {**BASE, **change}
        demos = FAST["demos"][row["demos"]] if fast else row["demos"]
        width = FAST["widths"][row["new_width"]] if fast and row["new_width"] else row["new_width"]
        settings = suite.adapt_settings(budget, demos, "fdp", row["strategy"])
        r = data["rows"][name] = {"kind": "fdp", **row, "demos": demos, "new_width": width, "steps": settings.steps,
                                  "lr": settings.lr, "per_seed": []}
        kept = [e for e in table.old.get("rows", {}).get(name, {}).get("per_seed", [])
                if same(e, seed=0, pretrained_checkpoint=repo_relative(ckpt), steps=settings.steps, lr=settings.lr,
                        demos_version=suite.demos_version)]
        if kept:
            r["per_seed"] = kept
            summarize_row(r)
            continue
        slug = name.replace(", ", "_").replace(" ", "-").replace("(", "").replace(")", "")
        jobs[name] = AdaptJob(ckpt, row["strategy"], new_tasks, old_tasks, 0, budget, settings, VAL_SEED,
                              study["episodes"], study["old_episodes"], table.checkpoint(f"fdp_{slug}.pt"),
                              suite.recipe.settle, study["old_demos"], copy=row["copy"], new_width=width)
    if progress:
        print(f"{len(ROWS) - len(jobs)} rows already done; {len(jobs)} to run", flush=True)
    run_entries(table, jobs, lambda name: data["rows"][name], jobs_at_once, progress, executor, address)
    return table.write()


def lines(data):
    return [f"{name:40s} new {r['new_success']:.3f} ("
            + ", ".join(f"{t} {v['success_rate']:.2f}" for t, v in r["new_tasks"].items())
            + f")  old {r['old_success']:.3f}  trainable {r.get('trainable_params', 0)}"
            for name, r in data["rows"].items() if r["per_seed"]]
