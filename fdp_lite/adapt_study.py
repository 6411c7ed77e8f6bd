"""The adaptation study on the arm tasks (the paper's Tables III/IV on another benchmark) and on
MetaWorld (Table VI: `reproduce metaworld-adaptation`, the same code with the suite's tasks,
demonstrations and episode counts: DEMOS, EPISODES, OLD_EPISODES).

`reproduce arm-adaptation`: each pretrained multitask checkpoint of `reproduce arm-multitask`
(DP, SDP, MoDE, FDP; one per seed) is adapted to the two held-out tasks with each strategy it can
take (fdp_lite.adapt.STRATEGIES), on 10 and on 50 demonstrations per new task; each adapted
policy is scored on the new tasks and -- forgetting, beyond the paper -- on the four old ones,
beside the pretrained policy's own score on both. `reproduce arm-adapt-tuning` chose the steps
and learning rate of ADAPT_BUDGET's course row on validation seeds. Both are resumable: an entry
already in the table with the same settings is kept, not re-run.
"""
import json
from pathlib import Path

import numpy as np
import torch

from .budget import check as check_budget
from .budget import row
from .checkpoint import load_checkpoint
from .envs import suite_tasks
from .evaluate import wilson_interval
from .experiments import (
    EVAL_SEED,
    VAL_SEED,
    adapt_arm,
    evaluate_tasks,
    load_table,
    machine_info,
    results_checkpoint,
    run_jobs,
    suite_settings,
)
from .paths import REPO, build_dir, repo_relative, write_json_atomic

KINDS = {"full": ("dp", "sdp", "mode", "fdp"), "router": ("sdp", "mode", "fdp"),
         "router_encoder": ("sdp", "mode", "fdp"), "new_module": ("sdp", "mode", "fdp")}
# per suite: demonstrations per new task, evaluation episodes per new task and per old task
# (MetaWorld: the paper's 10 demonstrations and 60 episodes; the old tasks' forgetting, beyond the paper, on 20)
DEMOS = {"arm": {"fast": (3,), "course": (10, 50), "full": (10, 50)},
         "metaworld": {"fast": (3,), "course": (10,), "full": (10,)}}
EPISODES = {"arm": {"fast": 3, "course": 40, "full": 100}, "metaworld": {"fast": 3, "course": 60, "full": 60}}
OLD_EPISODES = {"arm": EPISODES["arm"], "metaworld": {"fast": 2, "course": 20, "full": 40}}
# the tuning study: one shared (steps, lr) for every strategy, chosen on validation seeds
TUNING = {"strategies": (("fdp", "new_module"), ("fdp", "full"), ("dp", "full")),
          "settings": [dict(steps=s, lr=lr) for s in (1000, 3000) for lr in (1e-4, 1e-3)],
          "demos": 10, "episodes": 20, "old_episodes": 10}


def _adapt_job(args):
    """One job in a worker process: adapt (unless strategy is None: the pretrained policy as it is),
    then score on the new and the old tasks; returns the result entry."""
    torch.set_num_threads(1)
    a = dict(args)
    res = {"seed": a["seed"], "pretrained_checkpoint": repo_relative(a["checkpoint"])}
    if a["strategy"] is None:
        policy = load_checkpoint(a["checkpoint"])
    else:
        log = adapt_arm(a["checkpoint"], a["strategy"], a["new_tasks"], a["demos"], a["budget"], a["seed"], a["out"],
                        progress=False,
                        settings={k: a["settings"][k] for k in ("steps", "batch", "lr")})
        policy = load_checkpoint(a["out"])
        res.update({k: log[k] for k in ("steps", "batch", "lr", "train_seconds", "trainable_params", "params",
                                        "copied_component")},
                   checkpoint=repo_relative(a["out"]),
                   final_val_mse=log["val_mse"][-1]["mse"] if log["val_mse"] else None)
    res["new"] = evaluate_tasks(policy, a["new_tasks"], a["episodes"], a["eval_seed"])
    res["old"] = evaluate_tasks(policy, a["old_tasks"], a["old_episodes"], a["eval_seed"])
    return res


