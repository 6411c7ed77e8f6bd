"""`reproduce arm-regime-roles`: `reproduce arm-roles`'s analysis (the masking matrix, the router's
top component against the expert's phase, the same roles across seeds) on the FDPs of the regime
where FDP and DP separate, instead of the base regime's.

Declared here before its first result:

- The regime: `regime_components.separating(regimes table)` (the paired FDP − DP interval excludes
  0, largest |mean|), or the one `--regimes NAME` names; its FDP runs, every seed the regimes table
  has (or the first `--seeds`).
- Each seed's checkpoint is the regimes table's. Where it is not on this machine (the regimes study
  commits seed 0's only), that run is trained again, with the same settings, seed and demonstrations,
  and scored again on the same evaluation episodes: the masking drops are taken from the score of the
  checkpoint that is masked, and `retrained` records whether it matches the table's run.
- The metrics, episodes and traces are `roles`'s (`roles.summarize`).
"""
from dataclasses import dataclass, replace

from ..envs import suite as get_suite
from ..paths import REPO, repo_relative
from ..pipeline import EVAL_SEED
from . import regimes as study
from .jobs import RolesJob, TrainJob
from .regime_components import chosen_regime
from .roles import EPISODES, FAST, NEEDED, TRACE_SEED, TRACES, lines, summarize  # noqa: F401 (lines: the CLI's)
from .table import ResultsTable, slug


@dataclass(frozen=True)
class RetrainRolesJob:
    """`train` (a regimes-table run whose checkpoint is not here) again, then `roles` on its checkpoint."""
    train: TrainJob
    roles: RolesJob

    def demos(self):
        return self.train.demos()

    def run(self):
        trained = self.train.run()
        return {**self.roles.run(), "retrained": {k: trained[k] for k in ("train_seconds", "params", "checkpoint")},
                "whole_eval": trained["eval"]}


def reproduce(budget="course", seeds=None, out=None, regimes=None, pretrained=None, jobs_at_once=2, progress=True,
              command=None, executor="local", address=None, overwrite=False):
    """`regimes`: [one regime name] (default: the separating regime of the regimes table `pretrained`,
    default data/results/arm_regimes.json at the course budget, build/results/arm_regimes.json otherwise)."""
    suite = get_suite("arm")
    path, rt, regime = chosen_regime(suite, budget, regimes, pretrained)
    tasks, recipe, settings = study.plan(suite, budget, regime)
    runs = {e["seed"]: e for e in rt.get("regimes", {}).get(regime, {}).get("rows", {}).get("fdp", {}).get(
        "per_seed", []) if e.get("settings") == settings.to_dict()}
    seeds = len(runs) if seeds is None else seeds
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 2 <= seeds <= len(runs) or set(
            range(seeds)) - set(runs):
        raise ValueError(f"seeds: got {seeds!r}, expected an integer from 2 (a spread across seeds) to {len(runs)} "
                         f"(the FDP seeds 0.. of regime {regime!r} in {repo_relative(path)})")
    fast = budget == "fast"
    episodes, traces = (FAST["episodes"], FAST["traces"]) if fast else (EPISODES, TRACES)
    eval_episodes = study.FAST["episodes"] if fast else study.EPISODES["arm"]
    table = ResultsTable(out, "arm-regime-roles", budget, overwrite)
    data = table.header(
        experiment=f"arm-regime-roles: what each component of the FDPs of regime {regime!r} does",
        command=command or (f"python -m fdp_lite reproduce arm-regime-roles --budget {budget} --seeds {seeds} --out "
                            f"{table.path}"),
        regime=regime, regimes_results=repo_relative(path), tasks=list(tasks),
        settings={"episodes": episodes, "traces": traces, "trace_seed": TRACE_SEED, "needed": NEEDED},
        eval_seeds=f"env seeds {EVAL_SEED} + 1000 * seed .. + {episodes - 1} per task (the regimes table's)",
        seeds_requested=seeds, per_seed={})
    jobs = {}
    for seed in range(seeds):
        entry, kept = runs[seed], table.old.get("per_seed", {}).get(str(seed))
        train = TrainJob("fdp", tasks, seed, budget, REPO / entry["checkpoint"], recipe, settings,
                         EVAL_SEED + 1000 * seed, eval_episodes)
        here = train.done()
        ckpt = train.checkpoint if here else table.checkpoint(f"{slug(regime)}_fdp_s{seed}.pt")
        if kept and kept.get("regime") == regime and kept["source_checkpoint"] == entry["checkpoint"]:
            data["per_seed"][str(seed)] = kept
            continue
        roles = RolesJob(ckpt, tuple(tasks), EVAL_SEED + 1000 * seed, episodes, traces, TRACE_SEED)
        jobs[f"seed {seed}"] = roles if here else RetrainRolesJob(replace(train, checkpoint=ckpt), roles)
    if progress:
        print(f"arm-regime-roles ({regime}): {len(jobs)} seeds to go", flush=True)

    def record(key, res):
        seed = int(key.split()[1])
        entry = runs[seed]
        table_whole = {t: v["success_rate"] for t, v in entry["tasks"].items()}
        whole = {t: v["success_rate"] for t, v in res.pop("whole_eval")["tasks"].items()} if "retrained" in res \
            else table_whole
        if "retrained" in res:
            res["retrained"]["same_as_regimes_table"] = whole == table_whole
            res["regimes_table_whole"] = table_whole
        res.update(regime=regime, source_checkpoint=entry["checkpoint"], whole=whole)
        res["drop"] = {i: {t: round(whole[t] - rate, 4) for t, rate in off.items()}
                       for i, off in res["one_off"].items()}
        data["per_seed"][str(seed)] = res

    return table.run(jobs, record, summarize, jobs_at_once, progress, executor, address)
