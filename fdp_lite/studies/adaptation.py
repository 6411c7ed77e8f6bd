"""`reproduce arm-adaptation` / `metaworld-adaptation` (the paper's Tables III/IV on the arm tasks,
Table VI on MetaWorld): each pretrained multitask checkpoint of the suite's `reproduce
<suite>-multitask` table (DP, SDP, MoDE, FDP; one per seed) adapted to the held-out tasks with each
strategy it can take (KINDS, fdp_lite.adapt.STRATEGIES), on each number of demonstrations per new
task of the suite's adaptation table (`Suite.adaptation`), and the VARIANTS rows (a strategy with
another option); each adapted policy is scored on the new
tasks and -- forgetting, beyond the paper -- on the old ones, beside the pretrained policy's own
score on both. Resumable: an entry already in the table with the same settings is kept, not re-run.

Statistics (declared before the first result of the rows they cover): the rows the conclusions rest
on (REPEATED) are adapted twice from each pretrained checkpoint (adaptation seeds `seed` and
`seed + 100`, jobs.RUN_SEED: other batches, noise and, for distillation, other sampled old actions); every other
row once; at the numbers of demonstrations in the suite's `repeated_only` (the arm's 100) only the
REPEATED rows run. Both runs of a checkpoint are scored on the same episodes. Each row gives the mean across
its runs with a 95% t-interval across runs (fdp_lite.stats.run_interval) for the new tasks, the old
tasks and retention (old-task success after / before, per pretrained checkpoint), per new task too
(the conflicting `cube-blue`, the compatible `place-high`); PAIRS gives paired differences between
rows, run by run (same checkpoint seed and adaptation seed; fdp_lite.stats.paired_difference).
"""
import json
from pathlib import Path

import numpy as np

from ..adapt import RETAINED
from ..checkpoint import load_checkpoint
from ..envs import suite as get_suite
from ..paths import REPO, repo_relative
from ..pipeline import EVAL_SEED, RETENTION
from ..stats import paired_difference, run_interval
from .jobs import AdaptJob, demos_version
from .table import ResultsTable, pooled, read_table, results_checkpoint

ALL, ROUTED = ("dp", "sdp", "mode", "fdp"), ("sdp", "mode", "fdp")
# the rows: a strategy (fdp_lite.adapt.STRATEGIES), or a VARIANTS name, -> the kinds that take it
KINDS = {"full": ALL, "router": ROUTED, "router_encoder": ROUTED, "new_module": ROUTED,
         "new_module_paper": ("fdp",), "new_module_anchored": ("fdp",), "new_module_gated": ("fdp",),
         "new_module_gated_all": ("fdp",), "full_distill": ALL, "full_replay": ("dp", "fdp")}
# a row of a strategy with another option: name -> (strategy, adapt_policy's options). The gated module
# with every component copied was added after the other rows had run, declared before its own first
# result, for its validation rows of `reproduce arm-new-module-tuning` (10 demos: new 0.60, old 1.00,
# FDP full 0.50; 100 demos: 1.00 and 1.00, FDP full 0.875)
VARIANTS = {"new_module_gated_all": ("new_module_gated", {"copy": "all"})}
REPEATED = {("fdp", "new_module"), ("fdp", "new_module_anchored"), ("fdp", "new_module_gated"),
            ("fdp", "new_module_gated_all"), ("fdp", "full"), ("fdp", "full_distill"), ("fdp", "full_replay"),
            ("dp", "full"), ("dp", "full_distill"), ("dp", "full_replay")}
# (a, b): a − b, run by run, at each number of demonstrations
PAIRS = (("fdp/new_module_anchored", "fdp/new_module"), ("fdp/new_module_gated", "fdp/new_module"),
         ("fdp/new_module_anchored", "fdp/full"), ("fdp/new_module_gated", "fdp/full"),
         ("fdp/new_module_anchored", "dp/full_distill"), ("fdp/new_module_gated", "dp/full_distill"),
         ("fdp/new_module_gated", "fdp/new_module_anchored"), ("fdp/full_distill", "dp/full_distill"),
         ("fdp/full_replay", "dp/full_replay"), ("fdp/full", "dp/full"), ("fdp/new_module", "fdp/new_module_paper"),
         ("fdp/new_module_gated_all", "fdp/full"), ("fdp/new_module_gated_all", "dp/full_distill"),
         ("fdp/new_module_gated_all", "fdp/full_distill"), ("fdp/new_module_gated_all", "fdp/new_module_gated"))


