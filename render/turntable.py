"""Kimura et al.'s rotary table: a turntable under the tower that the robot turns.

Kimura et al. (2010) could not reach the back of the tower, so they stood it on a rotary table
and turned it to bring the face they needed in front of the robot (their table was raised on
fixed blocks, so that the manipulator would not hit the table top). This one is a square plate
on a vertical revolute joint, turned along a speed- and acceleration-limited profile.

How the tower is carried round (``TurntableConfig.drive``): on a real table friction carries
the tower as one rigid body. pybullet's friction does not: a rotating contact patch creeps, and
an 8-level tower turned 180 degrees by its friction alone came back with levels twisted by
1.3-3.5 degrees against each other and blocks moved 1-2 mm (measured at 0.5-6 rad/s^2 and
0.5-2 rad/s; slower turns creep more, more solver iterations made it worse). So the default
``"rigid"`` drive turns the plate and every present block together as one rigid body, tick by
tick with consistent velocities, while the physics keeps stepping (the arm, the clock and the
sensors carry on); the tower's internal state is exactly what it was before the turn. As the
tower is reset every tick, the steps between ticks change nothing in it: with nothing within
2 mm of it they are skipped (only the clock runs; an arm at rest has nothing to simulate),
and with a block held they simulate the arm and that block against a frozen tower
(:meth:`render.world.JengaWorld.freeze_blocks`); the tower stays frozen while the table's hold
settles after the turn. Turns were a fifth of a game's wall time.
``"physics"`` drives the plate's joint with a servo and lets friction carry the tower, creep
and all.

World frame: the convention stays (z up, origin at the centre of the tower's footprint on the
surface it stands on, the front camera and the arm at -y). The plate's top is that surface,
z = 0, and the world's table is lowered by the plate's height, so the tower is raised over the
table as Kimura et al.'s was. When the plate turns, the tower turns in the world frame: a
block's world pose changes, its pose in the *tower frame* (the plate's frame) does not. The
world's collapse reference is turned with the plate, so drift keeps meaning drift within the
tower.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jenga_vision.errors import JengaError
from render.physics_client import pybullet

__all__ = ["Turntable", "TurntableConfig", "rotate_z"]


@dataclass(frozen=True)
class TurntableConfig:
    """Size, mass and drive limits of the turntable (SI units).

    ``half_size_m`` is half the side of the square plate (its collision shape; it renders as a
    disc of the same radius), ``height_m`` its thickness, which is also how far the world's
    table is lowered. The drive turns at most ``max_speed_radps`` with ``max_accel_radps2``;
    ``drive`` is ``"rigid"`` or ``"physics"`` (see the module notes).
    """

    half_size_m: float = 0.065
    height_m: float = 0.05
    mass_kg: float = 1.0
    max_speed_radps: float = 1.5
    max_accel_radps2: float = 3.0
    max_torque_Nm: float = 5.0
    tick_s: float = 1.0 / 120.0
    drive: str = "rigid"

    def __post_init__(self) -> None:
        for name in ("half_size_m", "height_m", "mass_kg", "max_speed_radps", "max_accel_radps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise JengaError(f"TurntableConfig.{name} must be positive, got {value!r}")
        if self.drive not in ("rigid", "physics"):
            raise JengaError(
                f"TurntableConfig.drive must be 'rigid' or 'physics', got {self.drive!r}"
            )


def rotate_z(angle_rad: float) -> np.ndarray:
    """Rotation matrix about the world z axis."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _urdf(config: TurntableConfig) -> str:
    h, a, m = config.height_m, config.half_size_m, config.mass_kg
    izz = m * (2 * a) ** 2 / 6.0
    ixx = m * ((2 * a) ** 2 + h * h) / 12.0
    return f"""<?xml version="1.0"?>
<robot name="turntable">
  <link name="stand">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="plate">
    <inertial><origin xyz="0 0 {-h / 2:.9g}"/><mass value="{m:.9g}"/>
      <inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{ixx:.9g}" iyz="0" izz="{izz:.9g}"/>
    </inertial>
    <visual><origin xyz="0 0 {-h / 2:.9g}"/>
      <geometry><cylinder radius="{a * 1.25:.9g}" length="{h:.9g}"/></geometry>
      <material name="plate"><color rgba="0.55 0.2 0.15 1"/></material></visual>
    <collision><origin xyz="0 0 {-h / 2:.9g}"/>
      <geometry><box size="{2 * a:.9g} {2 * a:.9g} {h:.9g}"/></geometry></collision>
  </link>
  <joint name="turn" type="continuous"><parent link="stand"/><child link="plate"/>
    <origin xyz="0 0 0"/><axis xyz="0 0 1"/>
    <limit effort="{config.max_torque_Nm:.9g}" velocity="{config.max_speed_radps:.9g}"/>
    <dynamics damping="0" friction="0"/></joint>
</robot>
"""


