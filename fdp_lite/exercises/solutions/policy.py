"""Notebook 05's reference answer."""
import numpy as np


def executed_actions(chunks, To, Ta, L):
    """The L actions executed from the planned chunks (N, H, Da): chunk[To-1:To-1+Ta] each, in order."""
    chunks = np.asarray(chunks)
    if chunks.ndim != 3:
        raise ValueError(f"chunks: got shape {chunks.shape}, expected (N, H, Da)")
    N, H, _ = chunks.shape
    if To < 1 or Ta < 1 or To - 1 + Ta > H:
        raise ValueError(f"To, Ta: got To={To}, Ta={Ta}, expected To >= 1, Ta >= 1, To - 1 + Ta <= H={H}")
    if not 0 <= L <= N * Ta:
        raise ValueError(f"L: got {L}, expected 0 <= L <= N*Ta = {N * Ta}")
    return chunks[:, To - 1:To - 1 + Ta].reshape(N * Ta, -1)[:L]
