"""Columnar dataset with provenance: the append-only raw log and the curated training view.

Every sample ever recorded stays in the raw log with where it came from (expert, rollout, step),
its scores (sigma, progress), the per-sample extras its task declares (e.g. a vehicle's pose; see
:mod:`megadagger.il.interfaces`), and what happened to it (kept,
dropped by the data filter and why, randomly truncated, label replaced by conflict resolution and
by which sample). The training view is the set of rows whose status is ``KEPT``, with their current
labels. Because dropped rows are never deleted, an ablation can reuse identical rollouts.

Storage: numpy column buffers with capacity doubling (amortised O(1) appends). Files: Parquet
(pyarrow) with the schema name and version in the file's key-value metadata; rollout metadata is
stored there too as JSON, and so is the extras declaration. Loading checks both and raises
:class:`DatasetError` naming the file. Schema version 1 (files written before extras existed) had
a fixed ``pose (N, 3)`` column; such a file loads with ``pose`` as its one float32 ``(3,)`` extra.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from enum import IntEnum
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .interfaces import Extra, normalize_extras

__all__ = ["Status", "Relabel", "Dataset", "DatasetError", "SCHEMA_NAME", "SCHEMA_VERSION"]

SCHEMA_NAME = "megadagger.il.dataset"
SCHEMA_VERSION = 2  # 2: per-sample extras declared in the metadata; 1: a fixed pose column
_READABLE_VERSIONS = (1, 2)
_V1_EXTRAS = {"pose": Extra((3,), "float32")}  # version 1's fixed column, read as an extra


def _check_column_types(table: pa.Table, path: Path, obs_dim: int, act_dim: int,
                        extras: dict[str, Extra]) -> None:
    """Every column the file has must have the type :meth:`Dataset.save` writes (values are
    never cast: an integer observation or a float64 label is a file of another writer); raises
    :class:`DatasetError` naming the file, the column, its type and the expected one. A column
    that is missing is left to the reader (a ``KeyError``, reported as a corrupt file)."""
    want: dict[str, pa.DataType] = {
        name: pa.list_(pa.float32(), width)
        for name, width in (("obs", obs_dim), ("action", act_dim), ("original_action", act_dim),
                            ("novice_action", act_dim))}
    want.update({name: pa.from_numpy_dtype(np.dtype(dt)) for name, dt in _SCALAR_COLUMNS.items()})
    for name, spec in extras.items():
        value = pa.from_numpy_dtype(np.dtype(spec.dtype))
        want[name] = pa.list_(value, int(np.prod(spec.shape))) if spec.shape else value
    def describe(t: pa.DataType) -> str:  # "float32 x 4" for a list of 4 float32 values
        try:
            if pa.types.is_fixed_size_list(t):
                return f"{describe(t.value_type)} x {t.list_size}"
            return np.dtype(t.to_pandas_dtype()).name
        except (NotImplementedError, TypeError):
            return str(t)

    for name, expected in want.items():
        if name in table.column_names and table.schema.field(name).type != expected:
            raise DatasetError(f"{path}: column {name!r} holds {describe(table.schema.field(name).type)}, "
                               f"expected {describe(expected)} (values are not cast)")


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
    ORACLE_DROPPED = 6  # MethodConfig.oracle_drop_flagged: the task flagged the episode's labels as bad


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
    ``original_action`` the label as recorded, the scalar columns in ``_SCALAR_COLUMNS``,
    ``novice_action (N, act_dim)`` (the novice's command on that step, NaN where it was not asked;
    optional in files), and one column ``(N, *shape)`` per declared extra (``extras``: name ->
    per-sample shape or :class:`~megadagger.il.interfaces.Extra`, e.g. ``{"pose": (3,)}``; float
    extras hold NaN where a row has none). Use :meth:`column` for a read-only view of any column.
    """

    def __init__(self, obs_dim: int, act_dim: int, capacity: int = 1024, *,
                 extras: Mapping[str, Any] | None = None) -> None:
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self._extras = normalize_extras(extras, "Dataset(extras=...)")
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
            "novice_action": np.full((cap, self.act_dim), np.nan, np.float32),
        }
        for name, dt in _SCALAR_COLUMNS.items():
            cols[name] = np.zeros(cap, dt)
        for name, spec in self._extras.items():
            dt = np.dtype(spec.dtype)
            cols[name] = np.full((cap, *spec.shape), np.nan if dt.kind == "f" else 0, dt)
        return cols

    @property
    def extras(self) -> dict[str, Extra]:
        """The declared extras, ``{name: Extra(shape, dtype)}`` (a copy); ``{}`` if none."""
        return dict(self._extras)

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
        expert_in_control: np.ndarray | None = None,
        novice_action: np.ndarray | None = None,
        extras: Mapping[str, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Append k samples (arrays with leading dim k); return their row indices ``(k,)``.

        ``novice_action`` ``(k, act_dim)``: the novice's command on each step (NaN where the
        novice was not asked), kept for the record (interventions, effort); never trained on.
        ``extras``: ``{name: (k, *shape)}`` values of the declared extras (a single sample may
        also be given as ``shape``). A float extra left out is NaN for these rows; an int/bool
        one left out, an undeclared name or a wrong shape is a ``ValueError`` naming the extra.
        """
        obs = np.asarray(obs, np.float32).reshape(-1, self.obs_dim)
        k = obs.shape[0]
        action = np.asarray(action, np.float32).reshape(k, self.act_dim)
        extra_values = self._check_extras(extras, k)
        s, e = self._n, self._n + k
        self._grow(e)
        c = self._cols
        c["obs"][s:e] = obs
        c["action"][s:e] = action
        c["original_action"][s:e] = action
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
        for name, v in extra_values.items():
            c[name][s:e] = v
        self._n = e
        self.version += 1
        return np.arange(s, e, dtype=np.int64)

    def _check_extras(self, extras: Mapping[str, Any] | None, k: int) -> dict[str, Any]:
        """The values to write for each declared extra (arrays, or NaN for a float one left out)."""
        given = dict(extras or {})
        undeclared = sorted(set(given) - set(self._extras))
        if undeclared:
            raise ValueError(f"Dataset.append: extra {', '.join(map(repr, undeclared))} not "
                             f"declared by this dataset (declared: {sorted(self._extras) or 'none'})")
        out: dict[str, Any] = {}
        for name, spec in self._extras.items():
            v = given.get(name)
            if v is None:
                if np.dtype(spec.dtype).kind != "f":
                    raise ValueError(f"Dataset.append: missing extra {name!r} ({spec.dtype} "
                                     "extras have no 'none' value)")
                out[name] = np.nan
                continue
            a = np.asarray(v)
            if a.shape != (k, *spec.shape) and not (k == 1 and a.shape == spec.shape):
                raise ValueError(f"Dataset.append: extra {name!r} has shape {a.shape}, expected "
                                 f"{(k, *spec.shape)} for {k} samples")
            out[name] = a.astype(spec.dtype, copy=False).reshape(k, *spec.shape)
        return out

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
            "novice_action": fixed(c["novice_action"][:n]),
        }
        for name in _SCALAR_COLUMNS:
            arrays[name] = pa.array(c[name][:n])
        for name, spec in self._extras.items():
            arrays[name] = fixed(c[name][:n].reshape(n, int(np.prod(spec.shape)))) \
                if spec.shape else pa.array(c[name][:n])
        meta = {
            "schema": SCHEMA_NAME,
            "version": str(SCHEMA_VERSION),
            "obs_dim": str(self.obs_dim),
            "act_dim": str(self.act_dim),
            "rollouts": json.dumps(self.rollouts),
            "status_codes": json.dumps({s.name: int(s) for s in Status}),
            "extras": json.dumps({k: v.to_json() for k, v in self._extras.items()}),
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
            # one open file: a writer's os.replace while we read cannot mix two versions (given a
            # path, pyarrow may open it again between the footer and the pages)
            with open(path, "rb") as f:
                table = pq.read_table(f)
        except FileNotFoundError as e:
            raise DatasetError(f"{path}: no such dataset file") from e
        except (pa.ArrowException, OSError) as e:
            raise DatasetError(f"{path}: not a readable Parquet file ({e})") from e
        meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
        if meta.get("megadagger.schema") != SCHEMA_NAME:
            raise DatasetError(f"{path}: not a megadagger dataset (schema metadata missing)")
        try:
            version = int(meta.get("megadagger.version", "-1"))
        except ValueError:
            version = -1
        if version not in _READABLE_VERSIONS:
            raise DatasetError(f"{path}: dataset schema version {meta.get('megadagger.version')}, "
                               f"this code reads {', '.join(map(str, _READABLE_VERSIONS))}")
        try:
            if version == 1:
                extras: dict[str, Extra] = dict(_V1_EXTRAS)
            else:  # a bad declaration is a ValueError, reported as corrupt below
                extras = normalize_extras(json.loads(meta["megadagger.extras"]),
                                          "extras metadata")
            ds = cls(int(meta["megadagger.obs_dim"]), int(meta["megadagger.act_dim"]),
                     capacity=max(1, table.num_rows), extras=extras)
            n = table.num_rows
            _check_column_types(table, path, ds.obs_dim, ds.act_dim, extras)

            def mat(name: str, width: int) -> np.ndarray:
                col = table.column(name).combine_chunks()
                return col.values.to_numpy(zero_copy_only=False).reshape(n, width)

            ds._cols["obs"][:n] = mat("obs", ds.obs_dim)
            ds._cols["action"][:n] = mat("action", ds.act_dim)
            ds._cols["original_action"][:n] = mat("original_action", ds.act_dim)
            if "novice_action" in table.column_names:  # optional: files before it lack it
                ds._cols["novice_action"][:n] = mat("novice_action", ds.act_dim)
            for name, dt in _SCALAR_COLUMNS.items():
                ds._cols[name][:n] = table.column(name).to_numpy().astype(dt)
            for name, spec in extras.items():
                if spec.shape:
                    v = mat(name, int(np.prod(spec.shape))).reshape(n, *spec.shape)
                else:
                    v = table.column(name).to_numpy(zero_copy_only=False)
                ds._cols[name][:n] = v.astype(spec.dtype)
            ds._n = n
            ds.rollouts = json.loads(meta["megadagger.rollouts"])
        except (KeyError, ValueError, pa.ArrowException) as e:
            raise DatasetError(f"{path}: corrupt megadagger dataset ({e})") from e
        ds._check_finite(path)
        return ds

    def _check_finite(self, path: Path) -> None:
        """Observations, action labels and the safety and progress scores that conflict
        resolution compares must be finite numbers (a NaN would train silently).

        One exception: ``safety`` NaN in *every* row is an unscored recording (a task with no
        safety score, e.g. a :class:`~megadagger.il.gym_task.GymnasiumTask` without
        ``safety_fn``; the filter never fires on it and conflict resolution ranks by progress).
        A NaN in some rows only, or an infinity anywhere, is damage and is refused."""
        n = self._n
        for name in ("obs", "action", "original_action", "safety", "progress"):
            col = self._cols[name][:n]
            col = col if col.ndim > 1 else col[:, None]  # (n, width): a scalar column is width 1
            bad = ~np.isfinite(col).all(axis=1)
            if name == "safety" and np.isinf(col).any():
                bad = np.isinf(col).any(axis=1)  # name the infinity, not the NaN beside it
            elif name == "safety" and np.isnan(col).all():
                continue  # unscored throughout
            if bad.any():
                i = int(np.argmax(bad))
                v = col[i][~np.isfinite(col[i])][0]
                raise DatasetError(
                    f"{path}: column {name!r} holds a non-finite value ({v}) at row {i} (rollout "
                    f"{int(self._cols['rollout_id'][i])}, step {int(self._cols['step'][i])}); "
                    f"{int(bad.sum())} row(s) in all. Observations, action labels, safety and "
                    "progress must be finite"
                    + (" (safety may be NaN in every row, an unscored recording, but not in some "
                       "rows only)" if name == "safety" else ""))
