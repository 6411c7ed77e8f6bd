"""One configuration for every policy, validated at construction."""
from dataclasses import asdict, dataclass, fields

NETS = ("mlp", "unet")
ROUTER_MODES = ("softmax", "raw", "affine", "uniform")  # uniform: w_i = 1/K, no router network
PREDICTIONS = ("epsilon", "sample")
ACTION_SPACES = ("joint", "ee", "delta")  # arm joint / end-effector targets; MetaWorld hand moves


@dataclass
class PolicyConfig:
    obs_dim: int
    action_dim: int
    n_obs_steps: int = 2  # To: observation history
    horizon: int = 16  # H: predicted action chunk
    n_action_steps: int = 8  # Ta: executed actions, chunk[To-1 : To-1+Ta]
    # denoiser
    net: str = "mlp"  # "mlp" (FiLM residual MLP) or "unet" (ConditionalUnet1D)
    width: int = 256  # mlp width
    depth: int = 3  # mlp residual blocks
    unet_dims: tuple = (64, 128, 256)
    kernel: int = 5
    step_dim: int = 64
    # actions and observations
    action_space: str = "joint"  # how the env reads them: arm "joint" / "ee" targets, MetaWorld "delta" (2D: ignored)
    action_relative_to: tuple = ()  # per action dim, the obs dim it is relative to (-1: absolute); () = all absolute
    binary_action_dims: tuple = ()  # action dims snapped to -1 / +1 when sampled (e.g. the gripper command)
    obs_indices: tuple = ()  # obs dims the denoisers see; () = all of them
    # diffusion
    prediction: str = "epsilon"  # what the denoiser predicts: "epsilon" (the noise) or "sample" (the clean chunk x0)
    num_train_steps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    sampler: str = "ddim"  # default for sample(); "ddpm" or "ddim"
    num_inference_steps: int = 10
    # FDP
    num_components: int = 4
    added_components: int = 0  # of the K, how many were added by upcycling (fdp_lite.adapt): a network of their own
    added_width: int = None  # the added components' MLP width (None: width); another width is not a copy
    router_mode: str = "softmax"
    gated: bool = False  # the added component(s) behind a gate: fdp_lite.policies.fdp.GatedRouter
    router_hidden: int = 256
    learn_temperature: bool = True
    # MoE baselines (SDP-style, MoDE-style)
    num_experts: int = 4
    top_k: int = 2
    added_experts: int = 0  # of the E experts per layer, how many were added by upcycling (fdp_lite.adapt)
    balance_weight: float = None  # MoE load balancing; None: the kind's default (MoDE 0.01, others 0); 0: off
    # image observations (optional): () = off; (3, 84, 84) = an RGB camera image per step, encoded
    # by a small CNN (nets.vision.ImageEncoder) to image_features and appended to the joints
    image_shape: tuple = ()
    image_features: int = 64

    def __post_init__(self):
        self.unet_dims = tuple(self.unet_dims)
        for name in ("action_relative_to", "binary_action_dims", "obs_indices"):  # checkpoints store lists
            setattr(self, name, tuple(getattr(self, name)))
        if isinstance(self.image_shape, (list, tuple)):  # a checkpoint's config stores it as a list
            self.image_shape = tuple(self.image_shape)
        for name in ("action_dim", "n_obs_steps", "horizon", "n_action_steps", "width", "depth",
                     "num_train_steps", "num_inference_steps", "num_experts", "step_dim", "image_features"):
            _positive_int(name, getattr(self, name))
        if not isinstance(self.obs_dim, int) or self.obs_dim < 0:
            raise ValueError(f"obs_dim: got {self.obs_dim!r}, expected an integer >= 0")
        if not isinstance(self.num_components, int) or self.num_components < 1:
            raise ValueError(f"num_components: got {self.num_components!r}, expected an integer K >= 1")
        if isinstance(self.added_components, bool) or not isinstance(self.added_components, int) or \
                not 0 <= self.added_components < self.num_components:
            raise ValueError(f"added_components: got {self.added_components!r}, expected an integer in "
                             f"[0, num_components={self.num_components})")
        if isinstance(self.added_experts, bool) or not isinstance(self.added_experts, int) or \
                not 0 <= self.added_experts < self.num_experts:
            raise ValueError(f"added_experts: got {self.added_experts!r}, expected an integer in "
                             f"[0, num_experts={self.num_experts})")
        if self.added_width is not None and (isinstance(self.added_width, bool) or not isinstance(
                self.added_width, int) or self.added_width < 1 or not self.added_components or self.net != "mlp"):
            raise ValueError(f"added_width: got {self.added_width!r} with added_components={self.added_components}, "
                             f"net={self.net!r}, expected None, or an integer >= 1 with added components of an MLP "
                             f"FDP")
        if not isinstance(self.gated, bool) or self.gated and (
                self.added_components not in (1, self.num_components - self.added_components)
                or self.router_mode != "softmax"):
            raise ValueError(f"gated: got {self.gated!r} with added_components={self.added_components} of "
                             f"num_components={self.num_components}, router_mode={self.router_mode!r}, expected False, "
                             f"or True with one added component, or a copy of each original one, and a softmax "
                             f"router (fdp_lite.adapt.upcycle(gated=True))")
        if self.router_mode not in ROUTER_MODES:
            raise ValueError(f"router_mode: got {self.router_mode!r}, expected one of {ROUTER_MODES}")
        if self.net not in NETS:
            raise ValueError(f"net: got {self.net!r}, expected one of {NETS}")
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"prediction: got {self.prediction!r}, expected one of {PREDICTIONS}")
        if self.action_space not in ACTION_SPACES:
            raise ValueError(f"action_space: got {self.action_space!r}, expected one of {ACTION_SPACES}")
        if self.action_relative_to and (len(self.action_relative_to) != self.action_dim or not all(
                isinstance(i, int) and -1 <= i < self.obs_dim for i in self.action_relative_to)):
            raise ValueError(f"action_relative_to: got {self.action_relative_to!r}, expected () or {self.action_dim} "
                             f"obs indices in [0, {self.obs_dim}) (-1 for an absolute dim)")
        if not all(isinstance(i, int) and 0 <= i < self.action_dim for i in self.binary_action_dims):
            raise ValueError(f"binary_action_dims: got {self.binary_action_dims!r}, expected action dims in "
                             f"[0, {self.action_dim})")
        if not all(isinstance(i, int) and 0 <= i < self.obs_dim for i in self.obs_indices) or \
                len(set(self.obs_indices)) != len(self.obs_indices):
            raise ValueError(f"obs_indices: got {self.obs_indices!r}, expected () or distinct obs dims in "
                             f"[0, {self.obs_dim})")
        if self.sampler not in ("ddpm", "ddim"):
            raise ValueError(f"sampler: got {self.sampler!r}, expected 'ddpm' or 'ddim'")
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError(f"n_action_steps: got {self.n_action_steps} with n_obs_steps={self.n_obs_steps}, "
                             f"expected n_obs_steps - 1 + n_action_steps <= horizon={self.horizon}")
        if not isinstance(self.image_shape, tuple) or self.image_shape and (len(self.image_shape) != 3 or not all(
                isinstance(d, int) and not isinstance(d, bool) and d >= 1 for d in self.image_shape)
                or min(self.image_shape[1:]) < 16):
            raise ValueError(f"image_shape: got {self.image_shape!r}, expected () (no images) or (C, H, W) "
                             f"of positive integers with H, W >= 16, e.g. (3, 84, 84)")
        if self.balance_weight is not None and (isinstance(self.balance_weight, bool) or
                                                not isinstance(self.balance_weight, (int, float)) or
                                                self.balance_weight < 0):
            raise ValueError(f"balance_weight: got {self.balance_weight!r}, expected None (the policy kind's default) "
                             f"or a number >= 0")
        if not 1 <= self.top_k <= self.num_experts:
            raise ValueError(f"top_k: got {self.top_k}, expected 1 <= top_k <= num_experts={self.num_experts}")

    def to_dict(self):
        return asdict(self)

    @classmethod
    def from_dict(cls, d):
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"config: got unknown keys {sorted(unknown)}, expected a subset of {sorted(known)}")
        return cls(**d)

    def replace(self, **changes):
        return PolicyConfig.from_dict({**self.to_dict(), **changes})


def _positive_int(name, value):
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name}: got {value!r}, expected an integer >= 1")
