"""The studies' jobs: each a frozen dataclass that names the demonstrations it needs (`demos()`:
(task, episodes, settle) triples, collected before any job runs) and does its work in `run()`,
in whatever process the runner gives it, returning a JSON-able result. A job is one core's work:
one torch thread, its environments stepped in its own process (`workers=1`)."""
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..adapt import RETAINED
from ..checkpoint import load_checkpoint
from ..data import load_demos
from ..envs import resolve
from ..evaluate import evaluate
from ..paths import repo_relative
from ..pipeline import OLD_DEMOS, adapt_policy, demo_paths, evaluate_tasks, train_policy, trained_batch
from ..settings import Recipe, TrainSettings
from ..train import resolve_mode

RECIPE_BEFORE = dict(settle=0)  # what checkpoints trained before a recipe field existed used
DEMOS_BEFORE = 2  # the demonstrations' version behind what was trained or scored before it was recorded


def demos_version(entry):
    """The version of the demonstrations behind `entry` (a checkpoint's extra, or a study's entry)."""
    return entry.get("demos_version", DEMOS_BEFORE)
RUN_SEED = 100  # adaptation run r of a pretrained seed s trains with seed s + RUN_SEED * r


@dataclass(frozen=True)
class TrainJob:
    """Train policy `kind` on `tasks` with `recipe` and `settings` (checkpoint `checkpoint`), then
    score it on every task: once per (name, options) of `scores` (options change the sampling,
    e.g. {"sampler": "ddpm"}; None: as trained), `episodes` per task from env seed `eval_seed`."""
    kind: str
    tasks: tuple
    seed: int
    budget: str
    checkpoint: Path
    recipe: Recipe
    settings: TrainSettings
    eval_seed: int
    episodes: int
    scores: tuple = (("eval", None),)

    def demos(self):
        return {(t, self.settings.demos, self.recipe.settle, self.settings.expert_mode) for t in self.tasks}

    def run(self):
        log = train_policy(list(self.tasks), self.kind, self.budget, self.seed, self.checkpoint, progress=False,
                           recipe=self.recipe, settings=self.settings)
        policy = load_checkpoint(self.checkpoint, kind=self.kind)
        res = {"seed": self.seed, "train_seconds": log["train_seconds"], "checkpoint": repo_relative(self.checkpoint),
               "params": log["params"], "width": log["config"]["width"], "demos_version": log["demos_version"],
               "final_val_mse": log["val_mse"][-1]["mse"] if log["val_mse"] else None}
        for name, options in self.scores:
            res[name] = evaluate_tasks(policy, list(self.tasks), self.episodes, self.eval_seed, dict(options or {}),
                                       workers=1)
        return res

    def done(self):
        """Whether the checkpoint exists and was trained for exactly this job (kind, seed, recipe,
        steps, batch, demos, their version and the expert's mode, tasks, budget, width, components,
        FDP's router, training mode); an unreadable file is not."""
        if not Path(self.checkpoint).exists():
            return False
        try:
            policy = load_checkpoint(self.checkpoint, kind=self.kind)
        except ValueError:
            return False
        e, s, c = policy.extra, self.settings, policy.config
        return (e.get("seed") == self.seed and e.get("steps") == s.steps and e.get("demos_per_task") == s.demos
                and e.get("expert_mode") == s.expert_mode
                and demos_version(e) == resolve(list(self.tasks))[0].demos_version
                and trained_batch(self.checkpoint, e) == s.batch
                and {**RECIPE_BEFORE, **e.get("recipe", {})} == self.recipe.to_dict()
                and e.get("tasks") == list(self.tasks) and e.get("budget") == self.budget
                and (s.width is None or self.kind != "fdp" or c.width == s.width)
                and (s.components is None or self.kind != "fdp" or c.num_components == s.components)
                and (self.kind != "fdp" or c.router_mode == (s.router or "softmax"))
                and (s.mode == "auto" or e.get("train_mode", "fp32") == resolve_mode(s.mode, s.steps)))


