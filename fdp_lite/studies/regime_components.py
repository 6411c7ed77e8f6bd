"""`reproduce arm-regime-components`: FDP with K = 2..7 components in the regime where FDP and DP
separate, every K at the parameter count of that regime's K = 4 policy (its width chosen to match),
SEEDS training runs each.

Declared here before its first result:

- The regime: `separating(regimes table)`, the arm regime whose paired FDP − DP interval excludes 0
  with the largest |mean| (a ValueError when none does); `--regimes NAME` names one instead.
- Every run is that regime's run (`regimes.plan`) with K components, scored as its regime study
  scores it: the same evaluation episodes per seed, so K = 4 is the regimes table's FDP row (seeds
  0 .. SEEDS − 1), kept, not trained again.
- Metrics: each K's mean success over its runs with a 95% t-interval across runs, and K − (K = 4)
  paired by seed (`fdp_lite.stats`).
Resumable: an entry already in the table with this job's settings is kept; seed 0's checkpoints are
committed beside the table.
"""
from pathlib import Path

from ..envs import suite as get_suite
from ..paths import REPO, build_dir, repo_relative
from ..pipeline import EVAL_SEED, POLICY, policy_config
from ..policies import make_policy, match_params
from ..stats import paired_difference, run_interval
from . import RESULTS
from . import regimes as study
from .jobs import TrainJob, demos_version
from .table import ResultsTable, matching_table, slug

COMPONENTS = (2, 3, 4, 5, 6, 7)
SEEDS = 3
REGIMES_TABLE = RESULTS["arm-regimes"]  # at the course budget; the other budgets' is under build/results/


def separating(table):
    """The regime of a regimes table whose paired FDP − DP interval excludes 0 with the largest
    |mean|; a ValueError when none does."""
    apart = {name: r["paired"]["fdp - dp"] for name, r in table.get("regimes", {}).items()
             if "fdp - dp" in r.get("paired", {})
             and (r["paired"]["fdp - dp"]["low"] > 0 or r["paired"]["fdp - dp"]["high"] < 0)}
    if not apart:
        raise ValueError("regime: no regime of the regimes table has a paired FDP - DP interval that excludes 0; "
                         "run `python -m fdp_lite reproduce arm-regimes` first, or name one with --regimes")
    return max(apart, key=lambda name: abs(apart[name]["mean"]))


def chosen_regime(suite, budget, regimes=None, pretrained=None):
    """(the regimes table's path, the table, the one regime a study of it runs in): `regimes` names
    it ([one name]), else `separating`. The table: `pretrained`, default data/results/arm_regimes.json
    at the course budget, build/results/arm_regimes.json otherwise."""
    path = Path(pretrained) if pretrained else (REPO / REGIMES_TABLE if budget == "course"
                                                else build_dir("results") / Path(REGIMES_TABLE).name)
    rt = matching_table(path, "arm-regimes", budget)
    if regimes is not None and len(regimes) != 1:
        raise ValueError(f"regimes: got {regimes}, expected one regime name")
    return path, rt, study.check_regimes(suite, regimes)[0] if regimes else separating(rt)


