"""``megadagger train --dataset FILE``: train from recorded drivers (``drive`` or ``import-bag``).

The rollouts of the file are replayed in recording order through the method loop
(:func:`megadagger.il.offline.run_offline_training`): filter and conflict resolution per recorded
rollout, training after every rollout (with ``train_every: iteration``, every M rollouts, M =
number of recorded operators), checkpoints, and the same
``OUT`` files as an online run (``config.json``, ``log.jsonl``, ``checkpoints/``,
``dataset.parquet`` with this method's statuses and relabels, ``policy/``). With ``--track`` the
novice is evaluated in the simulator afterwards (``evaluation.json``).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from rich.console import Console

from megadagger.cli.common import fail, json_default, json_safe
from megadagger.il.methods import METHODS
from megadagger.il.offline import replay_refusal

console = Console()

# the methods whose data a recording can stand for (il.offline.replay_refusal: IWR's own steps
# and the robot-gated methods' queries need the novice to drive). DAgger is left out too: its
# β-mixture hands the wheel to the novice, so a recording made without it is not DAgger's data.
OFFLINE_METHODS = tuple(m for m, c in METHODS.items()
                        if replay_refusal(c) is None and c.control != "mixture")


def train_offline(dataset: Path, method: str, out: Path, seed: int, track: str | None,
                  updates_per_round: int | None, checkpoint_every: int, resume: bool,
                  device: str, eval_episodes: int = 100) -> None:
    """Body of ``train --dataset`` (see module doc)."""
    from megadagger.car import ObservationSpec, ObservationSpecError
    from megadagger.experiments.training_run import TrainingRun
    from megadagger.il import (
        CheckpointError,
        Dataset,
        DatasetError,
        MethodConfigError,
        Relabel,
        Status,
        check_resumable,
        prepare_method,
    )
    from megadagger.il.offline import recorded_rollouts, run_offline_training
    from megadagger.scenarios.overtaking import ScenarioParams
    from megadagger.scenarios.task import RacingTask

    if method not in OFFLINE_METHODS:
        fail(f"--method {method!r} with --dataset: choose one of {', '.join(OFFLINE_METHODS)} "
              "(the other methods need the novice to drive while data are collected)")
    try:
        rec = Dataset.load(dataset)
    except DatasetError as e:
        fail(str(e))
    obs_spec = None  # the LiDAR layout of racing data (a recording of another task has none)
    if rec.act_dim == RacingTask.act_dim:
        try:  # recorded by drive sessions and bag imports; older recordings: the old-card rule
            obs_spec = ObservationSpec.for_dataset(rec, where=str(dataset))
        except ObservationSpecError as e:
            fail(str(e))
    tr = None
    if track is not None:
        from megadagger.cli.evaluate import load_track_or_exit

        tr = load_track_or_exit(track)
        if obs_spec is None:
            fail(f"{dataset}: observation layout {rec.obs_dim} values, action {rec.act_dim}; "
                  f"the simulator gives a LiDAR observation ({ScenarioParams().observation.describe()}) "
                  f"and takes action 2 ([steer, speed]); cannot evaluate on --track {track}")
    if not rec.rollouts and len(rec) == 0:
        fail(f"{dataset}: the dataset holds no rollouts")
    overrides: dict[str, Any] = {"device": device}
    if updates_per_round is not None:
        overrides["updates_per_round"] = updates_per_round
    n = len(recorded_rollouts(rec))
    try:  # racing data: record the racing gate thresholds, as online runs do
        cfg = prepare_method(method, overrides, rollouts=n,
                             task=RacingTask if rec.act_dim == RacingTask.act_dim else None)
    except MethodConfigError as e:
        fail(str(e))
    run_info = {"dataset": str(dataset), "offline": True}
    config = {"method": method, **run_info, "seed": seed, "track": track,
              "obs_dim": rec.obs_dim, "recorded_rollouts": len(rec.rollouts),
              "method_config": cfg.to_json(), "command": sys.argv}
    run = TrainingRun(out)
    try:
        run.begin(config, resume=resume, outputs=("dataset.parquet", "policy", "evaluation.json"),
                  check=lambda ck: check_resumable(ck, cfg, seed, n, run_info))
    except CheckpointError as e:
        fail(f"{e}; use another --out or --no-resume to start over")
    t0 = time.perf_counter()
    try:
        with run.logging() as callback:
            res = run_offline_training(rec, cfg, seed, checkpoint_dir=run.checkpoint_dir,
                                       checkpoint_every=checkpoint_every, resume=resume,
                                       callback=callback, run_info=run_info,
                                       policy_kwargs=None if obs_spec is None else
                                       {"obs_spec": obs_spec.to_json()})
    except ValueError as e:  # CheckpointError, a recording the method cannot replay
        fail(str(e))
    res.dataset.save(out / "dataset.parquet")
    res.policy.save(out / "policy")
    ds = res.dataset
    status, relabel = ds.column("status"), ds.column("relabel")
    summary = {s.name.lower(): int((status == s).sum()) for s in Status}
    summary["replaced_conflict"] = int((relabel == Relabel.CONFLICT).sum())
    console.print(f"{method} (offline): {res.rollouts_done} recorded rollouts replayed in "
                  f"{time.perf_counter() - t0:.1f} s; {len(ds)} labelled samples, "
                  f"{summary['kept']} kept")
    console.print("samples: " + ", ".join(f"{k} {v}" for k, v in summary.items() if v))
    if tr is not None:
        from megadagger.scenarios import PolicyController, evaluate

        res.policy.eval()
        params = ScenarioParams() if obs_spec is None else ScenarioParams(observation=obs_spec)
        ev = evaluate(PolicyController(res.policy), tr, n=eval_episodes, seed=seed, params=params)
        (out / "evaluation.json").write_text(json.dumps(json_safe(ev.to_json() | {
            "track": track, "seed": seed}), indent=1, default=json_default) + "\n")
        lo, hi = ev.ci["overtake"]
        console.print(f"evaluation on {tr.name} ({eval_episodes} episodes): overtake "
                      f"{ev.rates['overtake']:.2f} [{lo:.2f}, {hi:.2f}], collision "
                      f"{ev.rates['collision']:.2f}")
    console.print(f"wrote {out / 'policy'}, {out / 'dataset.parquet'}, {run.log_path}")