@dataclass(frozen=True)
class AdaptJob:
    """Adapt the pretrained checkpoint `pretrained` to `new_tasks` with `strategy` and `settings`
    (strategy None: the pretrained policy as it is, no settings), then score it on the new and the old
    tasks."""
    pretrained: Path
    strategy: str
    new_tasks: tuple
    old_tasks: tuple
    seed: int
    budget: str
    settings: TrainSettings
    eval_seed: int
    episodes: int
    old_episodes: int
    out: Path = None
    settle: int = 0
    old_demos: int = OLD_DEMOS   # a retention strategy: old-task demonstrations per task (observations read)
    retention: float = None      # its λ (None: the suite's choice, else fdp_lite.pipeline.RETENTION)
    run_index: int = 0           # adaptation run of this checkpoint: trains with seed + RUN_SEED * run_index
    copy: str = "most_used"      # an FDP new module: which component it copies (fdp_lite.pipeline.COPIES)
    new_width: int = None        # an FDP new module: its width (None: the components')

    def demos(self):
        if not self.strategy:
            return set()
        old = {(t, self.old_demos, self.settle, None) for t in self.old_tasks} if self.strategy in RETAINED else set()
        return {(t, self.settings.demos, self.settle, None) for t in self.new_tasks} | old

    def run(self):
        res = {"seed": self.seed, "pretrained_checkpoint": repo_relative(self.pretrained),
               "demos_version": resolve(list(self.new_tasks))[0].demos_version}
        if self.run_index:
            res.update(run=self.run_index, adapt_seed=self.seed + RUN_SEED * self.run_index)
        if self.strategy is None:
            policy = load_checkpoint(self.pretrained)
        else:
            log = adapt_policy(self.pretrained, self.strategy, list(self.new_tasks), self.budget,
                               self.seed + RUN_SEED * self.run_index, self.out,
                               progress=False, settings=self.settings, old_demos=self.old_demos,
                               retention=self.retention, copy=self.copy, new_width=self.new_width)
            policy = load_checkpoint(self.out)
            res.update({k: log[k] for k in ("steps", "batch", "lr", "train_seconds", "trainable_params", "params",
                                            "copied_component", "old_data")},
                       **{k: log[k] for k in ("copy", "new_width") if log[k] not in (None, "most_used")},
                       checkpoint=repo_relative(self.out),
                       final_val_mse=log["val_mse"][-1]["mse"] if log["val_mse"] else None)
        res["new"] = evaluate_tasks(policy, list(self.new_tasks), self.episodes, self.eval_seed, workers=1)
        res["old"] = evaluate_tasks(policy, list(self.old_tasks), self.old_episodes, self.eval_seed, workers=1)
        return res


@dataclass(frozen=True)
class AloneJob:
    """Each component of an FDP checkpoint alone (`predict_action(component=i)`), and the
    composition, on every task."""
    checkpoint: Path
    tasks: tuple
    seed: int
    episodes: int

    def demos(self):
        return set()

    def run(self):
        policy = load_checkpoint(self.checkpoint, kind="fdp")
        suite, tasks = resolve(list(self.tasks))
        out = {}
        labels = [(f"component {i}", {"component": i}) for i in range(policy.num_components)] + [("composed", None)]
        for label, options in labels:
            out[label] = {}
            for task in tasks:
                r = evaluate(policy, task, self.episodes, seed=self.seed, progress=False, options=options, workers=1,
                             suite=suite)
                out[label][task] = {"successes": r["successes"], "episodes": r["episodes"],
                                    "success_rate": r["success_rate"], "ci95": [round(x, 3) for x in r["ci95"]]}
            out[label]["mean_success"] = float(np.mean([out[label][t]["success_rate"] for t in tasks]))
        return {"checkpoint": repo_relative(self.checkpoint), "episodes": self.episodes, "rows": out}