def reproduce(budget="course", seeds=SEEDS, out=None, regimes=None, pretrained=None, jobs_at_once=2, progress=True,
              command=None, executor="local", address=None, overwrite=False):
    """`regimes`: [one regime name] (default: `separating` of the regimes table `pretrained`, default
    data/results/arm_regimes.json at the course budget, build/results/arm_regimes.json otherwise)."""
    suite = get_suite("arm")
    seeds = study.check_seeds(seeds)
    path, rt, regime = chosen_regime(suite, budget, regimes, pretrained)
    tasks, recipe, settings = study.plan(suite, budget, regime)
    space = suite.policy_fields(recipe, suite.obs_dim)["action_space"]
    sizes = dict(obs_dim=suite.obs_dim, action_dim=suite.action_spaces[space])
    target = make_policy("fdp", policy_config("fdp", sizes, suite, recipe, settings.width))
    table = ResultsTable(out, "arm-regime-components", budget, overwrite)
    episodes = study.FAST["episodes"] if budget == "fast" else study.EPISODES["arm"]
    data = table.header(
        experiment="arm-regime-components: FDP with K = 2..7 components at matched parameters in the regime where "
                   "FDP and DP separate",
        command=command or f"python -m fdp_lite reproduce arm-regime-components --budget {budget} --out {table.path}",
        regime=regime, regimes_results=repo_relative(path), tasks=list(tasks), recipe=recipe.to_dict(),
        settings=settings.to_dict(), target_params=target.num_params(), seeds_requested=seeds, rows={})
    four_runs = {e["seed"]: {**e, "from": repo_relative(path)}
                 for e in rt.get("regimes", {}).get(regime, {}).get("rows", {}).get("fdp", {}).get("per_seed", [])
                 if e.get("settings") == settings.to_dict() and demos_version(e) == suite.demos_version}
    jobs = {}
    for k in COMPONENTS:
        name = f"K={k}"
        cfg = policy_config("fdp", sizes, suite, recipe, settings.width, k)
        s = settings if k == POLICY["num_components"] else settings.replace(
            components=k, width=match_params("fdp", cfg, target, multiple=2).width)
        row = data["rows"][name] = {"components": k, "per_seed": []}
        for seed in range(seeds):
            kept = [e for e in table.old.get("rows", {}).get(name, {}).get("per_seed", [])
                    if e["seed"] == seed and e.get("settings") == s.to_dict()
                    and demos_version(e) == suite.demos_version]
            if k == POLICY["num_components"] and seed in four_runs:
                row["per_seed"].append(four_runs[seed])
            elif kept:
                row["per_seed"].append(kept[0])
            else:
                ckpt = table.checkpoint(f"{slug(regime)}_k{k}_s{seed}.pt", keep=seed == 0)
                jobs[(name, seed)] = TrainJob("fdp", tasks, seed, budget, ckpt, recipe, s,
                                              EVAL_SEED + 1000 * seed, episodes)
    if progress:
        print(f"arm-regime-components ({regime}): {len(jobs)} runs to go", flush=True)

    def record(key, res):
        name, seed = key
        res.update(res.pop("eval"))
        res.update(settings=jobs[key].settings.to_dict())
        row = data["rows"][name]
        row["per_seed"] = sorted([e for e in row["per_seed"] if e["seed"] != seed] + [res], key=lambda e: e["seed"])

    return table.run(jobs, record, summarize, jobs_at_once, progress, executor, address)


def summarize(data):
    """Each K's interval across runs; K − (K = 4), run by run on the seeds both have."""
    four = {e["seed"]: e["mean_success"] for e in data["rows"].get(f"K={POLICY['num_components']}", {}).get(
        "per_seed", [])}
    for name, row in data["rows"].items():
        runs = row["per_seed"]
        if not runs:
            continue
        row["success"] = run_interval([e["mean_success"] for e in runs])
        row["params"], row["width"] = runs[0]["params"], runs[0]["width"]
        row["train_seconds_max"] = max(e["train_seconds"] for e in runs)
        both = sorted(set(four) & {e["seed"] for e in runs})
        if row["components"] != POLICY["num_components"] and len(both) >= 2:
            mine = {e["seed"]: e["mean_success"] for e in runs}
            row["minus_k4"] = paired_difference([mine[s] for s in both], [four[s] for s in both])


def excess(row, data):
    """How far a row's parameter count is from the K = 4 count it is matched to, as a fraction; a row
    beyond study.MATCH_TOLERANCE is not matched (K components at the narrowest width, 8, may hold
    more: each brings its own timestep embedding)."""
    return row["params"] / data["target_params"] - 1


def lines(data):
    out = [f"regime: {data['regime']} (FDP's parameter count there: {data['target_params']})"]
    for name, row in data["rows"].items():
        if "success" in row:
            s, d, e = row["success"], row.get("minus_k4"), excess(row, data)
            ci = f"[{s['low']:.3f}, {s['high']:.3f}]" if s["low"] is not None else "(one run)"
            out.append(f"{name:6s} width {row['width']:>4d} params {row['params']:>8d}  {s['mean']:.3f} {ci}"
                       + (f"  minus K=4 {d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]" if d else "")
                       + (f"  NOT MATCHED ({e:+.0%} parameters)" if abs(e) > study.MATCH_TOLERANCE else ""))
    return out
