"""Demonstrations: in memory and on disk (`demos`), collected from the suites' scripted experts
(`collection`), and cut into Diffusion Policy's windows (`windows`).

None of it imports dm_control or MetaWorld: collecting builds the environments through the
suite (`fdp_lite.envs`), which imports them when the first environment is made.
"""
from .collection import collect, record_episode  # noqa: F401
from .demos import FORMAT, FORMAT_VERSION, Demos, as_demos, concat, load_demos, save_demos  # noqa: F401
from .windows import SequenceDataset, window_episode, window_indices  # noqa: F401

__all__ = ["FORMAT", "FORMAT_VERSION", "Demos", "as_demos", "concat", "load_demos", "save_demos",
           "SequenceDataset", "window_episode", "window_indices", "collect", "record_episode"]
