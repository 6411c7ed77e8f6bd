"""The studies (fdp_lite.studies) at the fast budget: every table complete, resumed without losing or
redoing work, its checkpoints where the table says, and the same results on the local and the Ray
executor."""
import dataclasses
import glob
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fdp_lite import studies
from fdp_lite.__main__ import main
from fdp_lite.envs import suite
from fdp_lite.paths import repo_relative
from fdp_lite.studies import adapt_tuning, adaptation, components, multitask, recipe, regimes, runner, train_modes
from fdp_lite.studies.table import ResultsError, ResultsTable

TIMINGS = {"train_seconds", "eval_seconds", "checkpoint", "train_seconds_mean", "train_seconds_max"}
TWO_TASKS = {"reach": "pretrain", "stack": "pretrain"}  # the arm suite's cheapest pretraining tasks


def two_arm_tasks(monkeypatch, *modules):
    """The arm suite cut to two pretraining tasks for these studies: the same code, half the episodes."""
    small = dataclasses.replace(suite("arm"), tasks=TWO_TASKS)
    for module in modules:
        monkeypatch.setattr(module, "get_suite", lambda name: small if name == "arm" else suite(name))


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


@pytest.mark.background  # long: run beside the session (tests/conftest.py)
def test_arm_adaptation_table_is_complete_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(adaptation, "KINDS", {"full": ("dp",), "new_module": ("fdp",)})
    monkeypatch.setattr(adaptation, "REPEATED", set())  # one run each here; the plan test covers repeats
    two_old = {"reach": "pretrain", "stack": "pretrain", "cube-blue": "adapt", "place-high": "adapt"}
    monkeypatch.setattr(adaptation, "get_suite", lambda name: dataclasses.replace(suite(name), tasks=two_old))
    out = tmp_path / "adapt.json"
    table = adaptation.reproduce("fast", seeds=1, out=out, jobs_at_once=1)  # from the committed multitask checkpoints
    assert set(table["rows"]) == {"dp/full/3", "fdp/new_module/3"} and set(table["pretrained"]) == {"dp"}
    full, new = table["rows"]["dp/full/3"], table["rows"]["fdp/new_module/3"]
    assert new["trainable_params"] < new["params"] and full["trainable_params"] == full["params"]
    assert full["runs"]["new"]["runs"] == 1 and full["runs"]["new"]["low"] is None and "retention" in full["runs"]
    for r, episodes in ((full, 2), (new, 2), (table["pretrained"]["dp"], 2)):
        assert set(r["new_tasks"]) == {"cube-blue", "place-high"} and set(r["old_tasks"]) == {"reach", "stack"}
        assert all(v["episodes"] == episodes and 0 <= v["ci95_pooled"][0] <= v["success_rate"] <= v["ci95_pooled"][1]
                   for v in [*r["new_tasks"].values(), *r["old_tasks"].values()])
    assert json.loads(out.read_text())["rows"] == table["rows"]
    capsys.readouterr()
    again = adaptation.reproduce("fast", seeds=1, out=out, jobs_at_once=1)
    assert "0 jobs to run" in capsys.readouterr().out and again["rows"] == table["rows"]


def test_adaptation_statistics_are_across_runs_and_paired_by_run():
    def entry(seed, run, new, old):
        tasks = lambda rates: {f"t{i}": {"success_rate": x} for i, x in enumerate(rates)}  # noqa: E731
        return {"seed": seed, "run": run, "new": {"tasks": tasks(new)}, "old": {"tasks": tasks(old)}}

    data = {"demos_per_task": [10], "pretrained": {"fdp": {"kind": "fdp", "per_seed": [
        entry(0, 0, [0, 0], [1.0, 0.8]), entry(1, 0, [0, 0], [0.8, 0.8])]}}, "rows": {
        "fdp/new_module_anchored/10": {"kind": "fdp", "strategy": "new_module_anchored", "per_seed": [
            entry(0, 0, [0.2, 0.8], [0.9, 0.9]), entry(0, 1, [0.4, 0.8], [0.9, 0.7]),
            entry(1, 0, [0.0, 1.0], [0.8, 0.8])]},
        "fdp/new_module/10": {"kind": "fdp", "strategy": "new_module", "per_seed": [
            entry(0, 0, [0.2, 0.6], [0.3, 0.3]), entry(0, 1, [0.2, 0.8], [0.5, 0.3]),
            entry(1, 0, [0.2, 0.6], [0.2, 0.2])]}}}
    adaptation.add_statistics(data)
    runs = data["rows"]["fdp/new_module_anchored/10"]["runs"]
    assert runs["new"]["mean"] == pytest.approx(np.mean([0.5, 0.6, 0.5])) and runs["new"]["runs"] == 3
    assert runs["retention"]["mean"] == pytest.approx(np.mean([0.9 / 0.9, 0.8 / 0.9, 0.8 / 0.8]))
    assert runs["t0"]["mean"] == pytest.approx(0.2)  # per new task
    d = data["paired"]["fdp/new_module_anchored - fdp/new_module (10 demos)"]
    assert d["old"]["mean"] == pytest.approx(np.mean([0.6, 0.4, 0.6])) and d["old"]["runs"] == 3
    assert d["new"]["mean"] == pytest.approx(np.mean([0.1, 0.1, 0.1])) and d["new"]["high"] == pytest.approx(0.1)
    back = adaptation.paired_rows(data, "fdp/new_module", "fdp/new_module_anchored", 10)  # any pair, either way
    assert back["old"]["mean"] == pytest.approx(-d["old"]["mean"]) and back["new"]["runs"] == 3
    assert adaptation.paired_rows(data, "fdp/new_module", "dp/full", 10) is None  # a row the table lacks
    # what the notebooks show: one point per row (and the pretrained policy at (0, 1)), one table row each
    for r in data["rows"].values():
        r.update(demos=10, trainable_params=1000, new_tasks={"t0": {}, "t1": {}})
    view = adaptation.retention_summary({k: v for k, v in data.items() if k != "paired"}, 10, {"fdp": "FDP"})
    assert set(view["points"]) == {"pretrained", "FDP new_module_anchored", "FDP new_module"}
    assert view["points"]["FDP new_module_anchored"]["y"] == pytest.approx(runs["retention"]["mean"])
    assert [r["row"] for r in view["rows"]] == list(data["rows"]) and len(view["paired"]) == 1


def test_new_module_tuning_plans_its_declared_rows_on_validation_seeds(tmp_path, monkeypatch):
    from fdp_lite.pipeline import VAL_SEED
    from fdp_lite.studies import new_module_tuning

    planned = {}
    monkeypatch.setattr(runner, "run_jobs", lambda jobs, *a, **k: planned.update(jobs))
    new_module_tuning.reproduce("course", tmp_path / "results" / "nm.json", progress=False)
    assert set(planned) == set(new_module_tuning.ROWS) and {j.eval_seed for j in planned.values()} == {VAL_SEED}
    got = {name: (j.strategy, j.copy, j.new_width, j.settings.demos) for name, j in planned.items()}
    assert got["anchored, base"] == ("new_module_anchored", "most_used", None, 10)
    assert got["anchored, least used copied"][1] == "least_used" and got["anchored, 100 demos"][3] == 100
    assert got["anchored, new width 512 (drawn anew)"][2] == 512 and got["full, 25 demos"][:2] == ("full", "most_used")
    assert got["gated, every component copied, 100 demos"] == ("new_module_gated", "all", None, 100)
    assert planned["gated, base"].settings.lr == 3e-3  # the gated module's own setting (Suite.adapt_own)


