"""Which cells the robot's looks read wrong in a game, and where those blocks really were.

Plays a ``kimura2010`` game and prints every look that read a cell wrong: the cell, whether a
block was read as a hole or a hole as a block, and for a block its offset from its nominal slot
in the tower frame (mm), with what each view said of it. ``--save DIR`` also writes those looks'
frames as PNGs.

    python tools/belief_probe.py --seed 1

Measured 2026-12-24 before the face registration, seed 1: from attempt 45 on, the side blocks
of levels 2-10 read as holes, each 4-6 mm off its slot in x and y (the tower above level 0 had
slid); L15S2 read as a hole, 55 mm out after an aborted pull.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2

from jenga_play import game as game_mod
from jenga_play.trials import protocol_config
from jenga_vision.tower import block_name


def main() -> None:
    """Run the probe."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strategy", default="combined")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--attempts", type=int, default=400)
    ap.add_argument("--save", type=Path, default=None)
    args = ap.parse_args()
    if args.save is not None:
        args.save.mkdir(parents=True, exist_ok=True)

    look_once = game_mod.Game._look
    count = [0]

    def look(self):
        seen = look_once(self)
        count[0] += 1
        robot, spec = self.robot, self.robot.world.spec
        cells = []
        for level, slot in seen.wrong_cells:
            name = block_name(level, slot)
            cell = {"cell": name, "read": "hole" if seen.truth_occupancy[level][slot] else "block"}
            if seen.truth_occupancy[level][slot]:
                pos, _ = robot.block_pose_tower(name)
                x, y = spec.slot_center_xy_m(level, slot)
                z = (level + 0.5) * spec.block_height_m
                cell["offset_mm"] = [
                    round(1000.0 * float(v), 2) for v in (pos[0] - x, pos[1] - y, pos[2] - z)
                ]
            cell["views"] = [
                [v.quarter_turns, v.occupancy_tower[level][slot]]
                for v in seen.frames
                if level < len(v.occupancy_tower)
            ]
            cells.append(cell)
        if cells:
            rec = {"look": count[0], "attempts": self.result.attempts, "cells": cells}
            print(json.dumps(rec), flush=True)
            if args.save is not None:
                for i, v in enumerate(seen.frames):
                    cv2.imwrite(str(args.save / f"look{count[0]:03d}_view{i}.png"), v.image)
        return seen

    game_mod.Game._look = look
    cfg = protocol_config("kimura2010", max_attempts=args.attempts)
    result = game_mod.play(args.strategy, cfg, seed=args.seed)
    print(f"{result.extracted} extracted in {result.attempts} attempts: {result.end_reason}")


if __name__ == "__main__":
    main()
