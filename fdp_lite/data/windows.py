"""The chunked sequence dataset: Diffusion Policy's windows over demonstration episodes.

Windows (the paper's, from Diffusion Policy): To = 2 observations, H = 16 actions predicted,
Ta = 8 executed (chunk[To-1 : To-1+Ta]). A window starting at step s (possibly negative) covers
steps s .. s+H-1 of its episode; indices outside the episode are clamped, i.e. the first / last
frame is repeated. Starts run from -(To-1) (the first action is the first executed one, with the
first observation repeated as history) to L-H+(Ta-1) (the last action is the last executed one):
L - H + To + Ta - 1 windows per episode of L steps (at least one: a very short episode gives one
window, padded on both sides).
"""
import numpy as np
import torch

from .demos import as_demos


def window_indices(L, To=2, H=16, Ta=8):
    """(N, H) indices into an episode of L steps, one row per window, clamped to [0, L-1].

    Starts s = -(To-1) .. L-H+Ta-1; row s holds clip(s .. s+H-1). The observation window is the
    first To columns, the action window all H.
    """
    _check_windows(To, H, Ta)
    if L < 1:
        raise ValueError(f"L: got {L}, expected an episode of >= 1 step")
    starts = np.arange(-(To - 1), max(L - H + Ta - 1, -(To - 1)) + 1)
    return np.clip(starts[:, None] + np.arange(H)[None, :], 0, L - 1)


def window_episode(obs, action, To=2, H=16, Ta=8):
    """Every window of one episode: obs (N, To, Do), action (N, H, Da), padded at the edges by
    repeating the first / last frame (Diffusion Policy's windows; see the module docstring)."""
    obs, action = np.asarray(obs), np.asarray(action)
    if obs.ndim != 2 or action.ndim != 2 or len(obs) != len(action):
        raise ValueError(f"obs, action: got shapes {obs.shape} and {action.shape}, expected (L, Do) and (L, Da)")
    idx = window_indices(len(obs), To, H, Ta)
    return obs[idx[:, :To]], action[idx]


def _check_windows(To, H, Ta):
    for name, v in (("n_obs_steps", To), ("horizon", H), ("n_action_steps", Ta)):
        if not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name}: got {v!r}, expected an integer >= 1")
    if To - 1 + Ta > H:
        raise ValueError(f"n_action_steps: got {Ta} with n_obs_steps={To}, expected n_obs_steps - 1 + "
                         f"n_action_steps <= horizon={H}")


class SequenceDataset(torch.utils.data.Dataset):
    """The windows of every episode of `demos` (a Demos, a path, or a list of them).

    dataset[i] -> {"obs": (To, Do), "action": (H, Da)} float32 tensors, in data units (the policy's
    normalizer maps them to [-1, 1]); `batch_fn(B)` gives a `batch_fn(generator)` for
    `fdp_lite.train.fit` drawing B windows uniformly at random.
    """

    def __init__(self, demos, n_obs_steps=2, horizon=16, n_action_steps=8, action_space="joint"):
        _check_windows(n_obs_steps, horizon, n_action_steps)
        self.demos = as_demos(demos)
        self.action_space = action_space
        self.n_obs_steps, self.horizon, self.n_action_steps = n_obs_steps, horizon, n_action_steps
        d = self.demos
        rows, episode = [], []
        for i, (a, L) in enumerate(zip(d.episode_starts, d.episode_lengths)):
            idx = window_indices(int(L), n_obs_steps, horizon, n_action_steps) + a
            rows.append(idx)
            episode.append(np.full(len(idx), i))
        self.index = torch.as_tensor(np.concatenate(rows))  # (N, H) rows into the flat arrays
        self.episode_of = torch.as_tensor(np.concatenate(episode))
        self.obs = torch.as_tensor(d.obs)
        self.action = torch.as_tensor(d.actions(action_space))
        self.obs_dim, self.action_dim = d.obs_dim, self.action.shape[1]

    def __len__(self):
        return len(self.index)

    def __getitem__(self, i):
        idx = self.index[i]
        return {"obs": self.obs[idx[: self.n_obs_steps]], "action": self.action[idx]}

    def gather(self, rows):
        """The windows at these rows as a batch {"obs": (B, To, Do), "action": (B, H, Da)}."""
        idx = self.index[rows]
        return {"obs": self.obs[idx[:, : self.n_obs_steps]], "action": self.action[idx]}

    def batch_fn(self, batch_size, balance_tasks=False):
        """A function generator -> batch of `batch_size` random windows (for fdp_lite.train.fit).
        Windows are drawn uniformly, or with `balance_tasks` each task's windows in equal share
        (a task with short episodes, like reach, is otherwise drawn rarely)."""
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size: got {batch_size!r}, expected an integer >= 1")
        n = len(self)
        if not balance_tasks:
            def draw(generator=None):
                return self.gather(torch.randint(0, n, (batch_size,), generator=generator))
            return draw
        task_of = np.asarray(self.demos.tasks)[self.episode_of.numpy()]
        _, inverse, counts = np.unique(task_of, return_inverse=True, return_counts=True)
        weights = torch.as_tensor(1.0 / counts[inverse], dtype=torch.float64)

        def draw_balanced(generator=None):
            return self.gather(torch.multinomial(weights, batch_size, replacement=True, generator=generator))
        return draw_balanced

    def policy_sizes(self):
        """The PolicyConfig arguments this dataset fixes."""
        return {"obs_dim": self.obs_dim, "action_dim": self.action_dim, "n_obs_steps": self.n_obs_steps,
                "horizon": self.horizon, "n_action_steps": self.n_action_steps}

    def __repr__(self):
        return (f"SequenceDataset({len(self)} windows from {self.demos.n_episodes} episodes; To={self.n_obs_steps}, "
                f"H={self.horizon}, Ta={self.n_action_steps}; obs_dim={self.obs_dim}, action_dim={self.action_dim})")
