"""The 5-DOF arm in the world's physics: its URDF (true masses and inertias, limits), servo
speed and torque limits, the wrist F/T sensor and the jaw sensors, the grip, rendering as an
occluder, and the log.

Small towers, short simulated times. Thresholds sit next to what was measured (pybullet 3.2.7).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from jenga_play import kinematics
from jenga_vision.errors import JengaError
from jenga_vision.tower import TowerSpec
from render.arm import ARM_JOINTS, Arm, ArmConfig, arm_urdf
from render.physics_client import pybullet
from render.turntable import Turntable
from render.world import JengaWorld

CFG = ArmConfig()
TICK = 1.0 / 240.0


@pytest.fixture
def rig():
    """A 2-level tower on the turntable with the arm beside it."""
    world = JengaWorld(TowerSpec(levels=2), seed=0, visual=False)
    table = Turntable(world)
    home = kinematics.inverse([0.0, -0.12, 0.2], CFG)
    arm = Arm(world, CFG, floor_z_m=table.floor_z_m, home_rad=home)
    world.step(0.2)
    yield world, arm
    world.close()


def _move(world, arm, p0, p1, speed, monitor=None):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(1, math.ceil(np.linalg.norm(p1 - p0) / speed / TICK))
    prev = kinematics.inverse(p0, CFG)
    for i in range(1, n + 1):
        q = kinematics.inverse(p0 + (p1 - p0) * i / n, CFG)
        arm.command(q, (q - prev) / TICK)
        prev = q
        world.step(TICK)
        if monitor is not None:
            monitor()
    arm.command(prev)  # hold the end, without the feed-forward speed


# ----------------------------------------------------------------------------- the URDF
def test_urdf_has_the_true_box_inertia_of_every_link_and_the_config_limits():
    root = ET.fromstring(arm_urdf(CFG, floor_z_m=-0.05))
    for link in root.iter("link"):
        inertial = link.find("inertial")
        mass = float(inertial.find("mass").get("value"))
        box = link.find("visual/geometry/box")
        if box is None or mass == 0:
            continue
        a, b, c = (float(v) for v in box.get("size").split())
        inertia = inertial.find("inertia")
        assert float(inertia.get("ixx")) == pytest.approx(mass * (b * b + c * c) / 12, rel=1e-6)
        assert float(inertia.get("iyy")) == pytest.approx(mass * (a * a + c * c) / 12, rel=1e-6)
        assert float(inertia.get("izz")) == pytest.approx(mass * (a * a + b * b) / 12, rel=1e-6)
    joints = {j.get("name"): j for j in root.iter("joint")}
    for i, name in enumerate(ARM_JOINTS):
        limit = joints[name].find("limit")
        assert float(limit.get("lower")) == pytest.approx(CFG.lower_rad[i])
        assert float(limit.get("upper")) == pytest.approx(CFG.upper_rad[i])
        assert float(limit.get("effort")) == pytest.approx(CFG.max_torque_Nm[i])
        assert float(limit.get("velocity")) == pytest.approx(CFG.max_speed_radps[i])


def test_pybullet_loads_the_true_masses_and_inertias(rig):
    world, arm = rig
    c = world.client
    # Link i is joint i's child: the shoulder joint's child is the upper arm.
    info = c.getDynamicsInfo(arm.body, arm.joint_index["shoulder"])
    assert info[0] == pytest.approx(CFG.upper_arm_mass_kg)
    expected = CFG.upper_arm_mass_kg * (0.035**2 + 0.035**2) / 12
    assert info[2][0] == pytest.approx(expected, rel=1e-6)
    palm = c.getDynamicsInfo(arm.body, arm.palm_link)
    assert palm[0] == pytest.approx(CFG.palm_mass_kg)
    assert arm.hand_mass_kg == pytest.approx(
        CFG.palm_mass_kg + 2 * CFG.finger_mass_kg + 0.01, rel=1e-6
    )


@pytest.mark.parametrize(
    "bad",
    [
        {"upper_arm_m": 0.0},
        {"lower_rad": (0.0, 0.0, 0.0, 0.0)},
        {"lower_rad": (2.0, -0.6, -2.6, -2.4, -2.6)},
        {"max_torque_Nm": (6.0, 8.0, 4.0, 2.0, 0.0)},
        {"grip_length_m": 0.05},
        {"grip_force_N": 30.0},
        {"max_opening_m": 0.2},
        {"pad_protrusion_m": 0.003},
        {"pad_radius_m": 0.005},
    ],
)
def test_bad_configs_are_refused(bad):
    with pytest.raises(JengaError):
        ArmConfig(**bad)


def test_the_shoulder_must_stand_above_the_floor():
    with pytest.raises(JengaError, match="above the floor"):
        arm_urdf(CFG, floor_z_m=CFG.shoulder_height_m - 0.03)


def test_the_arm_is_an_occluder_and_contacts_name_it(rig):
    world, arm = rig
    assert world.occluder_ids["arm"] == arm.body
    assert world.name_of(arm.body) == "arm"
    with pytest.raises(JengaError, match="already exists"):
        world.add_body("arm", arm.body)


# ----------------------------------------------------------------------------- servos
def test_servos_respect_their_speed_limits(rig):
    world, arm = rig
    q0 = arm.joint_positions()
    target = q0 + np.array([0.6, -0.3, 0.3, 0.4, 1.0])
    arm.command(target)
    peak = np.zeros(5)
    for _ in range(120):
        world.step(TICK)
        peak = np.maximum(peak, np.abs(arm.joint_velocities()))
    assert np.all(peak <= np.asarray(CFG.max_speed_radps) * 1.05)
    assert peak[0] > 0.9 * CFG.max_speed_radps[0]  # the yaw ran at its limit on the way
    world.step(1.0)
    assert np.abs(arm.joint_positions() - target).max() < 1e-3


def test_servos_respect_their_torque_limits(rig):
    world, arm = rig
    weak = ArmConfig(max_torque_Nm=(6.0, 0.2, 4.0, 2.0, 1.5))
    arm.config = weak  # the shoulder can no longer hold the arm up
    arm.command(arm.joint_positions())
    world.step(0.5)
    assert abs(arm.joint_torques()[1]) <= 0.2 + 1e-6
    assert abs(arm.joint_positions()[1] - arm.targets_rad[1]) > 0.05  # it sagged


def test_commands_outside_the_joint_limits_are_refused(rig):
    _, arm = rig
    q = arm.joint_positions()
    q[2] = CFG.upper_rad[2] + 0.1
    with pytest.raises(JengaError, match="elbow"):
        arm.command(q)
    with pytest.raises(JengaError, match="5 finite"):
        arm.command([0.0, 0.0, 0.0])
    with pytest.raises(JengaError):
        arm.open_gripper(0.2)
    with pytest.raises(JengaError):
        arm.close_gripper(50.0)


def test_tracking_a_straight_line_keeps_the_tcp_within_half_a_millimetre(rig):
    world, arm = rig
    p0, p1 = np.array([0.0, -0.12, 0.2]), np.array([0.02, -0.06, 0.1])
    worst = [0.0]
    k = [0]
    n = math.ceil(np.linalg.norm(p1 - p0) / 0.05 / TICK)

    def check():
        k[0] += 1
        ideal = p0 + (p1 - p0) * min(k[0], n) / n
        worst[0] = max(worst[0], float(np.linalg.norm(arm.tcp_pose()[0] - ideal)))

    _move(world, arm, p0, p1, 0.05, check)
    assert worst[0] < 5e-4  # measured 0.35 mm, starting at 5 cm/s from rest without a ramp
    world.step(0.3)
    assert np.linalg.norm(arm.tcp_pose()[0] - p1) < 2e-5


# ----------------------------------------------------------------------------- sensors
def test_wrist_sensor_reads_nothing_in_free_motion(rig):
    """pybullet's own joint F/T sensor reads 21 N s/m times the hand's speed on this arm;
    the sprung sensor reads (almost) nothing at 3 cm/s in any direction."""
    world, arm = rig
    arm.tare_wrist()
    p = np.array([0.0, -0.12, 0.2])
    for step in ([0, 0.03, 0], [0, 0, -0.03], [0.03, 0, 0]):
        forces: list[np.ndarray] = []

        def sample(out=forces):
            out.append(arm.wrist().force_N)

        _move(world, arm, p, p + np.array(step), 0.03, sample)
        p = p + np.array(step)
        assert np.median(np.abs(forces), axis=0).max() < 0.005  # measured 1e-4 N


def test_wrist_sensor_weighs_the_hand_before_taring(rig):
    world, arm = rig
    raw = arm.wrist_raw()
    # Level hand: the z spring carries what is beyond it (palm, fingers, two 2 g sensor links).
    beyond = CFG.palm_mass_kg + 2 * CFG.finger_mass_kg + 0.006
    assert raw[2] == pytest.approx(beyond * world.physics.gravity_mps2, rel=0.005)
    arm.tare_wrist()
    world.step(0.1)
    assert np.abs(arm.wrist().force_N).max() < 1e-3


def test_gripping_a_block_on_the_table_jaws_squeeze_and_the_wrist_reads_its_friction():
    """A block slid along the table: the wrist reads mu_ground * (its weight on the table)."""
    world = JengaWorld(TowerSpec(levels=1), seed=0, visual=False, occupancy=[[0, 1, 0]])
    try:
        table = Turntable(world)
        name = "L0S1"
        pos, _ = world.block_pose(name)
        dims = world.placements[name].dims
        end = pos + np.array([0.0, -dims.length_m / 2, 0.0])
        grasp = end + np.array([0.0, CFG.grip_length_m / 2, 0.0])
        start = grasp + np.array([0.0, -0.04, 0.0])
        arm = Arm(world, CFG, floor_z_m=table.floor_z_m, home_rad=kinematics.inverse(start, CFG))
        # The block lies right in front of the arm's base: no turn needed.
        assert abs(kinematics.heading_to(grasp, CFG) - math.pi / 2) < 1e-9
        arm.open_gripper(dims.width_m + 0.01)
        world.step(0.5)
        arm.tare_wrist()
        arm.set_finger_collisions(False, except_bodies=[world.block_ids[name]])
        _move(world, arm, start, grasp, 0.02)
        arm.close_gripper()
        world.step(0.5)
        jaw = arm.jaw_reading(world.block_ids[name])
        assert jaw.normal_N[0] == pytest.approx(jaw.normal_N[1], rel=0.05)
        assert jaw.squeeze_N > 0.7 * CFG.grip_force_N
        pulls, loads = [], []
        body = world.block_ids[name]

        def sample():
            pulls.append(-arm.wrist().force_N @ np.array([0.0, -1.0, 0.0]))
            loads.append(
                sum(
                    cp[9] * abs(cp[7][2])
                    for cp in world.client.getContactPoints(bodyA=body)
                    if cp[2] != arm.body
                )
            )

        _move(world, arm, grasp, grasp + np.array([0.0, -0.02, 0.0]), 0.02, sample)
        half = len(pulls) // 2
        expected = world.physics.mu_ground * np.median(loads[half:])
        assert np.median(pulls[half:]) == pytest.approx(expected, rel=0.1, abs=0.003)
    finally:
        world.close()


def test_the_fingers_are_geared_so_a_held_block_stays_centred(rig):
    world, arm = rig
    arm.close_gripper(opening_m=0.02)
    world.step(1.0)
    q = [world.client.getJointState(arm.body, j)[0] for j in arm.finger_joints]
    assert q[0] == pytest.approx(q[1], abs=2e-5)
    assert arm.opening_m() == pytest.approx(0.02, abs=2e-4)


def test_each_jaw_grips_through_one_rounded_pad_at_the_tcp():
    root = ET.fromstring(arm_urdf(CFG))
    for name, side in (("finger_left", 1), ("finger_right", -1)):
        link = next(link for link in root.iter("link") if link.get("name") == name)
        spheres = [c for c in link.iter("collision") if c.find("geometry/sphere") is not None]
        assert len(spheres) == 1
        x, y, z = (float(v) for v in spheres[0].find("origin").get("xyz").split())
        radius = float(spheres[0].find("geometry/sphere").get("radius"))
        assert x == pytest.approx(CFG.finger_length_m - CFG.grip_length_m / 2)
        # Its surface stands pad_protrusion_m out of the finger's inner face (y = 0).
        assert y - side * radius == pytest.approx(-side * CFG.pad_protrusion_m)
        assert z == 0.0


def _block_in_the_jaws():
    """An arm whose open jaws straddle the end of a block lying on the table."""
    world = JengaWorld(TowerSpec(levels=1), seed=0, visual=False, occupancy=[[0, 1, 0]])
    table = Turntable(world)
    name = "L0S1"
    pos, _ = world.block_pose(name)
    dims = world.placements[name].dims
    grasp = pos + np.array([0.0, -dims.length_m / 2 + CFG.grip_length_m / 2, 0.0])
    arm = Arm(world, CFG, floor_z_m=table.floor_z_m, home_rad=kinematics.inverse(grasp, CFG))
    body = world.block_ids[name]
    arm.set_finger_collisions(False, except_bodies=[body])
    arm.open_gripper(dims.width_m + 0.01)
    world.step(0.3)
    arm.close_gripper(0.5, opening_m=dims.width_m - 0.002, speed_mps=0.002)
    world.step(1.0)
    return world, arm, body


def test_the_squeeze_is_the_commanded_force_on_both_jaws_and_keeps_them_centred():
    """The finger motors' force limit, stalled on a block, left the jaws 4.3 and 4.75 N and
    the pair 0.06 mm off the palm's centre; the applied squeeze is exact and centred."""
    world, arm, body = _block_in_the_jaws()
    try:
        arm.squeeze(CFG.grip_force_N)
        assert arm.squeezing
        world.step(0.5)
        jaw = arm.jaw_reading(body)
        assert jaw.normal_N[0] == pytest.approx(CFG.grip_force_N, rel=0.01)
        assert jaw.normal_N[1] == pytest.approx(CFG.grip_force_N, rel=0.01)
        q = [world.client.getJointState(arm.body, j)[0] for j in arm.finger_joints]
        assert q[0] == pytest.approx(q[1], abs=2e-5)  # measured 4 um
        # Any other finger command ends it.
        arm.open_gripper()
        assert not arm.squeezing
    finally:
        world.close()


