"""Render a recorded overtaking episode to an animated GIF (or MP4) with matplotlib.

Each frame shows the occupancy map, the lanes (lane 0 solid, others dashed), both cars as
rectangles (ego blue, opponent red), the ego's LiDAR rays (a subset of the observation's beams,
drawn to their returns), the time, the ego's speed and who drives. The view follows the ego.

GIFs are written with matplotlib's pillow writer (no external tools); ``.mp4`` needs ``ffmpeg`` on
the PATH. Keep docs GIFs small: e.g. 4 s at 10 fps, 60 dpi, a 16 m window (well under 2 MB).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from megadagger.car import CAR_LENGTH, CAR_WIDTH
from megadagger.scenarios.record import Recording

__all__ = ["RenderOptions", "figure_size_in", "frame_count", "render_recording"]


@dataclass(frozen=True)
class RenderOptions:
    """Rendering settings.

    Attributes:
        fps: frames per second of the animation (simulation time runs at real speed).
        dpi: resolution; the figure is ``size_in`` inches wide.
        size_in: figure width (inches); the height follows the window's aspect ratio.
        window_m: width of the view around the ego (m); ``0`` shows the whole map.
        beam_every: draw every k-th beam of the observation.
        max_seconds: render at most this much of the episode (``0`` = all of it).
        hold_s: repeat the last frame for this long (a looping GIF shows the outcome).
        car_length, car_width: car body (m).
    """

    fps: int = 10
    dpi: int = 60
    size_in: float = 6.0
    window_m: float = 16.0
    beam_every: int = 3
    max_seconds: float = 0.0
    hold_s: float = 0.0
    car_length: float = CAR_LENGTH  # m (megadagger.car)
    car_width: float = CAR_WIDTH

    def __post_init__(self) -> None:
        if self.fps < 1 or self.dpi < 10 or self.beam_every < 1:
            raise ValueError("RenderOptions: fps >= 1, dpi >= 10 and beam_every >= 1 required")


def _car_corners(pose: np.ndarray, length: float, width: float) -> np.ndarray:
    x, y, yaw = pose
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[length, width], [length, -width], [-length, -width], [-length, width]]) / 2
    return np.column_stack([x + local[:, 0] * c - local[:, 1] * s,
                            y + local[:, 0] * s + local[:, 1] * c])


def _frames(num_steps: int, dt: float, opt: RenderOptions) -> tuple[int, int, int]:
    """(last step drawn, step stride, hold frames) of the animation."""
    t_total = num_steps
    if opt.max_seconds > 0:
        t_total = min(t_total, int(round(opt.max_seconds / dt)))
    stride = max(1, int(round(1.0 / (opt.fps * dt))))
    return t_total, stride, int(round(opt.hold_s * opt.fps))


def frame_count(num_steps: int, dt: float, options: RenderOptions | None = None) -> int:
    """How many frames :func:`render_recording` draws for an episode of ``num_steps`` steps of
    ``dt`` seconds (the final state always, then the hold), counted without building them."""
    t_total, stride, hold = _frames(num_steps, dt, options or RenderOptions())
    n = len(range(0, t_total + 1, stride))
    return n + (0 if (n - 1) * stride == t_total else 1) + hold


def _view(track, opt: RenderOptions) -> tuple[float, float, np.ndarray | None, np.ndarray | None]:
    """Half width and half height of the view (m), and the whole-map bounds (``window_m == 0``)."""
    if opt.window_m > 0:
        half_w = opt.window_m / 2
        return half_w, half_w * 0.62, None, None
    pts = np.vstack([ln.xy for ln in track.lanes])
    lo, hi = pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0
    half_w, half_h = (hi - lo) / 2
    return half_w, half_h, lo, hi


def figure_size_in(track, options: RenderOptions | None = None) -> tuple[float, float]:
    """Width and height (inches) of the animation's frames on ``track``: ``size_in`` wide, the
    height from the view's aspect ratio. Times ``dpi``, the frame's size in pixels."""
    opt = options or RenderOptions()
    half_w, half_h, _, _ = _view(track, opt)
    return opt.size_in, opt.size_in * float(half_h / half_w)


def render_recording(rec: Recording, track, out: str | Path,
                     options: RenderOptions | None = None) -> Path:
    """Write ``rec`` as an animation to ``out`` (``.gif`` or ``.mp4``); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Polygon

    opt = options or RenderOptions()
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"{out}: the output must end in .gif or .mp4")
    if suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise RuntimeError("writing .mp4 needs ffmpeg on the PATH; write a .gif instead")

    t_total, stride, hold = _frames(rec.num_steps, rec.dt, opt)
    frames = list(range(0, t_total + 1, stride))
    if frames[-1] != t_total:
        frames.append(t_total)  # always show the final state (the outcome)
    frames += [t_total] * hold  # ... and hold it

    occ = track.map
    ox, oy, _ = occ.origin
    extent = (ox, ox + occ.width * occ.resolution, oy, oy + occ.height * occ.resolution)
    half_w, half_h, lo, hi = _view(track, opt)
    fig, ax = plt.subplots(figsize=(opt.size_in, opt.size_in * half_h / half_w))
    fig.subplots_adjust(0, 0, 1, 1)
    ax.imshow(np.where(occ.occupied, 0.15, 1.0), origin="lower", cmap="gray", extent=extent,
              vmin=0, vmax=1, interpolation="nearest")
    for i, ln in enumerate(track.lanes):
        xy = np.vstack([ln.xy, ln.xy[:1]])
        ax.plot(xy[:, 0], xy[:, 1], "-" if i == 0 else "--", color="0.55" if i == 0 else "0.7",
                lw=1.0, zorder=1)
    ax.set_aspect("equal")
    ax.set_axis_off()

    rays = LineCollection([], colors=(0.1, 0.7, 0.2, 0.45), linewidths=0.6, zorder=2)
    ax.add_collection(rays)
    ego = Polygon(np.zeros((4, 2)), closed=True, fc="tab:blue", ec="k", lw=0.6, zorder=4)
    opp = Polygon(np.zeros((4, 2)), closed=True, fc="tab:red", ec="k", lw=0.6, zorder=3)
    ax.add_patch(ego)
    ax.add_patch(opp)
    label = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=8,
                    family="monospace", bbox={"fc": "white", "alpha": 0.8, "lw": 0})
    beams = np.arange(0, rec.obs.shape[1], opt.beam_every)
    angles = rec.obs_angles[beams]
    who = rec.meta.get("controller", "ego")

    def draw(t: int):
        pe, po = rec.poses[t, 0], rec.poses[t, 1]
        ego.set_xy(_car_corners(pe, opt.car_length, opt.car_width))
        opp.set_xy(_car_corners(po, opt.car_length, opt.car_width))
        r = rec.obs[t, beams]
        a = pe[2] + angles
        ends = np.column_stack([pe[0] + r * np.cos(a), pe[1] + r * np.sin(a)])
        rays.set_segments(np.stack([np.broadcast_to(pe[:2], ends.shape), ends], axis=1))
        if opt.window_m > 0:
            ax.set_xlim(pe[0] - half_w, pe[0] + half_w)
            ax.set_ylim(pe[1] - half_h, pe[1] + half_h)
        else:
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
        driver = who if t == 0 or rec.expert_in_control[min(t, rec.num_steps) - 1] else "novice"
        status = rec.outcome if t == rec.num_steps else "running"
        label.set_text(f"t {t * rec.dt:4.2f} s  v {rec.speeds[t, 0]:4.1f} m/s\n"
                       f"{driver}  {status}")
        return ego, opp, rays, label

    anim = animation.FuncAnimation(fig, lambda i: draw(frames[i]), frames=len(frames),
                                   blit=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        writer = animation.PillowWriter(fps=opt.fps)
    else:
        writer = animation.FFMpegWriter(fps=opt.fps)
    anim.save(str(out), writer=writer, dpi=opt.dpi)
    plt.close(fig)
    return out
