"""Every notebook runs top to bottom at the fast budget, through the course runner itself, as committed
(every exercise a stub: 'not attempted', and the notebook goes on with the reference answers; `grade`
exits 1), each check also grading the course's reference answer on the notebook's own arguments
(`--check-references`: all pass). Every exercise cell with the reference answers pasted in defines
answers that pass their checks, and notebook 00 with them pasted in passes `grade` (exit 0). Each
run is made once per session (tests/notebook_runs.py); the tests on what a run leaves (its exported
page, its saved size with inline plots) read those runs."""
import json
import re

import nbformat
import pytest

from fdp_lite.__main__ import main
from fdp_lite.course import export_html, notebooks
from fdp_lite.exercises._check import REGISTRY, for_notebook
from fdp_lite.grade import exercise_cells, fill_solutions, notebook_number

# the fast budget's promise: seconds per notebook (here 3-24 s each, two kernels side by side on 2 cores)
NOTEBOOK_LIMIT_S = 60


@pytest.mark.parametrize("path", [pytest.param(p, marks=pytest.mark.notebook_run(p.stem)) for p in notebooks()],
                         ids=lambda p: p.stem)
def test_notebook_runs_as_committed_and_its_reference_answers_pass_in_it(path, notebook_runs):
    """The committed notebook through `python -m fdp_lite grade --check-references`: every exercise 'not
    attempted' (in the notebook's output and in the command's table; exit code 1), and at each check the
    course's reference answer, given the notebook's own arguments, passes."""
    runs = notebook_runs.get(path.stem)
    result = runs.committed.result
    assert result["status"] == "ok", result["error"]
    assert result["seconds"] < NOTEBOOK_LIMIT_S, f"{path.stem} took {result['seconds']} s"
    assert result["headline"], f"{path.stem} recorded no headline number (fdp_lite.report.headline)"
    assert result["exercises"] and {r["status"] for r in result["exercises"]} == {"not attempted"}, result
    assert not result["passed"]
    assert runs.committed.output_text().count("[not attempted yet] exercise") == len(result["exercises"])
    rows = [line for line in runs.committed.out.splitlines() if "not attempted" in line]
    assert runs.committed.code == 1 and len(rows) == len(result["exercises"]), runs.committed.out
    assert all(r["exercise"] in line and "passed" in line for r, line in zip(result["exercises"], rows)), (
        runs.committed.out)  # the reference column
    wrong = {r["exercise"]: r["reference"] for r in result["exercises"] if r["reference"]["status"] != "passed"}
    assert not wrong, f"{path.stem}: reference answers that do not pass in the notebook: {wrong}"


@pytest.mark.notebook_run("00_tools_tour")
def test_a_notebook_with_the_reference_answers_pasted_in_passes_grade(notebook_runs):
    """Notebook 00 with its exercise cells filled by `fill_solutions`, up to its last check, through
    `python -m fdp_lite grade --json`: every exercise 'passed', exit code 0."""
    runs = notebook_runs.get("00_tools_tour")
    with_answers = json.loads(runs.answered.out)
    assert [r["status"] for r in with_answers["exercises"]] == ["passed"] * len(runs.committed.result["exercises"])
    assert runs.answered.code == 0 and with_answers["status"] == "ok", with_answers


@pytest.mark.parametrize("path", notebooks(), ids=lambda p: p.stem)
def test_each_pasted_exercise_cell_defines_answers_that_pass(path):
    """What `fill_solutions` pastes into each exercise cell (the reference's source and the imports it
    needs), run on its own: it defines the exercise's functions, and each passes its check."""
    nb = fill_solutions(nbformat.read(path, as_version=4))
    for cell, names in exercise_cells(nb):
        namespace = {}
        exec(compile(cell.source, f"{path.stem} exercise cell", "exec"), namespace)
        for name in names:
            check = REGISTRY[name]
            assert check(namespace[name], strict=True) is namespace[name]


def test_notebooks_are_committed_clean_with_stubs():
    for path in notebooks():
        nb = nbformat.read(path, as_version=4)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert not any(c.outputs or c.execution_count for c in code), f"{path.name} has outputs"
        assert "parameters" in code[0].metadata.get("tags", []), (
            f"{path.name}: first code cell is not tagged parameters")
        names = [n for _, names in exercise_cells(nb) for n in names]
        assert names == [e.name for e in for_notebook(notebook_number(path))], f"{path.name}: {names}"
        for cell, _ in exercise_cells(nb):
            assert "raise NotImplementedError" in cell.source, f"{path.name}: an exercise cell ships an answer"


