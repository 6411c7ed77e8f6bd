"""Experiments on the arm tasks and on MetaWorld (two suites, one pipeline): train one policy on a
suite's demonstrations (`train`), and the paper's multitask comparison, FDP vs DP vs SDP vs MoDE
with no task id (`reproduce arm-multitask`, `reproduce metaworld-multitask`). The suite follows
from the task names; SUITES holds each suite's budget table and recipe.

Fair comparison, as in the paper: every policy sees the same demonstrations, the same number of
gradient steps and batches, the same windows (2 obs, 16-step chunk, 8 executed); parameter counts
are matched to FDP's (`match_params`); no task id anywhere. Demonstrations are collected by the
scripted experts (seeds from 0) and cached under build/demos/; evaluation uses other seeds.
"""
import json
import multiprocessing as mp
import os
import platform
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import torch

from .adapt import STRATEGIES, most_used, trainable_parameters, upcycle
from .budget import ADAPT_BUDGET, ARM_BUDGET, METAWORLD_ADAPT_BUDGET, METAWORLD_BUDGET, row
from .budget import check as check_budget
from .checkpoint import load_checkpoint, save_checkpoint
from .data import SequenceDataset, concat, load_demos
from .data.collection import collect
from .envs import (
    ACTION_SPACES,
    METAWORLD_TASKS,
    OBS_DIM,
    OBS_LAYOUT,
    TASKS,
    metaworld_suite,
    split_of,
    suite_of,
    suite_tasks,
)
from .evaluate import evaluate, wilson_interval
from .normalizer import fit_normalizer
from .paths import REPO, build_dir, repo_relative, write_json_atomic
from .policies import POLICIES, PolicyConfig, make_policy, match_params
from .train import fit, resolve_mode

# Why the course settings (ARM_BUDGET["course"] in fdp_lite.budget): chosen on validation seeds
# (env seeds 50000..) and held-out demonstrations by `reproduce arm-recipe`
# (data/results/arm_recipe.json; DP, one seed, 20 episodes per task). From the base row (x0
# prediction, relative end-effector targets, 200 demos, 4000 steps of batch 256: 66%), undoing x0
# prediction cost the most (epsilon: 22%), then absolute actions
# (absolute joint targets 42%, absolute end-effector targets 44%) and uniform window sampling (60%,
# reach 30%); 500 demos did not help at that step count (68%), 50 hurt (58%); DDPM-100 instead of
# DDIM-10 and a binary gripper did not help (59%, 65%); training longer helped the most (2000 /
# 8000 steps: 44 / 86%), relative *joint* targets beat relative end-effector ones (79% at 4000
# steps; 90% at 8000) and simulate ~2x faster (no IK); 8 expert steps past each success helped (82%).
# At equal compute, 16000 steps of batch 128 beat 8000 of batch 256 (98% vs 90%) but exceed the
# 6-minute budget per policy; 12000 steps of batch 128 fit it: 95%, and 98% with the 8 steps past
# success -- the recipe below.
ARM_RECIPE_REASON = ("validation-seed success 97.5% (DP, reproduce arm-recipe row 'relative joint targets, 12000 "
                     "steps of batch 128, 8 steps past success'); x0 prediction, relative actions, task-balanced "
                     "windows and more steps mattered most; see the comment above ARM_RECIPE_REASON")
# The arm policy: FDP with K=4 FiLM-MLP components; the others are width-matched to its size.
ARM_POLICY = dict(net="mlp", width=128, depth=3, num_components=4, sampler="ddim", num_inference_steps=10)
# How actions, observations and the diffusion target are represented (the recipe study's knobs):
#   prediction  "sample" (the clean chunk) or "epsilon" (the noise)
#   action      "joint_abs" (absolute joint targets, the paper's), "joint_rel" (minus the current
#               joints) or "ee_rel" (pinch-site position + hand yaw minus the current hand pose,
#               executed through the env's IK controller)
#   obs         "all" or "absolute" (without the object-minus-hand positions rel_*)
#   gripper     "raw" (the sampled command) or "binary" (snapped to -1 / +1)
#   balance     draw each task's windows in equal share (else windows uniformly)
#   settle      expert steps recorded past each demonstration's success (the goal reached and held)
ARM_RECIPE = dict(prediction="sample", action="joint_rel", obs="all", gripper="raw", balance=True, settle=8)
# MetaWorld's actions are relative already (the hand's position change), so "delta" is its one action
# representation; the arm recipe's other choices carry over (x0 prediction, task-balanced windows);
# no steps past success (a MetaWorld episode ends at success). Checked on validation seeds by
# `reproduce metaworld-recipe` (METAWORLD_RECIPE_REASON).
METAWORLD_RECIPE = dict(prediction="sample", action="delta", obs="all", gripper="raw", balance=True, settle=0)
METAWORLD_RECIPE_REASON = "the arm recipe's choices where they apply; see data/results/metaworld_recipe.json"
SUITES = {"arm": dict(budget=ARM_BUDGET, adapt_budget=ADAPT_BUDGET, recipe=ARM_RECIPE, reason=ARM_RECIPE_REASON,
                      multitask="one policy for the 4 pretraining arm tasks, no task id"),
          "metaworld": dict(budget=METAWORLD_BUDGET, adapt_budget=METAWORLD_ADAPT_BUDGET, recipe=METAWORLD_RECIPE,
                            reason=METAWORLD_RECIPE_REASON,
                            multitask="one policy for the paper's 6 MetaWorld multitask tasks, no task id")}
