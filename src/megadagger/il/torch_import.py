"""Import an MLP trained elsewhere from a PyTorch state dict into an :class:`MLPPolicy`.

The state dict must hold the ``Linear`` layers of one ``nn.Sequential`` of linear layers with
activations between them, under one prefix: ``mlp.0.weight, mlp.0.bias, mlp.2.weight, …`` (the
authors' ``AgentPolicyMLP`` of Sun et al., whose ``nn.Sequential`` is ``Linear, ReLU, Linear,
ReLU, Linear``), ``net.0.weight, …`` or, with no prefix, ``0.weight, …``. The layers are taken in
index order; the indices between them (the activations) hold no tensors. A state dict does not
record the activation: :class:`MLPPolicy` applies ReLU, as ``AgentPolicyMLP`` does.

The file is read with ``torch.load(weights_only=True, map_location="cpu")``: tensors and plain
containers only, never arbitrary pickled objects, and tensors saved on a GPU load on the CPU.
Everything else is refused with :class:`~megadagger.il.policy.PolicyLoadError` naming the file
and the key: a file torch cannot read, anything but a mapping of names to tensors, a layer
without its bias, shapes that do not chain (layer ``k``'s output size must be layer ``k+1``'s
input size), non-floating or non-finite weights. Half and double precision are converted to
float32 (the policy's precision), which :func:`import_state_dict` records in the card.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
from pathlib import Path
from typing import Any

import torch

from megadagger.il.policy import MLPPolicy, PolicyLoadError

__all__ = ["import_state_dict", "sequential_linear_layers"]

_KEY = re.compile(r"^(?:(?P<prefix>.*)\.)?(?P<index>\d+)\.(?P<kind>weight|bias)$")


def sequential_linear_layers(state: Any, where: str = "state dict") -> tuple[str, list[tuple[torch.Tensor, torch.Tensor]]]:
    """The ``(weight (out, in), bias (out,))`` pairs of ``state``'s linear layers in index order,
    and their common prefix (``""`` for none); raises ``PolicyLoadError`` naming ``where``."""
    if not isinstance(state, dict) or not state:
        raise PolicyLoadError(f"{where}: expected a state dict (a mapping of parameter names to "
                              f"tensors), got {type(state).__name__}{' (empty)' if isinstance(state, dict) else ''}")
    layers: dict[int, dict[str, torch.Tensor]] = {}
    prefixes = set()
    for name, value in state.items():
        m = _KEY.match(str(name))
        if m is None:
            raise PolicyLoadError(f"{where}: key {name!r} is not '<prefix>.<index>.weight' or "
                                  "'<prefix>.<index>.bias' of an nn.Sequential of Linear layers")
        if not isinstance(value, torch.Tensor):
            raise PolicyLoadError(f"{where}: {name!r} is a {type(value).__name__}, not a tensor")
        prefixes.add(m["prefix"] or "")
        layers.setdefault(int(m["index"]), {})[m["kind"]] = value
    if len(prefixes) != 1:
        raise PolicyLoadError(f"{where}: the keys have several prefixes ({sorted(prefixes)}); "
                              "expected the layers of one nn.Sequential")
    prefix = prefixes.pop()
    dot = f"{prefix}." if prefix else ""
    out: list[tuple[torch.Tensor, torch.Tensor]] = []
    for index in sorted(layers):
        p = layers[index]
        for kind in ("weight", "bias"):
            if kind not in p:
                raise PolicyLoadError(f"{where}: layer {dot}{index} has no {kind} "
                                      f"('{dot}{index}.{kind}' is missing)")
        w, b = p["weight"], p["bias"]
        if w.ndim != 2 or b.ndim != 1 or b.shape[0] != w.shape[0]:
            raise PolicyLoadError(f"{where}: layer {dot}{index} is not a Linear layer: weight "
                                  f"{list(w.shape)}, bias {list(b.shape)} (expected (out, in) and (out,))")
        for kind, t in (("weight", w), ("bias", b)):
            if not t.is_floating_point():
                raise PolicyLoadError(f"{where}: '{dot}{index}.{kind}' has dtype "
                                      f"{str(t.dtype).removeprefix('torch.')}, not floating point")
            if not torch.isfinite(t).all():
                raise PolicyLoadError(f"{where}: '{dot}{index}.{kind}' holds NaN or infinite values")
        if out and out[-1][0].shape[0] != w.shape[1]:
            raise PolicyLoadError(f"{where}: layer {dot}{index} takes {w.shape[1]} inputs but the "
                                  f"layer before it gives {out[-1][0].shape[0]} outputs")
        out.append((w, b))
    return prefix, out


def import_state_dict(path: str | os.PathLike[str], *, obs_spec: dict[str, Any] | None = None,
                      action_spec: dict[str, Any] | None = None) -> MLPPolicy:
    """An :class:`MLPPolicy` with the weights of the state dict file ``path`` (module docs).

    ``obs_spec`` / ``action_spec``: the card's observation and action layouts (default: just
    their sizes). The card's ``training`` records where the weights came from: the file name,
    its SHA-256, the key prefix and the source dtype.
    """
    p = Path(path)
    if not p.is_file():
        raise PolicyLoadError(f"{p}: no such file")
    data = p.read_bytes()  # once: hashed for the card and loaded
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises UnpicklingError, RuntimeError, EOFError, ...
        raise PolicyLoadError(f"{p}: not a PyTorch state dict that loads with weights_only=True "
                              f"(tensors and plain containers only; nothing else is unpickled): "
                              f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from e
    prefix, layers = sequential_linear_layers(state, where=str(p))
    dtypes = sorted({str(t.dtype).removeprefix("torch.") for wb in layers for t in wb})
    obs_dim, act_dim = layers[0][0].shape[1], layers[-1][0].shape[0]
    hidden = tuple(int(w.shape[0]) for w, _ in layers[:-1])
    pol = MLPPolicy(int(obs_dim), int(act_dim), hidden, obs_spec=obs_spec, action_spec=action_spec)
    with torch.no_grad():
        for layer, (w, b) in zip(pol.layers, layers, strict=True):
            layer.weight.copy_(w.to(torch.float32))
            layer.bias.copy_(b.to(torch.float32))
    pol.train_config = {"imported_from": {"file": p.name,
                                          "sha256": hashlib.sha256(data).hexdigest(),
                                          "format": "torch state dict (nn.Sequential of Linear)",
                                          "prefix": prefix, "dtype": dtypes,
                                          "activation_assumed": "relu"}}
    return pol