def test_every_notebook_has_the_same_notation_box():
    boxes = {}
    for path in notebooks():
        cells = [c.source for c in nbformat.read(path, as_version=4).cells
                 if c.cell_type == "markdown" and c.source.startswith("> **Notation")]
        assert len(cells) == 1, f"{path.name}: {len(cells)} notation boxes"
        boxes[path.name] = cells[0]
    assert len(set(boxes.values())) == 1, "the notation boxes differ"
    assert "**K** is the number of FDP components" in next(iter(boxes.values()))


def _write(directory, name, sources):
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(s) for s in sources])
    nbformat.write(nb, directory / name)


def test_a_failing_notebook_names_its_cell_and_fails_the_command(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    _write(tmp_path, "01_good.ipynb", ["x = 1"])
    _write(tmp_path, "02_bad.ipynb", ["x = 1", "y = 2", "raise RuntimeError('boom')"])
    assert main(["course", "--budget", "fast", "--dir", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "02_bad: cell 2 (`raise RuntimeError('boom')`): RuntimeError: boom" in out
    assert "01_good" in out and "FAILED" in out


def test_course_exports_every_executed_notebook_as_an_html_page(tmp_path, capsys, monkeypatch):
    """The command's part: each executed notebook exported to build/html/ (the folder printed), exit 0
    when every notebook ran; what a page holds is checked on notebook 00's below."""
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    _write(tmp_path, "01_a.ipynb", ["print('hello')"])
    assert main(["course", "--budget", "fast", "--dir", str(tmp_path)]) == 0
    page = tmp_path / "build" / "html" / "01_a.html"
    assert str(page.parent) in capsys.readouterr().out
    assert "hello" in page.read_text()


def test_only_selects_and_rejects(tmp_path):
    _write(tmp_path, "01_a.ipynb", ["x = 1"])
    _write(tmp_path, "02_b.ipynb", ["x = 1"])
    assert [p.stem for p in notebooks("02", tmp_path)] == ["02_b"]
    with pytest.raises(ValueError, match=r"only: got '7', expected a prefix of one of: 01_a, 02_b"):
        notebooks("7", tmp_path)


@pytest.mark.notebook_run("03_fdp_router_2d")
def test_a_saved_notebook_with_inline_plots_stays_small_at_the_default_viewer_asset(notebook_runs):
    """JupyterLab's default here: rerun's viewer served by the kernel on localhost, so a saved notebook holds
    only references (RERUN_NOTEBOOK_ASSET=inline would embed ~23 MB per plot: 03 measured 231 MB). Notebook
    03's committed run keeps its plots inline at that asset (tests/notebook_runs.py)."""
    run = notebook_runs.get("03_fdp_router_2d").committed
    assert run.result["status"] == "ok", run.result["error"]
    saved = nbformat.read(run.executed, as_version=4)
    widgets = [o for c in saved.cells if c.cell_type == "code" for o in c.outputs
               if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
    assert len(widgets) >= 5, "expected the rerun viewers as widgets in the saved notebook"
    size = run.executed.stat().st_size
    assert size < 5e6, f"saved notebook 03 is {size / 1e6:.1f} MB"


@pytest.mark.notebook_run("00_tools_tour")
def test_an_exported_page_is_self_contained(tmp_path, notebook_runs):
    """Notebook 00's executed notebook as `course` exports it: its meshcat scene inline, nothing loaded
    from the network."""
    run = notebook_runs.get("00_tools_tour").committed
    assert run.result["status"] == "ok", run.result["error"]
    text = export_html(run.executed, tmp_path).read_text()
    assert text.count("<iframe srcdoc=") >= 1, "the meshcat scene is not inline"
    outside = re.findall(r'(?:src|href)="(https?://[^"]+)"', text)
    assert not outside, f"the page loads from the network: {outside[:5]}"


def test_every_notebook_ends_with_what_the_learner_can_now_do_and_links_the_cheatsheet():
    for path in notebooks():
        cells = nbformat.read(path, as_version=4).cells
        assert cells[-1].cell_type == "markdown" and cells[-1].source.startswith("## You can now"), path.name
        assert cells[-1].source.count("\n- ") >= 3, f"{path.name}: fewer than three things the learner can now do"
    assert "(cheatsheet.md)" in cells[1].source and (path.parent / "cheatsheet.md").exists()


def test_every_figure_a_notebook_shows_exists_and_an_exported_page_embeds_it(tmp_path):
    """The markdown's figures (notebooks/figures/*.svg) exist, parse as SVG, and `course`'s HTML export
    puts them in the page (no link to a file beside it)."""
    import xml.dom.minidom

    used = {}
    for path in notebooks():
        for cell in nbformat.read(path, as_version=4).cells:
            if cell.cell_type == "markdown":
                used.update({m: path for m in re.findall(r"\]\((figures/[^)]+\.svg)\)", cell.source)})
    assert len(used) >= 3, used
    for fig, path in used.items():
        assert (path.parent / fig).exists(), f"{path.name} shows {fig}, which is not there"
        assert xml.dom.minidom.parse(str(path.parent / fig)).documentElement.tagName == "svg"
    fig, path = next(iter(used.items()))
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell(f"![a figure]({fig})")])
    nbformat.write(nb, tmp_path / "figure.ipynb")
    text = export_html(tmp_path / "figure.ipynb", tmp_path).read_text()
    assert f'src="{fig}"' not in text and "data:image/svg+xml" in text


def test_the_course_index_lists_every_notebook_with_its_objectives_time_and_page(tmp_path):
    from fdp_lite.course import notebook_outline, write_index

    records = [{"notebook": p.stem, "seconds": 60.0 * (i + 1), "status": "ok", "html": str(tmp_path / f"{p.stem}.html")}
               for i, p in enumerate(notebooks())]
    text = write_index(records, "course", tmp_path).read_text()
    for r in records:
        title, goals = notebook_outline(next(p for p in notebooks() if p.stem == r["notebook"]))
        assert f'<a href="{r["notebook"]}.html">' in text and len(goals) >= 3, r["notebook"]
    assert "<code>mj_step</code>" in text and f"{len(records):.1f} min" in text and "https://" not in text


def test_install_jupyter_settings_turns_off_news_and_update_checks(tmp_path):
    from fdp_lite.course import install_jupyter_settings

    written = install_jupyter_settings(tmp_path)
    server = json.loads((tmp_path / "etc/jupyter/jupyter_server_config.d/fdp_course.json").read_text())
    lab = json.loads((tmp_path / "share/jupyter/lab/settings/overrides.json").read_text())
    assert len(written) == 2 and server["LabApp"]["news_url"] is None
    assert server["LabApp"]["check_for_updates_class"].endswith("NeverCheckForUpdate")
    assert lab["@jupyterlab/apputils-extension:notification"] == {"fetchNews": "false", "checkForUpdates": False}


def test_every_notebook_states_the_run_time_the_course_runner_measured():
    """Each notebook's first cell states its run time at the course budget, as the last whole-course run
    of `python -m fdp_lite course --record-times` measured it (data/course_times.json)."""
    from fdp_lite.course import TIMES, TIMES_COMMAND, run_time_text, stated_run_time

    times = json.loads(TIMES.read_text())
    assert times["command"] == TIMES_COMMAND and times["budget"] == "course"
    assert sorted(times["notebooks"]) == [p.stem for p in notebooks()]
    for path in notebooks():
        measured = times["notebooks"][path.stem]
        assert measured["stated"] == run_time_text(measured["seconds"])
        assert stated_run_time(path) == measured["stated"], (
            f"{path.name} states {stated_run_time(path)!r}; the course ran it in {measured['seconds']} s")


def test_run_times_are_stated_in_minutes_and_recorded_only_from_a_whole_course_run(tmp_path):
    from fdp_lite.course import record_times, run_course, run_time_text, stale_run_times

    assert [run_time_text(s) for s in (0, 29.9, 30, 89.9, 90, 600)] == [
        "under 1 min", "under 1 min", "about 1 min", "about 1 min", "about 2 min", "about 10 min"]
    records = [{"notebook": "00_a", "seconds": 40.0}, {"notebook": "01_b", "seconds": 150.0}]
    written = json.loads(open(record_times(records, tmp_path / "times.json")).read())
    assert written["total_seconds"] == 190.0 and written["notebooks"]["01_b"] == {"seconds": 150.0,
                                                                                  "stated": "about 3 min"}
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("# 00 · A\n\n**Run time:** about 2 min at ...")])
    nbformat.write(nb, tmp_path / "00_a.ipynb")
    assert stale_run_times([{"notebook": "00_a", "seconds": 100.0, "status": "ok"}], tmp_path) == []
    assert stale_run_times([{"notebook": "00_a", "seconds": 100.0, "status": "FAILED"}], tmp_path) == []
    (line,) = stale_run_times([{"notebook": "00_a", "seconds": 40.0, "status": "ok"}], tmp_path)
    assert line.startswith("00_a: states 'about 2 min', took 40 s this run (about 1 min;")
    for kwargs in ({"budget": "fast"}, {"only": "00"}, {"directory": tmp_path}):
        with pytest.raises(ValueError, match="--record-times"):
            run_course(**{"budget": "course", **kwargs}, record=True)
