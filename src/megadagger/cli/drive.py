"""``megadagger drive``: people drive, or take over from the novice, in a live simulator window.

See docs/humans.md. Each episode is appended to ``--out`` as one rollout (the recording format of
:mod:`megadagger.il.dataset`, rows of every step, with the intervention flag and both commands).
With ``--rounds N --method M`` the novice is retrained after every round on everything recorded
so far (filter and conflict resolution of method M, replayed in recording order exactly as
``megadagger train --dataset``), and the new novice drives the next round. Files of the rounds go
to ``--rounds-dir`` (default: next to ``--out``, ``<stem>-rounds/``): ``round-<i>/policy``,
``checkpoints/``, ``log.jsonl`` and ``rounds.json`` (person effort and, with
``--eval-episodes``, the novice's overtake/collision rates after each round).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console

from megadagger.cli.common import (
    check_out_dir,
    check_out_file,
    fail,
    print_warning,
    warn_ignored,
)
from megadagger.tracks.builtin import DEFAULT_TRACK

console = Console()

ROUND_METHODS = ("hg-dagger", "mega-dagger")


def _load_novice(path: Path, obs_dim: int):
    from megadagger.il import MLPPolicy, PolicyLoadError

    try:
        pol = MLPPolicy.load(path)
    except (PolicyLoadError, FileNotFoundError, OSError) as e:
        fail(f"--policy {path}: {e}")
    if pol.obs_dim != obs_dim:
        fail(f"--policy {path}: the policy takes {pol.obs_dim}-value observations; the "
              f"simulator gives {obs_dim} (every 10th beam of 1080)")
    from megadagger.car import ObservationSpec, ObservationSpecError

    try:
        spec = ObservationSpec.for_policy(pol, where=f"--policy {path}: observation")
    except ObservationSpecError as e:
        fail(str(e))
    if spec != ObservationSpec():
        fail(f"--policy {path}: the policy was trained on observation {spec.to_json()}; drive "
             f"records {ObservationSpec().to_json()}")
    pol.eval()
    return pol


def _operators(operator: list[str], input_: list[str]
               ) -> tuple[list[str], list[str], list[tuple[str, Any]]]:
    """Pair ``--operator`` names with ``--input`` values (one default name or input is repeated
    to match the other) and parse the inputs; exits on a mismatch, a repeated name or a bad input."""
    from megadagger.humans.operators import parse_input

    if len(operator) != len(input_):
        if len(operator) == 1 and operator == ["driver"]:
            operator = [f"driver{i + 1}" if len(input_) > 1 else "driver"
                        for i in range(len(input_))]
        elif len(input_) == 1 and input_ == ["keyboard"]:
            input_ = ["keyboard"] * len(operator)
        else:
            fail(f"{len(operator)} --operator names for {len(input_)} --input values; give one "
                  "--input per --operator")
    if len(set(operator)) != len(operator):
        fail(f"--operator names repeat: {', '.join(operator)}")
    try:
        kinds = [parse_input(s) for s in input_]
    except ValueError as e:
        fail(str(e))
    return operator, input_, kinds


def _check_modes(ctx: typer.Context, method: str | None, rounds: int, out: Path, append: bool,
                 kinds: list[tuple[str, Any]], show: bool | None,
                 realtime: bool | None) -> tuple[bool, bool]:
    """Refuse contradictory options, warn about ignored ones; return the resolved show/realtime."""
    if method is not None and method not in ROUND_METHODS:
        fail(f"--method {method!r}: choose {' or '.join(ROUND_METHODS)}")
    if rounds > 1 and method is None:
        fail("--rounds > 1 retrains between rounds: give --method hg-dagger or mega-dagger")
    if out.exists() and not append:
        fail(f"{out} exists; pass --append to add to it")
    if method is None:
        warn_ignored(ctx, ["updates_per_round", "eval_episodes", "rounds_dir"],
                     "without --method (the novice is not retrained)")
    if not out.exists():
        warn_ignored(ctx, ["append"], f"while {out} does not exist (a new recording is started)")
    interactive = any(k != "virtual" for k, _ in kinds)
    show = interactive if show is None else show
    if interactive and not show:
        fail("--input keyboard/gamepad needs the window; drop --no-show")
    return show, show if realtime is None else realtime


def drive_cmd(
    ctx: typer.Context,
    track: str = typer.Option(DEFAULT_TRACK, "--track", "-t",
                              help="Built-in name, F1TENTH track directory or map YAML."),
    policy: Path | None = typer.Option(None, "--policy",  # noqa: B008
                                       help="The novice (policy directory); none = the person "
                                       "drives every step (behaviour-cloning data)."),
    operator: list[str] = typer.Option(["driver"], "--operator",  # noqa: B008
                                       help="Operator name (repeat, one per --input, for a "
                                       "team taking turns)."),
    input_: list[str] = typer.Option(["keyboard"], "--input",  # noqa: B008
                                     help="keyboard, gamepad or virtual:P(U) (a simulated "
                                     "operator; no display needed). Repeat with --operator."),
    episodes: int = typer.Option(5, "--episodes", "-k", min=1,
                                 help="Episodes per operator (per round)."),
    out: Path = typer.Option(..., "--out", "-o", callback=check_out_file,  # noqa: B008
                             help="Recording (Parquet dataset) to write."),
    append: bool = typer.Option(False, "--append", help="Add to --out if it exists."),
    rounds: int = typer.Option(1, "--rounds", min=1, help="Rounds of drive + retrain."),
    method: str | None = typer.Option(None, "--method",
                                      help="Retrain after every round: hg-dagger or mega-dagger."),
    seed: int = typer.Option(0, "--seed", min=0, help="Episode seeds (seed*1000003 + rollout id) "
                             "and training seed."),
    show: bool | None = typer.Option(None, "--show/--no-show",
                                     help="Open the window (default: yes for keyboard/gamepad, "
                                     "no for virtual operators)."),
    realtime: bool | None = typer.Option(None, "--realtime/--fast",
                                         help="Pace to real time (default: when the window is "
                                         "shown)."),
    updates_per_round: int | None = typer.Option(None, "--updates-per-round", min=1,
                                                 help="Adam steps per training round between "
                                                 "rounds (default: the method's, 1000)."),
    eval_episodes: int = typer.Option(0, "--eval-episodes", min=0,
                                      help="Evaluate each round's novice on this many episodes."),
    rounds_dir: Path | None = typer.Option(None, "--rounds-dir", callback=check_out_dir,  # noqa: B008
                                           help="Where the rounds' policies and logs go."),
) -> None:
    """Drive the overtaking scenario live, or supervise the novice and take over (HG-DAgger)."""
    from megadagger.cli.evaluate import load_track_or_exit
    from megadagger.il import Dataset, DatasetError

    operator, input_, kinds = _operators(operator, input_)
    show, realtime = _check_modes(ctx, method, rounds, out, append, kinds, show, realtime)

    tr = load_track_or_exit(track)
    ds = None
    if out.exists():
        try:
            ds = Dataset.load(out)
        except DatasetError as e:
            fail(str(e))
    from megadagger.humans import OperatorTask
    from megadagger.humans.rounds import DriveRounds, reset_rounds_dir, run_rounds
    from megadagger.humans.window import DriveWindow, Pacer, WindowError
    from megadagger.scenarios.overtaking import ScenarioParams

    window = None
    if show:
        try:
            window = DriveWindow(tr)
        except WindowError as e:
            fail(str(e))

    dt = ScenarioParams().dt
    pacer = Pacer(dt, realtime=bool(realtime)) if (show or realtime) else None
    obs_dim = ScenarioParams().obs_angles.size
    if ds is None:
        ds = Dataset(obs_dim, 2, extras=OperatorTask.extras)
    elif ds.obs_dim != obs_dim or ds.act_dim != 2:
        fail(f"{out}: its observations have {ds.obs_dim} values and actions {ds.act_dim}; "
              f"drive records {obs_dim} (every 10th beam of 1080) and 2 ([steer, speed])")
    novice = _load_novice(policy, obs_dim) if policy is not None else None

    rdir = rounds_dir or out.with_name(out.stem + "-rounds")
    if method is not None:
        reset_rounds_dir(rdir, append)
    n_before = len(ds.rollouts)
    plan = DriveRounds(operators=operator, inputs=input_, kinds=kinds, episodes=episodes,
                       rounds=rounds, seed=seed, out=out, rounds_dir=rdir, method=method,
                       updates_per_round=updates_per_round, eval_episodes=eval_episodes)
    run_rounds(plan, tr, ds, novice, policy, window=window, pacer=pacer, log=console.print,
               warn=print_warning)
    if window is not None:
        window.close()
    added = len(ds.rollouts) - n_before
    if added == 0:
        console.print(f"nothing recorded (no episode finished); {out} not written")
        return
    console.print(f"wrote {out}: {added} new episodes, {len(ds.rollouts)} in all, {len(ds)} steps")


def register(app: typer.Typer) -> None:
    """Add the ``drive`` command to the main app."""
    app.command("drive")(drive_cmd)