def test_metaworld_adaptation_plans_every_strategy(tmp_path, monkeypatch):
    """The jobs it would run: every strategy each kind can take, on the paper's 10 demonstrations,
    60 episodes per new task and 20 per old task, from the multitask table's checkpoints."""
    pretrained = tmp_path / "results" / "metaworld_multitask.json"
    pretrained.parent.mkdir()
    ckpt = tmp_path / "ck.pt"
    ckpt.write_bytes(b"")
    rows = {k: {"per_seed": [{"seed": s, "checkpoint": str(ckpt), "demos_version": 3} for s in range(2)]}
            for k in ("dp", "sdp", "mode", "fdp")}
    pretrained.write_text(json.dumps({"experiment_id": "metaworld-multitask", "policies": rows}))
    planned = {}
    monkeypatch.setattr(runner, "run_jobs", lambda jobs, *a, **k: planned.update(jobs))
    adaptation.reproduce("course", 2, tmp_path / "results" / "metaworld_adaptation.json", "metaworld", pretrained,
                         progress=False)
    adapted = [j for j in planned.values() if j.strategy]
    per_seed = sum(len(kinds) for kinds in adaptation.KINDS.values()) + len(adaptation.REPEATED)  # 23 rows, 10 twice
    assert per_seed == 33 and len(adapted) == 2 * per_seed and len(planned) == 2 * (per_seed + 4)
    every = [j for k, j in planned.items() if k[1] == "new_module_gated_all"]
    assert len(every) == 4 and {(j.strategy, j.copy) for j in every} == {("new_module_gated", "all")}
    again = [j for j in adapted if j.run_index == 1]  # the repeated rows' second run: its own seed and checkpoint
    assert {(j.pretrained, j.strategy) for j in again} >= {(ckpt, "new_module_anchored"), (ckpt, "full")}
    assert len(again) == 2 * len(adaptation.REPEATED) and all(str(j.out).endswith("_r1.pt") for j in again)
    # a table holding seed 0's first runs of two rows: those are kept, their second runs still planned
    scores = {"tasks": {t: {"successes": 1, "episodes": 2, "success_rate": 0.5} for t in ("door-close", "x")}}
    shared = suite("metaworld").adapt_budget["course"]
    entry = {"seed": 0, "pretrained_checkpoint": repo_relative(ckpt), "steps": shared["steps"], "batch": 128,
             "lr": shared["lr"], "new": scores, "old": scores, "demos_version": 3}
    kept = {"fdp/full/10": {"per_seed": [entry]},
            "dp/full/10": {"per_seed": [{**entry, "demos_version": 2}]},  # scored on the demonstrations before v3
            "fdp/new_module_paper/10": {"per_seed": [{**entry, "copy": "random"}]},
            "fdp/new_module_gated_all/10": {"per_seed": [{**entry, "old_data": {"retention": 0.1}}]},  # not "all"
            "fdp/new_module_anchored/10": {"per_seed": [{**entry, "steps": 1000, "lr": 3e-3, "old_data": {  # its own
                "retention": suite("metaworld").retention_of("new_module_anchored")}}]}}
    out = tmp_path / "results" / "kept.json"
    out.write_text(json.dumps({"experiment_id": "metaworld-adaptation", "budget": "course", "rows": kept}))
    planned.clear()
    table = adaptation.reproduce("course", 1, out, "metaworld", pretrained, progress=False)
    fdp_jobs = {(key[1], key[4]) for key in planned if key[0] == "fdp" and key[1] != "pretrained"}
    assert ("full", 1) in fdp_jobs and ("full", 0) not in fdp_jobs and ("new_module_anchored", 0) not in fdp_jobs
    assert ("new_module_paper", 0) not in fdp_jobs and ("new_module_gated_all", 0) in fdp_jobs
    assert table["rows"]["fdp/full/10"]["per_seed"] == [entry]
    assert ("dp", "full", 10, 0, 0) in planned  # the entry from older demonstrations is made again
    assert {j.settings.demos for j in adapted} == {10} and {j.episodes for j in planned.values()} == {60}
    assert {j.old_episodes for j in planned.values()} == {20}
    own = {(k[0], k[1]): (j.settings.steps, j.settings.lr) for k, j in planned.items() if k[1] != "pretrained"}
    assert own[("dp", "full")] == (shared["steps"], shared["lr"])  # the shared row, and Suite.adapt_own:
    assert own[("fdp", "new_module_gated")] == (2000, 1e-3) and own[("mode", "full_distill")] == (2000, 1e-3)
    assert own[("fdp", "new_module_gated_all")] == own[("fdp", "new_module_gated")]
    assert {j.new_tasks for j in planned.values()} == {("door-close", "drawer-close", "disassemble", "window-open")}
    with pytest.raises(FileNotFoundError, match=r"reproduce metaworld-multitask --seeds 3"):
        adaptation.reproduce("course", 3, tmp_path / "results" / "x.json", "metaworld", pretrained, progress=False)
    rows["sdp"]["per_seed"][1].pop("demos_version")  # a pretrained policy trained before the v3 demonstrations
    pretrained.write_text(json.dumps({"experiment_id": "metaworld-multitask", "policies": rows}))
    with pytest.raises(FileNotFoundError, match=r"no sdp seed 1 checkpoint for .* \(only one trained on version-2 "
                                                r"demonstrations \(now 3\)\); train it with `python -m fdp_lite "
                                                r"reproduce metaworld-multitask --seeds 2`"):
        adaptation.reproduce("course", 2, tmp_path / "results" / "x.json", "metaworld", pretrained, progress=False)


def test_arm_adaptation_adds_100_demos_for_the_repeated_rows_and_keeps_its_table(tmp_path, monkeypatch):
    """The course table's plan at 100 demonstrations per new task: the REPEATED rows only, twice per
    checkpoint; a table made before with fewer numbers of demonstrations is resumed, one made with
    more is refused."""
    planned = {}
    monkeypatch.setattr(runner, "run_jobs", lambda jobs, *a, **k: planned.update(jobs))
    out = tmp_path / "results" / "arm_adaptation.json"
    out.parent.mkdir()
    out.write_text(json.dumps({"experiment_id": "arm-adaptation", "budget": "course", "demos_per_task": [10, 50],
                               "rows": {}}))
    adaptation.reproduce("course", 1, out, progress=False)
    at_100 = [(k[0], k[1]) for k, j in planned.items() if j.strategy and j.settings.demos == 100]
    assert sorted(set(at_100)) == sorted(adaptation.REPEATED) and len(at_100) == 2 * len(adaptation.REPEATED)
    assert {j.settings.demos for j in planned.values() if j.strategy} == {10, 50, 100}
    out.write_text(json.dumps({"experiment_id": "arm-adaptation", "budget": "course",
                               "demos_per_task": [10, 50, 100, 200], "rows": {}}))
    with pytest.raises(ResultsError, match=r"demos_per_task: \[10, 50, 100, 200\] there, \[10, 100, 50\] here"):
        adaptation.reproduce("course", 1, out, progress=False)


