"""One run, for either suite: a suite's demonstrations -> a trained policy (`train_policy`), a
pretrained policy adapted to new tasks (`adapt_policy`), and success per task (`evaluate_tasks`).

    log = train_policy(["cube-red", "reach"], "fdp", budget="course", seed=0, out="build/fdp.pt")

The suite is resolved once from the tasks (`fdp_lite.envs.resolve`) and passed down; its recipe
(`Suite.recipe`, a `Recipe`) and budget row (`Suite.train_settings`, a `TrainSettings`) are the
defaults, and a study passes its own. Every policy of a comparison sees the same demonstrations,
gradient steps, batches and windows (2 obs, 16-step chunk, 8 executed), with no task id; the
baselines' sizes are matched to FDP's parameter count (`match_params`: this course's own control,
not the paper's, which keeps each baseline's original configuration). Demonstrations come from the
scripted experts (env seeds from 0), cached under build/demos/; evaluation uses other seeds.
"""
import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from .adapt import (
    FDP_ONLY,
    READS,
    RETAINED,
    STRATEGIES,
    Anchored,
    Gated,
    Rehearsed,
    check_retention,
    fresh_router,
    least_used,
    most_used,
    pseudo_actions,
    random_source,
    trainable_parameters,
    upcycle,
)
from .checkpoint import load_checkpoint, save_checkpoint
from .data import SequenceDataset, collect, concat, load_demos
from .envs import resolve, suites
from .evaluate import evaluate
from .normalizer import fit_normalizer
from .paths import build_dir, check_writable, repo_relative, write_json_atomic
from .policies import POLICIES, PolicyConfig, make_policy, match_params
from .settings import Recipe, TrainSettings
from .train import fit

# The policy the course trains on every suite: FDP with K=4 FiLM-MLP components; the others are
# width-matched to its parameter count.
POLICY = dict(net="mlp", width=128, depth=3, num_components=4, sampler="ddim", num_inference_steps=10)
EVAL_SEED = 100_000  # evaluation episodes use env seeds from here on (demos use 0 .. demos-1)
VAL_SEED = 50_000    # validation-seed episodes (choosing settings) use env seeds from here on
VAL_FRACTION = 0.1
# the log keys a trained checkpoint keeps as its `extra` (what `studies` checks a checkpoint against)
TRAIN_EXTRA = ("suite", "tasks", "budget", "seed", "train_seconds", "steps", "batch", "recipe", "demos_per_task",
               "expert_mode", "train_mode", "demos_version")
OLD_DEMOS = 25     # old-task demonstrations per task a retention strategy reads (fdp_lite.adapt.READS)
RETENTION = 1.0    # λ of the retention term (fdp_lite.adapt.Anchored, Gated, Rehearsed)
# which component an FDP new module copies (adapt_policy's `copy`); "all": every one (new_module_gated only)
COPIES = ("most_used", "least_used", "all")
ADAPT_EXTRA = ("suite", "tasks", "pretrain_tasks", "adapted_from", "strategy", "budget", "seed", "train_seconds",
               "steps", "batch", "lr", "recipe", "demos_per_task", "trainable_params", "copied_component",
               "train_mode", "old_data", "copy", "new_width", "demos_version")


def demo_file(task, episodes, settle=0, mode=None):
    """The cached demonstration file of `task` under build/demos/ (`mode`: the expert's one way, see collect),
    named by its suite's `demos_version`."""
    version = resolve([task])[0].demos_version
    return build_dir("demos") / (f"{task}_{episodes}{f'_settle{settle}' if settle else ''}"
                                 f"{f'_mode{mode}' if mode is not None else ''}_v{version}.npz")


def demo_paths(tasks, episodes, demos_dir=None, progress=True, settle=0, mode=None):
    """One demonstration file per task. With `demos_dir` the files must be there
    (`<dir>/<task>.npz`); otherwise they are collected into build/demos/ when absent
    (`settle` expert steps past each success, see data.record_episode; `mode` see data.collect)."""
    if demos_dir is not None and mode is not None:
        raise ValueError(f"mode: got {mode!r} with demos_dir={str(demos_dir)!r}, expected None (the files there are "
                         f"as they were collected)")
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
            path = demo_file(task, episodes, settle, mode)
            if not path.exists():
                collect(task, episodes, seed=0, out=path, progress=progress, settle_steps=settle, mode=mode)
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


