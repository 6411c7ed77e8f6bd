"""`reproduce arm-recipe` / `metaworld-recipe`: which representation and training settings make a
suite's policies learn, one factor at a time from a base row.

Rows are trained on the suite's pretraining tasks (DP, seed 0) and scored on validation seeds
(VAL_SEED ..) and held-out demonstrations only, never the evaluation seeds. `eval_only` rows score
the base row's checkpoint again with a different sampler or gripper handling. The study's models
stay local (build/checkpoints/); only its table is committed.
"""
from ..envs import suite as get_suite
from ..pipeline import EVAL_SEED, POLICY, VAL_SEED
from ..settings import split_change
from .jobs import TrainJob
from .table import ResultsTable, slug

ARM = {
    "policy": "dp",
    "base": dict(prediction="sample", action="ee_rel", obs="all", gripper="raw", balance=True, settle=0,
                 demos=200, steps=4000, batch=256),
    "rows": {
        "base": {},
        "epsilon prediction": dict(prediction="epsilon"),
        "absolute joint targets": dict(action="joint_abs"),
        "relative joint targets": dict(action="joint_rel"),
        "absolute end-effector targets": dict(action="ee_abs"),
        "50 demos per task": dict(demos=50),
        "500 demos per task": dict(demos=500),
        "8000 steps": dict(steps=8000),
        "2000 steps": dict(steps=2000),
        "wider (FDP width 192)": dict(width=192),
        "no hand-relative object positions": dict(obs="absolute"),
        "uniform window sampling": dict(balance=False),
        "8 expert steps past success": dict(settle=8),
        # combinations with the best single change (relative joint targets), to confirm it holds there
        "relative joint targets, 8000 steps": dict(action="joint_rel", steps=8000),
        "relative joint targets, 8 steps past success": dict(action="joint_rel", settle=8),
        "relative joint targets, 8000 steps of batch 128": dict(action="joint_rel", steps=8000, batch=128),
        "relative joint targets, 16000 steps of batch 128": dict(action="joint_rel", steps=16000, batch=128),
        "relative joint targets, 12000 steps of batch 128": dict(action="joint_rel", steps=12000, batch=128),
        "relative joint targets, 12000 steps of batch 128, 8 steps past success": dict(
            action="joint_rel", steps=12000, batch=128, settle=8),
    },
    "eval_only": {"DDPM-100 sampler": dict(sampler="ddpm"), "binary gripper": dict(binary_action_dims=(4,))},
    "episodes": 20,
    "question": "which representation and training settings make the arm policies learn",
}

# MetaWorld's check of the arm recipe: the course budget as the base, and whether more
# demonstrations change validation success (DP, as the arm study).
_MW = get_suite("metaworld")
METAWORLD = {
    "policy": "dp",
    "base": {**_MW.recipe.to_dict(), **{k: _MW.budget["course"][k] for k in ("demos", "steps", "batch")}},
    "rows": {"base": {}, "100 demos per task": dict(demos=100)},
    "eval_only": {},
    "episodes": 20,
    "question": "whether the arm recipe, more demonstrations or fewer steps suit MetaWorld",
}
STUDIES = {"arm": ARM, "metaworld": METAWORLD}
FAST = dict(demos=3, steps=20)  # the fast budget's rows: the same study, tiny


def reproduce(budget="course", out=None, suite="arm", jobs_at_once=2, progress=True, command=None,
              executor="local", address=None, overwrite=False):
    suite = get_suite(suite)
    study = STUDIES[suite.name]
    experiment = f"{suite.name}-recipe"
    table = ResultsTable(out, experiment, budget, overwrite)
    old = table.old.get("rows", {})
    episodes = study["episodes"] if budget != "fast" else 2
    scale = FAST if budget == "fast" else {}
    data = table.header(
        experiment=f"{experiment}: {study['question']}",
        command=command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --out {table.path}",
        policy=study["policy"], base={**study["base"], **scale}, policy_settings=POLICY,
        tasks=suite.task_names("pretrain"),
        validation=f"{episodes} episodes per task on env seeds {VAL_SEED}.. (never the evaluation seeds "
                   f"{EVAL_SEED}..); validation MSE on the held-out 10% of demonstrations", rows={})
    jobs, skipped = {}, []
    for name, change in study["rows"].items():
        recipe, settings = split_change({**study["base"], **change, **scale})
        scores = (("eval", None), *(study["eval_only"].items() if name == "base" else ()))
        job = TrainJob(study["policy"], tuple(data["tasks"]), 0, budget, table.checkpoint(f"{slug(name)}.pt"),
                       suite.recipe.replace(**recipe), suite.train_settings(budget, **settings), VAL_SEED, episodes,
                       scores)
        produced = [name] + [k for k, _ in scores[1:]]  # the rows this job writes
        if all(k in old for k in produced) and job.done():
            data["rows"].update({k: old[k] for k in produced})
            skipped.append(name)
        else:
            jobs[name] = job
    if progress:
        print(f"skipping {len(skipped)} rows already done: {', '.join(skipped) or 'none'}; {len(jobs)} to run",
              flush=True)

    def record(name, res):
        recipe = {**study["base"], **study["rows"][name], **scale}
        extra = {k: res.pop(k) for k in list(study["eval_only"]) if k in res}
        res.update(res.pop("eval"))
        data["rows"][name] = {"change": study["rows"][name], "recipe": recipe, **res}
        for k, v in extra.items():
            data["rows"][k] = {"change": study["eval_only"][k], "recipe": recipe, "eval_only_of": name,
                               **{f: res[f] for f in ("train_seconds", "checkpoint", "params", "width",
                                                      "final_val_mse")}, **v}

    return table.run(jobs, record, rank, jobs_at_once, progress, executor, address)


def rank(data):
    data["ranking"] = sorted(data["rows"], key=lambda k: -data["rows"][k]["mean_success"])


def lines(data):
    return [f"{name:36s} val success {data['rows'][name]['mean_success']:.3f}  val mse "
            f"{data['rows'][name]['final_val_mse']}  train {data['rows'][name]['train_seconds']} s"
            for name in data["ranking"]]
