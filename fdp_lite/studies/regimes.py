"""`reproduce arm-regimes` / `metaworld-regimes`: where factorization pays. FDP against DP (matched
parameters) and against FDP with its router frozen at 1/K (`fdp_uniform`: does the router do
anything?) in regimes that move the multitask comparison off its ceiling, SEEDS training runs each;
SDP and MoDE too where a run is cheap (MOE_REGIMES).

Declared here before the first result, with the metrics (METRICS), and every regime is reported:

- REGIMES: a change to the suite's course multitask run (recipe, budget row, policy), one at a
  time: fewer demonstrations per task, other parameter counts (FDP's width chosen to reach the
  count, DP matched to that FDP), the arm's six tasks (the pairs that share a scene, cube-red /
  cube-blue and place-low / place-high, trained together) instead of the four, the experts' first
  mode only instead of both mixed, and MetaWorld without the goal position in the observation.
- Every run: the suite's recipe and its course budget row but for the regime's change, scored on
  EPISODES episodes per task from env seeds EVAL_SEED + 1000 * seed .. (never the validation seeds),
  as `reproduce <suite>-multitask` scores its runs.
- Resumable: an entry already in the table with this job's settings is kept, not re-run (so are the
  entries of regimes a run with `--regimes` leaves out); seed 0's
  checkpoints are committed beside the table, the others stay under build/.
"""
from pathlib import Path

from ..envs import suite as get_suite
from ..paths import REPO, repo_relative
from ..pipeline import EVAL_SEED, POLICY, policy_config
from ..policies import make_policy, match_params
from ..settings import split_change
from ..stats import paired_difference, run_interval
from . import RESULTS
from .jobs import TrainJob, demos_version
from .table import ResultsTable, matching_table, pooled, slug

SEEDS = 5
# the rows of each regime: a policy kind and the change its runs make (fdp_uniform: FDP's router at 1/K)
KINDS = {"fdp": {}, "dp": {}, "fdp_uniform": {"router": "uniform"}}
# the mixture-of-experts baselines (matched to FDP like DP) run only where a run is cheap: the two
# small-network regimes, at most ~5 min of training per run (declared by cost, before their first run)
MOE_KINDS = {"sdp": {}, "mode": {}}
MOE_REGIMES = ("250k parameters", "400k parameters")
# regime -> its change of the suite's course run: recipe fields, TrainSettings fields, "params" (FDP's
# parameter count, reached by its width), "tasks" ("all": every task of the suite, both splits;
# "determined": the pretraining tasks its committed goal check finds determined, `determined_tasks`;
# or the task names; default the pretraining tasks)
REGIMES = {
    "arm": {
        "base": {},  # 200 demonstrations per task, 4 tasks, about 1.2M parameters: at the ceiling
        "10 demos": {"demos": 10},
        "25 demos": {"demos": 25},
        "250k parameters": {"params": 250_000},  # the floor is ~205k: see below
        "400k parameters": {"params": 400_000},
        "6 tasks": {"tasks": "all"},
        "one mode": {"expert_mode": 0},
    },
    "metaworld": {
        "10 demos": {"demos": 10},
        "no goal, 5 demos": {"obs": "no_goal", "demos": 5},
        "no goal, 10 demos": {"obs": "no_goal", "demos": 10},
        # declared after the two rows above showed the goal check too weak (goal_check's docstring),
        # before their first run: only the tasks the remade check finds determined without the goal
        "no goal, 5 demos, determined tasks": {"obs": "no_goal", "demos": 5, "tasks": "determined"},
        "no goal, 10 demos, determined tasks": {"obs": "no_goal", "demos": 10, "tasks": "determined"},
    },
}
# Capacity: FDP's K = 4 timestep embeddings alone hold 132k parameters, so at the narrowest width (8)
# it has ~205k on the arm tasks; 250k is the smallest count the study runs (width ~16), then 400k and
# the course policy's ~1.2M (width 128, the base regime)
EPISODES = {"arm": 40, "metaworld": 100}
METRICS = {
    "success": "a run's mean success over the regime's tasks (each task's success rate on its episodes)",
    "interval": "each row: the mean over its runs with a 95% t-interval across runs (fdp_lite.stats.run_interval)",
    "paired": "fdp - dp and fdp - fdp_uniform (and fdp - sdp, fdp - mode where they run), run by run on the "
              "same seed (its demonstrations and evaluation episodes), with a 95% t-interval of the differences "
              "(fdp_lite.stats.paired_difference)",
}
PAIRS = (("fdp", "dp"), ("fdp", "fdp_uniform"), ("fdp", "sdp"), ("fdp", "mode"))  # those a regime has rows of
MATCH_TOLERANCE = 0.1  # a parameter count FDP's width cannot reach within 10% is refused
FAST = dict(demos={10: 3, 25: 4, 5: 3}, episodes=2)


