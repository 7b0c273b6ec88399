"""A Pioneer-style 5-DOF servo arm with a two-finger gripper, in a world's physics.

The arm follows the one Wang et al. (2009) played with: base yaw, shoulder, elbow, wrist pitch
and wrist roll, position-controlled servos, a parallel two-finger gripper. It is larger than the
Pioneer arm (which reached only a nine-level tower, so Wang et al. played on nine levels): its
links are sized so that, standing on the table in front of the tower, it reaches every level of
an 18-level tower and the top. Masses are those of a hobby-servo arm of that size (servos in the
joints, aluminium links), inertias are the true ones of each link's box.

Kimura et al. (2010) gave their gripper force sensors in the jaws and a force/torque sensor in
the wrist; this arm has both:

* the **wrist F/T sensor** sits between the wrist roll flange and the palm: three sprung
  translation joints whose spring forces this code applies every physics step (a world step
  hook) and reads back, the transmitted force as a strain-gauge sensor measures it, tared and
  compensated for the hand's inertia; and three stiff rotation servos whose torques are the
  torque reading. pybullet's own joint force/torque sensor is not used: on this arm it reads a
  force proportional to the hand's speed (21 N s/m; 0.63 N at 3 cm/s in free air), more than
  the pull forces to be measured (see :meth:`Arm.wrist`);
* the **jaw sensors** are the contact forces on each finger (normal and friction), in the
  gripper's frame, as the three-axis sensors in Kimura et al.'s jaws measure them.

The gripper holds a block by real physics: the fingers are prismatic joints, geared together,
driven by their motors to the block's faces with a limited force and then squeezing it with an
applied force (:meth:`Arm.squeeze`) through a rounded pad on each jaw; friction carries it. The
closed fingertips are the "nail" that pushes a centre block. Two idealizations are available
for gripping a block that is still flush in the tower: the fingers can be told to pass through
every body but the gripped block (:meth:`Arm.set_finger_collisions`), as if they were blades
thin enough for the gap between neighbouring blocks (0.1 mm in the simulated tower), and the
hand can hold the gripped block's orientation (:meth:`Arm.hold`), the firm grasp that
:meth:`render.world.JengaWorld.pull_block` idealizes the same way.

The hand is compliant where a real one is (and where a rigid grip would fight the tower): the
sensor's sideways and vertical springs are soft (300 N/m), so a block held in the tower is not
forced off the line or the height its neighbours give it; along the approach the spring is
stiff (4000 N/m) and takes steady loads off through an integral term.

The URDF is generated from :class:`ArmConfig` into the world's asset folder, so link lengths,
masses and limits are data; :func:`arm_urdf` returns the text.

Frames: the arm stands on the table at ``ArmConfig.base_xy_m``, its zero heading pointing along
+y (toward the tower's front face). Joint zero is the arm stretched out horizontally; positive
shoulder, elbow and wrist pitch raise the link after them; wrist roll turns the jaws about the
approach axis, zero with the jaws closing horizontally.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from jenga_vision.errors import JengaError
from render.physics_client import pybullet

__all__ = [
    "ARM_JOINTS",
    "Arm",
    "ArmConfig",
    "ArmLog",
    "JawReading",
    "WristReading",
    "arm_urdf",
]

ARM_JOINTS = ("base_yaw", "shoulder", "elbow", "wrist_pitch", "wrist_roll")
# The wrist F/T sensor: six stiff sprung joints in series between the flange and the palm
# (three prismatic, three revolute, all at the flange face); the spring forces the arm applies
# to them every step are the transmitted wrench (see Arm.wrist).
_FT_JOINTS = ("ft_fx", "ft_fy", "ft_fz", "ft_mx", "ft_my", "ft_mz")
_FT_AXES = ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 0, 0), (0, 1, 0), (0, 0, 1))
_FT_MASS_KG = 0.002
_FT_RANGE = (0.002, 0.002, 0.002, 0.05, 0.05, 0.05)
_FINGERS = ("finger_left", "finger_right")
_BASE_HEADING_RAD = math.pi / 2.0  # the arm's zero heading: world +y


@dataclass(frozen=True)
class ArmConfig:
    """Geometry, masses and servo limits of the arm and its gripper (SI units).

    Parameters
    ----------
    base_xy_m : tuple of float
        Where the base's yaw axis stands on the table (world x, y). The default puts it 0.34 m
        in front of the tower's axis, on the front camera's side.
    shoulder_height_m : float
        Height of the shoulder axis above the world's z = 0 (the tower's standing surface).
        At 0.23 m the arm carries a block over a 31-level tower (0.465 m) and still pushes
        level 0's centre through with the shoulder 6 deg inside its limit; at 0.15 m it
        could not place above 27 levels (combined's 30 blocks need 28).
    shoulder_offset_m : float
        Horizontal offset of the shoulder axis from the yaw axis.
    upper_arm_m, forearm_m : float
        Shoulder-elbow and elbow-wrist pitch axis distances.
    wrist_m : float
        Wrist pitch axis to the roll joint.
    flange_m : float
        Roll joint to the F/T sensor (where the palm is mounted).
    palm_m : float
        Depth of the palm, sensor face to the finger roots.
    finger_length_m, finger_thickness_m, finger_height_m : float
        Size of each finger (a box; its inner face is the jaw).
    grip_length_m : float
        How far a block end is taken between the jaws. The tool centre point (TCP) is the
        middle of that stretch, ``grip_length_m / 2`` behind the fingertips, on the roll axis.
    pad_radius_m, pad_protrusion_m : float
        Each jaw grips through a rounded pad (a sphere of this radius, collision only) at the
        middle of the gripped stretch, standing this far out of the finger's inner face: a
        block of width ``w`` held in the jaws leaves the faces ``w + 2 * pad_protrusion_m``
        apart (see :meth:`Arm.hold` for why a pad and not the flat face).
    max_opening_m : float
        Largest jaw opening.
    base_mass_kg ... finger_mass_kg : float
        Link masses; each link's inertia is that of a solid box of its size.
    lower_rad, upper_rad : tuple of float
        Joint limits of the five arm joints, in :data:`ARM_JOINTS` order.
    max_speed_radps : tuple of float
        Servo speed limits.
    max_torque_Nm : tuple of float
        Servo torque limits (the stall torques of servos of that class).
    finger_speed_mps : float
        Jaw closing and opening speed (each finger).
    grip_force_N : float
        The force each jaw squeezes with (the finger drive's force limit while gripping).
    jaw_mu : float
        Effective friction coefficient between a jaw pad and a block (rubber on wood).
    position_gain, velocity_gain : float
        pybullet's servo gains (``positionGain``, ``velocityGain``).
    ft_stiffness_N_per_m, ft_damping_Ns_per_m : tuple of float
        The wrist F/T sensor's force springs along the hand's x (approach), y and z
        (see :meth:`Arm.wrist`).
    ft_integral_s : tuple of float
        Time constants of the integral terms that take steady loads off the springs
        (``inf``: none; the hand's own weight is fed forward from pybullet's inverse dynamics).
    ft_window : int
        Physics steps the F/T reading averages over (its bandwidth): 24 steps, 50 ms. A
        loose block breaks away with a transient of 10-50 ms above the friction mu N gives
        (L4S0 of an 18-level tower read +35 % over 8 steps; L14S2, with warm starting 0.6-0.7,
        +37-39 % over 16 and +28 % over 24; +25 % at 0.5 over 24); a force abort 50 ms later is
        1.5 mm of a 30 mm/s pull.
    """

    base_xy_m: tuple[float, float] = (0.0, -0.37)
    shoulder_height_m: float = 0.23
    shoulder_offset_m: float = 0.02
    upper_arm_m: float = 0.18
    forearm_m: float = 0.16
    wrist_m: float = 0.03
    flange_m: float = 0.02
    palm_m: float = 0.025
    palm_width_m: float = 0.062
    palm_height_m: float = 0.012
    finger_length_m: float = 0.045
    finger_thickness_m: float = 0.004
    finger_height_m: float = 0.010
    grip_length_m: float = 0.015
    pad_radius_m: float = 0.002
    pad_protrusion_m: float = 0.0003
    max_opening_m: float = 0.05
    base_mass_kg: float = 3.0
    turret_mass_kg: float = 0.25
    upper_arm_mass_kg: float = 0.30
    forearm_mass_kg: float = 0.20
    wrist_mass_kg: float = 0.08
    flange_mass_kg: float = 0.04
    palm_mass_kg: float = 0.10
    finger_mass_kg: float = 0.012
    lower_rad: tuple[float, float, float, float, float] = (-1.75, -0.6, -2.6, -2.4, -2.6)
    upper_rad: tuple[float, float, float, float, float] = (1.75, 2.1, 0.3, 2.4, 2.6)
    max_speed_radps: tuple[float, float, float, float, float] = (1.5, 1.5, 1.5, 2.0, 2.0)
    max_torque_Nm: tuple[float, float, float, float, float] = (6.0, 8.0, 4.0, 2.0, 1.5)
    finger_speed_mps: float = 0.02
    grip_force_N: float = 6.0
    finger_max_force_N: float = 20.0
    jaw_mu: float = 1.0
    position_gain: float = 0.3
    velocity_gain: float = 1.0
    ft_stiffness_N_per_m: tuple[float, float, float] = (4000.0, 300.0, 300.0)
    ft_damping_Ns_per_m: tuple[float, float, float] = (20.0, 8.0, 8.0)
    ft_integral_s: tuple[float, float, float] = (0.2, math.inf, math.inf)
    ft_window: int = 24

    def __post_init__(self) -> None:
        lengths = (
            "shoulder_height_m",
            "upper_arm_m",
            "forearm_m",
            "wrist_m",
            "flange_m",
            "palm_m",
            "finger_length_m",
            "finger_thickness_m",
            "finger_height_m",
            "grip_length_m",
            "pad_radius_m",
            "pad_protrusion_m",
            "max_opening_m",
        )
        for name in lengths:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise JengaError(f"ArmConfig.{name} must be a positive length, got {value!r}")
        for name in ("lower_rad", "upper_rad", "max_speed_radps", "max_torque_Nm"):
            value = getattr(self, name)
            if len(value) != len(ARM_JOINTS) or not all(math.isfinite(v) for v in value):
                raise JengaError(f"ArmConfig.{name} needs {len(ARM_JOINTS)} finite values")
        if any(lo >= hi for lo, hi in zip(self.lower_rad, self.upper_rad, strict=True)):
            raise JengaError("ArmConfig: every lower joint limit must be below its upper limit")
        if any(v <= 0 for v in (*self.max_speed_radps, *self.max_torque_Nm)):
            raise JengaError("ArmConfig: speed and torque limits must be positive")
        if self.grip_length_m >= self.finger_length_m:
            raise JengaError("ArmConfig: grip_length_m must be shorter than the fingers")
        if not (self.pad_protrusion_m < self.pad_radius_m <= self.finger_thickness_m):
            raise JengaError(
                "ArmConfig: a jaw pad must stand out less than its radius, and fit in the finger"
            )
        if not (0 < self.grip_force_N <= self.finger_max_force_N):
            raise JengaError("ArmConfig: grip_force_N must be in (0, finger_max_force_N]")
        if self.max_opening_m / 2 + self.finger_thickness_m > self.palm_width_m / 2 + 1e-9:
            raise JengaError("ArmConfig: the open fingers must stay on the palm")

    @property
    def hand_to_tcp_m(self) -> float:
        """Distance from the F/T sensor (palm mount) to the TCP along the approach axis."""
        return self.palm_m + self.finger_length_m - self.grip_length_m / 2.0

    @property
    def wrist_to_tcp_m(self) -> float:
        """Distance from the wrist pitch axis to the TCP along the approach axis."""
        return self.wrist_m + self.flange_m + self.hand_to_tcp_m

    @property
    def tcp_to_tip_m(self) -> float:
        """Distance from the TCP to the fingertips (the nail face) along the approach axis."""
        return self.grip_length_m / 2.0

    @property
    def heading_offset_rad(self) -> float:
        """World heading of the arm at zero base yaw (+y)."""
        return _BASE_HEADING_RAD

    @property
    def max_reach_m(self) -> float:
        """Shoulder to wrist at full stretch."""
        return self.upper_arm_m + self.forearm_m

    def to_dict(self) -> dict:
        """The configuration as plain JSON-ready values (``None`` for an infinite value)."""

        def plain(v):
            if isinstance(v, tuple):
                return [plain(x) for x in v]
            return None if isinstance(v, float) and not math.isfinite(v) else v

        return {k: plain(v) for k, v in self.__dict__.items()}


# ----------------------------------------------------------------------------- URDF
def _box_inertia(mass: float, size: Sequence[float]) -> tuple[float, float, float]:
    a, b, c = size
    return (
        mass * (b * b + c * c) / 12.0,
        mass * (a * a + c * c) / 12.0,
        mass * (a * a + b * b) / 12.0,
    )


def _fmt(values: Iterable[float]) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def _link(
    name: str,
    mass: float,
    size: Sequence[float],
    origin: Sequence[float],
    rgba: Sequence[float],
    *,
    collide: bool = True,
    pads: Sequence[tuple[float, Sequence[float]]] = (),
) -> str:
    ixx, iyy, izz = _box_inertia(mass, size)
    geom = f'<geometry><box size="{_fmt(size)}"/></geometry>'
    org = f'<origin xyz="{_fmt(origin)}" rpy="0 0 0"/>'
    collision = f"<collision>{org}{geom}</collision>" if collide else ""
    for radius, centre in pads:
        collision += (
            f'<collision><origin xyz="{_fmt(centre)}" rpy="0 0 0"/>'
            f'<geometry><sphere radius="{radius:.9g}"/></geometry></collision>'
        )
    return (
        f'<link name="{name}">'
        f'<inertial>{org}<mass value="{mass:.9g}"/>'
        f'<inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{iyy:.9g}" iyz="0" izz="{izz:.9g}"/>'
        f"</inertial>"
        f'<visual>{org}{geom}<material name="{name}_mat"><color rgba="{_fmt(rgba)}"/>'
        f"</material></visual>"
        f"{collision}</link>"
    )


def _joint(
    name: str,
    kind: str,
    parent: str,
    child: str,
    origin: Sequence[float],
    axis: Sequence[float] = (0, 0, 1),
    limit: tuple[float, float, float, float] | None = None,
) -> str:
    lim = ""
    if limit is not None:
        lo, hi, effort, velocity = limit
        lim = (
            f'<limit lower="{lo:.9g}" upper="{hi:.9g}" effort="{effort:.9g}" '
            f'velocity="{velocity:.9g}"/>'
        )
    ax = f'<axis xyz="{_fmt(axis)}"/>' if kind != "fixed" else ""
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{_fmt(origin)}" rpy="0 0 0"/>{ax}{lim}'
        f'<dynamics damping="0.0" friction="0.0"/></joint>'
    )


def _ft_chain(c: ArmConfig) -> list[str]:
    """The sensor's five tiny links and six joints, flange to palm, all at the flange face."""
    parts, parent = [], "flange"
    for i, (name, axis) in enumerate(zip(_FT_JOINTS, _FT_AXES, strict=True)):
        child = "palm" if i == len(_FT_JOINTS) - 1 else f"{name}_link"
        if child != "palm":
            parts.append(
                _link(
                    child,
                    _FT_MASS_KG,
                    (0.004, 0.004, 0.004),
                    (0, 0, 0),
                    (0, 0, 0, 1),
                    collide=False,
                )
            )
        kind = "prismatic" if i < 3 else "revolute"
        rng = _FT_RANGE[i]
        origin = (c.flange_m, 0, 0) if i == 0 else (0, 0, 0)
        parts.append(_joint(name, kind, parent, child, origin, axis, (-rng, rng, 1000.0, 1.0)))
        parent = child
    return parts


def arm_urdf(config: ArmConfig = ArmConfig(), *, floor_z_m: float = 0.0) -> str:
    """The arm's URDF text, its base frame on the floor at height ``floor_z_m`` (world z).

    Link frames sit on their joint axes and each link extends along its +x; the base frame's
    +x is the arm's zero heading.
    """
    c = config
    column = c.shoulder_height_m - floor_z_m
    if column < 0.05:
        raise JengaError(
            f"the shoulder ({c.shoulder_height_m} m) must stand at least 5 cm above the floor "
            f"the arm stands on ({floor_z_m} m)"
        )
    dark, grey, light, jaw = (
        (0.15, 0.15, 0.17, 1),
        (0.35, 0.36, 0.4, 1),
        (0.7, 0.7, 0.72, 1),
        (
            0.1,
            0.1,
            0.1,
            1,
        ),
    )
    col_h = column - 0.03
    fl, ft, fh = c.finger_length_m, c.finger_thickness_m, c.finger_height_m
    # The pads sit at the middle of the gripped stretch (the TCP), inside the finger but for
    # pad_protrusion_m beyond its inner face (y = 0 of each finger's frame).
    pad_x, pad_y = fl - c.grip_length_m / 2.0, c.pad_radius_m - c.pad_protrusion_m
    parts = [
        '<?xml version="1.0"?>',
        '<robot name="jenga_arm">',
        _link("base", c.base_mass_kg, (0.08, 0.08, col_h), (0, 0, col_h / 2), dark),
        _link("turret", c.turret_mass_kg, (0.07, 0.06, 0.05), (0.01, 0, -0.005), grey),
        _link(
            "upper_arm",
            c.upper_arm_mass_kg,
            (c.upper_arm_m, 0.035, 0.035),
            (c.upper_arm_m / 2, 0, 0),
            light,
        ),
        _link(
            "forearm", c.forearm_mass_kg, (c.forearm_m, 0.03, 0.03), (c.forearm_m / 2, 0, 0), grey
        ),
        _link("wrist", c.wrist_mass_kg, (c.wrist_m, 0.028, 0.026), (c.wrist_m / 2, 0, 0), light),
        _link("flange", c.flange_mass_kg, (c.flange_m, 0.024, 0.024), (c.flange_m / 2, 0, 0), dark),
        _link(
            "palm",
            c.palm_mass_kg,
            (c.palm_m, c.palm_width_m, c.palm_height_m),
            (c.palm_m / 2, 0, 0),
            grey,
        ),
        _link(
            "finger_left",
            c.finger_mass_kg,
            (fl, ft, fh),
            (fl / 2, ft / 2, 0),
            jaw,
            pads=[(c.pad_radius_m, (pad_x, pad_y, 0))],
        ),
        _link(
            "finger_right",
            c.finger_mass_kg,
            (fl, ft, fh),
            (fl / 2, -ft / 2, 0),
            jaw,
            pads=[(c.pad_radius_m, (pad_x, -pad_y, 0))],
        ),
    ]
    limits = list(zip(c.lower_rad, c.upper_rad, c.max_torque_Nm, c.max_speed_radps, strict=True))
    parts += [
        _joint("base_yaw", "revolute", "base", "turret", (0, 0, column), (0, 0, 1), limits[0]),
        _joint(
            "shoulder",
            "revolute",
            "turret",
            "upper_arm",
            (c.shoulder_offset_m, 0, 0),
            (0, -1, 0),
            limits[1],
        ),
        _joint(
            "elbow",
            "revolute",
            "upper_arm",
            "forearm",
            (c.upper_arm_m, 0, 0),
            (0, -1, 0),
            limits[2],
        ),
        _joint(
            "wrist_pitch",
            "revolute",
            "forearm",
            "wrist",
            (c.forearm_m, 0, 0),
            (0, -1, 0),
            limits[3],
        ),
        _joint(
            "wrist_roll", "revolute", "wrist", "flange", (c.wrist_m, 0, 0), (1, 0, 0), limits[4]
        ),
        *_ft_chain(c),
        _joint(
            "finger_left",
            "prismatic",
            "palm",
            "finger_left",
            (c.palm_m, 0, 0),
            (0, 1, 0),
            (0.0, c.max_opening_m / 2, c.finger_max_force_N, c.finger_speed_mps),
        ),
        _joint(
            "finger_right",
            "prismatic",
            "palm",
            "finger_right",
            (c.palm_m, 0, 0),
            (0, -1, 0),
            (0.0, c.max_opening_m / 2, c.finger_max_force_N, c.finger_speed_mps),
        ),
        "</robot>",
    ]
    return "\n".join(parts)


# ----------------------------------------------------------------------------- readings
@dataclass(frozen=True)
class WristReading:
    """One reading of the wrist F/T sensor.

    ``force_N`` and ``torque_Nm`` are what the hand exerts on the wrist, in the world frame
    (the sensor's own frame turned by the hand's orientation); ``raw`` is pybullet's joint
    reaction (Fx, Fy, Fz, Mx, My, Mz) in the sensor frame.
    """

    force_N: np.ndarray
    torque_Nm: np.ndarray
    raw: tuple[float, ...]


@dataclass(frozen=True)
class JawReading:
    """Contact forces on the two jaws from one body, in the gripper frame.

    Gripper frame: x along the approach (toward the fingertips), y toward the left finger, z
    completing the right-handed frame. ``normal_N`` is the squeeze on each jaw (left, right),
    ``force_N`` the full contact force on each jaw, shape (2, 3).
    """

    normal_N: tuple[float, float]
    force_N: np.ndarray

    @property
    def squeeze_N(self) -> float:
        """The smaller of the two jaws' normal forces: what actually holds the block."""
        return min(self.normal_N)


@dataclass
class ArmLog:
    """Sensor and joint readings over time, appended by :meth:`Arm.record`.

    Arrays are built on demand by :meth:`as_arrays`; ``events`` holds ``(t_s, text)`` marks.
    """

    times_s: list[float] = field(default_factory=list)
    joints_rad: list[np.ndarray] = field(default_factory=list)
    tcp_m: list[np.ndarray] = field(default_factory=list)
    wrist_force_N: list[np.ndarray] = field(default_factory=list)
    wrist_torque_Nm: list[np.ndarray] = field(default_factory=list)
    jaw_normal_N: list[tuple[float, float]] = field(default_factory=list)
    opening_m: list[float] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Every series as a numpy array (time first)."""
        return {
            "times_s": np.asarray(self.times_s),
            "joints_rad": np.asarray(self.joints_rad).reshape(-1, len(ARM_JOINTS)),
            "tcp_m": np.asarray(self.tcp_m).reshape(-1, 3),
            "wrist_force_N": np.asarray(self.wrist_force_N).reshape(-1, 3),
            "wrist_torque_Nm": np.asarray(self.wrist_torque_Nm).reshape(-1, 3),
            "jaw_normal_N": np.asarray(self.jaw_normal_N).reshape(-1, 2),
            "opening_m": np.asarray(self.opening_m),
        }

    def clear(self) -> None:
        """Forget every reading."""
        for value in self.__dict__.values():
            value.clear()


# ----------------------------------------------------------------------------- the arm
class Arm:
    """The arm, loaded into a :class:`render.world.JengaWorld`'s physics client.

    Parameters
    ----------
    world : JengaWorld
        The world to stand in; the arm registers itself as the occluder ``"arm"`` so that
        rendered frames label it as one.
    config : ArmConfig
        Geometry and limits.
    floor_z_m : float or None
        Height of the surface the base stands on; by default the top of the world's table
        (lower than z = 0 when the tower stands on a turntable).
    home_rad : sequence of float, optional
        Joint angles to start at; by default a folded pose clear of the tower.

    Notes
    -----
    The servos are pybullet position motors: each arm joint tracks its target with a speed
    limit (``maxVelocity``) and a torque limit (``force``). Targets persist between steps; a
    caller moving along a path updates them every control tick (:meth:`command`). Nothing
    here steps the physics: the world does.
    """

    def __init__(
        self,
        world,
        config: ArmConfig = ArmConfig(),
        *,
        floor_z_m: float | None = None,
        home_rad: Sequence[float] | None = None,
        name: str = "arm",
    ) -> None:
        self.world = world
        self.config = config
        self.name = name
        c = world.client
        if floor_z_m is None:
            floor_z_m = _table_top_z(world)
        self.floor_z_m = float(floor_z_m)
        path = Path(world.asset_dir) / f"{name}.urdf"
        path.write_text(arm_urdf(config, floor_z_m=self.floor_z_m))
        bx, by = config.base_xy_m
        self.body = c.loadURDF(
            str(path),
            basePosition=[bx, by, self.floor_z_m],
            baseOrientation=c.getQuaternionFromEuler([0, 0, config.heading_offset_rad]),
            useFixedBase=True,
            flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
        )
        joint_index = {}
        for j in range(c.getNumJoints(self.body)):
            info = c.getJointInfo(self.body, j)
            joint_index[info[1].decode()] = j
        self.joint_index = joint_index
        self.arm_joints = [joint_index[n] for n in ARM_JOINTS]
        self.finger_joints = [joint_index[n] for n in _FINGERS]
        self.ft_joints = [joint_index[n] for n in _FT_JOINTS]
        self.palm_link = self.ft_joints[-1]  # the last sensor joint's child link is the palm
        self.finger_links = list(self.finger_joints)
        # The sensor's three translation joints are sprung by Arm._sensor_springs (torque
        # control: their own velocity motors must be off); its three rotation joints are stiff
        # servos held at zero. Rotation springs stable at this time step (<= 1.5 N m/rad)
        # let a 0.03 N m torque turn the hand by a degree, which moved a block being pulled
        # 0.4 mm sideways into its neighbour.
        for j in self.ft_joints[:3]:
            c.setJointMotorControl2(self.body, j, pybullet.VELOCITY_CONTROL, force=0.0)
        for j in self.ft_joints[3:]:
            c.setJointMotorControl2(
                self.body,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=0.0,
                force=50.0,
                positionGain=1.0,
                velocityGain=1.0,
            )
        self._ft_integral = np.zeros(3)
        self._ft_last_q = np.zeros(len(self.ft_joints))
        self._ft_window = np.zeros((config.ft_window, len(self.ft_joints)))
        self._acc_window = np.zeros((config.ft_window, 3))
        self._com_hist: list[np.ndarray] = []
        self._ft_count = 0
        # The mass beyond the sensor (palm, fingers, the sensor's own small links).
        beyond = [self.palm_link, *self.finger_links, *self.ft_joints[:-1]]
        self.hand_mass_kg = float(sum(c.getDynamicsInfo(self.body, j)[0] for j in beyond))
        self._movable = [
            j for j in range(c.getNumJoints(self.body)) if c.getJointInfo(self.body, j)[2] != 4
        ]
        self._ft_dof = [self._movable.index(j) for j in self.ft_joints]
        self._ft_applied = np.zeros(len(self.ft_joints))
        # A block's per-body friction is sqrt(mu) (pybullet multiplies the pair's values).
        block_sqrt_mu = math.sqrt(max(world.physics.mu, 1e-9))
        for link in self.finger_links:
            c.changeDynamics(
                self.body,
                link,
                lateralFriction=config.jaw_mu / block_sqrt_mu,
                restitution=0.0,
                frictionAnchor=0,
            )
        # Damping and sleeping are the multibody's (pybullet applies them to the whole body).
        c.changeDynamics(
            self.body,
            -1,
            linearDamping=0.0,
            angularDamping=0.0,
            activationState=pybullet.ACTIVATION_STATE_DISABLE_SLEEPING,
        )
        # The fingers are geared together (a parallel gripper's rack and pinion): two
        # independently force-limited fingers let a held block drift sideways at no cost
        # (measured: 12 mm while carrying one to the top of the tower).
        self._gear = c.createConstraint(
            self.body,
            self.finger_joints[0],
            self.body,
            self.finger_joints[1],
            jointType=pybullet.JOINT_GEAR,
            jointAxis=[0, 1, 0],
            parentFramePosition=[0, 0, 0],
            childFramePosition=[0, 0, 0],
        )
        c.changeConstraint(
            self._gear, gearRatio=-1, erp=0.2, maxForce=config.finger_max_force_N * 5
        )
        world.add_body(name, self.body, occluder=True)
        world.step_hooks.append(self._sensor_springs)
        world.step_hooks.append(self._finger_drive)
        # The squeeze (Arm.squeeze) while the jaws hold a block: None while the finger motors
        # drive the jaws to an opening.
        self._squeeze_N: float | None = None
        self._hold: tuple[int, tuple, tuple, float | None] | None = None
        self._finger_last_q = np.zeros(len(self.finger_joints))
        self.log = ArmLog()
        self._tare = np.zeros(6)
        self._filter: list[np.ndarray] = []
        self._finger_target_m = config.max_opening_m / 2
        self._finger_force_N = config.finger_max_force_N
        self._finger_speed_mps = config.finger_speed_mps
        self._targets = np.zeros(len(ARM_JOINTS))
        if home_rad is None:
            home_rad = (0.0, 1.2, -2.2, 1.0, 0.0)
        self.reset_joints(home_rad, opening_m=config.max_opening_m)

    # ------------------------------------------------------------------ state
    def joint_positions(self) -> np.ndarray:
        """The five arm joint angles (rad)."""
        states = self.world.client.getJointStates(self.body, self.arm_joints)
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> np.ndarray:
        """The five arm joint speeds (rad/s)."""
        states = self.world.client.getJointStates(self.body, self.arm_joints)
        return np.array([s[1] for s in states])

    def joint_torques(self) -> np.ndarray:
        """The torque each arm servo applied during the last step (N m)."""
        states = self.world.client.getJointStates(self.body, self.arm_joints)
        return np.array([s[3] for s in states])

    def opening_m(self) -> float:
        """The jaw opening (distance between the jaw faces)."""
        states = self.world.client.getJointStates(self.body, self.finger_joints)
        return float(states[0][0] + states[1][0])

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position and rotation matrix of the palm frame (the F/T sensor face) in the world.

        The frame's x is the approach axis, y points to the left finger.
        """
        st = self.world.client.getLinkState(self.body, self.palm_link, computeForwardKinematics=1)
        pos = np.array(st[4])
        rot = np.array(self.world.client.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return pos, rot

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position of the TCP (the middle of the gripped stretch) and the gripper rotation."""
        pos, rot = self.hand_pose()
        return pos + rot[:, 0] * self.config.hand_to_tcp_m, rot

    def tip_position(self) -> np.ndarray:
        """The middle of the fingertips (the nail face)."""
        pos, rot = self.hand_pose()
        return pos + rot[:, 0] * (self.config.palm_m + self.config.finger_length_m)

    # ------------------------------------------------------------------ commands
    def reset_joints(self, q_rad: Sequence[float], *, opening_m: float | None = None) -> None:
        """Put the arm at ``q_rad`` instantly (setting up a scene, never during a skill)."""
        q = self._check_joint_vector(q_rad)
        c = self.world.client
        for j, v in zip(self.arm_joints, q, strict=True):
            c.resetJointState(self.body, j, float(v), 0.0)
        if opening_m is not None:
            half = float(np.clip(opening_m / 2, 0, self.config.max_opening_m / 2))
            for j in self.finger_joints:
                c.resetJointState(self.body, j, half, 0.0)
            self._finger_target_m = half
        self.command(q)
        self._hold = None
        self._apply_finger_motors()

    def set_finger_opening(self, opening_m: float) -> None:
        """Put the jaws at ``opening_m`` instantly (setting up a scene, e.g. a hand-over)."""
        half = float(np.clip(opening_m / 2, 0, self.config.max_opening_m / 2))
        for j in self.finger_joints:
            self.world.client.resetJointState(self.body, j, half, 0.0)
        self._finger_target_m = half
        self._hold = None
        self._apply_finger_motors()

    def _check_joint_vector(self, q_rad: Sequence[float]) -> np.ndarray:
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (len(ARM_JOINTS),) or not np.all(np.isfinite(q)):
            raise JengaError(f"an arm command needs {len(ARM_JOINTS)} finite joint angles")
        lo, hi = np.asarray(self.config.lower_rad), np.asarray(self.config.upper_rad)
        bad = np.flatnonzero((q < lo - 1e-9) | (q > hi + 1e-9))
        if bad.size:
            j = int(bad[0])
            raise JengaError(
                f"joint {ARM_JOINTS[j]} target {q[j]:.3f} rad is outside its limits "
                f"[{lo[j]:.3f}, {hi[j]:.3f}]"
            )
        return q

    def command(self, q_rad: Sequence[float], qd_radps: Sequence[float] | None = None) -> None:
        """Set the five servos' position targets (and optional feed-forward speeds)."""
        q = self._check_joint_vector(q_rad)
        qd = np.zeros_like(q) if qd_radps is None else np.asarray(qd_radps, dtype=float)
        cfg, c = self.config, self.world.client
        for i, j in enumerate(self.arm_joints):
            speed = cfg.max_speed_radps[i]
            c.setJointMotorControl2(
                self.body,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=float(q[i]),
                targetVelocity=float(np.clip(qd[i], -speed, speed)),
                force=cfg.max_torque_Nm[i],
                maxVelocity=speed,
                positionGain=cfg.position_gain,
                velocityGain=cfg.velocity_gain,
            )
        self._targets = q

    @property
    def targets_rad(self) -> np.ndarray:
        """The servo targets last commanded."""
        return self._targets.copy()

    def open_gripper(self, opening_m: float | None = None) -> None:
        """Drive the jaws apart to ``opening_m`` (default fully open)."""
        cfg = self.config
        opening = cfg.max_opening_m if opening_m is None else float(opening_m)
        if not (0 <= opening <= cfg.max_opening_m + 1e-12):
            raise JengaError(f"jaw opening must be in [0, {cfg.max_opening_m}] m, got {opening}")
        self._finger_target_m = opening / 2
        self._finger_force_N = cfg.finger_max_force_N
        self._finger_speed_mps = cfg.finger_speed_mps
        self._hold = None
        self._apply_finger_motors()

    def close_gripper(
        self,
        force_N: float | None = None,
        *,
        opening_m: float = 0.0,
        speed_mps: float | None = None,
    ) -> None:
        """Drive the jaws together, each with at most ``force_N`` (default the grip force).

        On a block the jaws stop at its faces and squeeze it with the force limit; with nothing
        between them they meet at ``opening_m`` (0: the closed fingertips, the nail). Each
        finger moves at ``speed_mps`` (default ``ArmConfig.finger_speed_mps``, at most that).
        """
        cfg = self.config
        force = cfg.grip_force_N if force_N is None else float(force_N)
        if not (0 < force <= cfg.finger_max_force_N):
            raise JengaError(f"grip force must be in (0, {cfg.finger_max_force_N}] N, got {force}")
        speed = cfg.finger_speed_mps if speed_mps is None else float(speed_mps)
        if not (0 < speed <= cfg.finger_speed_mps):
            raise JengaError(f"finger speed must be in (0, {cfg.finger_speed_mps}] m/s")
        self._finger_target_m = max(0.0, opening_m / 2)
        self._finger_force_N = force
        self._finger_speed_mps = speed
        self._apply_finger_motors()

    def squeeze(self, force_N: float | None = None) -> None:
        """Squeeze the block between the jaws with exactly ``force_N`` per jaw.

        ``force_N`` defaults to the grip force. For jaws already on the block
        (:meth:`close_gripper` brings them there): the finger motors let go and each finger is
        pushed closed by an applied force of ``force_N`` every physics step, until the next
        :meth:`open_gripper`, :meth:`close_gripper` or reset. The force fades out above the
        finger speed, so jaws that lose their block do not slam shut. Friction at the pads
        carries the block, so what the wrist reads is still all the hand exerts on it.

        Why not the motors' force limit: two position motors stalled on a block do not both
        reach their limit (pybullet's solver leaves them short, and unequally: measured 4.6 N
        and 6.0 N on a side block in the tower, 4.3 N and 4.75 N on a block in the air). The
        difference loads the gear, and a motor short of its limit drives its finger at its
        target speed, so the pair, with the block between the jaws, crept 0.2 mm sideways off
        the palm's line once the block slid; a side block pressed against its level-mate
        (0.1 mm away) and dragged the tower. Two equal applied forces leave nothing for the
        gear to carry: the jaws stay centred on the palm (measured: within 2 um, and 2 um
        more under a 1 N sideways push on the block) and squeeze with the commanded force.
        """
        cfg = self.config
        force = cfg.grip_force_N if force_N is None else float(force_N)
        if not (0 < force <= cfg.finger_max_force_N):
            raise JengaError(f"grip force must be in (0, {cfg.finger_max_force_N}] N, got {force}")
        c = self.world.client
        for j in self.finger_joints:
            c.setJointMotorControl2(self.body, j, pybullet.VELOCITY_CONTROL, force=0.0)
        states = c.getJointStates(self.body, self.finger_joints)
        self._finger_last_q = np.array([st[0] for st in states])
        self._squeeze_N = force

    @property
    def squeezing(self) -> bool:
        """Whether the jaws are squeezing with an applied force (:meth:`squeeze`)."""
        return self._squeeze_N is not None

    def hold(self, body: int, *, keep_tilt: bool = False) -> None:
        """Hold ``body``'s orientation to the hand's until the jaws open.

        The idealization of a firm grasp (the one :meth:`render.world.JengaWorld.pull_block`
        makes; physics-notes.md): every physics step the body's orientation is reset, and its
        spin set, to the hand's turned by what it was relative to the hand when the hold
        began. Its translation is left to the physics: friction at the pads carries it, and
        the wrist reads the force (not the body's turning moments, which the hold takes).
        With ``keep_tilt`` the body keeps the tilt it has now and turns
        with the hand about the vertical only: for a hand commanded not to tilt (along a
        pull), whose servos still tilt it by a few thousandths of a degree as they track the
        line; a block in the tower tilted with it presses on the levels above and below and
        drags them (measured on a nominal tower: 2 of 32 pulls failed that way, none keeping
        the tilt; keeping the heading too raised a loose block's start-of-pull stiction from
        +28 % to +35 % of mu N). Start the hold before the jaws close on a block in the
        tower: the first jaw to touch turns it a little otherwise, and the hold would keep
        that turn. :meth:`open_gripper` (and a reset) ends it.

        Why a hold, and why pads: a flat jaw squeezed on a flat block touches it at four
        corners, and the solver shares the squeeze among them as it likes and friction locks
        the share in (measured: 4.3 N on one corner of one jaw, 3.9 N on the opposite corner
        of the other, and +-1.2 N of friction up and down the jaws balancing the couple).
        Every step that couple rocked the block a little against the levels above and below,
        which pinched it (the load on it from above rose from 0.04 to 0.15 N) and it dragged
        the top level along (5 mm, a failed pull) where the world's own pull of the same
        block (:meth:`render.world.JengaWorld.pull_block`) moved the others 0.2 mm at most.
        A rounded pad (``ArmConfig.pad_radius_m``) touches at one point, so the squeeze has
        nothing to share; but two points hold no turn about the line between them (a pulled
        block would tip ~54 mm out and lever the level above off; measured with pads and no
        hold: a loose block's pull failed): the hold.
        """
        c = self.world.client
        _, hand_q = self._palm_orientation()
        _, body_q = c.getBasePositionAndOrientation(body)
        _, inv = pybullet.invertTransform([0, 0, 0], hand_q)
        _, rel = pybullet.multiplyTransforms([0, 0, 0], inv, [0, 0, 0], body_q)
        self._hold = (int(body), rel, body_q, _heading(hand_q) if keep_tilt else None)

    def release_hold(self) -> None:
        """End :meth:`hold` without opening the jaws (the nail's push is over)."""
        self._hold = None

    @property
    def held_body(self) -> int | None:
        """The body whose orientation the hand holds (:meth:`hold`), if any."""
        return None if self._hold is None else self._hold[0]

    def _palm_orientation(self) -> tuple[np.ndarray, tuple]:
        """The palm's angular velocity and orientation quaternion (world frame)."""
        st = self.world.client.getLinkState(
            self.body, self.palm_link, computeLinkVelocity=1, computeForwardKinematics=1
        )
        return np.asarray(st[7]), st[5]

    def _finger_drive(self) -> None:
        """Apply the squeeze forces and the hold (called by the world before every step)."""
        c = self.world.client
        if self._squeeze_N is not None:
            q = np.array([s[0] for s in c.getJointStates(self.body, self.finger_joints)])
            # The closing speed of the opening (finite difference: see _sensor_springs on the
            # joint speeds pybullet reports), the same for both fingers so that the two forces
            # stay equal.
            dt = self.world.physics.time_step_s
            closing = -float(np.sum(q - self._finger_last_q)) / 2.0 / dt
            self._finger_last_q = q
            v_max = self.config.finger_speed_mps
            fade = float(np.clip(2.0 - closing / v_max, 0.0, 1.0))
            force = -self._squeeze_N * fade
            c.setJointMotorControlArray(
                self.body, self.finger_joints, pybullet.TORQUE_CONTROL, forces=[force, force]
            )
        if self._hold is not None:
            body, rel, start_q, start_heading = self._hold
            spin, hand_q = self._palm_orientation()
            if start_heading is None:
                _, orn = pybullet.multiplyTransforms([0, 0, 0], hand_q, [0, 0, 0], rel)
            else:
                turn = pybullet.getQuaternionFromEuler([0, 0, _heading(hand_q) - start_heading])
                _, orn = pybullet.multiplyTransforms([0, 0, 0], turn, [0, 0, 0], start_q)
                spin = np.array([0.0, 0.0, spin[2]])
            pos, _ = c.getBasePositionAndOrientation(body)
            lin, _ = c.getBaseVelocity(body)
            c.resetBasePositionAndOrientation(body, pos, orn)
            c.resetBaseVelocity(body, lin, spin.tolist())

    def _apply_finger_motors(self) -> None:
        self._squeeze_N = None
        c = self.world.client
        for j in self.finger_joints:
            c.setJointMotorControl2(
                self.body,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=self._finger_target_m,
                force=self._finger_force_N,
                maxVelocity=self._finger_speed_mps,
                positionGain=0.2,
                velocityGain=1.0,
            )

    def set_finger_collisions(self, enabled: bool, *, except_bodies: Iterable[int] = ()) -> None:
        """Let the fingers collide with the world's blocks, or pass through them.

        With ``enabled=False`` the fingers ignore every block but ``except_bodies``: the
        idealization of blades thin enough for the 0.1 mm between neighbouring blocks, used to
        grip a block that is still flush in the tower. The palm and the rest of the arm always
        collide.
        """
        keep = set(except_bodies)
        for body in self.world.block_ids.values():
            for link in self.finger_links:
                self.world.set_pair_collision(self.body, link, body, enabled or body in keep)

    # ------------------------------------------------------------------ sensing
    def _sensor_springs(self) -> None:
        """Apply the F/T sensor's spring forces (called by the world before every step).

        Each sensor joint is a stiff spring-damper with a slow integral term that takes up
        steady loads (the hand's weight, a held block), so the hand stays within micrometres
        of where the kinematics put it. What is applied here is what the sensor reads.
        """
        cfg, c = self.config, self.world.client
        states = c.getJointStates(self.body, self._movable)
        q_all = [st[0] for st in states]
        q = np.array([q_all[i] for i in self._ft_dof])
        dt = self.world.physics.time_step_s
        # The joint speeds pybullet reports for these joints are not the rate of change of
        # their positions while the arm moves (measured: -13 mm/s reported on a joint whose
        # position moved 12 um/s), so the damping uses the finite difference.
        qd = (q - self._ft_last_q) / dt
        self._ft_last_q = q
        # Feed-forward: what holds the hand against gravity in this pose (pybullet's inverse
        # dynamics, at rest); the springs and the integral take the rest.
        zeros = [0.0] * len(q_all)
        gravity = np.asarray(c.calculateInverseDynamics(self.body, q_all, zeros, zeros))
        k = np.asarray(cfg.ft_stiffness_N_per_m)
        d = np.asarray(cfg.ft_damping_Ns_per_m)
        force = gravity[self._ft_dof[:3]] - k * q[:3] - d * qd[:3] + self._ft_integral
        self._ft_integral += -k * q[:3] * dt / np.asarray(cfg.ft_integral_s)
        # The torques are those the three stiff rotation servos applied in the last step.
        torque = np.array([states[i][3] for i in self._ft_dof[3:]])
        f = np.concatenate([force, torque])
        self._ft_applied = f
        slot = self._ft_count % len(self._ft_window)
        self._ft_window[slot] = f
        # The hand's acceleration (second difference of its centre of mass), for the
        # inertia compensation of Arm.wrist.
        com = np.asarray(c.getLinkState(self.body, self.palm_link, computeForwardKinematics=1)[0])
        self._com_hist = [*self._com_hist[-2:], com]
        if len(self._com_hist) == 3:
            a = (self._com_hist[2] - 2 * self._com_hist[1] + self._com_hist[0]) / (dt * dt)
        else:
            a = np.zeros(3)
        self._acc_window[slot] = a
        self._ft_count += 1
        c.setJointMotorControlArray(
            self.body, self.ft_joints[:3], pybullet.TORQUE_CONTROL, forces=force.tolist()
        )

    def wrist_raw(self) -> np.ndarray:
        """The sensor springs' forces and torques (Fx, Fy, Fz, Mx, My, Mz), sensor frame.

        What the wrist applies to the hand to hold it: against gravity, inertia and every
        contact the hand has, averaged over the last ``ArmConfig.ft_window`` physics steps
        (the sensor's bandwidth: 50 ms by default; a servo update every other step rings
        the springs at the step rate by +-0.16 N, which the average removes). Untared; the
        sensor frame is the palm frame (within the springs' micrometre deflections).
        """
        n = min(self._ft_count, len(self._ft_window))
        if n == 0:
            return self._ft_applied.copy()
        return self._ft_window[:n].mean(axis=0)

    def wrist(self) -> WristReading:
        """The wrist F/T reading: the external force and torque on the hand, world frame.

        The sensor is six stiff sprung joints in series between the wrist flange and the palm
        (:meth:`_sensor_springs`); the spring force of each is the transmitted wrench along
        its axis, as the strain gauges of a real sensor measure it. Tared with the hand free
        and still (:meth:`tare_wrist`) and compensated for the hand's inertia (its mass times
        the acceleration of its centre of mass, as F/T processing on a real arm does),
        ``force_N`` is the force that everything the hand touches exerts on it; ``torque_Nm``
        is the torque about the sensor origin (not compensated: the hand does not turn during
        the skills). The pull force the hand exerts on a gripped block along a direction ``d`` is
        ``-force_N @ d``.

        pybullet's own joint force/torque sensor (``enableJointForceTorqueSensor``) is not
        used: on a fixed joint of this arm it reads a force proportional to the hand's speed
        (measured with pybullet 3.2.7: 21 N s/m, 0.63 N at 3 cm/s in free air), larger than
        the pull forces to be measured, and so do the applied forces of stiff position motors
        in its place (0.68 N at 3 cm/s). A spring whose force this code applies reads
        5e-6 N in the same motion. Summing contact forces is no way out either: pybullet
        does not flip a contact's reported friction with the query order.
        """
        raw = self.wrist_raw()
        _, rot = self.hand_pose()
        local = -(raw - self._tare)
        n = min(self._ft_count, len(self._acc_window))
        accel = self._acc_window[:n].mean(axis=0) if n else np.zeros(3)
        force = rot @ local[:3] + self.hand_mass_kg * accel
        return WristReading(force, rot @ local[3:], tuple(float(v) for v in raw))

    def tare_wrist(self) -> None:
        """Zero the F/T sensor at the current reading (hand free and still)."""
        self._tare = self.wrist_raw().copy()

    def jaw_reading(self, body: int) -> JawReading:
        """Contact forces of ``body`` on each jaw, in the gripper frame."""
        c = self.world.client
        _, rot = self.hand_pose()
        normals, forces = [], []
        for link in self.finger_links:
            f_world = np.zeros(3)
            normal = 0.0
            for cp in c.getContactPoints(bodyA=self.body, bodyB=body, linkIndexA=link):
                f_world += _force_on_a(cp)
                normal += cp[9]
            normals.append(normal)
            forces.append(rot.T @ f_world)
        return JawReading((normals[0], normals[1]), np.asarray(forces))

    def touching(self, body: int) -> bool:
        """Whether any arm link touches ``body`` after the last step."""
        return bool(self.world.client.getContactPoints(bodyA=self.body, bodyB=body))

    def contacts_with_blocks(self, *, exclude: Iterable[str] = ()) -> dict[str, float]:
        """Normal force of every block the arm touches (other than ``exclude``), by name."""
        skip = set(exclude)
        out: dict[str, float] = {}
        for cp in self.world.client.getContactPoints(bodyA=self.body):
            name = self.world.name_of(cp[2])
            if name is None or name in skip or name not in self.world.block_ids:
                continue
            out[name] = out.get(name, 0.0) + float(cp[9])
        return out

    def record(self, *, held_body: int | None = None) -> None:
        """Append the current readings to :attr:`log` at the world's time."""
        w = self.wrist()
        tcp, _ = self.tcp_pose()
        jaw = self.jaw_reading(held_body).normal_N if held_body is not None else (0.0, 0.0)
        log = self.log
        log.times_s.append(self.world.time_s)
        log.joints_rad.append(self.joint_positions())
        log.tcp_m.append(tcp)
        log.wrist_force_N.append(w.force_N)
        log.wrist_torque_Nm.append(w.torque_Nm)
        log.jaw_normal_N.append(jaw)
        log.opening_m.append(self.opening_m())

    def mark(self, text: str) -> None:
        """Put a named event into the log at the world's time."""
        self.log.events.append((self.world.time_s, text))


def _force_on_a(cp: tuple) -> np.ndarray:
    """The contact force on body A of a ``getContactPoints`` row, world frame.

    The normal (``cp[7]``) points from B to A; the lateral friction forces as pybullet reports
    them (``cp[10]`` along ``cp[11]``, ``cp[12]`` along ``cp[13]``) act on B, so they enter with
    a minus sign (checked: a block held still in the jaws then weighs on the hand with exactly
    its weight, 0.1337 N for 13.6 g, where the other sign gives -0.1337 N).
    """
    return cp[9] * np.asarray(cp[7]) - cp[10] * np.asarray(cp[11]) - cp[12] * np.asarray(cp[13])


def _heading(q) -> float:
    """The heading (about world z) of a frame's x axis, from its quaternion."""
    rot = pybullet.getMatrixFromQuaternion(q)
    return math.atan2(rot[3], rot[0])


def _table_top_z(world) -> float:
    c = world.client
    table = world.scene_ids["table"]
    pos, _ = c.getBasePositionAndOrientation(table)
    return float(pos[2] + c.getCollisionShapeData(table, -1)[0][3][2] / 2.0)