class Turntable:
    """The turntable under a world's tower.

    Build it right after the world, before stepping the physics or adding the arm: it lowers
    the world's table by the plate's height and registers itself as the scene body
    ``"turntable"`` and as ground (for :meth:`render.world.JengaWorld.load_under_level_N`).
    """

    def __init__(self, world, config: TurntableConfig = TurntableConfig()) -> None:
        self.world = world
        self.config = config
        c = world.client
        table = world.scene_ids["table"]
        pos, orn = c.getBasePositionAndOrientation(table)
        c.resetBasePositionAndOrientation(table, [pos[0], pos[1], pos[2] - config.height_m], orn)
        self.floor_z_m = self._table_top(table)
        path = Path(world.asset_dir) / "turntable.urdf"
        sqrt_mu = math.sqrt(max(world.physics.mu, 1e-9))
        path.write_text(_urdf(config))
        self.body = c.loadURDF(str(path), basePosition=[0, 0, 0], useFixedBase=True)
        self.joint = 0
        # Two calls: pybullet 3.2.7 applies a changeDynamics that also sets activationState to
        # the base instead of the given link (the plate kept the default friction of 0.5).
        c.changeDynamics(
            self.body,
            self.joint,
            lateralFriction=world.physics.mu_ground / sqrt_mu,
            restitution=0.0,
            frictionAnchor=1,
        )
        c.changeDynamics(self.body, -1, activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING)
        world.add_body("turntable", self.body)
        world.ground_names.add("turntable")
        world.tower_yaw_rad = self.angle_rad
        self._hold(0.0)

    def _table_top(self, table: int) -> float:
        c = self.world.client
        pos, _ = c.getBasePositionAndOrientation(table)
        half_z = c.getCollisionShapeData(table, -1)[0][3][2] / 2.0
        return float(pos[2] + half_z)

    # ------------------------------------------------------------------ state
    def angle_rad(self) -> float:
        """The plate's angle: 0 as built, positive counter-clockwise seen from above."""
        return float(self.world.client.getJointState(self.body, self.joint)[0])

    def rotation(self) -> np.ndarray:
        """The plate's rotation (tower frame to world frame)."""
        return rotate_z(self.angle_rad())

    def to_tower(self, point_m) -> np.ndarray:
        """A world point in the tower frame (the frame the tower was built in)."""
        return self.rotation().T @ np.asarray(point_m, dtype=float)

    def to_world(self, point_m) -> np.ndarray:
        """A tower-frame point in the world frame."""
        return self.rotation() @ np.asarray(point_m, dtype=float)

    # ------------------------------------------------------------------ driving
    def _hold(self, angle: float, speed: float = 0.0) -> None:
        cfg = self.config
        self.world.client.setJointMotorControl2(
            self.body,
            self.joint,
            pybullet.POSITION_CONTROL,
            targetPosition=float(angle),
            targetVelocity=float(speed),
            force=cfg.max_torque_Nm,
            maxVelocity=cfg.max_speed_radps * 1.2,
            positionGain=0.3,
            velocityGain=1.0,
        )

    def profile(self, start_rad: float, end_rad: float) -> tuple[np.ndarray, np.ndarray]:
        """A trapezoidal angle and speed profile from ``start_rad`` to ``end_rad``, per tick."""
        cfg = self.config
        delta = end_rad - start_rad
        dist = abs(delta)
        if dist < 1e-9:
            return np.array([end_rad]), np.array([0.0])
        v, a = cfg.max_speed_radps, cfg.max_accel_radps2
        t_acc = v / a
        if a * t_acc * t_acc > dist:  # triangle: never reaches full speed
            t_acc = math.sqrt(dist / a)
            v = a * t_acc
        t_flat = (dist - a * t_acc * t_acc) / v
        total = 2 * t_acc + t_flat
        n = max(1, math.ceil(total / cfg.tick_s))
        t = np.linspace(0.0, total, n + 1)[1:]
        s = np.where(
            t < t_acc,
            0.5 * a * t * t,
            np.where(
                t < t_acc + t_flat,
                0.5 * a * t_acc * t_acc + v * (t - t_acc),
                dist - 0.5 * a * np.maximum(total - t, 0.0) ** 2,
            ),
        )
        sd = np.where(t < t_acc, a * t, np.where(t < t_acc + t_flat, v, a * (total - t)))
        sign = 1.0 if delta > 0 else -1.0
        return start_rad + sign * s, sign * np.maximum(sd, 0.0)

    def turn_to(
        self,
        angle_rad: float,
        *,
        settle_s: float = 0.3,
        on_tick: Callable[[], bool | None] | None = None,
        exclude: Collection[str] = (),
    ) -> float:
        """Turn the plate to ``angle_rad`` along a speed- and acceleration-limited profile.

        Steps the world's physics. ``on_tick()`` is called after every control tick; returning
        True stops the turn where it is (the table is then held there). The world's collapse
        reference is turned by the angle actually turned. Returns that angle. ``exclude``
        names blocks that are not on the tower (one held in a gripper): the rigid drive
        leaves them alone.
        """
        if not math.isfinite(angle_rad):
            raise JengaError(f"turntable angle must be finite, got {angle_rad!r}")
        self.world.thaw()
        start = self.angle_rad()
        angles, speeds = self.profile(start, float(angle_rad))
        rigid = self.config.drive == "rigid"
        carried = self._tower_frame_poses(start, exclude) if rigid else {}
        # See the module notes: a touch hands the rest of the turn back to the physics.
        kinematic = rigid and not exclude and self._untouched(carried)
        if rigid and not kinematic:
            # What is stepped is what the table does not carry (the arm, a held block).
            self.world.freeze_blocks(self.world.name_of(b) for b in carried)
        stopped = False
        for a, v in zip(angles, speeds, strict=True):
            self._hold(a, v)
            if rigid:
                self._place_rigidly(carried, float(a), float(v))
            if kinematic:
                kinematic = self._untouched(carried)
            if kinematic:
                self.world.pass_time(self.config.tick_s)
            else:
                self.world.step(self.config.tick_s)
            if on_tick is not None and on_tick():
                stopped = True
                break
        if rigid:
            end = float(angles[-1]) if not stopped else self.angle_rad()
            self._place_rigidly(carried, end, 0.0)
            # The tower stands block for block as it stood before the turn: what settles is
            # the table's hold and the arm (and a held block), so the tower stays frozen
            # through the settle. Left live, it cost as much as a pull's physics at every one
            # of a game's ~220 turns (measured: eight turns of an 18-level tower, 2.86 s ->
            # 0.92 s of wall time; the tower then moved 3.8 um in its frame, 103 um live).
            self.world.freeze_blocks(self.world.name_of(b) for b in carried)
        if stopped:
            self._hold(self.angle_rad())
        else:
            self._hold(float(angle_rad))
        try:
            if settle_s > 0:
                self.world.step(settle_s)
        finally:
            if rigid:
                self.world.thaw()
        turned = self.angle_rad() - start
        self._turn_reference(turned, exclude)
        return turned

    def _untouched(self, carried: dict) -> bool:
        """Whether nothing but the carried blocks is within 2 mm of them (an arm, a held block)."""
        return not self.world.touched_from_outside(set(carried))

    def _tower_frame_poses(
        self, angle: float, exclude: Collection[str] = ()
    ) -> dict[int, tuple[np.ndarray, tuple]]:
        c = self.world.client
        inv = pybullet.getQuaternionFromEuler([0.0, 0.0, -angle])
        out = {}
        for name in self.world.present:
            if name in exclude:
                continue
            body = self.world.block_ids[name]
            pos, orn = c.getBasePositionAndOrientation(body)
            out[body] = pybullet.multiplyTransforms([0, 0, 0], inv, pos, orn)
        return out

    def _place_rigidly(self, carried: dict, angle: float, speed: float) -> None:
        c = self.world.client
        c.resetJointState(self.body, self.joint, angle, speed)
        q = pybullet.getQuaternionFromEuler([0.0, 0.0, angle])
        for body, (pos, orn) in carried.items():
            wpos, worn = pybullet.multiplyTransforms([0, 0, 0], q, pos, orn)
            c.resetBasePositionAndOrientation(body, wpos, worn)
            c.resetBaseVelocity(body, [-speed * wpos[1], speed * wpos[0], 0.0], [0, 0, speed])

    def _turn_reference(self, angle: float, exclude: Collection[str] = ()) -> None:
        rot = rotate_z(angle)
        q = pybullet.getQuaternionFromEuler([0.0, 0.0, angle])
        for name, (pos, orn) in list(self.world.reference.items()):
            if name in exclude:
                continue
            _, new_orn = pybullet.multiplyTransforms([0, 0, 0], q, [0, 0, 0], orn.tolist())
            self.world.reference[name] = (rot @ pos, np.asarray(new_orn))
