import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("FDP_INLINE_PLOTS", "0")
# The tests run many tiny tensor ops: on a small (often shared) CPU, thread hand-offs cost more
# than they save, and with another process on a core they can cost 20-50x.
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    """The tests' tiny checkpoints (fast budget: 3 demonstrations per task, 20 steps), trained once
    per session: a multitask FDP and DP on the arm tasks reach + stack, a single-task FDP on reach,
    and a multitask FDP on two MetaWorld tasks. Tests read them and write elsewhere."""
    from fdp_lite.pipeline import train_policy

    root = tmp_path_factory.mktemp("trained")
    jobs = {"fdp": ("reach,stack", "fdp"), "dp": ("reach,stack", "dp"), "single": ("reach", "fdp"),
            "metaworld_fdp": ("door-open,drawer-open", "fdp")}
    return {name: Path(train_policy(tasks, kind, "fast", seed=0, out=root / f"{name}.pt", progress=False)["checkpoint"])
            for name, (tasks, kind) in jobs.items()}
