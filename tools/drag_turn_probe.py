"""Turn each block beside a pull by its near end and print what the drag watch reads.

Usage: ``python tools/drag_turn_probe.py SEED``. On the seed's fresh 18-level tower (the
game's look), for pulls of L9S0, L9S2, L10S0 and L10S2, each block of the levels above and
below is turned about its end farther from the pulled block until its nearer end has gone
0.75 and then 1.5 mm along the pull, toward the arm and away; printed: the watch's reading
after 1.5 mm beside the truth. Seed 0: the band's tracks read under the 1 mm threshold in 20
of the 48 cases, seed 3: 32 (stop 31's watch of each end on its own, commit 41830e5:
4 and 5).
"""

import sys

import numpy as np
import pybullet

from jenga_play.drag_watch import DragWatch, TruthDragWatch, side_face
from jenga_play.game import GameConfig, build_robot
from jenga_play.skills import block_axis_3d
from render.appearance import draw_look
from render.frames import apply_look

seed = int(sys.argv[1]) if len(sys.argv) > 1 else 0
r = build_robot(GameConfig(), seed)
apply_look(r.world, draw_look(np.random.default_rng(seed), len(r.world.block_ids)))
r.world.set_reference()
w = r.world
for name in ("L9S0", "L9S2", "L10S0", "L10S2"):
    r.face_block(name)
    lv = int(name[1:].split("S")[0])
    axis = side_face(w, name)[2]
    toward = axis if axis[1] < 0 else -axis
    block = np.asarray(w.block_pose(name)[0])
    for other in [f"L{lv + d}S{s}" for d in (-1, 1) for s in range(3)]:
        body = w.block_ids[other]
        start, orn = w.block_pose(other)
        along = block_axis_3d(orn)
        ends = [np.asarray(start) + k * along * w.spec.block_length_m / 2 for k in (-1, 1)]
        pivot = max(ends, key=lambda e: np.linalg.norm((e - block)[:2]))
        out = []
        for sign in (1, -1):
            d = sign * toward
            watch = DragWatch(w, name, 1.0, rng=np.random.default_rng(0))
            truth = TruthDragWatch(w, name, 1.0)
            t = w.time_s
            watch(t, 0.0)
            truth(t, 0.0)
            for i, shift in enumerate([0.75, 1.5], start=1):
                turn = np.sign(np.cross(start - pivot, d)[2]) * shift / 75.0
                yaw = pybullet.getQuaternionFromEuler([0.0, 0.0, turn])
                pos = pivot + np.asarray(
                    pybullet.rotateVector(yaw, (np.asarray(start) - pivot).tolist())
                )
                w.client.resetBasePositionAndOrientation(
                    body,
                    pos.tolist(),
                    pybullet.multiplyTransforms([0, 0, 0], yaw, [0, 0, 0], orn)[1],
                )
                watch(t + 0.1 * i, 0.0)
                truth(t + 0.1 * i, 0.0)
            w.client.resetBasePositionAndOrientation(body, list(start), orn)
            seen, true = watch.series[-1][1], truth.series[-1][1]
            out.append(f"{'arm' if sign > 0 else 'away'}: seen {seen:.2f} truth {true:.2f}")
        print(name, other, " | ".join(out), flush=True)