def reproduce(budget="course", seeds=3, out=None, suite="arm", pretrained=None, jobs_at_once=2, progress=True,
              command=None, executor="local", address=None, overwrite=False):
    suite = get_suite(suite)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds: got {seeds!r}, expected an integer >= 1")
    experiment = f"{suite.name}-adaptation"
    table = ResultsTable(out, experiment, budget, overwrite)
    pretrained = Path(pretrained) if pretrained else REPO / f"data/results/{suite.name}_multitask.json"
    study = suite.adaptation[budget]
    new_tasks, old_tasks = tuple(suite.task_names("adapt")), tuple(suite.task_names("pretrain"))
    data = table.header(
        experiment=f"{experiment}: pretrained multitask policies adapted to the {len(new_tasks)} held-out tasks",
        command=command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --seeds {seeds} --out "
                           f"{table.path}",
        settings=suite.adapt_budget[budget], own_settings=(suite.adapt_own or {}).get(budget, {}),
        retention=dict(suite.retention or {}), pretrained_results=repo_relative(pretrained), new_tasks=list(new_tasks),
        old_tasks=list(old_tasks), demos_per_task=list(study["demos"]),
        repeated_rows_only_at=list(study.get("repeated_only", ())),
        eval_seeds=f"env seeds {EVAL_SEED} + 1000 * seed .. + {study['episodes'] - 1} per new task, "
                   f".. + {study['old_episodes'] - 1} per old task", seeds_requested=seeds, rows={}, pretrained={})
    old_rows, old_pre = table.old.get("rows", {}), table.old.get("pretrained", {})
    jobs = {}

    def job(ckpt, kind, strategy, demos, seed, out=None, run=0, options=None):
        return AdaptJob(ckpt, strategy, new_tasks, old_tasks, seed, budget,
                        suite.adapt_settings(budget, demos, kind, strategy) if strategy else None,
                        EVAL_SEED + 1000 * seed, study["episodes"], study["old_episodes"], out, suite.recipe.settle,
                        run_index=run, **(options or {}))

    for seed in range(seeds):
        for kind in KINDS["full"]:
            ckpt = pretrained_checkpoint(pretrained, kind, seed, suite)
            r = data["pretrained"].setdefault(kind, {"kind": kind, "per_seed": []})
            kept = [e for e in old_pre.get(kind, {}).get("per_seed", [])
                    if same(e, seed=seed, pretrained_checkpoint=repo_relative(ckpt), demos_version=suite.demos_version)]
            if kept:
                r["per_seed"].append(kept[0])
            else:
                jobs[(kind, "pretrained", seed)] = job(ckpt, kind, None, 0, seed)
    for demos in study["demos"]:  # in the suite's order: a run cut short has the first ones whole
        for seed in range(seeds):
            for row, kinds in KINDS.items():
                strategy, options = VARIANTS.get(row, (row, {}))
                for kind in kinds:
                    if demos in study.get("repeated_only", ()) and (kind, row) not in REPEATED:
                        continue
                    name = f"{kind}/{row}/{demos}"
                    ckpt = pretrained_checkpoint(pretrained, kind, seed, suite)
                    r = data["rows"].setdefault(name, {"kind": kind, "strategy": row, "demos": demos, "per_seed": []})
                    s = suite.adapt_settings(budget, demos, kind, strategy)
                    for run in range(2 if (kind, row) in REPEATED else 1):
                        kept = [e for e in old_rows.get(name, {}).get("per_seed", [])
                                if same(e, seed=seed, pretrained_checkpoint=repo_relative(ckpt), steps=s.steps,
                                        batch=s.batch, lr=s.lr, demos_version=suite.demos_version)
                                and e.get("run", 0) == run and copied_as(e, options)
                                and (e.get("old_data") or {}).get("retention") == (
                                    suite.retention_of(strategy, RETENTION) if strategy in RETAINED else None)]
                        if kept:
                            r["per_seed"].append(kept[0])
                            continue
                        # committed (notebooks 07, 09): FDP's first run of seed 0 at the first number of demos
                        keep = kind == "fdp" and seed == 0 and run == 0 and demos == study["demos"][0]
                        path = table.checkpoint(f"{kind}_{row}_d{demos}_s{seed}{f'_r{run}' if run else ''}.pt",
                                                keep=keep)
                        jobs[(kind, row, demos, seed, run)] = job(ckpt, kind, strategy, demos, seed, path, run, options)
    for r in [*data["rows"].values(), *data["pretrained"].values()]:
        if r["per_seed"]:
            summarize_row(r)
    add_statistics(data)
    if progress:
        print(f"{len(jobs)} jobs to run ({sum(len(r['per_seed']) for r in data['rows'].values())} adaptation "
              f"entries kept from {table.path})", flush=True)

    def entry(key):
        return data["pretrained"][key[0]] if key[1] == "pretrained" else data["rows"][f"{key[0]}/{key[1]}/{key[2]}"]

    return run_entries(table, jobs, entry, jobs_at_once, progress, executor, address, lambda: add_statistics(data))


