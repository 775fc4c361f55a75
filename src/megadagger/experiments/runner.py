"""Plan the units of work of one or more protocols and run them locally or on a Ray cluster.

``reproduce(...)`` is what ``megadagger reproduce`` calls:

1. load and validate the protocols with the chosen profile (and track override);
2. plan their units (:class:`~megadagger.experiments.units.Unit`); units shared by several
   experiments (e.g. MEGA-DAgger's training runs, used by Fig. 6, Table III and Fig. 7) are
   planned once;
3. run the independent units (training runs, expert evaluations) in a process pool (one thread
   per worker) or as Ray tasks, then the units that need a finished training run;
4. collect every finished unit into the tidy results table and the runs table.

Each unit writes its result atomically; ``resume=True`` skips finished units and lets a
half-finished training unit continue from its last checkpoint, so a killed job finishes with the
same numbers as an uninterrupted one.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from megadagger.experiments.protocol import (
    AUTHORS_CODE,
    EvaluationSpec,
    Protocol,
    ProtocolError,
    TrainingSpec,
    load_protocol,
)
from megadagger.experiments.units import Unit, atomic_write_json, run_unit, unit_dir

__all__ = ["PlannedUnit", "UnitFailed", "link_baseline_units", "plan_units", "reproduce", "run_units"]

DEFAULT_EXPERIMENTS = ("method-comparison", "experts-table")


class UnitFailed(RuntimeError):
    """A unit of work raised; finished units are kept and ``--resume`` retries the rest."""

    def __init__(self, unit: Unit, cause: BaseException) -> None:
        self.unit, self.cause = unit, cause
        super().__init__(f"unit {unit.uid} ({unit.kind} {unit.method or ''} {unit.track} trial {unit.trial}) "
                         f"failed: {type(cause).__name__}: {cause}")


@dataclass(frozen=True)
class PlannedUnit:
    """A unit and the role it plays in one experiment (for the results table)."""

    experiment: str
    role: str  # "curve" (train), "expert", "policy"
    unit: Unit
    arm: str = ""  # ablation: the arm (shown in the tables' ``parameter`` column); not part of the unit


# fields added after results were first published: left out of a unit's spec (and so of its id)
# while they hold these defaults, so existing results directories keep their unit ids
_LATE_DEFAULTS: dict[str, dict[str, Any]] = {
    "experts": {"slowdown_buffer": 10, "beside_min_angle": math.pi / 2, "steer_limit": 0.4189},
    "evaluation": {"counting": "ours", "rules": "paper"},
    "training": {"relabel_stored": True, "filter_truncate_on_outcomes": [],
                 "outcome_cut_without_filter": False, "gate_compares": "label", "end_on_overtake": True,
                 "expert_schedule": "method", "expert_block": 210, "episode_seed_period": 0,
                 "skip_update_if_nothing_kept": False, "single_expert": 0,
                 "similarity": "cosine", "radius_mismatch": 0.05,
                 "resolver_safety_horizon": 0, "resolver_winner": "omega",
                 "resolver_rule": "paper", "resolver_overwrite": "all",
                 "resolver_features": "observation", "omega_weights": [1.0, 1.0],
                 "oracle_drop_flagged": False},
}


def _spec(p: Protocol, evaluation: EvaluationSpec | None = None, *, training: bool = True,
          training_spec: TrainingSpec | None = None) -> dict[str, Any]:
    spec = {"experts": p.experts.model_dump(mode="json"),
            "training": (training_spec or p.training).model_dump(mode="json"),
            "evaluation": (evaluation or p.evaluation).model_dump(mode="json")}
    for part, defaults in _LATE_DEFAULTS.items():
        for k, v in defaults.items():
            if spec[part].get(k) == v:
                del spec[part][k]
    if not training:  # expert evaluations do not depend on training settings: keep them out of the id
        del spec["training"]
    return spec


_SETTINGS_CACHE: dict[tuple[str, str], list[Any]] = {}


def track_settings_for(p: Protocol, track: str) -> list[Any]:
    """The per-track settings (:class:`~megadagger.tracks.settings.TrackSetting`) that apply to
    ``track`` in protocol ``p``: known-track values, a settings file beside it, then the protocol's
    ``track_settings`` entry for the track's name or the string as given."""
    from megadagger.experiments.units import resolve_track
    from megadagger.tracks.settings import track_settings

    tr = resolve_track(track)
    over = {**p.track_settings.get(tr.name, {}), **p.track_settings.get(track, {})}
    key = (track, json.dumps(over, sort_keys=True, default=str))
    if key not in _SETTINGS_CACHE:
        _SETTINGS_CACHE[key] = list(track_settings(tr, over, f"protocol {p.name}: track_settings").values())
    return _SETTINGS_CACHE[key]