@pytest.mark.background  # long: run beside the session (tests/conftest.py)
def test_arm_adapt_tuning_chooses_a_setting_through_the_command(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(adapt_tuning, "STUDY", {**adapt_tuning.STUDY, "strategies": (("fdp", "router"),)})
    monkeypatch.setattr(adapt_tuning, "OWN", {**adapt_tuning.OWN, "strategies": (("fdp", "new_module_gated"),)})
    monkeypatch.setattr(adapt_tuning, "OWN_FAST", {"settings": [dict(steps=10, lr=3e-3)]})  # one run of its own
    two_old = {"reach": "pretrain", "stack": "pretrain", "cube-blue": "adapt", "place-high": "adapt"}
    monkeypatch.setattr(adapt_tuning, "get_suite", lambda name: dataclasses.replace(
        suite(name), tasks=two_old, retention={"new_module_gated": 3.0}))
    out = tmp_path / "tune.json"
    assert main(["reproduce", "arm-adapt-tuning", "--budget", "fast", "--out", str(out), "--jobs", "1"]) == 0
    table = json.loads(out.read_text())
    assert len(table["rows"]) == 3 and table["choice"] in [{"steps": 10, "lr": lr} for lr in (1e-4, 1e-3)]
    own = table["choice_by_strategy"]["fdp/new_module_gated"]  # its own setting, on both axes
    assert {"steps": own["steps"], "lr": own["lr"]} in adapt_tuning.OWN_FAST["settings"]
    gated = [r for r in table["rows"].values() if r["strategy"] == "new_module_gated"]
    assert all(r["retention"] == 3.0 and r["per_seed"][0]["old_data"]["retention"] == 3.0 for r in gated)
    assert "50000" in table["validation"] and table["command"].startswith("python -m fdp_lite reproduce")
    printed = capsys.readouterr().out
    assert "fdp/router/steps 10/lr 0.001" in printed and "choice: {" in printed


@pytest.mark.background  # long: run beside the session (tests/conftest.py)
def test_arm_components_rows_and_components_alone(tmp_path, monkeypatch):
    monkeypatch.setattr(components, "COMPONENTS", (2, 4))
    two_arm_tasks(monkeypatch, components)
    table = components.reproduce("fast", out=tmp_path / "c.json", jobs_at_once=1)  # in this process: no pool to start
    assert set(table["rows"]) == {"K=2", "K=2, matched parameters", "K=4"}
    k2, m2 = table["rows"]["K=2"], table["rows"]["K=2, matched parameters"]
    assert k2["params"] < m2["params"] and k2["recipe_change"] == {"components": 2}
    assert m2["width"] % 2 == 0 and m2["recipe_change"]["width"] == m2["width"]
    alone = table["component_alone"]
    assert set(alone["rows"]) == {"component 0", "component 1", "component 2", "component 3", "composed"}
    assert alone["episodes"] == 2 and all(alone["rows"][k][t]["episodes"] == 2 for k in alone["rows"]
                                          for t in table["tasks"])


@pytest.mark.background(group=1)  # long (about as long as the other background tests together): its own pytest
def test_the_ray_executor_gives_the_local_results(tmp_path, monkeypatch):
    """The same fast study here and on a local Ray instance (its job in a Ray worker process): the
    same table, but for timings and checkpoint paths."""
    pytest.importorskip("ray")
    monkeypatch.setattr(recipe, "get_suite", lambda name: dataclasses.replace(suite(name), tasks={"reach": "pretrain"}))
    monkeypatch.setitem(recipe.STUDIES, "arm", {**recipe.ARM, "rows": {"base": {}}, "eval_only": {}})
    tables = {ex: recipe.reproduce("fast", tmp_path / ex / "r.json", executor=ex, progress=False, jobs_at_once=1)
              for ex in ("local", "ray")}  # one job: Ray started with one CPU (one worker process)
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
    with pytest.raises(ResultsError, match=r"holds the arm-multitask table at budget fast, not arm-multitask at "
                                           r"budget course"):  # another budget: neither resumed nor overwritten
        ResultsTable(again.path, "arm-multitask", "course").old
    assert ResultsTable(again.path, "arm-multitask", "course", overwrite=True).old == {}
    assert again.checkpoint("a.pt", keep=True) == tmp_path / "data" / "checkpoints" / "arm_multitask" / "a.pt"
    assert again.checkpoint("a.pt") == tmp_path / "build" / "checkpoints" / "arm_multitask" / "a.pt"
    elsewhere = ResultsTable(tmp_path / "mine" / "x.json", "arm-multitask", "fast")
    assert elsewhere.checkpoint("a.pt", keep=True) == elsewhere.checkpoint("a.pt") == tmp_path / "mine" / "a.pt"


def test_regimes_plan_their_declared_runs_pair_them_by_seed_and_resume(tmp_path, monkeypatch):
    """Each regime's change reaches its runs; rows are intervals across runs, FDP - DP and FDP - uniform
    paired by seed; a resumed table runs nothing it has."""
    def fake(jobs, on_result, *a, **k):  # each run's score: FDP 0.8, DP 0.6, uniform FDP 0.5, + 0.05 per seed
        planned.update(jobs)
        for key, job in jobs.items():
            score = {"fdp": 0.8, "dp": 0.6, "fdp_uniform": 0.5, "sdp": 0.7, "mode": 0.9}[key[1]] + 0.05 * key[2]
            tasks = {t: {"successes": 1, "episodes": 2, "success_rate": 0.5} for t in job.tasks}
            on_result(key, {"seed": key[2], "train_seconds": 1.0, "params": 7,
                            "eval": {"tasks": tasks, "mean_success": score}})

    planned = {}
    monkeypatch.setattr(runner, "run_jobs", fake)
    out, names = tmp_path / "results" / "arm_regimes.json", ["10 demos", "250k parameters", "6 tasks", "one mode"]
    table = regimes.reproduce("fast", 2, out, "arm", names, progress=False)
    kinds = {r: set(regimes.KINDS) | ({"sdp", "mode"} if r == "250k parameters" else set()) for r in names}
    assert {(r, k) for r, k, seed in planned} == {(r, k) for r in names for k in kinds[r]} and len(planned) == 2 * 14
    s = {(r, k): j.settings for (r, k, seed), j in planned.items()}
    assert s[("10 demos", "fdp")].demos == 3 and s[("250k parameters", "dp")].width == 16  # FDP's width; DP matched
    assert {planned[("250k parameters", k, 0)].kind for k in ("sdp", "mode")} == {"sdp", "mode"}
    assert s[("one mode", "dp")].expert_mode == 0 and s[("6 tasks", "fdp_uniform")].router == "uniform"
    assert {len(j.tasks) for (r, k, seed), j in planned.items() if r == "6 tasks"} == {6}
    assert {j.kind for (r, k, seed), j in planned.items() if k == "fdp_uniform"} == {"fdp"}
    assert str(planned[("one mode", "fdp", 0)].checkpoint).startswith(str(tmp_path / "checkpoints" / "arm_regimes"))
    r = table["regimes"]["10 demos"]
    assert regimes.verdict(r["paired"]["fdp - dp"]) == "ahead" and regimes.verdict(
        {"mean": 0.1, "low": -0.01, "high": 0.2}) == "tie" and regimes.verdict({"low": -0.2, "high": -0.1}) == "behind"
    (dp,) = regimes.axis_points(table, "demos")["dp"]
    assert dp["x"] == 3 and dp["y"] == pytest.approx(0.625) and dp["y_interval"][0] < 0.625 < dp["y_interval"][1]
    assert [p["regime"] for p in regimes.axis_points(table, "params")["fdp"]] == ["250k parameters"]
    rows, pairs = regimes.report_rows(table)
    assert len(rows) == 14 and rows[0]["mean success"] == "82.5%"
    assert [p["pair"] for p in pairs if p["regime"] == "250k parameters"] == [
        "FDP - DP", "FDP - FDP, router 1/K", "FDP - SDP", "FDP - MoDE"]
    assert [p["reads"] for p in pairs if p["regime"] == "250k parameters"][2:] == ["ahead", "behind"]
    assert set(table["regimes"]["10 demos"]["paired"]) == {"fdp - dp", "fdp - fdp_uniform"}
    assert pairs[0] == {"regime": "10 demos", "pair": "FDP - DP", "runs": 2,
                        "paired difference": "+20.0% [+20.0%, +20.0%]", "reads": "ahead"}
    assert r["rows"]["fdp"]["success"]["mean"] == pytest.approx(0.825) and r["rows"]["fdp"]["success"]["runs"] == 2
    assert r["paired"]["fdp - dp"]["mean"] == pytest.approx(0.2) and r["paired"]["fdp - dp"]["std"] == pytest.approx(0)
    assert r["paired"]["fdp - fdp_uniform"]["mean"] == pytest.approx(0.3)
    assert table["metrics"] == regimes.METRICS and table["regimes_declared"]["one mode"] == {"expert_mode": 0}
    gaps = regimes.task_gaps(table)  # every task at 0.5 for every run here: no gap on any task
    assert set(gaps) == set(names) and set(gaps["6 tasks"]) == set(table["regimes"]["6 tasks"]["tasks"])
    assert all(d["mean"] == 0 and d["runs"] == 2 for g in gaps.values() for d in g.values())
    table["regimes"]["10 demos"]["rows"]["dp"]["per_seed"][0]["tasks"]["reach"]["success_rate"] = 0.3
    assert regimes.task_gaps(table)["10 demos"]["reach"]["mean"] == pytest.approx(0.1)
    table["regimes"]["10 demos"]["rows"]["dp"]["per_seed"][0]["tasks"]["reach"]["success_rate"] = 0.5
    planned.clear()
    again = regimes.reproduce("fast", 2, out, "arm", names, progress=False)
    assert not planned and again["regimes"] == table["regimes"]
    more = regimes.reproduce("fast", 2, out, "arm", ["25 demos"], progress=False)  # a part: the others kept
    assert {r for r, k, seed in planned} == {"25 demos"}
    assert list(more["regimes"]) == ["10 demos", "25 demos", "250k parameters", "6 tasks", "one mode"]
    assert all(more["regimes"][r] == table["regimes"][r] for r in names)
    planned.clear()
    # the base regime keeps the multitask table's FDP and DP runs where they are its runs
    arm = suite("arm")
    runs = {k: {"per_seed": [{"seed": s, "mean_success": 0.9, "tasks": {}, "params": 7, "train_seconds": 1.0}
                             for s in range(2)]} for k in ("fdp", "dp")}
    mt = tmp_path / "mt.json"
    mt.write_text(json.dumps({"experiment_id": "arm-multitask", "budget": "fast", "budget_settings": arm.budget["fast"],
                              "policy_settings": regimes.POLICY, "recipe": arm.recipe.to_dict(),
                              "tasks": arm.task_names("pretrain"), "policies": runs}))
    base = regimes.reproduce("fast", 2, tmp_path / "results" / "base.json", "arm", ["base"], pretrained=mt,
                             progress=False)
    assert {(k, seed) for r, k, seed in planned} == {("fdp_uniform", 0), ("fdp_uniform", 1)}
    assert base["regimes"]["base"]["rows"]["dp"]["per_seed"][1]["from"] == repo_relative(mt)
    # bad input: a regime that does not exist, one run (no interval across runs), a capacity out of reach
    with pytest.raises(ValueError, match=r"regimes: got \['5 demos'\], expected regimes of the arm suite: base, "):
        regimes.reproduce("fast", 2, out, "arm", ["5 demos"], progress=False)
    with pytest.raises(ValueError, match=r"seeds: got 1, expected an integer >= 2 \(a run-level interval"):
        regimes.reproduce("fast", 1, out, "arm", progress=False)
    with pytest.raises(ValueError, match=r"params: got 100000, expected a parameter count FDP reaches within 10% "
                                         r"\(the nearest is \d+ at width 8"):
        regimes.width_for(suite("arm"), 100_000, suite("arm").recipe)
    with pytest.raises(SystemExit):
        main(["reproduce", "metaworld-regimes", "--budget", "fast", "--regimes", "6 tasks", "--out",
              str(tmp_path / "mw.json")])


def test_the_determined_tasks_regimes_take_their_tasks_from_the_committed_goal_check(tmp_path, monkeypatch):
    """A "determined" regime trains on the pretraining tasks the course goal check found determined,
    in the suite's order; with no such table it says which command makes it."""
    mw = suite("metaworld")
    monkeypatch.setattr(regimes, "REPO", tmp_path)
    with pytest.raises(ValueError, match=r"reproduce metaworld-goal-check` first"):
        regimes.plan(mw, "fast", "no goal, 5 demos, determined tasks")
    check = tmp_path / "data" / "results" / "metaworld_goal_check.json"
    check.parent.mkdir(parents=True)
    check.write_text(json.dumps({"experiment_id": "metaworld-goal-check", "budget": "course",
                                 "determined": ["hammer", "door-open"]}))
    tasks, recipe, settings = regimes.plan(mw, "fast", "no goal, 5 demos, determined tasks")
    assert tasks == ("door-open", "hammer") and recipe.obs == "no_goal" and settings.demos == 3
    assert len(regimes.plan(mw, "fast", "no goal, 5 demos")[0]) == 6
    # --regimes: names that hold commas come out whole
    declared = regimes.REGIMES["metaworld"]
    assert regimes.split_regimes("10 demos, no goal, 5 demos, determined tasks,no goal, 10 demos", declared) == [
        "10 demos", "no goal, 5 demos, determined tasks", "no goal, 10 demos"]
    assert regimes.split_regimes("no goal, 7 demos", declared) == ["no goal", "7 demos"]


def test_regime_components_run_k_at_matched_parameters_in_the_separating_regime(tmp_path, monkeypatch):
    """The regime is the one whose paired FDP - DP interval excludes 0 (largest |mean|); K = 4 is the
    regimes table's FDP row; every other K is matched to its parameter count and paired with K = 4."""
    def fake(jobs, on_result, *a, **k):
        planned.update(jobs)
        for (name, seed), job in jobs.items():
            on_result((name, seed), {"seed": seed, "train_seconds": 1.0, "params": 7, "width": job.settings.width,
                                     "eval": {"tasks": {}, "mean_success": 0.5 + 0.1 * seed}})

    regime_components = studies.study("arm-regime-components")
    planned = {}
    monkeypatch.setattr(runner, "run_jobs", fake)
    arm = suite("arm")
    tasks, recipe, settings = regimes.plan(arm, "fast", "25 demos")
    four = [{"seed": s, "mean_success": 0.4 + 0.1 * s, "settings": settings.to_dict(), "params": 9, "width": 128,
             "train_seconds": 1.0, "demos_version": arm.demos_version} for s in range(2)]
    paired = {"25 demos": {"mean": 0.1, "low": 0.02, "high": 0.18}, "10 demos": {"mean": 0.3, "low": -0.1, "high": 0.7},
              "one mode": {"mean": -0.05, "low": -0.08, "high": -0.02}}
    rt = {"experiment_id": "arm-regimes", "budget": "fast",
          "regimes": {n: {"paired": {"fdp - dp": d}, "rows": {"fdp": {"per_seed": four if n == "25 demos" else []}}}
                      for n, d in paired.items()}}
    assert regime_components.separating(rt) == "25 demos"  # 10 demos' interval holds 0
    path = tmp_path / "rt.json"
    path.write_text(json.dumps(rt))
    table = regime_components.reproduce("fast", 2, tmp_path / "results" / "rc.json", pretrained=path, progress=False)
    assert table["regime"] == "25 demos" and {n for n, seed in planned} == {"K=2", "K=3", "K=5", "K=6", "K=7"}
    widths = {n: j.settings.width for (n, seed), j in planned.items()}
    assert widths["K=2"] > 128 > widths["K=7"]  # fewer components, wider ones: the same count
    for (n, seed), j in planned.items():
        cfg = regimes.policy_config("fdp", dict(obs_dim=arm.obs_dim, action_dim=arm.action_spaces["joint"]), arm,
                                    j.recipe, j.settings.width, j.settings.components)
        count = regimes.make_policy("fdp", cfg).num_params()
        assert abs(count - table["target_params"]) < 0.05 * table["target_params"]
        assert j.settings.demos == settings.demos and j.eval_seed == regimes.EVAL_SEED + 1000 * seed
    assert table["rows"]["K=4"]["per_seed"][1]["from"] == repo_relative(path)
    assert table["rows"]["K=2"]["minus_k4"]["mean"] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="no regime of the regimes table has a paired FDP - DP interval that excludes"):
        regime_components.separating({"regimes": {"base": {"paired": {"fdp - dp": paired["10 demos"]}}}})
    with pytest.raises(ValueError, match=r"regimes: got \['base', '6 tasks'\], expected one regime name"):
        regime_components.reproduce("fast", 2, tmp_path / "x.json", regimes=["base", "6 tasks"], pretrained=path)
    # without --pretrained: the regimes table `reproduce arm-regimes` writes at that budget
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    (tmp_path / "build" / "results").mkdir(parents=True)
    (tmp_path / "build" / "results" / "arm_regimes.json").write_text(json.dumps(rt))
    planned.clear()
    assert regime_components.reproduce("fast", 2, tmp_path / "rc2.json", progress=False)["regime"] == "25 demos"
    assert regime_components.REGIMES_TABLE == studies.RESULTS["arm-regimes"] and planned
    # a K whose narrowest policy holds more than the count is said to be unmatched
    row = {"params": 337_040, "width": 8, "success": {"mean": 0.7, "low": 0.5, "high": 0.9}}
    printed = regime_components.lines({"regime": "250k parameters", "target_params": 250_373, "rows": {"K=7": row}})
    assert regime_components.excess(row, {"target_params": 250_373}) == pytest.approx(0.346, abs=1e-3)
    assert printed[1].endswith("NOT MATCHED (+35% parameters)")