BUDGET_KEYS = ("demos", "steps", "batch")  # recipe keys that override the budget row
RECIPE_BEFORE_KEYS = dict(settle=0)  # what checkpoints trained before a recipe knob existed used
LR = 1e-3
EVAL_SEED = 100_000  # evaluation episodes use env seeds from here on (demos use 0 .. demos-1)
VAL_SEED = 50_000    # validation-seed episodes (the recipe study) use env seeds from here on
VAL_FRACTION = 0.1
DEMOS_VERSION = 2    # cached demonstration files are named by it (v2: the 55-dim observation, ee actions)


def recipe_config(recipe, obs_dim, suite="arm"):
    """The PolicyConfig fields a recipe sets (action space, relative dims, obs dims, target)."""
    if suite == "metaworld":
        return _metaworld_config({**METAWORLD_RECIPE, **recipe})
    r = {**ARM_RECIPE, **recipe}
    space = "ee" if r["action"].startswith("ee") else "joint"
    da = ACTION_SPACES[space]
    if r["action"] == "joint_rel":
        rel = tuple(range(OBS_LAYOUT["arm_qpos"].start, OBS_LAYOUT["arm_qpos"].stop)) + (-1,)
    elif r["action"] == "ee_rel":
        rel = (tuple(range(OBS_LAYOUT["pinch_pos"].start, OBS_LAYOUT["pinch_pos"].stop))
               + (OBS_LAYOUT["hand_yaw"].start, -1))
    elif r["action"] in ("joint_abs", "ee_abs"):
        rel = ()
    else:
        raise ValueError(f"recipe action: got {r['action']!r}, expected joint_abs, joint_rel, ee_abs or ee_rel")
    if r["obs"] not in ("all", "absolute"):
        raise ValueError(f"recipe obs: got {r['obs']!r}, expected 'all' or 'absolute'")
    if r["gripper"] not in ("raw", "binary"):
        raise ValueError(f"recipe gripper: got {r['gripper']!r}, expected 'raw' or 'binary'")
    obs_indices = () if r["obs"] == "all" else tuple(range(min(obs_dim, OBS_LAYOUT["rel_red"].start)))
    return dict(prediction=r["prediction"], action_space=space, action_relative_to=rel,
                binary_action_dims=(da - 1,) if r["gripper"] == "binary" else (), obs_indices=obs_indices)


def suite_settings(suite):
    """SUITES[suite] (budget tables, recipe), or a ValueError naming the suites."""
    if suite not in SUITES:
        raise ValueError(f"suite: got {suite!r}, expected one of {', '.join(SUITES)}")
    return SUITES[suite]


def _metaworld_config(r):
    if r["action"] != "delta":
        raise ValueError(f"recipe action: got {r['action']!r} for MetaWorld, expected 'delta' (its actions are the "
                         f"hand's position change)")
    if r["obs"] != "all":
        raise ValueError(f"recipe obs: got {r['obs']!r} for MetaWorld, expected 'all'")
    if r["gripper"] not in ("raw", "binary"):
        raise ValueError(f"recipe gripper: got {r['gripper']!r}, expected 'raw' or 'binary'")
    return dict(prediction=r["prediction"], action_space="delta", action_relative_to=(),
                binary_action_dims=(metaworld_suite.ACTION_DIM - 1,) if r["gripper"] == "binary" else (),
                obs_indices=())


def _tasks(tasks):
    """(names, the names not of the pretraining split, the suite) of comma-separated or listed tasks,
    all of one suite."""
    names = [t.strip() for t in (tasks.split(",") if isinstance(tasks, str) else tasks) if t.strip()]
    if not names:
        raise ValueError(f"tasks: got {tasks!r}, expected one or more task names")
    suites = sorted({suite_of(t) for t in names})
    if len(suites) > 1:
        raise ValueError(f"tasks: got {names}, tasks of the {' and '.join(suites)} suites, expected tasks of one suite")
    return names, [t for t in names if split_of(t) != "pretrain"], suites[0]


def demo_file(task, episodes, settle=0):
    """The cached demonstration file of `task` under build/demos/."""
    return build_dir("demos") / f"{task}_{episodes}{f'_settle{settle}' if settle else ''}_v{DEMOS_VERSION}.npz"


