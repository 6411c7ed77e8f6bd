"""Notebooks 07 and 08's reference answers."""
import math

import numpy as np
import torch


def upcycle_router(weight, bias, source, divisor):
    """The new last router layer (K+1 rows): the source's row copied, both logits lowered by log 2."""
    b = bias.clone()
    b[source] -= divisor * math.log(2)
    return torch.cat([weight, weight[source:source + 1]]), torch.cat([b, b[source:source + 1]])


def retention_term(weights, pretrained_weights):
    """The mean over the batch of the cross-entropy -sum_k w_pre,k log w_k over the K old components."""
    k = pretrained_weights.shape[-1]
    return -(pretrained_weights * torch.log(weights[:, :k])).sum(-1).mean()


def predict_most_hurt(weights):
    """For each component i, the task with the largest mean router weight w_i."""
    tasks = list(weights)
    w = np.stack([np.asarray(weights[t], np.float64) for t in tasks])  # (tasks, K)
    return [tasks[j] for j in w.argmax(0)]
