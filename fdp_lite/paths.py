"""Where a run writes: everything under build/ (ignored by git)."""
import os
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def build_dir(*parts):
    """build/<parts...> (created). FDP_BUILD_DIR overrides the root."""
    root = Path(os.environ.get("FDP_BUILD_DIR", REPO / "build"))
    path = root.joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path