def protocol_for_track(p: Protocol, track: str) -> Protocol:
    """``p`` with the per-track settings of ``track`` applied to its experts / training blocks,
    then, under ``fidelity: authors-code``, every value of :data:`AUTHORS_CODE`."""
    parts: dict[str, dict[str, Any]] = {}
    for st in track_settings_for(p, track):
        block, field = st.key.split(".", 1)
        parts.setdefault(block, {})[field] = st.value
    if p.fidelity == "authors-code":
        for key, value in AUTHORS_CODE.items():
            block, field = key.split(".", 1)
            parts.setdefault(block, {})[field] = value
    update = {block: getattr(p, block).model_copy(update=vals) for block, vals in parts.items()}
    return p.model_copy(update=update) if update else p


def _train_unit(p: Protocol, method: str, track: str, trial: int, evaluation: EvaluationSpec | None = None,
                parameter: str = "", value: float = float("nan"),
                training_spec: TrainingSpec | None = None) -> Unit:
    return Unit(kind="train", track=track, method=method, trial=trial, seed=p.seed + trial,
                parameter=parameter, parameter_value=value,
                spec=_spec(p, evaluation, training_spec=training_spec))


def _track_names(p: Protocol) -> list[str]:
    from megadagger.tracks import DEFAULT_TRACK

    return [DEFAULT_TRACK if t == "default" else t for t in p.tracks]


def plan_units(p: Protocol) -> list[PlannedUnit]:
    """The units of one protocol (``default`` tracks resolved to the default built-in's name)."""
    out: list[PlannedUnit] = []
    p = p.model_copy(update={"tracks": tuple(_track_names(p))})
    if len(p.tracks) > 1:  # per-track settings: plan each track with its own values
        for track in p.tracks:
            out += plan_units(p.model_copy(update={"tracks": (track,)}))
        return out
    p = protocol_for_track(p, p.tracks[0])
    if p.kind == "method-comparison":
        # trial-major order: an interrupted run has every method for its first trials
        for track in p.tracks:
            for t in range(p.trials):
                for method in p.methods:
                    out.append(PlannedUnit(p.name, "curve", _train_unit(p, method, track, t)))
    elif p.kind == "ablation":
        # trial-major, arms in protocol order: an interrupted run has every arm for its first trials.
        # Trial t has seed p.seed + t in every arm, so arm and baseline are paired by trial; an arm
        # without overrides plans exactly the method-comparison unit (same id: reused when present).
        for track in p.tracks:
            for t in range(p.trials):
                for arm in p.arms:
                    tr, pa = p.arm_training(arm), p.arm_protocol(arm)
                    for method in arm.methods:
                        out.append(PlannedUnit(p.name, "curve", _train_unit(pa, method, track, t, training_spec=tr),
                                               arm=arm.name))
    elif p.kind in ("filter-study", "beta-sweep", "epsilon-sweep"):
        assert p.parameter is not None
        for track in p.tracks:
            for method in p.methods:
                for v in p.parameter.values:
                    for t in range(p.trials):
                        out.append(PlannedUnit(p.name, "curve", _train_unit(
                            p, method, track, t, parameter=p.parameter.name, value=float(v))))
    elif p.kind in ("experts-table", "collision-map"):
        for track in p.tracks:
            for t in range(p.trials):
                ev = p.evaluation.model_copy(update={"seed": p.evaluation.seed + t})
                for j in range(p.experts.count):
                    u = Unit(kind="expert", track=track, trial=t, expert_index=j,
                             spec=_spec(p, ev, training=False))
                    out.append(PlannedUnit(p.name, "expert", u))
                src = _train_unit(p, p.source_method, track, t, evaluation=p.source_evaluation)
                out.append(PlannedUnit(p.name, "source", src))
                pol = Unit(kind="policy", track=track, method=p.source_method, trial=t,
                           source=src.uid, spec=_spec(p, ev))
                out.append(PlannedUnit(p.name, "policy", pol))
    else:  # pragma: no cover - the schema restricts kinds
        raise ValueError(p.kind)
    return out