def _pooled(entries, part):
    """Per task success pooled over entries (seeds), with its Wilson interval; and the mean."""
    tasks = {}
    for task in entries[0][part]["tasks"]:
        s = sum(e[part]["tasks"][task]["successes"] for e in entries)
        n = sum(e[part]["tasks"][task]["episodes"] for e in entries)
        tasks[task] = {"success_rate": s / n, "successes": s, "episodes": n,
                       "ci95_pooled": [round(x, 3) for x in wilson_interval(s, n)]}
    return tasks, float(np.mean([v["success_rate"] for v in tasks.values()]))


def _summarize(r):
    r["new_tasks"], r["new_success"] = _pooled(r["per_seed"], "new")
    r["old_tasks"], r["old_success"] = _pooled(r["per_seed"], "old")
    first = r["per_seed"][0]
    for k in ("trainable_params", "params"):
        if k in first:
            r[k] = first[k]
    if "train_seconds" in first:
        r["train_seconds_mean"] = round(float(np.mean([e["train_seconds"] for e in r["per_seed"]])), 1)


def _same(entry, want):
    return all(entry.get(k) == v for k, v in want.items())


def _run(table, out, jobs, entries_of, progress, jobs_at_once, settle):
    """Run the jobs not already in the table; after each, re-summarize its row and write the table."""
    def on_result(key, res):
        r = entries_of(key)
        r["per_seed"] = sorted([e for e in r["per_seed"] if e["seed"] != res["seed"]] + [res], key=lambda e: e["seed"])
        _summarize(r)

    needed = {(t, a["demos"], settle) for a in jobs.values() if a["strategy"] for t in a["new_tasks"]}
    table["wall_seconds_before"] = table.get("wall_seconds", 0.0)
    write_json_atomic(out, table)
    run_jobs(jobs, table, out, lambda k: k if isinstance(k, str) else " ".join(map(str, k)), on_result,
             jobs_at_once, progress, worker=_adapt_job, needed=needed)
    table.pop("wall_seconds_before", None)
    write_json_atomic(out, table)
    return table


def _pretrained(results, kind, seed):
    path = results_checkpoint(results, kind, seed)
    if path is None:
        experiment = json.loads(Path(results).read_text()).get("experiment_id", "arm-multitask") \
            if Path(results).exists() else "arm-multitask"
        raise FileNotFoundError(f"pretrained: no {kind} seed {seed} checkpoint for {results}; train it with "
                                f"`python -m fdp_lite reproduce {experiment} --seeds {seed + 1}`")
    return path


