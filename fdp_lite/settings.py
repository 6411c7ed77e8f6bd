"""Typed run settings, validated once where they are built.

`Recipe`: how actions, observations and the diffusion target are represented (the recipe study's
knobs). `TrainSettings`: how long and how one run trains (the budget row, and what a study row
changes). A suite (`fdp_lite.envs.Suite`) holds its default recipe and budget tables and builds
both from them; a study row's change (e.g. dict(action="joint_rel", steps=8000)) is split between
the two by `split_change`.
"""
from dataclasses import asdict, dataclass, fields, replace

# evaluation episodes per task at most: each plays in an environment of its own, all in lockstep (an
# arm environment takes ~60 ms to build and a few MB; the course's largest evaluation is 100)
MAX_EPISODES = 1000
PREDICTIONS = ("sample", "epsilon")
ACTIONS = ("joint_abs", "joint_rel", "ee_abs", "ee_rel", "delta")
OBS = ("all", "absolute", "no_goal")
GRIPPERS = ("raw", "binary")
TRAIN_MODES = ("fp32", "fused", "bf16", "compile-bf16", "auto")  # fdp_lite.train explains each
LATER = ("router", "expert_mode")  # TrainSettings fields added after the first committed tables
ROUTERS = ("softmax", "uniform")  # FDP's router: learned, or frozen at 1/K (fdp_lite.policies.fdp.Router)


def _choice(name, value, allowed):
    if value not in allowed:
        raise ValueError(f"recipe {name}: got {value!r}, expected one of {', '.join(allowed)}")


def _int(name, value, low, what="settings"):
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{what} {name}: got {value!r}, expected an integer >= {low}")


@dataclass(frozen=True)
class Recipe:
    """How one policy represents its data:

    prediction  "sample" (the clean chunk x0) or "epsilon" (the noise)
    action      "joint_abs" (absolute arm joint targets, the paper's), "joint_rel" (minus the current
                joints), "ee_abs" / "ee_rel" (pinch-site position + hand yaw, absolute or minus the
                current hand pose, executed through the arm's IK controller), or MetaWorld's "delta"
                (the hand's position change: relative already)
    obs         "all", "absolute" (the arm observation without the object-minus-hand positions) or
                "no_goal" (MetaWorld's without the goal position, which names the task all but outright)
    gripper     "raw" (the sampled command) or "binary" (snapped to -1 / +1)
    balance     draw each task's windows in equal share (else windows uniformly)
    settle      expert steps recorded past each demonstration's success (the goal reached and held)
    """
    prediction: str = "sample"
    action: str = "joint_rel"
    obs: str = "all"
    gripper: str = "raw"
    balance: bool = True
    settle: int = 0

    def __post_init__(self):
        _choice("prediction", self.prediction, PREDICTIONS)
        _choice("action", self.action, ACTIONS)
        _choice("obs", self.obs, OBS)
        _choice("gripper", self.gripper, GRIPPERS)
        if not isinstance(self.balance, bool):
            raise ValueError(f"recipe balance: got {self.balance!r}, expected True or False")
        _int("settle", self.settle, 0, "recipe")

    def to_dict(self):
        return asdict(self)

    def replace(self, **changes):
        return replace(self, **changes)


@dataclass(frozen=True)
class TrainSettings:
    """One run's training: demonstrations per task, gradient steps, batch, learning rate,
    validation-MSE measurements along the way, the training mode (TRAIN_MODES), and FDP's component
    width, number of components and router (ROUTERS; None: the course policy's, `fdp_lite.pipeline.POLICY`,
    a learned softmax router); `expert_mode`: demonstrations of the expert's way `expert_mode` only
    (fdp_lite.data.collect; None: each episode's drawn, every way mixed)."""
    demos: int
    steps: int
    batch: int
    lr: float = 1e-3
    val_points: int = 16
    mode: str = "auto"
    width: int = None
    components: int = None
    router: str = None
    expert_mode: int = None

    def __post_init__(self):
        for name in ("demos", "steps", "batch", "val_points"):
            _int(name, getattr(self, name), 1)
        if self.expert_mode is not None:
            _int("expert_mode", self.expert_mode, 0)
        for name in ("width", "components"):
            if getattr(self, name) is not None:
                _int(name, getattr(self, name), 1)
        if isinstance(self.lr, bool) or not isinstance(self.lr, (int, float)) or not self.lr > 0:
            raise ValueError(f"settings lr: got {self.lr!r}, expected a number > 0")
        if self.mode not in TRAIN_MODES:
            raise ValueError(f"settings mode: got {self.mode!r}, expected one of {', '.join(TRAIN_MODES)}")
        if self.router is not None and self.router not in ROUTERS:
            raise ValueError(f"settings router: got {self.router!r}, expected None or one of {', '.join(ROUTERS)}")

    def to_dict(self):
        """The fields as a dict; those added after results tables were committed (LATER) only when set,
        so the settings those tables record still read the same."""
        return {k: v for k, v in asdict(self).items() if k not in LATER or v is not None}

    def replace(self, **changes):
        return replace(self, **changes)


RECIPE_FIELDS = tuple(f.name for f in fields(Recipe))
SETTINGS_FIELDS = tuple(f.name for f in fields(TrainSettings))


def split_change(change):
    """(recipe changes, settings changes) of a study row's change dict; an unknown key is a ValueError."""
    change = dict(change or {})
    unknown = sorted(set(change) - set(RECIPE_FIELDS) - set(SETTINGS_FIELDS))
    if unknown:
        raise ValueError(f"change: got keys {unknown}, expected recipe fields ({', '.join(RECIPE_FIELDS)}) or "
                         f"training settings ({', '.join(SETTINGS_FIELDS)})")
    return ({k: v for k, v in change.items() if k in RECIPE_FIELDS},
            {k: v for k, v in change.items() if k in SETTINGS_FIELDS})
