"""`reproduce metaworld-goal-check`: before the regime study (`reproduce metaworld-regimes`) trains
anything without MetaWorld's goal position, whether what remains of the observation still
determines what the expert does, task by task.

Declared before its first result: for each multitask task, DEMOS demonstrations (the course
multitask's count), the last HELD_OUT of them held out; an MLP regressor from one step's observation
to the expert's action (`jobs.RegressJob`), fitted once on every entry and once without the goal's
(`metaworld_suite.GOAL`); a task is *determined* by the rest of the state when its held-out R²
without the goal is at most DROP below its R² with it. The regime study's no-goal rows leave out the
tasks that are not (declared in `regimes.REGIMES` after this table, before their first result).
"""
from ..envs import suite as get_suite
from .jobs import RegressJob, demos_version
from .table import ResultsTable

DEMOS, HELD_OUT, STEPS, DROP = 25, 5, 3000, 0.1
FAST = dict(demos=4, held_out=1, steps=20)


def reproduce(budget="course", out=None, suite="metaworld", jobs_at_once=2, progress=True, command=None,
              executor="local", address=None, overwrite=False):
    suite = get_suite(suite)
    from ..envs.metaworld_suite import GOAL

    experiment = f"{suite.name}-goal-check"
    table = ResultsTable(out, experiment, budget, overwrite)
    fast = budget == "fast"
    settings = {"demos": FAST["demos"] if fast else DEMOS, "held_out": FAST["held_out"] if fast else HELD_OUT,
                "steps": FAST["steps"] if fast else STEPS, "drop": DROP, "settle": suite.recipe.settle,
                "goal_entries": list(range(GOAL.start, GOAL.stop))}
    data = table.header(
        experiment=f"{experiment}: is the expert's action predictable from the observation without the goal?",
        command=command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --out {table.path}",
        settings=settings, tasks=suite.task_names("pretrain"), rows={})
    jobs = {}
    for task in data["tasks"]:
        kept = table.old.get("rows", {}).get(task)
        if kept and demos_version(kept) == suite.demos_version:
            data["rows"][task] = kept
        else:
            jobs[task] = RegressJob(task, settings["demos"], tuple(settings["goal_entries"]), settings["held_out"],
                                    settings["steps"], settle=settings["settle"])

    def record(task, res):
        data["rows"][task] = {**res, "determined": res["r2_without"] >= res["r2_all"] - DROP}

    def summarize(data):
        data["determined"] = [t for t in data["tasks"] if data["rows"].get(t, {}).get("determined")]
        data["not_determined"] = [t for t in data["tasks"] if t in data["rows"] and not data["rows"][t]["determined"]]

    return table.run(jobs, record, summarize, jobs_at_once, progress, executor, address)


def lines(data):
    return [f"{t:18s} R² with the goal {r['r2_all']:.3f}  without {r['r2_without']:.3f}  "
            f"{'determined' if r['determined'] else 'NOT determined'}" for t, r in data["rows"].items()]
