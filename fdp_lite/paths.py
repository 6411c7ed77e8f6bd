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


def check_writable(path, name="out", folder=False):
    """`path` (a file to write, or with `folder` a folder to write into) as a Path, checked before any
    work: its folder created and a probe file written and removed there; else a ValueError naming
    `name` and what the system said."""
    path = Path(path).expanduser()
    where = path if folder else path.parent
    if not folder and path.is_dir():
        raise ValueError(f"{name}: got {str(path)!r}, a folder, expected a file path")
    blocking = next((p for p in [where, *where.parents] if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise ValueError(f"{name}: cannot write to {str(where)!r} ({str(blocking)!r} is a file, expected a folder)")
    try:
        where.mkdir(parents=True, exist_ok=True)
        probe = where / f".write-probe.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"{name}: cannot write to {str(where)!r} ({e.strerror or e})") from None
    return path


def _alive(pid):
    try:
        os.kill(pid, 0)  # no signal: only whether it exists (PermissionError: another user's, alive)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def remove_stale_temporaries(path):
    """Remove the temporary files `replace_atomically` left beside `path` in processes that are gone
    (killed mid-write); a live process's file is its write in progress, and stays."""
    for tmp in Path(path).parent.glob(f".{Path(path).name}.*.tmp"):
        pid = tmp.name[len(Path(path).name) + 2:-len(".tmp")]
        if pid.isdigit() and not _alive(int(pid)):
            tmp.unlink(missing_ok=True)


def replace_atomically(path, write):
    """Call `write(tmp_path)`, then rename the temporary file onto `path`: a reader (or a run cut
    off half-way) sees the old file or the new one, never a half-written one. The temporary file
    of a process killed mid-write is removed by the next write to `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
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
