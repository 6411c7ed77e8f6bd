"""The course command's edges: a --dir without notebooks, a kernel that dies, the user's Jupyter settings."""
import json
from functools import partial

import nbformat
import pytest

from fdp_lite import course
from fdp_lite.cli import main

DYING = ["x = 1", "import os; os._exit(1)", "y = 2"]
DIED = "cell 1 (`import os; os._exit(1)`): the kernel died (DeadKernelError: Kernel died)"
LAB = "share/jupyter/lab/settings/overrides.json"
SERVER = "etc/jupyter/jupyter_server_config.d/fdp_course.json"
NOTIFICATION = "@jupyterlab/apputils-extension:notification"


def _write(directory, name, sources):
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(s) for s in sources])
    nbformat.write(nb, directory / name)


@pytest.fixture
def build(tmp_path, monkeypatch):
    """The build folder, in tmp_path; the Jupyter settings go to tmp_path/venv, not this venv."""
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    monkeypatch.setattr(course, "install_jupyter_settings", partial(course.install_jupyter_settings, tmp_path / "venv"))
    return tmp_path / "build"


@pytest.mark.parametrize("folder", ["missing", "empty"])
def test_a_dir_without_notebooks_is_a_usage_error_before_anything_runs(tmp_path, build, capsys, folder):
    (tmp_path / "empty").mkdir()
    _write(tmp_path / "empty", "notes.ipynb", ["x = 1"])  # not named NN_*.ipynb
    summary = build / "course_summary.json"
    summary.parent.mkdir()
    summary.write_text('{"budget": "fast", "notebooks": ["the last run"]}')
    with pytest.raises(SystemExit) as e:
        main(["course", "--budget", "fast", "--dir", str(tmp_path / folder)])
    assert e.value.code == 2
    assert (f"error: --dir: got '{tmp_path / folder}', expected a folder with the course's notebooks (NN_*.ipynb)"
            in capsys.readouterr().err)
    assert summary.read_text() == '{"budget": "fast", "notebooks": ["the last run"]}'
    assert not (tmp_path / "venv").exists()


def test_a_dead_kernel_fails_its_notebook_and_the_others_still_run(tmp_path, build, capsys):
    _write(tmp_path, "01_dies.ipynb", DYING)
    _write(tmp_path, "02_good.ipynb", ["print('still ran')"])
    assert main(["course", "--budget", "fast", "--dir", str(tmp_path)]) == 1
    assert f"01_dies: {DIED}" in capsys.readouterr().out
    records = json.loads((build / "course_summary.json").read_text())["notebooks"]
    assert [(r["notebook"], r["status"], r["error"]) for r in records] == [("01_dies", "FAILED", DIED),
                                                                          ("02_good", "ok", "")]
    good = nbformat.read(build / "notebooks" / "02_good.ipynb", as_version=4)
    assert good.cells[0].outputs[0]["text"] == "still ran\n"
    assert (build / "html" / "01_dies.html").exists() and (build / "html" / "02_good.html").exists()


def test_grade_reports_a_dead_kernel_as_a_failed_run(tmp_path, build, capsys):
    _write(tmp_path, "99_dies.ipynb", DYING)
    assert main(["grade", str(tmp_path / "99_dies.ipynb")]) == 1
    assert f"the notebook failed at {DIED}" in capsys.readouterr().out


def test_grade_writes_the_executed_notebook_into_a_folder_it_makes(tmp_path, build):
    from fdp_lite.grade import grade

    _write(tmp_path, "99_fine.ipynb", ["print('ran')"])
    grade(tmp_path / "99_fine.ipynb", out_dir=tmp_path / "not" / "yet")
    executed = nbformat.read(tmp_path / "not" / "yet" / "99_fine.ipynb", as_version=4)
    assert executed.cells[0].outputs[0]["text"] == "ran\n"


def test_install_jupyter_settings_merges_into_the_users_files_and_twice_is_once(tmp_path):
    lab, server = tmp_path / LAB, tmp_path / SERVER
    lab.parent.mkdir(parents=True)
    server.parent.mkdir(parents=True)
    lab.write_text(json.dumps({"@jupyterlab/apputils-extension:themes": {"theme": "JupyterLab Dark"},
                               NOTIFICATION: {"doNotDisturbMode": True, "checkForUpdates": True}}))
    server.write_text(json.dumps({"LabApp": {"collaborative": True}, "ServerApp": {"port": 9999}}))
    assert course.install_jupyter_settings(tmp_path) == [server, lab]
    assert json.loads(lab.read_text()) == {
        "@jupyterlab/apputils-extension:themes": {"theme": "JupyterLab Dark"},
        NOTIFICATION: {"doNotDisturbMode": True, "checkForUpdates": False, "fetchNews": "false"}}
    assert json.loads(server.read_text()) == {
        "LabApp": {"collaborative": True, "news_url": None,
                   "check_for_updates_class": "jupyterlab.handlers.announcements.NeverCheckForUpdate"},
        "ServerApp": {"port": 9999}}
    once = lab.read_bytes(), server.read_bytes()
    course.install_jupyter_settings(tmp_path)
    assert (lab.read_bytes(), server.read_bytes()) == once
    assert sorted(p.name for p in lab.parent.iterdir()) == ["overrides.json"]  # no temporary file left


@pytest.mark.parametrize("text", ["{not json", "[1, 2]"])
def test_install_jupyter_settings_leaves_a_file_that_is_no_json_object_alone(tmp_path, capsys, text):
    lab = tmp_path / LAB
    lab.parent.mkdir(parents=True)
    lab.write_text(text)
    assert course.install_jupyter_settings(tmp_path) == [tmp_path / SERVER]
    assert lab.read_text() == text
    err = capsys.readouterr().err
    assert err.startswith(f"warning: {lab}: expected a JSON object (") and err.count("\n") == 1
    assert "left as it is, without the course's settings" in err
