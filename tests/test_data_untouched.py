"""Last of the session: no test and no fast run wrote under data/ (the committed results tables and
checkpoints are written only by the commands that made them)."""
import pytest
from conftest import data_files


@pytest.mark.last
def test_the_session_left_data_as_it_found_it(data_at_start):
    now = data_files()
    changed = sorted(p for p in set(now) | set(data_at_start) if now.get(p) != data_at_start.get(p))
    assert not changed, f"tests changed files under data/: {changed[:10]}"