def reproduce_adaptation(budget="course", seeds=3, out=None, pretrained=None, jobs_at_once=2, progress=True,
                         command=None, suite="arm"):
    """`reproduce arm-adaptation` / `metaworld-adaptation`: adapt every (kind, seed) pretrained
    checkpoint of the suite's multitask table with every strategy it takes, on each number of
    demonstrations in DEMOS[suite][budget]; evaluate on the new and old tasks (env seeds EVAL_SEED +
    1000 * seed, EPISODES / OLD_EPISODES per task). The table is written after every job."""
    budget = check_budget(budget)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds: got {seeds!r}, expected an integer >= 1")
    suite_cfg = suite_settings(suite)
    settings = row(suite_cfg["adapt_budget"], budget)
    pretrained = Path(pretrained) if pretrained else REPO / f"data/results/{suite}_multitask.json"
    new_tasks, old_tasks = suite_tasks(suite, "adapt"), suite_tasks(suite, "pretrain")
    experiment = f"{suite}-adaptation"
    out = Path(out) if out else build_dir("results") / f"{suite}_adaptation.json"
    table = load_table(out, experiment, budget) or {}
    old_rows, old_pre = table.get("rows", {}), table.get("pretrained", {})
    episodes, old_episodes, demos_list = EPISODES[suite][budget], OLD_EPISODES[suite][budget], DEMOS[suite][budget]
    table.update({"experiment_id": experiment,
                  "experiment": f"{experiment}: pretrained multitask policies adapted to the {len(new_tasks)} "
                                f"held-out tasks",
                  "command": command or (f"python -m fdp_lite reproduce {experiment} --budget {budget} --seeds "
                                         f"{seeds} --out {out}"),
                  "budget": budget, "settings": settings, "pretrained_results": repo_relative(pretrained),
                  "new_tasks": new_tasks, "old_tasks": old_tasks, "demos_per_task": list(demos_list),
                  "eval_seeds": f"env seeds {EVAL_SEED} + 1000 * seed .. + {episodes - 1} per new task, "
                                f".. + {old_episodes - 1} per old task",
                  "machine": machine_info(), "seeds_requested": seeds, "rows": {}, "pretrained": {}})
    folder = experiment.replace("-", "_")
    committed = out.parent.parent / "checkpoints" / folder if out.parent.name == "results" else out.parent
    local = build_dir("checkpoints", folder) if out.parent.name == "results" else out.parent
    jobs = {}
    base = dict(new_tasks=new_tasks, old_tasks=old_tasks, episodes=episodes, old_episodes=old_episodes, budget=budget,
                settings=settings)
    for seed in range(seeds):
        for kind in KINDS["full"]:
            ckpt = _pretrained(pretrained, kind, seed)
            want = {"seed": seed, "pretrained_checkpoint": repo_relative(ckpt)}
            r = table["pretrained"].setdefault(kind, {"kind": kind, "per_seed": []})
            kept = [e for e in old_pre.get(kind, {}).get("per_seed", []) if _same(e, want)]
            if kept:
                r["per_seed"].append(kept[0])
            else:
                jobs[(kind, "pretrained", seed)] = dict(base, checkpoint=ckpt, strategy=None, demos=0, seed=seed,
                                                        eval_seed=EVAL_SEED + 1000 * seed)
    for seed in range(seeds):
        for demos in demos_list:
            for strategy, kinds in KINDS.items():
                for kind in kinds:
                    name = f"{kind}/{strategy}/{demos}"
                    ckpt = _pretrained(pretrained, kind, seed)
                    r = table["rows"].setdefault(name, {"kind": kind, "strategy": strategy, "demos": demos,
                                                        "per_seed": []})
                    want = {"seed": seed, "pretrained_checkpoint": repo_relative(ckpt), "steps": settings["steps"],
                            "batch": settings["batch"], "lr": settings["lr"]}
                    kept = [e for e in old_rows.get(name, {}).get("per_seed", []) if _same(e, want)]
                    if kept:
                        r["per_seed"].append(kept[0])
                        continue
                    keep = kind == "fdp" and seed == 0 and demos == demos_list[0]  # committed: notebooks 07, 09
                    path = (committed if keep else local) / f"{kind}_{strategy}_d{demos}_s{seed}.pt"
                    jobs[(kind, strategy, demos, seed)] = dict(base, checkpoint=ckpt, strategy=strategy, demos=demos,
                                                               seed=seed, out=path, eval_seed=EVAL_SEED + 1000 * seed)
    for r in [*table["rows"].values(), *table["pretrained"].values()]:
        if r["per_seed"]:
            _summarize(r)
    if progress:
        print(f"{len(jobs)} jobs to run ({sum(len(r['per_seed']) for r in table['rows'].values())} adaptation "
              f"entries kept from {out})", flush=True)

    def entries_of(key):
        return table["pretrained"][key[0]] if key[1] == "pretrained" else table["rows"][f"{key[0]}/{key[1]}/{key[2]}"]

    return _run(table, out, jobs, entries_of, progress, jobs_at_once, suite_cfg["recipe"]["settle"])


