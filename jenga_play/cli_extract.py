"""``jenga-play extract NAME``: one skill on a fresh tower, its outcome and force profile.

Wired into ``jenga-play`` by :func:`register`, which adds the ``extract`` subparser (its
``func(args) -> int`` runs the skill). The robot is built fresh: an 18-level tower with block
dispersion (``--levels``, ``--seed``, ``--no-dispersion``) on the turntable, the arm beside it;
the skill is :func:`jenga_play.skills.extract` (side blocks: grip the end and pull along the
axis; centre blocks: push, turn, grip and pull). ``--json`` prints the ``jenga-play extract``
contract of DESIGN.md (``outcome``, ``reason``, ``peak_force_N``,
``others_max_displacement_mm``) with the details; ``--rrd`` records the tower, the arm and the
turntable in 3D and the forces over time for the rerun viewer.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from jenga_play import skills
from jenga_play.world_recording import WorldRecorder
from jenga_vision.errors import JengaError
from jenga_vision.tower import DispersionConfig, TowerSpec, parse_block_name

__all__ = ["register", "run_extract"]


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``extract`` subcommand to ``jenga-play``'s subparsers."""
    p = subparsers.add_parser(
        "extract",
        help="extract one block from a fresh simulated tower with the arm",
        description=(
            "Build a fresh tower on the turntable with the 5-DOF arm beside it and extract one "
            "block: a side block is gripped at its end and pulled out along its axis, a centre "
            "block is pushed through with the fingertip, the table turned and the block gripped "
            "and pulled (Kimura et al. Figs. 13-14). Prints the outcome (extracted, aborted or "
            "failed, with the reason), the peak pull force against mu * (N_above + N_below) "
            "from the world's contacts, the other blocks' largest displacement and the force "
            "profile. Forces in N, distances in mm."
        ),
    )
    p.add_argument("name", metavar="NAME", help="the block, L{level}S{slot}, e.g. L8S0")
    p.add_argument("--json", action="store_true", help="print the extract contract as JSON")
    p.add_argument("--rrd", metavar="OUT.rrd", help="save a rerun recording of the run")
    p.add_argument("--levels", type=int, default=18, help="tower levels (default 18)")
    p.add_argument("--seed", type=int, default=0, help="seed of the tower's dispersion")
    p.add_argument(
        "--no-dispersion", action="store_true", help="nominal blocks (every block clamped)"
    )
    p.add_argument(
        "--max-force",
        type=float,
        default=None,
        metavar="N",
        help="abort when the pull force exceeds N newtons (the force-threshold judgment)",
    )
    p.add_argument(
        "--profile", action="store_true", help="with --json, include the force profile samples"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_extract)
    return p


def _check(args: argparse.Namespace) -> None:
    level, _ = parse_block_name(args.name)
    if not (isinstance(args.levels, int) and 3 <= args.levels <= 18):
        raise JengaError(f"--levels must be between 3 and 18, got {args.levels}")
    if level >= args.levels:
        raise JengaError(f"block {args.name} is not in a tower of {args.levels} levels")
    if args.max_force is not None and not (math.isfinite(args.max_force) and args.max_force > 0):
        raise JengaError(f"--max-force must be a positive number, got {args.max_force}")
    if args.rrd is not None:
        parent = Path(args.rrd).resolve().parent
        if not parent.is_dir():
            raise JengaError(f"cannot write {args.rrd}: no folder {parent}")


def run_extract(args: argparse.Namespace) -> int:
    """Run the ``extract`` subcommand; returns the exit status."""
    _check(args)
    wall = time.perf_counter()
    robot = skills.Robot.build(
        TowerSpec(levels=args.levels),
        seed=args.seed,
        dispersion=None if args.no_dispersion else DispersionConfig(),
    )
    try:
        recorder = WorldRecorder.to_file(robot, args.rrd) if args.rrd else None
        progress = None if args.quiet else _Progress(robot)
        try:
            result = skills.extract(robot, args.name, max_force_N=args.max_force)
        finally:
            if progress is not None:
                progress.close()
        if recorder is not None:
            recorder.finish(result)
    finally:
        robot.close()
    if args.json:
        out = result.to_dict(profile=args.profile)
        out["seed"] = args.seed
        out["levels"] = args.levels
        out["wall_s"] = round(time.perf_counter() - wall, 3)
        print(json.dumps(out, allow_nan=False))
    else:
        print(_text(result, time.perf_counter() - wall))
    return 0


def _text(r: skills.SkillResult, wall_s: float) -> str:
    t0 = r.phases[0][0] if r.phases else 0.0
    lines = [
        f"{r.block}: {r.outcome} ({r.reason})",
        f"peak pull force {r.peak_force_N:.4f} N; mu * (N_above + N_below) at the peak "
        f"{r.peak_model_force_N:.4f} N; other blocks moved at most "
        f"{r.others_max_displacement_m * 1000:.2f} mm",
        f"{r.duration_s:.1f} s simulated in {wall_s:.1f} s; phases: "
        + ", ".join(f"{p} {t - t0:.2f}s" for t, p in r.phases),
        "force profile (the pull and push phases):",
        f"{'t_s':>8} {'travel_mm':>10} {'force_N':>9} {'mu_N_N':>9}",
    ]
    starts = {p: t for t, p in r.phases}
    keep = np.zeros(r.times_s.size, bool)
    for label in ("push", "pull"):
        if label in starts:
            after = [t for t, p in r.phases if t > starts[label]]
            end = min(after) if after else np.inf
            keep |= (r.times_s >= starts[label]) & (r.times_s < end)
    idx = np.flatnonzero(keep)
    for i in idx[:: max(1, idx.size // 24)]:
        lines.append(
            f"{r.times_s[i] - t0:>8.3f} {r.travel_m[i] * 1000:>10.2f} "
            f"{r.force_N[i]:>9.4f} {r.model_force_N[i]:>9.4f}"
        )
    return "\n".join(line for line in lines if line)


class _Progress:
    """A tqdm bar over simulated time, showing the current phase."""

    def __init__(self, robot: skills.Robot) -> None:
        from tqdm import tqdm

        self.robot = robot
        self.start = robot.world.time_s
        self.bar = tqdm(
            total=None,
            file=sys.stderr,
            leave=False,
            bar_format="{desc}: {n:.1f} s simulated [{elapsed}]",
        )
        self.shown = 0.0
        robot.observers.append(self)

    def __call__(self, robot: skills.Robot) -> None:
        t = robot.world.time_s - self.start
        if t - self.shown >= 0.25:
            events = robot.arm.log.events
            self.bar.set_description(events[-1][1] if events else "start", refresh=False)
            self.bar.update(t - self.shown)
            self.shown = t

    def close(self) -> None:
        self.bar.close()
        if self in self.robot.observers:
            self.robot.observers.remove(self)