@dataclass(frozen=True)
class RobustJob:
    """A checkpoint (None: the scripted expert) scored on every task under one perturbation of
    evaluation only: `noise` (Gaussian, on each number of what the policy sees, fdp_lite.evaluate.NoisyAgent;
    its stream seeded by the episodes' first seed, so every policy meets the same noise) or `margin`
    (objects and targets start outside the demonstrations' spawn box, up to that far beyond it, ArmEnv.spawn_margin);
    `episodes` per task from env seed `seed`."""
    checkpoint: Path
    tasks: tuple
    seed: int
    episodes: int
    noise: float = 0.0
    margin: float = 0.0

    def demos(self):
        return set()

    def run(self):
        from ..evaluate import NoisyAgent, PolicyAgent, env_pool

        suite, tasks = resolve(list(self.tasks))
        policy = load_checkpoint(self.checkpoint) if self.checkpoint else None
        space = policy.config.action_space if policy is not None else None
        out = {}
        for task in tasks:
            envs = env_pool(task, self.episodes, space, suite)  # the environments `evaluate` steps (workers=1)
            for env in envs:
                env.spawn_margin = self.margin
            agent = PolicyAgent(policy, self.seed, suite=suite) if policy is not None else "expert"
            if self.noise:
                agent = NoisyAgent(agent, self.noise, self.seed)
            try:
                r = evaluate(agent, task, self.episodes, seed=self.seed, progress=False, workers=1, suite=suite)
            finally:
                for env in envs:
                    env.spawn_margin = 0.0
            out[task] = {"successes": r["successes"], "episodes": r["episodes"], "success_rate": r["success_rate"]}
        return {"checkpoint": repo_relative(self.checkpoint) if self.checkpoint else None, "tasks": out,
                "mean_success": float(np.mean([v["success_rate"] for v in out.values()]))}


@dataclass(frozen=True)
class RolesJob:
    """What each component of an FDP checkpoint does: success per task with that one component
    switched off (`predict_action(mask=...)`: the others' weights renormalised), `episodes` per task
    from env seed `seed`; and the router's weights along `traces` expert episodes per task (env seeds
    `trace_seed` ..): their usage profile per (task, phase) and how much the top component says about
    the phase (fdp_lite.analysis)."""
    checkpoint: Path
    tasks: tuple
    seed: int
    episodes: int
    traces: int
    trace_seed: int

    def demos(self):
        return set()

    def run(self):
        from ..analysis import mutual_information, router_trace, usage_profile

        policy = load_checkpoint(self.checkpoint, kind="fdp")
        suite, tasks = resolve(list(self.tasks))
        k = policy.num_components
        off = {}
        for i in range(k):
            mask = tuple(j != i for j in range(k))
            off[str(i)] = {t: evaluate(policy, t, self.episodes, seed=self.seed, progress=False, options={"mask": mask},
                                       workers=1, suite=suite)["success_rate"] for t in tasks}
        traces = {t: [router_trace(policy, t, self.trace_seed + j) for j in range(self.traces)] for t in tasks}
        keys, profile = usage_profile(traces)
        top = {t: np.concatenate([tr["weights"].argmax(-1) for tr in runs]) for t, runs in traces.items()}
        phases = {t: np.concatenate([tr["phases"] for tr in runs]) for t, runs in traces.items()}
        every_top = np.concatenate([top[t] for t in tasks])
        info = {"phase, per task": {t: mutual_information(top[t], phases[t]) for t in tasks},
                "phase, every task": mutual_information(every_top, np.concatenate([phases[t] for t in tasks])),
                "task": mutual_information(every_top, np.concatenate([[t] * len(top[t]) for t in tasks]))}
        return {"checkpoint": repo_relative(self.checkpoint), "components": k, "one_off": off,
                "profile_keys": keys, "usage_profile": np.round(profile, 4).tolist(), "information": info,
                "demos_version": suite.demos_version}


