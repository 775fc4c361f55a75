"""``megadagger evaluate`` and ``megadagger render``: score a policy or an expert on the overtaking
scenario, and animate one of its episodes.

``--policy`` takes ``expert[:P(U)[:seed]]`` (the lane-switching expert; P(U) defaults to 0, the
seed to 5392, the first of the paper's five experts) or the directory of a saved ``MLPPolicy``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from megadagger.cli.common import (
    DPI_HELP,
    check_device,
    check_dpi,
    check_finite,
    check_image_size,
    check_out_file,
    fail,
    json_safe,
    warn_ignored,
)
from megadagger.experts.lane_switcher import DEFAULT_EXPERT_SEEDS
from megadagger.tracks.builtin import DEFAULT_TRACK

console = Console()

POLICY_HELP = ("'expert[:P(U)[:seed]]' (lane-switching expert, e.g. expert:0.5:6313) or the "
               "directory of a saved policy (policy.safetensors + policy.json).")


@dataclass(frozen=True)
class PolicySpec:
    """A parsed ``--policy`` value: an expert (``p_undesired``, ``seed``) or a policy directory."""

    kind: str  # "expert" or "policy"
    p_undesired: float = 0.0
    seed: int = DEFAULT_EXPERT_SEEDS[0]
    path: Path | None = None

    @property
    def label(self) -> str:
        if self.kind == "expert":
            return f"expert P(U)={self.p_undesired:g} seed={self.seed}"
        return str(self.path)


def parse_policy_spec(text: str) -> PolicySpec:
    """Parse ``expert[:P(U)[:seed]]`` or a path; raises ``typer.BadParameter`` naming the field."""
    parts = text.split(":")
    if parts[0] == "expert":
        if len(parts) > 3:
            raise typer.BadParameter(f"{text!r}: expected expert[:P(U)[:seed]], got {len(parts) - 1} "
                                     "fields after 'expert'", param_hint="--policy")
        pu = 0.0
        seed = DEFAULT_EXPERT_SEEDS[0]
        if len(parts) >= 2 and parts[1] != "":
            try:
                pu = float(parts[1])
            except ValueError:
                raise typer.BadParameter(f"{text!r}: P(U) must be a number in [0, 1], got "
                                         f"{parts[1]!r}", param_hint="--policy") from None
            if not (math.isfinite(pu) and 0.0 <= pu <= 1.0):
                raise typer.BadParameter(f"{text!r}: P(U) must be in [0, 1], got {pu:g}",
                                         param_hint="--policy")
        if len(parts) == 3:
            try:
                seed = int(parts[2])
            except ValueError:
                raise typer.BadParameter(f"{text!r}: the expert seed must be an integer, got "
                                         f"{parts[2]!r}", param_hint="--policy") from None
            if seed < 0:
                raise typer.BadParameter(f"{text!r}: the expert seed must be >= 0, got {seed}",
                                         param_hint="--policy")
        return PolicySpec("expert", pu, seed)
    path = Path(text)
    if not path.exists():
        raise typer.BadParameter(f"{text!r} is neither 'expert[:P(U)[:seed]]' nor an existing "
                                 "policy directory", param_hint="--policy")
    if path.is_file() and path.name in ("policy.json", "policy.safetensors"):
        path = path.parent
    return PolicySpec("policy", path=path)


def load_track_or_exit(name_or_path: str):
    """The track, or a red error and exit code 1."""
    from megadagger.tracks import TrackError, load_track

    try:
        return load_track(name_or_path)
    except TrackError as exc:
        fail(str(exc))


def track_expert_settings(track) -> tuple[dict, list]:
    """``make_expert`` keywords from the track's per-track ``experts.*`` settings, and those settings."""
    from megadagger.experiments.units import expert_params
    from megadagger.tracks import TrackError
    from megadagger.tracks.settings import track_settings

    try:
        sts = [st for st in track_settings(track).values() if st.key.startswith("experts.")]
    except TrackError as exc:
        fail(str(exc))
    ex = {"min_lookahead": 0.5, **{st.key.split(".", 1)[1]: st.value for st in sts}}
    return expert_params(ex), sts