def check_regimes(suite, regimes=None):
    """The regime names to run (default every one of the suite's, in declared order); a ValueError
    naming the suite's regimes for one it does not have."""
    declared = REGIMES[suite.name]
    if regimes is None:
        return list(declared)
    unknown = [r for r in regimes if r not in declared]
    if unknown:
        raise ValueError(f"regimes: got {unknown}, expected regimes of the {suite.title} suite: {', '.join(declared)}")
    return list(regimes)


def split_regimes(text, declared):
    """The regime names in comma-separated `text`, where a name may hold commas itself ("no goal, 5
    demos"): at each place the longest run of pieces that is a `declared` name, else one piece (which
    `check_regimes` then refuses)."""
    pieces, names, i = [p.strip() for p in text.split(",")], [], 0
    while i < len(pieces):
        j = next(j for j in range(len(pieces), i, -1) if j == i + 1 or ", ".join(pieces[i:j]) in declared)
        names.append(", ".join(pieces[i:j]))
        i = j
    return names


def check_seeds(seeds):
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 2:
        raise ValueError(f"seeds: got {seeds!r}, expected an integer >= 2 (a run-level interval needs two runs "
                         f"or more)")
    return seeds


def kinds_of(regime):
    """{kind: its change} of a regime's rows: KINDS, and MOE_KINDS in MOE_REGIMES."""
    return {**KINDS, **(MOE_KINDS if regime in MOE_REGIMES else {})}


def width_for(suite, params, recipe):
    """FDP's component width that gives it `params` parameters on the suite's data under `recipe`
    (POLICY otherwise); a ValueError when no width reaches it within MATCH_TOLERANCE."""
    space = suite.policy_fields(recipe, suite.obs_dim)["action_space"]
    sizes = dict(obs_dim=suite.obs_dim, action_dim=suite.action_spaces[space])
    cfg = match_params("fdp", policy_config("fdp", sizes, suite, recipe), params, multiple=2)
    got = make_policy("fdp", cfg).num_params()
    if abs(got - params) > MATCH_TOLERANCE * params:
        raise ValueError(f"params: got {params}, expected a parameter count FDP reaches within "
                         f"{MATCH_TOLERANCE:.0%} (the nearest is {got} at width {cfg.width}, "
                         f"{POLICY['num_components']} components)")
    return cfg.width


def determined_tasks(suite):
    """The pretraining tasks that the suite's committed goal check (`reproduce <suite>-goal-check`,
    course budget) finds determined without the goal; a ValueError when there is no such table."""
    experiment = f"{suite.name}-goal-check"
    check = matching_table(REPO / RESULTS[experiment], experiment, "course")
    if "determined" not in check:
        raise ValueError(f"tasks: the regime takes the tasks {RESULTS[experiment]} finds determined, and it has "
                         f"none; run `python -m fdp_lite reproduce {experiment}` first")
    return [t for t in suite.task_names("pretrain") if t in check["determined"]]


def plan(suite, budget, regime):
    """(tasks, recipe, settings) of a regime's runs for kind "fdp" (`KINDS` adds each kind's own change)."""
    change = dict(REGIMES[suite.name][regime])
    fast = budget == "fast"
    tasks = change.pop("tasks", None)
    tasks = tuple(suite.task_names() if tasks == "all" else determined_tasks(suite) if tasks == "determined"
                  else [suite.check_task(t) for t in tasks] if tasks else suite.task_names("pretrain"))
    params = change.pop("params", None)
    if fast and "demos" in change:
        change["demos"] = FAST["demos"][change["demos"]]
    recipe_change, settings_change = split_change(change)
    recipe = suite.recipe.replace(**recipe_change)
    if params is not None:
        settings_change["width"] = width_for(suite, params, recipe)
    return tasks, recipe, suite.train_settings(budget, **settings_change)


def multitask_runs(path, experiment, budget, suite, tasks, recipe, settings, episodes):
    """{(kind, seed): entry} of the suite's multitask table that are the runs a regime with no change
    would make (same budget row, policy, recipe, tasks and evaluation episodes): the base regime's FDP
    and DP runs, kept, not trained again."""
    mt = matching_table(path, experiment, budget)
    same = (mt.get("budget_settings") == suite.budget[budget] and mt.get("policy_settings") == POLICY
            and mt.get("recipe") == recipe.to_dict() and mt.get("tasks") == list(tasks)
            and settings == suite.train_settings(budget) and suite.eval_episodes(budget) == episodes)
    return {(kind, e["seed"]): {**e, "settings": settings.to_dict(), "recipe": recipe.to_dict(),
                                "trained_on": list(tasks), "from": repo_relative(path)}
            for kind in ("fdp", "dp") for e in mt.get("policies", {}).get(kind, {}).get("per_seed", [])
            if demos_version(e) == suite.demos_version} if same else {}