def run_entries(table, jobs, entry, jobs_at_once, progress, executor, address, after=None):
    """Run the jobs; put each result into its row (`entry(key)`: the row's dict of per-run
    results, one per (seed, run)), re-summarize that row, then call `after()`."""
    def record(key, res):
        r = entry(key)
        run = (res["seed"], res.get("run", 0))
        r["per_seed"] = sorted([e for e in r["per_seed"] if (e["seed"], e.get("run", 0)) != run] + [res],
                               key=lambda e: (e["seed"], e.get("run", 0)))
        summarize_row(r)
        if after is not None:
            after()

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


def task_mean(entry, part):
    """One run's mean success over the new or the old tasks."""
    return float(np.mean([v["success_rate"] for v in entry[part]["tasks"].values()]))


def add_statistics(data):
    """Run-level statistics (see the module docstring): each row's `runs` (mean and 95% t-interval
    across its runs of the new-task success, the old-task success, retention = old after / old before
    of the same pretrained checkpoint, and each new task's success) and `paired` (PAIRS)."""
    before = {(kind, e["seed"]): task_mean(e, "old") for kind, r in data["pretrained"].items()
              for e in r["per_seed"]}
    for r in [*data["rows"].values(), *data["pretrained"].values()]:
        runs = r["per_seed"]
        if not runs:
            continue
        stats = {"new": run_interval([task_mean(e, "new") for e in runs]),
                 "old": run_interval([task_mean(e, "old") for e in runs])}
        pre = [before.get((r["kind"], e["seed"])) for e in runs]
        if "strategy" in r and all(p for p in pre):
            stats["retention"] = run_interval([task_mean(e, "old") / p for e, p in zip(runs, pre)])
        for task in runs[0]["new"]["tasks"]:
            stats[task] = run_interval([e["new"]["tasks"][task]["success_rate"] for e in runs])
        r["runs"] = stats
    paired = {}
    for demos in data.get("demos_per_task", []):
        for a, b in PAIRS:
            d = paired_rows(data, a, b, demos)
            if d:
                paired[f"{a} - {b} ({demos} demos)"] = d
    data["paired"] = paired


def paired_rows(data, a, b, demos):
    """Row `a` minus row `b` ("kind/strategy") of an adaptation table at `demos` demonstrations per new
    task, run by run (the same pretrained seed and adaptation run): {"new", "old"} paired differences of
    the mean success over the new and the old tasks, or None when the rows share fewer than 2 runs."""
    ra, rb = data["rows"].get(f"{a}/{demos}"), data["rows"].get(f"{b}/{demos}")
    if not ra or not rb:
        return None
    by_a = {(e["seed"], e.get("run", 0)): e for e in ra["per_seed"]}
    both = [(by_a[k], e) for e in rb["per_seed"] if (k := (e["seed"], e.get("run", 0))) in by_a]
    if len(both) < 2:
        return None
    return {part: paired_difference([task_mean(x, part) for x, _ in both], [task_mean(y, part) for _, y in both])
            for part in ("new", "old")}


def interval(s):
    """A run_interval / paired_difference result as text: "mean [low, high]", or the mean of one run."""
    return f"{s['mean']:.2f} [{s['low']:.2f}, {s['high']:.2f}]" if s["low"] is not None else f"{s['mean']:.2f} (1 run)"


