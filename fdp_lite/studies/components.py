"""`reproduce arm-components` (the paper's Table VIII on the arm tasks): FDP with K = 2..7
components, once at the course policy's width (equal gradient steps, the parameters grow with K)
and once with the width chosen so the parameter count matches K = 4's; and each component of the
K = 4 policy run alone (`predict_action(component=i)`) beside the composition.

Every row is one training run (seed 0) with the arm recipe and the budget's steps, scored on the
evaluation seeds of seed 0 (EVAL_SEED ..), as `reproduce arm-multitask` scores its seed 0. The
K = 4 row is that table's seed-0 FDP, not trained again. Resumable: a row already in the table
whose checkpoint matches is kept. `run_rows` is shared with `reproduce arm-demos`.
"""
from pathlib import Path

from ..envs import suite as get_suite
from ..paths import REPO, repo_relative
from ..pipeline import EVAL_SEED, POLICY
from ..policies import PolicyConfig, make_policy, match_params
from ..settings import split_change
from .jobs import AloneJob, TrainJob
from .table import ResultsTable, matching_table, results_checkpoint, slug

COMPONENTS = (2, 3, 4, 5, 6, 7)
MULTITASK = "data/results/arm_multitask.json"
KEEP = ("K=2", "K=3", "K=5")  # committed checkpoints (notebook 08's similarity heatmaps use K = 2..5)


def reproduce(budget="course", out=None, pretrained=None, jobs_at_once=2, progress=True, command=None,
              executor="local", address=None, overwrite=False):
    """FDP with K = 2..7 at equal steps and at matched parameters; each K = 4 component alone."""
    suite = get_suite("arm")
    sizes = dict(obs_dim=suite.obs_dim, action_dim=suite.action_spaces["joint"])  # the windows: PolicyConfig defaults
    target = make_policy("fdp", PolicyConfig(**sizes, **POLICY)).num_params()
    rows = {}
    for k in COMPONENTS:
        if k == POLICY["num_components"]:
            rows[f"K={k}"] = ("fdp", None)
        else:
            rows[f"K={k}"] = ("fdp", {"components": k})
            cfg = PolicyConfig(**sizes, **{**POLICY, "num_components": k})
            width = match_params("fdp", cfg, target, multiple=2).width  # even widths, as when the table was made
            rows[f"K={k}, matched parameters"] = ("fdp", {"components": k, "width": width})
    multitask = Path(pretrained) if pretrained else REPO / MULTITASK
    return run_rows("arm-components", rows, budget, out, multitask, jobs_at_once, progress, command, executor,
                    address, keep=KEEP, alone=results_checkpoint(multitask, "fdp", 0), overwrite=overwrite)


def run_rows(experiment, rows, budget, out, multitask, jobs_at_once, progress, command, executor, address, keep=(),
             alone=None, overwrite=False):
    """Train and score each row ({name: (kind, change)}; change None: the multitask table's seed-0
    entry of that kind), resumably; `alone`: an FDP checkpoint whose components are also scored one
    by one (the table's `component_alone`)."""
    suite = get_suite("arm")
    table = ResultsTable(out, experiment, budget, overwrite)
    episodes = suite.eval_episodes(budget)
    multitask = Path(multitask) if multitask else REPO / MULTITASK
    mt = matching_table(multitask, "arm-multitask", budget)
    data = table.header(command=command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --out "
                                           f"{table.path}",
                        budget_settings=suite.budget[budget], policy_settings=POLICY, recipe=suite.recipe.to_dict(),
                        tasks=suite.task_names("pretrain"), seed=0,
                        eval_seeds=f"env seeds {EVAL_SEED} .. + {episodes - 1} per task", rows={})
    tasks = tuple(data["tasks"])
    jobs = {}
    for name, (kind, change) in rows.items():
        prev = [r for r in mt.get("policies", {}).get(kind, {}).get("per_seed", []) if r["seed"] == 0]
        if change is None and prev:
            data["rows"][name] = {"kind": kind, "recipe_change": {}, "from": repo_relative(multitask), **prev[0]}
            continue
        recipe, settings = split_change(change)
        job = TrainJob(kind, tasks, 0, budget, table.checkpoint(f"{slug(name)}_{kind}.pt", keep=name in keep),
                       suite.recipe.replace(**recipe), suite.train_settings(budget, **settings), EVAL_SEED, episodes)
        if name in table.old.get("rows", {}) and job.done():
            data["rows"][name] = table.old["rows"][name]
        else:
            jobs[name] = job
    if alone is not None:
        want = {"checkpoint": repo_relative(alone), "episodes": episodes}
        if all(table.old.get("component_alone", {}).get(k) == v for k, v in want.items()):
            data["component_alone"] = table.old["component_alone"]
        else:
            jobs["component alone"] = AloneJob(alone, tasks, EVAL_SEED, episodes)
    if progress:
        print(f"{experiment}: {len(jobs)} jobs to run; kept {len(data['rows'])} rows", flush=True)

    def record(key, res):
        if key == "component alone":
            data["component_alone"] = res
        else:
            res.update(res.pop("eval"))
            kind, change = rows[key]
            data["rows"][key] = {"kind": kind, "recipe_change": change or {}, **res}

    return table.run(jobs, record, None, jobs_at_once, progress, executor, address)


def lines(data):
    return ([f"{name:28s} params {r['params']:>8d}  mean success {r['mean_success']:.3f}  "
             + "  ".join(f"{t} {v['success_rate']:.2f}" for t, v in r["tasks"].items())
             for name, r in data["rows"].items()]
            + [f"{label:28s} alone: mean success {r['mean_success']:.3f}"
               for label, r in data.get("component_alone", {}).get("rows", {}).items()])
