"""The novice: an MLP with optional input normalisation, saved as safetensors plus a JSON card.

Architecture (paper, Table I): obs_dim -> 256 -> ReLU -> 256 -> ReLU -> act_dim, linear output.

Input normalisation (``normalization``):

* ``"none"`` (default, the paper/authors): raw observations (racing: ranges in metres);
* ``"scale"``: ``x * scale`` with a fixed scalar (e.g. 1/30 for ranges up to 30 m); known in
  advance, so it never changes during training;
* ``"standardize"``: per-feature ``(x - mean) / std`` fitted once, on the training view at the
  first update (``Trainer`` calls :meth:`MLPPolicy.fit_normalizer`), then frozen (refitting later
  would silently change what the trained weights mean). std is floored at 1e-6.

The normaliser lives in buffers ``in_shift`` and ``in_scale`` (``x' = (x - shift) * scale``), so it
is saved with the weights and applied by :meth:`predict` and ``forward``.

Files: ``policy.safetensors`` (tensors only, no pickle) and ``policy.json`` (the card: format,
version, observation spec, action order and units, hidden sizes, normalisation, training
config). :meth:`MLPPolicy.load` refuses pickle-based files (``torch.save``) with
:class:`PolicyLoadError`. An ensemble novice's directory (card field ``"ensemble"``,
:mod:`megadagger.il.ensemble`) loads as one MLP computing the heads' mean action.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

__all__ = ["MLPPolicy", "PolicyLoadError", "CARD_FORMAT", "CARD_VERSION"]

CARD_FORMAT = "megadagger.il.policy"
CARD_VERSION = 1
_NORMALIZATIONS = ("none", "scale", "standardize")


class PolicyLoadError(RuntimeError):
    """A policy file is missing, foreign, pickle-based or inconsistent with its card."""


_EXPECTED = "expected a policy directory (policy.safetensors + policy.json)"


def _check_card_fields(card: Any, card_path: Path) -> None:
    """Every field a policy is built from, present and of its type; the error names the field."""
    if not isinstance(card, dict):
        raise PolicyLoadError(f"{card_path}: a policy card must be a JSON object")

    def whole(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool) and v >= 1

    for name, ok, what in (
            ("obs_dim", whole, "a whole number >= 1"), ("act_dim", whole, "a whole number >= 1"),
            ("hidden", lambda v: isinstance(v, list) and all(whole(h) for h in v), "a list of layer widths >= 1"),
            ("normalization", lambda v: isinstance(v, str), "a string")):
        if name not in card:
            raise PolicyLoadError(f"{card_path}: policy card has no field {name!r}")
        if not ok(card[name]):
            raise PolicyLoadError(f"{card_path}: policy card field {name!r} must be {what}, got {card[name]!r}")


def _check_kind(p: Path) -> None:
    """Refuse, with what was found, a path that is not a policy directory or weights file."""
    if not p.exists():
        raise PolicyLoadError(f"{p}: no such policy directory or file; {_EXPECTED}")
    if p.is_file():
        if p.suffix == ".safetensors":
            return
        with open(p, "rb") as f:
            head = f.read(64)
        if p.suffix == ".onnx" or (head[:1] == b"\x08" and b"pytorch" in head):
            kind = "an ONNX model (a deployment export)"
        elif head[:4] == b"PAR1":
            kind = "a Parquet file (a dataset?)"
        elif p.name == "policy.json":
            return
        else:
            kind = "a file"
        raise PolicyLoadError(f"{p} is {kind}; {_EXPECTED}, e.g. the directory "
                              "`megadagger export` was given")
    if not (p / "policy.safetensors").exists():
        inner = p / "policy"
        onnx = sorted(p.glob("*.onnx"))
        if (inner / "policy.safetensors").exists():
            hint = f"; it holds one in {inner}: pass that"
        elif onnx:
            hint = f"; it holds ONNX model(s) ({', '.join(x.name for x in onnx)}), which are " \
                   "deployment exports, not loadable policies"
        else:
            hint = ""
        raise PolicyLoadError(f"{p}: no policy.safetensors in this directory; {_EXPECTED}{hint}")



def save_policy_files(module: nn.Module, card: dict[str, Any], path_dir: str | os.PathLike[str]) -> Path:
    """Write ``module``'s weights (``policy.safetensors``) and ``card`` (``policy.json``) into
    ``path_dir`` (created), each through a temporary file and a rename; returns the folder."""
    d = Path(path_dir)
    d.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    save_file(tensors, str(d / "policy.safetensors.tmp"))
    os.replace(d / "policy.safetensors.tmp", d / "policy.safetensors")
    (d / "policy.json.tmp").write_text(json.dumps(card, indent=2))
    os.replace(d / "policy.json.tmp", d / "policy.json")
    return d


def load_checked_weights(module: nn.Module, weights: Path) -> None:
    """Load the safetensors file ``weights`` into ``module`` (strict), refusing (PolicyLoadError
    naming the file) a file that is not safetensors, a tensor of another dtype (never cast) and
    weights whose names or shapes do not match."""
    try:
        state = load_file(str(weights))
    except Exception as e:  # safetensors raises its own error types
        raise PolicyLoadError(f"{weights}: not a valid safetensors file ({e})") from e
    expected = module.state_dict()
    for name, t in state.items():
        if name in expected and t.dtype != expected[name].dtype:
            raise PolicyLoadError(f"{weights}: tensor {name!r} has dtype {str(t.dtype).removeprefix('torch.')}, "
                                  f"expected {str(expected[name].dtype).removeprefix('torch.')} (refusing to "
                                  "cast it)")
        if name in expected and tuple(t.shape) != tuple(expected[name].shape):
            raise PolicyLoadError(f"{weights}: tensor {name!r} has shape {list(t.shape)}, the card "
                                  f"gives {list(expected[name].shape)} (its obs_dim, act_dim and hidden "
                                  "must match the weights)")
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise PolicyLoadError(f"{weights}: weights do not match the card ({e})") from e

class MLPPolicy(nn.Module):
    """MLP novice policy. ``forward``: ``(N, obs_dim)`` float32 -> ``(N, act_dim)``."""

    def __init__(self, obs_dim: int = 108, act_dim: int = 2, hidden: tuple[int, ...] = (256, 256),
                 normalization: str = "none", scale: float = 1.0,
                 obs_spec: dict[str, Any] | None = None,
                 action_spec: dict[str, Any] | None = None) -> None:
        super().__init__()
        if normalization not in _NORMALIZATIONS:
            raise ValueError(f"normalization must be one of {_NORMALIZATIONS}")
        self.obs_dim, self.act_dim, self.hidden = int(obs_dim), int(act_dim), tuple(hidden)
        self.normalization = normalization
        self.obs_spec = obs_spec or {"dim": self.obs_dim}
        self.action_spec = action_spec or {"dim": self.act_dim}
        self.train_config: dict[str, Any] = {}
        sizes = (self.obs_dim, *self.hidden, self.act_dim)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:],
                                                                     strict=True))
        self.register_buffer("in_shift", torch.zeros(self.obs_dim))
        self.register_buffer("in_scale", torch.full((self.obs_dim,),
                                                    float(scale) if normalization == "scale"
                                                    else 1.0))
        self.register_buffer("normalizer_fitted",
                             torch.tensor(normalization != "standardize"))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        if self.normalization == "none":
            return x
        return (x - self.in_shift) * self.in_scale

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_normalized(self.normalize(x))

    def forward_normalized(self, x: torch.Tensor) -> torch.Tensor:
        """The network on already normalised input ``(N, obs_dim)`` -> ``(N, act_dim)``."""
        return self.layers[-1](self.hidden_normalized(x))

    def hidden_normalized(self, x: torch.Tensor) -> torch.Tensor:
        """The last hidden layer's activations (after its ReLU) on already normalised input,
        ``(N, obs_dim)`` -> ``(N, hidden[-1])`` (the input itself without hidden layers)."""
        for layer in self.layers[:-1]:
            x = torch.relu(layer(x))
        return x

    @torch.no_grad()
    def fit_normalizer(self, obs: np.ndarray) -> None:
        """Fit ``standardize`` statistics on ``(N, obs_dim)`` observations once; later calls no-op."""
        if self.normalization != "standardize" or bool(self.normalizer_fitted):
            return
        x = torch.as_tensor(np.asarray(obs, np.float64))
        self.in_shift.copy_(x.mean(0).float())
        self.in_scale.copy_(1.0 / x.std(0, correction=0).clamp_min(1e-6).float())
        self.normalizer_fitted.fill_(True)

    @torch.no_grad()
    def features(self, obs: np.ndarray, batch_rows: int = 65536) -> np.ndarray:
        """The last hidden layer's activations (after its ReLU), the representation the output
        layer reads: ``(N, obs_dim)`` -> ``(N, hidden[-1])`` float32, in ``batch_rows`` chunks.
        A network without hidden layers gives its normalised input. Used by the resolver's
        ``resolver_features="novice"`` (docs/learning.md)."""
        x_all = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        dev = self.layers[0].weight.device
        width = self.hidden[-1] if self.hidden else self.obs_dim
        out = np.empty((x_all.shape[0], width), dtype=np.float32)
        for lo in range(0, x_all.shape[0], batch_rows):
            x = self.normalize(torch.from_numpy(x_all[lo:lo + batch_rows]).to(dev))
            out[lo:lo + batch_rows] = self.hidden_normalized(x).cpu().numpy()
        return out

    @torch.no_grad()
    def predict(self, obs: np.ndarray) -> np.ndarray:
        """Batched inference: ``(N, obs_dim)`` or ``(obs_dim,)`` -> ``(N, act_dim)`` / ``(act_dim,)``."""
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        dev = self.layers[0].weight.device
        y = self(torch.from_numpy(x.reshape(-1, self.obs_dim)).to(dev)).cpu().numpy()
        return y[0] if single else y

    # ------------------------------------------------------------------ files
    def card(self) -> dict[str, Any]:
        return {
            "format": CARD_FORMAT,
            "version": CARD_VERSION,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(self.hidden),
            "activation": "relu",
            "normalization": self.normalization,
            "observation": self.obs_spec,
            "action": self.action_spec,
            "training": self.train_config,
            "weights": "policy.safetensors",
        }

    def save(self, path_dir: str | os.PathLike[str]) -> Path:
        """Write ``policy.safetensors`` and ``policy.json`` into ``path_dir`` (created)."""
        return save_policy_files(self, self.card(), path_dir)

    @classmethod
    def load(cls, path: str | os.PathLike[str], device: str = "cpu") -> MLPPolicy:
        """Load from a directory written by :meth:`save` (or its ``policy.safetensors``); an
        :class:`~megadagger.il.ensemble.EnsemblePolicy`'s directory gives its mean-action MLP
        (:meth:`~megadagger.il.ensemble.EnsemblePolicy.as_mlp`)."""
        p = Path(path)
        _check_kind(p)
        if p.is_file() and p.name == "policy.json":
            p = p.parent
        d = p if p.is_dir() else p.parent
        weights = d / "policy.safetensors" if p.is_dir() else p
        if not weights.exists():
            raise PolicyLoadError(f"{weights}: no such policy file")
        with open(weights, "rb") as f:
            head = f.read(9)
        # a safetensors file starts with its header length (u64 little-endian), then "{"; a
        # header length of 128 mod 256 also starts with 0x80, the pickle protocol marker
        safetensors_like = len(head) == 9 and head[8:9] == b"{"
        if not safetensors_like and (head[:2] == b"PK" or head[:1] == b"\x80"):
            raise PolicyLoadError(
                f"{weights}: looks like a pickle / torch.save file; refusing to load it "
                "(only safetensors weights are accepted)")
        card_path = d / "policy.json"
        try:
            card = json.loads(card_path.read_text())
        except (OSError, ValueError) as e:
            raise PolicyLoadError(f"{card_path}: missing or unreadable policy card ({e})") from e
        if not isinstance(card, dict):
            raise PolicyLoadError(f"{card_path}: a policy card must be a JSON object, got a "
                                  f"{type(card).__name__}")
        if card.get("format") != CARD_FORMAT or card.get("version") != CARD_VERSION:
            raise PolicyLoadError(f"{card_path}: not a megadagger policy card of version "
                                  f"{CARD_VERSION}")
        if "ensemble" in card and cls is MLPPolicy:  # an ensemble novice acts with its mean
            from .ensemble import EnsemblePolicy
            return EnsemblePolicy.load(d, device=device).as_mlp().to(device)
        _check_card_fields(card, card_path)
        try:
            pol = cls(card["obs_dim"], card["act_dim"], tuple(card["hidden"]),
                      normalization=card["normalization"], obs_spec=card.get("observation"),
                      action_spec=card.get("action"))
        except (TypeError, ValueError) as e:
            raise PolicyLoadError(f"{card_path}: invalid policy card ({e})") from e
        pol.train_config = card.get("training", {})
        load_checked_weights(pol, weights)
        return pol.to(device)