# ------------------------------------------------------------------------------------ executors
def _init_worker() -> None:
    # BLAS pools read these when they start; numba's pool is sized at run time instead
    # (numba.set_num_threads in run_unit): changing NUMBA_NUM_THREADS after numba is imported fails.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    _exit_with_parent()


def _exit_with_parent(poll_s: float = 1.0) -> None:
    """End this worker when the process that started it is gone (killed with SIGTERM or
    SIGKILL, which a process pool cannot forward): otherwise it would go on running its unit
    beside the workers of the next ``--resume``, both writing the same unit directory."""
    import threading

    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def run_units(units: list[Unit], out: Path, *, workers: int = 1, ray_address: str | None = None,
              on_done: Callable[[Unit, dict[str, Any]], None] | None = None,
              on_tick: Callable[[], None] | None = None) -> None:
    """Run units (skipping finished ones) with ``workers`` processes or on Ray.

    ``on_done(unit, result)`` is called as each unit finishes; ``on_tick()`` about once a second
    while waiting (progress display).
    """
    todo = [u for u in units if not (unit_dir(out, u.uid) / "result.json").exists()]
    if not todo:
        return
    if ray_address is not None:
        _run_ray(todo, out, workers, ray_address, on_done, on_tick)
        return
    if workers <= 1:
        for u in todo:
            try:
                r = run_unit(u.to_json(), str(out))
            except Exception as exc:
                raise UnitFailed(u, exc) from exc
            if on_done:
                on_done(u, r)
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                             initializer=_init_worker) as pool:
        futures = {pool.submit(run_unit, u.to_json(), str(out)): u for u in todo}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
            if on_tick:
                on_tick()
            for f in done:
                try:
                    r = f.result()  # re-raises a worker's exception (or BrokenProcessPool)
                except BaseException as exc:
                    # do not start the queued units; the running ones finish and are kept
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise UnitFailed(futures[f], exc) from exc
                if on_done:
                    on_done(futures[f], r)


def _run_ray(todo: list[Unit], out: Path, workers: int, address: str,
             on_done: Callable[[Unit, dict[str, Any]], None] | None,
             on_tick: Callable[[], None] | None = None) -> None:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise RuntimeError("--ray-address needs the 'ray' extra: pip install 'megadagger[ray]'") from exc
    started_here = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        started_here = True
    try:
        remote = ray.remote(num_cpus=1)(run_unit)
        refs = {remote.remote(u.to_json(), str(out.resolve())): u for u in todo}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            if on_tick:
                on_tick()
            for ref in done:
                try:
                    r = ray.get(ref)
                except Exception as exc:
                    for other in pending:
                        ray.cancel(other)
                    raise UnitFailed(refs[ref], exc) from exc
                if on_done:
                    on_done(refs[ref], r)
    finally:
        if started_here:
            ray.shutdown()


# ------------------------------------------------------------------------------------ reproduce
def _last_rollout(log: Path) -> int:
    """How many rollouts a unit's ``log.jsonl`` records as done (0 if none yet)."""
    try:
        with log.open("rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = f.read().decode(errors="replace").strip().splitlines()
        return int(json.loads(lines[-1])["rollout"]) + 1 if lines else 0  # the log is 0-based
    except (OSError, ValueError, KeyError, IndexError):
        return 0


def _progress(total: int, quiet: bool):
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                    disable=quiet, transient=False)


