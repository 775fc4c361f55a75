"""An ensemble novice for the robot-gated methods (EnsembleDAgger, ThriftyDAgger).

:class:`EnsemblePolicy` holds K :class:`~megadagger.il.policy.MLPPolicy` heads of the same
architecture. It acts with the heads' mean action; its *novelty* at a state is the heads'
disagreement there (:func:`ensemble_disagreement`): the sum over action dimensions of the
heads' population variance, in squared action units (racing: rad^2 + (m/s)^2). Identical heads
have novelty 0.

Training (:class:`EnsembleTrainer`): one :class:`~megadagger.il.trainer.Trainer` per head, so
every head takes the fused CPU path. The heads differ by initialisation (created one after the
other from the torch generator seeded with the run seed) and by their minibatches: each head
draws its own rows, with replacement, from the same training view, from its own generator
(seed ``SeedSequence([seed, k])``), an online counterpart of the bootstrap resampling of
Menda et al. (2019). The heads' rounds are independent, so with ``threads > 1`` (or the
environment variable ``MEGADAGGER_HEAD_THREADS``) they run side by side in threads (the fused
kernel releases the GIL); every head computes exactly what it computes alone, so the weights
are bit for bit those of one thread, only sooner on a machine with idle cores. A batched
prediction of many states (ThriftyDAgger's and EnsembleDAgger's novelty threshold, over every
state the novice drove, after each update) runs its heads side by side the same way.

Files: ``policy.safetensors`` holds every head's tensors (``heads.<k>.<name>``) and
``policy.json`` is the usual policy card with ``"ensemble": K``. :meth:`EnsemblePolicy.load`
reads the ensemble back exactly; :meth:`MLPPolicy.load <megadagger.il.policy.MLPPolicy.load>`
of an ensemble directory gives :meth:`EnsemblePolicy.as_mlp`, one wide MLP with block-diagonal
weights that computes the heads' mean action (to float32 rounding), so evaluation, driving and
ONNX export use the ensemble's mean action without knowing about ensembles.
"""

from __future__ import annotations

import json
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .policy import (
    CARD_FORMAT,
    CARD_VERSION,
    MLPPolicy,
    PolicyLoadError,
    load_checked_weights,
    save_policy_files,
)
from .trainer import Trainer

__all__ = ["HEAD_THREADS_ENV", "EnsemblePolicy", "EnsembleTrainer", "ensemble_disagreement",
           "head_threads", "load_any_policy"]

#: Environment variable: how many threads train an ensemble's heads side by side (default 1).
HEAD_THREADS_ENV = "MEGADAGGER_HEAD_THREADS"


def head_threads(threads: int | None = None) -> int:
    """``threads``, or ``MEGADAGGER_HEAD_THREADS`` when ``threads`` is None (unset: 1); a
    ValueError naming the setting for anything but an integer >= 1."""
    source = "threads"
    if threads is None:
        raw = os.environ.get(HEAD_THREADS_ENV, "").strip()
        if not raw:
            return 1
        source = HEAD_THREADS_ENV
        try:
            threads = int(raw)
        except ValueError:
            raise ValueError(f"{HEAD_THREADS_ENV}={raw!r}: must be an integer >= 1") from None
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"{source}={threads!r}: the head threads must be an integer >= 1")
    return threads


#: A batched prediction of at least this many rows computes its heads side by side when
#: :func:`head_threads` > 1; below it the threads' hand-over costs more than they give.
PARALLEL_PREDICT_ROWS = 4096

_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _head_pool(threads: int) -> ThreadPoolExecutor:
    """The process's pool of ``threads`` threads for heads' work (made once per size)."""
    with _POOLS_LOCK:
        pool = _POOLS.get(threads)
        if pool is None:
            pool = _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix="ensemble-head")
        return pool


