"""Replay a kimura2010 game to one attempt and log that attempt's placement beside the truth.

Usage: ``python tools/place_replay.py SEED ATTEMPT [STRATEGY]`` (default ``combined``). The
game is played with no wall-time cap up to ATTEMPT (the simulation is deterministic, so it
takes the same path as a capped game until the cap ends it). During that attempt's placement
it prints where the slot is against the level it goes on (tower frame, mm), each phase of the
skill with the other blocks' largest displacement since the skill began, and every time that
displacement first passes 0.2, 0.5, 1, 2 and 4 mm: which block, the phase, the held block's
underside over the top and the wrist's vertical force.
"""

from __future__ import annotations

import sys

from jenga_play import game, skills
from jenga_play.trials import protocol_config
from jenga_vision.tower import parse_block_name

state = {"attempt": 0, "now": 0, "phase": "", "passed": 0}
_MARKS_MM = (0.2, 0.5, 1.0, 2.0, 4.0)


def _attempt(original):
    def attempt(self, choice, view):
        """Note which attempt is running before running it."""
        state["now"] = self.result.attempts + 1
        if state["now"] == state["attempt"]:
            print(f"attempt {state['now']}: {choice.name} ({choice.why})", flush=True)
        out = original(self, choice, view)
        if state["now"] == state["attempt"]:
            print(f"outcome {out}", flush=True)
        return out

    return attempt


def _top_report(robot, level: int, slot: int) -> None:
    """The slot's nominal place against the blocks of the level under it (tower frame)."""
    w, spec = robot.world, robot.world.spec
    nx, ny = spec.slot_center_xy_m(level, slot)
    print(f"placing at L{level}S{slot}: nominal ({nx * 1000:.2f}, {ny * 1000:.2f}) mm", flush=True)
    for lv in (level - 2, level - 1, level):
        for n in sorted(n for n in w.present if parse_block_name(n)[0] == lv):
            pos, _ = robot.block_pose_tower(n)
            s = parse_block_name(n)[1]
            ex, ey = spec.slot_center_xy_m(lv, s)
            top = (pos[2] + w.placements[n].dims.height_m / 2) * 1000
            print(
                f"  {n}: off its slot ({(pos[0] - ex) * 1000:+.2f}, {(pos[1] - ey) * 1000:+.2f})"
                f" mm, top at {top:.2f} mm",
                flush=True,
            )


def _place(original):
    def place(robot, name, level, slot):
        """Print the slot against the top, then place as before."""
        if state["now"] == state["attempt"]:
            _top_report(robot, level, slot)
            state["passed"] = 0
        out = original(robot, name, level, slot)
        if state["now"] == state["attempt"]:
            print(f"placement: {out.outcome}: {out.reason}", flush=True)
            _top_report(robot, level, slot)
        return out

    return place


def _phase(original):
    def phase(self, label):
        """Print each phase with the others' largest displacement so far."""
        if state["now"] == state["attempt"] and self.name:
            moved = self.others_displacement()
            worst = max(moved, key=moved.get) if moved else "-"
            mm = moved.get(worst, 0.0) * 1000
            print(f"t={self.robot.world.time_s:.2f} phase {label} (worst {worst} {mm:.2f} mm)")
            state["phase"] = label
        return original(self, label)

    return phase


def _tick(original):
    def tick(self):
        """Sample as before; print when the others' displacement passes a mark."""
        try:
            return original(self)
        finally:
            if state["now"] == state["attempt"] and state["passed"] < len(_MARKS_MM):
                moved = self.others_displacement()
                if moved:
                    worst = max(moved, key=moved.get)
                    mm = moved[worst] * 1000
                    while state["passed"] < len(_MARKS_MM) and mm > _MARKS_MM[state["passed"]]:
                        w = self.robot.world
                        under = float(w.client.getAABB(self.body)[0][2])
                        fz = float(self.wrist[-1][2]) if self.wrist else float("nan")
                        print(
                            f"t={w.time_s:.3f} [{state['phase']}] {worst} {mm:.2f} mm;"
                            f" held underside {under * 1000:.2f} mm,"
                            f" top {self.robot.tower_top_z() * 1000:.2f} mm, Fz {fz:+.3f} N",
                            flush=True,
                        )
                        state["passed"] += 1

    return tick


def _line(rec: dict) -> None:
    """One line per attempt, so a game that goes another way shows where."""
    print(
        f"#{rec['attempt']} {rec['mover']} {rec['block']} {rec['outcome']}"
        f" collapsed={rec['collapsed']}: {rec['reason'][:100]}",
        flush=True,
    )


def main() -> None:
    """Play to the attempt and print its placement."""
    seed, attempt = int(sys.argv[1]), int(sys.argv[2])
    strategy = sys.argv[3] if len(sys.argv) > 3 else "combined"
    state["attempt"] = attempt
    game.Game._attempt = _attempt(game.Game._attempt)
    skills._place = _place(skills._place)
    skills._Recorder.phase = _phase(skills._Recorder.phase)
    skills._Recorder.__call__ = _tick(skills._Recorder.__call__)
    config = protocol_config("kimura2010", max_attempts=attempt)
    r = game.play(strategy, config, seed=seed, on_attempt=_line)
    print(f"extracted {r.extracted} in {r.attempts} attempts, collapsed {r.collapsed}")
    print(f"{r.wall_s:.1f} s of wall time")


if __name__ == "__main__":
    main()