def _angle_deg(q0, q1) -> float:
    return math.degrees(2 * math.acos(min(1.0, abs(float(np.dot(q0, q1))))))


def test_a_held_block_keeps_its_orientation_until_the_jaws_open():
    """A twist about the line between the pads, which two points alone do not resist, tips a
    block gripped by its end; held, it turns only within each step (the hold resets it)."""
    world, arm, body = _block_in_the_jaws()
    c = world.client

    def twist() -> float:
        _, q0 = c.getBasePositionAndOrientation(body)
        for _ in range(240):
            c.applyExternalTorque(body, -1, [0.01, 0.0, 0.0], pybullet.WORLD_FRAME)
            world.step(1.0 / 480.0)
        return _angle_deg(q0, c.getBasePositionAndOrientation(body)[1])

    try:
        arm.hold(body, keep_tilt=True)
        assert arm.held_body == body
        arm.squeeze()
        held = twist()
        arm.open_gripper()
        assert arm.held_body is None
        world.step(0.3)
        arm.close_gripper(0.5, opening_m=0.02, speed_mps=0.002)
        world.step(0.5)
        arm.squeeze()
        free = twist()
        assert held < 0.5  # measured 0.21 deg, all of it within the last step
        assert free > 5.0  # measured 15.6 deg
    finally:
        world.close()