def reproduce(budget="course", seeds=SEEDS, out=None, suite="arm", regimes=None, pretrained=None, jobs_at_once=2,
              progress=True, command=None, executor="local", address=None, overwrite=False):
    """`pretrained`: the suite's multitask table (default data/results/<suite>_multitask.json), whose
    FDP and DP runs the base regime keeps (`multitask_runs`)."""
    suite = get_suite(suite)
    names, seeds = check_regimes(suite, regimes), check_seeds(seeds)
    experiment = f"{suite.name}-regimes"
    table = ResultsTable(out, experiment, budget, overwrite)
    episodes = FAST["episodes"] if budget == "fast" else EPISODES[suite.name]
    data = table.header(
        experiment=f"{experiment}: FDP against DP and uniform-router FDP where the multitask comparison is off its "
                   "ceiling",
        command=command or f"python -m fdp_lite reproduce {experiment} --budget {budget} --seeds {seeds} --out "
                           f"{table.path}",
        budget_settings=suite.budget[budget], policy_settings=POLICY, recipe=suite.recipe.to_dict(),
        regimes_declared=REGIMES[suite.name], kinds=KINDS, moe_kinds=MOE_KINDS,
        moe_regimes=[r for r in MOE_REGIMES if r in REGIMES[suite.name]], metrics=METRICS,
        eval_seeds=f"env seeds {EVAL_SEED} + 1000 * seed .. + {episodes - 1} per task", seeds_requested=seeds,
        regimes={})
    old = table.old.get("regimes", {})
    jobs = {}
    multitask = Path(pretrained) if pretrained else REPO / f"data/results/{suite.name}_multitask.json"
    for regime in REGIMES[suite.name]:  # every declared regime: the ones not run now keep their entries
        if regime not in names and regime not in old:
            continue
        tasks, recipe, settings = plan(suite, budget, regime)
        reused = multitask_runs(multitask, f"{suite.name}-multitask", budget, suite, tasks, recipe, settings,
                                episodes) if not REGIMES[suite.name][regime] else {}
        r = data["regimes"][regime] = {"tasks": list(tasks), "recipe": recipe.to_dict(),
                                       "settings": settings.to_dict(), "rows": {}}
        for kind, own in kinds_of(regime).items():
            s = settings.replace(**own)
            row = r["rows"][kind] = {"per_seed": []}
            base = "fdp" if kind.startswith("fdp") else kind
            for seed in range(seeds):
                job = TrainJob(base, tasks, seed, budget, table.checkpoint(f"{slug(regime)}_{kind}_s{seed}.pt",
                                                                           keep=seed == 0),
                               recipe, s, EVAL_SEED + 1000 * seed, episodes)
                kept = [e for e in old.get(regime, {}).get("rows", {}).get(kind, {}).get("per_seed", [])
                        if e["seed"] == seed and e.get("settings") == s.to_dict()
                        and e.get("recipe") == recipe.to_dict() and e.get("trained_on") == list(tasks)
                        and demos_version(e) == suite.demos_version]
                if kept or (kind, seed) in reused:
                    row["per_seed"].append(kept[0] if kept else reused[(kind, seed)])
                elif regime in names:
                    jobs[(regime, kind, seed)] = job
    if progress:
        kept = sum(len(row["per_seed"]) for r in data["regimes"].values() for row in r["rows"].values())
        print(f"{experiment}: {len(jobs)} runs to go ({kept} kept from {table.path})", flush=True)

    def record(key, res):
        regime, kind, seed = key
        job = jobs[key]
        res.update(res.pop("eval"))
        res.update(settings=job.settings.to_dict(), recipe=job.recipe.to_dict(), trained_on=list(job.tasks))
        row = data["regimes"][regime]["rows"][kind]
        row["per_seed"] = sorted([e for e in row["per_seed"] if e["seed"] != seed] + [res], key=lambda e: e["seed"])

    return table.run(jobs, record, summarize, jobs_at_once, progress, executor, address)


