"""Columnar dataset with provenance: the append-only raw log and the curated training view.

Every sample ever recorded stays in the raw log with where it came from (expert, rollout, step),
its scores (sigma, progress), its pose if the task gave one, and what happened to it (kept,
dropped by the data filter and why, randomly truncated, label replaced by conflict resolution and
by which sample). The training view is the set of rows whose status is ``KEPT``, with their current
labels. Because dropped rows are never deleted, an ablation can reuse identical rollouts.

Storage: numpy column buffers with capacity doubling (amortised O(1) appends). Files: Parquet
(pyarrow) with the schema name and version in the file's key-value metadata; rollout metadata is
stored there too as JSON. Loading checks both and raises :class:`DatasetError` naming the file.
"""

from __future__ import annotations

import json
import os
from enum import IntEnum
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["Status", "Relabel", "Dataset", "DatasetError", "SCHEMA_NAME", "SCHEMA_VERSION"]

SCHEMA_NAME = "megadagger.il.dataset"
SCHEMA_VERSION = 1


class DatasetError(RuntimeError):
    """A dataset file is missing, corrupt, foreign or of an unsupported schema version."""


class Status(IntEnum):
    """Why a row is (not) in the training view."""

    KEPT = 0
    FILTERED_UNSAFE = 1  # the recorded sample whose sigma fell below the filter threshold
    FILTERED_BETA = 2  # one of the beta recorded samples before an unsafe step
    FILTERED_OUTCOME = 3  # beta cut applied because the episode ended with a listed outcome
    TRUNCATED_RANDOM = 4  # the paper's control: random truncation to the filter's size
    NOT_LABELLED = 5  # logged for the record only: a step the novice drove, nobody corrected it


class Relabel(IntEnum):
    """Whether the current label differs in origin from the recorded one."""

    NONE = 0
    CONFLICT = 1  # replaced by conflict resolution; see ``replaced_by``


_SCALAR_COLUMNS: dict[str, Any] = {
    "expert_id": np.int16,
    "rollout_id": np.int32,
    "step": np.int32,
    "safety": np.float32,
    "progress": np.float32,
    "status": np.int8,
    "relabel": np.int8,
    "replaced_by": np.int64,  # row of the sample whose label this one received, -1 if none
    "replaced_at": np.int32,  # rollout id after which the label was last replaced, -1 if never
    "expert_in_control": np.bool_,
}


