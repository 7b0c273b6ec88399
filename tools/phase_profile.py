"""Wall and simulated time of a combined kimura2010 game's first attempts, by skill phase.

Usage: ``python tools/phase_profile.py SEED ATTEMPTS ["{SkillConfig overrides}"]``, e.g.
``python tools/phase_profile.py 1 25 "{'place_live_levels': None}"``. Keys end in ``~F``
where the tower was frozen. This machine is shared: compare two builds run at the same time.
"""

from __future__ import annotations

import ast
import collections
import sys
import time

from jenga_play import feasibility, game
from jenga_play.skills import SkillConfig
from jenga_play.trials import protocol_config
from render import arm, world

phase = ["setup"]
context: list[str] = []
wall: collections.Counter = collections.Counter()
sim: collections.Counter = collections.Counter()


def _mark(original):
    def mark(self, text):
        """Note the skill's phase, then log it as before."""
        phase[0] = text
        return original(self, text)

    return mark


def _step(original):
    def step(self, seconds):
        """Step, and charge the time to the current context and phase."""
        t = time.perf_counter()
        original(self, seconds)
        key = "/".join(context) + ":" + phase[0] + ("~F" if self.frozen else "")
        wall[key] += time.perf_counter() - t
        sim[key] += seconds

    return step


def _wrap(owner, attr: str, label: str) -> None:
    original = getattr(owner, attr)

    def timed(*args, **kwargs):
        """Run the method inside ``label``'s context and add its wall time to the total."""
        context.append(label)
        t = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            context.pop()
            wall["TOTAL:" + label] += time.perf_counter() - t

    setattr(owner, attr, timed)


def main() -> None:
    """Play the attempts and print the table."""
    seed, attempts = int(sys.argv[1]), int(sys.argv[2])
    overrides = ast.literal_eval(sys.argv[3]) if len(sys.argv) > 3 else {}
    arm.Arm.mark = _mark(arm.Arm.mark)
    world.JengaWorld.step = _step(world.JengaWorld.step)
    _wrap(game.Game, "_look", "look")
    _wrap(game.Game, "_attempt", "attempt")
    _wrap(game.Game, "_place", "place")
    _wrap(feasibility.FeasibilityPlanner, "check", "feas")
    config = protocol_config("kimura2010", max_attempts=attempts, skills=SkillConfig(**overrides))
    t0 = time.perf_counter()
    r = game.play("combined", config, seed=seed)
    took = time.perf_counter() - t0
    print(
        f"extracted {r.extracted} in {r.attempts} attempts: wall {took:.1f} s, sim {r.sim_s:.1f} s"
    )
    for key, w in sorted(wall.items(), key=lambda kv: -kv[1]):
        s = sim.get(key, 0.0)
        print(f"{key:<28} wall {w:7.1f} sim {s:7.1f}" + (f"  wall/sim {w / s:.2f}" if s else ""))


if __name__ == "__main__":
    main()