def reproduce_adapt_tuning(budget="course", out=None, pretrained=None, jobs_at_once=2, progress=True,
                           command=None, suite="arm"):
    """`reproduce arm-adapt-tuning` / `metaworld-adapt-tuning`: steps x learning rate for adaptation,
    scored on validation seeds (VAL_SEED ..) with seed 0's pretrained checkpoints of the suite's
    multitask table and 10 demonstrations per new task; `choice` is the setting with the best
    validation success on the new tasks, averaged over the strategies."""
    budget = check_budget(budget)
    suite_cfg = suite_settings(suite)
    pretrained = Path(pretrained) if pretrained else REPO / f"data/results/{suite}_multitask.json"
    experiment = f"{suite}-adapt-tuning"
    out = Path(out) if out else build_dir("results") / f"{suite}_adapt_tuning.json"
    fast = budget == "fast"
    study = {**TUNING, **(dict(settings=[dict(steps=10, lr=1e-4), dict(steps=10, lr=1e-3)], demos=3, episodes=2,
                               old_episodes=1) if fast else {})}
    table = load_table(out, experiment, budget) or {}
    old_rows = table.get("rows", {})
    new_tasks, old_tasks = suite_tasks(suite, "adapt"), suite_tasks(suite, "pretrain")
    batch = row(suite_cfg["adapt_budget"], budget)["batch"]
    table.update({"experiment_id": experiment,
                  "experiment": f"{experiment}: adaptation steps and learning rate on validation seeds",
                  "command": command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --out {out}",
                  "budget": budget, "batch": batch, "demos_per_task": study["demos"],
                  "pretrained_results": repo_relative(pretrained),
                  "validation": f"{study['episodes']} episodes per new task and {study['old_episodes']} per old task "
                                f"on env seeds {VAL_SEED}.. (never the evaluation seeds {EVAL_SEED}..)",
                  "machine": machine_info(), "rows": {}})
    jobs = {}
    for kind, strategy in study["strategies"]:
        ckpt = _pretrained(pretrained, kind, 0)
        for s in study["settings"]:
            name = f"{kind}/{strategy}/steps {s['steps']}/lr {s['lr']:g}"
            settings = {**s, "batch": batch}
            r = table["rows"].setdefault(name, {"kind": kind, "strategy": strategy, **settings, "per_seed": []})
            want = {"seed": 0, "pretrained_checkpoint": repo_relative(ckpt), **settings}
            kept = [e for e in old_rows.get(name, {}).get("per_seed", []) if _same(e, want)]
            if kept:
                r["per_seed"] = kept
                _summarize(r)
                continue
            path = build_dir("checkpoints", f"{suite}_adapt_tuning") / f"{kind}_{strategy}_{s['steps']}_{s['lr']:g}.pt"
            jobs[name] = dict(checkpoint=ckpt, strategy=strategy, demos=study["demos"], seed=0, out=path,
                              new_tasks=new_tasks, old_tasks=old_tasks, episodes=study["episodes"],
                              old_episodes=study["old_episodes"], budget=budget, settings=settings,
                              eval_seed=VAL_SEED)
    table = _run(table, out, jobs, lambda name: table["rows"][name], progress, jobs_at_once,
                 suite_cfg["recipe"]["settle"])
    scores = {}
    for r in table["rows"].values():
        if r["per_seed"]:
            scores.setdefault((r["steps"], r["lr"]), []).append(r["new_success"])
    table["mean_new_success_by_setting"] = {f"steps {s}, lr {lr:g}": round(float(np.mean(v)), 4)
                                            for (s, lr), v in sorted(scores.items())}
    if scores:
        s, lr = max(scores, key=lambda k: (np.mean(scores[k]), -k[0]))  # ties: the fewer steps
        table["choice"] = {"steps": s, "lr": lr}
    write_json_atomic(out, table)
    return table