def retention_summary(data, demos, names=None):
    """What notebooks 07 and 09 show of an adaptation table at `demos` demonstrations per new task:
    {"points": label -> {x: new-task success, y: retention, their run-level intervals, radius: grows
    with the trainable parameters} (the pretrained policy at (0, 1)) for plots.errorbars, "rows": one
    per table row (mean [95% t-interval] of the new tasks, each new task, retention, the old tasks;
    trainable parameters; the old data read), "paired": the paired differences at `demos`}. The
    statistics are computed here when the table predates them (add_statistics)."""
    data = json.loads(json.dumps(data))  # a copy: the caller's table stays as read
    add_statistics(data)
    names = names or {}

    points, rows = {"pretrained": {"x": 0.0, "y": 1.0, "radius": 0.01}}, []
    for name, r in data["rows"].items():
        s = r.get("runs")
        if r["demos"] != demos or not s or "retention" not in s:
            continue
        points[f"{names.get(r['kind'], r['kind'])} {r['strategy']}"] = {
            "x": s["new"]["mean"], "y": s["retention"]["mean"], "x_interval": (s["new"]["low"], s["new"]["high"]),
            "y_interval": (s["retention"]["low"], s["retention"]["high"]),
            "radius": 0.004 * np.log10(max(r.get("trainable_params", 10), 10))}
        old_data = r["per_seed"][0].get("old_data") or {}
        rows.append({"row": name, "runs": s["new"]["runs"], "new tasks": interval(s["new"]),
                     **{t: interval(s[t]) for t in r["new_tasks"]}, "retention": interval(s["retention"]),
                     "old tasks": interval(s["old"]), "trainable": f"{r.get('trainable_params', 0):,}",
                     "old data read": f"{old_data['reads']}, {old_data['demos_per_task']} demos/task" if old_data
                     else "none"})
    paired = [{"a - b": pair, "runs": d["new"]["runs"], "new tasks": interval(d["new"]),
               "old tasks": interval(d["old"])} for pair, d in data.get("paired", {}).items()
              if pair.endswith(f"({demos} demos)")]
    return {"points": points, "rows": rows, "paired": paired}


def copied_as(entry, options):
    """Whether an entry was adapted with a VARIANTS row's copy option, or, for the other rows, with the
    copy its strategy makes itself (the most used component; new_module_paper: a random one)."""
    return entry.get("copy") == options["copy"] if "copy" in options else entry.get("copy") in (None, "random")


def same(entry, **want):
    """Whether `entry` has every value of `want` (`demos_version`: as `demos_version(entry)` says)."""
    return all((demos_version(entry) if k == "demos_version" else entry.get(k)) == v for k, v in want.items())


def pretrained_checkpoint(results, kind, seed, suite):
    """The (kind, seed) checkpoint of a multitask results table, trained on the suite's demonstrations as
    they are now (`Suite.demos_version`: as the table's row says, else the checkpoint), else a
    FileNotFoundError naming the command that trains it."""
    path = results_checkpoint(results, kind, seed) if Path(results).exists() else None
    rows = [r for r in read_table(results, "--pretrained")["policies"].get(kind, {}).get("per_seed", [])
            if r["seed"] == seed] if path is not None else []
    version = None if path is None else demos_version(rows[0] if rows else load_checkpoint(path).extra)
    if version != suite.demos_version:
        experiment = json.loads(Path(results).read_text()).get("experiment_id", "arm-multitask") \
            if Path(results).exists() else "arm-multitask"
        found = f"only one trained on version-{version} demonstrations (now {suite.demos_version})" if path else "none"
        raise FileNotFoundError(f"pretrained: no {kind} seed {seed} checkpoint for {results} ({found}); train it "
                                f"with `python -m fdp_lite reproduce {experiment} --seeds {seed + 1}`")
    return path


def lines(data):
    rows = {**{f"{k}/pretrained": v for k, v in data["pretrained"].items()}, **data["rows"]}
    return [f"{name:28s} new {r['new_success']:.3f}  old {r['old_success']:.3f}  "
            f"trainable {r.get('trainable_params', 0):>8d}  train {r.get('train_seconds_mean', 0)} s"
            for name, r in rows.items() if r["per_seed"]]
