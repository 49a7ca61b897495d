"""The order in which training draws episodes: shuffled passes, checkpointed with the run."""

from __future__ import annotations

import numpy as np
import torch


class EpisodeSampler:
    """Shuffled passes over n episodes; its state (order, position) goes into checkpoints."""

    def __init__(self, n: int, rng: np.random.Generator):
        if n == 0:
            raise ValueError("no training episodes")
        self.n, self.rng = n, rng
        self.order = rng.permutation(n)
        self.position = 0

    def next(self, k: int) -> np.ndarray:
        out = []
        while len(out) < k:
            if self.position == self.n:
                self.order, self.position = self.rng.permutation(self.n), 0
            take = min(k - len(out), self.n - self.position)
            out.extend(self.order[self.position:self.position + take])
            self.position += take
        return np.asarray(out)

    def state_dict(self) -> dict:
        return {"order": torch.from_numpy(self.order.copy()), "position": self.position}

    def load_state_dict(self, state: dict) -> None:
        self.order, self.position = state["order"].numpy(), int(state["position"])
