"""Every notebook runs top to bottom at the fast budget, through the course runner itself."""
import nbformat
import pytest

from fdp_lite.__main__ import main
from fdp_lite.course import notebooks, run_notebook

NOTEBOOK_LIMIT_S = 90


@pytest.mark.parametrize("path", notebooks(), ids=lambda p: p.stem)
def test_notebook_runs_at_fast_budget(path, tmp_path):
    record = run_notebook(path, "fast", out_dir=tmp_path)
    assert record["status"] == "ok", record["error"]
    assert record["seconds"] < NOTEBOOK_LIMIT_S, f"{path.stem} took {record['seconds']} s"
    assert record["headline"], f"{path.stem} recorded no headline number (fdp_lite.report.headline)"
    executed = nbformat.read(tmp_path / path.name, as_version=4)
    assert any(c.get("outputs") for c in executed.cells if c.cell_type == "code")


def test_notebooks_are_committed_clean():
    for path in notebooks():
        nb = nbformat.read(path, as_version=4)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert not any(c.outputs or c.execution_count for c in code), f"{path.name} has outputs"
        assert "parameters" in code[0].metadata.get("tags", []), (
            f"{path.name}: first code cell is not tagged parameters")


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