def test_the_goal_check_tells_a_needed_entry_from_one_that_is_not(tmp_path, monkeypatch):
    """The regressor's held-out R² drops when an entry the action depends on is left out, not otherwise;
    the study marks a task determined when the drop is at most DROP."""
    import torch

    from fdp_lite.studies import goal_check, jobs

    x = torch.randn(1200, 3, generator=torch.Generator().manual_seed(0))
    y = torch.stack([x[:, 0] + x[:, 1], x[:, 0]], 1)  # without x1 the best R² is 2/3
    assert jobs._fit_r2(x, y, 1000, 150, 0) > 0.9 > 0.7 > jobs._fit_r2(x[:, [0, 2]], y, 1000, 150, 0)
    assert jobs._fit_r2(x[:, [0, 1]], y, 1000, 150, 0) > 0.9  # x2 is not needed

    # the goal test: an entry the others fix linearly scores ~1, one drawn on its own ~0, a fixed one None
    others = np.random.default_rng(0).normal(size=(200, 3))
    x = np.hstack([others, others @ [[1.0], [-2.0], [0.5]] + 3, np.random.default_rng(1).normal(size=(200, 1)),
                   np.full((200, 1), 0.7)])
    fit = jobs._reset_fit(x, (3, 4, 5), 160)
    assert fit["3"] > 0.999 and fit["4"] < 0.2 and fit["5"] is None
    assert goal_check.goal_text(fit).endswith(" fixed")

    def fake(planned, on_result, *a, **k):
        for task, job in planned.items():
            assert job.drop == (36, 37, 38) and job.episodes == goal_check.FAST["demos"]
            assert job.resets == goal_check.FAST["resets"]
            goal = {"36": 0.05 if task == "assembly" else 1.0, "37": None, "38": None}
            on_result(task, {"task": task, "r2_all": 0.9, "r2_without": 0.5 if task == "hammer" else 0.85,
                             "reset_r2": goal})

    monkeypatch.setattr(runner, "run_jobs", fake)
    table = goal_check.reproduce("fast", tmp_path / "results" / "goal.json", progress=False)
    assert table["not_determined"] == ["assembly", "hammer"] and len(table["determined"]) == 4
    assert table["rows"]["assembly"]["action_test"] and not table["rows"]["assembly"]["goal_test"]
    assert table["rows"]["hammer"]["goal_test"] and not table["rows"]["hammer"]["action_test"]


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


