"""The pygame window of ``megadagger drive``: a view that follows the ego, and the pacing clock.

The map (walls dark, free space light, lanes as lines) is drawn once onto a large surface at
``px_per_m``; each frame blits the part around the ego, draws both cars (ego blue when the
novice drives, orange when the person drives; opponent red), a few LiDAR rays, and a text line:
operator, who drives, speed, episode, frame rate (fps) and real-time factor (RTF = simulated
seconds per wall second).

Pacing (:class:`Pacer`): control steps are spaced ``dt`` apart in wall time (real-time factor 1);
a step that overruns is not made up by skipping (the simulation slows down and the RTF shown
drops below 1). The window is redrawn at most ``fps`` times per second. Time spent waiting for
the person (before an episode, or paused) is taken out with :meth:`Pacer.skip`: it neither counts
in the RTF nor makes the next steps hurry.

While the episode waits for the person, :meth:`DriveWindow.draw` shows a ``banner`` ("press
SPACE to start", "PAUSED") across the middle of the view.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from megadagger.car import CAR_LENGTH, CAR_WIDTH

__all__ = ["DriveWindow", "Pacer", "WindowError", "require_pygame"]


class WindowError(RuntimeError):
    """pygame is missing or the window cannot be opened (the message says what to do)."""


def require_pygame():
    """Import pygame or raise :class:`WindowError` naming the optional extra."""
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError as e:
        raise WindowError("megadagger drive needs pygame for its window, keyboard and gamepad: "
                          'pip install "megadagger[humans]"') from e
    return pygame


@dataclass
class Pacer:
    """Keeps control steps ``dt`` seconds of wall time apart; measures RTF and fps."""

    dt: float
    realtime: bool = True

    def __post_init__(self) -> None:
        self.t0 = time.perf_counter()
        self.next_t = self.t0
        self.sim_t = 0.0
        self._frames: list[float] = []

    def reset(self) -> None:
        self.__post_init__()

    def wait(self) -> None:
        """Block until the next step is due (no-op when not real time); one sim step passes."""
        self.sim_t += self.dt
        self.next_t += self.dt
        if self.realtime:
            delay = self.next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                self.next_t = time.perf_counter()  # overran: do not try to catch up

    def skip(self, seconds: float) -> None:
        """Take ``seconds`` of wall time out of the clock (a wait for the person): the next step
        is due ``dt`` after now, and the RTF leaves the wait out."""
        self.t0 += float(seconds)
        self.next_t = max(self.next_t + float(seconds), time.perf_counter())

    def frame(self) -> None:
        now = time.perf_counter()
        self._frames.append(now)
        while self._frames and now - self._frames[0] > 1.0:
            self._frames.pop(0)

    @property
    def fps(self) -> float:
        f = self._frames
        return (len(f) - 1) / (f[-1] - f[0]) if len(f) > 1 and f[-1] > f[0] else 0.0

    @property
    def rtf(self) -> float:
        wall = time.perf_counter() - self.t0
        return self.sim_t / wall if wall > 0 else 0.0


def _car(pose: np.ndarray, length: float = CAR_LENGTH, width: float = CAR_WIDTH) -> np.ndarray:
    x, y, yaw = pose
    c, s = np.cos(yaw), np.sin(yaw)
    loc = np.array([[length, width], [length, -width], [-length, -width], [-length, width]]) / 2
    return np.column_stack([x + loc[:, 0] * c - loc[:, 1] * s, y + loc[:, 0] * s + loc[:, 1] * c])


class DriveWindow:
    """A pygame window showing one overtaking episode. Raises :class:`WindowError` if SDL
    cannot open a window (no display: set ``SDL_VIDEODRIVER=dummy`` for an off-screen one).

    Args:
        track: the track. size: window (px). px_per_m: zoom. fps: redraw limit.
    """

    def __init__(self, track, size: tuple[int, int] = (960, 600), px_per_m: float = 36.0,
                 fps: float = 30.0, title: str = "megadagger drive") -> None:
        pg = require_pygame()
        self.pg = pg
        try:
            pg.display.init()
            pg.font.init()
            self.screen = pg.display.set_mode(size)
        except pg.error as e:
            raise WindowError(
                f"SDL cannot open a window ({e}; SDL_VIDEODRIVER="
                f"{os.environ.get('SDL_VIDEODRIVER', 'unset')}). On a machine without a display "
                "use --input virtual:P(U), or SDL_VIDEODRIVER=dummy for an off-screen window") from e
        pg.display.set_caption(title)
        self.size = size
        self.k = float(px_per_m)
        self.min_frame = 1.0 / float(fps)
        self._last_frame = -1e9
        self.font = pg.font.Font(None, 22)
        self.big_font = pg.font.Font(None, 44)
        occ = track.map
        self.origin = np.array(occ.origin[:2], np.float64)
        self.h_m = occ.height * occ.resolution
        w_px = int(occ.width * occ.resolution * self.k)
        h_px = int(self.h_m * self.k)
        img = np.where(occ.occupied, 40, 235).astype(np.uint8)  # (H, W), row 0 = y min
        rgb = np.repeat(img[::-1].T[:, :, None], 3, axis=2)  # pygame arrays are (W, H, 3)
        small = pg.surfarray.make_surface(np.ascontiguousarray(rgb))
        self.bg = pg.transform.scale(small, (w_px, h_px))
        for i, ln in enumerate(track.lanes):
            pts = [self._px(p) for p in np.vstack([ln.xy, ln.xy[:1]])]
            pg.draw.lines(self.bg, (150, 150, 150) if i == 0 else (190, 190, 205), False, pts,
                          2 if i == 0 else 1)

    def _px(self, xy: np.ndarray) -> tuple[int, int]:
        """Map metres -> background pixels (y up on screen)."""
        return (int((xy[0] - self.origin[0]) * self.k),
                int((self.h_m - (xy[1] - self.origin[1])) * self.k))

    def draw(self, ego: np.ndarray, opp: np.ndarray, scan: np.ndarray | None,
             scan_angles: np.ndarray | None, lines: list[str], person_driving: bool,
             force: bool = False, banner: str | None = None) -> bool:
        """Draw a frame (at most ``fps`` per second unless ``force``); True if drawn.

        ``ego``/``opp``: ``(3,)`` poses [x m, y m, yaw rad]; ``scan``: observation ranges (m)
        at ``scan_angles`` (rad, relative to the ego's heading); ``banner``: a large line across
        the middle (the wait for the person), or None.
        """
        now = time.perf_counter()
        if not force and now - self._last_frame < self.min_frame:
            return False
        self._last_frame = now
        pg = self.pg
        cx, cy = self._px(ego[:2])
        w, h = self.size
        off = (cx - w // 2, cy - h // 2)
        self.screen.fill((235, 235, 235))
        self.screen.blit(self.bg, (0, 0), area=pg.Rect(off[0], off[1], w, h))

        def scr(xy: np.ndarray) -> tuple[int, int]:
            p = self._px(xy)
            return p[0] - off[0], p[1] - off[1]

        if scan is not None and scan_angles is not None:
            for r, a in zip(scan[::4], scan_angles[::4], strict=False):
                end = ego[:2] + r * np.array([np.cos(ego[2] + a), np.sin(ego[2] + a)])
                pg.draw.line(self.screen, (90, 200, 110), scr(ego[:2]), scr(end), 1)
        pg.draw.polygon(self.screen, (215, 50, 50), [scr(p) for p in _car(opp)])
        colour = (245, 150, 20) if person_driving else (40, 110, 220)
        pg.draw.polygon(self.screen, colour, [scr(p) for p in _car(ego)])
        for pose in (ego, opp):  # a dark nose marks the front of each car
            nose = _car(pose)
            tip = pose[:2] + 0.29 * np.array([np.cos(pose[2]), np.sin(pose[2])])
            pg.draw.polygon(self.screen, (20, 20, 20), [scr(nose[0]), scr(nose[1]), scr(tip)])
            pg.draw.line(self.screen, (20, 20, 20), scr(pose[:2]), scr(tip), 2)
        y = 6
        for text in lines:
            surf = self.font.render(text, True, (10, 10, 10), (255, 255, 255))
            self.screen.blit(surf, (8, y))
            y += surf.get_height() + 2
        if banner:
            surf = self.big_font.render(banner, True, (255, 255, 255), (30, 30, 30))
            self.screen.blit(surf, surf.get_rect(center=(w // 2, h // 2)))
        pg.display.flip()
        return True

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the current frame as an image (PNG by the suffix)."""
        self.pg.image.save(self.screen, os.fspath(path))

    def close(self) -> None:
        self.pg.display.quit()
