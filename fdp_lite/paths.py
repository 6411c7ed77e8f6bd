"""Where a run writes: everything under build/ (ignored by git)."""
import json
import os
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def build_dir(*parts):
    """build/<parts...> (created). FDP_BUILD_DIR overrides the root."""
    root = Path(os.environ.get("FDP_BUILD_DIR", REPO / "build"))
    path = root.joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path


def replace_atomically(path, write):
    """Call `write(tmp_path)`, then rename the temporary file onto `path`: a reader (or a run cut
    off half-way) sees the old file or the new one, never a half-written one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def write_json_atomic(path, obj, indent=1):
    """Write `obj` as JSON to `path` atomically (temp file + rename)."""
    return replace_atomically(path, lambda tmp: tmp.write_text(json.dumps(obj, indent=indent)))


def repo_relative(path):
    """`path` as the repository sees it: relative to the repository root when inside it, else as given."""
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)
