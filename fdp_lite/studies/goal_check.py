"""`reproduce metaworld-goal-check`: before the regime study (`reproduce metaworld-regimes`) trains
anything without MetaWorld's goal position, whether what remains of the observation still
determines what the expert does, task by task.

Declared before its first result: for each multitask task, DEMOS demonstrations (the course
multitask's count), the last HELD_OUT of them held out; an MLP regressor from one step's observation
to the expert's action (`jobs.RegressJob`), fitted once on every entry and once without the goal's
(`metaworld_suite.GOAL`); a task passes this *action test* when its held-out R² without the goal is at
most DROP below its R² with it.

The action test alone was too weak: scored over whole episodes, it passed assembly and
peg-insert-side, whose goal the rest of the observation does not give (the regime study's first
no-goal runs fell to about 0.2 on both). Declared after those runs, before this table was remade:
the *goal test*, on the first observation of RESETS episodes (env seeds 0 .. RESETS-1, never the
validation or evaluation seeds): each goal coordinate that varies, predicted by least squares from
the other entries, fitted on the first 4/5 of the resets and scored on the rest (`jobs._reset_fit`),
must reach a held-out R² of GOAL_R2; a coordinate that does not vary gives nothing away. A task is
*determined* when it passes both. The regime study's "determined tasks" rows train and score on
those only (`regimes.REGIMES`).
"""
from ..envs import suite as get_suite
from .jobs import RegressJob, demos_version
from .table import ResultsTable

DEMOS, HELD_OUT, STEPS, DROP = 25, 5, 3000, 0.1
RESETS, GOAL_R2 = 200, 0.9
FAST = dict(demos=4, held_out=1, steps=20, resets=10)


def reproduce(budget="course", out=None, suite="metaworld", jobs_at_once=2, progress=True, command=None,
              executor="local", address=None, overwrite=False):
    suite = get_suite(suite)
    from ..envs.metaworld_suite import GOAL

    experiment = f"{suite.name}-goal-check"
    table = ResultsTable(out, experiment, budget, overwrite)
    fast = budget == "fast"
    settings = {"demos": FAST["demos"] if fast else DEMOS, "held_out": FAST["held_out"] if fast else HELD_OUT,
                "steps": FAST["steps"] if fast else STEPS, "drop": DROP, "settle": suite.recipe.settle,
                "goal_entries": list(range(GOAL.start, GOAL.stop)),
                "resets": FAST["resets"] if fast else RESETS, "goal_r2": GOAL_R2}
    data = table.header(
        experiment=f"{experiment}: is the expert's action predictable from the observation without the goal?",
        command=command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --out {table.path}",
        settings=settings, tasks=suite.task_names("pretrain"), rows={})
    jobs = {}
    for task in data["tasks"]:
        kept = table.old.get("rows", {}).get(task)
        if kept and demos_version(kept) == suite.demos_version and "reset_r2" in kept:
            data["rows"][task] = kept
        else:
            jobs[task] = RegressJob(task, settings["demos"], tuple(settings["goal_entries"]), settings["held_out"],
                                    settings["steps"], settle=settings["settle"], resets=settings["resets"])

    def record(task, res):
        actions = res["r2_without"] >= res["r2_all"] - DROP
        goal = all(r2 is None or r2 >= GOAL_R2 for r2 in res["reset_r2"].values())
        data["rows"][task] = {**res, "action_test": actions, "goal_test": goal, "determined": actions and goal}

    def summarize(data):
        data["determined"] = [t for t in data["tasks"] if data["rows"].get(t, {}).get("determined")]
        data["not_determined"] = [t for t in data["tasks"] if t in data["rows"] and not data["rows"][t]["determined"]]

    return table.run(jobs, record, summarize, jobs_at_once, progress, executor, address)


def goal_text(reset_r2):
    """Each goal coordinate's held-out R² from the other entries at reset ("fixed": it does not vary)."""
    return " ".join("fixed" if r2 is None else f"{r2:.2f}" for r2 in reset_r2.values())


def lines(data):
    return [f"{t:18s} action R² with the goal {r['r2_all']:.3f}  without {r['r2_without']:.3f}  "
            f"goal from the rest {goal_text(r['reset_r2'])}  {'determined' if r['determined'] else 'NOT determined'}"
            for t, r in data["rows"].items()]
