"""The studies behind `python -m fdp_lite reproduce <experiment>`: one module per study, each a
`reproduce(...)` that builds its jobs (`jobs`: frozen dataclasses with `run()`), runs them
(`runner`: concurrent.futures on this machine, or Ray) and writes one resumable `ResultsTable`
(`table`), and a `lines(table)` that the command prints.

    from fdp_lite import studies
    table = studies.reproduce("arm-multitask", budget="fast", seeds=1, out="build/results/mt.json")

Importing this package is light (the modules load when an experiment runs), so the command line
lists the experiments without importing torch.
"""
import importlib
import inspect

# experiment -> (module, the suite it runs on)
EXPERIMENTS = {
    "arm-multitask": ("multitask", "arm"), "arm-recipe": ("recipe", "arm"), "arm-adaptation": ("adaptation", "arm"),
    "arm-adapt-tuning": ("adapt_tuning", "arm"), "arm-components": ("components", None), "arm-demos": ("demos", None),
    "arm-train-modes": ("train_modes", None), "metaworld-multitask": ("multitask", "metaworld"),
    "metaworld-recipe": ("recipe", "metaworld"), "metaworld-adaptation": ("adaptation", "metaworld"),
    "metaworld-adapt-tuning": ("adapt_tuning", "metaworld"),
    "arm-retention-tuning": ("retention_tuning", "arm"),
    "metaworld-retention-tuning": ("retention_tuning", "metaworld"),
    "arm-new-module-tuning": ("new_module_tuning", "arm"),
    "arm-regimes": ("regimes", "arm"), "metaworld-regimes": ("regimes", "metaworld"),
    "metaworld-goal-check": ("goal_check", "metaworld"), "arm-roles": ("roles", None),
    "arm-robustness": ("robustness", None), "arm-regime-components": ("regime_components", None),
    "arm-regime-roles": ("regime_roles", None),
}
# the committed table of each experiment (`reproduce`'s default --out)
RESULTS = {e: f"data/results/{e.replace('-', '_')}.json" for e in EXPERIMENTS}


def study(experiment):
    """The module of `experiment`, else a ValueError naming the experiments."""
    if experiment not in EXPERIMENTS:
        raise ValueError(f"experiment: got {experiment!r}, expected one of {', '.join(EXPERIMENTS)}")
    return importlib.import_module(f"{__name__}.{EXPERIMENTS[experiment][0]}")


def reproduce(experiment, **options):
    """Run `experiment` (its module's `reproduce` with `options`: budget, out, seeds, pretrained,
    jobs_at_once, progress, command, executor, address, as that study takes them); returns its table."""
    module, suite = study(experiment), EXPERIMENTS[experiment][1]
    if suite is not None:
        options["suite"] = suite
    params = inspect.signature(module.reproduce).parameters
    return module.reproduce(**{k: v for k, v in options.items() if k in params})


def results_checkpoint(results_file, kind, seed=0):
    """The checkpoint of (kind, seed) of a multitask results file (`table.results_checkpoint`)."""
    from .table import results_checkpoint

    return results_checkpoint(results_file, kind, seed)