# ------------------------------------------------------------------ nothing lost (issue 22)

def _children(pid):
    """The pids of the live processes whose parent is `pid` (Linux /proc)."""
    found = []
    for stat in glob.glob("/proc/[0-9]*/stat"):
        try:
            fields = open(stat).read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.split("/")[2]))
    return found


def _alive(pid):
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[0] != "Z"


def _start_reproduce(out, tmp_path, seeds=2):
    """`reproduce arm-multitask --budget fast` on two arm tasks, four policies, two jobs at once, in a
    session of its own (a terminal's Ctrl-C reaches the whole group)."""
    code = ("import dataclasses, sys; from fdp_lite.envs import suite; from fdp_lite.studies import multitask as m; "
            f"m.get_suite = lambda name: dataclasses.replace(suite(name), tasks={TWO_TASKS!r}); "
            "from fdp_lite.cli import main; "
            f"sys.exit(main(['reproduce', 'arm-multitask', '--budget', 'fast', '--seeds', '{seeds}', '--out', "
            f"{str(out)!r}]))")
    env = {**os.environ, "FDP_BUILD_DIR": str(tmp_path / "build")}
    with open(tmp_path / "stdout", "w") as stdout, open(tmp_path / "stderr", "w") as stderr:  # no pipe to fill
        return subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True, stdout=stdout,
                                stderr=stderr)


