"""How many components, and how many demonstrations: FDP on the 4 pretraining arm tasks.

`reproduce arm-components` (the paper's Table VIII on the arm tasks): FDP with K = 2..7
components, once at the arm policy's width (equal gradient steps, the parameters grow with K) and
once with the width chosen so the parameter count matches K = 4's; and each component of the
K = 4 policy run alone (`predict_action(component=i)`) beside the composition.
`reproduce arm-demos`: FDP and DP trained on 10, 25, 50, 100 demonstrations per task.

Every row is one training run (seed 0) with the arm recipe and the budget's steps, scored on the
evaluation seeds of seed 0 (EVAL_SEED ..), as `reproduce arm-multitask` scores its seed 0. The
K = 4 row and the 200-demonstration rows are that table's seed-0 FDP and DP, not trained again.
Both commands are resumable: a row already in the table whose checkpoint matches is kept.
"""
from pathlib import Path

import numpy as np
import torch

from .budget import ARM_BUDGET
from .budget import check as check_budget
from .checkpoint import load_checkpoint
from .envs import ACTION_SPACES, OBS_DIM, task_names
from .evaluate import evaluate
from .experiments import (
    ARM_POLICY,
    ARM_RECIPE,
    EVAL_SEED,
    _checkpoint_matches,
    _job,
    load_table,
    machine_info,
    results_checkpoint,
    run_jobs,
    slug,
)
from .paths import REPO, build_dir, repo_relative, write_json_atomic
from .policies import PolicyConfig, make_policy

COMPONENTS = (2, 3, 4, 5, 6, 7)
DEMO_COUNTS = (10, 25, 50, 100)
MULTITASK = "data/results/arm_multitask.json"
KEEP = ("K=2", "K=3", "K=5")  # committed checkpoints (notebook 08's similarity heatmaps use K = 2..5)


def matched_width(k, sizes, target):
    """The component width (even, 16..512) at which FDP with `k` components has the parameter count
    nearest `target`; the count grows with the width, so a bisection finds it."""
    def params(w):
        return make_policy("fdp", PolicyConfig(**sizes, **{**ARM_POLICY, "width": w, "num_components": k})).num_params()
    lo, hi = 8, 256  # in units of 2: widths 16 .. 512
    while lo < hi:  # the first width whose count reaches the target
        mid = (lo + hi) // 2
        lo, hi = (mid + 1, hi) if params(2 * mid) < target else (lo, mid)
    return min({2 * max(lo - 1, 8), 2 * lo}, key=lambda w: (abs(params(w) - target), w))


def _alone_job(args):
    """Each component of an FDP checkpoint alone, and the composition, on every task."""
    torch.set_num_threads(1)
    ckpt, tasks, seed, episodes = args
    policy = load_checkpoint(ckpt, kind="fdp")
    out = {}
    for label, options in [(f"component {i}", {"component": i}) for i in range(policy.num_components)] + \
            [("composed", None)]:
        out[label] = {}
        for task in tasks:
            r = evaluate(policy, task, episodes, seed=seed, progress=False, options=options)
            out[label][task] = {"successes": r["successes"], "episodes": r["episodes"],
                                "success_rate": r["success_rate"], "ci95": [round(x, 3) for x in r["ci95"]]}
        out[label]["mean_success"] = float(np.mean([out[label][t]["success_rate"] for t in tasks]))
    return {"checkpoint": repo_relative(ckpt), "rows": out}