class Dataset:
    """Growing columnar store of samples (rows) with provenance.

    Columns (N rows): ``obs (N, obs_dim) float32``, ``action (N, act_dim) float32`` current label,
    ``original_action`` the label as recorded, ``pose (N, 3) float32`` (NaN if none), and the
    scalar columns in ``_SCALAR_COLUMNS``, and ``novice_action (N, act_dim)`` (the novice's command
    on that step, NaN where it was not asked; optional in files). Use :meth:`column` for a read-only view.
    """

    def __init__(self, obs_dim: int, act_dim: int, capacity: int = 1024) -> None:
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self._n = 0
        self._cap = max(1, int(capacity))
        self._cols: dict[str, np.ndarray] = self._alloc(self._cap)
        self.rollouts: list[dict[str, Any]] = []  # one JSON-able record per rollout
        self.version = 0  # bumped on every change (trainers use it to refresh caches)

    def _alloc(self, cap: int) -> dict[str, np.ndarray]:
        cols = {
            "obs": np.zeros((cap, self.obs_dim), np.float32),
            "action": np.zeros((cap, self.act_dim), np.float32),
            "original_action": np.zeros((cap, self.act_dim), np.float32),
            "pose": np.full((cap, 3), np.nan, np.float32),
            "novice_action": np.full((cap, self.act_dim), np.nan, np.float32),
        }
        for name, dt in _SCALAR_COLUMNS.items():
            cols[name] = np.zeros(cap, dt)
        return cols

    def __len__(self) -> int:
        return self._n

    def column(self, name: str) -> np.ndarray:
        """Read-only view of the first ``len(self)`` rows of a column."""
        v = self._cols[name][: self._n]
        v = v.view()
        v.flags.writeable = False
        return v

    def _grow(self, need: int) -> None:
        if need <= self._cap:
            return
        cap = self._cap
        while cap < need:
            cap *= 2
        new = self._alloc(cap)
        for k, v in self._cols.items():
            new[k][: self._n] = v[: self._n]
        self._cols, self._cap = new, cap

    def append(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        *,
        expert_id: int | np.ndarray,
        rollout_id: int | np.ndarray,
        step: np.ndarray,
        safety: np.ndarray,
        progress: np.ndarray,
        status: np.ndarray | None = None,
        pose: np.ndarray | None = None,
        expert_in_control: np.ndarray | None = None,
        novice_action: np.ndarray | None = None,
    ) -> np.ndarray:
        """Append k samples (arrays with leading dim k); return their row indices ``(k,)``.

        ``novice_action`` ``(k, act_dim)``: the novice's command on each step (NaN where the
        novice was not asked), kept for the record (interventions, effort); never trained on.
        """
        obs = np.asarray(obs, np.float32).reshape(-1, self.obs_dim)
        k = obs.shape[0]
        action = np.asarray(action, np.float32).reshape(k, self.act_dim)
        s, e = self._n, self._n + k
        self._grow(e)
        c = self._cols
        c["obs"][s:e] = obs
        c["action"][s:e] = action
        c["original_action"][s:e] = action
        c["pose"][s:e] = np.nan if pose is None else np.asarray(pose, np.float32).reshape(k, 3)
        c["expert_id"][s:e] = expert_id
        c["rollout_id"][s:e] = rollout_id
        c["step"][s:e] = step
        c["safety"][s:e] = safety
        c["progress"][s:e] = progress
        c["status"][s:e] = Status.KEPT if status is None else status
        c["relabel"][s:e] = Relabel.NONE
        c["replaced_by"][s:e] = -1
        c["replaced_at"][s:e] = -1
        c["expert_in_control"][s:e] = True if expert_in_control is None else expert_in_control
        c["novice_action"][s:e] = np.nan if novice_action is None else np.asarray(
            novice_action, np.float32).reshape(k, self.act_dim)
        self._n = e
        self.version += 1
        return np.arange(s, e, dtype=np.int64)

    def set_labels(self, rows: np.ndarray, labels: np.ndarray, *, replaced_by: np.ndarray,
                   at_rollout: int) -> None:
        """Replace labels of ``rows`` by conflict resolution; ``replaced_by`` are winner rows."""
        rows = np.asarray(rows, np.int64)
        if rows.size == 0:
            return
        c = self._cols
        c["action"][rows] = labels
        c["relabel"][rows] = Relabel.CONFLICT
        c["replaced_by"][rows] = replaced_by
        c["replaced_at"][rows] = at_rollout
        self.version += 1

    def set_status(self, rows: np.ndarray, status: Status | np.ndarray) -> None:
        """Set the status of ``rows`` (e.g. a late filter decision)."""
        self._cols["status"][np.asarray(rows, np.int64)] = status
        self.version += 1

    def training_rows(self) -> np.ndarray:
        """Row indices of the training view (status KEPT), ascending."""
        return np.flatnonzero(self._cols["status"][: self._n] == Status.KEPT)

    def training_view(self) -> tuple[np.ndarray, np.ndarray]:
        """``(obs (K, obs_dim), action (K, act_dim))`` copies of the training view."""
        rows = self.training_rows()
        return self._cols["obs"][rows], self._cols["action"][rows]

    def add_rollout(self, record: dict[str, Any]) -> None:
        """Store one rollout's metadata (JSON-able values)."""
        self.rollouts.append(dict(record))
        self.version += 1

    # ---------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write a Parquet file atomically (tmp file then ``os.replace``)."""
        path = Path(path)
        n = self._n
        c = self._cols

        def fixed(a: np.ndarray) -> pa.Array:
            return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), a.shape[1])

        arrays = {
            "obs": fixed(c["obs"][:n]),
            "action": fixed(c["action"][:n]),
            "original_action": fixed(c["original_action"][:n]),
            "pose": fixed(c["pose"][:n]),
            "novice_action": fixed(c["novice_action"][:n]),
        }
        for name in _SCALAR_COLUMNS:
            arrays[name] = pa.array(c[name][:n])
        meta = {
            "schema": SCHEMA_NAME,
            "version": str(SCHEMA_VERSION),
            "obs_dim": str(self.obs_dim),
            "act_dim": str(self.act_dim),
            "rollouts": json.dumps(self.rollouts),
            "status_codes": json.dumps({s.name: int(s) for s in Status}),
        }
        table = pa.table(arrays).replace_schema_metadata(
            {f"megadagger.{k}": v for k, v in meta.items()})
        tmp = path.with_name(path.name + ".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Dataset:
        """Read a file written by :meth:`save`; :class:`DatasetError` on anything else."""
        path = Path(path)
        try:
            table = pq.read_table(path)
        except FileNotFoundError as e:
            raise DatasetError(f"{path}: no such dataset file") from e
        except (pa.ArrowException, OSError) as e:
            raise DatasetError(f"{path}: not a readable Parquet file ({e})") from e
        meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
        if meta.get("megadagger.schema") != SCHEMA_NAME:
            raise DatasetError(f"{path}: not a megadagger dataset (schema metadata missing)")
        version = int(meta.get("megadagger.version", "-1"))
        if version != SCHEMA_VERSION:
            raise DatasetError(
                f"{path}: dataset schema version {version}, this code reads {SCHEMA_VERSION}")
        try:
            ds = cls(int(meta["megadagger.obs_dim"]), int(meta["megadagger.act_dim"]),
                     capacity=max(1, table.num_rows))
            n = table.num_rows

            def mat(name: str, width: int) -> np.ndarray:
                col = table.column(name).combine_chunks()
                return col.values.to_numpy(zero_copy_only=False).reshape(n, width)

            ds._cols["obs"][:n] = mat("obs", ds.obs_dim)
            ds._cols["action"][:n] = mat("action", ds.act_dim)
            ds._cols["original_action"][:n] = mat("original_action", ds.act_dim)
            ds._cols["pose"][:n] = mat("pose", 3)
            if "novice_action" in table.column_names:  # optional: files before it lack it
                ds._cols["novice_action"][:n] = mat("novice_action", ds.act_dim)
            for name, dt in _SCALAR_COLUMNS.items():
                ds._cols[name][:n] = table.column(name).to_numpy().astype(dt)
            ds._n = n
            ds.rollouts = json.loads(meta["megadagger.rollouts"])
        except (KeyError, ValueError, pa.ArrowException) as e:
            raise DatasetError(f"{path}: corrupt megadagger dataset ({e})") from e
        return ds
