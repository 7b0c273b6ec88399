"""How far the tower slides on its bottom level as a game goes, attempt by attempt.

Plays a ``kimura2010`` game (vision in the loop) to ``--attempts`` attempts and prints, after
each, the mean displacement of level 0, level 1 and the top level from their nominal slots, in
the tower frame (mm), with the change of level 1 since the attempt before. ``--iterations``
sets the world's solver iterations (the default is the physics config's).

    python tools/slide_probe.py --seed 1 --attempts 16
    python tools/slide_probe.py --seed 1 --attempts 16 --iterations 100

Measured 2026-12-24, seed 1, 16 attempts: level 1 moved (-1.29, -0.63) mm at 50 iterations,
(-0.50, -0.37) at 100 and (-0.25, -0.25) at 150, level 0 under 0.05 mm.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from jenga_play import skills
from jenga_play.game import play
from jenga_play.trials import protocol_config
from jenga_vision.tower import parse_block_name
from render.world import PhysicsConfig


def level_offsets_mm(robot: skills.Robot) -> dict[int, np.ndarray]:
    """Each level's mean (x, y) offset from its nominal slots in the tower frame (mm)."""
    spec, out = robot.world.spec, {}
    for name in robot.world.present:
        level, slot = parse_block_name(name)
        pos, _ = robot.block_pose_tower(name)
        x, y = spec.slot_center_xy_m(level, slot)
        out.setdefault(level, []).append((1000.0 * (pos[0] - x), 1000.0 * (pos[1] - y)))
    return {level: np.mean(v, axis=0) for level, v in out.items()}


def main() -> None:
    """Run the probe."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strategy", default="combined")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--attempts", type=int, default=16)
    ap.add_argument("--iterations", type=int, default=None)
    args = ap.parse_args()

    robots: list[skills.Robot] = []
    build = skills.Robot.build.__func__

    def build_and_keep(cls, *a, **k):
        if args.iterations is not None:
            k["physics"] = dataclasses.replace(PhysicsConfig(), solver_iterations=args.iterations)
        robot = build(cls, *a, **k)
        robots.append(robot)
        return robot

    skills.Robot.build = classmethod(build_and_keep)
    last = np.zeros(2)
    t0 = time.perf_counter()

    def after(rec: dict) -> None:
        nonlocal last
        d = level_offsets_mm(robots[-1])
        step, last = d[1] - last, d[1]
        print(
            f"{rec['attempt']:3d} {rec['block']:6s} {rec['outcome']:22s} "
            f"L0 {d[0][0]:+.2f} {d[0][1]:+.2f}  L1 {d[1][0]:+.2f} {d[1][1]:+.2f} "
            f"(step {step[0]:+.2f} {step[1]:+.2f})  top {d[max(d)][0]:+.2f} {d[max(d)][1]:+.2f}"
            f"  {time.perf_counter() - t0:.0f} s",
            flush=True,
        )

    cfg = protocol_config("kimura2010", max_attempts=args.attempts)
    result = play(args.strategy, cfg, seed=args.seed, on_attempt=after)
    print(f"{result.extracted} extracted in {result.attempts} attempts: {result.end_reason}")


if __name__ == "__main__":
    main()
