"""`python -m fdp_lite bench --adapt SUITE`: the training seconds of one adaptation run per setting, to
check the course's bound of 2 minutes of training per adaptation run on one core."""
import torch

from ..envs import suite as get_suite
from ..paths import REPO, build_dir
from ..pipeline import OLD_DEMOS, adapt_policy
from .table import results_checkpoint


def adapt_training(suite_name="arm", budget="course", demos=None, rows=None, old_demos=None, progress=False):
    """Seconds of training of one adaptation run per row "<kind>/<strategy>" (default: every setting of
    the suite's own at `budget`, `Suite.adapt_own`, FDP's gated module with every component copied, and
    the longest of the rest: SDP's and MoDE's `full_distill` at the shared row), each run alone in this
    process, one after another, from the seed-0 checkpoint of the suite's committed multitask table,
    with `demos` per new task (default the most the adaptation study uses). Run it on one torch thread
    for the figure of one core."""
    s = get_suite(suite_name)
    demos = demos or max(s.adaptation[budget]["demos"])
    own = (s.adapt_own or {}).get(budget, {})
    # the longest runs without a setting of their own: SDP's and MoDE's full fine-tuning with distillation
    longest = [f"{kind}/full_distill" for kind in ("sdp", "mode") if f"{kind}/full_distill" not in own]
    rows = list(rows or [*own, "fdp/new_module_gated_all", *longest])
    out = {"suite": s.name, "budget": budget, "demos_per_task": demos, "threads": torch.get_num_threads(), "rows": {}}
    for name in rows:
        kind, strategy = name.split("/")
        copy = "all" if strategy == "new_module_gated_all" else "most_used"
        strategy = "new_module_gated" if copy == "all" else strategy
        settings = s.adapt_settings(budget, demos, kind, strategy)
        ckpt = results_checkpoint(REPO / f"data/results/{s.name}_multitask.json", kind, 0)
        path = build_dir("bench") / f"{s.name}_{name.replace('/', '_')}.pt"  # one file per row
        log = adapt_policy(ckpt, strategy, budget=budget, progress=progress, settings=settings, copy=copy,
                           old_demos=old_demos or OLD_DEMOS, out=path)
        out["rows"][name] = {"steps": log["steps"], "lr": log["lr"], "train_seconds": log["train_seconds"]}
    out["max_train_seconds"] = max(r["train_seconds"] for r in out["rows"].values())
    return out
