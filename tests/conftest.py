import os

import torch

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("FDP_INLINE_PLOTS", "0")
# The tests run many tiny tensor ops: on a small (often shared) CPU, thread hand-offs cost more
# than they save, and with another process on a core they can cost 20-50x.
torch.set_num_threads(1)
