"""Denoiser networks (each takes `members=K` to run K independent copies in one call) and the image encoder."""
from .layers import BatchedLinear, SinusoidalPosEmb, StepEncoder, stack_members, take_member  # noqa: F401
from .mlp import FiLMResMLP  # noqa: F401
from .unet1d import ConditionalUnet1D  # noqa: F401
from .vision import ImageEncoder, SpatialSoftmax  # noqa: F401
