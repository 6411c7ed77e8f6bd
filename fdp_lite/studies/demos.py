"""`reproduce arm-demos`: FDP and DP trained on 10, 25, 50, 100 demonstrations per task (and the
budget's own count: `reproduce arm-multitask`'s seed-0 FDP and DP, not trained again), one
training run each (seed 0), scored as `reproduce arm-components` scores its rows."""
from ..envs import suite as get_suite
from .components import lines, run_rows  # noqa: F401  (the same summary lines)

DEMO_COUNTS = (10, 25, 50, 100)
KINDS = ("fdp", "dp")


def reproduce(budget="course", out=None, pretrained=None, jobs_at_once=2, progress=True, command=None,
              executor="local", address=None, overwrite=False):
    own = get_suite("arm").budget[budget]["demos"]
    rows = {f"{kind}, {n} demos": (kind, None if n == own else {"demos": n})
            for kind in KINDS for n in DEMO_COUNTS + (own,)}
    return run_rows("arm-demos", rows, budget, out, pretrained, jobs_at_once, progress, command, executor, address,
                    overwrite=overwrite)