def make_controller(spec: PolicySpec, track, device: str = "cpu"):
    """A scenario controller for the spec (exits with a message if the policy cannot be read).

    An expert uses the track's per-track ``experts.*`` settings (``megadagger.tracks.settings``).
    A policy's controller carries the observation layout of its card (``obs_spec``,
    :meth:`~megadagger.car.ObservationSpec.for_policy`: a card from before layouts were recorded
    gets the rule for old cards, with a warning). Evaluate with :func:`scenario_params_for`."""
    from megadagger.scenarios import ExpertController, PolicyController, make_expert

    if spec.kind == "expert":
        kw, _ = track_expert_settings(track)
        return ExpertController(make_expert(track, spec.p_undesired, spec.seed, **kw), name="expert")
    from megadagger.car import ObservationSpec, ObservationSpecError
    from megadagger.il import MLPPolicy, PolicyLoadError

    try:
        policy = MLPPolicy.load(spec.path, device=device)
    except (PolicyLoadError, FileNotFoundError, OSError, ValueError) as exc:
        fail(f"cannot load the policy in {spec.path}: {exc}")
    if policy.act_dim != 2:
        fail(f"{spec.path}: the policy gives {policy.act_dim} action values; the racing scenario "
             "needs 2 ([steer, speed])")
    try:
        obs = ObservationSpec.for_policy(policy, where=f"{spec.path}: observation")
    except ObservationSpecError as exc:
        fail(str(exc))
    return PolicyController(policy, name=str(spec.path), obs_spec=obs)


def scenario_params_for(controller, **changes):
    """Scenario settings whose observation is the controller's (a policy's card), else the default."""
    from megadagger.scenarios import ScenarioParams

    obs = getattr(controller, "obs_spec", None)
    return ScenarioParams(**({"observation": obs} if obs is not None else {}), **changes)


PLOT_DPI = 100  # resolution of the collision map (dots per inch)


def _plot_bounds(track):
    """Lower-left and upper-right corners (m) of the collision map's view."""
    import numpy as np

    pts = np.vstack([ln.xy for ln in track.lanes])
    return pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0


def plot_size_in(track) -> tuple[float, float]:
    """Width and height (inches) of the collision map of ``track`` (8 wide, the track's aspect)."""
    lo, hi = _plot_bounds(track)
    return 8.0, 8 * float(hi[1] - lo[1]) / float(hi[0] - lo[0]) + 0.6


