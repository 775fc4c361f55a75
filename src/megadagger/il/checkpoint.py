"""The training checkpoints of :func:`~megadagger.il.loop.run_training`: writing, reading, and
the one check that a checkpoint may be continued.

A checkpoint directory ``<root>/rollout-<r:07d>/`` holds ``state.json`` (rollouts done, seed,
method config, trainer extras, the run's numpy generator state, the per-rollout history),
``policy/`` (:class:`~megadagger.il.policy.MLPPolicy` or
:class:`~megadagger.il.ensemble.EnsemblePolicy` files), ``trainer.safetensors`` (optimizer
and minibatch generator state) and ``dataset.parquet``; ``<root>/latest`` names the newest one.

:func:`find_checkpoint` is the one place that decides what a resume continues from: the newest
checkpoint whose every file reads back and agrees with the others. A broken newer checkpoint (a
truncated dataset, a missing trainer state, a garbage ``state.json``, a ``latest`` naming a
directory that is not there) is skipped with a :class:`CheckpointWarning` naming the directory and
what is wrong; with none intact the run starts from scratch. Because a run is deterministic,
continuing from an older checkpoint (or from scratch) replays the lost rollouts and ends with the
same dataset and weights as an uninterrupted run. Both ``megadagger train --resume`` and the
experiment units resume through this function (via :func:`run_training`,
:func:`checkpoint_rollouts` and :func:`checkpoint_history`).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from megadagger.jsonable import json_default

from .dataset import Dataset, DatasetError
from .ensemble import EnsemblePolicy, load_any_policy
from .methods import MethodConfig
from .policy import MLPPolicy, PolicyLoadError

__all__ = ["Checkpoint", "CheckpointError", "CheckpointWarning", "check_resumable",
           "checkpoint_history", "checkpoint_rollouts", "find_checkpoint", "save_checkpoint"]

_NAME = re.compile(r"^rollout-(\d{7})$")
_STATE_KEYS = ("rollouts_done", "seed", "config", "trainer", "rng", "history")


class CheckpointError(ValueError):
    """A checkpoint cannot be continued (e.g. it was written by another configuration)."""


class CheckpointWarning(UserWarning):
    """A checkpoint was skipped because it is broken; the message says which and why."""


@dataclass
class Checkpoint:
    """One intact checkpoint, fully read."""

    path: Path
    state: dict[str, Any]
    policy: MLPPolicy | EnsemblePolicy
    trainer_tensors: dict[str, torch.Tensor]
    dataset: Dataset

    @property
    def rollouts_done(self) -> int:
        return int(self.state["rollouts_done"])

    @property
    def history(self) -> list[dict[str, Any]]:
        return list(self.state["history"])


def _read(ck: Path, device: str) -> Checkpoint:
    """Read and cross-check one checkpoint directory; ``ValueError`` saying what is broken."""
    if not ck.is_dir():
        raise ValueError("the directory is missing")
    try:
        state = json.loads((ck / "state.json").read_text())
    except FileNotFoundError:
        raise ValueError("state.json is missing") from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"state.json is not readable JSON ({e})") from None
    if not isinstance(state, dict) or any(k not in state for k in _STATE_KEYS):
        raise ValueError(f"state.json lacks fields (needs {', '.join(_STATE_KEYS)})")
    r = state["rollouts_done"]
    if not isinstance(r, int) or r < 1 or not isinstance(state["history"], list) \
            or len(state["history"]) != r:
        raise ValueError("state.json: rollouts_done and history disagree")
    m = _NAME.match(ck.name)
    if m is not None and int(m.group(1)) != r:
        raise ValueError(f"state.json says {r} rollouts, the directory name {int(m.group(1))}")
    try:
        policy = load_any_policy(ck / "policy", device=device)
    except PolicyLoadError as e:
        raise ValueError(f"policy: {e}") from None
    from safetensors.torch import load_file

    tr = ck / "trainer.safetensors"
    if not tr.is_file():
        raise ValueError("trainer.safetensors (optimizer state) is missing")
    try:
        tensors = load_file(str(tr))
    except Exception as e:  # safetensors raises its own error types
        raise ValueError(f"trainer.safetensors is not readable ({e})") from None
    if "generator" not in tensors:
        raise ValueError("trainer.safetensors lacks the minibatch generator state")
    try:
        ds = Dataset.load(ck / "dataset.parquet")
    except DatasetError as e:
        raise ValueError(f"dataset: {e}") from None
    if len(ds.rollouts) != r:
        raise ValueError(f"dataset.parquet holds {len(ds.rollouts)} rollouts, state.json {r}")
    return Checkpoint(ck, state, policy, tensors, ds)


def _candidates(root: Path) -> tuple[list[Path], str | None]:
    """Checkpoint directories newest first, and a problem with ``latest`` if any."""
    dirs = sorted((p for p in root.glob("rollout-*") if _NAME.match(p.name)), reverse=True)
    problem = None
    latest = root / "latest"
    if latest.exists():
        try:
            name = latest.read_text().strip()
        except (OSError, UnicodeDecodeError):
            name = ""
        target = root / name if name else None
        if target is None or not _NAME.match(name) or not target.is_dir():
            problem = f"{latest} names {name!r}, which is not a checkpoint directory here"
    return dirs, problem


def find_checkpoint(root: str | Path, *, device: str = "cpu",
                    warn: bool = True) -> Checkpoint | None:
    """The newest intact checkpoint under ``root`` (None when there is none).

    Broken newer checkpoints are skipped; with ``warn`` a :class:`CheckpointWarning` names each
    one and what is wrong with it, and which checkpoint (or a fresh start) is used instead.
    """
    root = Path(root)
    if not root.is_dir():
        return None
    dirs, latest_problem = _candidates(root)
    broken: list[str] = [latest_problem] if latest_problem else []
    found = None
    for ck in dirs:
        try:
            found = _read(ck, device)
            break
        except ValueError as e:
            broken.append(f"{ck}: {e}")
    if broken and warn:
        instead = (f"resuming from {found.path.name} ({found.rollouts_done} rollouts) instead"
                   if found is not None else "no intact checkpoint left: starting from scratch")
        warnings.warn(f"broken checkpoint skipped: {'; '.join(broken)}; {instead}",
                      CheckpointWarning, stacklevel=2)
    return found


def checkpoint_rollouts(checkpoint_dir: str | Path) -> int:
    """How many rollouts the newest intact checkpoint in ``checkpoint_dir`` holds (0 if none).

    A resumed :func:`run_training` starts after exactly this many rollouts.
    """
    ck = find_checkpoint(checkpoint_dir, warn=False)
    return 0 if ck is None else ck.rollouts_done


def checkpoint_history(checkpoint_dir: str | Path) -> list[dict[str, Any]]:
    """The per-rollout records of the newest intact checkpoint ([] if none): what a resumed run
    keeps of its log (:func:`megadagger.experiments.rolloutlog.resume_rollout_log`)."""
    ck = find_checkpoint(checkpoint_dir, warn=False)
    return [] if ck is None else ck.history


def _plain(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (tuples become lists, numpy scalars numbers)."""
    return json.loads(json.dumps(obj, default=json_default))