def _write_manifest(out: Path, protocols: list[Protocol], profile: str, resume: bool) -> list[Protocol]:
    """Write ``out/manifest.json`` for ``protocols``; returns the protocols of experiments already in
    the directory that this call does not run (kept when resuming with a subset).

    Raises FileExistsError when ``out`` holds another configuration or finished units and
    ``resume`` is not set, or when resuming a run of another profile.
    """
    manifest = {"experiments": [p.name for p in protocols], "profile": profile,
                "protocols": {p.name: p.model_dump(mode="json") for p in protocols},
                "track_settings": track_settings_manifest(protocols)}
    mpath = out / "manifest.json"
    kept: list[Protocol] = []  # experiments already in the directory that this call does not run
    if mpath.exists():
        old = json.loads(mpath.read_text())
        if not resume:
            if old.get("protocols") != manifest["protocols"]:
                raise FileExistsError(f"{out} holds results of a different configuration; use another --out "
                                      "or --resume to continue that one")
            if any((out / "units").glob("*/result.json")):
                raise FileExistsError(f"{out} already has finished units; pass --resume to continue "
                                      "(nothing is recomputed)")
        elif old.get("profile") != profile:
            raise FileExistsError(f"{out} holds a {old.get('profile')!r}-profile run; resume it with "
                                  f"--profile {old.get('profile')} or use another --out for {profile!r}")
        else:
            # resuming with a subset (or a new experiment) keeps the others in the manifest and tables
            kept = [Protocol.from_manifest(d) for name, d in old.get("protocols", {}).items()
                    if name not in manifest["protocols"]]
            manifest["experiments"] = [p.name for p in kept] + manifest["experiments"]
            manifest["protocols"] = {**{p.name: p.model_dump(mode="json") for p in kept}, **manifest["protocols"]}
            manifest["track_settings"] = track_settings_manifest(kept + protocols)
    atomic_write_json(mpath, manifest)
    return kept


def reproduce(experiments: Iterable[str] = DEFAULT_EXPERIMENTS, *, profile: str = "quick",
              tracks: list[str] | None = None, out: str | Path = "results", workers: int | None = None,
              ray_address: str | None = None, resume: bool = False, quiet: bool | None = None,
              overrides: dict[str, Any] | None = None, fidelity: str | None = None,
              keep_checkpoints: bool = False) -> dict[str, Any]:
    """Run experiments end to end and write the results tables; returns the collected tables.

    ``fidelity``: ``"paper"`` or ``"authors-code"`` for every protocol (default: each protocol's own).
    When every unit has finished, the checkpoint policies that no one deploys or needs are removed
    (:func:`megadagger.experiments.weights.prune_checkpoint_policies`: per training unit the final,
    the held-out best and its own best are kept) unless ``keep_checkpoints`` (e.g. to
    ``megadagger rescore`` every checkpoint later).
    """
    from megadagger.experiments.results import collect_results

    out = Path(out)
    quiet = (not sys.stdout.isatty()) if quiet is None else quiet
    ov = dict(overrides or {})
    if tracks:
        ov["tracks"] = list(tracks)
    if fidelity is not None:
        ov["fidelity"] = fidelity
    protocols = [load_protocol(e, profile, ov) for e in experiments]
    _check_tracks(protocols)
    kept = _write_manifest(out, protocols, profile, resume)

    planned = [pu for p in protocols for pu in plan_units(p)]
    linked = link_baseline_units(out, protocols, planned)
    uniq: dict[str, Unit] = {}
    for pu in planned:
        uniq.setdefault(pu.unit.uid, pu.unit)
    phase1 = [u for u in uniq.values() if u.kind != "policy"]
    phase2 = [u for u in uniq.values() if u.kind == "policy"]
    workers = workers if workers is not None else max(1, (os.cpu_count() or 1))
    log = (out / "runner.log").open("a")
    t0 = time.time()
    log.write(f"{time.strftime('%F %T')} start: {len(uniq)} units, profile {profile}, workers {workers}\n")
    if linked:
        log.write(f"{time.strftime('%F %T')} reused {len(linked)} finished unit(s) by link: {', '.join(linked)}\n")
    log.flush()
    with _progress(len(uniq), quiet) as prog:
        task = prog.add_task("units", total=len(uniq))
        finished = sum((unit_dir(out, u.uid) / "result.json").exists() for u in uniq.values())
        prog.update(task, completed=finished)

        rollout_tasks: dict[str, Any] = {}

        def tick() -> None:
            """One bar per running training unit: rollouts done, read from its log."""
            for u in phase1:
                if u.kind != "train":
                    continue
                d = unit_dir(out, u.uid)
                if (d / "result.json").exists() or not (d / "log.jsonl").exists():
                    continue
                n = _last_rollout(d / "log.jsonl")
                if u.uid not in rollout_tasks:
                    rollout_tasks[u.uid] = prog.add_task(f"  {u.method} t{u.trial}", total=u.spec["training"]["rollouts"])
                prog.update(rollout_tasks[u.uid], completed=n)

        def done(u: Unit, r: dict[str, Any]) -> None:
            prog.advance(task)
            if u.uid in rollout_tasks:
                prog.remove_task(rollout_tasks.pop(u.uid))
            log.write(f"{time.strftime('%F %T')} done {u.uid} in {r.get('wall_time_s', 0):.1f} s\n")
            log.flush()

        try:
            run_units(phase1, out, workers=workers, ray_address=ray_address, on_done=done,
                      on_tick=None if quiet else tick)
            run_units(phase2, out, workers=workers, ray_address=ray_address, on_done=done)
        except UnitFailed as exc:
            log.write(f"{time.strftime('%F %T')} {exc}; finished units are kept, --resume retries\n")
            log.close()
            raise
    log.write(f"{time.strftime('%F %T')} all units finished; {time.time() - t0:.1f} s this invocation\n")
    if not keep_checkpoints:
        from megadagger.experiments.weights import prune_checkpoint_policies

        pruned = prune_checkpoint_policies(out)
        if pruned.removed:
            log.write(f"{time.strftime('%F %T')} removed {len(pruned.removed)} checkpoint policies "
                      f"({pruned.bytes_removed / 1e6:.1f} MB) that are neither final nor best\n")
    log.close()
    planned_all = planned + [pu for p in kept for pu in plan_units(p)]
    return collect_results(out, protocols + kept, planned_all)


