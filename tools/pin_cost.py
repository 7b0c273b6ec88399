"""Cost of one physics step of seed 0's 18-level tower with levels 1 to k static.

The reason for ``JengaWorld.pinned``: ``python tools/pin_cost.py``.
"""

from __future__ import annotations

import time

from jenga_play.game import build_robot
from jenga_play.trials import protocol_config
from jenga_vision.tower import parse_block_name


def main() -> None:
    """Print the step cost with 0, 4, 8, 12 and 15 levels static."""
    robot = build_robot(protocol_config("kimura2010"), 0)
    w = robot.world
    for k in (0, 4, 8, 12, 15):
        low = [n for n in sorted(w.present) if 1 <= parse_block_name(n)[0] <= k]
        with w.pinned(low):
            t = time.perf_counter()
            for _ in range(240):
                w.client.stepSimulation()
            ms = (time.perf_counter() - t) / 240 * 1e3
        print(f"levels 1..{k} static ({len(low)} blocks): {ms:.2f} ms a step")
    robot.close()


if __name__ == "__main__":
    main()
