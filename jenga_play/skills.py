"""The robot's skills: extract a side block, extract a centre block, place a block on top.

A :class:`Robot` is a world (:class:`render.world.JengaWorld`) with the arm
(:class:`render.arm.Arm`) beside the tower and the turntable (:class:`render.turntable.Turntable`)
under it. The skills drive the arm along straight lines, solved in closed form at every control
tick (:mod:`jenga_play.kinematics`), in the world's physics. The gripper holds blocks by real
physics: the jaws squeeze the block's end with a set force and friction carries it; only the
block's orientation is held to the hand's while it is gripped (the firm-grasp idealization of
:meth:`render.arm.Arm.hold`, which the world's own pull makes too). The pull force is what the
wrist F/T sensor reads.

How each skill works
--------------------
**Side block** (:func:`extract_side`): the turntable turns the tower a few degrees, until the
block's long axis points at the arm's base yaw axis, so that the 5-DOF arm (whose gripper heading
is the direction from its base to the target) can pull straight along the axis. The open jaws go
in round the block's end and close on it, and the arm pulls it out along its axis at
``pull_speed_mps``, lifts it and takes it away (parked, as Wang et al. dropped theirs to the
side). One idealization: a side block's inner face is 0.1 mm from the centre block, so while it
is gripped in the tower the fingers pass through every block but the gripped one (blades thin
enough for the gap, :meth:`render.arm.Arm.set_finger_collisions`); the palm and the rest of the
arm collide with everything. The along-axis pull is the one the issue names; Wang et al. coupled
a lateral move with a yaw instead, and Kimura et al.'s direction B for side blocks reads as
sideways (see :mod:`jenga_play.margins`); neither is implemented here.

**Centre block** (:func:`extract_centre`, Kimura et al. Figs. 13-14): the closed fingertips
(the nail) push the block's end until it protrudes ``push_depth_m`` from the far face, the hand
backs out, the turntable turns the tower half a turn, and the jaws grip the protruding end (all
collisions on: the protrusion's sides are free) and pull it out.

**Place on top** (:func:`place_on_top`): a block taken out earlier is handed to the gripper away
from the tower (the hand-over Kimura et al.'s operator did), the turntable turns so that the
target slot's axis points at the arm, and the block is carried over the top, lowered straight
down into its slot, flush with the face, until the wrist feels its weight come off, and
released. The jaws are then beside its end, 2.5 mm above the level below; for a side slot the
inner jaw is in the gap to the centre block (the same thin-blade idealization). The centre slot
of a new level goes first, then the sides (Kimura et al.'s protocol); a side block is put
``place_side_gap_m`` farther out than the nominal slot.

The arm's own log (:attr:`render.arm.Arm.log`) gets the phases as events and, every
``sample_every`` ticks, the joints, the TCP, the wrist and the jaws.

Every skill stops on :meth:`Robot.request_stop`, on a force above ``max_force_N`` or when
``should_abort`` says so; it then opens the jaws and backs out along the approach axis. It returns
a :class:`SkillResult`: done, aborted or failed with the reason, the force profile, the wrist and
jaw readings, the block's final pose, and how far every other block moved in the tower frame.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from jenga_play import kinematics
from jenga_vision.errors import JengaError
from jenga_vision.tower import DispersionConfig, TowerSpec, parse_block_name
from render.arm import Arm, ArmConfig
from render.physics_client import pybullet
from render.turntable import Turntable, TurntableConfig, rotate_z
from render.world import JengaWorld, PhysicsConfig

__all__ = [
    "GripBlockedError",
    "Robot",
    "SkillConfig",
    "SkillError",
    "SkillResult",
    "block_axis_3d",
    "check_place_reach",
    "choose_exit_end",
    "extract",
    "extract_centre",
    "extract_side",
    "next_place_slot",
    "place_on_top",
]

# Share of the hand's measured offset from a held line added to the targets each tick
# (Robot.move_line's hold_line): an integral outer loop, well inside the servos' bandwidth.
_LINE_GAIN = 0.2
# The most that correction may move the targets off the line (m): it saturates in about
# half of a loose pull, and a centre block held against its mates must not be pushed harder.
_LINE_MAX_M = 150e-6
# Share of a servo's speed limit a line may ask of it: the servo needs the rest to close its
# position error while it follows.
_SERVO_SPEED_SHARE = 0.9
_STATUS = {"extracted": "done", "placed": "done", "aborted": "aborted", "failed": "failed"}

AbortCheck = Callable[[float, float, "Robot"], bool]


class SkillError(JengaError):
    """A skill was asked for something it cannot do (a missing block, a wrong slot kind)."""


class GripBlockedError(SkillError):
    """A block the jaws cannot reach: a block of its level sticks out beside the end to grip."""


@dataclass(frozen=True)
class SkillConfig:
    """Speeds, distances and limits of the skills (SI units).

    Parameters
    ----------
    tick_s : float
        Control period: servo targets and sensor samples every tick.
    free_speed_mps, free_accel_mps2 : float
        Straight-line moves clear of the tower with empty jaws.
    carry_speed_mps, carry_accel_mps2 : float
        Free moves with a block in the jaws and the carry to the top (the free moves' pace
        before they went to 0.3 m/s: carried at 0.15 m/s and 1.2 m/s^2, blocks landed
        2.4-10 mm off their slots in 4 of 44 placements, against 1 of 26).
    near_speed_mps : float
        The last centimetres in to a block, and out again with a block in the jaws.
    grasp_speed_mps : float
        The jaws' last move in, from the pre-grasp point to around the block's end (open
        ``jaw_clearance_m`` wider than the block, touching nothing). Unlike the moves before
        it, the tower is not frozen (the jaws come within 2 mm of it): at the near speed this
        is 0.72 s of physics in every attempt. The default is the near speed: at 6 cm/s the
        loose block of ``test_the_pull_force_is_mu_times_the_normal_load`` started its pull
        at 1.30 x its mu N (1.18 x at 3 cm/s), the hand still settling from the faster stop
        when the jaws closed, and a start that reads high is what the force judgment stops.
    back_off_speed_mps, back_off_accel_mps2 : float
        Out again with open, empty jaws (or the nail) after a stopped pull or push, after a
        push and after a placement, straight back along the approach (the jaws are
        ``jaw_clearance_m`` wider than the block). At the near speed this took about 1.5 s
        of each aborted attempt's 6.5-8.5.
    pull_speed_mps : float
        Pull speed (physics-notes.md measured pulls at 3 cm/s).
    pull_fast_after_m, pull_fast_speed_mps, pull_fast_accel_mps2 : float
        Once the block has come ``pull_fast_after_m`` out at ``pull_speed_mps``, the rest of
        the pull speeds up to ``pull_fast_speed_mps`` at ``pull_fast_accel_mps2`` and brakes
        at it. In 19 games (``combined``, ``kimura2010``,
        ``random``) all 660 force aborts came within 27 mm of the block's start (99 % within
        12 mm) and 27 of 29 motion aborts within 34 mm (the other two: blocks that fell
        out), so 6 cm/s after 35 mm cut a side extraction's simulated time from 10.5 to
        8.9 s with the same outcomes, forces within 0.03 N and the other blocks' largest
        displacement within 0.15 mm (seed 0: L3S2, L3S0, L8S2, L8S0, L10S1, L13S1). In
        12 ``combined`` games at 6 cm/s, though, the overhead watch stopped four pulls in
        the fast part (at 37-54 mm out, by the simulator's truth with no block moved past
        0.4 mm; none of stop 24's games stopped one between 34 mm and a fall), which left
        the block hanging, and twice the next pull over it felled the tower; the pull kept
        one pace until the watch read the top's ends (stop 26 mended those false alarms).
        On seed 1's fresh tower at 6 cm/s: L5S2, L9S2, L15S0 0.9 s less simulated time,
        centres L1S1, L3S1 0.55 s less, peak forces within 0.003 N, the others' largest
        displacement the same to 1 um, the watches' readings within 0.04 mm.
    pull_accel_mps2 : float
        Acceleration to and from the pull speed (and the centre push's). While the hand
        accelerates, the wrist reads more than the tower's friction on the block (its
        inertia, and what the hand's inertia compensation leaves): at 0.1 m/s^2 the loosest
        block of the survey (L12S2 of an 18-level tower, 0.028 N) read +32 %, at 0.05 m/s^2
        +26 %. Before the pull held its line, slower starts read higher (a block creeping on
        its level-mate: +48 %).
    push_speed_mps : float
        Nail push speed (centre blocks).
    standoff_m : float
        Fingertips' distance from the block end where the approach slows down.
    pre_grasp_m : float
        Fingertips' distance from the block end where the wrist is tared and the last move in
        starts.
    keepout_radius_m : float
        During free moves the fingertips stay this far from the tower's axis unless the hand is
        above the tower's top (the tower's corners are 53 mm out, a pushed block 20 mm more).
    jaw_clearance_m : float
        How much wider than the block the jaws open before going in.
    pull_extra_m : float
        How far past the face the block's far end is pulled.
    lift_m : float
        How far the extracted block is lifted before it is taken away.
    push_depth_m : float
        How far a centre block is pushed through (it then protrudes this much). It stands
        free, ungripped, until the jaws take its far end, so it must still rest on both of
        its supports: over a level whose centre is gone it lies on the two side blocks'
        25 mm wide tops, and pushed 25 mm or more it leaves one of them and the level above
        levers it down (measured: a 30 mm push of L2S1 over L1S0 and L1S2 of an 18-level
        tower tilted it onto its neighbours, the pull jammed at 0.5 N and the block moved
        5 mm on the next turn of the table, a fall). 20 mm leaves the jaws' 15 mm and 5 mm
        of overlap.
    place_side_gap_m : float
        Extra lateral clearance a side block is placed with (the tower's own is 0.1 mm).
    lower_slow_m : float
        Height over its slot from which a carried block is lowered at the touch-down speed
        (half the push speed) until the wrist feels it rest; above it, at the near speed.
    grip_timeout_s : float
        How long the jaws may take to open, close or reach the grip force.
    hold_s : float
        How long, at most, the tower is watched after the skill: the watch ends once every
        block has been at rest for ``CollapseCriteria.rest_window_s`` (a game judges the
        tower again after it: ``GameConfig.judge_s``).
    pull_solver_iterations : int
        Solver iterations while a block slides (physics-notes.md: 50 let a sliding block drag its
        neighbours millimetres, 100 did not).
    max_force_N : float
        Abort when the pull (or push) force exceeds this (the force-threshold judgment).
    others_fail_m : float
        Another block moving this far (tower frame) during the skill: the tower is falling.
    place_fail_mm : float
        A placed block farther than this from its slot (or turned more than as many degrees)
        fails the placement.
    sample_every : int
        Ticks between samples of the other blocks' displacement.
    place_live_levels : int or None
        While a block goes down onto the top, this many levels under it stay live and the
        ones below them are pinned (:meth:`JengaWorld.pinned`), which spares the solver
        most of a tall tower's contacts. None keeps the whole tower live. A pull keeps the
        whole tower live: pinning only level 1 changed how a centre push dragged the level
        above it (seed 0's L9S1, 9 levels up: L10S0 dragged 2 mm in 0.1 s, not 1.2 mm in
        0.2 s), so the far field of a pull is not idle in this solver.
    """

    tick_s: float = 1.0 / 240.0
    free_speed_mps: float = 0.3
    free_accel_mps2: float = 1.2
    carry_speed_mps: float = 0.075
    carry_accel_mps2: float = 0.6
    near_speed_mps: float = 0.03
    grasp_speed_mps: float = 0.03
    back_off_speed_mps: float = 0.1
    back_off_accel_mps2: float = 0.5
    pull_speed_mps: float = 0.03
    pull_fast_after_m: float = 0.035
    pull_fast_speed_mps: float = 0.06
    pull_fast_accel_mps2: float = 0.2
    pull_accel_mps2: float = 0.05
    push_speed_mps: float = 0.02
    standoff_m: float = 0.03
    pre_grasp_m: float = 0.006
    keepout_radius_m: float = 0.095
    jaw_clearance_m: float = 0.010
    pull_extra_m: float = 0.005
    lift_m: float = 0.004
    push_depth_m: float = 0.020
    place_side_gap_m: float = 0.0003
    lower_slow_m: float = 0.004
    grip_timeout_s: float = 1.0
    hold_s: float = 0.5
    pull_solver_iterations: int = 100
    max_force_N: float = math.inf
    others_fail_m: float = 0.005
    place_fail_mm: float = 2.0
    sample_every: int = 4
    place_live_levels: int | None = 2

    def __post_init__(self) -> None:
        positive = (
            "tick_s",
            "free_speed_mps",
            "free_accel_mps2",
            "carry_speed_mps",
            "carry_accel_mps2",
            "near_speed_mps",
            "grasp_speed_mps",
            "back_off_speed_mps",
            "back_off_accel_mps2",
            "pull_speed_mps",
            "pull_fast_after_m",
            "pull_fast_speed_mps",
            "pull_fast_accel_mps2",
            "pull_accel_mps2",
            "push_speed_mps",
            "push_depth_m",
            "lower_slow_m",
            "keepout_radius_m",
            "grip_timeout_s",
            "others_fail_m",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise JengaError(f"SkillConfig.{name} must be positive, got {value!r}")
        if not self.max_force_N > 0:
            raise JengaError(f"SkillConfig.max_force_N must be positive, got {self.max_force_N!r}")
        if self.pull_fast_speed_mps < self.pull_speed_mps:
            raise JengaError("SkillConfig: pull_fast_speed_mps must be >= pull_speed_mps")
        if self.hold_s < 0 or self.sample_every < 1 or self.pull_solver_iterations < 1:
            raise JengaError("SkillConfig: hold_s >= 0, sample_every >= 1, iterations >= 1")
        live = self.place_live_levels
        if live is not None and not (isinstance(live, int) and live >= 1):
            raise JengaError(f"SkillConfig.place_live_levels must be None or >= 1, got {live!r}")


@dataclass
class SkillResult:
    """What one skill did.

    Attributes
    ----------
    skill : str
        ``"extract_side"``, ``"extract_centre"`` or ``"place"``.
    block : str
        The block's name.
    outcome : str
        ``"extracted"`` / ``"placed"`` (done), ``"aborted"`` or ``"failed"``.
    reason : str
        Why it ended as it did.
    times_s : numpy.ndarray
        Time of every sample (world time, one per control tick).
    force_N : numpy.ndarray
        The wrist F/T sensor's force along the skill's working direction: while pulling, the
        pull on the block (positive out of the tower); while pushing, the push (positive in).
    model_force_N : numpy.ndarray
        ``mu * (N_above + N_below)``: mu times the vertical contact forces on the block from
        the world's contacts at the same instant (the relation the force-threshold judgment
        relies on).
    wrist_force_N : numpy.ndarray, shape (n, 3)
        The F/T sensor's force (world frame).
    jaw_force_N : numpy.ndarray, shape (n, 2)
        The jaws' normal forces on the block (left, right).
    travel_m : numpy.ndarray
        The block's displacement along the working direction since that phase began.
    phases : list of (float, str)
        When each phase began.
    peak_force_N : float
        The largest pull force while the block was in the tower.
    peak_model_force_N : float
        ``mu * (N_above + N_below)`` at that peak, averaged over the wrist sensor's window
        ending there: the sensor reads a mean over its window (``ArmConfig.ft_window``
        physics steps), and the contact forces it is compared with jitter by about 10 %
        from one step to the next.
    block_pose, block_pose_tower : tuple of numpy.ndarray or None
        The block's final position and quaternion in the world and the tower frame (for an
        extraction, just before it was taken away).
    others_max_displacement_m : float
        The largest displacement of any other block (tower frame) during the skill.
    others_displacement_m : dict
        Each other block's displacement at the end.
    collapsed : bool
        Whether the tower fell.
    alignment : dict or None
        For a placement, against the slot's nominal pose: ``lateral_mm``, ``axial_mm``,
        ``height_mm``, ``error_mm`` (horizontal) and ``yaw_deg``.
    duration_s : float
        Simulated time the skill took.
    """

    skill: str
    block: str
    outcome: str
    reason: str
    times_s: np.ndarray = field(repr=False)
    force_N: np.ndarray = field(repr=False)
    model_force_N: np.ndarray = field(repr=False)
    wrist_force_N: np.ndarray = field(repr=False)
    jaw_force_N: np.ndarray = field(repr=False)
    travel_m: np.ndarray = field(repr=False)
    phases: list[tuple[float, str]] = field(default_factory=list, repr=False)
    peak_force_N: float = 0.0
    peak_model_force_N: float = 0.0
    block_pose: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    block_pose_tower: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    others_max_displacement_m: float = 0.0
    others_displacement_m: dict[str, float] = field(default_factory=dict, repr=False)
    collapsed: bool = False
    alignment: dict[str, float] | None = None
    duration_s: float = 0.0

    @property
    def status(self) -> str:
        """``"done"``, ``"aborted"`` or ``"failed"``."""
        return _STATUS[self.outcome]

    def to_dict(self, *, profile: bool = False) -> dict:
        """The ``jenga-play extract`` contract fields (DESIGN.md) and the details.

        ``outcome``, ``reason``, ``peak_force_N`` and ``others_max_displacement_mm`` are the
        contract; with ``profile`` the force profile comes along as lists.
        """
        out: dict = {
            "outcome": self.outcome,
            "reason": self.reason,
            "peak_force_N": round(float(self.peak_force_N), 6),
            "others_max_displacement_mm": round(float(self.others_max_displacement_m) * 1000, 4),
            "skill": self.skill,
            "block": self.block,
            "status": self.status,
            "peak_model_force_N": round(float(self.peak_model_force_N), 6),
            "collapsed": self.collapsed,
            "duration_s": round(float(self.duration_s), 4),
            "phases": [{"t_s": round(t, 4), "phase": p} for t, p in self.phases],
        }
        if self.block_pose_tower is not None:
            pos, orn = self.block_pose_tower
            out["block_pose_tower"] = {
                "position_mm": [round(float(v) * 1000, 4) for v in pos],
                "quaternion_xyzw": [round(float(v), 6) for v in orn],
            }
        if self.alignment is not None:
            out["alignment"] = {k: round(float(v), 4) for k, v in self.alignment.items()}
        if profile:
            out["profile"] = {
                "t_s": [round(float(v), 5) for v in self.times_s],
                "force_N": [round(float(v), 5) for v in self.force_N],
                "model_force_N": [round(float(v), 5) for v in self.model_force_N],
                "travel_mm": [round(float(v) * 1000, 4) for v in self.travel_m],
            }
        return out


class _StopError(Exception):
    """Raised inside a move when the skill must stop (an abort or a failure)."""

    def __init__(self, outcome: str, reason: str) -> None:
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason


class _TouchedError(Exception):
    """A lowered block came to rest on the tower."""


class _LowCarryError(Exception):
    """A carried block sank too near the tower's top (it slips down in the jaws)."""