def _wait_for(condition, seconds):
    deadline = time.time() + seconds
    while time.time() < deadline and not condition():
        time.sleep(0.2)
    return condition()


def _pairs(table):
    """{(policy, seed): its row} of a multitask table."""
    return {(k, r["seed"]): r for k, p in table["policies"].items() for r in p["per_seed"]}


def _rows(out):
    try:
        return [r for p in json.loads(out.read_text())["policies"].values() for r in p["per_seed"]]
    except (OSError, ValueError, KeyError):
        return []


@pytest.mark.background  # long: run beside the session (tests/conftest.py)
def test_an_interrupted_or_killed_run_loses_nothing_and_resumes(tmp_path, capsys, monkeypatch):
    """`reproduce arm-multitask --budget fast` (two arm tasks, four policies, one seed: 4 jobs, two at
    once in a pool), in a session of its own:
    - Ctrl-C once a job has finished stops it at once: exit 130, one line saying how many jobs are
      kept and the command that resumes, no traceback or worker warning; the workers go with it;
    - the rerun, its parent alone killed (SIGKILL) once its pool's workers have started, leaves the
      table whole (written atomically) and no worker behind;
    - the next rerun skips the (policy, seed) pairs done (and says so), keeps their numbers and the
      killed runs' seconds, and runs the rest; a corrupted checkpoint is not trusted."""
    out = tmp_path / "results" / "mt.json"
    proc = _start_reproduce(out, tmp_path, seeds=1)
    try:
        assert _wait_for(lambda: _rows(out), 240), "no job finished"
        workers = _children(proc.pid)
        rows_before = (tmp_path / "stderr").read_text().count("\n")
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        t = time.time()
        proc.wait(timeout=30)
        took = time.time() - t
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    stderr = "\n".join((tmp_path / "stderr").read_text().splitlines()[rows_before:])  # what came after Ctrl-C
    assert proc.returncode == 130 and took < 10, (proc.returncode, took, stderr[-2000:])
    assert "Traceback" not in stderr, stderr[-3000:]
    kept = _rows(out)
    assert kept and f"{len(kept)} of the 4 jobs of this run finished and are kept in {out}" in stderr, stderr
    assert [line for line in stderr.splitlines() if line.strip() and "\r" not in line] == [
        stderr.strip().splitlines()[-1]], stderr  # one line (and bars cut short): no warnings from the workers
    assert "resume with: python -m fdp_lite reproduce arm-multitask --budget fast --seeds 1" in stderr
    assert _wait_for(lambda: not any(_alive(w) for w in workers), 10), "pool workers outlived the interrupt"
    interrupted = json.loads(out.read_text())

    if len(kept) < 3:  # two jobs or more left: the rerun starts a pool of two
        proc = _start_reproduce(out, tmp_path, seeds=1)
        try:
            assert _wait_for(lambda: len(_children(proc.pid)) >= 2, 120), "the pool's workers did not start"
            time.sleep(1.0)  # past their initializer
            workers = _children(proc.pid)
            os.kill(proc.pid, signal.SIGKILL)  # the parent alone
            proc.wait()
            assert _wait_for(lambda: not any(_alive(w) for w in workers), 10), (
                "workers outlived their parent: " + "; ".join(
                    open(f"/proc/{w}/cmdline").read().replace("\0", " ")[:150] for w in workers if _alive(w)))
        finally:
            os.killpg(proc.pid, signal.SIGKILL)
        json.loads(out.read_text())  # whole
    table = json.loads(out.read_text())
    kept = _pairs(table)
    assert _pairs(interrupted).items() <= kept.items()  # what the interrupted run kept, kept again

    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    two_arm_tasks(monkeypatch, multitask)
    done = multitask.reproduce("fast", 1, out, jobs_at_once=1)
    printed = capsys.readouterr().out.splitlines()[0]
    assert printed.startswith(f"skipping {len(kept)} (policy, seed) pairs already done: ") and all(
        f"{k} seed {s}" in printed for k, s in kept), printed
    assert all(r == kept[(k, r["seed"])] for k, p in done["policies"].items() for r in p["per_seed"]
               if (k, r["seed"]) in kept)  # kept, not retrained
    assert done["seeds_run"] == [0] and all(len(p["per_seed"]) == 1 for p in done["policies"].values())
    assert done["wall_seconds"] > table["wall_seconds"] > 0  # the stopped runs' seconds are kept in the total
    ckpt = tmp_path / "checkpoints" / "arm_multitask" / "fdp_s0.pt"  # a table in results/: its checkpoints
    ckpt.write_bytes(ckpt.read_bytes()[:100])
    multitask.reproduce("fast", 1, out, jobs_at_once=1)
    assert "skipping 3 (policy, seed) pairs already done: dp seed 0, sdp seed 0, mode seed 0; 1 to run" in (
        capsys.readouterr().out)


def _table(path, **fields):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"experiment_id": "arm-multitask", "budget": "fast", **fields}))
    return path.read_bytes()


@pytest.mark.parametrize("case, fields, message", [
    ("budget", {"budget": "course"}, r"holds the arm-multitask table at budget course, not arm-multitask at budget f"),
    ("experiment", {"experiment_id": "arm-recipe"}, r"holds the arm-recipe table at budget fast, not arm-multitask"),
    ("settings", {"tasks": ["reach"]}, r"made with other settings than this run's \(tasks: \[\"reach\"\] there, "),
])
def test_a_table_of_other_results_is_refused_before_any_work(tmp_path, monkeypatch, capsys, case, fields, message):
    planned = []
    monkeypatch.setattr(runner, "run_jobs", lambda jobs, *a, **k: planned.append(jobs))
    out = tmp_path / "results" / "mt.json"
    before = _table(out, **fields)
    with pytest.raises(SystemExit) as err:
        main(["reproduce", "arm-multitask", "--budget", "fast", "--out", str(out)])
    printed = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.value.code == 2 and re.search(message, printed), printed
    assert str(out) in printed and "--out" in printed and "--overwrite" in printed
    assert out.read_bytes() == before and not planned
    main(["reproduce", "arm-multitask", "--budget", "fast", "--out", str(out), "--overwrite"])  # said so: a new table
    assert planned and json.loads(out.read_text())["budget"] == "fast"