def summarize(data):
    """Each row's interval across runs and pooled per-task rates; each regime's PAIRS, run by run."""
    for r in data["regimes"].values():
        for row in r["rows"].values():
            if row["per_seed"]:
                row["success"] = run_interval([e["mean_success"] for e in row["per_seed"]])
                row["tasks"] = pooled([e["tasks"] for e in row["per_seed"]])
                row["params"] = row["per_seed"][0]["params"]
                row["train_seconds_max"] = max(e["train_seconds"] for e in row["per_seed"])
        pairs = {f"{a} - {b}": paired_by_seed(r, a, b) for a, b in PAIRS if {a, b} <= set(r["rows"])}
        r["paired"] = {name: d for name, d in pairs.items() if d is not None}


def paired_by_seed(regime, a, b, value=lambda e: e["mean_success"]):
    """The paired difference a − b of `value` of a regime's runs (`paired_difference`) over the seeds
    both rows have; None when they share fewer than two."""
    ra, rb = ({e["seed"]: value(e) for e in regime["rows"].get(k, {}).get("per_seed", [])} for k in (a, b))
    both = sorted(set(ra) & set(rb))
    return paired_difference([ra[s] for s in both], [rb[s] for s in both]) if len(both) >= 2 else None


def task_gaps(data, a="fdp", b="dp"):
    """{regime: {task: paired difference a − b of the task's success rate}} of a regimes table, run by
    run on the same seeds, for each regime with two or more seeds of both rows: where a gap is."""
    gaps = {name: {t: paired_by_seed(r, a, b, lambda e, t=t: e["tasks"][t]["success_rate"]) for t in r["tasks"]}
            for name, r in data.get("regimes", {}).items()}
    return {name: g for name, g in gaps.items() if None not in g.values()}


def verdict(d):
    """A paired difference read out: "ahead" / "behind" when its interval excludes 0, else "tie"."""
    return "ahead" if d["low"] > 0 else "behind" if d["high"] < 0 else "tie"


# the regimes along each axis of the study's picture, and the number each puts on the axis
AXES = {"demos": ("demos", ("10 demos", "25 demos", "base")), "params": ("params", ("250k parameters",
                                                                                    "400k parameters", "base"))}


def axis_points(data, axis, kinds=tuple(KINDS)):
    """{kind: [{"x", "y", "y_interval", "regime"}]} of a regimes table along `axis` ("demos": the
    demonstrations per task; "params": each row's parameter count), for `plots.curves`: every
    regime of the axis that the table has runs of."""
    field, names = AXES[axis]
    out = {}
    for kind in kinds:
        for name in names:
            r = data.get("regimes", {}).get(name)
            row = r and r["rows"].get(kind)
            if row and row.get("success"):
                s = row["success"]
                x = r["settings"]["demos"] if field == "demos" else row["params"]
                out.setdefault(kind, []).append({"x": x, "y": s["mean"], "y_interval": (s["low"], s["high"]),
                                                 "regime": name})
    return out


ROW_NAMES = {"fdp": "FDP", "dp": "DP", "fdp_uniform": "FDP, router 1/K", "sdp": "SDP", "mode": "MoDE"}


def report_rows(data):
    """(rows, pairs) of a regimes table for `fdp_lite.report.table`: each row's mean success with
    its 95% interval across runs, each pair's paired difference and how it reads (`verdict`)."""
    rows, pairs = [], []
    for name, r in data.get("regimes", {}).items():
        for kind, row in r["rows"].items():
            if row.get("success"):
                s = row["success"]
                rows.append({"regime": name, "policy": ROW_NAMES[kind], "runs": s["runs"],
                             "mean success": f"{s['mean']:.1%}",
                             "95% across runs": f"[{s['low']:.1%}, {s['high']:.1%}]" if s["low"] is not None else "-",
                             "parameters": row["params"], "train s (max)": row["train_seconds_max"]})
        for pair, d in r.get("paired", {}).items():
            a, b = pair.split(" - ")
            pairs.append({"regime": name, "pair": f"{ROW_NAMES[a]} - {ROW_NAMES[b]}", "runs": d["runs"],
                          "paired difference": f"{d['mean']:+.1%} [{d['low']:+.1%}, {d['high']:+.1%}]",
                          "reads": verdict(d)})
    return rows, pairs


def lines(data):
    out = []
    for regime, r in data["regimes"].items():
        for kind, row in r["rows"].items():
            if row["per_seed"]:
                s = row["success"]
                ci = f"[{s['low']:.3f}, {s['high']:.3f}]" if s["low"] is not None else "(one run)"
                out.append(f"{regime:20s} {kind:12s} {s['mean']:.3f} {ci}  runs {s['runs']}  params {row['params']}")
        for name, d in r.get("paired", {}).items():
            out.append(f"{regime:20s} {name:12s} {d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]")
    return out