def link_baseline_units(out: Path, protocols: list[Protocol], planned: list[PlannedUnit]) -> list[str]:
    """Reuse finished units of each ablation's ``baseline_from`` directory: for every planned unit
    (of any arm) whose ``result.json`` is missing under ``out`` but present there, ``out/units/<id>``
    becomes a relative symbolic link to that unit's folder. Units match by id, i.e. only when planned
    with exactly the same settings and seed; unfinished ones there are not touched (they are computed
    under ``out``). Returns the linked ids; a ``baseline_from`` that does not exist links nothing.
    """
    linked: list[str] = []
    for p in protocols:
        if p.kind != "ablation" or not p.baseline_from:
            continue
        src_units = Path(p.baseline_from) / "units"
        if not src_units.is_dir():
            continue
        for pu in planned:
            if pu.experiment != p.name:
                continue
            uid = pu.unit.uid
            dst, src = unit_dir(out, uid), src_units / uid
            if (dst / "result.json").exists() or not (src / "result.json").is_file():
                continue
            if dst.is_symlink() or dst.exists():
                raise FileExistsError(f"{dst} exists but has no result.json; remove it to reuse {src}")
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.symlink_to(os.path.relpath(src.resolve(), dst.parent.resolve()), target_is_directory=True)
            linked.append(uid)
    return linked


def track_settings_manifest(protocols: Iterable[Protocol]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """{experiment: {track: [setting as JSON, ...]}} for ``manifest.json`` and the report."""
    return {p.name: {t: [st.to_json() for st in track_settings_for(p, t)] for t in _track_names(p)}
            for p in protocols}


def _check_tracks(protocols: list[Protocol]) -> None:
    """Load every track once before any work starts, so a bad path fails here, not in a worker;
    a ``track_settings`` entry that names none of a protocol's tracks (by name or as given) is a
    :class:`ProtocolError` naming it, not silently unused."""
    from megadagger.experiments.units import resolve_track

    for name in sorted({t for p in protocols for t in _track_names(p)}):
        resolve_track(name)
    for p in protocols:
        names = set(_track_names(p)) | {resolve_track(t).name for t in _track_names(p)}
        unused = sorted(k for k in p.track_settings if k not in names)
        if unused:
            raise ProtocolError(f"protocol {p.name}: track_settings for {unused} match none of its tracks "
                                f"({', '.join(sorted(names))}); use a track's name or the path as given")
