"""Which training mode the arm commands use: `reproduce arm-train-modes`.

FDP and the matched DP trained on the 4 pretraining arm tasks with the arm recipe at the budget's
steps, once in "fp32" (how every run trained before the modes existed) and once in the mode
`fdp_lite.train.auto_mode` picks on this machine for that many steps (with native bf16: the
compiled bf16 step). Per row: train seconds, validation MSE on the held-out demonstrations,
success on validation seeds (never the evaluation seeds). The auto mode is kept as the commands'
default only if it is faster and its validation success and MSE are within noise of fp32's.
Resumable: a row already in the table whose checkpoint matches is kept.
"""
from pathlib import Path

from .budget import ARM_BUDGET
from .budget import check as check_budget
from .envs import task_names
from .experiments import VAL_SEED, _checkpoint_matches, load_table, machine_info, run_jobs, slug
from .paths import build_dir, write_json_atomic
from .train import auto_mode, cpu_has_bf16

EPISODES = 20  # validation episodes per task, as the recipe study


def reproduce_arm_train_modes(budget="course", out=None, jobs_at_once=2, progress=True, command=None):
    budget = check_budget(budget)
    tasks = task_names("pretrain")
    out = Path(out) if out else build_dir("results") / "arm_train_modes.json"
    ckpt_dir = build_dir("checkpoints", "arm_train_modes")  # the study's models stay local: only its table is committed
    episodes = EPISODES if budget != "fast" else 2
    scale = {} if budget != "fast" else dict(demos=3, steps=20)
    steps = scale.get("steps", ARM_BUDGET[budget]["steps"])
    modes = list(dict.fromkeys(["fp32", auto_mode(steps)]))
    table = load_table(out, "arm-train-modes", budget) or {}
    old = table.get("rows", {})
    table.update({"experiment_id": "arm-train-modes",
                  "experiment": "arm-train-modes: is the auto training mode as good as fp32, and how much faster",
                  "command": command or f"python -m fdp_lite reproduce arm-train-modes --budget {budget} --out {out}",
                  "budget": budget, "tasks": tasks, "modes": modes, "steps": steps,
                  "auto_mode": {"mode": auto_mode(steps), "cpu_has_bf16": cpu_has_bf16()},
                  "validation": f"{episodes} episodes per task on env seeds {VAL_SEED}.. (never the evaluation "
                                f"seeds); validation MSE on the held-out 10% of demonstrations",
                  "machine": machine_info(), "rows": {}})
    table["wall_seconds_before"] = table.get("wall_seconds", 0.0)
    jobs = {}
    for kind in ("fdp", "dp"):
        for mode in modes:
            name, recipe = f"{kind} {mode}", {**scale, "train_mode": mode}
            ckpt = ckpt_dir / f"{slug(name)}.pt"
            if name in old and _checkpoint_matches(ckpt, kind, 0, recipe, budget, tasks):
                table["rows"][name] = old[name]
                continue
            jobs[name] = (kind, 0, budget, ckpt, recipe, tasks, VAL_SEED, episodes, {"eval": None})
    if progress:
        print(f"{len(table['rows'])} rows already done; {len(jobs)} to run: {', '.join(jobs) or 'none'}", flush=True)

    def on_result(name, res):
        res.update(res.pop("eval"))
        table["rows"][name] = {"policy": name.split()[0], "mode": name.split()[1], **res}
        _compare(table)

    run_jobs(jobs, table, out, str, on_result, jobs_at_once, progress)
    table.pop("wall_seconds_before", None)
    _compare(table)
    write_json_atomic(out, table)
    return table


def _compare(table):
    """Per policy: the auto mode's speed-up over fp32 and its differences in success and MSE."""
    rows, auto = table["rows"], table["auto_mode"]["mode"]
    table["comparison"] = {}
    for kind in ("fdp", "dp"):
        a, b = rows.get(f"{kind} fp32"), rows.get(f"{kind} {auto}")
        if a is None or b is None or a is b:
            continue
        table["comparison"][kind] = {
            "speedup": round(a["train_seconds"] / b["train_seconds"], 2),
            "success_fp32": a["mean_success"], f"success_{auto}": b["mean_success"],
            "val_mse_fp32": a["final_val_mse"], f"val_mse_{auto}": b["final_val_mse"]}