def ensemble_disagreement(actions: np.ndarray) -> np.ndarray:
    """Novelty from the heads' actions ``(K, N, act_dim)`` -> ``(N,)`` float64: for each state the
    sum over action dimensions of the population variance (divisor K) across the K heads, in
    squared action units. 0 where all heads agree."""
    a = np.asarray(actions, np.float64)
    if a.ndim != 3 or a.shape[0] < 1:
        raise ValueError(f"ensemble_disagreement: actions must be (K, N, act_dim), got {a.shape}")
    return a.var(axis=0).sum(axis=-1)


class EnsemblePolicy(nn.Module):
    """K MLP heads; ``forward``/``predict`` give their mean action, :meth:`novelty` their
    disagreement. Arguments as :class:`MLPPolicy`'s, plus ``heads`` (K >= 2)."""

    def __init__(self, obs_dim: int = 108, act_dim: int = 2, hidden: tuple[int, ...] = (256, 256),
                 normalization: str = "none", scale: float = 1.0,
                 obs_spec: dict[str, Any] | None = None,
                 action_spec: dict[str, Any] | None = None, *, heads: int = 5) -> None:
        super().__init__()
        if int(heads) < 2:
            raise ValueError(f"an ensemble needs at least 2 heads, got {heads}")
        self.heads = nn.ModuleList(
            MLPPolicy(obs_dim, act_dim, hidden, normalization=normalization, scale=scale,
                      obs_spec=obs_spec, action_spec=action_spec) for _ in range(int(heads)))
        h0 = self.heads[0]
        self.obs_dim, self.act_dim, self.hidden = h0.obs_dim, h0.act_dim, h0.hidden
        self.normalization, self.obs_spec, self.action_spec = (h0.normalization, h0.obs_spec,
                                                               h0.action_spec)
        self.train_config: dict[str, Any] = {}

    @property
    def num_heads(self) -> int:
        return len(self.heads)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The heads' mean action, ``(N, obs_dim)`` -> ``(N, act_dim)``."""
        return self.head_actions(x).mean(0)

    def head_actions(self, x: torch.Tensor) -> torch.Tensor:
        """Every head's action, ``(N, obs_dim)`` -> ``(K, N, act_dim)``."""
        return torch.stack([h(x) for h in self.heads])

    @torch.no_grad()
    def predict_heads(self, obs: np.ndarray) -> np.ndarray:
        """``(N, obs_dim)`` -> ``(K, N, act_dim)`` float32 (``(obs_dim,)`` -> ``(K, 1, act_dim)``)."""
        x = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        if not x.flags.writeable:  # e.g. a read-only dataset column
            x = x.copy()
        dev = self.heads[0].layers[0].weight.device
        xt = torch.from_numpy(x).to(dev)
        # a rollout step's one-row query stays on this thread without reading the setting
        threads = (min(head_threads(), self.num_heads)
                   if x.shape[0] >= PARALLEL_PREDICT_ROWS and dev.type == "cpu" else 1)
        if threads > 1:
            def one(head: nn.Module) -> torch.Tensor:
                with torch.no_grad():  # grad mode is per thread
                    return head(xt)

            return torch.stack(list(_head_pool(threads).map(one, self.heads))).numpy()
        return self.head_actions(xt).cpu().numpy()

    @torch.no_grad()
    def predict(self, obs: np.ndarray) -> np.ndarray:
        """The mean action: ``(N, obs_dim)`` or ``(obs_dim,)`` -> ``(N, act_dim)`` / ``(act_dim,)``."""
        single = np.asarray(obs).ndim == 1
        y = self.predict_heads(obs).mean(0)
        return y[0] if single else y

    def novelty(self, obs: np.ndarray) -> np.ndarray | float:
        """:func:`ensemble_disagreement` at ``obs``: ``(N, obs_dim)`` -> ``(N,)``, or a float for
        one ``(obs_dim,)`` observation."""
        single = np.asarray(obs).ndim == 1
        d = ensemble_disagreement(self.predict_heads(obs))
        return float(d[0]) if single else d

    @torch.no_grad()
    def as_mlp(self) -> MLPPolicy:
        """One :class:`MLPPolicy` computing the heads' mean action (to float32 rounding): hidden
        widths ``K * hidden``, block-diagonal hidden weights, output weights ``W_k / K`` side by
        side and bias the heads' mean. Its card records ``"ensemble_mean_of": K``."""
        k = self.num_heads
        h0 = self.heads[0]
        if any(not torch.equal(h.in_shift, h0.in_shift) or not torch.equal(h.in_scale, h0.in_scale)
               for h in self.heads):
            raise ValueError("the heads' input normalisers differ; no single MLP computes their mean")
        m = MLPPolicy(self.obs_dim, self.act_dim, tuple(k * w for w in self.hidden),
                      normalization=self.normalization, obs_spec=self.obs_spec,
                      action_spec=self.action_spec)
        for buf in ("in_shift", "in_scale", "normalizer_fitted"):
            getattr(m, buf).copy_(getattr(h0, buf))
        n_layers = len(h0.layers)
        for i, layer in enumerate(m.layers):
            layer.weight.zero_()
            parts_w = [h.layers[i].weight for h in self.heads]
            parts_b = [h.layers[i].bias for h in self.heads]
            if i == n_layers - 1:  # output: average the heads
                layer.weight.copy_(torch.cat(parts_w, dim=1) / k)
                layer.bias.copy_(torch.stack(parts_b).mean(0))
                continue
            r0 = 0
            for j, (w, b) in enumerate(zip(parts_w, parts_b, strict=True)):
                c0 = 0 if i == 0 else j * w.shape[1]
                layer.weight[r0:r0 + w.shape[0], c0:c0 + w.shape[1]] = w
                layer.bias[r0:r0 + w.shape[0]] = b
                r0 += w.shape[0]
        m.train_config = dict(self.train_config)
        m.ensemble_mean_of = k  # type: ignore[attr-defined]
        return m

    # ------------------------------------------------------------------ files
    def card(self) -> dict[str, Any]:
        return self.heads[0].card() | {"training": self.train_config, "ensemble": self.num_heads}

    def save(self, path_dir: str | os.PathLike[str]) -> Path:
        """Write ``policy.safetensors`` (all heads) and ``policy.json`` into ``path_dir``."""
        return save_policy_files(self, self.card(), path_dir)

    @classmethod
    def load(cls, path: str | os.PathLike[str], device: str = "cpu") -> EnsemblePolicy:
        """Load an ensemble written by :meth:`save` (a :class:`PolicyLoadError` naming the file
        for anything else: a plain policy, a pickle, weights that do not match the card)."""
        d = Path(path)
        if d.is_file():
            d = d.parent
        card_path, weights = d / "policy.json", d / "policy.safetensors"
        card = _read_card(card_path)
        k = card.get("ensemble")
        if not (isinstance(k, int) and not isinstance(k, bool) and k >= 2):
            raise PolicyLoadError(f"{card_path}: field 'ensemble' must be a head count >= 2, "
                                  f"got {k!r} (not an ensemble policy?)")
        # the head's card checks (fields, pickle refusal) are MLPPolicy.load's own
        from .policy import _check_card_fields
        _check_card_fields(card, card_path)
        try:
            pol = cls(card["obs_dim"], card["act_dim"], tuple(card["hidden"]),
                      normalization=card["normalization"], obs_spec=card.get("observation"),
                      action_spec=card.get("action"), heads=k)
        except (TypeError, ValueError) as e:
            raise PolicyLoadError(f"{card_path}: invalid policy card ({e})") from e
        pol.train_config = card.get("training", {})
        with open(weights, "rb") as f:
            head = f.read(9)
        if not (len(head) == 9 and head[8:9] == b"{"):
            raise PolicyLoadError(f"{weights}: not a safetensors file; refusing to load it "
                                  "(only safetensors weights are accepted)")
        load_checked_weights(pol, weights)
        return pol.to(device)


