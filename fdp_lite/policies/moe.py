"""MoE baselines on the same interface: SDP-style (routes on the observation) and MoDE-style
(routes on the noise level), top-2 of 4 experts in every feed-forward layer."""
from ..nets.moe import MoEResMLP
from .base import Policy


class MoEPolicy(Policy):
    route_on = None

    def __init__(self, config):
        super().__init__(config)
        c = config
        if c.net != "mlp":
            raise ValueError(f"net: got {c.net!r}, expected 'mlp' for the MoE baselines")
        # SDP: gates are top-k probabilities, not renormalised; MoDE: sampled in training, renormalised
        mode = self.route_on == "noise"
        self.denoiser = MoEResMLP(c.horizon * c.action_dim, self.cond_dim, c.width, c.depth, c.step_dim,
                                  c.num_experts, c.top_k, self.route_on, sample_in_training=mode, renormalize=mode,
                                  added_experts=c.added_experts)

    def output_fn(self, cond):
        return lambda x, t: self.run_denoiser(self.denoiser, x, t, cond)

    def loss_output(self, x_t, t, cond, generator=None):
        # MoDE samples its routes from `generator` while training
        return self.run_denoiser(self.denoiser, x_t, t, cond, generator=generator)

    def aux_loss(self):
        # take the live term and leave a detached copy: a module holding graph tensors can't be deep-copied
        loss, self.denoiser.balance_loss = self.denoiser.balance_loss, self.denoiser.balance_loss.detach()
        w = self.config.balance_weight
        return w * loss if w else 0.0


class SDPPolicy(MoEPolicy):
    kind = "sdp"
    route_on = "obs"


class MoDEPolicy(MoEPolicy):
    kind = "mode"
    route_on = "noise"
