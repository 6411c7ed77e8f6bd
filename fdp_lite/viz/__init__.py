"""Pictures for the course: rerun plots (`plots`) and meshcat 3D scenes (`scene3d`), with the
replays of either suite's episodes built on them (`replay`: recordings and offline pages;
`components`: each FDP component's plans and rollouts, `python -m fdp_lite render --components`).
Only the CLI and the notebooks import this package.

The rerun notebook widget fetches its viewer from the web unless RERUN_NOTEBOOK_ASSET is set
before rerun is imported; `plots` sets it (default "serve-local": the kernel serves the viewer on
localhost, see `plots`). Set it yourself before importing fdp_lite to choose otherwise.
"""
import importlib

from . import plots  # noqa: F401  (it sets RERUN_NOTEBOOK_ASSET before importing rerun)

__all__ = ["plots", "scene3d"]


def __getattr__(name):
    # scene3d pulls in meshcat (zmq, tornado); import it only when asked for.
    if name == "scene3d":
        return importlib.import_module(f"{__name__}.scene3d")
    raise AttributeError(f"module 'fdp_lite.viz' has no attribute {name!r}")