def save_checkpoint(root: Path, r: int, policy: MLPPolicy | EnsemblePolicy, trainer: Any, ds: Dataset,
                    rng: np.random.Generator, cfg: MethodConfig, seed: int,
                    history: list[dict[str, Any]], run_info: dict[str, Any] | None = None) -> Path:
    """Write ``<root>/rollout-<r>`` atomically (a temporary directory, then a rename) and point
    ``<root>/latest`` at it. ``trainer`` is the run's :class:`~megadagger.il.trainer.Trainer`;
    ``run_info`` (JSON-able) identifies what the run trains on, checked by
    :func:`check_resumable`."""
    from safetensors.torch import save_file

    root.mkdir(parents=True, exist_ok=True)
    final = root / f"rollout-{r:07d}"
    tmp = root / f".tmp-rollout-{r:07d}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    policy.save(tmp / "policy")
    tensors, extra = trainer.state_tensors()
    save_file(tensors, str(tmp / "trainer.safetensors"))
    ds.save(tmp / "dataset.parquet")
    state = {"rollouts_done": r, "seed": seed, "config": cfg.to_json(), "trainer": extra,
             "rng": rng.bit_generator.state, "history": history}
    if run_info is not None:
        state["run_info"] = run_info
    (tmp / "state.json").write_text(json.dumps(state, default=json_default))
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    (root / "latest.tmp").write_text(final.name)
    os.replace(root / "latest.tmp", root / "latest")
    return final


def check_resumable(ck: Checkpoint, cfg: MethodConfig, seed: int, num_rollouts: int,
                    run_info: dict[str, Any] | None = None) -> None:
    """Refuse to continue ``ck`` with another method configuration, seed, task (``run_info``)
    or a shorter run: a :class:`CheckpointError` listing every field that differs.

    This is the one resume check of a training run, whichever entry point started it. A field
    added to :class:`MethodConfig` after the checkpoint was written counts as its default there;
    ``device`` may differ (a run may move between machines), and so may the mixture schedule of
    a method that has no mixture (it is unused there); a checkpoint written without
    ``run_info`` (older files) is not checked for it.
    """
    state = ck.state
    saved = {**_plain(MethodConfig().to_json()), **state.get("config", {})}
    now = _plain(cfg.to_json())
    unused = {"device"}  # and DAgger's schedule in methods without the mixture
    if saved.get("control") != "mixture" and now.get("control") != "mixture":
        unused |= {"mixture_start", "mixture_end", "mixture_rollouts"}
    diff = [f"{k} ({saved.get(k)!r} there, {now.get(k)!r} here)"
            for k in sorted(set(saved) | set(now)) if k not in unused and saved.get(k) != now.get(k)]
    if state.get("seed") != seed:
        diff.append(f"seed ({state.get('seed')} there, {seed} here)")
    if run_info is not None and "run_info" in state:
        old, new = state["run_info"], _plain(run_info)
        diff += [f"{k} ({old.get(k)!r} there, {new.get(k)!r} here)"
                 for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    if diff:
        raise CheckpointError(f"{ck.path}: checkpoint written with a different configuration "
                              f"({', '.join(diff)}); use another checkpoint directory or start "
                              "over (resume=False, --no-resume)")
    if ck.rollouts_done > num_rollouts:
        raise CheckpointError(f"{ck.path}: checkpoint holds {ck.rollouts_done} rollouts, more than "
                              f"the {num_rollouts} asked for")