def _study(name, rows, budget, out, multitask, jobs_at_once, progress, command, committed=(), alone=None):
    """Train and evaluate each row ({name: (kind, recipe change)}; change None: the arm-multitask
    table's seed-0 entry of that kind), resumably; `alone`: an FDP checkpoint whose components are
    also evaluated one by one (the table's `component_alone`)."""
    b = ARM_BUDGET[budget]
    tasks = task_names("pretrain")
    multitask = Path(multitask) if multitask else REPO / MULTITASK
    mt = load_table(multitask, "arm-multitask", budget) or {}
    old = load_table(out, name, budget) or {}
    folder = name.replace("-", "_")
    in_results = out.parent.name == "results"
    table = {"experiment_id": name, "command": command, "budget": budget, "budget_settings": b,
             "policy_settings": ARM_POLICY, "recipe": ARM_RECIPE, "tasks": tasks, "seed": 0,
             "eval_seeds": f"env seeds {EVAL_SEED} .. + {b['eval_episodes'] - 1} per task",
             "machine": machine_info(), "rows": {}, "wall_seconds_before": old.get("wall_seconds", 0.0)}
    jobs = {}
    for row_name, (kind, change) in rows.items():
        prev = [r for r in mt.get("policies", {}).get(kind, {}).get("per_seed", []) if r["seed"] == 0]
        if change is None and prev:
            table["rows"][row_name] = {"kind": kind, "recipe_change": {}, "from": repo_relative(multitask), **prev[0]}
            continue
        change = change or {}
        root = build_dir("checkpoints", folder) if in_results else out.parent
        if in_results and row_name in committed:
            root = out.parent.parent / "checkpoints" / folder
        ckpt = root / f"{slug(row_name)}_{kind}.pt"
        if row_name in old.get("rows", {}) and _checkpoint_matches(ckpt, kind, 0, change, budget, tasks):
            table["rows"][row_name] = old["rows"][row_name]
        else:
            jobs[row_name] = (kind, 0, budget, ckpt, change, tasks, EVAL_SEED, b["eval_episodes"], {"eval": None})
    if alone is not None:
        want = {"checkpoint": repo_relative(alone), "episodes": b["eval_episodes"]}
        if all(old.get("component_alone", {}).get(k) == v for k, v in want.items()):
            table["component_alone"] = old["component_alone"]
        else:
            jobs["component alone"] = (alone, tasks, EVAL_SEED, b["eval_episodes"])
    if progress:
        print(f"{name}: {len(jobs)} jobs to run; kept {len(table['rows'])} rows", flush=True)

    def on_result(key, res):
        if key == "component alone":
            table["component_alone"] = res
            return
        res.update(res.pop("eval"))
        kind, change = rows[key]
        table["rows"][key] = {"kind": kind, "recipe_change": change or {}, **res}

    needed = {(t, {**b, **a[4]}["demos"], ARM_RECIPE["settle"]) for a in jobs.values() if len(a) > 4 for t in a[5]}
    write_json_atomic(out, table)
    run_jobs(jobs, table, out, str, on_result, jobs_at_once, progress, worker=_dispatch, needed=needed)
    table.pop("wall_seconds_before", None)
    write_json_atomic(out, table)
    return table


def _dispatch(args):
    """A study job in a worker process: a component-alone evaluation (4 args) or a training row."""
    return _alone_job(args) if len(args) == 4 else _job(args)



def reproduce_arm_components(budget="course", out=None, multitask=None, jobs_at_once=2, progress=True,
                             command=None):
    """FDP with K = 2..7 at equal steps and at matched parameters; each K = 4 component alone."""
    budget = check_budget(budget)
    out = Path(out) if out else build_dir("results") / "arm_components.json"
    sizes = dict(obs_dim=OBS_DIM, action_dim=ACTION_SPACES["joint"])  # the windows: PolicyConfig defaults
    target = make_policy("fdp", PolicyConfig(**sizes, **ARM_POLICY)).num_params()
    rows = {}
    for k in COMPONENTS:
        if k == ARM_POLICY["num_components"]:
            rows[f"K={k}"] = ("fdp", None)
        else:
            rows[f"K={k}"] = ("fdp", {"components": k})
            rows[f"K={k}, matched parameters"] = ("fdp", {"components": k, "width": matched_width(k, sizes, target)})
    multitask = Path(multitask) if multitask else REPO / MULTITASK
    return _study("arm-components", rows, budget, out, multitask, jobs_at_once, progress,
                  command or f"python -m fdp_lite reproduce arm-components --budget {budget} --out {out}",
                  committed=KEEP, alone=results_checkpoint(multitask, "fdp", 0))


def reproduce_arm_demos(budget="course", out=None, multitask=None, jobs_at_once=2, progress=True, command=None):
    """FDP and DP on 10, 25, 50, 100 demonstrations per task (and the budget's own count)."""
    budget = check_budget(budget)
    out = Path(out) if out else build_dir("results") / "arm_demos.json"
    rows = {}
    for kind in ("fdp", "dp"):
        for n in DEMO_COUNTS + (ARM_BUDGET[budget]["demos"],):
            rows[f"{kind}, {n} demos"] = (kind, None if n == ARM_BUDGET[budget]["demos"] else {"demos": n})
    return _study("arm-demos", rows, budget, out, multitask, jobs_at_once, progress,
                  command or f"python -m fdp_lite reproduce arm-demos --budget {budget} --out {out}")
