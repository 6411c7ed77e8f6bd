"""`reproduce arm-adapt-tuning` / `metaworld-adapt-tuning`: steps x learning rate for adaptation,
scored on validation seeds (VAL_SEED ..) with seed 0's pretrained checkpoints of the suite's
multitask table and 10 demonstrations per new task; `choice` is the setting with the best
validation success on the new tasks, averaged over the strategies. It chose the steps and learning
rate of each suite's adaptation budget (`Suite.adapt_budget`). Resumable like the adaptation study.

The strategies that keep the old skills (fdp_lite.adapt.RETAINED; declared after the shared choice,
before their own first result) get a setting of their own, `choice_by_strategy`: the one of OWN with
the best validation success averaged over the two axes (the new tasks' mean and the old tasks'
mean; ties: the fewer steps), at the retention weight λ the retention tuning chose (`Suite.retention`;
1, declared and not tuned, for the full fine-tunings).
A setting whose training took over MAX_TRAIN_SECONDS (the course's bound on one adaptation run, on
one core) is not eligible: a rule added after the first results, when FDP's full_distill at 2000
steps took 164 s. OWN drops the shared grid's lr 1e-4 (last or near it for every strategy there) and 3000 steps (the
full fine-tunings with an old batch beside the new one would train for over 2 minutes), and adds
lr 3e-3 and 2000 steps. OWN_EXTRA gives OWN's grid to rows the shared setting trains for too long on a
suite (MetaWorld's SDP and MoDE full_distill at its 3000 steps).
"""
from pathlib import Path

import numpy as np

from ..adapt import RETAINED
from ..envs import suite as get_suite
from ..paths import REPO, repo_relative
from ..pipeline import EVAL_SEED, OLD_DEMOS, RETENTION, VAL_SEED
from .adaptation import pretrained_checkpoint, run_entries, same, summarize_row
from .jobs import AdaptJob
from .table import ResultsTable

# one shared (steps, lr) for every strategy, chosen on validation seeds
STUDY = {"strategies": (("fdp", "new_module"), ("fdp", "full"), ("dp", "full")),
         "settings": [dict(steps=s, lr=lr) for s in (1000, 3000) for lr in (1e-4, 1e-3)],
         "demos": 10, "episodes": 20, "old_episodes": 10, "old_demos": OLD_DEMOS}
FAST = dict(settings=[dict(steps=10, lr=1e-4), dict(steps=10, lr=1e-3)], demos=3, episodes=2, old_episodes=1,
            old_demos=2)
MAX_TRAIN_SECONDS = 120
# the retaining strategies' own settings (see the module docstring), and the λ each trains with
OWN = {"strategies": (("fdp", "new_module_anchored"), ("fdp", "new_module_gated"), ("fdp", "full_distill"),
                      ("dp", "full_distill"), ("fdp", "full_replay"), ("dp", "full_replay")),
       "settings": [dict(steps=1000, lr=1e-3), dict(steps=1000, lr=3e-3), dict(steps=2000, lr=1e-3)]}
OWN_FAST = dict(settings=[dict(steps=10, lr=1e-3), dict(steps=20, lr=1e-3)])
# rows a suite's shared setting trains for over MAX_TRAIN_SECONDS on one core, given OWN's grid too
# (added after MetaWorld's shared row moved to 3000 steps: SDP's and MoDE's full_distill took 143 s
# there alone on one core, `bench --adapt metaworld`; declared before their own first result)
OWN_EXTRA = {"metaworld": (("sdp", "full_distill"), ("mode", "full_distill"))}



def start(study, suite, budget, out, pretrained, overwrite):
    """What an adaptation tuning study starts from: (the Suite, the experiment "<suite>-<study>", its
    ResultsTable, the pretrained multitask results (default: the suite's committed table), the new
    tasks, the old tasks)."""
    suite = get_suite(suite)
    experiment = f"{suite.name}-{study}"
    pretrained = Path(pretrained) if pretrained else REPO / f"data/results/{suite.name}_multitask.json"
    return (suite, experiment, ResultsTable(out, experiment, budget, overwrite), pretrained,
            tuple(suite.task_names("adapt")), tuple(suite.task_names("pretrain")))


