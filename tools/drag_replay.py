"""Replay a combined kimura2010 game to one attempt and log its watches beside the truth.

Usage: ``python tools/drag_replay.py SEED ATTEMPT``. The game is played with no wall-time cap
up to ATTEMPT (the simulation is deterministic, so it takes the same path as a capped game
until the cap ends it); during that attempt every frame of the drag and overhead watches is
printed with what the simulator says the levels beside the pulled block did: per block of
those levels, the largest displacement of an end along the pull, across it and down (mm).
"""

from __future__ import annotations

import sys

import numpy as np

from jenga_play import drag_watch, game, pull_watch
from jenga_play.trials import protocol_config
from jenga_vision.tower import parse_block_name

target = {"attempt": 0, "now": 0, "name": "", "start": {}, "axis": None}


def _ends(world, name: str) -> np.ndarray:
    pos, orn = world.block_pose(name)
    half = drag_watch.block_axis_3d(orn) * world.spec.block_length_m / 2.0
    return np.array([pos - half, pos + half])


def _truth(world) -> str:
    """The levels beside the pulled block: each block's largest end motion (mm)."""
    name = target["name"]
    if not target["start"]:
        level = parse_block_name(name)[0]
        target["axis"] = drag_watch.side_face(world, name)[2]
        target["start"] = {
            n: _ends(world, n) for n in world.present if abs(parse_block_name(n)[0] - level) == 1
        }
    axis = target["axis"]
    across = np.cross([0.0, 0.0, 1.0], axis)
    parts = []
    for n, p in sorted(target["start"].items()):
        if n not in world.present:
            parts.append(f"{n} gone")
            continue
        d = _ends(world, n) - p
        along = float(np.max(np.abs(d @ axis))) * 1000
        side = float(np.max(np.abs(d @ across))) * 1000
        down = float(np.max(-d[:, 2])) * 1000
        parts.append(f"{n} {along:.2f}/{side:.2f}/{down:.2f}")
    return " ".join(parts)


def _attempt(original):
    def attempt(self, choice, view):
        """Note which attempt is running (and the block) before running it."""
        target["now"] = self.result.attempts + 1
        if target["now"] == target["attempt"]:
            target["name"] = choice.name
            print(f"attempt {target['now']}: {choice.name} ({choice.why})", flush=True)
        out = original(self, choice, view)
        if target["now"] == target["attempt"]:
            print(f"outcome {out}", flush=True)
        return out

    return attempt


def _call(original):
    def call(self, t_s, force_N, robot=None):
        """Look as before; during the target attempt print the reading beside the truth."""
        hit = original(self, t_s, force_N, robot)
        if target["now"] == target["attempt"] and self.series and self.series[-1][0] == t_s:
            kind = type(self).__name__
            extra = ""
            if isinstance(self, drag_watch.DragWatch):
                ends = [
                    f.label
                    + ":"
                    + ",".join(f"L{lv}c{c}={v:.2f}" for (lv, c), v in f.end_last_mm.items())
                    for f in self.faces
                ]
                extra = " " + " ".join(ends)
                extra += " | truth " + _truth(self.world)
            reading = self.series[-1][1]
            shown = "lost" if reading is None else f"{reading:.2f}"
            print(f"t={t_s:.2f} F={force_N:.3f} {kind} {shown}{extra}", flush=True)
        return hit

    return call


def main() -> None:
    """Play to the attempt and print its frames."""
    seed, attempt = int(sys.argv[1]), int(sys.argv[2])
    target["attempt"] = attempt
    game.Game._attempt = _attempt(game.Game._attempt)
    pull_watch._TopWatch.__call__ = _call(pull_watch._TopWatch.__call__)
    config = protocol_config("kimura2010", max_attempts=attempt)
    r = game.play("combined", config, seed=seed)
    print(f"extracted {r.extracted} in {r.attempts} attempts, collapsed {r.collapsed}")


if __name__ == "__main__":
    main()