def test_a_table_cut_short_is_refused_not_recomputed(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(runner, "run_jobs", lambda *a, **k: pytest.fail("no job may run"))
    out = tmp_path / "mt.json"
    out.write_bytes(Path("data/results/arm_multitask.json").read_bytes()[:4000])
    with pytest.raises(SystemExit):
        main(["reproduce", "arm-multitask", "--out", str(out)])
    err = capsys.readouterr().err
    assert f"--out {out}: does not parse as JSON (" in err and "cut short?" in err and "--overwrite" in err
    assert len(out.read_bytes()) == 4000


def test_a_truncated_pretrained_table_names_the_file_and_the_flag(tmp_path, capsys):
    bad = tmp_path / "mt.json"
    bad.write_text('{"experiment_id": "arm-multitask", "policies": {')
    with pytest.raises(SystemExit) as err:
        main(["reproduce", "arm-adaptation", "--budget", "fast", "--pretrained", str(bad), "--out",
              str(tmp_path / "a.json")])
    assert err.value.code == 2 and f"--pretrained {bad}: does not parse as JSON" in capsys.readouterr().err


def test_other_budgets_write_under_build_and_course_tables_under_data(tmp_path, monkeypatch):
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    written = []
    monkeypatch.setattr(studies, "reproduce", lambda experiment, **o: written.append(o["out"]) or {"policies": {}})
    monkeypatch.setattr(multitask, "lines", lambda table: [])
    main(["reproduce", "arm-multitask", "--budget", "fast"])
    main(["reproduce", "arm-multitask", "--budget", "full"])
    main(["reproduce", "arm-multitask"])
    assert written == [None, None, "data/results/arm_multitask.json"]  # None: build/results/<experiment>.json
    assert ResultsTable(None, "arm-multitask", "fast").path == tmp_path / "build" / "results" / "arm_multitask.json"


def test_every_committed_table_is_resumed_by_this_code(tmp_path, monkeypatch):
    """Each committed table, copied, is taken up by its own command at its budget (its settings are this
    code's), with no job to run where its checkpoints are at hand."""
    import shutil

    monkeypatch.setattr(runner, "run_jobs", lambda jobs, *a, **k: None)
    for path in sorted(Path("data/results").glob("*.json")):
        table = json.loads(path.read_text())
        copy = tmp_path / path.stem / "results" / path.name
        copy.parent.mkdir(parents=True)
        shutil.copy(path, copy)
        options = {"budget": table["budget"], "out": copy, "progress": False}
        if "seeds_requested" in table:
            options["seeds"] = table["seeds_requested"]
        steps = table.get("steps")
        if table["experiment_id"] == "arm-train-modes" and table["modes"][-1] != train_modes.auto_mode(steps):
            with pytest.raises(ResultsError, match=r"made with other settings than this run's \(modes: "):
                studies.reproduce(table["experiment_id"], **options)  # a machine with other modes: its own table
            continue
        studies.reproduce(table["experiment_id"], **options)


def test_each_suites_own_adaptation_settings_are_its_committed_tuning_choice():
    """Suite.adapt_budget's course row and Suite.adapt_own hold what `reproduce <suite>-adapt-tuning` chose:
    the shared steps and lr, and each retaining strategy's own."""
    from fdp_lite.envs import suite

    for name in ("arm", "metaworld"):
        tuning = json.loads(Path(f"data/results/{name}_adapt_tuning.json").read_text())
        row = suite(name).adapt_budget["course"]
        assert {"steps": row["steps"], "lr": row["lr"]} == tuning["choice"], name
        chosen = tuning["choice_by_strategy"]
        own = suite(name).adapt_own["course"]
        assert set(own) == set(chosen), name
        for strategy, c in chosen.items():
            assert (own[strategy]["steps"], own[strategy]["lr"]) == (c["steps"], c["lr"]), (name, strategy)


def test_retention_tuning_plans_each_weight_on_validation_seeds(tmp_path, monkeypatch):
    from fdp_lite.pipeline import OLD_DEMOS, VAL_SEED
    from fdp_lite.studies import retention_tuning

    planned = {}
    monkeypatch.setattr(runner, "run_jobs", lambda jobs, *a, **k: planned.update(jobs))
    table = retention_tuning.reproduce("course", tmp_path / "results" / "rt.json", progress=False)
    assert sorted((j.strategy, j.retention) for j in planned.values()) == sorted(
        (s, w) for s, weights in retention_tuning.RETENTIONS.items() for w in weights)
    assert {(j.strategy, j.eval_seed, j.old_demos, j.settings.demos) for j in planned.values()} == {
        (s, VAL_SEED, OLD_DEMOS, 10) for s in ("new_module_anchored", "new_module_gated")}
    assert all(("stack", OLD_DEMOS, 8, None) in j.demos() for j in planned.values())  # the old tasks' observations
    assert table["old_data"] == {"demos_per_task": OLD_DEMOS, "reads": "observations"} and table["choice"] == {}


def test_arm_roles_plans_one_job_per_seed_and_summarizes_across_seeds(tmp_path, monkeypatch):
    """reproduce arm-roles: one job per FDP seed of the multitask table, on that table's evaluation
    episodes; the summary matches components across seeds; too few or too many seeds are refused."""
    from fdp_lite.pipeline import EVAL_SEED
    from fdp_lite.studies import roles

    planned = {}
    monkeypatch.setattr(runner, "run_jobs", lambda jobs, *a, **k: planned.update(jobs))
    roles.reproduce("course", 3, tmp_path / "results" / "roles.json", progress=False)
    assert sorted(planned) == ["seed 0", "seed 1", "seed 2"]
    assert [j.seed for j in planned.values()] == [EVAL_SEED, EVAL_SEED + 1000, EVAL_SEED + 2000]
    assert {(j.episodes, j.traces) for j in planned.values()} == {(roles.EPISODES, roles.TRACES)}
    for bad in (1, 99):
        with pytest.raises(ValueError, match=rf"seeds: got {bad}, expected an integer from 2"):
            roles.reproduce("course", bad, tmp_path / "results" / "x.json", progress=False)
    # three seeds whose components do the same things in another order: matched exactly
    usage = np.random.default_rng(0).random((4, 6))
    drop = np.random.default_rng(1).random((4, 2))
    info = {"phase, per task": {t: {"fraction": 0.5} for t in ("a", "b")}, "phase, every task": {"fraction": 0.4},
            "task": {"fraction": 0.1}}

    def entry(order):
        return {"drop": {str(i): dict(zip("ab", drop[j])) for i, j in enumerate(order)},
                "profile_keys": [f"k{c}" for c in range(6)], "usage_profile": usage[order].tolist(),
                "information": info}

    data = {"tasks": ["a", "b"], "per_seed": {"0": entry([0, 1, 2, 3]), "1": entry([3, 2, 1, 0]),
                                              "2": entry([1, 0, 3, 2])}}
    roles.summarize(data)
    assert data["same_roles"]["usage"]["pairs"] == 3
    assert data["same_roles"]["usage"]["matched"]["mean"] == pytest.approx(1.0)
    assert data["same_roles"]["masking drops"]["matched_min"] == pytest.approx(1.0)
    assert data["largest_drop"]["a"]["mean"] == pytest.approx(drop[:, 0].max())
    assert data["components_needed"]["mean"] == int((drop >= roles.NEEDED).any(1).sum())


def test_regime_roles_mask_the_separating_regimes_fdps_and_retrain_the_ones_not_here(tmp_path, monkeypatch):
    """reproduce arm-regime-roles: the roles analysis on the FDP runs of the separating regime; a run
    whose checkpoint is here is masked as it is, one whose checkpoint is not is trained again with the
    regimes table's settings and masked against its own score, which says whether it matches the table's."""
    from fdp_lite.studies.jobs import RolesJob, TrainJob

    regime_roles = studies.study("arm-regime-roles")
    arm = suite("arm")
    tasks, recipe, settings = regimes.plan(arm, "fast", "25 demos")
    rates = {0: 0.5, 1: 1.0, 2: 0.5}
    runs = [{"seed": s, "checkpoint": f"build/checkpoints/arm_regimes/25_demos_fdp_s{s}.pt",
             "settings": settings.to_dict(), "tasks": {t: {"success_rate": rates[s]} for t in tasks}} for s in range(3)]
    rt = {"experiment_id": "arm-regimes", "budget": "fast",
          "regimes": {"25 demos": {"paired": {"fdp - dp": {"mean": -0.1, "low": -0.2, "high": -0.05}},
                                   "rows": {"fdp": {"per_seed": runs}}}}}
    path = tmp_path / "rt.json"
    path.write_text(json.dumps(rt))
    monkeypatch.setattr(TrainJob, "done", lambda self: str(self.checkpoint).endswith("_s0.pt"))  # seed 0's is here
    usage = np.random.default_rng(0).random((4, 6))

    def fake(jobs, on_result, *a, **k):
        planned.update(jobs)
        for key, job in jobs.items():
            res = {"one_off": {str(i): {t: 0.25 for t in tasks} for i in range(4)}, "components": 4,
                   "profile_keys": [f"k{c}" for c in range(6)], "usage_profile": usage.tolist(),
                   "information": {"phase, per task": {t: {"fraction": 0.5} for t in tasks},
                                   "phase, every task": {"fraction": 0.4}, "task": {"fraction": 0.1}}}
            if not isinstance(job, RolesJob):  # trained again: its own score, seed 2 as the table had it
                res.update(retrained={"train_seconds": 1.0, "params": 7, "checkpoint": str(job.train.checkpoint)},
                           whole_eval={"tasks": {t: {"success_rate": 0.75 if key == "seed 1" else 0.5}
                                                 for t in tasks}})
            on_result(key, res)

    planned = {}
    monkeypatch.setattr(runner, "run_jobs", fake)
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    table = regime_roles.reproduce("fast", None, tmp_path / "results" / "rr.json", pretrained=path, progress=False)
    assert table["regime"] == "25 demos" and sorted(planned) == ["seed 0", "seed 1", "seed 2"]
    assert isinstance(planned["seed 0"], RolesJob) and str(planned["seed 0"].checkpoint).endswith(
        runs[0]["checkpoint"])
    retrain = planned["seed 1"].train
    assert retrain.settings == settings and retrain.seed == 1 and retrain.eval_seed == regimes.EVAL_SEED + 1000
    assert str(retrain.checkpoint).startswith(str(tmp_path / "build" / "checkpoints" / "arm_regime_roles"))
    s = table["per_seed"]
    assert s["0"]["drop"]["0"][tasks[0]] == pytest.approx(0.25) and "retrained" not in s["0"]
    assert s["1"]["drop"]["0"][tasks[0]] == pytest.approx(0.5)  # against its own 0.75, not the table's 1.0
    assert s["1"]["retrained"]["same_as_regimes_table"] is False and s["2"]["retrained"]["same_as_regimes_table"]
    assert table["same_roles"]["usage"]["matched"]["mean"] == pytest.approx(1.0)
    planned.clear()
    regime_roles.reproduce("fast", None, tmp_path / "results" / "rr.json", pretrained=path, progress=False)
    assert not planned  # resumed: nothing to run
    with pytest.raises(ValueError, match=r"seeds: got 4, expected an integer from 2 \(a spread across seeds\) to 3"):
        regime_roles.reproduce("fast", 4, tmp_path / "x.json", pretrained=path, progress=False)


def test_arm_robustness_plans_every_kind_and_seed_under_each_condition(tmp_path, monkeypatch):
    """reproduce arm-robustness: each condition for every policy and seed of the multitask table (and the
    expert where the starts move), on that table's evaluation episodes; a table's runs are kept."""
    from fdp_lite.pipeline import EVAL_SEED
    from fdp_lite.studies import robustness

    planned = {}
    monkeypatch.setattr(runner, "run_jobs", lambda jobs, *a, **k: planned.update(jobs))
    out = tmp_path / "results" / "robust.json"
    table = robustness.reproduce("course", 2, out, progress=False)
    kinds = len(robustness.KINDS)
    assert len(planned) == 2 * (kinds * len(robustness.CONDITIONS) + 1)
    noisy = [j for j in planned.values() if j.noise]
    assert {j.noise for j in noisy} == {0.01, 0.03} and {j.seed for j in noisy} == {EVAL_SEED, EVAL_SEED + 1000}
    shifted = [j for j in planned.values() if j.margin]
    assert len(shifted) == 2 * (kinds + 1) and sum(j.checkpoint is None for j in shifted) == 2  # the expert
    assert {j.episodes for j in planned.values()} == {robustness.EPISODES} and table["seeds_requested"] == 2
    name = next(iter(robustness.CONDITIONS))
    kept = {"seed": 0, "checkpoint": "data/checkpoints/arm_multitask/fdp_s0.pt", "tasks": {}, "mean_success": 0.5}
    table["conditions"][name]["rows"]["fdp"]["per_seed"] = [kept]
    out.write_text(json.dumps(table))
    planned.clear()
    again = robustness.reproduce("course", 2, out, progress=False)
    assert (name, "fdp", "seed 0") not in planned and again["conditions"][name]["rows"]["fdp"]["per_seed"] == [kept]
    with pytest.raises(ValueError, match=r"seeds: got 1, expected an integer from 2"):
        robustness.reproduce("course", 1, tmp_path / "results" / "x.json", progress=False)


def test_the_multitask_summary_gives_run_level_intervals_and_fdp_paired_by_seed():
    def run(seed, m):
        return {"seed": seed, "params": 10, "width": 8, "train_seconds": 1.0, "mean_success": m,
                "tasks": {"reach": {"successes": int(40 * m), "episodes": 40, "success_rate": m}}}

    data = {"policies": {"dp": {"per_seed": [run(0, 0.5), run(1, 0.7), run(2, 0.6)]},
                         "fdp": {"per_seed": [run(0, 0.6), run(1, 0.8), run(2, 0.75)]}}}
    multitask.summarize_policies(data)
    assert data["policies"]["fdp"]["across_runs"]["runs"] == 3 and data["seeds_run"] == [0, 1, 2]
    d = data["paired"]["fdp - dp"]
    assert d["mean"] == pytest.approx(0.1166667) and 0 < d["low"] < d["mean"] < d["high"]
    assert any(line.startswith("fdp - dp: +0.117") for line in multitask.lines(data))