def demo_paths(tasks, episodes, demos_dir=None, progress=True, settle=0):
    """One demonstration file per task. With `demos_dir` the files must be there
    (`<dir>/<task>.npz`); otherwise they are collected into build/demos/ when absent
    (`settle` expert steps past each success, see data.record_episode)."""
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
            path = demo_file(task, episodes, settle)
            if not path.exists() and suite_of(task) == "metaworld":
                metaworld_suite.collect_metaworld(task, episodes, seed=0, out=path, progress=progress)
            elif not path.exists():
                collect(task, episodes, seed=0, out=path, progress=progress, settle_steps=settle)
        paths.append(path)
    return paths


def split_episodes(demos, fraction=VAL_FRACTION):
    """Held-out validation episodes: the last `fraction` of each task's episodes (at least one,
    when a task has two or more)."""
    tasks = np.asarray(demos.tasks)
    val = np.zeros(len(tasks), bool)
    for t in np.unique(tasks):
        idx = np.flatnonzero(tasks == t)
        k = max(1, int(round(fraction * len(idx)))) if len(idx) > 1 else 0
        val[idx[len(idx) - k:]] = True
    return demos.subset(np.flatnonzero(~val)), (demos.subset(np.flatnonzero(val)) if val.any() else None)


def arm_config(kind, sizes, recipe=None, width=None, components=None, suite="arm"):
    """The PolicyConfig for `kind` on data of these sizes under a recipe of `suite`, parameter-matched
    to FDP (FDP's component width `width` and number of components, default ARM_POLICY's)."""
    policy = {**ARM_POLICY, **({"width": width} if width else {}),
              **({"num_components": components} if components else {})}
    cfg = PolicyConfig(**sizes, **policy, **recipe_config(recipe or {}, sizes["obs_dim"], suite))
    return cfg if kind == "fdp" else match_params(kind, cfg, make_policy("fdp", cfg))


@torch.no_grad()
def validation_mse(policy, batch, seed=0):
    """MSE between sampled and demonstrated action chunks, in normalized units."""
    pred = policy.sample(batch["obs"], generator=torch.Generator().manual_seed(seed))
    norm = policy.normalizer
    return torch.mean((norm.normalize(policy.relative(batch["obs"], pred), "action")
                       - norm.normalize(policy.relative(batch["obs"], batch["action"]), "action")) ** 2).item()


def train_arm(tasks, kind, budget="course", seed=0, out=None, demos_dir=None, progress=True, recipe=None):
    """Train one policy on the demonstrations of `tasks` (arm or MetaWorld tasks, one suite); writes
    the checkpoint (EMA weights) and a training log `<out>.log.json`. Returns the log. `budget` names
    a row of the suite's budget table (ARM_BUDGET, METAWORLD_BUDGET).

    `recipe` overrides ARM_RECIPE's representation choices and the budget's `demos` / `steps` /
    `batch` (and `width`, FDP's component width, `components`, FDP's K, and `train_mode`, how the
    steps are computed: fdp_lite.train.TRAIN_MODES, default "auto") -- the studies' rows."""
    if kind not in POLICIES:
        raise ValueError(f"policy: got {kind!r}, expected one of {sorted(POLICIES)}")
    names, held_out, suite = _tasks(tasks)
    b = {**row(SUITES[suite]["budget"], budget)}
    recipe = dict(recipe or {})
    for k in BUDGET_KEYS:
        b[k] = recipe.pop(k, b[k])
    width, components = recipe.pop("width", None), recipe.pop("components", None)
    mode = recipe.pop("train_mode", "auto")
    if held_out:
        warnings.warn(f"tasks: {held_out} are held out for adaptation (split 'adapt'); training on them "
                      f"leaks the adaptation tasks into pretraining", stacklevel=2)
    full_recipe = {**SUITES[suite]["recipe"], **recipe}
    out = Path(out) if out else build_dir("checkpoints") / f"{suite}_{kind}_s{seed}.pt"
    demos = concat([load_demos(p) for p in demo_paths(names, b["demos"], demos_dir, progress, full_recipe["settle"])])
    train_demos, val_demos = split_episodes(demos)
    space = recipe_config(full_recipe, demos.obs_dim, suite)["action_space"]
    data = SequenceDataset(train_demos, action_space=space)
    torch.manual_seed(seed)
    policy = make_policy(kind, arm_config(kind, data.policy_sizes(), full_recipe, width, components, suite))
    fit_normalizer(policy, data)
    log = {"suite": suite, "tasks": names, "policy": kind, "budget": budget, "seed": seed,
           "params": policy.num_params(),
           "recipe": full_recipe, "demos_per_task": b["demos"],
           "config": policy.config.to_dict(), "train_episodes": train_demos.n_episodes,
           "val_episodes": val_demos.n_episodes if val_demos is not None else 0, "train_windows": len(data),
           "steps": b["steps"], "batch": b["batch"], "lr": LR, "val_mse": []}
    return _fit_and_save(policy, data, val_demos, b, log, out, seed, progress, f"train {kind}",
                         full_recipe["balance"], extra_keys=("suite", "tasks", "budget", "seed", "train_seconds",
                                                             "steps", "batch", "recipe", "demos_per_task",
                                                             "train_mode"),
                         mode=mode)


