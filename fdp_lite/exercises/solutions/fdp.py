"""Notebook 03's reference answers."""
import torch


def compose_eps(component_eps, weights):
    """Σ_i w_i ε_i: component ε (K, B, H, Da) and weights (B, K) -> (B, H, Da)."""
    b, k = weights.shape
    w = weights.T.reshape(k, b, *([1] * (component_eps.dim() - 2)))   # (K, B, 1, 1): broadcast over (H, Da)
    return (w * component_eps).sum(dim=0)


def affine_weights(logits):
    """FDP's affine router normalisation: logits − mean(logits) + 1/K per row (sums to 1)."""
    return logits - logits.mean(dim=-1, keepdim=True) + 1.0 / logits.shape[-1]


def masked_compose(component_eps, logits, mask):
    """Softmax routing with components switched off: logit −inf where mask is False, softmax over
    the K components (the others renormalise), then Σ_i w_i ε_i. (K, B, H, Da), (B, K), (K,) -> (B, H, Da)."""
    weights = torch.softmax(logits.masked_fill(~mask, float("-inf")), dim=-1)   # (B, K); rows sum to 1
    return torch.einsum("bk,kb...->b...", weights, component_eps)


def fdp_loss(policy, obs, action, noise, t):
    """Algorithm 1's loss for an FDP policy (ε prediction, softmax router, absolute actions):
    ‖ε − Σ_i w_i(o) ε_i(√ᾱ_t a + √(1 − ᾱ_t) ε, o, t)‖², averaged over the batch and every action entry."""
    x0 = policy.normalizer.normalize(action, "action")             # (B, H, Da), the policy's units
    cond = policy.features(obs)                                      # (B, To·Do)
    ab = policy.schedule.alphas_cumprod[t].view(-1, 1, 1)            # ᾱ_t per sample, (B, 1, 1)
    x_t = ab.sqrt() * x0 + (1 - ab).sqrt() * noise                   # the noised action chunk a_t
    w = policy.router(cond.detach())                                 # (B, K): the router sees detached features
    eps = torch.einsum("bk,kb...->b...", w, policy.component_eps(x_t, t, cond))   # Σ_i w_i ε_i, (B, H, Da)
    return ((eps - noise) ** 2).mean()