def check_router(kind, router):
    """A router setting (TrainSettings.router) is FDP's alone: a ValueError for another kind."""
    if router is not None and kind != "fdp":
        raise ValueError(f"router: got {router!r} for a {kind!r} policy, expected None (the router setting is FDP's)")


def policy_config(kind, sizes, suite, recipe=None, width=None, components=None, router=None):
    """The PolicyConfig for `kind` on data of these sizes under `recipe` (default the suite's),
    parameter-matched to FDP (FDP's component width `width` and number of components, default POLICY's,
    with its learned router). `router` "uniform": FDP's router frozen at 1/K (FDP only)."""
    check_router(kind, router)
    policy = {**POLICY, **({"width": width} if width else {}), **({"num_components": components} if components else {})}
    cfg = PolicyConfig(**sizes, **policy, **suite.policy_fields(recipe or suite.recipe, sizes["obs_dim"]))
    if kind == "fdp":
        return cfg.replace(router_mode=router) if router else cfg
    return match_params(kind, cfg, make_policy("fdp", cfg))


@torch.no_grad()
def validation_mse(policy, batch, seed=0):
    """MSE between sampled and demonstrated action chunks, in normalized units."""
    pred = policy.sample(batch["obs"], generator=torch.Generator().manual_seed(seed))
    norm = policy.normalizer
    return torch.mean((norm.normalize(policy.relative(batch["obs"], pred), "action")
                       - norm.normalize(policy.relative(batch["obs"], batch["action"]), "action")) ** 2).item()


def train_policy(tasks, kind, budget="course", seed=0, out=None, demos_dir=None, progress=True, recipe=None,
                 settings=None):
    """Train one policy of `kind` on the demonstrations of `tasks` (one suite's); writes the
    checkpoint (EMA weights) and a training log `<out>.log.json`. Returns the log.

    `recipe` (a Recipe) defaults to the suite's; `settings` (a TrainSettings) to the suite's budget
    row `budget` (`Suite.train_settings`). `budget` is recorded with the checkpoint either way."""
    if kind not in POLICIES:
        raise ValueError(f"policy: got {kind!r}, expected one of {sorted(POLICIES)}")
    suite, names = resolve(tasks)
    recipe, s = recipe or suite.recipe, settings or suite.train_settings(budget)
    if not isinstance(recipe, Recipe) or not isinstance(s, TrainSettings):
        raise ValueError(f"recipe, settings: got {type(recipe).__name__}, {type(s).__name__}, expected a "
                         f"fdp_lite.settings.Recipe and TrainSettings")
    suite.check_recipe(recipe)
    check_router(kind, s.router)
    held_out = [t for t in names if suite.split_of(t) != "pretrain"]
    if held_out:
        warnings.warn(f"tasks: {held_out} are held out for adaptation (split 'adapt'); training on them "
                      f"leaks the adaptation tasks into pretraining", stacklevel=2)
    out = check_writable(out or build_dir("checkpoints") / f"{suite.name}_{kind}_s{seed}.pt")
    demos = concat([load_demos(p) for p in demo_paths(names, s.demos, demos_dir, progress, recipe.settle,
                                                      s.expert_mode)])
    train_demos, val_demos = split_episodes(demos)
    fields = suite.policy_fields(recipe, demos.obs_dim)
    data = SequenceDataset(train_demos, action_space=fields["action_space"])
    torch.manual_seed(seed)
    policy = make_policy(kind, policy_config(kind, data.policy_sizes(), suite, recipe, s.width, s.components,
                                                    s.router))
    fit_normalizer(policy, data)
    log = {"suite": suite.name, "tasks": names, "policy": kind, "budget": budget, "seed": seed,
           "params": policy.num_params(), "recipe": recipe.to_dict(), "demos_per_task": s.demos,
           "expert_mode": s.expert_mode, "demos_version": suite.demos_version,
           "config": policy.config.to_dict(), "train_episodes": train_demos.n_episodes,
           "val_episodes": val_demos.n_episodes if val_demos is not None else 0, "train_windows": len(data),
           "steps": s.steps, "batch": s.batch, "lr": s.lr, "val_mse": []}
    return _fit_and_save(policy, data, val_demos, s, log, out, seed, progress, f"train {kind}", recipe.balance,
                         TRAIN_EXTRA)


