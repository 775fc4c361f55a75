"""The one trainer shared by all methods: Adam on MSE with minibatches drawn from the training view.

Paper/authors: Adam, lr 1e-3, batch 64, 1000 gradient updates per training round (after every
rollout in the authors' code, every iteration of M rollouts in the paper), network never
re-initialised, minibatches drawn uniformly with replacement from all of D.

How a round runs: the training view is normalised once per round (only when the dataset changed)
and all minibatch indices of the round come from one seeded CPU ``torch.Generator`` call. Then

* **fast path** (an :class:`MLPPolicy` on the CPU: ReLU hidden layers, linear output, MSE): the
  whole round -- gather, forward, backward, Adam -- is one compiled call
  (:func:`~megadagger.il.fused_adam.train_mlp_adam`), with single-threaded BLAS ``sgemm`` for
  the matrix products (MKL's from PyTorch where exported, else SciPy's; ``MEGADAGGER_SGEMM``
  picks one) and the parameters and Adam moments updated in place;
* **autograd path** (any other module, or another device): a plain PyTorch loop, autograd and
  ``torch.optim.Adam``, so a policy with another activation, output or architecture trains
  correctly.

Both paths keep the optimiser state in the same ``torch.optim.Adam`` object, so checkpoints have
one format, and both give the autograd/``torch.optim.Adam`` result up to float rounding (tested).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from .fused_adam import run_round
from .policy import MLPPolicy

__all__ = ["Trainer", "intervention_weights"]


def intervention_weights(expert_in_control: np.ndarray) -> np.ndarray:
    """IWR's sample weights (Mandlekar et al. 2020), ``(N,)`` float64 summing to 1.

    ``expert_in_control`` ``(N,)`` bools: True for an intervention sample (the expert drove),
    False for one of the novice's own steps. Each intervention sample gets ``1 / (2 n_int)`` and
    each own sample ``1 / (2 n_own)``, so both kinds are half of every minibatch in expectation
    however rare interventions are; with only one kind present every sample gets ``1 / N``.
    """
    c = np.asarray(expert_in_control, bool).reshape(-1)
    n = c.size
    if n == 0:
        return np.zeros(0, np.float64)
    n_int = int(c.sum())
    n_own = n - n_int
    if n_int == 0 or n_own == 0:
        return np.full(n, 1.0 / n, np.float64)
    return np.where(c, 1.0 / (2 * n_int), 1.0 / (2 * n_own))


class Trainer:
    """Trains ``policy`` in place. Deterministic given ``seed`` (same seed -> same weights).

    Args:
        policy: the novice; an :class:`MLPPolicy` gets the fused CPU path, any other module
            mapping ``(N, obs_dim)`` to ``(N, act_dim)`` is trained with autograd.
        lr: Adam learning rate (betas 0.9/0.999, eps 1e-8: PyTorch's defaults).
        batch_size: minibatch size B.
        seed: seed of the minibatch generator.
        device: where the policy lives; the fused path needs ``"cpu"``.
        fused: ``None`` (default) picks the fused path wherever it applies; ``False`` forces
            autograd (the reference the fused path is tested against).
    """

    def __init__(self, policy: nn.Module, *, lr: float = 1e-3, batch_size: int = 64,
                 seed: int = 0, device: str | torch.device = "cpu",
                 fused: bool | None = None) -> None:
        self.device = torch.device(device)
        self.policy = policy.to(self.device)
        self.lr, self.batch_size = float(lr), int(batch_size)
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        # the fused gradients and the pre-normalised input hold for MLPPolicy itself (ReLU,
        # linear output, MSE); a subclass may change forward(), so it trains through forward()
        self._exact_mlp = type(policy) is MLPPolicy
        can_fuse = self._exact_mlp and self.device.type == "cpu"
        if fused and not can_fuse:
            raise ValueError("the fused trainer needs an MLPPolicy on the CPU")
        self.fused = can_fuse if fused is None else bool(fused)
        self.params = list(self.policy.parameters())
        self.opt = torch.optim.Adam(self.params, lr=self.lr)
        self.gen = torch.Generator().manual_seed(int(seed))
        self._key: Any = None
        self._x: torch.Tensor | None = None
        self._y: torch.Tensor | None = None
        self.total_updates = 0

    def _load(self, obs: np.ndarray, actions: np.ndarray, key: Any) -> None:
        if key is not None and key == self._key:
            return
        fit = getattr(self.policy, "fit_normalizer", None)
        if fit is not None:
            fit(obs)
        with torch.no_grad():
            x = torch.from_numpy(np.ascontiguousarray(obs, np.float32)).to(self.device)
            self._x = (self.policy.normalize(x) if self._exact_mlp else x).contiguous()
            self._y = torch.from_numpy(np.ascontiguousarray(actions, np.float32)).to(self.device)
        self._key = key

    def update(self, obs: np.ndarray, actions: np.ndarray, num_updates: int,
               cache_key: Any = None, weights: np.ndarray | None = None) -> float:
        """Run ``num_updates`` Adam steps on ``(N, obs_dim)`` / ``(N, act_dim)``; return mean loss.

        ``cache_key`` (e.g. the dataset's version) skips re-normalising unchanged data.
        ``weights``: ``None`` draws minibatch rows uniformly with replacement
        (``torch.randint``); else ``(N,)`` non-negative finite weights, not all 0, and rows are
        drawn with replacement in proportion to them (``torch.multinomial``), both on the
        trainer's own generator, so a round is deterministic given the seed either way.
        """
        n = int(obs.shape[0])
        if n == 0 or num_updates <= 0:
            return float("nan")
        w = None
        if weights is not None:
            w = np.asarray(weights, np.float64).reshape(-1)
            if w.size != n:
                raise ValueError(f"Trainer.update: {w.size} weights for {n} samples")
            if not (np.all(np.isfinite(w)) and np.all(w >= 0) and w.sum() > 0):
                raise ValueError("Trainer.update: weights must be finite, >= 0 and not all 0")
        self._load(obs, actions, cache_key)
        assert self._x is not None and self._y is not None
        if w is None:
            idx = torch.randint(n, (num_updates, self.batch_size), generator=self.gen)
        else:
            idx = torch.multinomial(torch.from_numpy(w), num_updates * self.batch_size,
                                    replacement=True, generator=self.gen).view(
                                        num_updates, self.batch_size)
        if self.fused:
            loss_sum = self._update_fused(idx.numpy())
        else:
            loss_sum = self._update_autograd(idx.to(self.device))
        self.total_updates += num_updates
        return loss_sum / num_updates

    def _adam_state(self) -> list[dict[str, torch.Tensor]]:
        """Adam's per-parameter state (created as ``torch.optim.Adam`` would on its first step)."""
        out = []
        for p in self.params:
            st = self.opt.state[p]
            if not st:
                st["step"] = torch.tensor(0.0)
                st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            out.append(st)
        return out

    def _update_fused(self, idx: np.ndarray) -> float:
        states = self._adam_state()
        group = self.opt.param_groups[0]
        beta1, beta2 = group["betas"]
        step0 = int(states[0]["step"])

        def as2d(t: torch.Tensor) -> np.ndarray:
            a = t.detach().numpy()
            return a.reshape(1, -1) if a.ndim == 1 else a

        # nn.Linear parameters come as (weight, bias) pairs, in layer order
        w = tuple(as2d(p) for p in self.params[0::2])
        b = tuple(as2d(p) for p in self.params[1::2])
        m = [as2d(s["exp_avg"]) for s in states]
        v = [as2d(s["exp_avg_sq"]) for s in states]
        assert self._x is not None and self._y is not None
        loss_sum = run_round(w, b, tuple(m[0::2]), tuple(v[0::2]), tuple(m[1::2]),
                             tuple(v[1::2]), self._x.numpy(), self._y.numpy(),
                             np.ascontiguousarray(idx, np.int64), float(group["lr"]),
                             float(beta1), float(beta2), float(group["eps"]), step0)
        for s in states:
            s["step"].fill_(step0 + idx.shape[0])
        return float(loss_sum)

    def _update_autograd(self, idx: torch.Tensor) -> float:
        x_all, y_all = self._x, self._y
        assert x_all is not None and y_all is not None
        forward = self.policy.forward_normalized if self._exact_mlp else self.policy
        loss_sum = 0.0
        for k in range(idx.shape[0]):
            rows = idx[k]
            self.opt.zero_grad(set_to_none=True)
            loss = nn.functional.mse_loss(forward(x_all.index_select(0, rows)),
                                          y_all.index_select(0, rows))
            loss.backward()
            self.opt.step()
            loss_sum += float(loss.detach())
        return loss_sum

    # ------------------------------------------------------------ checkpoint state
    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Optimizer + generator state as (flat tensors for safetensors, JSON-able extras)."""
        sd = self.opt.state_dict()
        tensors: dict[str, torch.Tensor] = {"generator": self.gen.get_state()}
        for pid, st in sd["state"].items():
            for name, val in st.items():
                t = val if torch.is_tensor(val) else torch.tensor(val)
                tensors[f"opt.{pid}.{name}"] = t.detach().cpu().clone()  # a snapshot, not a view
        return tensors, {"param_groups": sd["param_groups"], "total_updates": self.total_updates}

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], extra: dict[str, Any]) -> None:
        state: dict[int, dict[str, torch.Tensor]] = {}
        for key, val in tensors.items():
            if key.startswith("opt."):
                _, pid, name = key.split(".", 2)
                state.setdefault(int(pid), {})[name] = val
        groups = [{k: v for k, v in g.items() if k not in ("fused", "foreach")} | {
            "fused": None, "foreach": None} for g in extra["param_groups"]]
        self.opt.load_state_dict({"state": state, "param_groups": groups})
        self.gen.set_state(tensors["generator"])
        self.total_updates = int(extra["total_updates"])
        self._key = None
