"""`reproduce arm-retention-tuning` / `metaworld-retention-tuning`: the weight λ of the retention term of
FDP's two retaining new-module adaptations, chosen on validation seeds: "new_module_anchored" (the router
held on old-task observations, fdp_lite.adapt.Anchored) and "new_module_gated" (a gate trained towards 0
there and 1 on the new tasks, fdp_lite.adapt.Gated).

Declared before its first result: seed 0's pretrained FDP of the suite's multitask table, adapted to the
held-out tasks with 10 demonstrations per new task at the suite's adaptation budget row (at the course
budget ROW: the 1000 steps at lr 1e-3 both suites' row had when this study ran), λ in
RETENTIONS[strategy] (anchored λ = 0 is plain "new_module" with the same data pipeline; the gated rows
were added after the anchored ones had run, declared before their own first result), the retention
term reading the observations of OLD_DEMOS demonstrations per old task; scored on validation seeds
(VAL_SEED ..), 20 episodes per new task and 10 per old task. `choice[strategy]`: the λ with the highest
validation success averaged over the new and the old tasks (each task weighted equally; ties: the
smaller λ). Resumable like the other studies.
"""
import numpy as np

from ..paths import repo_relative
from ..pipeline import EVAL_SEED, OLD_DEMOS, VAL_SEED
from .adapt_tuning import start
from .adaptation import pretrained_checkpoint, run_entries, same, summarize_row
from .jobs import AdaptJob

RETENTIONS = {"new_module_anchored": (0.0, 0.1, 1.0, 10.0), "new_module_gated": (0.1, 1.0, 10.0)}
# the course budget's steps and lr, pinned when MetaWorld's course row moved to 3000 steps after this study had run
ROW = {"course": dict(steps=1000, lr=1e-3)}
SHORT = {"new_module_anchored": "anchored", "new_module_gated": "gated"}  # checkpoint names
STUDY = {"demos": 10, "episodes": 20, "old_episodes": 10, "old_demos": OLD_DEMOS}
FAST = dict(demos=3, episodes=2, old_episodes=1, old_demos=2)


def reproduce(budget="course", out=None, suite="arm", pretrained=None, jobs_at_once=2, progress=True, command=None,
              executor="local", address=None, overwrite=False):
    suite, experiment, table, pretrained, new_tasks, old_tasks = start("retention-tuning", suite, budget, out,
                                                                       pretrained, overwrite)
    study = {**STUDY, **(FAST if budget == "fast" else {})}
    settings = suite.adapt_settings(budget, study["demos"], **ROW.get(budget, {}))
    data = table.header(
        experiment=f"{experiment}: the retention weight of FDP's retaining new modules (anchored, gated), on "
                   f"validation seeds",
        command=command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --out {table.path}",
        settings=settings.to_dict(), demos_per_task=study["demos"], pretrained_results=repo_relative(pretrained),
        old_data={"demos_per_task": study["old_demos"], "reads": "observations"},
        validation=f"{study['episodes']} episodes per new task and {study['old_episodes']} per old task on env seeds "
                   f"{VAL_SEED}.. (never the evaluation seeds {EVAL_SEED}..)", rows={})
    ckpt = pretrained_checkpoint(pretrained, "fdp", 0, suite)
    jobs = {}
    for strategy, weight in [(s, w) for s, weights in RETENTIONS.items() for w in weights]:
        name = f"fdp/{strategy}/retention {weight:g}"
        r = data["rows"][name] = {"kind": "fdp", "strategy": strategy, "retention": weight, "per_seed": []}
        kept = [e for e in table.old.get("rows", {}).get(name, {}).get("per_seed", [])
                if same(e, seed=0, pretrained_checkpoint=repo_relative(ckpt), demos_version=suite.demos_version)]
        if kept:
            r["per_seed"] = kept
            summarize_row(r)
            continue
        jobs[name] = AdaptJob(ckpt, strategy, new_tasks, old_tasks, 0, budget, settings, VAL_SEED,
                              study["episodes"], study["old_episodes"],
                              table.checkpoint(f"fdp_{SHORT[strategy]}_{weight:g}.pt"), suite.recipe.settle,
                              study["old_demos"], weight)
    if progress:
        print(f"{len(data['rows']) - len(jobs)} rows already done; {len(jobs)} to run", flush=True)
    run_entries(table, jobs, lambda name: data["rows"][name], jobs_at_once, progress, executor, address)
    data["choice"] = {}
    for strategy in RETENTIONS:
        done = {name: r for name, r in data["rows"].items() if r["per_seed"] and r["strategy"] == strategy}
        if done:
            score = {name: float(np.mean([v["success_rate"] for part in ("new_tasks", "old_tasks")
                                          for v in r[part].values()])) for name, r in done.items()}
            best = max(done, key=lambda n: (round(score[n], 6), -done[n]["retention"]))
            data["choice"][strategy] = {"retention": done[best]["retention"], "validation_success": score[best],
                                        "by_retention": {str(r["retention"]): score[n] for n, r in done.items()}}
    return table.write()


def lines(data):
    out = [f"{name:40s} new {r['new_success']:.3f}  old {r['old_success']:.3f}"
           for name, r in data["rows"].items() if r["per_seed"]]
    return out + [f"choice for {strategy}: retention {c['retention']:g} (validation success "
                  f"{c['validation_success']:.3f})" for strategy, c in data.get("choice", {}).items()]