def test_finger_collisions_can_be_turned_off_except_for_one_block(rig):
    """Jaws straddling a side block's end overlap its neighbour: with the fingers' collisions
    off (all but the gripped block) that overlap makes no contact."""
    world, arm = rig
    c = world.client
    pos, _ = world.block_pose("L0S2")
    end = pos + np.array([0.0, -world.placements["L0S2"].dims.length_m / 2, 0.0])
    grasp = end + np.array([0.0, CFG.grip_length_m / 2, 0.0])
    arm.reset_joints(kinematics.inverse(grasp, CFG), opening_m=0.025)
    keep, other = world.block_ids["L0S2"], world.block_ids["L0S1"]

    def touching(body):
        c.performCollisionDetection()
        return any(
            cp[3] in arm.finger_links for cp in c.getContactPoints(bodyA=arm.body, bodyB=body)
        )

    assert touching(other)  # the inner jaw overlaps the centre block
    arm.set_finger_collisions(False, except_bodies=[keep])
    assert not touching(other)
    arm.set_finger_collisions(True)
    assert touching(other)


def test_the_log_records_readings_and_events(rig):
    world, arm = rig
    for _ in range(5):
        world.step(TICK)
        arm.record()
    arm.mark("hello")
    data = arm.log.as_arrays()
    assert data["times_s"].shape == (5,)
    assert data["joints_rad"].shape == (5, 5)
    assert data["wrist_force_N"].shape == (5, 3)
    assert arm.log.events[-1][1] == "hello"
    arm.log.clear()
    assert arm.log.as_arrays()["times_s"].size == 0


# ----------------------------------------------------------------------------- rendering
def test_rendered_frames_label_the_arm_as_an_occluder():
    from render.appearance import draw_look
    from render.camera import front_camera_config, make_camera
    from render.frames import LABEL_OCCLUDER, apply_look, render_frame

    world = JengaWorld(TowerSpec(levels=4), seed=0)
    try:
        table = Turntable(world)
        # The hand in front of the tower's face, where the front camera sees it.
        arm = Arm(
            world,
            CFG,
            floor_z_m=table.floor_z_m,
            home_rad=kinematics.inverse([0.0, -0.08, 0.04], CFG),
        )
        world.settle(0.2)
        before = world.client.getBasePositionAndOrientation(arm.body)[0]
        look = draw_look(np.random.default_rng(0), len(world.block_ids))
        apply_look(world, look)
        camera = make_camera(front_camera_config(world.spec, width_px=160, height_px=120))
        frame = render_frame(world, camera, look, rng=np.random.default_rng(0))
        assert (frame.labels == LABEL_OCCLUDER).sum() > 100
        # The arm is back where it was after the unoccluded label pass.
        assert world.client.getBasePositionAndOrientation(arm.body)[0] == before
    finally:
        world.close()