def _plot_collisions(result, track, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    occ = track.map
    ox, oy, _ = occ.origin
    extent = (ox, ox + occ.width * occ.resolution, oy, oy + occ.height * occ.resolution)
    lo, hi = _plot_bounds(track)
    fig, ax = plt.subplots(figsize=plot_size_in(track))
    ax.imshow(np.where(occ.occupied, 0.0, 1.0), origin="lower", cmap="gray", extent=extent,
              vmin=0, vmax=1, interpolation="nearest")
    for i, ln in enumerate(track.lanes):
        xy = np.vstack([ln.xy, ln.xy[:1]])
        ax.plot(xy[:, 0], xy[:, 1], "-" if i == 0 else "--", color="0.6", lw=0.8)
    starts = track.lane(0).xy[result.start_index]
    ax.plot(starts[:, 0], starts[:, 1], ".", color="tab:green", ms=4, label="starts")
    kinds = np.array(result.collision_kind)
    for kind, colour in (("collision_wall", "tab:red"), ("collision_opponent", "tab:orange")):
        m = kinds == kind
        if m.any():
            xy = result.collision_xy[m]
            ax.plot(xy[:, 0], xy[:, 1], "x", color=colour, ms=7, mew=2,
                    label=f"{kind.replace('_', ' ')} ({int(m.sum())})")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    from megadagger.io.figures import save_figure

    save_figure(fig, path, dpi=PLOT_DPI, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)


def evaluate_cmd(
    ctx: typer.Context,
    policy: str = typer.Option("expert", "--policy", "-p", help=POLICY_HELP),
    track: str = typer.Option(DEFAULT_TRACK, "--track", "-t",
                              help="Built-in name, F1TENTH track directory or map YAML."),
    rollouts: int = typer.Option(100, "--rollouts", "-n", min=1, help="Number of episodes."),
    seed: int = typer.Option(0, "--seed", min=0,
                             help="Seed of the start list (paired across policies)."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON only."),
    plot: Path | None = typer.Option(None, "--plot", callback=check_out_file,  # noqa: B008
                                     help="Write a collision map (PNG)."),
    device: str = typer.Option("cpu", "--device", callback=check_device,
                               help="Torch device for a learned policy: cpu, cuda[:N] or mps."),
    counting: str = typer.Option("ours", "--counting", help="'ours' (episodes end at the first "
                                 "overtake or contact; collisions = wall + opponent) or 'authors' "
                                 "(their scripts: overtakes do not end episodes, only wall contacts "
                                 "count, collision rate clipped to 1 - overtake rate)."),
    rules: str | None = typer.Option(None, "--rules", help="Evaluation rules, as `megadagger "
                                     "rescore --rule`: 'paper', 'contact-ends', 'lidar-overtake', "
                                     "'ittc-walls', 'slow-opponent' (= a protocol's evaluation.rules: "
                                     "authors), 'authors' (also their start list) or 'planner-state' "
                                     "(also their opponent planner's state across episodes). Sets the counting; "
                                     "docs/experiments.md explains each."),
) -> None:
    """Run N overtaking episodes and report outcome rates with 95% Wilson intervals."""
    import time

    from megadagger.experiments.rescore import RULES, rule_kwargs
    from megadagger.scenarios import evaluate
    from megadagger.scenarios.evaluate import COUNTINGS

    if counting not in COUNTINGS:
        raise typer.BadParameter(f"{counting!r}: choose one of {', '.join(COUNTINGS)}", param_hint="--counting")
    rule_kw: dict = {}
    if rules is not None:
        if rules not in RULES:
            raise typer.BadParameter(f"{rules!r}: choose one of {', '.join(RULES)}", param_hint="--rules")
        rule_kw = rule_kwargs(rules)
        implied = rule_kw.pop("counting", "ours")
        if counting != "ours" and counting != implied:
            raise typer.BadParameter(f"--rules {rules} counts the {implied!r} way; drop --counting "
                                     f"{counting} or choose other rules", param_hint="--counting")
        counting = implied
    spec = parse_policy_spec(policy)
    if spec.kind == "expert":
        warn_ignored(ctx, ["device"], "with an expert --policy (experts run on NumPy)")
    tr = load_track_or_exit(track)
    if plot is not None:  # before the episodes: a map too large to draw is refused first
        check_image_size("--plot", *plot_size_in(tr), PLOT_DPI)
    ctl = make_controller(spec, tr, device)
    settings = track_expert_settings(tr)[1] if spec.kind == "expert" else []
    t0 = time.perf_counter()
    params = scenario_params_for(ctl)  # the policy's observation layout
    if "params" in rule_kw:  # the rules' scenario settings, with that layout
        from dataclasses import replace

        params = replace(rule_kw.pop("params"), observation=params.observation)
    res = evaluate(ctl, tr, n=rollouts, seed=seed, counting=counting, params=params, **rule_kw)
    wall = time.perf_counter() - t0
    if plot is not None:
        _plot_collisions(res, tr, plot, f"{spec.label} on {tr.name}: {res.counts['collision']} "
                         f"collisions in {res.n} episodes (seed {seed})")
    if json_out:
        d = res.to_json()
        d.update({"policy": spec.label, "track": tr.name, "seed": seed, "wall_time_s": wall,
                  "rules": rules if rules is not None else f"{counting} counting",
                  "track_settings": [st.to_json() for st in settings]})
        typer.echo(json.dumps(json_safe(d), indent=2))
        return
    for st in settings:
        console.print(f"track setting {st.key} = {st.value:g} (default {st.default:g}; {st.source})")
    table = Table(title=f"{spec.label} on {tr.name}, {res.n} episodes, seed {seed}, "
                        + (f"rules {rules}" if rules is not None else f"{counting} counting"))
    for col in ("outcome", "count", "rate", "95% CI"):
        table.add_column(col)
    for k in ("overtake", "collision", "collision_wall", "collision_opponent", "timeout"):
        lo, hi = res.ci[k]
        table.add_row(k, str(res.counts[k]), f"{res.rates[k]:.0%}", f"{lo:.0%}–{hi:.0%}")
    console.print(table)
    console.print(f"mean progress {res.mean_progress_m:.1f} m, mean time to overtake "
                  f"{res.mean_time_to_overtake_s:.2f} s, {wall:.2f} s wall")
    if plot is not None:
        console.print(f"wrote {plot}")


def render_cmd(
    ctx: typer.Context,
    policy: str = typer.Option("expert", "--policy", "-p", help=POLICY_HELP),
    track: str = typer.Option(DEFAULT_TRACK, "--track", "-t",
                              help="Built-in name, F1TENTH track directory or map YAML."),
    episode: int = typer.Option(0, "--episode", "-e", min=0,
                                help="Episode k of the evaluation start list of --seed."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the start list (as in evaluate)."),
    out: Path = typer.Option(Path("rollout.gif"), "--out", "-o",  # noqa: B008
                             callback=check_out_file, help=".gif or .mp4 to write."),
    fps: int = typer.Option(10, "--fps", min=1, max=100, help="Frames per second (1-100)."),
    dpi: int = typer.Option(60, "--dpi", callback=check_dpi,
                            help=f"Resolution; frames are 6 inches wide ({DPI_HELP}; a .gif holds "
                                 "every frame in memory: at most 1 gigapixel over all frames)."),
    seconds: float = typer.Option(0.0, "--seconds", min=0.0, callback=check_finite,
                                  help="Render at most this many seconds (0 = the whole episode)."),
    window: float = typer.Option(16.0, "--window", min=0.0, callback=check_finite,
                                 help="Width of the view around the ego in m (0 = whole map)."),
    beam_every: int = typer.Option(3, "--beam-every", min=1, help="Draw every k-th LiDAR beam."),
    hold: float = typer.Option(1.0, "--hold", min=0.0, max=60.0, callback=check_finite,
                               help="Hold the last frame (s, at most 60)."),
    device: str = typer.Option("cpu", "--device", callback=check_device,
                               help="Torch device for a learned policy: cpu, cuda[:N] or mps."),
) -> None:
    """Animate one overtaking episode: map, lanes, both cars, the ego's LiDAR rays."""
    from megadagger.scenarios.record import record_rollout
    from megadagger.scenarios.render import (
        RenderOptions,
        figure_size_in,
        frame_count,
        render_recording,
    )

    if out.suffix.lower() not in (".gif", ".mp4"):
        raise typer.BadParameter(f"{out}: must end in .gif or .mp4", param_hint="--out")
    spec = parse_policy_spec(policy)
    if spec.kind == "expert":
        warn_ignored(ctx, ["device"], "with an expert --policy (experts run on NumPy)")
    tr = load_track_or_exit(track)
    opts = RenderOptions(fps=fps, dpi=dpi, window_m=window, beam_every=beam_every,
                         max_seconds=seconds, hold_s=hold)
    size = figure_size_in(tr, opts)
    check_image_size("--dpi", *size, dpi)  # one frame, before the episode is driven
    ctl = make_controller(spec, tr, device)
    rec = record_rollout(ctl, tr, episode=episode, seed=seed, params=scenario_params_for(ctl))
    check_image_size("--dpi", *size, dpi, frames=frame_count(rec.num_steps, rec.dt, opts),
                     frames_in_memory=out.suffix.lower() == ".gif")  # before the frames are drawn
    try:
        path = render_recording(rec, tr, out, opts)
    except RuntimeError as exc:
        fail(str(exc))
    console.print(f"episode {episode} (start waypoint {rec.start_index}): {rec.outcome} after "
                  f"{rec.duration_s:.2f} s; wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")


def register(app: typer.Typer) -> None:
    """Add the ``evaluate`` and ``render`` commands to the main app."""
    app.command("evaluate")(evaluate_cmd)
    app.command("render")(render_cmd)
