"""The one trainer shared by all methods: Adam on MSE with minibatches drawn from the training view.

Paper/authors: Adam, lr 1e-3, batch 64, 1000 gradient updates per training round (after every
rollout in the authors' code, every iteration of M rollouts in the paper), network never
re-initialised, minibatches drawn uniformly with replacement from all of D.

Speed (see bench/bench_train.py): the training view is copied to the device once per round (only
when the dataset changed) and normalised once; all minibatch indices of a round come from one
seeded CPU ``torch.Generator`` call (identical on CPU and CUDA); forward and backward of the MLP
are written out (six matmuls, no autograd graph) and Adam is the fused kernel. The gradients are
the autograd ones up to float rounding (tested).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .policy import MLPPolicy

__all__ = ["Trainer"]


class Trainer:
    """Trains ``policy`` in place. Deterministic given ``seed`` (same seed -> same weights)."""

    def __init__(self, policy: MLPPolicy, *, lr: float = 1e-3, batch_size: int = 64,
                 seed: int = 0, device: str | torch.device = "cpu") -> None:
        self.device = torch.device(device)
        self.policy = policy.to(self.device)
        self.lr, self.batch_size = float(lr), int(batch_size)
        params = list(self.policy.parameters())
        for p in params:
            p.grad = torch.zeros_like(p)
        try:
            self.opt = torch.optim.Adam(params, lr=self.lr, fused=True)
        except (RuntimeError, TypeError):
            self.opt = torch.optim.Adam(params, lr=self.lr, foreach=True)
        self.gen = torch.Generator().manual_seed(int(seed))
        self._key: Any = None
        self._x: torch.Tensor | None = None
        self._y: torch.Tensor | None = None
        self.total_updates = 0

    def _load(self, obs: np.ndarray, actions: np.ndarray, key: Any) -> None:
        if key is not None and key == self._key:
            return
        self.policy.fit_normalizer(obs)
        with torch.no_grad():
            x = torch.from_numpy(np.ascontiguousarray(obs, np.float32)).to(self.device)
            self._x = self.policy.normalize(x).contiguous()
            self._y = torch.from_numpy(np.ascontiguousarray(actions, np.float32)).to(self.device)
        self._key = key

    def update(self, obs: np.ndarray, actions: np.ndarray, num_updates: int,
               cache_key: Any = None) -> float:
        """Run ``num_updates`` Adam steps on ``(N, obs_dim)`` / ``(N, act_dim)``; return mean loss.

        ``cache_key`` (e.g. the dataset's version) skips re-uploading unchanged data.
        """
        n = int(obs.shape[0])
        if n == 0 or num_updates <= 0:
            return float("nan")
        self._load(obs, actions, cache_key)
        x_all, y_all = self._x, self._y
        assert x_all is not None and y_all is not None
        layers = list(self.policy.layers)
        weights = [lay.weight for lay in layers]
        biases = [lay.bias for lay in layers]
        grads_w = [w.grad for w in weights]
        grads_b = [b.grad for b in biases]
        idx_all = torch.randint(n, (num_updates, self.batch_size), generator=self.gen)
        idx_all = idx_all.to(self.device)
        scale = 2.0 / (self.batch_size * self.policy.act_dim)
        loss_sum = torch.zeros((), device=self.device)
        with torch.no_grad():
            for k in range(num_updates):
                idx = idx_all[k]
                x = x_all.index_select(0, idx)
                y = y_all.index_select(0, idx)
                acts = [x]
                h = x
                for w, b in zip(weights[:-1], biases[:-1], strict=True):
                    h = torch.addmm(b, h, w.t()).clamp_(min=0.0)
                    acts.append(h)
                err = torch.addmm(biases[-1], h, weights[-1].t()).sub_(y)
                loss_sum += err.square().mean()
                delta = err.mul_(scale)  # dLoss/dout for the mean squared error
                for li in range(len(layers) - 1, -1, -1):
                    torch.mm(delta.t(), acts[li], out=grads_w[li])
                    torch.sum(delta, 0, out=grads_b[li])
                    if li > 0:
                        delta = torch.mm(delta, weights[li]).mul_(acts[li] > 0)
                self.opt.step()
        self.total_updates += num_updates
        return float(loss_sum) / num_updates

    # ------------------------------------------------------------ checkpoint state
    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Optimizer + generator state as (flat tensors for safetensors, JSON-able extras)."""
        sd = self.opt.state_dict()
        tensors: dict[str, torch.Tensor] = {"generator": self.gen.get_state()}
        for pid, st in sd["state"].items():
            for name, val in st.items():
                t = val if torch.is_tensor(val) else torch.tensor(val)
                tensors[f"opt.{pid}.{name}"] = t.detach().cpu().contiguous()
        return tensors, {"param_groups": sd["param_groups"], "total_updates": self.total_updates}

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], extra: dict[str, Any]) -> None:
        state: dict[int, dict[str, torch.Tensor]] = {}
        for key, val in tensors.items():
            if key.startswith("opt."):
                _, pid, name = key.split(".", 2)
                state.setdefault(int(pid), {})[name] = val
        self.opt.load_state_dict({"state": state, "param_groups": extra["param_groups"]})
        self.gen.set_state(tensors["generator"])
        self.total_updates = int(extra["total_updates"])
        self._key = None
