"""Export a recording (``drive``, ``import-bag``, a training run's dataset) as a Minari dataset,
and import one back (optional extra ``[minari]``).

Layout of the exported dataset (one Minari episode per rollout, rollouts in recording order):

* ``observations`` ``(T+1, obs_dim)`` float32: the observation of each of the T logged steps;
  the observation after the last step is not in the recording, so row T repeats row T-1;
* ``actions`` ``(T, act_dim)``: the current label (the person's / expert's command, after any
  conflict relabel);
* ``rewards`` ``(T,)``: the progress score of the step (ego speed, m/s);
* ``terminations``: True at the last step when the episode ended by an outcome of the scenario
  (overtake or a collision); ``truncations``: True at the last step otherwise (time limit, a
  bag's end);
* ``infos`` (arrays of length T+1, row t describes step t; row T repeats row T-1):
  ``operator_id`` (the expert id), ``p_undesired`` (NaN if unknown), ``safety`` (σ),
  ``intervention`` (the person/expert drove this step), ``status`` (filter status code, see
  :class:`megadagger.il.Status`), ``relabel`` (0 none, 1 conflict), ``replaced_by`` (row of the
  winning sample, -1), ``original_action``, ``novice_action`` (NaN where the novice was not
  asked), ``step``, ``rollout_id``, and ``extra_<name>`` for each of the dataset's per-sample
  extras (e.g. ``extra_pose``, flattened to ``(T+1, size)``). Scalar infos are ``(T+1, 1)``
  arrays (Minari's arrow storage cannot read 1-D info arrays back).

Episode metadata: ``seed`` is the rollout id. The rollout records (operator names, outcomes,
import reports) are written beside the Minari files as ``megadagger_rollouts.json``, and the
extras' declaration (name -> shape, dtype) as ``megadagger_extras.json``, so that an import
restores them; Minari ignores those files.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from megadagger.jsonable import json_default

__all__ = ["MinariError", "export_minari", "import_minari"]

ROLLOUTS_FILE = "megadagger_rollouts.json"
EXTRAS_FILE = "megadagger_extras.json"
_TERMINAL = ("overtake", "collision_wall", "collision_opponent")


class MinariError(RuntimeError):
    """Minari is missing, or a dataset cannot be written/read as asked (the message says which)."""


def _minari():
    try:
        import minari
    except ImportError as e:
        raise MinariError('Minari export/import needs the minari package: pip install '
                          '"megadagger[minari]"') from e
    return minari


@contextmanager
def _datasets_path(root: Path):
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _pad(a: np.ndarray) -> np.ndarray:
    return np.concatenate([a, a[-1:]], axis=0)


def export_minari(ds, out_dir: str | os.PathLike[str], dataset_id: str,
                  description: str | None = None) -> Path:
    """Write ``ds`` (a :class:`megadagger.il.Dataset`) as Minari dataset ``dataset_id`` under
    ``out_dir`` (load it with ``MINARI_DATASETS_PATH=out_dir``). Returns its directory.

    Rollouts without rows are skipped. Raises :class:`MinariError` if the id exists or the
    dataset is empty.
    """
    minari = _minari()
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer

    root = Path(out_dir).resolve()  # minari mis-joins relative roots
    rid = ds.column("rollout_id")
    records = {int(r["rollout_id"]): r for r in ds.rollouts if "rollout_id" in r}
    order = [r for r in dict.fromkeys(int(r["rollout_id"]) for r in ds.rollouts
                                      if "rollout_id" in r)]
    order += sorted(set(np.unique(rid).tolist()) - set(order))
    buffers = []
    step_col = ds.column("step")
    for r in order:
        rows = np.flatnonzero(rid == r)
        if rows.size == 0:
            continue
        rows = rows[np.argsort(step_col[rows], kind="stable")]
        rec = records.get(r, {})
        outcome = rec.get("outcome")
        t = rows.size
        term = np.zeros(t, bool)
        trunc = np.zeros(t, bool)
        (term if outcome in _TERMINAL else trunc)[-1] = True
        pu = rec.get("p_undesired")
        pu = float("nan") if pu is None else float(pu)
        infos = {
            "operator_id": _pad(ds.column("expert_id")[rows].astype(np.int32)),
            "p_undesired": np.full(t + 1, pu, np.float32),
            "safety": _pad(ds.column("safety")[rows].astype(np.float32)),
            "intervention": _pad(ds.column("expert_in_control")[rows].astype(np.bool_)),
            "status": _pad(ds.column("status")[rows].astype(np.int8)),
            "relabel": _pad(ds.column("relabel")[rows].astype(np.int8)),
            "replaced_by": _pad(ds.column("replaced_by")[rows].astype(np.int64)),
            "original_action": _pad(ds.column("original_action")[rows].astype(np.float32)),
            "novice_action": _pad(ds.column("novice_action")[rows].astype(np.float32)),
            "step": _pad(step_col[rows].astype(np.int32)),
            "rollout_id": np.full(t + 1, r, np.int32),
        }
        for name in ds.extras:
            infos[f"extra_{name}"] = _pad(ds.column(name)[rows].copy())
        # Minari's arrow storage cannot decode 1-D info arrays: scalars go as (T+1, 1)
        infos = {k: v.reshape(t + 1, -1) for k, v in infos.items()}
        buffers.append(EpisodeBuffer(
            id=len(buffers), seed=int(r), observations=_pad(ds.column("obs")[rows].copy()),
            actions=ds.column("action")[rows].copy(),
            rewards=ds.column("progress")[rows].astype(np.float64).tolist(),
            terminations=term.tolist(), truncations=trunc.tolist(), infos=infos))
    if not buffers:
        raise MinariError("the dataset holds no samples; nothing exported")
    obs_space = spaces.Box(-np.inf, np.inf, (ds.obs_dim,), np.float32)
    act_space = spaces.Box(-np.inf, np.inf, (ds.act_dim,), np.float32)
    root.mkdir(parents=True, exist_ok=True)
    with _datasets_path(root), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # missing author e-mail, env spec, ...
        try:
            mds = minari.create_dataset_from_buffers(
                dataset_id, buffers, observation_space=obs_space, action_space=act_space,
                algorithm_name="megadagger drive/import-bag recording", author="megadagger",
                description=description or "Overtaking episodes recorded with megadagger: "
                "per-step operator id, P(U), safety, intervention, filter status and relabel "
                "provenance in infos.", data_format="arrow")
        except ValueError as e:
            raise MinariError(f"{root}: {e}") from e
    path = Path(mds.storage.data_path).parent
    (path / ROLLOUTS_FILE).write_text(json.dumps(
        [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
          for k, v in r.items()} for r in ds.rollouts], default=partial(json_default, lenient=True)))
    (path / EXTRAS_FILE).write_text(json.dumps({k: v.to_json() for k, v in ds.extras.items()}))
    return path


def import_minari(root: str | os.PathLike[str], dataset_id: str):
    """Read Minari dataset ``dataset_id`` under ``root`` back into a :class:`Dataset`.

    Per-step ``infos`` written by :func:`export_minari` restore every column; a foreign
    dataset (no such infos) imports with expert id 0, NaN safety, rewards as progress, all
    steps kept. Raises :class:`MinariError` naming the id if it cannot be loaded.
    """
    minari = _minari()
    from megadagger.il.dataset import Dataset

    root = Path(root).resolve()
    with _datasets_path(root):
        try:
            mds = minari.load_dataset(dataset_id)
        except (ValueError, FileNotFoundError, KeyError) as e:
            raise MinariError(f"{root}: cannot load Minari dataset {dataset_id!r} ({e})") from e
        episodes = list(mds.iterate_episodes())
    if not episodes:
        raise MinariError(f"{root}/{dataset_id}: no episodes")
    obs_dim = int(np.asarray(episodes[0].observations).shape[1])
    act_dim = int(np.asarray(episodes[0].actions).shape[1])
    extras_file = Path(mds.storage.data_path).parent / EXTRAS_FILE
    try:
        extras = json.loads(extras_file.read_text()) if extras_file.exists() else {}
        ds = Dataset(obs_dim, act_dim, extras=extras)
    except ValueError as e:
        raise MinariError(f"{extras_file}: not a valid extras declaration ({e})") from e
    for ep in episodes:
        obs = np.asarray(ep.observations, np.float32)[:-1]
        act = np.asarray(ep.actions, np.float32)
        t = act.shape[0]
        inf = ep.infos or {}

        def col(name: str, default: Any, dtype: Any, inf=inf, t=t) -> np.ndarray:
            if name in inf:
                return np.asarray(inf[name]).reshape(t + 1, -1)[:t, 0].astype(dtype)
            return np.full(t, default, dtype)

        rid = int(col("rollout_id", ep.id, np.int32)[0]) if t else int(ep.id)
        rows = ds.append(obs, act, expert_id=col("operator_id", 0, np.int16), rollout_id=rid,
                         step=col("step", 0, np.int32) if "step" in inf else np.arange(t),
                         safety=col("safety", np.nan, np.float32),
                         progress=np.asarray(ep.rewards, np.float32),
                         status=col("status", 0, np.int8),
                         expert_in_control=col("intervention", True, np.bool_),
                         novice_action=np.asarray(inf["novice_action"])[:t] if
                         "novice_action" in inf else None,
                         extras={name: np.asarray(inf[f"extra_{name}"])[:t].reshape(t, *spec.shape)
                                 for name, spec in ds.extras.items() if f"extra_{name}" in inf})
        c = ds._cols
        if "original_action" in inf:
            c["original_action"][rows] = np.asarray(inf["original_action"])[:t]
        if "relabel" in inf:
            c["relabel"][rows] = col("relabel", 0, np.int8)
            c["replaced_by"][rows] = col("replaced_by", -1, np.int64)
    side = Path(mds.storage.data_path).parent / ROLLOUTS_FILE
    if side.exists():
        ds.rollouts = json.loads(side.read_text())
    else:
        ds.rollouts = [{"rollout_id": int(ep.id), "source": f"minari:{dataset_id}"}
                       for ep in episodes]
    return ds
