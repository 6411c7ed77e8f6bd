import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("FDP_INLINE_PLOTS", "0")
