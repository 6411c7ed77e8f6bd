"""Arm-suite experiments: train one policy on arm-task demonstrations (`train`), and the paper's
multitask comparison, FDP vs DP vs SDP vs MoDE with no task id (`reproduce arm-multitask`).

Fair comparison, as in the paper: every policy sees the same demonstrations, the same number of
gradient steps and batches, the same windows (2 obs, 16-step chunk, 8 executed); parameter counts
are matched to FDP's (`match_params`); no task id anywhere. Demonstrations are collected by the
scripted experts (seeds from 0) and cached under build/demos/; evaluation uses other seeds.
"""
import json
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from .budget import check as check_budget
from .paths import build_dir

# Step counts per budget. Validation MSE is measured `val_points` times over a run.
ARM_BUDGET = {
    "fast": dict(demos=3, steps=20, batch=32, eval_episodes=3, val_points=2),
    "course": dict(demos=50, steps=8000, batch=256, eval_episodes=40, val_points=16),
    "full": dict(demos=100, steps=50000, batch=256, eval_episodes=100, val_points=25),
}
# The arm policy: FDP with K=4 FiLM-MLP components; the others are width-matched to its size.
ARM_POLICY = dict(net="mlp", width=128, depth=3, num_components=4, sampler="ddim", num_inference_steps=10)
LR = 1e-3
EVAL_SEED = 100_000  # evaluation episodes use env seeds from here on (demos use 0 .. demos-1)
VAL_FRACTION = 0.1


def _tasks(tasks):
    from .envs.registry import TASKS, check_task

    names = [t.strip() for t in (tasks.split(",") if isinstance(tasks, str) else tasks) if t.strip()]
    if not names:
        raise ValueError(f"tasks: got {tasks!r}, expected one or more task names")
    for t in names:
        check_task(t)
    return names, [t for t in names if TASKS[t].split != "pretrain"]


def demo_paths(tasks, episodes, demos_dir=None, progress=True):
    """One demonstration file per task. With `demos_dir` the files must be there
    (`<dir>/<task>.npz`); otherwise they are collected into build/demos/ when absent."""
    from .data import collect

    paths = []
    for task in tasks:
        if demos_dir is not None:
            path = Path(demos_dir) / f"{task}.npz"
            if not path.exists():
                found = sorted(p.name for p in Path(demos_dir).glob("*.npz")) if Path(demos_dir).is_dir() else []
                raise FileNotFoundError(f"demos: no demonstrations found for task {task!r}: expected {path} "
                                        f"(found {found or 'nothing'}); collect them with "
                                        f"`python -m fdp_lite collect --task {task} --episodes N --out {path}`")
        else:
            path = build_dir("demos") / f"{task}_{episodes}.npz"
            if not path.exists():
                collect(task, episodes, seed=0, out=path, progress=progress)
        paths.append(path)
    return paths


def split_episodes(demos, fraction=VAL_FRACTION):
    """Held-out validation episodes: the last `fraction` of each task's episodes (at least one,
    when a task has two or more)."""
    from .data import _from_episodes

    tasks = np.asarray(demos.tasks)
    val = np.zeros(len(tasks), bool)
    for t in np.unique(tasks):
        idx = np.flatnonzero(tasks == t)
        k = max(1, int(round(fraction * len(idx)))) if len(idx) > 1 else 0
        val[idx[len(idx) - k:]] = True
    return _from_episodes(demos, np.flatnonzero(~val)), (_from_episodes(demos, np.flatnonzero(val)) if val.any() else None)


def arm_config(kind, sizes):
    """The PolicyConfig for `kind` on data of these sizes, parameter-matched to FDP."""
    from .policies import PolicyConfig, make_policy, match_params

    cfg = PolicyConfig(**sizes, **ARM_POLICY)
    return cfg if kind == "fdp" else match_params(kind, cfg, make_policy("fdp", cfg))


@torch.no_grad()
def validation_mse(policy, batch, seed=0):
    """MSE between sampled and demonstrated action chunks, in normalized units."""
    pred = policy.sample(batch["obs"], generator=torch.Generator().manual_seed(seed))
    norm = policy.normalizer
    return torch.mean((norm.normalize(pred, "action") - norm.normalize(batch["action"], "action")) ** 2).item()


