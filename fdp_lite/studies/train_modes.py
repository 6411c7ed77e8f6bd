"""`reproduce arm-train-modes`: which training mode the commands use.

FDP and the matched DP trained on the 4 pretraining arm tasks with the arm recipe at the budget's
steps, once in "fp32" (how every run trained before the modes existed) and once in the mode
`fdp_lite.train.auto_mode` picks on this machine for that many steps (with native bf16: the
compiled bf16 step). Per row: train seconds, validation MSE on the held-out demonstrations,
success on validation seeds (never the evaluation seeds). The auto mode is kept as the commands'
default only if it is faster and its validation success and MSE are within noise of fp32's.
Resumable: a row already in the table whose checkpoint matches is kept.
"""
from ..envs import suite as get_suite
from ..pipeline import VAL_SEED
from ..train import auto_mode, cpu_has_bf16
from .jobs import TrainJob
from .recipe import FAST
from .table import ResultsTable, slug

EPISODES = 20  # validation episodes per task, as the recipe study
KINDS = ("fdp", "dp")


def reproduce(budget="course", out=None, jobs_at_once=2, progress=True, command=None, executor="local",
              address=None, overwrite=False):
    suite = get_suite("arm")
    table = ResultsTable(out, "arm-train-modes", budget, overwrite)
    old = table.old.get("rows", {})
    episodes = EPISODES if budget != "fast" else 2
    settings = suite.train_settings(budget, **(FAST if budget == "fast" else {}))
    modes = list(dict.fromkeys(["fp32", auto_mode(settings.steps)]))
    data = table.header(
        experiment="arm-train-modes: is the auto training mode as good as fp32, and how much faster",
        command=command or f"python -m fdp_lite reproduce arm-train-modes --budget {budget} --out {table.path}",
        tasks=suite.task_names("pretrain"), modes=modes, steps=settings.steps,
        auto_mode={"mode": auto_mode(settings.steps), "cpu_has_bf16": cpu_has_bf16()},
        validation=f"{episodes} episodes per task on env seeds {VAL_SEED}.. (never the evaluation seeds); "
                   f"validation MSE on the held-out 10% of demonstrations", rows={})
    jobs = {}
    for kind in KINDS:
        for mode in modes:
            name = f"{kind} {mode}"
            job = TrainJob(kind, tuple(data["tasks"]), 0, budget, table.checkpoint(f"{slug(name)}.pt"), suite.recipe,
                           settings.replace(mode=mode), VAL_SEED, episodes)
            if name in old and job.done():
                data["rows"][name] = old[name]
            else:
                jobs[name] = job
    if progress:
        print(f"{len(data['rows'])} rows already done; {len(jobs)} to run: {', '.join(jobs) or 'none'}", flush=True)

    def record(name, res):
        res.update(res.pop("eval"))
        data["rows"][name] = {"policy": name.split()[0], "mode": name.split()[1], **res}

    return table.run(jobs, record, compare, jobs_at_once, progress, executor, address)


def compare(data):
    """Per policy: the auto mode's speed-up over fp32 and its differences in success and MSE."""
    rows, auto = data["rows"], data["auto_mode"]["mode"]
    data["comparison"] = {}
    for kind in KINDS:
        a, b = rows.get(f"{kind} fp32"), rows.get(f"{kind} {auto}")
        if a is None or b is None or a is b:
            continue
        data["comparison"][kind] = {
            "speedup": round(a["train_seconds"] / b["train_seconds"], 2),
            "success_fp32": a["mean_success"], f"success_{auto}": b["mean_success"],
            "val_mse_fp32": a["final_val_mse"], f"val_mse_{auto}": b["final_val_mse"]}


def lines(data):
    return [f"{name:20s} val success {r['mean_success']:.3f}  val mse {r['final_val_mse']}  "
            f"train {r['train_seconds']} s" for name, r in data["rows"].items()] + [f"comparison: {data['comparison']}"]
