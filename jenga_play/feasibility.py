"""Wang et al.'s Removal Feasibility Planner: try a removal in physics before doing it.

The planner builds a copy of the tower from what the robot perceived (nominal blocks at the
perceived occupancy: the real blocks' micrometre height differences are not something a
camera measures), settles it, takes the chosen block out and watches whether the copy stands.
A removal whose copy falls is not attempted; the Block Removal Planner is asked for another
block. Copies are cached by occupancy, so one turn's several questions about the same tower
cost one build.

The check is ``"remove"`` by default (the block vanishes; 0.5 s of watching — the question is
whether the rest stands without it) or ``"pull"`` (the block is pulled out along its axis in the
copy, which also asks whether pulling it drags the blocks above; about three times the cost).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from jenga_vision.errors import ImpossibleTowerError, JengaError
from jenga_vision.tower import TowerSpec, parse_block_name, validate_occupancy

if TYPE_CHECKING:
    from render.world import PhysicsConfig

__all__ = ["Feasibility", "FeasibilityConfig", "FeasibilityPlanner"]


@dataclass(frozen=True)
class FeasibilityConfig:
    """How the copy is built and judged.

    Parameters
    ----------
    mode : {"remove", "pull"}
        Instant removal or a physics pull of the block.
    settle_s : float
        Settling of the copy before the removal.
    watch_s : float
        How long the copy is watched after the removal.
    max_drift_m : float
        A removal whose copy moves more than this (any block, from its settled pose) is too
        risky even when the copy stands: in ``combined`` games (seeds 0-3, 326 attempts),
        blocks whose copy drifted 2-3 mm came out 0 times in 18 attempts and over 3 mm 2
        times in 72, with 2 falls and 14 aborts for motion; under 1 mm, 55 of 222.
    """

    mode: str = "remove"
    settle_s: float = 0.3
    watch_s: float = 0.5
    max_drift_m: float = 0.002

    def __post_init__(self) -> None:
        if self.mode not in ("remove", "pull"):
            raise JengaError(f"feasibility mode must be 'remove' or 'pull', got {self.mode!r}")
        if not (self.settle_s >= 0 and self.watch_s > 0 and self.max_drift_m > 0):
            raise JengaError("feasibility needs settle_s >= 0, watch_s > 0 and max_drift_m > 0")


@dataclass(frozen=True)
class Feasibility:
    """The planner's answer for one block."""

    name: str
    feasible: bool
    reason: str
    wall_s: float

    def to_dict(self) -> dict:
        """JSON form."""
        return {
            "name": self.name,
            "feasible": self.feasible,
            "reason": self.reason,
            "wall_s": round(self.wall_s, 3),
        }


class FeasibilityPlanner:
    """Simulates removals on copies of a perceived tower.

    Parameters
    ----------
    spec : TowerSpec
        The nominal block; the copy's height follows the occupancy it is given.
    config : FeasibilityConfig
        Mode and timings.
    physics : PhysicsConfig, optional
        The copy's solver settings (a game passes its world's); the world's defaults if None.
        A copy at 50 solver iterations of a tall perceived tower creeps by itself: in a
        ``combined`` game at 100 iterations every removal of its last turns was rejected,
        its copy having moved 2.0-5.1 mm in the 0.5 s watch whatever was removed.
    """

    def __init__(
        self,
        spec: TowerSpec = TowerSpec(),
        config: FeasibilityConfig = FeasibilityConfig(),
        physics: PhysicsConfig | None = None,
    ):
        self.spec = spec
        self.config = config
        self.physics = physics
        self._key: tuple | None = None
        self._world = None
        self._settled = None
        self._answers: dict[str, Feasibility] = {}
        self.checks = 0

    def close(self) -> None:
        """Free the copy."""
        if self._world is not None:
            self._world.close()
            self._world = None
            self._key = None

    def __enter__(self) -> FeasibilityPlanner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _copy(self, occupancy: tuple[tuple[int, ...], ...]):
        from dataclasses import replace

        from render.world import JengaWorld, PhysicsConfig

        if self._key == occupancy and self._world is not None:
            return self._world
        self.close()
        validate_occupancy(occupancy, levels=len(occupancy))
        spec = replace(self.spec, levels=len(occupancy))
        world = JengaWorld(
            spec,
            seed=0,
            dispersion=None,
            occupancy=[list(r) for r in occupancy],
            physics=PhysicsConfig() if self.physics is None else self.physics,
            visual=False,
        )
        try:
            world.settle(self.config.settle_s)
        except JengaError:
            world.close()
            raise
        self._world, self._key = world, occupancy
        self._settled = world.save_state()
        self._answers = {}
        return world

    def check(self, occupancy, name: str) -> Feasibility:
        """Whether the perceived tower ``occupancy`` stands once ``name`` is out.

        A perceived tower that cannot be built (an impossible occupancy) or that falls while
        settling answers infeasible with the reason, rather than raising: the robot's view
        was wrong, and the game goes on with another block or a new look.
        """
        occ = tuple(tuple(int(v) for v in row) for row in occupancy)
        start = time.perf_counter()
        level, slot = parse_block_name(name)
        if not (0 <= level < len(occ)) or not occ[level][slot]:
            return Feasibility(name, False, "not in the perceived tower", 0.0)
        try:
            world = self._copy(occ)
        except (ImpossibleTowerError, JengaError) as exc:
            return Feasibility(name, False, f"the perceived tower cannot stand: {exc}", 0.0)
        if name in self._answers:
            return self._answers[name]
        self.checks += 1
        world.restore_state(self._settled)
        world.set_reference()
        if self.config.mode == "pull":
            direction = -1 if slot != 2 or level % 2 == 0 else 1
            result = world.pull_block(name, direction=direction, hold_s=self.config.watch_s)
            feasible = result.outcome == "extracted" and not result.collapsed
            reason = result.reason
        else:
            world.remove_block(name)
            verdict = world.watch(self.config.watch_s)
            drift_mm = verdict.max_drift_m * 1000
            limit_mm = self.config.max_drift_m * 1000
            feasible = not verdict.collapsed and drift_mm <= limit_mm
            if verdict.collapsed:
                reason = f"the copy falls ({verdict.worst_block} moved {drift_mm:.1f} mm)"
            elif not feasible:
                reason = f"the copy moves {drift_mm:.2f} mm: too much (limit {limit_mm:.2f} mm)"
            else:
                reason = f"the copy stands (drift {drift_mm:.2f} mm)"
        answer = Feasibility(name, feasible, reason, time.perf_counter() - start)
        self._answers[name] = answer
        return answer
