"""Every notebook runs top to bottom at the fast budget, through the course runner itself: as
committed (every exercise a stub: 'not attempted', and the notebook goes on with the reference
answers) and with the reference answers pasted into its exercise cells (`grade` passes, exit 0)."""
import json
import re
from concurrent.futures import ThreadPoolExecutor

import nbformat
import pytest

from fdp_lite.__main__ import main
from fdp_lite.course import notebooks
from fdp_lite.exercises._check import for_notebook
from fdp_lite.grade import exercise_cells, fill_solutions, grade, notebook_number

NOTEBOOK_LIMIT_S = 90


@pytest.mark.parametrize("path", notebooks(), ids=lambda p: p.stem)
def test_notebook_runs_as_committed_and_with_the_reference_answers(path, tmp_path, capsys):
    """Two runs side by side, one kernel per core (grade gives each its own build folder): the
    committed notebook (every exercise 'not attempted') and a copy with the reference answers
    pasted in, graded through the command (every exercise 'passed', exit code 0)."""
    filled = tmp_path / "filled" / path.name
    filled.parent.mkdir()
    nbformat.write(fill_solutions(nbformat.read(path, as_version=4)), filled)
    with ThreadPoolExecutor(2) as pool:
        as_committed = pool.submit(grade, path, "fast", out_dir=tmp_path)
        answered = pool.submit(main, ["grade", str(filled), "--json"])
        result, code = as_committed.result(), answered.result()
    assert result["status"] == "ok", result["error"]
    assert result["seconds"] < NOTEBOOK_LIMIT_S, f"{path.stem} took {result['seconds']} s"
    assert result["headline"], f"{path.stem} recorded no headline number (fdp_lite.report.headline)"
    assert result["exercises"] and {r["status"] for r in result["exercises"]} == {"not attempted"}, result
    assert not result["passed"]
    executed = nbformat.read(tmp_path / path.name, as_version=4)
    text = "".join(o.get("text", "") for c in executed.cells if c.cell_type == "code" for o in c.outputs)
    assert text.count("[not attempted yet] exercise") == len(result["exercises"])
    with_answers = json.loads(capsys.readouterr().out)
    assert [r["status"] for r in with_answers["exercises"]] == ["passed"] * len(result["exercises"]), with_answers
    assert code == 0 and with_answers["status"] == "ok"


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


def test_grade_exits_1_on_a_committed_notebook(capsys):
    assert main(["grade", str(notebooks("00")[0])]) == 1
    assert "not attempted" in capsys.readouterr().out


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


def test_only_selects_and_rejects(tmp_path):
    _write(tmp_path, "01_a.ipynb", ["x = 1"])
    _write(tmp_path, "02_b.ipynb", ["x = 1"])
    assert [p.stem for p in notebooks("02", tmp_path)] == ["02_b"]
    with pytest.raises(ValueError, match=r"only: got '7', expected a prefix of one of: 01_a, 02_b"):
        notebooks("7", tmp_path)


def test_a_saved_notebook_with_inline_plots_stays_small_at_the_default_viewer_asset(tmp_path):
    """JupyterLab's default here: rerun's viewer served by the kernel on localhost, so a saved notebook holds
    only references (RERUN_NOTEBOOK_ASSET=inline would embed ~23 MB per plot: 03 measured 231 MB)."""
    from fdp_lite.course import run_notebook

    path = notebooks("03")[0]
    record = run_notebook(path, "fast", out_dir=tmp_path, inline_plots=True,
                          env={"FDP_BUILD_DIR": str(tmp_path / "build"), "RERUN_NOTEBOOK_ASSET": "serve-local"})
    assert record["status"] == "ok", record["error"]
    executed = nbformat.read(tmp_path / path.name, as_version=4)
    widgets = [o for c in executed.cells if c.cell_type == "code" for o in c.outputs
               if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
    assert len(widgets) >= 5, "expected the rerun viewers as widgets in the saved notebook"
    size = (tmp_path / path.name).stat().st_size
    assert size < 5e6, f"saved notebook 03 is {size / 1e6:.1f} MB"


def test_course_exports_self_contained_html_pages(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    assert main(["course", "--budget", "fast", "--only", "00"]) == 0
    page = tmp_path / "build" / "html" / "00_tools_tour.html"
    assert str(page.parent) in capsys.readouterr().out
    text = page.read_text()
    assert text.count("<iframe srcdoc=") >= 1, "the meshcat scene is not inline"
    outside = re.findall(r'(?:src|href)="(https?://[^"]+)"', text)
    assert not outside, f"the page loads from the network: {outside[:5]}"


def test_install_jupyter_settings_turns_off_news_and_update_checks(tmp_path):
    from fdp_lite.course import install_jupyter_settings

    written = install_jupyter_settings(tmp_path)
    server = json.loads((tmp_path / "etc/jupyter/jupyter_server_config.d/fdp_course.json").read_text())
    lab = json.loads((tmp_path / "share/jupyter/lab/settings/overrides.json").read_text())
    assert len(written) == 2 and server["LabApp"]["news_url"] is None
    assert server["LabApp"]["check_for_updates_class"].endswith("NeverCheckForUpdate")
    assert lab["@jupyterlab/apputils-extension:notification"] == {"fetchNews": "false", "checkForUpdates": False}
