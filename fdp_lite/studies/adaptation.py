"""`reproduce arm-adaptation` / `metaworld-adaptation` (the paper's Tables III/IV on the arm tasks,
Table VI on MetaWorld): each pretrained multitask checkpoint of the suite's `reproduce
<suite>-multitask` table (DP, SDP, MoDE, FDP; one per seed) adapted to the held-out tasks with each
strategy it can take (fdp_lite.adapt.STRATEGIES), on each number of demonstrations per new task of
the suite's adaptation table (`Suite.adaptation`); each adapted policy is scored on the new tasks
and -- forgetting, beyond the paper -- on the old ones, beside the pretrained policy's own score on
both. Resumable: an entry already in the table with the same settings is kept, not re-run.
"""
import json
from pathlib import Path

import numpy as np

from ..envs import suite as get_suite
from ..paths import REPO, repo_relative
from ..pipeline import EVAL_SEED
from .jobs import AdaptJob
from .table import ResultsTable, pooled, results_checkpoint

KINDS = {"full": ("dp", "sdp", "mode", "fdp"), "router": ("sdp", "mode", "fdp"),
         "router_encoder": ("sdp", "mode", "fdp"), "new_module": ("sdp", "mode", "fdp")}


def reproduce(budget="course", seeds=3, out=None, suite="arm", pretrained=None, jobs_at_once=2, progress=True,
              command=None, executor="local", address=None, overwrite=False):
    suite = get_suite(suite)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds: got {seeds!r}, expected an integer >= 1")
    experiment = f"{suite.name}-adaptation"
    table = ResultsTable(out, experiment, budget, overwrite)
    pretrained = Path(pretrained) if pretrained else REPO / f"data/results/{suite.name}_multitask.json"
    study = suite.adaptation[budget]
    settings = suite.adapt_budget[budget]
    new_tasks, old_tasks = tuple(suite.task_names("adapt")), tuple(suite.task_names("pretrain"))
    data = table.header(
        experiment=f"{experiment}: pretrained multitask policies adapted to the {len(new_tasks)} held-out tasks",
        command=command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --seeds {seeds} --out "
                           f"{table.path}",
        settings=settings, pretrained_results=repo_relative(pretrained), new_tasks=list(new_tasks),
        old_tasks=list(old_tasks), demos_per_task=list(study["demos"]),
        eval_seeds=f"env seeds {EVAL_SEED} + 1000 * seed .. + {study['episodes'] - 1} per new task, "
                   f".. + {study['old_episodes'] - 1} per old task", seeds_requested=seeds, rows={}, pretrained={})
    old_rows, old_pre = table.old.get("rows", {}), table.old.get("pretrained", {})
    jobs = {}

    def job(ckpt, strategy, demos, seed, out=None):
        return AdaptJob(ckpt, strategy, new_tasks, old_tasks, seed, budget,
                        suite.adapt_settings(budget, demos) if strategy else None,
                        EVAL_SEED + 1000 * seed, study["episodes"], study["old_episodes"], out, suite.recipe.settle)

    for seed in range(seeds):
        for kind in KINDS["full"]:
            ckpt = pretrained_checkpoint(pretrained, kind, seed)
            r = data["pretrained"].setdefault(kind, {"kind": kind, "per_seed": []})
            kept = [e for e in old_pre.get(kind, {}).get("per_seed", [])
                    if same(e, seed=seed, pretrained_checkpoint=repo_relative(ckpt))]
            if kept:
                r["per_seed"].append(kept[0])
            else:
                jobs[(kind, "pretrained", seed)] = job(ckpt, None, 0, seed)
    for seed in range(seeds):
        for demos in study["demos"]:
            for strategy, kinds in KINDS.items():
                for kind in kinds:
                    name = f"{kind}/{strategy}/{demos}"
                    ckpt = pretrained_checkpoint(pretrained, kind, seed)
                    r = data["rows"].setdefault(name, {"kind": kind, "strategy": strategy, "demos": demos,
                                                       "per_seed": []})
                    kept = [e for e in old_rows.get(name, {}).get("per_seed", [])
                            if same(e, seed=seed, pretrained_checkpoint=repo_relative(ckpt), steps=settings["steps"],
                                    batch=settings["batch"], lr=settings["lr"])]
                    if kept:
                        r["per_seed"].append(kept[0])
                        continue
                    keep = kind == "fdp" and seed == 0 and demos == study["demos"][0]  # committed: notebooks 07, 09
                    path = table.checkpoint(f"{kind}_{strategy}_d{demos}_s{seed}.pt", keep=keep)
                    jobs[(kind, strategy, demos, seed)] = job(ckpt, strategy, demos, seed, path)
    for r in [*data["rows"].values(), *data["pretrained"].values()]:
        if r["per_seed"]:
            summarize_row(r)
    if progress:
        print(f"{len(jobs)} jobs to run ({sum(len(r['per_seed']) for r in data['rows'].values())} adaptation "
              f"entries kept from {table.path})", flush=True)

    def entry(key):
        return data["pretrained"][key[0]] if key[1] == "pretrained" else data["rows"][f"{key[0]}/{key[1]}/{key[2]}"]

    return run_entries(table, jobs, entry, jobs_at_once, progress, executor, address)


def run_entries(table, jobs, entry, jobs_at_once, progress, executor, address):
    """Run the jobs; put each result into its row (`entry(key)`: the row's dict of per-seed
    results) and re-summarize that row."""
    def record(key, res):
        r = entry(key)
        r["per_seed"] = sorted([e for e in r["per_seed"] if e["seed"] != res["seed"]] + [res], key=lambda e: e["seed"])
        summarize_row(r)

    return table.run(jobs, record, None, jobs_at_once, progress, executor, address)


def summarize_row(r):
    """A row's per-task success on the new and the old tasks pooled over its seeds, their means,
    its parameter counts and mean train seconds."""
    for part in ("new", "old"):
        r[f"{part}_tasks"] = pooled([e[part]["tasks"] for e in r["per_seed"]])
        r[f"{part}_success"] = float(np.mean([v["success_rate"] for v in r[f"{part}_tasks"].values()]))
    first = r["per_seed"][0]
    for k in ("trainable_params", "params"):
        if k in first:
            r[k] = first[k]
    if "train_seconds" in first:
        r["train_seconds_mean"] = round(float(np.mean([e["train_seconds"] for e in r["per_seed"]])), 1)


def same(entry, **want):
    return all(entry.get(k) == v for k, v in want.items())


def pretrained_checkpoint(results, kind, seed):
    """The (kind, seed) checkpoint of a multitask results table, else a FileNotFoundError naming the
    command that trains it."""
    path = results_checkpoint(results, kind, seed) if Path(results).exists() else None
    if path is None:
        experiment = json.loads(Path(results).read_text()).get("experiment_id", "arm-multitask") \
            if Path(results).exists() else "arm-multitask"
        raise FileNotFoundError(f"pretrained: no {kind} seed {seed} checkpoint for {results}; train it with "
                                f"`python -m fdp_lite reproduce {experiment} --seeds {seed + 1}`")
    return path


def lines(data):
    rows = {**{f"{k}/pretrained": v for k, v in data["pretrained"].items()}, **data["rows"]}
    return [f"{name:28s} new {r['new_success']:.3f}  old {r['old_success']:.3f}  "
            f"trainable {r.get('trainable_params', 0):>8d}  train {r.get('train_seconds_mean', 0)} s"
            for name, r in rows.items() if r["per_seed"]]