def _fit_and_save(policy, data, val_demos, b, log, out, seed, progress, desc, balance, extra_keys, params=None,
                  mode="auto"):
    """Train `policy` on the windows `data` (`b`: steps, batch, val_points; `params`: what trains,
    default all; `mode`: fdp_lite.train.TRAIN_MODES), measuring validation MSE on `val_demos` along
    the way; write the EMA checkpoint (with `extra_keys` of the log as its extra) and the log
    `<out>.log.json`. Returns the log."""
    val_batch = None
    if val_demos is not None:
        val = SequenceDataset(val_demos, data.n_obs_steps, data.horizon, data.n_action_steps, data.action_space)
        rows = torch.randperm(len(val), generator=torch.Generator().manual_seed(0))[:256]
        val_batch = val.gather(rows)

    def validate(step, result):
        if val_batch is not None:
            log["val_mse"].append({"step": step, "epoch": round(step * b["batch"] / len(data), 2),
                                   "mse": round(validation_mse(result.ema, val_batch), 5)})

    result = fit(policy, data.batch_fn(b["batch"], balance_tasks=balance), b["steps"], lr=log["lr"], params=params,
                 seed=seed, progress=progress, desc=desc, callback=validate,
                 callback_every=max(1, b["steps"] // b["val_points"]), mode=mode)
    log["train_seconds"] = round(result.seconds, 1)
    log["train_mode"] = result.mode
    log["loss"] = [round(x, 5) for x in result.losses]
    save_checkpoint(out, result.ema, extra={k: log[k] for k in extra_keys})
    log["checkpoint"] = str(out)
    write_json_atomic(Path(str(out) + ".log.json"), log, indent=None)
    result.ema.train_log = log
    return log


def adapt_arm(checkpoint, strategy, tasks=None, demos=10, budget="course", seed=0, out=None, progress=True,
              settings=None, mode="auto"):
    """Adapt the pretrained multitask policy at `checkpoint` to `tasks` (default: the held-out
    split of the checkpoint's suite) with `strategy` (fdp_lite.adapt.STRATEGIES), on `demos`
    demonstrations per task; sizes and learning rate from the suite's adaptation budget
    (ADAPT_BUDGET, METAWORLD_ADAPT_BUDGET) row `budget` (`settings` overrides steps, batch, lr: the
    tuning study's rows). The normalizer stays the pretrained one (the frozen parts were trained in
    its units). Writes the adapted checkpoint and `<out>.log.json`; returns the log."""
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy: got {strategy!r}, expected one of {', '.join(STRATEGIES)}")
    if isinstance(demos, bool) or not isinstance(demos, int) or demos < 1:
        raise ValueError(f"demos: got {demos!r}, expected an integer >= 1")
    unknown = set(settings or {}) - {"steps", "batch", "lr"}
    if unknown:
        raise ValueError(f"settings: got {sorted(unknown)}, expected keys among steps, batch, lr")
    policy = load_checkpoint(checkpoint)
    pretrained_on, suite = _check_pretrained(policy, checkpoint)
    b = {**row(SUITES[suite]["adapt_budget"], budget), **(settings or {})}
    names, _, task_suite = _tasks(suite_tasks(suite, "adapt") if tasks is None else tasks)
    if task_suite != suite:
        raise ValueError(f"checkpoint {checkpoint}: got a policy trained on the {suite} suite "
                         f"({', '.join(pretrained_on)}), expected one trained on the {task_suite} suite, the suite "
                         f"of the tasks {names}")
    if strategy == "new_module" and policy.kind not in ("fdp", "sdp", "mode"):
        raise ValueError(f"strategy: got 'new_module' for a {policy.kind!r} checkpoint, expected an FDP, SDP or "
                         f"MoDE checkpoint (a {policy.kind!r} policy has no components or experts to add to)")
    if strategy != "new_module":
        trainable_parameters(policy, strategy)  # a strategy the policy cannot take fails here, before any work
    c = policy.config
    settle = policy.extra.get("recipe", {}).get("settle", SUITES[suite]["recipe"]["settle"])
    train_demos, val_demos = split_episodes(concat([load_demos(p) for p in demo_paths(names, demos, None, progress,
                                                                                          settle)]))
    data = SequenceDataset(train_demos, c.n_obs_steps, c.horizon, c.n_action_steps, c.action_space)
    source = None
    if strategy == "new_module":
        source = most_used(policy, data.gather(torch.arange(len(data)))["obs"])
        policy = upcycle(policy, source)
    params = trainable_parameters(policy, strategy)
    policy.requires_grad_(False)  # no gradients for what stays frozen (faster; e.g. router-only skips the denoisers)
    for p in params:
        p.requires_grad_(True)
    out = Path(out) if out else build_dir("checkpoints") / f"adapt_{policy.kind}_{strategy}_s{seed}.pt"
    log = {"suite": suite, "tasks": names, "pretrain_tasks": pretrained_on, "adapted_from": repo_relative(checkpoint),
           "policy": policy.kind, "strategy": strategy, "copied_component": source, "budget": budget, "seed": seed,
           "params": policy.num_params(), "trainable_params": sum(p.numel() for p in params),
           "recipe": policy.extra.get("recipe"), "demos_per_task": demos, "config": c.to_dict(),
           "train_episodes": train_demos.n_episodes,
           "val_episodes": val_demos.n_episodes if val_demos is not None else 0, "train_windows": len(data),
           "steps": b["steps"], "batch": b["batch"], "lr": b["lr"], "val_mse": []}
    return _fit_and_save(policy.train(), data, val_demos, b, log, out, seed, progress, f"adapt {strategy}", True,
                         extra_keys=("suite", "tasks", "pretrain_tasks", "adapted_from", "strategy", "budget", "seed",
                                     "train_seconds", "steps", "batch", "lr", "recipe", "demos_per_task",
                                     "trainable_params", "copied_component", "train_mode"), params=params,
                         mode=mode)


def _check_pretrained(policy, path):
    """(the pretraining tasks, the suite) of a multitask checkpoint, or a ValueError saying why it is
    not one."""
    trained_on = list(policy.extra.get("tasks") or [])
    known = [t for t in trained_on if t in TASKS or t in METAWORLD_TASKS]
    suites = {suite_of(t) for t in known}
    if len(trained_on) < 2 or len(known) < len(trained_on) or len(suites) != 1 \
            or any(split_of(t) != "pretrain" for t in known):
        raise ValueError(f"checkpoint {path}: got a policy trained on {trained_on or 'unknown tasks'}, expected a "
                         f"pretrained multitask policy (trained on two or more pretraining tasks of one suite: arm "
                         f"{', '.join(suite_tasks('arm', 'pretrain'))}; MetaWorld "
                         f"{', '.join(suite_tasks('metaworld', 'pretrain'))})")
    suite = suites.pop()
    c = policy.config
    want = ((OBS_DIM, ACTION_SPACES.get(c.action_space)) if suite == "arm"
            else (metaworld_suite.OBS_DIM, metaworld_suite.ACTION_DIM))
    if (c.obs_dim, c.action_dim) != want:
        raise ValueError(f"checkpoint {path}: got obs_dim {c.obs_dim}, action_dim {c.action_dim}, expected the {suite} "
                         f"tasks' layout: obs_dim {want[0]}, action_dim {want[1]}")
    return trained_on, suite


# -- reproduce: resumable runs of (policy, seed) jobs, two at a time on a 2-core machine ---------------
def _job(args):
    """One job in a worker process: train a policy, evaluate it; returns the result row."""
    kind, seed, budget, ckpt, recipe, tasks, eval_seed, episodes, samplers = args
    torch.set_num_threads(1)
    log = train_arm(tasks, kind, budget, seed, ckpt, progress=False, recipe=recipe)
    policy = load_checkpoint(ckpt, kind=kind)
    res = {"seed": seed, "train_seconds": log["train_seconds"], "checkpoint": repo_relative(ckpt),
           "params": log["params"], "width": log["config"]["width"],
           "final_val_mse": log["val_mse"][-1]["mse"] if log["val_mse"] else None}
    for name, options in samplers.items():
        res[name] = evaluate_tasks(policy, tasks, episodes, eval_seed, options)
    return res


def evaluate_tasks(policy, tasks, episodes, seed, options=None):
    """Success per task (batched evaluator) with `options` applied to the policy's config (e.g.
    {"sampler": "ddpm"}); returns {"tasks": {...}, "mean_success", "eval_seconds"}."""
    t0 = time.perf_counter()
    config = policy.config
    if options:
        policy.config = config.replace(**options)
    try:
        out = {}
        for task in tasks:
            r = evaluate(policy, task, episodes, seed=seed, progress=False)
            out[task] = {"successes": r["successes"], "episodes": r["episodes"], "success_rate": r["success_rate"],
                         "ci95": [round(x, 3) for x in r["ci95"]],
                         "mean_length": round(float(np.mean(r["episode_lengths"])), 1)}
    finally:
        policy.config = config
    return {"tasks": out, "mean_success": float(np.mean([v["success_rate"] for v in out.values()])),
            "eval_seconds": round(time.perf_counter() - t0, 1)}


def _checkpoint_matches(path, kind, seed, recipe, budget, tasks):
    """Whether the checkpoint at `path` was trained for exactly this job (kind, seed, recipe, steps,
    demos, tasks); an unreadable file does not match."""
    if not Path(path).exists():
        return False
    try:
        policy = load_checkpoint(path, kind=kind)
    except ValueError:
        return False
    suite = SUITES[suite_of(tasks[0])]
    b = {**suite["budget"][budget], **{k: v for k, v in recipe.items() if k in BUDGET_KEYS}}
    want_recipe = {**suite["recipe"], **{k: v for k, v in recipe.items()
                                    if k not in BUDGET_KEYS + ("width", "components", "train_mode")}}
    e = policy.extra
    stored = {**RECIPE_BEFORE_KEYS, **e.get("recipe", {})}  # checkpoints from before a knob existed had its default
    return (e.get("seed") == seed and e.get("steps") == b["steps"] and e.get("demos_per_task") == b["demos"]
            and _trained_batch(path, e) == b["batch"]
            and stored == want_recipe and e.get("tasks") == list(tasks) and e.get("budget") == budget
            and (recipe.get("width") is None or kind != "fdp" or policy.config.width == recipe["width"])
            and (recipe.get("components") is None or kind != "fdp"
                 or policy.config.num_components == recipe["components"])
            and (recipe.get("train_mode") is None
                 or e.get("train_mode", "fp32") == resolve_mode(recipe["train_mode"], b["steps"])))


def _collect_job(args):
    task, episodes, settle = args
    torch.set_num_threads(1)
    demo_paths([task], episodes, progress=False, settle=settle)
    return task, episodes


def _trained_batch(path, extra):
    """The batch size a checkpoint was trained with (older checkpoints: from its training log)."""
    if "batch" in extra:
        return extra["batch"]
    try:
        return json.loads(Path(str(path) + ".log.json").read_text())["batch"]
    except (OSError, ValueError, KeyError):
        return None


def run_jobs(jobs, table, out, done_key, on_result, jobs_at_once=2, progress=True, worker=None, needed=None):
    """Run `jobs` ({key: job args}) `jobs_at_once` at a time in worker processes (`worker(args)`,
    default: train and evaluate, `_job`); after each one, `on_result(key, result)` updates
    `table`, which is written to `out` atomically. The demonstrations the jobs need (`needed`:
    (task, episodes, settle) triples; default: from the train jobs' args) are collected first."""
    if not jobs:
        return
    start = time.perf_counter()
    if needed is None:
        needed = {(task, {**SUITES[suite_of(task)]["budget"][a[2]], **a[4]}["demos"],
                   {**SUITES[suite_of(task)]["recipe"], **a[4]}["settle"]) for a in jobs.values() for task in a[5]}
    with ProcessPoolExecutor(max_workers=min(jobs_at_once, len(jobs)), mp_context=mp.get_context("spawn")) as pool:
        missing = [n for n in sorted(needed) if not demo_file(*n).exists()]
        for task, episodes in pool.map(_collect_job, missing):
            if progress:
                print(f"[{time.strftime('%H:%M:%S')}] collected {episodes} demonstrations of {task}", flush=True)
        futures = {pool.submit(worker or _job, args): key for key, args in jobs.items()}
        for f in as_completed(futures):
            key = futures[f]
            on_result(key, f.result())
            table["wall_seconds"] = round(table.get("wall_seconds_before", 0.0) + time.perf_counter() - start, 1)
            write_json_atomic(out, table)
            if progress:
                print(f"[{time.strftime('%H:%M:%S')}] done {done_key(key)}", flush=True)


def load_table(out, experiment, budget):
    """The table already at `out` for this experiment and budget (a resumed run), else None."""
    try:
        table = json.loads(Path(out).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    if table.get("experiment_id") != experiment or table.get("budget") != budget:
        return None
    return table


def machine_info():
    return {"cpu_count": os.cpu_count(), "threads_per_job": 1, "python": platform.python_version(),
            "torch": torch.__version__, "platform": platform.platform()}


def reproduce_multitask(budget="course", seeds=3, out=None, policies=("dp", "fdp", "sdp", "mode"),
                        jobs_at_once=2, progress=True, command=None, suite="arm"):
    """`reproduce arm-multitask` / `metaworld-multitask`: train each policy on the suite's pretraining
    tasks for each seed, evaluate each on every task with the batched evaluator (eval seeds
    EVAL_SEED + 1000 * seed ..), and write the table after every (policy, seed). Resumable: pairs
    already in the table whose checkpoint exists and matches are skipped (and named)."""
    budget = check_budget(budget)
    s = suite_settings(suite)
    b = s["budget"][budget]
    if not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds: got {seeds!r}, expected an integer >= 1")
    tasks = suite_tasks(suite, "pretrain")
    experiment = f"{suite}-multitask"
    out = Path(out) if out else build_dir("results") / f"{suite}_multitask.json"
    ckpt_dir = checkpoint_dir(out, experiment)
    table = load_table(out, experiment, budget) or {}
    old = table.get("policies", {})
    table.update({"experiment_id": experiment, "experiment": f"{experiment}: {s['multitask']}",
                  "command": command or (f"python -m fdp_lite reproduce {experiment} --budget {budget} "
                                         f"--seeds {seeds} --out {out}"),
                  "budget": budget, "budget_settings": b, "policy_settings": ARM_POLICY, "recipe": s["recipe"],
                  "recipe_reason": s["reason"], "tasks": tasks,
                  "eval_seeds": f"env seeds {EVAL_SEED} + 1000 * seed .. + {b['eval_episodes'] - 1} per task",
                  "machine": machine_info(), "seeds_requested": seeds, "policies": {}})
    table["wall_seconds_before"] = table.get("wall_seconds", 0.0)
    jobs, skipped = {}, []
    for kind in policies:
        table["policies"].setdefault(kind, {"per_seed": []})
    for seed in range(seeds):  # seed-major: every policy's seed 0 first, then seed 1, ...
        for kind in policies:
            row = table["policies"][kind]
            ckpt = ckpt_dir / f"{kind}_s{seed}.pt"
            prev = [r for r in old.get(kind, {}).get("per_seed", []) if r["seed"] == seed]
            if prev and _checkpoint_matches(ckpt, kind, seed, {}, budget, tasks):
                row["per_seed"].append(prev[0])
                skipped.append(f"{kind} seed {seed}")
            else:
                jobs[(kind, seed)] = (kind, seed, budget, ckpt, {}, tasks, EVAL_SEED + 1000 * seed,
                                      b["eval_episodes"], {"eval": None})
    if progress:
        print(f"skipping {len(skipped)} (policy, seed) pairs already done: {', '.join(skipped) or 'none'}; "
              f"{len(jobs)} to run", flush=True)

    def on_result(key, res):
        kind, seed = key
        res.update(res.pop("eval"))
        row = table["policies"][kind]
        row["per_seed"] = sorted([r for r in row["per_seed"] if r["seed"] != seed] + [res], key=lambda r: r["seed"])
        _summarize(row, tasks)
        _finish(table)

    for row in table["policies"].values():
        if row["per_seed"]:
            _summarize(row, tasks)
    _finish(table)
    run_jobs(jobs, table, out, lambda k: f"{k[0]} seed {k[1]}", on_result, jobs_at_once, progress)
    table.pop("wall_seconds_before", None)
    write_json_atomic(out, table)
    return table


def checkpoint_dir(out, experiment="arm-multitask"):
    """Where `reproduce <experiment>` keeps the checkpoints of the table it writes to `out`:
    <root>/checkpoints/<experiment, with _>/ for a table in <root>/results/, else the table's folder."""
    out = Path(out)
    return (out.parent.parent / "checkpoints" / experiment.replace("-", "_") if out.parent.name == "results"
            else out.parent)


def results_checkpoint(results_file, kind, seed=0):
    """The checkpoint of (kind, seed) of a multitask results file (arm or MetaWorld): the one its row
    names (a repository-relative path), else the one in its `checkpoint_dir`; None when neither exists."""
    table = json.loads(Path(results_file).read_text())
    rows = [r for r in table["policies"].get(kind, {}).get("per_seed", []) if r["seed"] == seed]
    home = checkpoint_dir(results_file, table.get("experiment_id", "arm-multitask"))
    candidates = [REPO / r["checkpoint"] for r in rows[:1]] + [home / f"{kind}_s{seed}.pt"]
    return next((p for p in candidates if p.exists()), None)


def _finish(table):
    done = [{r["seed"] for r in row["per_seed"]} for row in table["policies"].values()]
    table["seeds_run"] = sorted(set.intersection(*done)) if done else []
    table["ranking_by_mean_success"] = sorted([k for k, r in table["policies"].items() if r["per_seed"]],
                                              key=lambda k: -table["policies"][k]["mean_success"])


def _summarize(row, tasks):
    """Per task: success pooled over seeds (with its Wilson interval) and the mean over seeds."""
    row["params"], row["width"] = row["per_seed"][0]["params"], row["per_seed"][0]["width"]
    row["tasks"] = {}
    for task in tasks:
        s = sum(r["tasks"][task]["successes"] for r in row["per_seed"])
        n = sum(r["tasks"][task]["episodes"] for r in row["per_seed"])
        row["tasks"][task] = {"success_rate": s / n, "ci95_pooled": [round(x, 3) for x in wilson_interval(s, n)],
                              "mean_over_seeds": float(np.mean([r["tasks"][task]["success_rate"]
                                                                for r in row["per_seed"]]))}
    row["mean_success"] = float(np.mean([r["mean_success"] for r in row["per_seed"]]))
    row["train_seconds_mean"] = float(np.mean([r["train_seconds"] for r in row["per_seed"]]))
    row["train_seconds_max"] = float(np.max([r["train_seconds"] for r in row["per_seed"]]))


# -- the recipe study ---------------------------------------------------------------------------------
# One factor at a time from a base; rows are trained on the 4 pretraining tasks and scored on
# validation seeds (VAL_SEED ..) and held-out demonstrations only. `eval_only` rows reuse the base
# row's checkpoint with a different sampler or gripper handling.
RECIPE_STUDY = {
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
}


# MetaWorld's check of the arm recipe (`reproduce metaworld-recipe`): the course budget as the base,
# and whether more demonstrations or fewer steps change validation success (DP, as the arm study).
METAWORLD_RECIPE_STUDY = {
    "policy": "dp",
    "base": {**METAWORLD_RECIPE, **{k: METAWORLD_BUDGET["course"][k] for k in BUDGET_KEYS}},
    "rows": {"base": {}, "100 demos per task": dict(demos=100)},
    "eval_only": {},
    "episodes": 20,
}
RECIPE_STUDIES = {"arm": RECIPE_STUDY, "metaworld": METAWORLD_RECIPE_STUDY}
RECIPE_EXPERIMENTS = {"arm": "which representation and training settings make the arm policies learn",
                      "metaworld": "whether the arm recipe, more demonstrations or fewer steps suit MetaWorld"}


def reproduce_recipe(budget="course", out=None, jobs_at_once=2, progress=True, command=None, suite="arm"):
    """The recipe study of a suite (RECIPE_STUDIES): per row, validation MSE on held-out
    demonstrations, success on validation seeds, train seconds. Resumable like `reproduce
    arm-multitask`."""
    budget = check_budget(budget)
    suite_settings(suite)
    study = RECIPE_STUDIES[suite]
    tasks = suite_tasks(suite, "pretrain")
    experiment = f"{suite}-recipe"
    out = Path(out) if out else build_dir("results") / f"{suite}_recipe.json"
    ckpt_dir = build_dir("checkpoints", f"{suite}_recipe")  # the study's models stay local: only its table is committed
    episodes = study["episodes"] if budget != "fast" else 2
    scale = {} if budget != "fast" else dict(demos=3, steps=20)
    table = load_table(out, experiment, budget) or {}
    old = table.get("rows", {})
    table.update({"experiment_id": experiment,
                  "experiment": f"{experiment}: {RECIPE_EXPERIMENTS[suite]}",
                  "command": command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --out {out}",
                  "budget": budget, "policy": study["policy"], "base": {**study["base"], **scale},
                  "policy_settings": ARM_POLICY, "tasks": tasks,
                  "validation": f"{episodes} episodes per task on env seeds {VAL_SEED}.. (never the evaluation "
                                f"seeds {EVAL_SEED}..); validation MSE on the held-out 10% of demonstrations",
                  "machine": machine_info(), "rows": {}})
    table["wall_seconds_before"] = table.get("wall_seconds", 0.0)
    jobs, skipped = {}, []
    for name, change in study["rows"].items():
        recipe = {**study["base"], **change, **scale}
        ckpt = ckpt_dir / f"{slug(name)}.pt"
        kind = study["policy"]
        train_recipe = {k: v for k, v in recipe.items()}
        samplers = {"eval": None, **({k: v for k, v in study["eval_only"].items()} if name == "base" else {})}
        produced = [name] + [k for k in samplers if k != "eval"]  # the rows this job writes
        if all(k in old for k in produced) and _checkpoint_matches(ckpt, kind, 0, train_recipe, budget, tasks):
            table["rows"].update({k: old[k] for k in produced})
            skipped.append(name)
            continue
        jobs[name] = (kind, 0, budget, ckpt, train_recipe, tasks, VAL_SEED, episodes, samplers)
    if progress:
        print(f"skipping {len(skipped)} rows already done: {', '.join(skipped) or 'none'}; {len(jobs)} to run",
              flush=True)

    def on_result(name, res):
        recipe = {**study["base"], **study["rows"][name], **scale}
        extra = {k: res.pop(k) for k in list(study["eval_only"]) if k in res}
        res.update(res.pop("eval"))
        table["rows"][name] = {"change": study["rows"][name], "recipe": recipe, **res}
        for k, v in extra.items():
            table["rows"][k] = {"change": study["eval_only"][k], "recipe": recipe, "eval_only_of": name,
                                **{f: res[f] for f in ("train_seconds", "checkpoint", "params", "width",
                                                       "final_val_mse")}, **v}
        table["ranking"] = sorted(table["rows"], key=lambda k: -table["rows"][k]["mean_success"])

    run_jobs(jobs, table, out, str, on_result, jobs_at_once, progress)
    table.pop("wall_seconds_before", None)
    table["ranking"] = sorted(table["rows"], key=lambda k: -table["rows"][k]["mean_success"])
    write_json_atomic(out, table)
    return table


def slug(name):
    """A file-name-safe form of a row name: lower case, non-alphanumerics as underscores."""
    return "".join(c if c.isalnum() else "_" for c in name.lower()).strip("_")
