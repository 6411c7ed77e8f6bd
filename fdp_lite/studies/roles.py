"""`reproduce arm-roles`: what each component of the arm multitask FDPs does, on the checkpoints of
`reproduce arm-multitask` (every seed it trained), evaluation only.

Declared before its first result, for each seed's FDP (K = 4):
- the masking matrix: success per task with one component switched off (the others' weights
  renormalised), on the same EPISODES evaluation episodes per task the multitask table scored the
  whole policy on, and the drop from the table's success (jobs.RolesJob);
- how much the router's top component says about the expert's phase (per task, and over every task)
  and about the task: mutual information, as a fraction of the phase's (the task's) entropy, along
  TRACES expert episodes per task (env seeds TRACE_SEED ..);
- whether the components play the same roles across seeds: for every pair of seeds, the components
  of one matched to the other's (the permutation with the most correlated profiles) by their usage
  profile (mean weight per task and phase) and by their masking drops, against chance (the mean over
  every permutation), fdp_lite.analysis.matched_similarity.
Across seeds: the mean with its 95% t-interval (`run_interval`); a component is NEEDED by a task
when switching it off costs that task at least NEEDED of its success.
"""
from itertools import combinations

import numpy as np

from ..analysis import matched_similarity
from ..envs import suite as get_suite
from ..paths import REPO, repo_relative
from ..pipeline import EVAL_SEED
from ..stats import run_interval
from .jobs import RolesJob, demos_version
from .table import ResultsTable, read_table, results_checkpoint

EPISODES, TRACES, TRACE_SEED, NEEDED = 40, 5, EVAL_SEED, 0.1
FAST = dict(episodes=2, traces=1)
MULTITASK = "data/results/arm_multitask.json"


def reproduce(budget="course", seeds=None, out=None, pretrained=None, jobs_at_once=2, progress=True, command=None,
              executor="local", address=None, overwrite=False):
    """`seeds`: the first that many FDP seeds of the multitask table `pretrained` (default: every one)."""
    suite = get_suite("arm")
    multitask = REPO / (pretrained or MULTITASK)
    mt = read_table(multitask, "--pretrained")
    if not mt:
        raise FileNotFoundError(f"--pretrained {multitask}: no such results table; make it with "
                                f"`python -m fdp_lite reproduce arm-multitask`")
    runs = {e["seed"]: e for e in mt["policies"]["fdp"]["per_seed"]}
    seeds = len(runs) if seeds is None else seeds
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 2 <= seeds <= len(runs):
        raise ValueError(f"seeds: got {seeds!r}, expected an integer from 2 (a spread across seeds) to {len(runs)} "
                         f"(the FDP seeds of {repo_relative(multitask)})")
    fast = budget == "fast"
    episodes, traces = (FAST["episodes"], FAST["traces"]) if fast else (EPISODES, TRACES)
    table = ResultsTable(out, "arm-roles", budget, overwrite)
    data = table.header(
        experiment="arm-roles: what each component of the arm multitask FDPs does",
        command=command or (f"python -m fdp_lite reproduce arm-roles --budget {budget} --seeds {seeds} --out "
                            f"{table.path}"),
        pretrained_results=repo_relative(multitask), tasks=mt["tasks"],
        settings={"episodes": episodes, "traces": traces, "trace_seed": TRACE_SEED, "needed": NEEDED},
        eval_seeds=f"env seeds {EVAL_SEED} + 1000 * seed .. + {episodes - 1} per task (the multitask table's)",
        seeds_requested=seeds, per_seed={})
    jobs = {}
    for seed in range(seeds):
        ckpt = results_checkpoint(multitask, "fdp", seed)
        kept = table.old.get("per_seed", {}).get(str(seed))
        if kept and kept["checkpoint"] == repo_relative(ckpt) and demos_version(kept) == suite.demos_version:
            data["per_seed"][str(seed)] = kept
        else:
            jobs[f"seed {seed}"] = RolesJob(ckpt, tuple(mt["tasks"]), EVAL_SEED + 1000 * seed, episodes, traces,
                                            TRACE_SEED)

    def record(key, res):
        seed = int(key.split()[1])
        whole = {t: v["success_rate"] for t, v in runs[seed]["tasks"].items()}
        res["whole"] = whole
        res["drop"] = {i: {t: round(whole[t] - rate, 4) for t, rate in off.items()}
                       for i, off in res["one_off"].items()}
        data["per_seed"][str(seed)] = res

    return table.run(jobs, record, summarize, jobs_at_once, progress, executor, address)


def summarize(data):
    done = [data["per_seed"][s] for s in sorted(data["per_seed"], key=int)]
    if len(done) < 2:
        return
    tasks = data["tasks"]
    drops = [np.array([[r["drop"][i][t] for t in tasks] for i in sorted(r["drop"], key=int)]) for r in done]
    data["largest_drop"] = {t: run_interval([d[:, j].max() for d in drops]) for j, t in enumerate(tasks)}
    data["components_needed"] = run_interval([int((d >= NEEDED).any(1).sum()) for d in drops])
    info = [r["information"] for r in done]
    data["information"] = {
        **{f"phase, {t}": run_interval([x["phase, per task"][t]["fraction"] for x in info]) for t in tasks},
        "phase, every task": run_interval([x["phase, every task"]["fraction"] for x in info]),
        "task": run_interval([x["task"]["fraction"] for x in info])}
    data["same_roles"] = {}
    for name, profiles in (("usage", [usage(r) for r in done]), ("masking drops", drops)):
        pairs = [matched_similarity(*_common(profiles[a], profiles[b])) for a, b in combinations(range(len(done)), 2)]
        data["same_roles"][name] = {"pairs": len(pairs), "matched": run_interval([p["matched"] for p in pairs]),
                                    "chance": float(np.mean([p["chance"] for p in pairs])),
                                    "matched_min": min(p["matched"] for p in pairs)}


def usage(entry):
    return dict(zip(entry["profile_keys"], np.asarray(entry["usage_profile"]).T))


def _common(a, b):
    """Two profiles on the same columns: (K, T) arrays as they are; usage dicts on their shared keys."""
    if isinstance(a, dict):
        keys = [k for k in a if k in b]
        return np.stack([a[k] for k in keys], 1), np.stack([b[k] for k in keys], 1)
    return a, b


def lines(data):
    out = [f"seed {s}: components needed (a task loses >= {NEEDED}) "
           f"{sum(any(v >= NEEDED for v in d.values()) for d in r['drop'].values())}, top component's information "
           f"on the phase {r['information']['phase, every task']['fraction']:.2f}"
           for s, r in data["per_seed"].items()]
    for name, r in data.get("same_roles", {}).items():
        m = r["matched"]
        spread = f" [{m['low']:.2f}, {m['high']:.2f}]" if m["low"] is not None else ""
        out.append(f"same roles across seeds ({name}): matched correlation {m['mean']:.2f}{spread} over "
                   f"{r['pairs']} pairs, chance {r['chance']:.2f}")
    return out