def reproduce(budget="course", out=None, suite="arm", pretrained=None, jobs_at_once=2, progress=True, command=None,
              executor="local", address=None, overwrite=False):
    suite, experiment, table, pretrained, new_tasks, old_tasks = start("adapt-tuning", suite, budget, out, pretrained,
                                                                       overwrite)
    study = {**STUDY, **(FAST if budget == "fast" else {})}
    batch = suite.adapt_budget[budget]["batch"]
    data = table.header(
        experiment=f"{experiment}: adaptation steps and learning rate on validation seeds",
        command=command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --out {table.path}",
        batch=batch, demos_per_task=study["demos"], pretrained_results=repo_relative(pretrained),
        validation=f"{study['episodes']} episodes per new task and {study['old_episodes']} per old task on env seeds "
                   f"{VAL_SEED}.. (never the evaluation seeds {EVAL_SEED}..)", rows={})
    old_rows = table.old.get("rows", {})
    jobs = {}
    own = OWN["settings"] if budget != "fast" else OWN_FAST["settings"]
    grid = [(kind, strategy, study["settings"]) for kind, strategy in study["strategies"]] + [
        (kind, strategy, own) for kind, strategy in OWN["strategies"] + OWN_EXTRA.get(suite.name, ())]
    for kind, strategy, settings in grid:
        ckpt = pretrained_checkpoint(pretrained, kind, 0, suite)
        retention = suite.retention_of(strategy, RETENTION) if strategy in RETAINED else None
        for s in settings:
            name = f"{kind}/{strategy}/steps {s['steps']}/lr {s['lr']:g}"
            r = data["rows"].setdefault(name, {"kind": kind, "strategy": strategy, **s, "batch": batch,
                                               "per_seed": [], **({"retention": retention} if retention else {})})
            kept = [e for e in old_rows.get(name, {}).get("per_seed", [])
                    if same(e, seed=0, pretrained_checkpoint=repo_relative(ckpt), batch=batch,
                            demos_version=suite.demos_version, **s)]
            if kept:
                r["per_seed"] = kept
                summarize_row(r)
                continue
            path = table.checkpoint(f"{kind}_{strategy}_{s['steps']}_{s['lr']:g}.pt")
            jobs[name] = AdaptJob(ckpt, strategy, new_tasks, old_tasks, 0, budget,
                                  suite.adapt_settings(budget, study["demos"], **s), VAL_SEED, study["episodes"],
                                  study["old_episodes"], path, suite.recipe.settle, study["old_demos"],
                                  **({"retention": retention} if retention else {}))
    run_entries(table, jobs, lambda name: data["rows"][name], jobs_at_once, progress, executor, address)
    scores, own_scores = {}, {}
    shared = set(study["strategies"])
    for r in data["rows"].values():
        if r["per_seed"] and (r["kind"], r["strategy"]) in shared:
            scores.setdefault((r["steps"], r["lr"]), []).append(r["new_success"])
        elif r["per_seed"] and r["train_seconds_mean"] <= MAX_TRAIN_SECONDS:
            own_scores.setdefault(f"{r['kind']}/{r['strategy']}", {})[(r["steps"], r["lr"])] = (
                (r["new_success"] + r["old_success"]) / 2)
    data["choice_by_strategy"] = {}
    for name, by in own_scores.items():
        s, lr = max(by, key=lambda k: (round(by[k], 6), -k[0]))
        data["choice_by_strategy"][name] = {"steps": s, "lr": lr, "validation_success": round(by[(s, lr)], 4)}
    data["mean_new_success_by_setting"] = {f"steps {s}, lr {lr:g}": round(float(np.mean(v)), 4)
                                           for (s, lr), v in sorted(scores.items())}
    if scores:
        s, lr = max(scores, key=lambda k: (np.mean(scores[k]), -k[0]))  # ties: the fewer steps
        data["choice"] = {"steps": s, "lr": lr}
    return table.write()


def lines(data):
    return [f"{name:40s} new {r['new_success']:.3f}  old {r['old_success']:.3f}  train {r['train_seconds_mean']} s"
            for name, r in data["rows"].items() if r["per_seed"]] + [f"choice: {data.get('choice')}"] + [
        f"choice for {name}: {c}" for name, c in data.get("choice_by_strategy", {}).items()]
