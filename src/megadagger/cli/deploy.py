"""``megadagger export``, ``import-policy``, ``import-bag`` and ``export-bag``: deployment, policies
trained elsewhere, and rosbag2 I/O."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from megadagger.cli.common import check_finite, check_out_dir, check_out_file, fail, warn_ignored

console = Console()


def register(app: typer.Typer) -> None:
    """Add the deployment and bag commands to the main app."""
    app.command("export")(export_cmd)
    app.command("import-policy")(import_policy_cmd)
    app.command("import-bag")(import_bag_cmd)
    app.command("export-bag")(export_bag_cmd)


def export_cmd(
    policy: Annotated[Path, typer.Argument(help="Policy directory (policy.safetensors + policy.json).")],
    out: Annotated[Path, typer.Option("--out", callback=check_out_file,
                                      help="Output .onnx file; the card goes to <out>.json.")],
    fmt: Annotated[str, typer.Option("--format", help="Export format (only 'onnx').")] = "onnx",
    input_beams: Annotated[int | None, typer.Option("--input-beams",
                                    help="Length of the LaserScan ranges the graph takes: the "
                                         "card's num_beams (1080, simulator; the default) or one "
                                         "more (1081, real Hokuyo; first beam dropped).")] = None,
    check: Annotated[bool, typer.Option("--check/--no-check",
                               help="Parity check against torch and a CPU latency figure.")] = True,
) -> None:
    """Export a trained policy with the scan preprocessing baked in (ONNX)."""
    if fmt != "onnx":
        raise typer.BadParameter(f"unsupported format {fmt!r}; only 'onnx'", param_hint="--format")
    from megadagger.car import ObservationSpecError
    from megadagger.deploy.drive import spec_from_policy
    from megadagger.deploy.onnx_export import (
        export_onnx,
        latency_us,
        non_finite_parameters,
        torch_latency_us,
        verify_onnx,
    )
    from megadagger.il.policy import MLPPolicy

    pol = MLPPolicy.load(policy)  # PolicyLoadError -> one-line error (cli.common)
    try:  # the observation layout training recorded (older cards: guessed, with a warning)
        spec = spec_from_policy(pol, where=f"{policy}: observation")
    except ObservationSpecError as e:
        fail(str(e))
    bad = non_finite_parameters(pol)
    if bad:
        fail(f"{policy}: the policy's weights hold non-finite values (NaN or inf): "
             + ", ".join(f"{k} ({n})" for k, n in bad.items())
             + "; retrain it or export another checkpoint")
    try:
        res = export_onnx(pol, out, input_beams=input_beams, spec=spec, source=policy.name)
    except ValueError as e:
        fail(str(e))
    console.print(f"wrote {res.onnx_path} and {res.card_path} (observation: {spec.dim} of "
                  f"{spec.num_beams} beams, offset {spec.offset}, step {spec.step}, clipped to "
                  f"{spec.max_range:g} m)")
    if check:
        diff = verify_onnx(res.onnx_path, pol, spec=spec)
        ort_us = latency_us(res.onnx_path, n=500)
        th_us = torch_latency_us(pol, beams=input_beams, n=500, spec=spec)
        console.print(f"parity: max |onnxruntime - torch| = {diff:.2e} on random scans")
        console.print(f"latency (1 thread, one scan): onnxruntime {ort_us:.1f} µs, "
                      f"torch {th_us:.1f} µs")
        if not diff <= 1e-5:  # NaN (a non-finite output) fails too
            why = "non-finite outputs (NaN or inf)" if diff != diff else f"{diff:.2e} > 1e-5"
            for f in (res.onnx_path, res.card_path):  # a model that failed its check is not left behind
                Path(f).unlink(missing_ok=True)
            fail(f"parity check failed for {res.onnx_path}: {why}; removed it and its card")


def import_policy_cmd(
    source: Annotated[Path, typer.Argument(help="PyTorch state dict file (torch.save) of an "
                                           "nn.Sequential of Linear layers, e.g. the authors' "
                                           "AgentPolicyMLP checkpoints (iter_N_model.pkl).")],
    out: Annotated[Path, typer.Option("--out", callback=check_out_dir,
                                      help="Policy directory to write (policy.safetensors + "
                                           "policy.json).")],
    step: Annotated[int | None, typer.Option(min=1, help="Observation: beam stride of the scan "
                                             "the network reads (default: the authors' "
                                             "ranges[::10]).")] = None,
    offset: Annotated[int | None, typer.Option(min=0, help="Observation: first beam taken "
                                               "(default 0).")] = None,
    num_beams: Annotated[int | None, typer.Option("--num-beams", min=1,
                                                  help="Observation: beams of the full scan "
                                                       "(default: the simulator's).")] = None,
    max_range: Annotated[float | None, typer.Option("--max-range", min=0.0, callback=check_finite,
                                                    help="Observation: range clip, m (default: "
                                                         "the simulator's).")] = None,
) -> None:
    """Import a policy trained elsewhere (a PyTorch state dict) as a megadagger policy directory.

    The file is read with torch.load(weights_only=True): tensors only, never pickled objects.
    The network's input size must equal the observation's beam count (108 for the defaults).
    Then `megadagger evaluate --policy OUT` scores it like any trained policy.
    """
    from megadagger.car import ObservationSpec, ObservationSpecError
    from megadagger.il.torch_import import import_state_dict

    given = {"num_beams": num_beams, "step": step, "offset": offset, "max_range": max_range}
    try:
        spec = ObservationSpec(**{k: v for k, v in given.items() if v is not None})
    except ObservationSpecError as e:
        fail(str(e))
    pol = import_state_dict(source, obs_spec=spec.to_json())  # PolicyLoadError -> one-line error
    if pol.obs_dim != spec.dim:
        fail(f"{source}: the network takes {pol.obs_dim} inputs, but the observation "
             f"(beams {spec.offset}::{spec.step} of {spec.num_beams}) has {spec.dim}; set "
             "--step/--offset/--num-beams to the layout it was trained on")
    if pol.act_dim != 2:
        fail(f"{source}: the network gives {pol.act_dim} outputs; a racing policy gives 2 "
             "(steering angle in rad, speed in m/s)")
    pol.save(out)
    src = pol.train_config["imported_from"]
    console.print(f"[green]imported[/green] {source} -> {out}: {pol.obs_dim} -> "
                  f"{' -> '.join(str(h) for h in pol.hidden)} -> {pol.act_dim} "
                  f"({', '.join(src['dtype'])}; sha256 {src['sha256'][:12]}…)")


def import_bag_cmd(
    ctx: typer.Context,
    bag: Annotated[Path, typer.Argument(help="rosbag2 directory (MCAP or SQLite) or .mcap/.db3 file.")],
    expert: Annotated[str, typer.Option("--expert", help="Name of the driver (one expert per name).")],
    out: Annotated[Path, typer.Option("--out", callback=check_out_file,
                                      help="Dataset Parquet file to write.")],
    append: Annotated[bool, typer.Option("--append",
                                help="Append to --out if it exists (same name -> same expert id).")] = False,
    scan_topic: Annotated[str, typer.Option(help="LaserScan topic.")] = "/scan",
    drive_topic: Annotated[str, typer.Option(help="AckermannDriveStamped topic.")] = "/drive",
    odom_topic: Annotated[str, typer.Option(help="Odometry topic for poses ('' = auto: "
                                            "/ego_racecar/odom or /odom if present).")] = "",
    max_lag: Annotated[float, typer.Option(min=0.0, callback=check_finite,
                                           help="Largest age (s) of the command paired with a "
                                                "scan.")] = 0.25,
    time_source: Annotated[str, typer.Option(help="'log' (receive times) or 'header' stamps.")] = "log",
    policy: Annotated[Path | None, typer.Option(
        "--policy", help="Policy directory whose card gives the observation layout (which beams, "
                         "clip range); default the simulator's every 10th of 1080.")] = None,
) -> None:
    """Import a recorded bag as one rollout of expert NAME into a dataset."""
    from megadagger.car import ObservationSpecError
    from megadagger.deploy.drive import spec_from_policy
    from megadagger.il.dataset import Dataset
    from megadagger.io.bags import BagError, read_bag

    if time_source not in ("log", "header"):
        raise typer.BadParameter(f"must be 'log' or 'header', got {time_source!r}",
                                 param_hint="--time-source")
    if not expert.strip():
        raise typer.BadParameter("the expert needs a non-empty name", param_hint="--expert")
    spec = None
    if policy is not None:
        from megadagger.il.policy import MLPPolicy

        try:
            spec = spec_from_policy(MLPPolicy.load(policy), where=f"{policy}: observation")
        except ObservationSpecError as e:  # PolicyLoadError -> one-line error (cli.common)
            fail(str(e))
    dataset = None
    if out.exists():
        if not append:
            fail(f"{out} exists; pass --append to add to it")
        dataset = Dataset.load(out)  # DatasetError -> one-line error naming the file
    else:
        warn_ignored(ctx, ["append"], f"while {out} does not exist (a new dataset is started)")
    try:
        dataset = read_bag(bag, expert, dataset, scan_topic=scan_topic, drive_topic=drive_topic,
                           odom_topic=odom_topic or None, max_lag_s=max_lag,
                           time_source=time_source, spec=spec)
    except (BagError, ValueError) as e:
        fail(str(e))
    out.parent.mkdir(parents=True, exist_ok=True)
    dataset.save(out)
    rec = dataset.rollouts[-1]
    rep = rec["import"]
    console.print(f"{bag.name}: {rep['matched']} of {rep['scans']} scans imported as expert "
                  f"{expert!r} (id {rec['expert_id']}), rollout {rec['rollout_id']}; dropped "
                  f"{rep['dropped_no_command']} without command, {rep['dropped_stale_command']} "
                  f"stale, {rep['dropped_bad_shape']} wrong length; {rep['without_pose']} without "
                  f"pose -> {out} ({len(dataset)} samples)")
    console.print(json.dumps({k: rep[k] for k in ("odom_topic", "storage", "duration_s")}))


def export_bag_cmd(
    out: Annotated[Path, typer.Argument(callback=check_out_dir, help="Bag directory to create.")],
    track: Annotated[str, typer.Option(help="Built-in track.")] = "twin-straights",
    steps: Annotated[int, typer.Option(min=1, help="Rollout steps at 10 Hz.")] = 200,
    storage: Annotated[str, typer.Option(help="'mcap' or 'sqlite3'.")] = "mcap",
    seed: Annotated[int, typer.Option(min=0, help="Simulator seed.")] = 0,
) -> None:
    """Record a pure-pursuit rollout (ego and opponent) in the simulator as a bag."""
    from megadagger.io.bags import STORAGES, BagError, write_rollout_mcap
    from megadagger.io.rollout import pure_pursuit_rollout

    if storage not in STORAGES:
        raise typer.BadParameter(f"must be one of {', '.join(STORAGES)}, got {storage!r}",
                                 param_hint="--storage")
    if out.exists() and any(out.iterdir()):
        fail(f"{out} exists and is not empty; a bag needs a new directory")
    r = pure_pursuit_rollout(track, steps=steps, seed=seed)
    try:
        write_rollout_mcap(out, r["times"], r["scans"], r["drive"], r["ego_odom"], r["opp_odom"],
                           storage=storage)
    except (BagError, ValueError) as e:
        fail(str(e))
    console.print(f"wrote {out} ({steps} steps, {storage})")
