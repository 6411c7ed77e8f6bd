"""fdp_lite.paths: an output path is checked before any work (every command that writes), and a
temporary file left by a process killed mid-write is cleaned up by the next write."""
import json
import os
import subprocess
import sys

import pytest

from fdp_lite.__main__ import main
from fdp_lite.paths import check_writable, write_json_atomic


@pytest.fixture
def unwritable(tmp_path):
    """A folder path no one can create, root included: its parent is a file."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    return blocker / "out"


def test_check_writable_names_the_path_and_the_reason(unwritable, tmp_path):
    with pytest.raises(ValueError, match=r"out: cannot write to '.*a-file/out' \('.*a-file' is a file, expected a "
                                         r"folder\)"):
        check_writable(unwritable / "x.pt")
    with pytest.raises(ValueError, match=r"--video: cannot write to '.*a-file/out' \('.*a-file' is a file"):
        check_writable(unwritable, "--video", folder=True)
    with pytest.raises(ValueError, match=r"out: got '.*', a folder, expected a file path"):
        check_writable(tmp_path)
    assert check_writable(tmp_path / "new" / "x.pt") == tmp_path / "new" / "x.pt"
    assert not list((tmp_path / "new").iterdir())  # the probe removed


def test_every_command_that_writes_checks_its_output_before_any_work(unwritable, tmp_path, capsys, monkeypatch,
                                                                    trained):
    """Each fails at once with one line naming the path (no demonstrations collected, no environment
    built, no job run), exit code 2."""
    monkeypatch.setenv("FDP_BUILD_DIR", str(tmp_path / "build"))
    commands = {
        "collect": ["collect", "--task", "reach", "--episodes", "1", "--out", str(unwritable / "d.npz")],
        "train": ["train", "--tasks", "reach", "--policy", "dp", "--budget", "fast", "--out", str(unwritable / "c.pt")],
        "adapt": ["adapt", "--checkpoint", str(trained["fdp"]), "--strategy", "router", "--tasks", "place-low",
                  "--budget", "fast", "--out", str(unwritable / "a.pt")],
        "reproduce": ["reproduce", "arm-multitask", "--budget", "fast", "--out", str(unwritable / "t.json")],
        "eval --video": ["eval", "--checkpoint", "expert", "--tasks", "reach", "--episodes", "1", "--video",
                         str(unwritable)],
    }
    for name, argv in commands.items():
        with pytest.raises(SystemExit) as err:
            main(argv)
        lines = capsys.readouterr().err.strip().splitlines()
        assert err.value.code == 2 and "cannot write to" in lines[-1] and "a-file/out" in lines[-1], (name, lines)
    assert not (tmp_path / "build" / "demos").exists() or not list((tmp_path / "build" / "demos").iterdir())


def test_a_temporary_file_of_a_killed_writer_is_removed_by_the_next_write(tmp_path):
    target = tmp_path / "table.json"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".table.json.{int(dead.stdout)}.tmp"  # a process that is gone
    stale.write_text('{"cut": ')
    live = tmp_path / f".table.json.{os.getppid()}.tmp"        # a live process's write in progress
    live.write_text("{")
    write_json_atomic(target, {"ok": 1})
    assert json.loads(target.read_text()) == {"ok": 1} and not stale.exists() and live.exists()