def _read_card(card_path: Path) -> dict[str, Any]:
    try:
        card = json.loads(card_path.read_text())
    except (OSError, ValueError) as e:
        raise PolicyLoadError(f"{card_path}: missing or unreadable policy card ({e})") from e
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT \
            or card.get("version") != CARD_VERSION:
        raise PolicyLoadError(f"{card_path}: not a megadagger policy card of version {CARD_VERSION}")
    return card


def load_any_policy(path: str | os.PathLike[str], device: str = "cpu") -> MLPPolicy | EnsemblePolicy:
    """:meth:`EnsemblePolicy.load` for a directory whose card has ``"ensemble"``, else
    :meth:`MLPPolicy.load` (the training checkpoints read their novice with this)."""
    p = Path(path)
    d = p.parent if p.is_file() else p
    card_path = d / "policy.json"
    if card_path.is_file():
        try:
            is_ens = "ensemble" in json.loads(card_path.read_text())
        except (OSError, ValueError, TypeError):
            is_ens = False
        if is_ens:
            return EnsemblePolicy.load(d, device=device)
    return MLPPolicy.load(p, device=device)


class EnsembleTrainer:
    """Trains every head of an :class:`EnsemblePolicy` with its own :class:`Trainer` (the
    trainer's interface: :meth:`update`, :meth:`state_tensors`, :meth:`load_state_tensors`).

    Head k's minibatch generator is seeded ``SeedSequence([seed, k])``; every head sees the
    same training view and the same ``weights`` but draws its own rows. ``threads``: how many
    heads train at once (None: :func:`head_threads`, from ``MEGADAGGER_HEAD_THREADS``, default
    1); the result does not depend on it. Other arguments as :class:`Trainer`'s.
    """

    def __init__(self, policy: EnsemblePolicy, *, lr: float = 1e-3, batch_size: int = 64,
                 seed: int = 0, device: str | torch.device = "cpu",
                 threads: int | None = None) -> None:
        self.policy = policy
        self.trainers = [
            Trainer(h, lr=lr, batch_size=batch_size, device=device,
                    seed=int(np.random.SeedSequence([int(seed), k]).generate_state(1)[0]))
            for k, h in enumerate(policy.heads)]
        # threads only on the fused CPU path, whose equality with one thread is tested bit for bit
        fused = all(t.fused for t in self.trainers)
        self.threads = min(head_threads(threads), len(self.trainers)) if fused else 1

    @property
    def total_updates(self) -> int:
        return self.trainers[0].total_updates

    def update(self, obs: np.ndarray, actions: np.ndarray, num_updates: int,
               cache_key: Any = None, weights: np.ndarray | None = None) -> float:
        """:meth:`Trainer.update` for every head (side by side on :attr:`threads` threads);
        the heads' mean loss, averaged in head order."""
        def one(t: Trainer) -> float:
            return t.update(obs, actions, num_updates, cache_key=cache_key, weights=weights)

        if self.threads == 1:
            losses = [one(t) for t in self.trainers]
        else:
            losses = list(_head_pool(self.threads).map(one, self.trainers))  # in head order
        return float(np.mean(losses))

    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Head 0's state under :class:`Trainer`'s names, head k's with prefix ``head<k>.``;
        the extras hold ``{"heads": [extras of each head]}`` besides head 0's."""
        tensors: dict[str, torch.Tensor] = {}
        extras = []
        for k, t in enumerate(self.trainers):
            tt, ex = t.state_tensors()
            tensors.update({(name if k == 0 else f"head{k}.{name}"): v for name, v in tt.items()})
            extras.append(ex)
        return tensors, extras[0] | {"heads": extras}

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], extra: dict[str, Any]) -> None:
        heads = extra.get("heads")
        if not isinstance(heads, list) or len(heads) != len(self.trainers):
            raise ValueError(f"trainer state holds {len(heads) if isinstance(heads, list) else 0} "
                             f"ensemble heads, the policy {len(self.trainers)}")
        for k, t in enumerate(self.trainers):
            if k == 0:
                mine = {n: v for n, v in tensors.items() if not n.startswith("head")}
            else:
                mine = {n.removeprefix(f"head{k}."): v for n, v in tensors.items()
                        if n.startswith(f"head{k}.")}
            t.load_state_tensors(mine, heads[k])
