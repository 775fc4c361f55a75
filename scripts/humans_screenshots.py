"""Screenshots of the ``megadagger drive`` window for docs/humans.md (off-screen, no display).

    SDL_VIDEODRIVER=dummy python scripts/humans_screenshots.py --policy RUN/policy \
        --out docs/img --steps 12,90,200

Drives one episode with a virtual operator (takeover mode when ``--policy`` is given) and saves
the window at the listed control steps as ``drive_step<k>.png``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def main() -> int:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    ap.add_argument("--steps", default="12,90,200")
    ap.add_argument("--track", default="twin-straights")
    ap.add_argument("--operator", default="ada")
    ap.add_argument("--p-undesired", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=3)
    a = ap.parse_args()

    from megadagger.humans import DriveOptions, OperatorTask, VirtualOperator, drive_episodes
    from megadagger.humans.window import DriveWindow, Pacer
    from megadagger.il import Dataset, MLPPolicy
    from megadagger.tracks.builtin import load_track

    tr = load_track(a.track)
    win = DriveWindow(tr)
    spec = f"virtual:{a.p_undesired}"
    task = OperatorTask(tr, VirtualOperator(a.p_undesired), a.operator, window=win,
                        pacer=Pacer(0.01, realtime=True),
                        hud={"input": spec, "help": "hold SPACE or an arrow to drive; release "
                             "to hand back; ESC quits"})
    wanted = {int(s) for s in a.steps.split(",")}
    a.out.mkdir(parents=True, exist_ok=True)
    draw = task._draw

    def draw_and_save(force: bool = False, outcome: str | None = None) -> None:
        draw(force=True, outcome=outcome)
        if task.t in wanted:
            win.save(a.out / f"drive_step{task.t}.png")
            print(f"wrote {a.out / f'drive_step{task.t}.png'}")

    task._draw = draw_and_save  # type: ignore[method-assign]
    novice = MLPPolicy.load(a.policy) if a.policy else None
    ds = Dataset(task.obs_dim, 2, extras=task.extras)
    drive_episodes(task, novice, ds, DriveOptions(a.operator, spec, 1, seed=a.seed))
    win.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
