"""Demonstrations: in memory and on disk (`demos`), collected from the scripted experts
(`collection`), and cut into Diffusion Policy's windows (`windows`).

`demos` and `windows` need only numpy and torch; `collection` runs the arm tasks (dm_control), so
it is imported when first asked for.
"""
from .demos import FORMAT, FORMAT_VERSION, Demos, as_demos, concat, load_demos, save_demos  # noqa: F401
from .windows import SequenceDataset, window_episode, window_indices  # noqa: F401

__all__ = ["FORMAT", "FORMAT_VERSION", "Demos", "as_demos", "concat", "load_demos", "save_demos",
           "SequenceDataset", "window_episode", "window_indices", "collect", "record_episode"]


def __getattr__(name):
    # collection imports the arm tasks (dm_control): only when asked for
    if name in ("collect", "record_episode"):
        import importlib
        return getattr(importlib.import_module(f"{__name__}.collection"), name)
    raise AttributeError(f"module 'fdp_lite.data' has no attribute {name!r}")
