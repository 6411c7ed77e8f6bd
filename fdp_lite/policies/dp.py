"""DP: the monolithic diffusion policy, one denoiser."""
from .base import Policy


class DiffusionPolicy(Policy):
    kind = "dp"

    def __init__(self, config):
        super().__init__(config)
        self.denoiser = self.make_denoiser()

    def output_fn(self, cond):
        return lambda x, t: self.run_denoiser(self.denoiser, x, t, cond)
