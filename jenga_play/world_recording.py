"""Recording a robot's world for the rerun viewer: the tower, the arm, the turntable, forces.

Used by ``jenga-play extract --rrd`` and by the game's recordings
(:mod:`jenga_play.game_recording`).
"""

from __future__ import annotations

import numpy as np

from jenga_play.skills import Robot, SkillResult
from jenga_vision.errors import JengaError

__all__ = ["WorldRecorder", "open_recording"]


def open_recording(application: str, path: str):
    """A rerun recording stream saving to ``path``, or a one-line error if it cannot."""
    import rerun as rr

    rec = rr.RecordingStream(application)
    try:
        rec.save(path)
    except Exception as exc:  # rerun raises its own error types
        raise JengaError(f"cannot write {path}: {exc}") from exc
    return rec


class WorldRecorder:
    """Logs the tower, the arm and the turntable as boxes, and the forces, to a recording.

    Parameters
    ----------
    robot : Robot
        The robot whose world is logged; the recorder observes its control ticks.
    rec : rerun.RecordingStream
        Where to log.
    every : int
        Log the 3D scene every this many control ticks.
    """

    def __init__(self, robot: Robot, rec, *, every: int = 8) -> None:
        import rerun as rr

        self.rr = rr
        self.robot = robot
        self.every = every
        self.count = 0
        self.rec = rec
        w = robot.world
        c = w.client
        self.arm_boxes = []
        for shape in c.getVisualShapeData(robot.arm.body):
            link, geom, dims = shape[1], shape[2], shape[3]
            if geom == 3:  # GEOM_BOX
                self.arm_boxes.append((link, np.asarray(dims) / 2.0))
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log_frame()
        robot.observers.append(self)

    @classmethod
    def to_file(cls, robot: Robot, path: str, *, every: int = 8) -> WorldRecorder:
        """A recorder saving to ``path`` (a ``.rrd`` file)."""
        rec = open_recording("robot-jenga-extract", path)
        return cls(robot, rec, every=every)

    def __call__(self, robot: Robot) -> None:
        """Every control tick: log the scene every ``every`` ticks."""
        self.count += 1
        if self.count % self.every == 0:
            self._log_frame()

    def log_scene(self) -> None:
        """Log the tower, the arm and the turntable as they are now."""
        self._log_frame()

    def _log_frame(self) -> None:
        rr, w, c = self.rr, self.robot.world, self.robot.world.client
        self.rec.set_time("sim", duration=w.time_s)
        names = sorted(w.present)
        if names:
            poses = [w.block_pose(n) for n in names]
            half = [w.placements[n].dims.half_extents_m for n in names]
            self.rec.log(
                "world/tower",
                rr.Boxes3D(
                    half_sizes=half,
                    centers=[p for p, _ in poses],
                    quaternions=[rr.Quaternion(xyzw=q) for _, q in poses],
                    colors=[[205, 160, 105]] * len(names),
                    labels=names,
                ),
            )
        centers, quats, halves = [], [], []
        for link, half_size in self.arm_boxes:
            if link == -1:
                pos, orn = c.getBasePositionAndOrientation(self.robot.arm.body)
            else:
                st = c.getLinkState(self.robot.arm.body, link, computeForwardKinematics=1)
                pos, orn = st[0], st[1]
            centers.append(pos)
            quats.append(rr.Quaternion(xyzw=orn))
            halves.append(half_size)
        self.rec.log(
            "world/arm",
            rr.Boxes3D(
                half_sizes=halves,
                centers=centers,
                quaternions=quats,
                colors=[[70, 70, 80]] * len(halves),
            ),
        )
        table = self.robot.turntable
        st = c.getLinkState(table.body, table.joint, computeForwardKinematics=1)
        a = table.config.half_size_m
        self.rec.log(
            "world/turntable",
            rr.Boxes3D(
                half_sizes=[[a, a, table.config.height_m / 2]],
                centers=[st[0]],
                quaternions=[rr.Quaternion(xyzw=st[1])],
                colors=[[140, 50, 40]],
            ),
        )

    def log_forces(self, result: SkillResult) -> None:
        """Log a skill's force series on the simulated-time line."""
        rr = self.rr
        for t, f, m in zip(result.times_s, result.force_N, result.model_force_N, strict=True):
            self.rec.set_time("sim", duration=float(t))
            self.rec.log("force/measured_N", rr.Scalars(float(f)))
            self.rec.log("force/mu_N_N", rr.Scalars(float(m)))

    def finish(self, result: SkillResult) -> None:
        """Log the force series and write the file."""
        self.log_forces(result)
        self._log_frame()
        if self in self.robot.observers:
            self.robot.observers.remove(self)
        self.rec.flush()