# ----------------------------------------------------------------------------- the robot
class Robot:
    """A world with the arm and the turntable: what the skills act on.

    Parameters
    ----------
    world : JengaWorld
        The physics, with the tower.
    arm : Arm
        The arm in that world.
    turntable : Turntable
        The turntable under the tower.
    config : SkillConfig
        Skill speeds and limits.
    """

    def __init__(
        self,
        world: JengaWorld,
        arm: Arm,
        turntable: Turntable,
        config: SkillConfig = SkillConfig(),
    ) -> None:
        self.world = world
        self.arm = arm
        self.turntable = turntable
        self.config = config
        self._stop_requested = False
        self.busy = False
        self.held: str | None = None  # the block in the gripper during a placement
        self._target: np.ndarray | None = None  # where the last straight line ended
        self._attitude: tuple[float, float] = (0.0, 0.0)  # its approach and roll angles
        # Called after every control tick with the robot (recordings, progress bars).
        self.observers: list[Callable[[Robot], None]] = []

    @classmethod
    def build(
        cls,
        spec: TowerSpec = TowerSpec(),
        *,
        seed: int | np.random.Generator | None = 0,
        dispersion: DispersionConfig | None = DispersionConfig(),
        occupancy: Sequence[Sequence[int]] | None = None,
        physics: PhysicsConfig = PhysicsConfig(),
        visual: bool = False,
        arm_config: ArmConfig = ArmConfig(),
        turntable_config: TurntableConfig = TurntableConfig(),
        config: SkillConfig = SkillConfig(),
        parked: Sequence[str] = (),
        settle_s: float = 1.0,
    ) -> Robot:
        """Build a world, a turntable under its tower and the arm beside it, and settle.

        ``parked`` blocks are taken out before settling (spares to place on top later).
        """
        world = JengaWorld(
            spec,
            seed=seed,
            dispersion=dispersion,
            occupancy=occupancy,
            physics=physics,
            visual=visual,
        )
        try:
            table = Turntable(world, turntable_config)
            home = kinematics.inverse(home_position(arm_config, spec), arm_config)
            arm = Arm(world, arm_config, floor_z_m=table.floor_z_m, home_rad=home)
            for name in parked:
                world.remove_block(name)
            world.settle(settle_s)
        except BaseException:
            world.close()
            raise
        return cls(world, arm, table, config)

    def close(self) -> None:
        """Close the world."""
        self.world.close()

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ commands
    def request_stop(self) -> None:
        """Ask the running skill to stop and back off (safe to call from another thread)."""
        self._stop_requested = True

    @property
    def stop_requested(self) -> bool:
        """Whether a stop has been asked for and not yet acted on."""
        return self._stop_requested

    def home(self) -> None:
        """Move the arm to its home pose, in front of the tower, clear of it."""
        self.move_clear(home_position(self.arm.config, self.world.spec))

    def tcp(self) -> np.ndarray:
        """Where the TCP is commanded to be (where the last move ended), world frame."""
        return self._target.copy() if self._target is not None else self.arm.tcp_pose()[0]

    # ------------------------------------------------------------------ the tower frame
    def block_pose_tower(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """A block's position and quaternion in the tower (turntable) frame."""
        pos, orn = self.world.block_pose(name)
        return _to_tower(self.turntable.angle_rad(), pos, orn)

    def tower_positions(self, names=None) -> dict[str, np.ndarray]:
        """Positions of present blocks (or of ``names``) in the tower frame."""
        names = self.world.present if names is None else names
        rot = rotate_z(-self.turntable.angle_rad())
        return {n: rot @ self.world.block_pose(n)[0] for n in names}

    def tower_top_z(self) -> float:
        """The height of the highest block top, not counting a block in the gripper."""
        w = self.world
        return max(
            (
                w.block_pose(n)[0][2] + w.placements[n].dims.height_m / 2.0
                for n in w.present
                if n != self.held
            ),
            default=0.0,
        )

    # ------------------------------------------------------------------ moving
    def _tick(self, monitor: Callable[[], None] | None = None) -> None:
        self.world.step(self.config.tick_s)
        for observer in self.observers:
            observer(self)
        if monitor is not None:
            monitor()
        if self._stop_requested:
            raise _StopError("aborted", "stopped on command")

    def hold_still(self, seconds: float, monitor: Callable[[], None] | None = None) -> None:
        """Let the physics run for ``seconds`` with the servos holding their targets."""
        for _ in range(max(1, round(seconds / self.config.tick_s))):
            self._tick(monitor)

    def _profile(
        self,
        length: float,
        speed: float,
        accel: float,
        faster: tuple[float, float, float] | None = None,
    ) -> np.ndarray:
        """Arc length at each tick of a trapezoidal speed profile over ``length``.

        ``faster`` is ``(from_m, speed, accel)``: past ``from_m`` the line speeds up to that
        speed at that acceleration, and brakes at it, without stopping in between.
        """
        if length < 1e-9:
            return np.array([length])
        if faster is not None and faster[1] > speed and faster[0] < length:
            return self._two_speed_profile(length, speed, accel, *faster)
        t_acc = speed / accel
        if accel * t_acc * t_acc > length:  # a triangle: never at full speed
            t_acc = math.sqrt(length / accel)
            speed = accel * t_acc
        t_flat = (length - accel * t_acc * t_acc) / speed
        total = 2 * t_acc + t_flat
        t = np.linspace(0.0, total, max(1, math.ceil(total / self.config.tick_s)) + 1)[1:]
        s = np.where(
            t < t_acc,
            0.5 * accel * t * t,
            np.where(
                t < t_acc + t_flat,
                0.5 * accel * t_acc * t_acc + speed * (t - t_acc),
                length - 0.5 * accel * np.maximum(total - t, 0.0) ** 2,
            ),
        )
        return np.minimum(s, length)

    def _two_speed_profile(
        self,
        length: float,
        speed: float,
        accel: float,
        from_m: float,
        fast: float,
        fast_accel: float,
    ) -> np.ndarray:
        # Integrated tick by tick: the target speed is ``speed`` up to ``from_m`` and ``fast``
        # after it, reached at ``accel``, and the line brakes at ``accel`` to end at rest.
        dt = self.config.tick_s
        s, v, out = 0.0, 0.0, []
        while s < length - 1e-12 and len(out) < 10**6:
            a = accel if s < from_m else fast_accel
            want = speed if s < from_m else fast
            brake = math.sqrt(2.0 * a * max(length - s, 0.0))
            want = min(want, brake)
            v = min(v + a * dt, want) if v < want else max(v - a * dt, want)
            # Creeping the last micrometres at a vanishing speed would take forever.
            v = max(v, a * dt)
            s = min(s + v * dt, length)
            out.append(s)
        return np.asarray(out)

    def move_line(
        self,
        target_m: Sequence[float],
        speed_mps: float,
        *,
        attitude: tuple[float, float] | None = None,
        accel_mps2: float | None = None,
        monitor: Callable[[], None] | None = None,
        hold_line: bool = False,
        faster: tuple[float, float, float] | None = None,
    ) -> None:
        """Move the TCP along the straight line to ``target_m``.

        ``attitude`` is the gripper's ``(approach_rad, roll_rad)`` at the end of the line (its
        heading is the direction from the base); it changes linearly along the line from the
        current one, which it stays at when ``None``. The whole path is solved first, so an
        unreachable point anywhere raises :class:`jenga_play.kinematics.UnreachableError`
        before the arm moves; then every tick's joint targets and feed-forward speeds go to the
        servos. ``monitor`` runs after every tick.

        With ``hold_line`` the TCP is held on the line sideways (horizontally across it; a
        vertical line is not held): each tick the measured TCP's offset from the line (forward
        kinematics of the joints) is integrated into the next targets, as a Cartesian outer
        loop on the servos, up to ``_LINE_MAX_M`` (0.15 mm). Without it the servos leave the
        hand 30-60 um beside a pull's line, and pybullet's two friction directions push a
        sliding block sideways with up to mu N: a side block pressed on its level-mate
        (dispersion leaves 0-0.1 mm between them) and that contact's friction added to the
        pull. The bound keeps a block held against a neighbour from being pushed harder (a
        centre block, unbounded: 0.31 N, not 0.05 N); a loose pull reaches it (L13S0 of seed
        139: in 354 of 781 ticks, the hand then 30-49 um off the line, clear of its mate). A
        corrected target the arm cannot reach (the line's edge of reach) falls back to the
        line's own. The correction stays in the targets after the move (:meth:`tcp`): the
        next move starts where this one was held, not 0.15 mm beside it.

        ``faster`` is ``(from_m, speed_mps, accel_mps2)``: the line speeds up once ``from_m``
        along it.
        """
        cfg, arm = self.config, self.arm
        start = self.tcp()
        a0 = np.asarray(self._attitude, dtype=float)
        a1 = a0 if attitude is None else np.asarray(attitude, dtype=float)
        end = np.asarray(target_m, dtype=float)
        length = float(np.linalg.norm(end - start))
        unit = (end - start) / length if length > 1e-12 else np.zeros(3)
        accel = cfg.free_accel_mps2 if accel_mps2 is None else accel_mps2
        prev = kinematics.inverse(start, arm.config, approach_rad=a0[0], roll_rad=a0[1])

        def solve(speed: float, accel: float, slow: float = 1.0):
            fast = None if faster is None else (faster[0], faster[1] / slow, faster[2] / slow**2)
            s = self._profile(length, speed, accel, fast)
            frac = s / length if length > 1e-12 else np.ones_like(s)
            attitudes = a0 + np.outer(frac, a1 - a0)
            path = [
                kinematics.inverse(start + unit * si, arm.config, approach_rad=a[0], roll_rad=a[1])
                for si, a in zip(s, attitudes, strict=True)
            ]
            return s, attitudes, path

        s, attitudes, path = solve(speed_mps, accel)
        # A line that asks a servo for more than its speed limit is slowed as a whole (the
        # same path, later): the servo would lag behind it and end the move short (measured:
        # a free move down beside a 9-level tower asked the elbow for 3 rad/s, twice its
        # limit, and stopped 22 mm from its target).
        steps = np.abs(np.diff(np.vstack([prev, *path]), axis=0)) / cfg.tick_s
        need = float((steps / np.asarray(arm.config.max_speed_radps)).max(initial=0.0))
        if need > _SERVO_SPEED_SHARE:
            slow = need / _SERVO_SPEED_SHARE
            s, attitudes, path = solve(speed_mps / slow, accel / slow**2, slow)
        offset = np.zeros(3)
        # The line held is the one through where the hand really is now: the servos leave it
        # off its target at rest too, and whatever it holds sits where it really is.
        origin = arm.tcp_pose()[0] if hold_line else start
        across = np.array([-unit[1], unit[0], 0.0])
        across /= max(float(np.linalg.norm(across)), 1e-12)
        try:
            for si, q_line, a in zip(s, path, attitudes, strict=True):
                q = q_line
                if hold_line:
                    here = arm.tcp_pose()[0]
                    offset += _LINE_GAIN * ((origin - here) @ across) * across
                    # Bounded: a hand held off the line by what it holds (a block pressed on
                    # a neighbour) must not wind up and push harder.
                    size = float(np.linalg.norm(offset))
                    if size > _LINE_MAX_M:
                        offset *= _LINE_MAX_M / size
                    with contextlib.suppress(kinematics.UnreachableError):
                        q = kinematics.inverse(
                            start + unit * si + offset,
                            arm.config,
                            approach_rad=a[0],
                            roll_rad=a[1],
                        )
                arm.command(q, (q - prev) / cfg.tick_s)
                prev = q
                self._tick(monitor)
        finally:
            # Wherever the move stopped, the servos hold the last target.
            arm.command(prev)
            self._target = kinematics.forward(prev, arm.config)[0]
            self._attitude = (float(prev[1] + prev[2] + prev[3]), float(prev[4]))

    def _reach_m(self, holding: str | None) -> float:
        """How far ahead of the TCP along the approach the fingertips, or a held block, reach."""
        cfg = self.arm.config
        if holding is None:
            return cfg.tcp_to_tip_m
        length = self.world.placements[holding].dims.length_m
        return max(cfg.tcp_to_tip_m, length - cfg.grip_length_m / 2.0)

    def _clear(self, tcp: np.ndarray, reach: float) -> bool:
        """Whether the hand at ``tcp`` (reaching ``reach`` ahead) is clear of the tower.

        Clear: outside the keep-out radius, or at least 5 mm above the tower's top.
        """
        half = max(self.arm.config.finger_height_m, self.world.spec.block_height_m) / 2.0
        if tcp[2] - half >= self.tower_top_z() + 0.005:
            return True
        heading = kinematics.heading_to(tcp, self.arm.config)
        front = tcp + np.array([math.cos(heading), math.sin(heading), 0.0]) * reach
        return _segment_distance_xy(tcp, front) >= self.config.keepout_radius_m

    def clear_point(self, point: np.ndarray, outward: np.ndarray, holding: str | None = None):
        """The first point on ``point + s * outward`` (s >= 0) where the hand is clear."""
        p = np.asarray(point, dtype=float)
        reach = self._reach_m(holding)
        for k in range(200):
            q = p + outward * (0.0025 * k)
            if self._clear(q, reach):
                return q
        raise JengaError("no clear point along that direction within 0.5 m")

    def move_clear(
        self,
        target_m: Sequence[float],
        *,
        holding: str | None = None,
        monitor: Callable[[], None] | None = None,
    ) -> None:
        """Move to ``target_m`` without sweeping through the tower.

        Back straight out along the approach until clear, then straight lines through the clear
        region to the target, which must itself be clear: direct, or round by the points
        :meth:`_round_by` chooses if the direct line would pass too close.
        """
        with self.world.left_alone():
            self._move_clear(target_m, holding=holding, monitor=monitor)

    def _move_clear(self, target_m, *, holding, monitor) -> None:
        cfg = self.config
        reach = self._reach_m(holding)
        target = np.asarray(target_m, dtype=float)
        here = self.tcp()
        heading = kinematics.heading_to(here, self.arm.config)
        back = -np.array([math.cos(heading), math.sin(heading), 0.0])
        out = self.clear_point(here, back, holding)
        if np.linalg.norm(out - here) > 1e-6:
            self.move_line(out, cfg.near_speed_mps, monitor=monitor)
        level = (0.0, 0.0)
        if not self._clear(target, reach):
            raise JengaError(
                f"free-move target {np.round(target, 4).tolist()} is not clear of the tower"
            )
        half = max(self.arm.config.finger_height_m, self.world.spec.block_height_m) / 2.0
        above = min(out[2], target[2]) - half >= self.tower_top_z() + 0.005
        carrying = holding is not None or self.held is not None
        speed = cfg.carry_speed_mps if carrying else cfg.free_speed_mps
        accel = cfg.carry_accel_mps2 if carrying else cfg.free_accel_mps2
        if not (above or _segment_distance_xy(out, target) >= cfg.keepout_radius_m + reach):
            for via in self._round_by(out, target, reach):
                self.move_line(via, speed, attitude=level, accel_mps2=accel, monitor=monitor)
        self.move_line(target, speed, attitude=level, accel_mps2=accel, monitor=monitor)

    def _round_by(self, start: np.ndarray, target: np.ndarray, reach: float) -> list[np.ndarray]:
        """The points a free move goes by when the straight line would pass too close.

        A corner of the rectangle the two points span, at the higher of the two heights (the
        one at the target's x first), else the home point at that height (straight on from
        there, or by a corner from there). Each leg must be clear of the tower and reachable
        with the hand level (:meth:`_free_line`; a leg's own attitude blends from the
        current one, which :meth:`move_line` checks before it moves).

        The arm folds short of its base: from the parking pose beside the tower
        (PerceptionConfig.aside_offset_m), the leg to the corner at the target's x needed the
        elbow past its limit for every target that needs a detour at all (48 of 48 on a
        grid), and the route by the home point reaches all of them.
        """
        z = max(start[2], target[2])

        def corners(a: np.ndarray) -> list[np.ndarray]:
            return [np.array([target[0], a[1], z]), np.array([a[0], target[1], z])]

        def route_from(a: np.ndarray) -> list[np.ndarray] | None:
            for c in corners(a):
                if self._free_line(a, c, reach) and self._free_line(c, target, reach):
                    return [c]
            return None

        route = route_from(start)
        if route is not None:
            return route
        stage = home_position(self.arm.config, self.world.spec)
        stage[2] = z
        if self._free_line(start, stage, reach):
            if self._free_line(stage, target, reach):
                return [stage]
            after = route_from(stage)
            if after is not None:
                return [stage, *after]
        # As before: the move itself says what it cannot reach.
        return corners(start)[:1]

    def _free_line(self, a: np.ndarray, b: np.ndarray, reach: float, step_m: float = 0.005) -> bool:
        """Whether the level hand can follow the line from ``a`` to ``b``, clear of the tower."""
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / step_m)) + 1)
        try:
            for t in np.linspace(0.0, 1.0, n):
                p = a + t * (b - a)
                if not self._clear(p, reach):
                    return False
                kinematics.inverse(p, self.arm.config)
        except kinematics.UnreachableError:
            return False
        return True

    # ------------------------------------------------------------------ the turntable
    def aligning_angle(self, pos_t, axis_t, end: int | None = None) -> tuple[float, int]:
        """The turntable angle that points a line of the tower at the arm's base.

        The line runs through ``pos_t`` along ``axis_t`` (tower frame). ``end`` picks which
        way along it must face the arm (+1: along ``axis_t``); by default either, whichever
        needs the smaller turn. Returns the angle (the equivalent nearest the current one) and
        the end that faces the arm.
        """
        base = np.asarray(self.arm.config.base_xy_m, dtype=float)
        r_base = float(np.linalg.norm(base))
        current = self.turntable.angle_rad()
        pos_t, axis_t = np.asarray(pos_t, float)[:2], np.asarray(axis_t, float)[:2]
        best: tuple[float, int] | None = None
        for sign in (1, -1) if end is None else (end,):
            d_t = sign * axis_t
            n_t = np.array([-d_t[1], d_t[0]])
            offset = float(n_t @ pos_t)
            if abs(offset) >= r_base:
                continue
            for branch in (1.0, -1.0):
                phi_n = math.atan2(base[1], base[0]) + branch * math.acos(offset / r_base)
                theta = phi_n - math.atan2(n_t[1], n_t[0])
                rot = rotate_z(theta)[:2, :2]
                c, dd = rot @ pos_t, rot @ d_t
                to_base = base - c
                if dd @ to_base <= 0 or abs(dd[0] * to_base[1] - dd[1] * to_base[0]) > 1e-9:
                    continue
                theta = current + (theta - current + math.pi) % (2 * math.pi) - math.pi
                if best is None or abs(theta - current) < abs(best[0] - current):
                    best = (theta, sign)
        if best is None:
            raise SkillError("no turntable angle points that line at the arm")
        return best

    def turn_to(self, angle_rad: float, *, exclude: Sequence[str] = ()) -> None:
        """Turn the tower; a stop request ends the turn and the skill."""

        def tick() -> bool:
            for observer in self.observers:
                observer(self)
            return self._stop_requested

        self.turntable.turn_to(angle_rad, on_tick=tick, exclude=exclude)
        if self._stop_requested:
            raise _StopError("aborted", "stopped on command")

    def face_block(self, name: str, *, end: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Turn the tower so that block ``name``'s axis points at the arm's base.

        Returns the block's centre (world) and the unit direction from it toward the arm, along
        its axis.
        """
        pos_t, orn_t = self.block_pose_tower(name)
        angle, sign = self.aligning_angle(pos_t, _block_axis(orn_t), end)
        self.turn_to(angle)
        pos, orn = self.world.block_pose(name)
        return pos, _block_axis(orn) * sign

    # ------------------------------------------------------------------ the gripper
    def grip(
        self,
        body: int,
        *,
        width_m: float | None = None,
        keep_tilt: bool = False,
        monitor: Callable[[], None] | None = None,
    ) -> float:
        """Close the jaws on ``body`` until both squeeze with 70 % of the grip force.

        With ``width_m`` (the block's width) the jaws first close quickly to 1 mm short of it;
        then (with or without it) slowly (2 mm/s) and gently (0.5 N) until both touch, and
        only then squeeze: a jaw arriving at speed knocks the block sideways before the other
        one touches (measured: a 0.025 degree turn, enough to drag a neighbour). The squeeze
        is :meth:`render.arm.Arm.squeeze`: two equal applied forces, not the finger motors'
        force limit (stalled motors squeeze unequally and let the jaws, block and all, creep
        sideways off the pull line into the neighbouring block). The block's orientation is
        held to the hand's (:meth:`render.arm.Arm.hold`, a firm grasp's idealization; with
        ``keep_tilt`` keeping its own tilt) from before the first jaw touches it: without it
        the jaws rock a block in the tower against the levels above and below, which pinch
        it and drag them along. Returns the squeeze; a timeout fails the skill.
        """
        arm, cfg = self.arm, self.config
        force = arm.config.grip_force_N
        ticks = round(cfg.grip_timeout_s / cfg.tick_s)
        arm.hold(body, keep_tilt=keep_tilt)
        if width_m is not None:
            arm.close_gripper(opening_m=width_m + 0.001)
            for _ in range(ticks):
                self._tick(monitor)
                if arm.opening_m() <= width_m + 0.0015:
                    break
        arm.close_gripper(min(0.5, force), speed_mps=0.002)
        for _ in range(ticks):
            self._tick(monitor)
            if min(arm.jaw_reading(body).normal_N) > 0.1:
                break
        arm.squeeze(force)
        squeeze = 0.0
        for i in range(ticks):
            self._tick(monitor)
            squeeze = arm.jaw_reading(body).squeeze_N
            if squeeze >= 0.7 * force and i >= 4:
                return squeeze
        raise _StopError("failed", f"the jaws did not close on the block (squeeze {squeeze:.2f} N)")

    def open_jaws(self, opening_m: float, *, monitor: Callable[[], None] | None = None) -> None:
        """Move the jaws to ``opening_m`` and wait until they are there (or blocked)."""
        arm, cfg = self.arm, self.config
        arm.open_gripper(opening_m)
        for _ in range(round(cfg.grip_timeout_s / cfg.tick_s)):
            self._tick(monitor)
            if abs(arm.opening_m() - opening_m) < 5e-4:
                return

    def close_nail(self, *, monitor: Callable[[], None] | None = None) -> None:
        """Close the jaws on nothing: the closed fingertips are the nail."""
        arm, cfg = self.arm, self.config
        arm.close_gripper(arm.config.finger_max_force_N)
        for _ in range(round(cfg.grip_timeout_s / cfg.tick_s)):
            self._tick(monitor)
            if arm.opening_m() <= 5e-4:
                return

    def hand_over(self, name: str) -> None:
        """Put a block that was taken out into the open jaws and grip it.

        Kimura et al.'s operator placed removed blocks; here the block appears between the
        jaws, its long axis along the approach, its end taken ``grip_length_m`` deep, and the
        jaws close on it. The hand must be clear of the tower.
        """
        w, arm = self.world, self.arm
        if name in w.present:
            raise SkillError(f"{name} is in the tower: only a block taken out can be handed over")
        dims = w.placements[name].dims
        tcp, rot = arm.tcp_pose()
        approach = rot[:, 0]
        centre = tcp + approach * (dims.length_m / 2.0 - arm.config.grip_length_m / 2.0)
        orn = pybullet.getQuaternionFromEuler([0.0, 0.0, math.atan2(approach[1], approach[0])])
        # The pads, not the faces, touch the block.
        arm.set_finger_opening(dims.width_m + 2.0 * arm.config.pad_protrusion_m)
        w.restore_block(name, (centre.tolist(), orn))
        self.held = name
        self.grip(w.block_ids[name])

    @contextlib.contextmanager
    def sliding(self) -> Iterator[None]:
        """More solver iterations while a block slides (the world's own setting after)."""
        c, phys = self.world.client, self.world.physics
        c.setPhysicsEngineParameter(numSolverIterations=self.config.pull_solver_iterations)
        try:
            yield
        finally:
            c.setPhysicsEngineParameter(numSolverIterations=phys.solver_iterations)


def home_position(cfg: ArmConfig, spec: TowerSpec) -> np.ndarray:
    """The arm's home TCP: 13 cm in front of the tower's axis, 3 cm above its top."""
    z = min(max(spec.nominal_height_m + 0.03, 0.12), 0.32)
    return np.array([cfg.base_xy_m[0], cfg.base_xy_m[1] + 0.24, z])


# ----------------------------------------------------------------------------- recording
class _Recorder:
    """Samples the sensors and the tower every tick of a skill."""

    def __init__(self, robot: Robot, name: str) -> None:
        w = robot.world
        self.robot = robot
        self.name = name
        self.body = w.block_ids[name]
        self.others_from = robot.tower_positions([n for n in w.present if n != name])
        self.direction = np.zeros(3)
        self.sign = 1.0
        self.start_pos = w.block_pose(name)[0] if name in w.present else None
        self.times: list[float] = []
        self.force: list[float] = []
        self.model: list[float] = []
        self.wrist: list[np.ndarray] = []
        self.jaw: list[tuple[float, float]] = []
        self.travel: list[float] = []
        self.phases: list[tuple[float, str]] = []
        self.others_max = 0.0
        self.count = 0
        self.push_begin: int | None = None  # the first sample of a centre block's push

    def phase(self, label: str) -> None:
        """Mark the start of a phase."""
        self.phases.append((self.robot.world.time_s, label))
        self.robot.arm.mark(label)

    def work_along(self, d: np.ndarray, *, push: bool = False) -> None:
        """Report forces and travel along ``d`` from now on (a pull toward ``d``, or a push)."""
        self.direction = np.asarray(d, dtype=float)
        self.sign = -1.0 if push else 1.0
        w = self.robot.world
        self.start_pos = w.block_pose(self.name)[0] if self.name in w.present else None

    def __call__(self) -> None:
        r = self.robot
        w = r.world
        reading = r.arm.wrist()
        held = self.name in w.present
        self.times.append(w.time_s)
        self.force.append(self.sign * float(-reading.force_N @ self.direction))
        self.wrist.append(reading.force_N)
        self.jaw.append(r.arm.jaw_reading(self.body).normal_N if held else (0.0, 0.0))
        if held and self.start_pos is not None and w.frozen and self.model:
            # A frozen tower's contacts carry no forces; its loads are those it froze with.
            self.model.append(self.model[-1])
            self.travel.append(self.travel[-1])
        elif held and self.start_pos is not None:
            self.model.append(w.physics.mu * _vertical_load_N(w, self.body, r.arm.body))
            pos = w.block_pose(self.name)[0]
            self.travel.append(float((pos - self.start_pos) @ self.direction) * self.sign)
        else:
            self.model.append(0.0)
            self.travel.append(self.travel[-1] if self.travel else 0.0)
        self.count += 1
        if self.count % r.config.sample_every == 0:
            r.arm.record(held_body=self.body if held else None)
            moved = self.others_displacement()
            if moved:
                worst = max(moved, key=moved.get)
                self.others_max = max(self.others_max, moved[worst])
                if moved[worst] > r.config.others_fail_m:
                    raise _StopError(
                        "failed",
                        f"{worst} moved {moved[worst] * 1000:.1f} mm: the tower is falling",
                    )

    def others_displacement(self) -> dict[str, float]:
        """Each other present block's displacement (tower frame) since the skill began."""
        present = [n for n in self.others_from if n in self.robot.world.present]
        now = self.robot.tower_positions(present)
        return {n: float(np.linalg.norm(p - self.others_from[n])) for n, p in now.items()}


def _vertical_load_N(world: JengaWorld, body: int, arm_body: int) -> float:
    """Vertical parts of the normal forces on a block from everything but the arm."""
    total = 0.0
    for cp in world.client.getContactPoints(bodyA=body):
        if cp[2] != arm_body:
            total += cp[9] * abs(cp[7][2])
    return total


def block_axis_3d(orn) -> np.ndarray:
    """A block's long axis (its body x) in the frame of ``orn``, with its slope; unit."""
    return np.asarray(pybullet.getMatrixFromQuaternion(list(orn))).reshape(3, 3)[:, 0]


def _block_axis(orn) -> np.ndarray:
    """A block's long axis (its body x), horizontal unit vector."""
    axis = block_axis_3d(orn).copy()
    axis[2] = 0.0
    return axis / np.linalg.norm(axis)


def _axis_3d(orn, toward: np.ndarray) -> np.ndarray:
    """A block's long axis in 3D (with its slope), the way that points along ``toward``."""
    axis = block_axis_3d(orn)
    return axis if axis @ toward > 0 else -axis


def _grip_attitude(orn, d3: np.ndarray) -> tuple[float, float]:
    """The gripper's approach and roll that match a block whose outward axis is ``d3``.

    Blocks in a dispersed tower lie tilted along their axis (by up to a few tenths of a
    degree where they rest on blocks of different heights). A level gripper would clamp such
    a block into its own attitude, lift its far end and drag the blocks there along (measured:
    a loose side block 3 mm); the jaws take the block as it lies instead.
    """
    rot = np.asarray(pybullet.getMatrixFromQuaternion(list(orn))).reshape(3, 3)
    approach = -np.asarray(d3, dtype=float)
    heading = math.atan2(approach[1], approach[0])
    pitch = math.asin(float(np.clip(approach[2], -1.0, 1.0)))
    level = kinematics.tcp_rotation(heading, pitch, 0.0)
    width = level.T @ rot[:, 1]
    roll = math.atan2(width[2], width[1])
    # The jaws are symmetric: a half turn of roll is the same grip.
    if roll > math.pi / 2:
        roll -= math.pi
    elif roll < -math.pi / 2:
        roll += math.pi
    return pitch, roll


def _to_tower(angle: float, pos, orn) -> tuple[np.ndarray, np.ndarray]:
    inv = pybullet.getQuaternionFromEuler([0.0, 0.0, -angle])
    _, orn_t = pybullet.multiplyTransforms([0, 0, 0], inv, [0, 0, 0], list(orn))
    return rotate_z(-angle) @ np.asarray(pos, float), np.asarray(orn_t)


def _segment_distance_xy(a: np.ndarray, b: np.ndarray) -> float:
    """Closest distance of the segment a-b to the tower's axis (the world z axis)."""
    a2, b2 = np.asarray(a[:2], float), np.asarray(b[:2], float)
    ab = b2 - a2
    denom = float(ab @ ab)
    t = 0.0 if denom < 1e-18 else float(np.clip(-(a2 @ ab) / denom, 0.0, 1.0))
    return float(np.linalg.norm(a2 + t * ab))


def _finish(
    robot: Robot,
    rec: _Recorder,
    *,
    skill: str,
    outcome: str,
    reason: str,
    start_time: float,
    pull_window: tuple[int, int] | None = None,
    push_window: tuple[int, int] | None = None,
    final_pose: tuple[np.ndarray, np.ndarray] | None = None,
    alignment: Callable[[], dict[str, float]] | None = None,
) -> SkillResult:
    """Watch the tower for ``hold_s`` and gather the result."""
    w = robot.world
    collapsed = "falling" in reason
    own: tuple[str, ...] = ()
    if rec.name in w.present:
        # The skill moved this block on purpose (a pull stopped half-way, a placement): the
        # tower is judged by the others, as Jenga's rules judge it (a player's own block
        # falling out is not the tower falling; the game decides what becomes of it).
        w.reference[rec.name] = w.block_pose(rec.name)
        own = (rec.name,)
    if not collapsed and robot.config.hold_s > 0:
        verdict = w.watch(robot.config.hold_s, exclude=own)
        if verdict.collapsed:
            collapsed = True
            outcome, reason = "failed", f"the tower fell ({verdict.worst_block} moved)"
    moved = rec.others_displacement()
    others_max = max([rec.others_max, *moved.values()])
    force, model = np.asarray(rec.force), np.asarray(rec.model)
    peak = peak_model = 0.0
    # A centre block's push counts as its pull does: a push stopped by the force judgment
    # reported a peak of 0 N (it never reached the pull) beside "push force 0.381 N above".
    for window in (push_window, pull_window):
        if window is None or window[1] <= window[0]:
            continue
        seg = force[window[0] : window[1]]
        i = int(np.argmax(seg))
        if seg[i] <= peak:
            continue
        span = robot.arm.config.ft_window * w.physics.time_step_s / robot.config.tick_s
        j = window[0] + i
        first = max(window[0], j + 1 - max(1, round(span)))
        peak, peak_model = float(seg[i]), float(model[first : j + 1].mean())
    aligned = alignment() if alignment is not None else None
    if aligned is not None and outcome == "placed":
        limit = robot.config.place_fail_mm
        if aligned["error_mm"] > limit or aligned["yaw_deg"] > limit:
            outcome = "failed"
            reason = f"misplaced: {reason}"
    return SkillResult(
        skill=skill,
        block=rec.name,
        outcome=outcome,
        reason=reason,
        times_s=np.asarray(rec.times),
        force_N=force,
        model_force_N=model,
        wrist_force_N=np.asarray(rec.wrist).reshape(-1, 3),
        jaw_force_N=np.asarray(rec.jaw).reshape(-1, 2),
        travel_m=np.asarray(rec.travel),
        phases=list(rec.phases),
        peak_force_N=peak,
        peak_model_force_N=peak_model,
        block_pose=final_pose,
        block_pose_tower=(
            _to_tower(robot.turntable.angle_rad(), *final_pose) if final_pose is not None else None
        ),
        others_max_displacement_m=others_max,
        others_displacement_m=moved,
        collapsed=collapsed,
        alignment=aligned,
        duration_s=w.time_s - start_time,
    )


@contextlib.contextmanager
def _running(robot: Robot, name: str) -> Iterator[None]:
    if robot.busy:
        raise SkillError("another skill is running")
    if name not in robot.world.block_ids:
        raise SkillError(f"block {name} is not in this tower")
    robot.busy = True
    robot._stop_requested = False
    try:
        yield
    finally:
        robot.busy = False
        robot.held = None
        robot.arm.set_finger_collisions(True)


def _finish_stopped(
    robot: Robot,
    rec: _Recorder,
    stop: _StopError,
    name: str,
    width_m: float,
    *,
    skill: str,
    start_time: float,
    pull_window: tuple[int, int] | None = None,
    push_window: tuple[int, int] | None = None,
) -> SkillResult:
    """End a skill that was stopped: note where the block is, back off, gather the result."""
    w = robot.world
    final = w.block_pose(name) if name in w.present else None
    _back_off(robot, width_m)
    return _finish(
        robot,
        rec,
        skill=skill,
        outcome=stop.outcome,
        reason=stop.reason,
        start_time=start_time,
        pull_window=pull_window,
        push_window=push_window,
        final_pose=final,
    )


def _back_off(robot: Robot, width_m: float) -> None:
    """Open the jaws and back straight out along the approach until clear of the tower."""
    arm, cfg = robot.arm, robot.config
    robot._stop_requested = False
    with contextlib.suppress(_StopError):
        robot.open_jaws(min(arm.config.max_opening_m, width_m + cfg.jaw_clearance_m))
        here = robot.tcp()
        heading = kinematics.heading_to(here, arm.config)
        back = -np.array([math.cos(heading), math.sin(heading), 0.0])
        out = robot.clear_point(here, back)
        if np.linalg.norm(out - here) > 1e-6:
            with robot.world.left_alone():
                robot.move_line(out, cfg.back_off_speed_mps, accel_mps2=cfg.back_off_accel_mps2)
    robot.held = None
    arm.set_finger_collisions(True)


# ----------------------------------------------------------------------------- extraction
def extract(robot: Robot, name: str, *, watch_push: bool = False, **kwargs) -> SkillResult:
    """Extract block ``name`` with the skill its slot needs (side or centre).

    ``watch_push`` is :func:`extract_centre`'s (a side block has no push).
    """
    _, slot = parse_block_name(name)
    if slot == 1:
        return extract_centre(robot, name, watch_push=watch_push, **kwargs)
    return extract_side(robot, name, **kwargs)


def choose_exit_end(world: JengaWorld, name: str) -> int:
    """Which end of side block ``name`` to pull it out by, from the static force model.

    Pulling a block out along its axis, its far end passes under the blocks of the level
    above one by one; the last one, by the exit face, is the one it drags along if anything
    (Kimura et al. Fig. 7; measured: the same block came out with the others within 0.5 mm
    one way and dragged that block 5 mm the other way). This picks the end whose exit-side
    upper block the model (:mod:`jenga_play.statics`) finds more firmly held by the other
    blocks of the block's level. Returns +1 or -1 (the end along the block's body x: +1 exits
    by the slot-2 side of the level above, -1 by its slot-0 side).
    """
    from jenga_play.statics import tower_forces
    from jenga_play.tower_state import TowerState

    level, slot = parse_block_name(name)
    spec = world.spec
    levels = world.levels
    spec = dataclasses.replace(spec, levels=levels)
    occupancy = [
        [1 if f"L{lv}S{sl}" in world.present else 0 for sl in range(3)] for lv in range(levels)
    ]
    if level + 1 >= levels or not any(occupancy[level + 1]):
        return 1
    state = TowerState.from_block_dims(
        world.dims,
        occupancy,
        spec=spec,
        mu=world.physics.mu,
        gravity_mps2=world.physics.gravity_mps2,
    )
    f = tower_forces(state).f_N  # f[k, i, j]: block i of level k on block j of level k - 1

    def hold(upper_slot: int) -> float:
        if not occupancy[level + 1][upper_slot]:
            return math.inf  # nothing there to drag
        return float(sum(f[level + 1, upper_slot, j] for j in range(3) if j != slot))

    return 1 if hold(2) >= hold(0) else -1


# A block of the same level sticking out this far past the face is in the way of the open
# jaws: they collide with the tower until they are 6 mm from the end (SkillConfig.pre_grasp_m).
_BLOCKING_PROTRUSION_M = 0.003


def _neighbour_protrusion_m(robot: Robot, name: str, end: int) -> float:
    """How far another block of ``name``'s level sticks out past the face at its ``end``."""
    w = robot.world
    level, _ = parse_block_name(name)
    axis = _block_axis(robot.block_pose_tower(name)[1])
    face_half = w.spec.face_width_m / 2.0
    out = -math.inf
    for other in w.present:
        if other == name or parse_block_name(other)[0] != level:
            continue
        centre = robot.block_pose_tower(other)[0]
        tip = end * float(centre[:2] @ axis[:2]) + w.placements[other].dims.length_m / 2.0
        out = max(out, tip - face_half)
    return out


def _clear_end(robot: Robot, name: str, asked: int | None, preferred: int) -> int:
    """The ``end`` to take ``name`` by: the jaws go to its other end, which must be clear.

    A block left sticking out by an aborted attempt (a centre pushed through, a side block
    half out) stands in the open jaws' way beside its level-mate's end (measured: the jaws
    going for L2S0 pushed L2S1, left 20 mm out, back 5 mm, which reads as a falling tower).
    """
    for end in (preferred, -preferred) if asked is None else (asked,):
        if _neighbour_protrusion_m(robot, name, -end) <= _BLOCKING_PROTRUSION_M:
            return end
    sides = "its end" if asked is not None else "both its ends"
    raise GripBlockedError(
        f"{name} cannot be gripped: a block of its level sticks out beside {sides}"
    )


def extract_side(
    robot: Robot,
    name: str,
    *,
    max_force_N: float | None = None,
    should_abort: AbortCheck | None = None,
    end: int | None = None,
) -> SkillResult:
    """Grip a side block's end and pull it out along its axis.

    Parameters
    ----------
    robot : Robot
        The robot.
    name : str
        A side block (slot 0 or 2) in the tower.
    max_force_N : float, optional
        Abort when the pull force exceeds this (default ``SkillConfig.max_force_N``).
    should_abort : callable, optional
        ``should_abort(t_s, force_N, robot)``, every tick of the pull; True aborts (the game
        loop's motion or force judgment).
    end : {1, -1}, optional
        Which end the block leaves by (+1: along its body x; it is gripped at the other end);
        by default :func:`choose_exit_end`, or the other end where a block of its level sticks
        out beside the end to be gripped. A gripped end that such a block blocks raises
        :class:`SkillError`.

    Returns
    -------
    SkillResult
        Once out, the block is lifted and taken away (parked);
        :func:`place_on_top` hands it back to the gripper.
    """
    _, slot = parse_block_name(name)
    if slot == 1:
        raise SkillError(f"{name} is a centre block: use extract_centre")
    if end not in (None, 1, -1):
        raise SkillError(f"end must be 1 or -1, got {end!r}")
    with _running(robot, name):
        if name in robot.world.present:
            preferred = choose_exit_end(robot.world, name) if end is None else end
            end = _clear_end(robot, name, end, preferred)
        # The block leaves by its ``end`` end: the other end faces the arm.
        grip_end = None if end is None else -end
        return _extract(robot, name, False, max_force_N, should_abort, grip_end)


def extract_centre(
    robot: Robot,
    name: str,
    *,
    max_force_N: float | None = None,
    should_abort: AbortCheck | None = None,
    end: int | None = None,
    watch_push: bool = False,
) -> SkillResult:
    """Push a centre block through with the nail, turn the table, grip and pull it out.

    Parameters are those of :func:`extract_side`; ``end`` is the end pushed, and the far
    end, gripped after the push, must be clear as a side block's gripped end. With
    ``watch_push`` the abort check watches the push too, and its ``restart()`` (if it has
    one) is called before the table turns to the far end.
    """
    _, slot = parse_block_name(name)
    if slot != 1:
        raise SkillError(f"{name} is a side block: use extract_side")
    if end not in (None, 1, -1):
        raise SkillError(f"end must be 1 or -1, got {end!r}")
    with _running(robot, name):
        if name in robot.world.present:
            if end is None:
                # As for a side block, the way the block slides decides which block of the
                # level above it drags (choose_exit_end). Left to the table's nearest angle,
                # the same loose centre was pushed from either end depending on where the
                # last look left the table, and read 0.05 N one way and 0.45 N the other
                # (measured, 18 levels). The pushed end faces the arm and the block slides
                # away from it: the same direction as a side block gripped at its other end.
                end = choose_exit_end(robot.world, name)
            end = _clear_end(robot, name, end, end)
        return _extract(robot, name, True, max_force_N, should_abort, end, watch_push)


def _extract(
    robot: Robot,
    name: str,
    push_first: bool,
    max_force_N: float | None,
    should_abort: AbortCheck | None,
    end: int | None,
    watch_push: bool = False,
) -> SkillResult:
    w, arm, cfg = robot.world, robot.arm, robot.config
    if name not in w.present:
        raise SkillError(f"block {name} was already removed")
    limit = cfg.max_force_N if max_force_N is None else max_force_N
    dims = w.placements[name].dims
    body = w.block_ids[name]
    start_time = w.time_s
    rec = _Recorder(robot, name)
    skill = "extract_centre" if push_first else "extract_side"
    face_half = w.spec.face_width_m / 2.0
    opening = min(arm.config.max_opening_m, dims.width_m + cfg.jaw_clearance_m)
    tip = arm.config.tcp_to_tip_m
    pull_window: tuple[int, int] | None = None
    push_window: tuple[int, int] | None = None
    try:
        rec.phase("turn")
        centre, d = robot.face_block(name, end=end)
        if push_first:
            push_check = should_abort if watch_push else None
            try:
                _push_through(robot, rec, name, centre, d, limit, face_half, push_check)
            finally:
                if rec.push_begin is not None:
                    push_window = (rec.push_begin, len(rec.times))
            if push_check is not None and hasattr(push_check, "restart"):
                # The watches look from where the table stood: after the turn, afresh.
                push_check.restart()
            rec.phase("turn")
            pos_t, orn_t = robot.block_pose_tower(name)
            axis_t = _block_axis(orn_t)
            pushed_end = 1 if (rotate_z(-robot.turntable.angle_rad()) @ d) @ axis_t > 0 else -1
            robot.turn_to(robot.aligning_angle(pos_t, axis_t, -pushed_end)[0])
            pos, orn = w.block_pose(name)
            base = np.asarray(arm.config.base_xy_m)
            axis = _block_axis(orn)
            centre, d = pos, axis if axis[:2] @ (base - pos[:2]) > 0 else -axis
        pos_t = robot.block_pose_tower(name)[0]
        d_t = rotate_z(-robot.turntable.angle_rad()) @ d
        protrusion = float(pos_t[:2] @ d_t[:2]) + dims.length_m / 2.0 - face_half
        # From here on along the block's own axis, slope included, the jaws as it lies.
        orn = w.block_pose(name)[1]
        d = _axis_3d(orn, d)
        attitude = _grip_attitude(orn, d)
        near_end = centre + d * dims.length_m / 2.0
        grasp = near_end - d * (arm.config.grip_length_m / 2.0)
        pre = near_end + d * (cfg.pre_grasp_m + tip)
        stand = near_end + d * (cfg.standoff_m + tip)
        rec.phase("approach")
        arm.open_gripper(opening)
        # Up to the grip the jaws touch nothing (JengaWorld.left_alone): clear of the tower to
        # the pre-grasp point, then open round the block's end, the fingers passing through
        # its neighbours (set_finger_collisions) and 5 mm from its sides, so the tower stays
        # frozen until they close (the slide had cost 0.8 s of live physics a side pull).
        with w.left_alone():
            robot.move_clear(robot.clear_point(stand, d), monitor=rec)
            robot.move_line(stand, cfg.free_speed_mps, attitude=attitude, monitor=rec)
            robot.open_jaws(opening, monitor=rec)
            robot.move_line(pre, cfg.near_speed_mps, monitor=rec)
            robot.hold_still(0.1, monitor=rec)
            arm.tare_wrist()
            if not push_first:
                arm.set_finger_collisions(False, except_bodies=[body])
            robot.move_line(grasp, cfg.grasp_speed_mps, monitor=rec)
        # One tick live before the jaws close: a thawed tower's contact loads come back in two
        # solver steps (measured: 0.18 N off after the first, within 0.03 N after the second).
        robot.hold_still(cfg.tick_s, monitor=rec)
        rec.phase("grip")
        # The pull keeps the gripper's attitude: the block keeps the tilt the tower gives it,
        # not the few thousandths of a degree the servos tilt the hand by as they track the
        # line (enough to press it on the levels above and below and drag them).
        robot.grip(body, width_m=dims.width_m, keep_tilt=True, monitor=rec)
        rec.work_along(d)
        rec.phase("pull")
        distance = dims.length_m - max(protrusion, 0.0) + cfg.pull_extra_m
        begin = len(rec.times)

        def monitor() -> None:
            rec()
            f = rec.force[-1]
            if f > limit:
                raise _StopError("aborted", f"pull force {f:.3f} N above {limit:.3f} N")
            if should_abort is not None and should_abort(w.time_s, f, robot):
                raise _StopError("aborted", "stopped by the abort check")

        with robot.sliding():
            try:
                robot.move_line(
                    grasp + d * distance,
                    cfg.pull_speed_mps,
                    accel_mps2=cfg.pull_accel_mps2,
                    monitor=monitor,
                    hold_line=True,
                    faster=(
                        cfg.pull_fast_after_m,
                        cfg.pull_fast_speed_mps,
                        cfg.pull_fast_accel_mps2,
                    ),
                )
            finally:
                # The peak counts while the block is still in the tower.
                inside = distance - cfg.pull_extra_m - 0.002
                travel = np.maximum.accumulate(
                    np.asarray(rec.travel[begin:]) if rec.travel[begin:] else [0.0]
                )
                pull_window = (begin, begin + max(1, int(np.searchsorted(travel, inside))))
        rec.phase("lift")
        robot.move_line(
            robot.tcp() + np.array([0.0, 0.0, cfg.lift_m]), cfg.near_speed_mps, monitor=rec
        )
        final = w.block_pose(name)
        travel = float((final[0] - rec.start_pos) @ d)
        if travel < distance - 0.01:
            raise _StopError(
                "failed",
                f"the block slipped in the jaws: it came {travel * 1000:.0f} of "
                f"{distance * 1000:.0f} mm",
            )
        outcome, reason = "extracted", f"pulled {travel * 1000:.0f} mm out along its axis"
        w.remove_block(name)
        arm.set_finger_collisions(True)
        robot.open_jaws(opening)
        rec.phase("retreat")
        robot.move_clear(robot.clear_point(robot.tcp(), d))
        return _finish(
            robot,
            rec,
            skill=skill,
            outcome=outcome,
            reason=reason,
            start_time=start_time,
            pull_window=pull_window,
            push_window=push_window,
            final_pose=final,
        )
    except _StopError as stop:
        return _finish_stopped(
            robot,
            rec,
            stop,
            name,
            dims.width_m,
            skill=skill,
            start_time=start_time,
            pull_window=pull_window,
            push_window=push_window,
        )


def _push_through(
    robot: Robot,
    rec: _Recorder,
    name: str,
    centre,
    d,
    limit,
    face_half,
    should_abort: AbortCheck | None = None,
) -> None:
    """Push the block with the nail until it protrudes ``push_depth_m`` from the far face."""
    w, arm, cfg = robot.world, robot.arm, robot.config
    dims = w.placements[name].dims
    tip = arm.config.tcp_to_tip_m
    orn = w.block_pose(name)[1]
    d = _axis_3d(orn, d)
    near_end = centre + d * dims.length_m / 2.0
    rec.phase("approach")
    stand = near_end + d * (cfg.standoff_m + tip)
    with w.left_alone():
        robot.close_nail(monitor=rec)
        robot.move_clear(robot.clear_point(stand, d), monitor=rec)
        robot.move_line(stand, cfg.free_speed_mps, attitude=_grip_attitude(orn, d), monitor=rec)
        robot.move_line(near_end + d * (cfg.pre_grasp_m + tip), cfg.near_speed_mps, monitor=rec)
        robot.hold_still(0.1, monitor=rec)
    arm.tare_wrist()
    rec.phase("push")
    pos_t = robot.block_pose_tower(name)[0]
    d_t = rotate_z(-robot.turntable.angle_rad()) @ d
    far_out = float(-(pos_t[:2] @ d_t[:2])) + dims.length_m / 2.0 - face_half
    depth = cfg.push_depth_m - far_out
    rec.work_along(d, push=True)
    rec.push_begin = len(rec.times)
    target = near_end - d * depth + d * tip

    def monitor() -> None:
        rec()
        f = rec.force[-1]
        if f > limit:
            raise _StopError("aborted", f"push force {f:.3f} N above {limit:.3f} N")
        # The push drags the levels beside the block as a pull does (measured: a centre
        # push of L11S1 moved L12S1 5.1 mm while the force stayed under its threshold).
        if should_abort is not None and should_abort(robot.world.time_s, f, robot):
            raise _StopError("aborted", "stopped by the abort check")

    # The nail's flat tip touches the block's end at its corners, as the flat jaws did: the
    # solver's uneven share turns the block as it slides, and it rubs its level-mates
    # (measured: an 18-level tower's L3S1 push dragged L3S2 5 mm, a fall). The pushed block's
    # orientation is held as a pull's is (Arm.hold; the idealization JengaWorld.pull_block
    # makes), its translation left to the push.
    arm.hold(w.block_ids[name], keep_tilt=True)
    # The closed fingertips are wider than the 0.1 mm gaps beside the block's end, and as the
    # nail goes in it also pushes the side blocks' ends: a loaded centre does not move below
    # the abort threshold, but its lightly loaded mate does (measured: L3S2 of an 18-level
    # tower slid 4.3 mm out the far face at 0.4 N, a fall). The nail touches the pushed
    # block only: the thin-blade idealization the grip makes (Arm.set_finger_collisions).
    arm.set_finger_collisions(False, except_bodies=[w.block_ids[name]])
    try:
        with robot.sliding():
            robot.move_line(
                target, cfg.push_speed_mps, accel_mps2=cfg.pull_accel_mps2, monitor=monitor
            )
    except _StopError:
        # Out of the slot as thin as it went in, then the fingers are solid again.
        arm.release_hold()
        robot._target = None  # from where the servos are, not where the push was going
        robot.move_line(
            robot.clear_point(robot.tcp(), d),
            cfg.back_off_speed_mps,
            accel_mps2=cfg.back_off_accel_mps2,
        )
        arm.set_finger_collisions(True)
        raise
    arm.release_hold()
    rec.phase("back out")
    # The pushed tower is frozen only once it rests, and thawed by anything within 2 mm.
    with w.left_alone():
        robot.hold_still(0.1, monitor=rec)
        robot.move_line(
            robot.clear_point(target, d),
            cfg.back_off_speed_mps,
            accel_mps2=cfg.back_off_accel_mps2,
            monitor=rec,
        )
    arm.set_finger_collisions(True)


# ----------------------------------------------------------------------------- placing
def next_place_slot(world: JengaWorld) -> tuple[int, int]:
    """Where the next block goes on top (Kimura et al.'s protocol).

    The centre of a new level first, then that level's side slots (slot 0, then slot 2).
    """
    present = world.present
    top = max((parse_block_name(n)[0] for n in present), default=-1)
    row = [f"L{top}S{s}" in present for s in range(3)]
    if all(row):
        return top + 1, 1
    if not row[1]:
        return top, 1
    return top, 0 if not row[0] else 2


def _pinned_below(robot: Robot, level: int):
    """Pin the levels more than ``SkillConfig.place_live_levels`` below ``level``."""
    keep = robot.config.place_live_levels
    w = robot.world
    if keep is None:
        return contextlib.nullcontext()
    return w.pinned(n for n in sorted(w.present) if parse_block_name(n)[0] < level - keep)


def place_on_top(
    robot: Robot,
    name: str,
    *,
    level: int | None = None,
    slot: int | None = None,
) -> SkillResult:
    """Place block ``name`` (one taken out earlier) on top of the tower.

    Parameters
    ----------
    robot : Robot
        The robot.
    name : str
        A block that is not in the tower (parked by an extraction or by
        :meth:`render.world.JengaWorld.remove_block`). Once placed it takes the name of its
        new slot (:meth:`render.world.JengaWorld.rename_block`); the result keeps the old
        name in ``block``.
    level, slot : int, optional
        Where it goes; by default :func:`next_place_slot`.

    Returns
    -------
    SkillResult
        ``alignment`` holds the block's error against the slot's nominal pose, measured after
        the tower has been watched for ``hold_s``. A block more than ``place_fail_mm`` (or as
        many degrees) off fails.
    """
    w = robot.world
    if level is None or slot is None:
        level, slot = next_place_slot(w)
    if not (0 <= slot <= 2 and 0 <= level <= w.levels):
        raise SkillError(
            f"no slot L{level}S{slot} on a tower of {w.levels} levels (the top is L{w.levels - 1})"
        )
    if name in w.present:
        raise SkillError(f"{name} is in the tower: take it out first")
    target = f"L{level}S{slot}"
    if target in w.present:
        raise SkillError(f"slot {target} is taken")
    with _running(robot, name):
        result = _place(robot, name, level, slot)
    if name != target and name in w.present and _rests_at_level(robot, name, level):
        # A misplaced block (more than place_fail_mm off) still lies on the top level: it
        # takes that level's slot name, or the world would keep it at the level it came from
        # (measured: a block misplaced 2.7 mm at L18S2 was still counted as L3S1).
        w.rename_block(name, target)
    return result


#: Clearance of a carried block's underside over the top; the hand climbs again (up to
#: ``_CARRY_CLIMBS`` times) when the block hangs more than ``_CARRY_SLACK_M`` short of it.
_CARRY_CLEARANCE_M = 0.006
_CARRY_SLACK_M = 0.001
_CARRY_CLIMBS = 3
#: While the hand carries the block across, it stops and climbs again whenever the block's
#: underside comes within this of the top (the block slips on in the jaws after the climbs).
_CARRY_GUARD_M = 0.002


def _level_axis_t(level: int) -> np.ndarray:
    """The long axis of a level's blocks in the tower frame (``TowerSpec.long_axis``)."""
    return np.array([0.0, 1.0, 0.0]) if level % 2 == 0 else np.array([1.0, 0.0, 0.0])


def check_place_reach(robot: Robot, level: int, slot: int, *, margin_m: float = 0.01) -> None:
    """Raise when the arm cannot carry a block over slot ``L{level}S{slot}`` and lower it.

    From the nominal tower, before anything moves: the turntable angle that points the slot's
    axis at the arm, the block's centre over the slot, the TCP where the jaws hold it (half a
    block length, less half the gripped stretch, toward the arm) at the carry height
    (:func:`place_on_top`: its underside ``_CARRY_CLEARANCE_M`` over the top), plus
    ``margin_m`` for a tower taller than nominal (dispersion, misplaced blocks) and for the
    climbs that make up a block slipped in the jaws.

    Raises
    ------
    jenga_play.kinematics.UnreachableError
        With the slot, the height and the arm's own reason.
    """
    spec, cfg = robot.world.spec, robot.arm.config
    h = spec.block_height_m
    nx, ny = spec.slot_center_xy_m(level, slot)
    axis_t = _level_axis_t(level)
    angle, sign = robot.aligning_angle(np.array([nx, ny, 0.0]), axis_t)
    rot = rotate_z(angle)
    toward_arm = rot @ (axis_t * sign)
    tcp = rot @ np.array([nx, ny, 0.0]) + toward_arm * (spec.block_length_m - cfg.grip_length_m) / 2
    tcp[2] = (level + 0.5) * h + _CARRY_CLEARANCE_M + margin_m
    try:
        kinematics.inverse(tcp, cfg)
    except kinematics.UnreachableError as exc:
        raise kinematics.UnreachableError(
            f"the arm cannot carry a block over L{level}S{slot} ({tcp[2] * 1000:.0f} mm up): {exc}"
        ) from None


def _underside_z(world: JengaWorld, body: int) -> float:
    """The lowest point of a block (its bounding box is exact for a box shape)."""
    return float(world.client.getAABB(body)[0][2])


def _climb(robot: Robot, rise_m: float, rec: _Recorder) -> float:
    """Take the hand straight up by ``rise_m`` at the near speed; returns its new height."""
    here = robot.tcp()
    z = float(here[2] + rise_m)
    robot.move_line([here[0], here[1], z], robot.config.near_speed_mps, monitor=rec)
    return z


def _rests_at_level(robot: Robot, name: str, level: int) -> bool:
    """Whether block ``name`` lies within half a block height of ``level``'s middle."""
    h = robot.world.spec.block_height_m
    z = float(robot.block_pose_tower(name)[0][2])
    return abs(z - (level + 0.5) * h) < 0.5 * h


def _place(robot: Robot, name: str, level: int, slot: int) -> SkillResult:
    w, arm, cfg = robot.world, robot.arm, robot.config
    spec = w.spec
    dims = w.placements[name].dims
    start_time = w.time_s
    rec = _Recorder(robot, name)
    below = [n for n in w.present if parse_block_name(n)[0] == level - 1]
    if level > 0 and not below:
        raise SkillError(f"level {level - 1} is empty: nothing to put L{level}S{slot} on")
    # The slot in the tower frame: nominal, resting on the highest block top below.
    nx, ny = spec.slot_center_xy_m(level, slot)
    support = max(
        (robot.block_pose_tower(n)[0][2] + w.placements[n].dims.height_m / 2.0 for n in below),
        default=0.0,
    )
    nominal_t = np.array([nx, ny, support + dims.height_m / 2.0])
    axis_t = _level_axis_t(level)
    # Slots lie along x on even levels and along y on odd ones; a side block goes a little out,
    # and clear of where the level's centre block really lies (a side block lowered onto the
    # edge of a centre placed 0.3 mm off rests on it, tilted, 6 mm high: measured, a fall).
    slot_dir = np.array([1.0, 0.0, 0.0]) if level % 2 == 0 else np.array([0.0, 1.0, 0.0])
    out = float(slot - 1)
    offset = cfg.place_side_gap_m * out
    centre = f"L{level}S1"
    if slot != 1 and centre in w.present:
        c = float(robot.block_pose_tower(centre)[0] @ slot_dir)
        half_widths = (w.placements[centre].dims.width_m + dims.width_m) / 2.0
        nominal_side = float(nominal_t @ slot_dir)
        clear = c + out * (half_widths + spec.lateral_clearance_m + cfg.place_side_gap_m)
        offset = out * max(out * (clear - nominal_side), cfg.place_side_gap_m)
    target_t = nominal_t + slot_dir * offset
    opening = min(arm.config.max_opening_m, dims.width_m + cfg.jaw_clearance_m)
    try:
        rec.phase("hand over")
        with w.left_alone():
            robot.home()
            robot.open_jaws(opening, monitor=rec)
            robot.hand_over(name)
        body = w.block_ids[name]
        rec.phase("turn")
        angle, sign = robot.aligning_angle(target_t, axis_t)
        robot.turn_to(angle, exclude=(name,))
        rot = rotate_z(robot.turntable.angle_rad())
        target = rot @ target_t
        d = rot @ (axis_t * sign)  # toward the arm
        # The block goes straight into its slot, flush with the face. The jaws close slowly
        # and the handed-over block falls a little meanwhile (measured: 0.8 mm, once 8 mm,
        # which carried it into the top of the tower): the TCP is placed so that the block,
        # where it really sits in the jaws, lands on the slot.
        tcp_now, hand_now = arm.tcp_pose()
        held_at = w.block_pose(name)[0]
        in_hand = hand_now.T @ (held_at - tcp_now)
        hand_then = kinematics.tcp_rotation(math.atan2(-d[1], -d[0]), *robot._attitude)
        tcp_at = target - hand_then @ in_hand
        hang = float(tcp_now[2] - held_at[2])
        # Carried with its underside 6 mm above everything on the tower (the new level's
        # blocks included), then lowered straight down. The hand-over pose is 30 mm above the
        # as-built top, so the straight line from there cannot touch a tower of that height;
        # a taller one (home is capped) is first climbed above, straight up beside it
        # (measured: carried at home height, the block for L19S0 knocked L19S1 off).
        carry_z = max(tcp_at[2] + 0.006, robot.tower_top_z() + hang + dims.height_m / 2.0 + 0.006)
        rec.work_along(np.array([0.0, 0.0, 1.0]))
        rec.phase("carry")
        here = robot.tcp()
        with w.left_alone():
            if here[2] < carry_z:
                robot.move_line([here[0], here[1], carry_z], cfg.near_speed_mps, monitor=rec)
            # The block can slip down in the jaws while the hand climbs (measured: 6.6 mm over
            # a 43 mm climb, which carried it into the top level of a 22-level tower, a
            # fall): it is taken 6 mm over the top from where it really hangs now.
            for _ in range(_CARRY_CLIMBS):
                short = robot.tower_top_z() + _CARRY_CLEARANCE_M - _underside_z(w, body)
                if short <= _CARRY_SLACK_M:
                    break
                carry_z = _climb(robot, short, rec)
            # Across to over the slot. The block may go on slipping down after the climbs
            # (measured, seed 11's 53rd attempt: its underside 6.3 mm under where the climbs
            # left it, 0.3 mm under a 26-level top, and it swept the top's centre 6 mm off,
            # a fall): whenever it comes within _CARRY_GUARD_M of the top the hand stops
            # and climbs back to the clearance before going on.
            top_z = robot.tower_top_z()  # the tower is frozen while the hand carries

            def guard() -> None:
                rec()
                if _underside_z(w, body) < top_z + _CARRY_GUARD_M:
                    raise _LowCarryError

            climbed = False
            for climb in range(_CARRY_CLIMBS + 1):
                tcp_now, hand_now = arm.tcp_pose()
                in_hand = hand_now.T @ (w.block_pose(name)[0] - tcp_now)
                tcp_at = target - hand_then @ in_hand
                try:
                    robot.move_line(
                        [tcp_at[0], tcp_at[1], carry_z],
                        cfg.carry_speed_mps,
                        accel_mps2=cfg.carry_accel_mps2,
                        monitor=guard if climb < _CARRY_CLIMBS else rec,
                    )
                    break
                except _LowCarryError:
                    climbed = True
                    robot._target = None  # from where the servos are
                    short = top_z + _CARRY_CLEARANCE_M - _underside_z(w, body)
                    carry_z = _climb(robot, short, rec)
            if climbed:
                # The block hangs lower in the jaws than when the hand set off: where it
                # hangs now decides where the hand goes down.
                tcp_now, hand_now = arm.tcp_pose()
                in_hand = hand_now.T @ (w.block_pose(name)[0] - tcp_now)
                tcp_at = target - hand_then @ in_hand
        arm.set_finger_collisions(False, except_bodies=[body])
        # From here the hand works at the top: the levels far under it carry the block and
        # do not move (SkillConfig.place_live_levels).
        with _pinned_below(robot, level):
            rec.phase("lower")
            # Down at the near speed to ``lower_slow_m`` over the slot, the tower frozen (it
            # thaws if anything comes within 2 mm): a side slot's carry passes over its new
            # level's centre block, 21 mm above the slot, which took 2.1 s of live physics at the
            # touch-down speed.
            above = tcp_at + np.array([0.0, 0.0, cfg.lower_slow_m])
            if robot.tcp()[2] > above[2] + 0.001:
                with w.left_alone():
                    robot.move_line(
                        above, cfg.near_speed_mps, accel_mps2=cfg.carry_accel_mps2, monitor=rec
                    )
            robot.hold_still(0.1, monitor=rec)
            arm.tare_wrist()
            weight = dims.mass_kg * w.physics.gravity_mps2

            def touch() -> None:
                rec()
                # Tared with the block hanging, the hand feels its weight come off when it rests.
                if rec.wrist[-1][2] > 0.5 * weight:
                    raise _TouchedError

            with contextlib.suppress(_TouchedError):
                robot.move_line(
                    tcp_at - np.array([0.0, 0.0, 0.002]),
                    cfg.push_speed_mps * 0.5,
                    accel_mps2=0.05,
                    monitor=touch,
                )
            robot._target = None  # hold where the servos are, not where the line would have gone
            robot.move_line(robot.tcp(), cfg.near_speed_mps, monitor=rec)
            rec.phase("release")
            robot.open_jaws(opening, monitor=rec)
            robot.held = None
            robot.hold_still(0.2, monitor=rec)
            rec.phase("retreat")
            # Open jaws slide off the placed block as they do after a stopped pull.
            with w.left_alone():
                robot.move_line(
                    robot.clear_point(robot.tcp(), d),
                    cfg.back_off_speed_mps,
                    accel_mps2=cfg.back_off_accel_mps2,
                    monitor=rec,
                )
            arm.set_finger_collisions(True)
        w.reference[name] = w.block_pose(name)
        final = w.block_pose(name)

        def alignment() -> dict[str, float]:
            return _alignment(robot, name, nominal_t, axis_t)

        now = alignment()
        reason = (
            f"placed at L{level}S{slot}, {now['error_mm']:.2f} mm and {now['yaw_deg']:.2f} deg "
            f"from the slot"
        )
        return _finish(
            robot,
            rec,
            skill="place",
            outcome="placed",
            reason=reason,
            start_time=start_time,
            final_pose=final,
            alignment=alignment,
        )
    except _StopError as stop:
        return _finish_stopped(
            robot, rec, stop, name, dims.width_m, skill="place", start_time=start_time
        )


def _alignment(robot: Robot, name: str, nominal_t, axis_t) -> dict[str, float]:
    """A placed block's position and yaw error against its slot's nominal pose."""
    pos_t, orn_t = robot.block_pose_tower(name)
    err = pos_t - np.asarray(nominal_t, float)
    along = float(err[:2] @ axis_t[:2])
    across = float(err[:2] @ np.array([-axis_t[1], axis_t[0]]))
    cos_yaw = min(1.0, abs(float(_block_axis(orn_t)[:2] @ axis_t[:2])))
    return {
        "lateral_mm": across * 1000,
        "axial_mm": along * 1000,
        "height_mm": float(err[2]) * 1000,
        "error_mm": math.hypot(across, along) * 1000,
        "yaw_deg": math.degrees(math.acos(cos_yaw)),
    }
