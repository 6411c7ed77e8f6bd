"""Notebook 03's reference answers."""


def compose_eps(component_eps, weights):
    """Σ_i w_i ε_i: component ε (K, B, H, Da) and weights (B, K) -> (B, H, Da)."""
    b, k = weights.shape
    w = weights.T.reshape(k, b, *([1] * (component_eps.dim() - 2)))   # (K, B, 1, 1): broadcast over (H, Da)
    return (w * component_eps).sum(dim=0)


def affine_weights(logits):
    """FDP's affine router normalisation: logits − mean(logits) + 1/K per row (sums to 1)."""
    return logits - logits.mean(dim=-1, keepdim=True) + 1.0 / logits.shape[-1]
