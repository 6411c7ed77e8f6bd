"""`reproduce arm-multitask` / `metaworld-multitask`: the paper's multitask comparison, FDP vs DP vs
SDP vs MoDE with no task id, on a suite's pretraining tasks.

Each policy is trained for each seed on the same demonstrations (the suite's recipe and budget
row; the baselines parameter-matched to FDP) and scored on every task with the batched evaluator
(env seeds EVAL_SEED + 1000 * seed ..). The table is written after every (policy, seed); a pair
already in it whose checkpoint matches is kept, not re-run.
"""
import numpy as np

from ..envs import suite as get_suite
from ..pipeline import EVAL_SEED, POLICY
from ..stats import paired_difference, run_interval
from .jobs import TrainJob
from .table import ResultsTable, pooled

POLICIES = ("dp", "fdp", "sdp", "mode")


def reproduce(budget="course", seeds=3, out=None, suite="arm", policies=POLICIES, jobs_at_once=2, progress=True,
              command=None, executor="local", address=None, overwrite=False):
    suite = get_suite(suite)
    settings = suite.train_settings(budget)
    experiment = f"{suite.name}-multitask"
    table = ResultsTable(out, experiment, budget, overwrite)
    old = table.old.get("policies", {})
    episodes = suite.eval_episodes(budget)
    data = table.header(
        experiment=f"{experiment}: {suite.multitask}",
        command=command or (f"python -m fdp_lite reproduce {experiment} --budget {budget} --seeds {seeds} --out "
                            f"{table.path}"),
        budget_settings=suite.budget[budget], policy_settings=POLICY, recipe=suite.recipe.to_dict(),
        recipe_reason=suite.recipe_reason, tasks=suite.task_names("pretrain"),
        eval_seeds=f"env seeds {EVAL_SEED} + 1000 * seed .. + {episodes - 1} per task", seeds_requested=seeds,
        policies={kind: {"per_seed": []} for kind in policies})
    tasks = data["tasks"]
    jobs, skipped = {}, []
    for seed in range(seeds):  # seed-major: every policy's seed 0 first, then seed 1, ...
        for kind in policies:
            job = TrainJob(kind, tuple(tasks), seed, budget, table.checkpoint(f"{kind}_s{seed}.pt", keep=True),
                           suite.recipe, settings, EVAL_SEED + 1000 * seed, episodes)
            prev = [r for r in old.get(kind, {}).get("per_seed", []) if r["seed"] == seed]
            if prev and job.done():
                data["policies"][kind]["per_seed"].append(prev[0])
                skipped.append(f"{kind} seed {seed}")
            else:
                jobs[(kind, seed)] = job
    if progress:
        print(f"skipping {len(skipped)} (policy, seed) pairs already done: {', '.join(skipped) or 'none'}; "
              f"{len(jobs)} to run", flush=True)

    def record(key, res):
        kind, seed = key
        res.update(res.pop("eval"))
        row = data["policies"][kind]
        row["per_seed"] = sorted([r for r in row["per_seed"] if r["seed"] != seed] + [res], key=lambda r: r["seed"])

    return table.run(jobs, record, summarize_policies, jobs_at_once, progress, executor, address)


def summarize_policies(data):
    """Each policy's per-task success pooled over its seeds, its mean with the 95% t-interval across
    its runs (`run_interval`, from two runs on), its train seconds; the seeds every policy has run;
    FDP − each other policy paired by seed on those seeds (`paired_difference`); the policies ranked
    by mean success."""
    for row in data["policies"].values():
        if not row["per_seed"]:
            continue
        first = row["per_seed"][0]
        row["params"], row["width"] = first["params"], first["width"]
        row["tasks"] = pooled([r["tasks"] for r in row["per_seed"]])
        row["mean_success"] = float(np.mean([r["mean_success"] for r in row["per_seed"]]))
        if len(row["per_seed"]) >= 2:
            row["across_runs"] = run_interval([r["mean_success"] for r in row["per_seed"]])
        row["train_seconds_mean"] = float(np.mean([r["train_seconds"] for r in row["per_seed"]]))
        row["train_seconds_max"] = float(np.max([r["train_seconds"] for r in row["per_seed"]]))
    done = [{r["seed"] for r in row["per_seed"]} for row in data["policies"].values()]
    data["seeds_run"] = sorted(set.intersection(*done)) if done else []
    means = {k: {r["seed"]: r["mean_success"] for r in row["per_seed"]} for k, row in data["policies"].items()}
    if "fdp" in means and len(data["seeds_run"]) >= 2:
        data["paired"] = {f"fdp - {k}": paired_difference([means["fdp"][s] for s in data["seeds_run"]],
                                                          [means[k][s] for s in data["seeds_run"]])
                          for k in means if k != "fdp"}
    data["ranking_by_mean_success"] = sorted([k for k, r in data["policies"].items() if r["per_seed"]],
                                             key=lambda k: -data["policies"][k]["mean_success"])


def lines(data):
    """The command's summary: a line per policy, then FDP − each other policy paired by seed."""
    def spread(r):
        return f" [{r['low']:.3f}, {r['high']:.3f}] over {r['runs']} runs" if r else ""

    return [f"{kind:5s} params {row['params']:>8d}  mean success {row['mean_success']:.3f}"
            f"{spread(row.get('across_runs'))}  " + "  ".join(f"{t} {v['success_rate']:.2f}"
                                                              for t, v in row["tasks"].items())
            for kind, row in data["policies"].items() if row["per_seed"]] + [
        f"{pair}: {d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}] paired by seed"
        for pair, d in data.get("paired", {}).items()]
