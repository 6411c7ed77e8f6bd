"""`reproduce arm-robustness`: the committed arm multitask checkpoints (every kind, every seed of
`reproduce arm-multitask`) under perturbations they were not trained for; evaluation only.

Declared before its first result: CONDITIONS, observation noise of σ = 0.01 and 0.03 on each number
the policy sees (in its own units: m, rad, flags; fdp_lite.evaluate.NoisyAgent) and objects and
targets starting outside the demonstrations' spawn box, up to MARGIN beyond its edges
(ArmEnv.spawn_margin); EPISODES per task on each seed's evaluation seeds, the ones the multitask
table scored the clean policy on, so each perturbed run is paired with its clean one; and the
scripted expert on the shifted starts, to show the tasks stay solvable there. Across seeds: the mean
with its 95% t-interval (`run_interval`), the drop from clean per policy and the paired differences
FDP − each other policy, per condition (`paired_difference`).
"""

from ..paths import REPO, repo_relative
from ..pipeline import EVAL_SEED
from ..stats import paired_difference, run_interval
from .jobs import RobustJob
from .table import ResultsTable, read_table, results_checkpoint

MARGIN = 0.04
CONDITIONS = {"noise 0.01": {"noise": 0.01}, "noise 0.03": {"noise": 0.03},
              f"objects outside by {MARGIN * 100:g} cm": {"margin": MARGIN}}
KINDS = ("dp", "sdp", "mode", "fdp")
EPISODES, FAST_EPISODES = 40, 2
MULTITASK = "data/results/arm_multitask.json"


def reproduce(budget="course", seeds=None, out=None, pretrained=None, jobs_at_once=2, progress=True, command=None,
              executor="local", address=None, overwrite=False):
    """`seeds`: the first that many seeds of the multitask table `pretrained` (default: every one)."""
    multitask = REPO / (pretrained or MULTITASK)
    mt = read_table(multitask, "--pretrained")
    if not mt:
        raise FileNotFoundError(f"--pretrained {multitask}: no such results table; make it with "
                                f"`python -m fdp_lite reproduce arm-multitask`")
    clean = {kind: {e["seed"]: e for e in mt["policies"][kind]["per_seed"]} for kind in KINDS}
    most = min(len(runs) for runs in clean.values())
    seeds = most if seeds is None else seeds
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 2 <= seeds <= most:
        raise ValueError(f"seeds: got {seeds!r}, expected an integer from 2 (a spread across seeds) to {most} "
                         f"(the seeds every policy of {repo_relative(multitask)} has)")
    episodes = FAST_EPISODES if budget == "fast" else EPISODES
    table = ResultsTable(out, "arm-robustness", budget, overwrite)
    data = table.header(
        experiment="arm-robustness: the multitask checkpoints under observation noise and objects outside the "
                   "spawn box",
        command=command or (f"python -m fdp_lite reproduce arm-robustness --budget {budget} --seeds {seeds} --out "
                            f"{table.path}"),
        pretrained_results=repo_relative(multitask), tasks=mt["tasks"], settings={"episodes": episodes},
        conditions_declared=CONDITIONS, eval_seeds=f"env seeds {EVAL_SEED} + 1000 * seed .. + {episodes - 1} per "
                                                   f"task (the multitask table's)",
        seeds_requested=seeds, conditions={})
    jobs = {}
    for name, change in CONDITIONS.items():
        c = data["conditions"][name] = {"change": change, "rows": {}}
        for kind in KINDS + (("expert",) if "margin" in change else ()):
            row = c["rows"][kind] = {"per_seed": []}
            for seed in range(seeds):
                ckpt = results_checkpoint(multitask, kind, seed) if kind != "expert" else None
                kept = [e for e in table.old.get("conditions", {}).get(name, {}).get("rows", {}).get(kind, {}).get(
                    "per_seed", []) if e["seed"] == seed and e["checkpoint"] == (ckpt and repo_relative(ckpt))]
                if kept:
                    row["per_seed"].append(kept[0])
                else:
                    jobs[(name, kind, f"seed {seed}")] = RobustJob(ckpt, tuple(mt["tasks"]), EVAL_SEED + 1000 * seed,
                                                                  episodes, **change)

    def record(key, res):
        name, kind, seed = key
        row = data["conditions"][name]["rows"][kind]
        row["per_seed"] = sorted(row["per_seed"] + [{"seed": int(seed.split()[1]), **res}], key=lambda e: e["seed"])

    def summarize(data):
        for c in data["conditions"].values():
            for kind, row in c["rows"].items():
                runs = row["per_seed"]
                if len(runs) < 2:
                    continue
                row["mean_success"] = run_interval([e["mean_success"] for e in runs])
                if kind != "expert":
                    row["drop_from_clean"] = paired_difference([clean[kind][e["seed"]]["mean_success"] for e in runs],
                                                               [e["mean_success"] for e in runs])
            c["paired"] = {f"fdp - {kind}": _paired(c["rows"], "fdp", kind) for kind in KINDS if kind != "fdp"}

    return table.run(jobs, record, summarize, jobs_at_once, progress, executor, address)


def _paired(rows, a, b):
    """FDP − another policy on the seeds both have run (None until two have)."""
    x = {e["seed"]: e["mean_success"] for e in rows[a]["per_seed"]}
    y = {e["seed"]: e["mean_success"] for e in rows[b]["per_seed"]}
    both = sorted(set(x) & set(y))
    return paired_difference([x[s] for s in both], [y[s] for s in both]) if len(both) >= 2 else None


def lines(data):
    out = []
    for name, c in data["conditions"].items():
        for kind, row in c["rows"].items():
            if "mean_success" in row:
                m = row["mean_success"]
                drop = row.get("drop_from_clean")
                out.append(f"{name:26s} {kind:6s} {m['mean']:.3f} [{m['low']:.3f}, {m['high']:.3f}]"
                           + (f"  drop {drop['mean']:+.3f} [{drop['low']:+.3f}, {drop['high']:+.3f}]" if drop else ""))
        for pair, d in c.get("paired", {}).items():
            if d:
                out.append(f"{name:26s} {pair}: {d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]")
    return out
