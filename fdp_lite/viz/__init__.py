"""Pictures for the course: rerun plots (`plots`) and meshcat 3D scenes (`scene3d`), with the
arm-task replays built on them (`replay`: recordings and offline pages; `components`: each FDP
component's plans and rollouts; `commands`: `python -m fdp_lite render`). Only the CLI and the
notebooks import this package.

The rerun notebook widget fetches its viewer from the web unless RERUN_NOTEBOOK_ASSET is set
before rerun is imported, so it is set here (to "inline": the viewer travels inside the notebook
and works offline). Set it yourself before importing fdp_lite to choose otherwise.
"""
import importlib
import os

os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")

from . import plots  # noqa: E402,F401  (rerun is imported only after the variable is set)

__all__ = ["plots", "scene3d"]


def __getattr__(name):
    # scene3d pulls in meshcat (zmq, tornado); import it only when asked for.
    if name == "scene3d":
        return importlib.import_module(f"{__name__}.scene3d")
    raise AttributeError(f"module 'fdp_lite.viz' has no attribute {name!r}")