def _fit_and_save(policy, data, val_demos, s, log, out, seed, progress, desc, balance, extra_keys, params=None,
                  objective=None):
    """Train `policy` on the windows `data` with settings `s` (`params`: what trains, default all;
    `objective`: a module holding `policy` as `.policy` whose compute_loss is minimised instead of
    the policy's own), measuring validation MSE on `val_demos` along the way; write the EMA
    checkpoint (with `extra_keys` of the log as its extra) and the log `<out>.log.json`. Returns the log."""
    unwrap = (lambda m: m.policy) if objective is not None else (lambda m: m)
    val_batch = None
    if val_demos is not None:
        val = SequenceDataset(val_demos, data.n_obs_steps, data.horizon, data.n_action_steps, data.action_space)
        rows = torch.randperm(len(val), generator=torch.Generator().manual_seed(0))[:256]
        val_batch = val.gather(rows)

    def validate(step, result):
        if val_batch is not None:
            log["val_mse"].append({"step": step, "epoch": round(step * s.batch / len(data), 2),
                                   "mse": round(validation_mse(unwrap(result.ema), val_batch), 5)})

    # resumable: a run cut off goes on from its last saved state (`<out>.train-state.pt`), if it is this run's
    result = fit(objective or policy, data.batch_fn(s.batch, balance_tasks=balance), s.steps, lr=s.lr, params=params,
                 seed=seed, progress=progress, desc=desc, callback=validate,
                 callback_every=max(1, s.steps // s.val_points), mode=s.mode,
                 state_file=Path(str(out) + ".train-state.pt"), state_extra={"val_mse": log["val_mse"]},
                 state_key={k: v for k, v in log.items() if k != "val_mse"})
    log["train_seconds"] = round(result.seconds, 1)
    log["train_mode"] = result.mode
    log["loss"] = [round(x, 5) for x in result.losses]
    ema = unwrap(result.ema)
    save_checkpoint(out, ema, extra={k: log[k] for k in extra_keys})
    log["checkpoint"] = str(out)
    write_json_atomic(Path(str(out) + ".log.json"), log, indent=None)
    ema.train_log = log
    return log


def adapt_policy(checkpoint, strategy, tasks=None, budget="course", seed=0, out=None, progress=True, settings=None,
                 demos=10, old_demos=OLD_DEMOS, retention=None, mode="auto", copy="most_used", new_width=None):
    """Adapt the pretrained multitask policy at `checkpoint` to `tasks` (default: the held-out
    split of the checkpoint's suite) with `strategy` (fdp_lite.adapt.STRATEGIES). `settings` (a
    TrainSettings) defaults to the suite's adaptation budget row `budget` with `demos`
    demonstrations per new task, or the strategy's own steps and lr there (`Suite.adapt_settings`),
    trained in `mode` (fdp_lite.train.TRAIN_MODES). An FDP new module copies the component the
    router uses most on the new tasks' observations (`copy` "most_used"; "least_used": the least;
    "all", new_module_gated only: every one, fdp_lite.adapt.upcycle; "new_module_paper": a random
    one), of width `new_width` (None: the components'; another width is drawn anew,
    fdp_lite.adapt.upcycle). The normalizer stays the pretrained one
    (the frozen parts were trained in its units). The strategies that keep the old skills
    (fdp_lite.adapt.RETAINED) read `old_demos` demonstrations per pretraining task (READS: their
    observations, and for "full_replay" their actions too) and weigh their retention term by
    `retention` (λ; fdp_lite.adapt.Anchored, Gated, Rehearsed; None: the suite's choice for the
    strategy, `Suite.retention_of`, else RETENTION). Writes the adapted checkpoint and
    `<out>.log.json`; returns the log."""
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy: got {strategy!r}, expected one of {', '.join(STRATEGIES)}")
    if settings is None and (isinstance(demos, bool) or not isinstance(demos, int) or demos < 1):
        raise ValueError(f"demos: got {demos!r}, expected an integer >= 1")
    policy = load_checkpoint(checkpoint)
    suite, pretrained_on = pretrained_suite(policy, checkpoint)
    s = settings or suite.adapt_settings(budget, demos, policy.kind, strategy, mode=mode)
    task_suite, names = resolve(suite.task_names("adapt") if tasks is None else tasks)
    if task_suite is not suite:
        raise ValueError(f"checkpoint {checkpoint}: got a policy trained on the {suite.title} suite "
                         f"({', '.join(pretrained_on)}), expected one trained on the {task_suite.title} suite, the "
                         f"suite of the tasks {names}")
    new_module = strategy.startswith("new_module")
    if new_module and policy.kind not in ("fdp", "sdp", "mode"):
        raise ValueError(f"strategy: got {strategy!r} for a {policy.kind!r} checkpoint, expected an FDP, SDP or "
                         f"MoDE checkpoint (a {policy.kind!r} policy has no components or experts to add to)")
    if strategy in FDP_ONLY and policy.kind != "fdp":
        raise ValueError(f"strategy: got {strategy!r} for a {policy.kind!r} checkpoint, expected an FDP checkpoint "
                         f"(its retention works through FDP's router)")
    if copy not in COPIES:
        raise ValueError(f"copy: got {copy!r}, expected one of {', '.join(COPIES)}")
    if copy == "all" and strategy != "new_module_gated":
        raise ValueError(f"copy: got 'all' for {strategy!r}, expected 'most_used' or 'least_used' (a copy of every "
                         f"component is gated: new_module_gated)")
    if new_width is not None and (not new_module or policy.kind != "fdp"):
        raise ValueError(f"new_width: got {new_width!r} for {strategy!r} on a {policy.kind!r} checkpoint, expected "
                         f"None (a new module's width is an FDP new-module setting)")
    if strategy in RETAINED and (isinstance(old_demos, bool) or not isinstance(old_demos, int) or old_demos < 1):
        raise ValueError(f"old_demos: got {old_demos!r}, expected an integer >= 1 (old-task demonstrations whose "
                         f"observations the retention term reads)")
    if strategy in RETAINED:
        retention = check_retention(suite.retention_of(strategy, RETENTION) if retention is None else retention)
    if not new_module:
        trainable_parameters(policy, strategy)  # a strategy the policy cannot take fails here, before any work
    out = check_writable(out or build_dir("checkpoints") / f"adapt_{policy.kind}_{strategy}_s{seed}.pt")
    c = policy.config
    settle = policy.extra.get("recipe", {}).get("settle", suite.recipe.settle)
    train_demos, val_demos = split_episodes(concat([load_demos(p) for p in demo_paths(names, s.demos, None, progress,
                                                                                          settle)]))
    data = SequenceDataset(train_demos, c.n_obs_steps, c.horizon, c.n_action_steps, c.action_space)
    source, objective, old_data, pretrained = None, None, None, policy  # pretrained: before upcycling
    grow = {"width": new_width, "seed": seed} if new_width is not None else {}
    if strategy == "new_module_paper":  # a random component copied, a new router (fdp_lite.adapt)
        source = random_source(policy, seed)
        policy = fresh_router(upcycle(policy, source, **grow), seed)
    elif new_module:
        new_obs = data.gather(torch.arange(len(data)))["obs"]
        source = "all" if copy == "all" else least_used(policy, new_obs) if copy == "least_used" else most_used(
            policy, new_obs)
        policy = upcycle(policy, source, gated=strategy == "new_module_gated", **grow)
    if strategy in RETAINED:  # the old tasks' windows: their observations, and their actions for replay only
        old = concat([load_demos(p) for p in demo_paths(pretrained_on, old_demos, None, progress, settle)])
        windows = SequenceDataset(old, c.n_obs_steps, c.horizon, c.n_action_steps, c.action_space)
        old_batch = windows.gather(torch.arange(len(windows)))
        if strategy == "new_module_anchored":
            objective = Anchored(policy, pretrained, old_batch["obs"], retention)
        elif strategy == "new_module_gated":
            objective = Gated(policy, old_batch["obs"], retention)
        else:
            if strategy == "full_distill":  # the demonstrations' actions replaced: never trained on
                old_batch["action"] = pseudo_actions(policy, old_batch["obs"], seed)  # still the pretrained weights
            objective = Rehearsed(policy, old_batch, retention)
        old_data = {"tasks": pretrained_on, "demos_per_task": old_demos, "reads": READS[strategy],
                    "windows": len(old_batch["obs"]), "retention": retention}
    params = trainable_parameters(policy, strategy)
    policy.requires_grad_(False)  # no gradients for what stays frozen (faster; e.g. router-only skips the denoisers)
    for p in params:
        p.requires_grad_(True)
    log = {"suite": suite.name, "tasks": names, "pretrain_tasks": pretrained_on,
           "adapted_from": repo_relative(checkpoint), "policy": policy.kind, "strategy": strategy,
           "copied_component": source, "new_width": new_width, "budget": budget,
           "copy": "random" if strategy == "new_module_paper" else copy if new_module else None, "seed": seed,
           "params": policy.num_params(),
           "trainable_params": sum(p.numel() for p in params), "recipe": policy.extra.get("recipe"),
           "demos_per_task": s.demos, "demos_version": suite.demos_version, "config": c.to_dict(),
           "train_episodes": train_demos.n_episodes,
           "val_episodes": val_demos.n_episodes if val_demos is not None else 0, "train_windows": len(data),
           "steps": s.steps, "batch": s.batch, "lr": s.lr, "old_data": old_data, "val_mse": []}
    return _fit_and_save(policy.train(), data, val_demos, s, log, out, seed, progress, f"adapt {strategy}", True,
                         ADAPT_EXTRA, params=params, objective=objective)


def pretrained_suite(policy, path):
    """(the Suite, the pretraining tasks) of a multitask checkpoint, or a ValueError saying why it
    is not one."""
    trained_on = list(policy.extra.get("tasks") or [])
    of = {t: s for t in trained_on for s in suites() if t in s.tasks}  # each known task's suite
    if len(trained_on) < 2 or len(of) < len(trained_on) or len(set(of.values())) != 1 \
            or any(s.split_of(t) != "pretrain" for t, s in of.items()):
        raise ValueError(f"checkpoint {path}: got a policy trained on {trained_on or 'unknown tasks'}, expected a "
                         f"pretrained multitask policy (trained on two or more pretraining tasks of one suite: "
                         + "; ".join(f"{s.title} {', '.join(s.task_names('pretrain'))}" for s in suites()) + ")")
    suite = of[trained_on[0]]
    c = policy.config
    want = (suite.obs_dim, suite.action_spaces.get(c.action_space))
    if (c.obs_dim, c.action_dim) != want:
        raise ValueError(f"checkpoint {path}: got obs_dim {c.obs_dim}, action_dim {c.action_dim}, expected the "
                         f"{suite.title} tasks' layout: obs_dim {want[0]}, action_dim {want[1]}")
    return suite, trained_on


def evaluate_tasks(policy, tasks, episodes, seed, options=None, workers=None):
    """Success per task (batched evaluator; `workers`: see `evaluate`) with `options` applied to the
    policy's config (e.g. {"sampler": "ddpm"}); returns {"tasks": {...}, "mean_success", "eval_seconds"}."""
    suite, names = resolve(tasks)
    t0 = time.perf_counter()
    config = policy.config
    if options:
        policy.config = config.replace(**options)
    try:
        out = {}
        for task in names:
            r = evaluate(policy, task, episodes, seed=seed, progress=False, workers=workers, suite=suite)
            out[task] = {"successes": r["successes"], "episodes": r["episodes"], "success_rate": r["success_rate"],
                         "ci95": [round(x, 3) for x in r["ci95"]],
                         "mean_length": round(float(np.mean(r["episode_lengths"])), 1)}
    finally:
        policy.config = config
    return {"tasks": out, "mean_success": float(np.mean([v["success_rate"] for v in out.values()])),
            "eval_seconds": round(time.perf_counter() - t0, 1)}


def trained_batch(path, extra):
    """The batch size a checkpoint was trained with (older checkpoints: from its training log)."""
    if "batch" in extra:
        return extra["batch"]
    try:
        return json.loads(Path(str(path) + ".log.json").read_text())["batch"]
    except (OSError, ValueError, KeyError):
        return None
