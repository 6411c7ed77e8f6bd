"""The studies (fdp_lite.studies) at the fast budget: every table complete, resumed without losing or
redoing work, its checkpoints where the table says, and the same results on the local and the Ray
executor."""
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from fdp_lite import studies
from fdp_lite.__main__ import main
from fdp_lite.envs import suite
from fdp_lite.studies import adapt_tuning, adaptation, components, multitask, recipe, runner
from fdp_lite.studies.table import ResultsTable

TIMINGS = {"train_seconds", "eval_seconds", "checkpoint", "train_seconds_mean", "train_seconds_max"}
TWO_TASKS = {"reach": "pretrain", "stack": "pretrain"}  # the arm suite's cheapest pretraining tasks


def two_arm_tasks(monkeypatch, *modules):
    """The arm suite cut to two pretraining tasks for these studies: the same code, half the episodes."""
    small = dataclasses.replace(suite("arm"), tasks=TWO_TASKS)
    for module in modules:
        monkeypatch.setattr(module, "get_suite", lambda name: small if name == "arm" else suite(name))


def test_multitask_resumes_after_being_killed(tmp_path, capsys, monkeypatch):
    """A run killed after its first (policy, seed) pair loses nothing: the rerun skips that pair
    (and says so), keeps its numbers, and runs the rest; a corrupted checkpoint is not trusted."""
    out = tmp_path / "results" / "table.json"
    env = {**os.environ, "FDP_BUILD_DIR": str(tmp_path / "build")}
    code = ("import dataclasses; from fdp_lite.envs import suite; from fdp_lite.studies import multitask as m; "
            f"m.get_suite = lambda name: dataclasses.replace(suite(name), tasks={TWO_TASKS!r}); "
            f"m.reproduce('fast', 1, {str(out)!r}, policies=('dp', 'fdp'), jobs_at_once=1, progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True)
    first = None
    try:
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None:
            if out.exists():
                rows = [r for p in json.loads(out.read_text())["policies"].values() for r in p["per_seed"]]
                if rows:
                    first = rows[0]
                    break
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert first is not None, "the run wrote no (policy, seed) pair before the deadline"
    table = json.loads(out.read_text())   # the file is whole (written atomically) after the kill
    assert sum(len(p["per_seed"]) for p in table["policies"].values()) < 2

    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    two_arm_tasks(monkeypatch, multitask)
    done = multitask.reproduce("fast", 1, out, policies=("dp", "fdp"), jobs_at_once=1)
    printed = capsys.readouterr().out
    kind = [k for k, p in table["policies"].items() if p["per_seed"]][0]
    assert f"{kind} seed {first['seed']}" in printed.splitlines()[0] and "skipping" in printed
    again = [r for r in done["policies"][kind]["per_seed"] if r["seed"] == first["seed"]][0]
    assert again == first                                  # kept, not retrained
    assert done["seeds_run"] == [0] and all(len(p["per_seed"]) == 1 for p in done["policies"].values())
    assert done["wall_seconds"] > table["wall_seconds"]    # the killed run's seconds are kept in the total
    other = "fdp" if kind == "dp" else "dp"
    ckpt = tmp_path / "checkpoints" / "arm_multitask" / f"{other}_s0.pt"  # a table in results/: its checkpoints
    ckpt.write_bytes(ckpt.read_bytes()[:100])
    multitask.reproduce("fast", 1, out, policies=("dp", "fdp"), jobs_at_once=1)
    assert f"skipping 1 (policy, seed) pairs already done: {kind} seed 0; 1 to run" in capsys.readouterr().out
    assert studies.results_checkpoint(out, other, 0) == ckpt


def test_metaworld_multitask_writes_per_task_intervals(tmp_path, monkeypatch):
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    two = {"window-close": "pretrain", "drawer-open": "pretrain"}  # two of the six tasks: the same code
    monkeypatch.setattr(multitask, "get_suite", lambda name: dataclasses.replace(suite(name), tasks=two))
    out = tmp_path / "results" / "metaworld_multitask.json"
    table = multitask.reproduce("fast", 1, out, suite="metaworld", policies=("fdp",), progress=False)
    saved = json.loads(out.read_text())
    assert saved["experiment_id"] == "metaworld-multitask" and saved["tasks"] == list(two)
    row = table["policies"]["fdp"]
    assert set(row["tasks"]) == set(two) and all(len(v["ci95_pooled"]) == 2 for v in row["tasks"].values())
    home = tmp_path / "checkpoints" / "metaworld_multitask" / "fdp_s0.pt"
    assert home.exists() and studies.results_checkpoint(out, "fdp", 0) == home


def test_recipe_study_resumes_with_its_eval_only_rows(tmp_path, capsys, monkeypatch):
    """A rerun skips a row already done and keeps the rows scored from its model; the study's
    models stay out of the table's folder when the table is in a results/ folder."""
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    two_arm_tasks(monkeypatch, recipe)
    monkeypatch.setitem(recipe.STUDIES, "arm", {**recipe.ARM, "rows": {"base": {}},
                                                "eval_only": {"DDIM-2 sampler": dict(num_inference_steps=2)}})
    out = tmp_path / "results" / "recipe.json"
    first = recipe.reproduce("fast", out, jobs_at_once=1, progress=False)
    assert set(first["rows"]) == {"base", "DDIM-2 sampler"} and first["ranking"][0] in first["rows"]
    assert first["rows"]["DDIM-2 sampler"]["eval_only_of"] == "base" and "50000" in first["validation"]
    assert (tmp_path / "build" / "checkpoints" / "arm_recipe" / "base.pt").exists()
    again = recipe.reproduce("fast", out, jobs_at_once=1)
    assert "skipping 1 rows already done: base; 0 to run" in capsys.readouterr().out
    assert again["rows"] == first["rows"]


def test_arm_adaptation_table_is_complete_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(adaptation, "KINDS", {"full": ("dp",), "new_module": ("fdp",)})
    out = tmp_path / "adapt.json"
    table = adaptation.reproduce("fast", seeds=1, out=out, jobs_at_once=1)  # from the committed multitask checkpoints
    assert set(table["rows"]) == {"dp/full/3", "fdp/new_module/3"} and set(table["pretrained"]) == {"dp"}
    full, new = table["rows"]["dp/full/3"], table["rows"]["fdp/new_module/3"]
    assert new["trainable_params"] < new["params"] and full["trainable_params"] == full["params"]
    for r in (full, new, table["pretrained"]["dp"]):
        assert set(r["new_tasks"]) == {"cube-blue", "place-high"} and len(r["old_tasks"]) == 4
        assert all(v["episodes"] == 2 and 0 <= v["ci95_pooled"][0] <= v["success_rate"] <= v["ci95_pooled"][1]
                   for v in [*r["new_tasks"].values(), *r["old_tasks"].values()])
    assert json.loads(out.read_text())["rows"] == table["rows"]
    capsys.readouterr()
    again = adaptation.reproduce("fast", seeds=1, out=out, jobs_at_once=1)
    assert "0 jobs to run" in capsys.readouterr().out and again["rows"] == table["rows"]


def test_metaworld_adaptation_plans_every_strategy(tmp_path, monkeypatch):
    """The jobs it would run: every strategy each kind can take, on the paper's 10 demonstrations,
    60 episodes per new task and 20 per old task, from the multitask table's checkpoints."""
    pretrained = tmp_path / "results" / "metaworld_multitask.json"
    pretrained.parent.mkdir()
    ckpt = tmp_path / "ck.pt"
    ckpt.write_bytes(b"")
    rows = {k: {"per_seed": [{"seed": s, "checkpoint": str(ckpt)} for s in range(2)]} for k in ("dp", "sdp", "mode",
                                                                                              "fdp")}
    pretrained.write_text(json.dumps({"experiment_id": "metaworld-multitask", "policies": rows}))
    planned = {}
    monkeypatch.setattr(runner, "run_jobs", lambda jobs, *a, **k: planned.update(jobs))
    adaptation.reproduce("course", 2, tmp_path / "results" / "metaworld_adaptation.json", "metaworld", pretrained,
                         progress=False)
    adapted = [j for j in planned.values() if j.strategy]
    assert len(adapted) == 2 * 13 and len(planned) == 2 * (13 + 4)
    assert {j.settings.demos for j in adapted} == {10} and {j.episodes for j in planned.values()} == {60}
    assert {j.old_episodes for j in planned.values()} == {20} and {j.settings.steps for j in adapted} == {1000}
    assert {j.new_tasks for j in planned.values()} == {("door-close", "drawer-close", "disassemble", "window-open")}
    with pytest.raises(FileNotFoundError, match=r"reproduce metaworld-multitask --seeds 3"):
        adaptation.reproduce("course", 3, tmp_path / "results" / "x.json", "metaworld", pretrained, progress=False)


def test_arm_adapt_tuning_chooses_a_setting_through_the_command(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(adapt_tuning, "STUDY", {**adapt_tuning.STUDY, "strategies": (("fdp", "router"),)})
    out = tmp_path / "tune.json"
    assert main(["reproduce", "arm-adapt-tuning", "--budget", "fast", "--out", str(out), "--jobs", "1"]) == 0
    table = json.loads(out.read_text())
    assert len(table["rows"]) == 2 and table["choice"] in [{"steps": 10, "lr": lr} for lr in (1e-4, 1e-3)]
    assert "50000" in table["validation"] and table["command"].startswith("python -m fdp_lite reproduce")
    printed = capsys.readouterr().out
    assert "fdp/router/steps 10/lr 0.001" in printed and "choice: {" in printed


def test_arm_components_rows_and_components_alone(tmp_path, monkeypatch):
    monkeypatch.setattr(components, "COMPONENTS", (2, 4))
    two_arm_tasks(monkeypatch, components)
    table = components.reproduce("fast", out=tmp_path / "c.json")
    assert set(table["rows"]) == {"K=2", "K=2, matched parameters", "K=4"}
    k2, m2 = table["rows"]["K=2"], table["rows"]["K=2, matched parameters"]
    assert k2["params"] < m2["params"] and k2["recipe_change"] == {"components": 2}
    assert m2["width"] % 2 == 0 and m2["recipe_change"]["width"] == m2["width"]
    alone = table["component_alone"]
    assert set(alone["rows"]) == {"component 0", "component 1", "component 2", "component 3", "composed"}
    assert alone["episodes"] == 2 and all(alone["rows"][k][t]["episodes"] == 2 for k in alone["rows"]
                                          for t in table["tasks"])


def test_the_ray_executor_gives_the_local_results(tmp_path, monkeypatch):
    """The same fast study here and on a local Ray instance (its job in a Ray worker process): the
    same table, but for timings and checkpoint paths."""
    pytest.importorskip("ray")
    two_arm_tasks(monkeypatch, recipe)
    monkeypatch.setitem(recipe.STUDIES, "arm", {**recipe.ARM, "rows": {"base": {}}, "eval_only": {}})
    tables = {ex: recipe.reproduce("fast", tmp_path / ex / "r.json", executor=ex, progress=False)
              for ex in ("local", "ray")}
    strip = {name: {k: v for k, v in row.items() if k not in TIMINGS} for name, row in tables["local"]["rows"].items()}
    assert strip == {name: {k: v for k, v in row.items() if k not in TIMINGS}
                     for name, row in tables["ray"]["rows"].items()}
    assert all(row["checkpoint"].startswith(str(tmp_path / "ray")) or "ray" in row["checkpoint"]
               for row in tables["ray"]["rows"].values())


def test_a_results_table_keeps_its_wall_time_and_places_checkpoints(tmp_path, monkeypatch):
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    table = ResultsTable(tmp_path / "data" / "results" / "x.json", "arm-multitask", "fast")
    table.header(rows={})
    first = table.write()["wall_seconds"]
    again = ResultsTable(tmp_path / "data" / "results" / "x.json", "arm-multitask", "fast")
    assert again.old["wall_seconds"] == first and again._seconds_before == first
    assert ResultsTable(again.path, "arm-multitask", "course").old == {}  # another budget: not resumed
    assert again.checkpoint("a.pt", keep=True) == tmp_path / "data" / "checkpoints" / "arm_multitask" / "a.pt"
    assert again.checkpoint("a.pt") == tmp_path / "build" / "checkpoints" / "arm_multitask" / "a.pt"
    elsewhere = ResultsTable(tmp_path / "mine" / "x.json", "arm-multitask", "fast")
    assert elsewhere.checkpoint("a.pt", keep=True) == elsewhere.checkpoint("a.pt") == tmp_path / "mine" / "a.pt"


@pytest.mark.parametrize("experiment", ["arm-adaptation", "arm-adapt-tuning", "arm-components", "arm-demos"])
def test_reproduce_rejects_bad_flags(experiment, capsys):
    with pytest.raises(SystemExit) as err:
        main(["reproduce", experiment, "--seeds", "0"])
    assert err.value.code == 2 and "--seeds: got 0" in capsys.readouterr().err


def test_every_experiment_has_a_study_and_bad_names_are_refused():
    for experiment in studies.EXPERIMENTS:
        module = studies.study(experiment)
        assert callable(module.reproduce) and callable(module.lines)
    with pytest.raises(ValueError, match=r"experiment: got 'arm-everything', expected one of arm-multitask"):
        studies.study("arm-everything")
    with pytest.raises(ValueError, match=r"executor: got 'dask', expected one of local, ray"):
        runner.run_jobs({"a": None}, print, executor="dask")
