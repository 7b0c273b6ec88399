"""Closed-form kinematics of the 5-DOF arm: FK(IK(p)) over the workspace, the reach limits,
clear errors for unreachable targets, and agreement with the arm's URDF in pybullet."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jenga_play import kinematics
from jenga_play.kinematics import UnreachableError, forward, inverse
from jenga_vision.errors import JengaError
from jenga_vision.tower import TowerSpec
from render.arm import ARM_JOINTS, Arm, ArmConfig
from render.turntable import Turntable
from render.world import JengaWorld

CFG = ArmConfig()
SPEC = TowerSpec()


def _workspace_grid() -> np.ndarray:
    """Every point the skills use: from the lowest block to above the top of 18 levels, from
    the pushed-through centre (2 mm past the tower's axis) out to 9 cm in front of the face,
    across the tower's width."""
    xs = np.linspace(-0.04, 0.04, 5)
    ys = np.linspace(-0.13, 0.002, 9)
    zs = np.linspace(0.0075, SPEC.nominal_height_m + 0.05, 12)
    return np.array([[x, y, z] for x in xs for y in ys for z in zs])


def test_forward_of_inverse_is_within_half_a_millimetre_over_the_workspace():
    grid = _workspace_grid()
    errors = []
    for p in grid:
        q = inverse(p, CFG)
        pos, rot = forward(q, CFG)
        errors.append(np.linalg.norm(pos - p))
        # The gripper is level and faces along the heading from the base.
        assert abs(rot[2, 0]) < 1e-9
        assert math.atan2(rot[1, 0], rot[0, 0]) == pytest.approx(kinematics.heading_to(p, CFG))
    assert max(errors) < 5e-4
    assert max(errors) < 1e-9  # closed form: exact to rounding (measured 1e-16 m)


@pytest.mark.parametrize("approach_deg", [-20.0, -0.3, 0.0, 0.3, 15.0])
@pytest.mark.parametrize("roll_deg", [-30.0, 0.0, 0.2, 45.0])
def test_inverse_takes_an_approach_angle_and_a_roll(approach_deg, roll_deg):
    p = np.array([0.01, -0.05, 0.12])
    a, r = math.radians(approach_deg), math.radians(roll_deg)
    q = inverse(p, CFG, approach_rad=a, roll_rad=r)
    pos, rot = forward(q, CFG)
    assert np.linalg.norm(pos - p) < 1e-9
    expected = kinematics.tcp_rotation(kinematics.heading_to(p, CFG), a, r)
    assert np.allclose(rot, expected, atol=1e-9)


def test_every_level_of_an_18_level_tower_and_the_top_is_reachable_at_the_face():
    for level in range(SPEC.levels + 1):
        z = (level + 0.5) * SPEC.block_height_m
        for x in (-SPEC.slot_pitch_m, 0.0, SPEC.slot_pitch_m):
            # Gripping a block end 7.5 mm inside the front face, and 8 cm out.
            for y in (SPEC.front_face_y_m + 0.0075, SPEC.front_face_y_m - 0.08):
                assert kinematics.reachable([x, y, z], CFG), (level, x, y)


@pytest.mark.parametrize(
    ("target", "message"),
    [
        ([0.0, 0.4, 0.2], "from the shoulder"),  # far beyond the tower: too far
        (
            [0.0, -0.35, CFG.shoulder_height_m],
            "shoulder",
        ),  # at the shoulder: the wrist would be behind it
        ([0.0, -0.37, 0.1], "yaw axis"),  # on the base's axis
        ([0.0, 0.05, 0.5], "from the shoulder"),  # far above
        ([0.0, -0.16, CFG.shoulder_height_m], "elbow"),  # folded beyond the elbow's limit
        ([0.0, -0.25, -0.3], "from the shoulder"),  # below the table
        ([float("nan"), 0.0, 0.1], "not a target"),
    ],
)
def test_unreachable_targets_raise_a_clear_error(target, message):
    with pytest.raises(UnreachableError, match=message):
        inverse(target, CFG)
    assert not kinematics.reachable(target, CFG)


def test_a_joint_limit_error_names_the_joint_and_the_excess():
    with pytest.raises(UnreachableError, match=r"elbow = -?\d+\.\d deg, \d+\.\d deg beyond"):
        inverse([0.0, -0.16, CFG.shoulder_height_m], CFG)


def test_unreachable_error_is_a_jenga_error():
    assert issubclass(UnreachableError, JengaError)


def test_joint_path_follows_the_straight_line_and_checks_every_point():
    a, b = np.array([0.0, -0.1, 0.05]), np.array([0.02, -0.04, 0.2])
    path = kinematics.joint_path(a, b, CFG, steps=50)
    assert path.shape == (51, len(ARM_JOINTS))
    for i, q in enumerate(path):
        pos, _ = forward(q, CFG)
        assert np.linalg.norm(pos - (a + (b - a) * i / 50)) < 1e-9
    with pytest.raises(UnreachableError):
        kinematics.joint_path(a, [0.0, 0.4, 0.2], CFG, steps=10)


def test_forward_kinematics_matches_the_urdf_in_pybullet():
    """The closed form and the generated URDF describe the same arm (to 1e-6 m)."""
    rng = np.random.default_rng(3)
    world = JengaWorld(TowerSpec(levels=2), seed=0, visual=False)
    try:
        table = Turntable(world)
        arm = Arm(world, CFG, floor_z_m=table.floor_z_m)
        lo, hi = np.asarray(CFG.lower_rad), np.asarray(CFG.upper_rad)
        for _ in range(20):
            q = rng.uniform(lo * 0.8, hi * 0.8)
            arm.reset_joints(q)
            pos_pb, rot_pb = arm.tcp_pose()
            pos, rot = forward(q, CFG)
            assert np.linalg.norm(pos - pos_pb) < 1e-6
            assert np.abs(rot - rot_pb).max() < 1e-6
    finally:
        world.close()
