"""The code stays clean under ruff (configured in pyproject.toml: pyflakes, pycodestyle, import
order, lines of at most 120 characters), the library, the tests and the notebooks alike."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_ruff_check_passes():
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise", "."],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, "ruff check found problems:\n" + proc.stdout + proc.stderr