def train(tasks, kind, budget="course", seed=0, out=None, demos_dir=None, progress=True):
    """Train one policy on the demonstrations of `tasks`; writes the checkpoint (EMA weights) and
    a training log `<out>.log.json`. Returns the log."""
    from .checkpoint import save_checkpoint
    from .data import SequenceDataset, concat, fit_normalizer, load_demos
    from .policies import POLICIES, make_policy
    from .train import fit

    b = ARM_BUDGET[check_budget(budget)]
    if kind not in POLICIES:
        raise ValueError(f"policy: got {kind!r}, expected one of {sorted(POLICIES)}")
    names, held_out = _tasks(tasks)
    if held_out:
        warnings.warn(f"tasks: {held_out} are held out for adaptation (split 'adapt'); training on them "
                      f"leaks the adaptation tasks into pretraining", stacklevel=2)
    out = Path(out) if out else build_dir("checkpoints") / f"arm_{kind}_s{seed}.pt"
    demos = concat([load_demos(p) for p in demo_paths(names, b["demos"], demos_dir, progress)])
    train_demos, val_demos = split_episodes(demos)
    data = SequenceDataset(train_demos)
    torch.manual_seed(seed)
    policy = make_policy(kind, arm_config(kind, data.policy_sizes()))
    fit_normalizer(policy, data)
    val_batch = None
    if val_demos is not None:
        val = SequenceDataset(val_demos)
        rows = torch.randperm(len(val), generator=torch.Generator().manual_seed(0))[:256]
        val_batch = val.gather(rows)
    log = {"tasks": names, "policy": kind, "budget": budget, "seed": seed, "params": policy.num_params(),
           "config": policy.config.to_dict(), "train_episodes": train_demos.n_episodes,
           "val_episodes": val_demos.n_episodes if val_demos is not None else 0, "train_windows": len(data),
           "steps": b["steps"], "batch": b["batch"], "lr": LR, "val_mse": []}

    def validate(step, result):
        if val_batch is not None:
            log["val_mse"].append({"step": step, "epoch": round(step * b["batch"] / len(data), 2),
                                   "mse": round(validation_mse(result.ema, val_batch), 5)})

    result = fit(policy, data.batch_fn(b["batch"]), b["steps"], lr=LR, seed=seed, progress=progress,
                 desc=f"train {kind}", callback=validate, callback_every=max(1, b["steps"] // b["val_points"]))
    log["train_seconds"] = round(result.seconds, 1)
    log["loss"] = [round(x, 5) for x in result.losses]
    save_checkpoint(out, result.ema, extra={k: log[k] for k in ("tasks", "budget", "seed", "train_seconds", "steps")})
    log["checkpoint"] = str(out)
    Path(str(out) + ".log.json").write_text(json.dumps(log))
    result.ema.train_log = log
    return log


def train_command(args):
    if args.suite != "arm":
        raise ValueError(f"--suite: got {args.suite!r}, expected 'arm'")
    log = train(args.tasks, args.policy, args.budget, args.seed, args.out, args.demos)
    last = log["val_mse"][-1]["mse"] if log["val_mse"] else None
    print(json.dumps({k: log[k] for k in ("policy", "tasks", "params", "steps", "train_seconds", "checkpoint")}
                     | {"final_loss": float(np.mean(log["loss"][-50:])), "final_val_mse": last}, indent=1))
    return 0


def reproduce_arm_multitask(budget="course", seeds=3, out=None, policies=("dp", "fdp", "sdp", "mode"),
                            time_limit_minutes=90, progress=True, command=None):
    """Train each policy on the 4 pretraining tasks for each seed, evaluate each on every task with
    the batched evaluator, and write the table (JSON) after every policy. Seeds are run in order;
    when the next seed would push the run past `time_limit_minutes`, the run stops there and the
    JSON says which seeds ran."""
    from .checkpoint import load_checkpoint
    from .envs.registry import task_names
    from .evaluate import evaluate, wilson_interval

    b = ARM_BUDGET[check_budget(budget)]
    if not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds: got {seeds!r}, expected an integer >= 1")
    tasks = task_names("pretrain")
    out = Path(out) if out else build_dir("results") / "arm_multitask.json"
    ckpt_dir = out.parent.parent / "checkpoints" / "arm_multitask" if out.parent.name == "results" else out.parent
    start = time.perf_counter()
    table = {"experiment": "arm-multitask: one policy for the 4 pretraining arm tasks, no task id",
             "command": command or f"python -m fdp_lite reproduce arm-multitask --budget {budget} --seeds {seeds} --out {out}",
             "budget": budget, "budget_settings": b, "policy_settings": ARM_POLICY, "tasks": tasks,
             "eval_seeds": f"env seeds {EVAL_SEED}.. {EVAL_SEED + b['eval_episodes'] - 1} per task and seed offset",
             "machine": {"cpu_threads": torch.get_num_threads(), "python": platform.python_version(),
                         "torch": torch.__version__, "platform": platform.platform()},
             "seeds_requested": seeds, "seeds_run": [], "policies": {}}
    per_seed_seconds = []
    for seed in range(seeds):
        elapsed = time.perf_counter() - start
        if per_seed_seconds and elapsed + max(per_seed_seconds) > time_limit_minutes * 60:
            table["stopped_early"] = (f"seed {seed} would end past the {time_limit_minutes}-minute limit "
                                      f"(one seed took {max(per_seed_seconds) / 60:.1f} min); seeds {table['seeds_run']} ran")
            break
        t_seed = time.perf_counter()
        for kind in policies:
            ckpt = ckpt_dir / f"{kind}_s{seed}.pt"
            log = train(tasks, kind, budget, seed, ckpt, progress=progress)
            policy = load_checkpoint(ckpt, kind=kind)
            t_eval = time.perf_counter()
            row = table["policies"].setdefault(kind, {"params": log["params"], "width": log["config"]["width"],
                                                      "per_seed": []})
            res = {"seed": seed, "train_seconds": log["train_seconds"], "checkpoint": str(ckpt),
                   "final_val_mse": log["val_mse"][-1]["mse"] if log["val_mse"] else None, "tasks": {}}
            for task in tasks:
                r = evaluate(policy, task, b["eval_episodes"], seed=EVAL_SEED + 1000 * seed, progress=False)
                res["tasks"][task] = {"successes": r["successes"], "episodes": r["episodes"],
                                      "success_rate": r["success_rate"], "ci95": [round(x, 3) for x in r["ci95"]]}
            res["mean_success"] = float(np.mean([v["success_rate"] for v in res["tasks"].values()]))
            res["eval_seconds"] = round(time.perf_counter() - t_eval, 1)
            row["per_seed"].append(res)
            _summarize(row, tasks, wilson_interval)
            table["wall_seconds"] = round(time.perf_counter() - start, 1)
            _write(out, table)
            if progress:
                print(f"[seed {seed}] {kind}: mean success {res['mean_success']:.3f}, train {log['train_seconds']} s, "
                      f"eval {res['eval_seconds']} s", flush=True)
        per_seed_seconds.append(time.perf_counter() - t_seed)
        table["seeds_run"].append(seed)
        table["seconds_per_seed"] = [round(s, 1) for s in per_seed_seconds]
        _write(out, table)
    table["wall_seconds"] = round(time.perf_counter() - start, 1)
    table["ranking_by_mean_success"] = sorted(table["policies"], key=lambda k: -table["policies"][k]["mean_success"])
    _write(out, table)
    return table


def _summarize(row, tasks, wilson_interval):
    """Per task: success pooled over seeds (with its Wilson interval) and the mean over seeds."""
    row["tasks"] = {}
    for task in tasks:
        s = sum(r["tasks"][task]["successes"] for r in row["per_seed"])
        n = sum(r["tasks"][task]["episodes"] for r in row["per_seed"])
        row["tasks"][task] = {"success_rate": s / n, "ci95_pooled": [round(x, 3) for x in wilson_interval(s, n)],
                              "mean_over_seeds": float(np.mean([r["tasks"][task]["success_rate"] for r in row["per_seed"]]))}
    row["mean_success"] = float(np.mean([r["mean_success"] for r in row["per_seed"]]))
    row["train_seconds_mean"] = float(np.mean([r["train_seconds"] for r in row["per_seed"]]))


def _write(path, table):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(table, indent=1))


def reproduce_command(args):
    if args.experiment != "arm-multitask":
        raise ValueError(f"experiment: got {args.experiment!r}, expected 'arm-multitask'")
    command = "python -m fdp_lite " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["reproduce"] else None
    table = reproduce_arm_multitask(args.budget, args.seeds, args.out, command=command)
    for kind, row in table["policies"].items():
        print(f"{kind:5s} params {row['params']:>8d}  mean success {row['mean_success']:.3f}  "
              + "  ".join(f"{t} {v['success_rate']:.2f}" for t, v in row["tasks"].items()))
    return 0
