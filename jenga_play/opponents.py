"""The robot's opponents in ``versus`` games: a human-like hand, not the arm.

An opponent sees the tower as it is (a person looks at it), picks a legal block by its
policy, pulls it out with a hand (:meth:`render.world.JengaWorld.pull_block`: a physics pull
at 3 cm/s along the block's length, out of whichever end its policy picks) and puts it on
top exactly (a person's hand places a block within a fraction of a millimetre; the world puts
it at the slot's nominal pose and lets it settle).

- ``random``: a random legal block (Kröger et al.'s random player, with a hand).
- ``greedy``: "human-like": a person pokes blocks and takes the one that gives; here the
  legal block carrying the least load (from the world's contact forces, what a finger feels),
  the lower one of a tie; it gives up a pull when the block resists (above 4 mu m g).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jenga_play.rules import legal_moves, place_slot
from jenga_vision.errors import JengaError
from jenga_vision.tower import parse_block_name
from render.frames import occupancy_of

__all__ = ["Move", "Opponent", "make_opponent"]


@dataclass(frozen=True)
class Move:
    """What the opponent did."""

    block: str
    outcome: str
    reason: str
    peak_force_N: float
    others_max_displacement_mm: float
    placed: bool
    collapsed: bool


def place_exactly(robot, name: str) -> str:
    """Put parked block ``name`` on top at its slot's nominal pose; returns the new name."""
    w = robot.world
    level, slot = place_slot(occupancy_of(w))
    spec = w.spec
    below = [n for n in w.present if parse_block_name(n)[0] == level - 1]
    support = max(
        (robot.block_pose_tower(n)[0][2] + w.placements[n].dims.height_m / 2.0 for n in below),
        default=0.0,
    )
    nx, ny = spec.slot_center_xy_m(level, slot)
    pos_t = np.array([nx, ny, support + w.placements[name].dims.height_m / 2.0 + 1e-5])
    yaw_t = spec.yaw_rad(level)
    angle = robot.turntable.angle_rad()
    c, s = math.cos(angle), math.sin(angle)
    pos = [c * pos_t[0] - s * pos_t[1], s * pos_t[0] + c * pos_t[1], pos_t[2]]
    orn = w.client.getQuaternionFromEuler([0.0, 0.0, yaw_t + angle])
    w.restore_block(name, (pos, orn))
    target = f"L{level}S{slot}"
    w.rename_block(name, target)
    w.settle(0.3)
    return target


class Opponent:
    """A policy and a hand."""

    name = "opponent"
    max_force_factor = math.inf

    def pick(self, robot, moves: list[str], rng: np.random.Generator) -> list[str]:
        """The legal moves in the order the opponent would try them."""
        raise NotImplementedError

    def move(self, robot, rng: np.random.Generator) -> Move | None:
        """Take one block out and put it on top; None when no legal move is left."""
        w = robot.world
        moves = legal_moves(occupancy_of(w))
        if not moves:
            return None
        limit = self.max_force_factor * w.physics.mu * w.spec.block_mass_kg * w.physics.gravity_mps2
        for name in self.pick(robot, moves, rng):
            direction = int(rng.choice([-1, 1]))
            result = w.pull_block(name, direction=direction, max_force_N=limit, hold_s=0.3)
            if result.outcome == "aborted":
                continue
            placed = False
            reason = result.reason
            if result.outcome == "extracted" and not result.collapsed:
                target = place_exactly(robot, name)
                placed = True
                reason += f"; placed at {target}"
            return Move(
                name,
                "extracted" if result.outcome == "extracted" else "failed",
                reason,
                float(result.peak_force_N),
                float(result.others_max_displacement_m * 1000),
                placed,
                bool(result.collapsed),
            )
        # Every legal block resisted the hand: the opponent cannot move.
        return None


class RandomOpponent(Opponent):
    """Random legal blocks, pulled whatever they feel like."""

    name = "random"

    def pick(self, robot, moves, rng):
        """A random order."""
        moves = list(moves)
        rng.shuffle(moves)
        return moves


class GreedyOpponent(Opponent):
    """The loosest legal block first (what a finger feels), giving up on resisting blocks."""

    name = "greedy"
    max_force_factor = 4.0

    def pick(self, robot, moves, rng):
        """Least load first, lower levels first on ties."""
        loads = robot.world.block_loads_N()
        return sorted(moves, key=lambda m: (round(loads.get(m, 0.0), 3), parse_block_name(m)))


def make_opponent(name: str) -> Opponent:
    """An opponent by name."""
    table = {"random": RandomOpponent, "greedy": GreedyOpponent}
    if name not in table:
        raise JengaError(f"unknown opponent {name!r}: choose random or greedy")
    return table[name]()