@dataclass(frozen=True)
class RegressJob:
    """How well the expert's action is predicted from the state, with and without some entries:
    an MLP regressor (one step's observation -> its action, no history) fitted on the first demonstrations
    of `task` and scored on its last `held_out` ones, once on every entry of the observation and once
    without `drop` (the entries' indices), each as R² = 1 - MSE / variance of the held-out actions.
    With `resets`, also whether the dropped entries are a function of the others at the start of an
    episode (`_reset_fit`, env seeds 0 .. resets-1)."""
    task: str
    episodes: int  # demonstrations of the task (the last `held_out` of them scored)
    drop: tuple
    held_out: int = 5
    steps: int = 3000
    seed: int = 0
    settle: int = 0
    resets: int = 0

    def demos(self):
        return {(self.task, self.episodes, self.settle, None)}

    def run(self):
        d = load_demos(demo_paths([self.task], self.episodes, progress=False, settle=self.settle)[0])
        cut = d.episode_starts[d.n_episodes - self.held_out]
        obs, act = torch.as_tensor(d.obs), torch.as_tensor(d.action)
        keep = [i for i in range(obs.shape[1]) if i not in set(self.drop)]
        res = {"task": self.task, "train_steps": int(cut), "held_out_steps": int(len(obs) - cut),
               "held_out_episodes": self.held_out, "demos_version": resolve([self.task])[0].demos_version}
        for name, cols in (("all", list(range(obs.shape[1]))), ("without", keep)):
            res[f"r2_{name}"] = round(_fit_r2(obs[:, cols], act, cut, self.steps, self.seed), 4)
        if self.resets:
            env = resolve([self.task])[0].make_env(self.task)
            starts = np.stack([env.reset(seed=s) for s in range(self.resets)])
            res["reset_r2"] = _reset_fit(starts, self.drop, self.resets - self.resets // 5)
        return res


def _reset_fit(x, drop, cut, constant=1e-6):
    """{entry: held-out R²} of each `drop` entry of the rows of `x` predicted from the other entries
    by least squares (fitted on rows ..cut, scored on rows cut..); None for an entry that does not vary
    (std at most `constant`): nothing to predict. Linear: an entry the others fix only through a
    nonlinear map scores low too, so a test on it errs towards leaving a task out."""
    x = np.asarray(x, dtype=np.float64)
    keep = [i for i in range(x.shape[1]) if i not in set(drop)]
    a = np.hstack([x[:, keep], np.ones((len(x), 1))])
    out = {}
    for i in drop:
        y = x[:, i]
        if y.std() <= constant:
            out[str(i)] = None
            continue
        coef = np.linalg.lstsq(a[:cut], y[:cut], rcond=None)[0]
        held = y[cut:]
        out[str(i)] = round(float(1 - np.mean((a[cut:] @ coef - held) ** 2) / max(held.var(), 1e-12)), 4)
    return out


def _fit_r2(x, y, cut, steps, seed):
    """Held-out R² (rows cut..) of a 2-layer MLP fitted on rows ..cut, inputs and targets standardised
    on the fitted rows."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    mx, sx = x[:cut].mean(0), x[:cut].std(0) + 1e-6
    my, sy = y[:cut].mean(0), y[:cut].std(0) + 1e-6
    xs, ys = (x - mx) / sx, (y - my) / sy
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.Mish(), torch.nn.Linear(256, 256),
                              torch.nn.Mish(), torch.nn.Linear(256, y.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(steps):
        rows = torch.randint(0, cut, (256,), generator=g)
        loss = torch.mean((net(xs[rows]) - ys[rows]) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred = net(xs[cut:]) * sy + my
    return float(1 - torch.mean((pred - y[cut:]) ** 2) / torch.mean((y[cut:] - y[cut:].mean(0)) ** 2))


def run_job(job):
    """A job in a worker process (or, for a single job, this one): one torch thread, as the studies'
    tables record (`threads_per_job`)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return job.run()
    finally:
        torch.set_num_threads(threads)
