"""``jenga-play trials`` and ``jenga-play demo``: the papers' experiments and a short game.

Wired into ``jenga-play`` by :func:`register`. ``trials`` runs a protocol
(:mod:`jenga_play.trials`) for a strategy over seeded trials, in parallel with ``--workers``,
resumable with ``--resume``, and writes the run folder's summary, attempt log, figures and
report. ``demo`` plays one short game with perception in the loop and writes a report, the
figures and a rerun recording (:mod:`jenga_play.game_recording`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from jenga_vision.errors import JengaError

__all__ = ["register"]


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value


def register(sub) -> None:
    """Add the ``trials`` and ``demo`` subcommands to ``jenga-play``."""
    from jenga_play.strategies import STRATEGIES
    from jenga_play.trials import PROTOCOLS

    t = sub.add_parser(
        "trials",
        help="run a paper's experiment: seeded games of a protocol with a strategy",
        description=(
            "Run PROTOCOL's trials with STRATEGY on seeds S .. S+N-1, perception in the loop "
            "(the robot sees the tower with its cameras and the localization pipeline). "
            "Writes OUT/summary.json, OUT/attempts.jsonl (appended as each attempt ends), "
            "OUT/trials.jsonl, PNG figures and OUT/report.md beside the papers' numbers. "
            "Protocols: "
            + "; ".join(f"{k}: {v[0]}" for k, v in PROTOCOLS.items() if k != "demo")
            + "."
        ),
    )
    t.add_argument("--protocol", required=True, choices=[p for p in PROTOCOLS if p != "demo"])
    t.add_argument("--strategy", required=True, choices=sorted(STRATEGIES))
    t.add_argument("--trials", type=_positive_int, default=20, help="how many (default 20)")
    t.add_argument("--seed", type=int, default=0, help="the first seed (default 0)")
    t.add_argument("--out", required=True, help="the run folder")
    t.add_argument("--workers", type=_positive_int, default=1, help="parallel trials")
    t.add_argument("--resume", action="store_true", help="finish an interrupted run in OUT")
    t.add_argument("--force", action="store_true", help="start afresh even if OUT holds a run")
    t.add_argument(
        "--perception",
        choices=["vision", "truth"],
        default="vision",
        help="vision (default) or the simulator's truth (a labelled comparison only)",
    )
    t.add_argument(
        "--opponent",
        choices=["random", "greedy"],
        help="the versus protocol's opponent (default random)",
    )
    t.add_argument("--max-attempts", type=_positive_int, help="attempt limit per trial")
    t.add_argument("--max-turns", type=_positive_int, help="turn limit per trial")
    t.add_argument("--max-wall-s", type=_positive_float, help="wall-time limit per trial")
    t.add_argument(
        "--solver-iterations",
        type=_positive_int,
        help="the world's solver iterations (default 100, as the pulls')",
    )
    t.add_argument("--baseline", metavar="DIR", help="a run to show beside this one in the report")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=_cmd_trials)

    d = sub.add_parser(
        "demo",
        help="a short game with perception in the loop: report, figures, rerun recording",
        description=(
            "Play a short game on a 9-level tower with block dispersion: the robot looks at "
            "the tower (front camera, turntable turned for the other faces, localization "
            "pipeline), chooses with the strategy, pulls while the force sensor and the "
            "overhead motion monitor watch, and places each block on top. Writes "
            "OUT/report.md, OUT/summary.json, OUT/attempts.jsonl, figures and OUT/demo.rrd "
            "(open with `rerun OUT/demo.rrd`). A few minutes on two cores."
        ),
    )
    d.add_argument("--out", default="runs/demo", help="the results folder (default runs/demo)")
    d.add_argument("--seed", type=int, default=0, help="the tower's seed (default 0)")
    d.add_argument(
        "--strategy", choices=sorted(STRATEGIES), default="combined", help="default combined"
    )
    d.add_argument("--moves", type=_positive_int, default=3, help="blocks to take (default 3)")
    d.add_argument("--levels", type=int, default=9, help="tower levels (default 9)")
    d.add_argument("--perception", choices=["vision", "truth"], default="vision")
    d.add_argument("--no-rrd", action="store_true", help="no rerun recording")
    d.add_argument("--quiet", action="store_true", help="no progress output")
    d.set_defaults(func=_cmd_demo)


class _TrialBar:
    def __init__(self, total: int, quiet: bool) -> None:
        self.bar = None
        if not quiet:
            from tqdm import tqdm

            self.bar = tqdm(total=total, file=sys.stderr, unit="trial", leave=False)

    def __call__(self, trial: dict, done: int, total: int) -> None:
        if self.bar is not None:
            self.bar.n = done
            self.bar.set_postfix_str(
                f"seed {trial['seed']}: {trial['extracted']} out, {trial['attempts']} tries"
            )
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _cmd_trials(args: argparse.Namespace) -> int:
    from jenga_play.report import write_report
    from jenga_play.trials import run_trials

    if args.opponent is not None and args.protocol != "versus":
        raise JengaError("--opponent is for the versus protocol")
    if args.baseline is not None and not (Path(args.baseline) / "summary.json").exists():
        raise JengaError(f"--baseline {args.baseline}: no summary.json there")
    overrides = {
        "perception": args.perception,
        "opponent": args.opponent,
        "max_attempts": args.max_attempts,
        "max_turns": args.max_turns,
        "max_wall_s": args.max_wall_s,
        "physics": None,
    }
    if args.solver_iterations is not None:
        import dataclasses

        from jenga_play.game import GAME_PHYSICS

        overrides["physics"] = dataclasses.replace(
            GAME_PHYSICS, solver_iterations=args.solver_iterations
        )
    bar = _TrialBar(args.trials, args.quiet)
    try:
        summary = run_trials(
            args.protocol,
            args.strategy,
            trials=args.trials,
            seed=args.seed,
            out=args.out,
            workers=args.workers,
            resume=args.resume,
            force=args.force,
            overrides=overrides,
            on_trial=bar,
        )
    finally:
        bar.close()
    report = write_report(args.out, baseline_dir=args.baseline)
    ex = [t["extracted"] for t in summary["trials"]]
    mean = sum(ex) / len(ex) if ex else 0.0
    # The middle two's mean for an even count (sorted(ex)[n // 2] printed 17 for 8, 11, 17, 18).
    median = statistics.median(ex) if ex else 0
    print(
        f"{args.protocol} / {args.strategy} ({summary['perception']}): {len(ex)} trials, "
        f"blocks extracted mean {mean:.2f}, median {median:g}, max {max(ex, default=0)}; "
        f"collapsed {sum(t['collapsed'] for t in summary['trials'])}; report {report}"
    )
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from jenga_play.game import play
    from jenga_play.report import write_report
    from jenga_play.trials import _append_line, protocol_config, summarize

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise JengaError(f"{out} is a file, not a folder")
    if not (3 <= args.levels <= 18):
        raise JengaError(f"--levels must be between 3 and 18, got {args.levels}")
    out.mkdir(parents=True, exist_ok=True)
    for name in ("attempts.jsonl", "summary.json"):
        (out / name).unlink(missing_ok=True)
    config = protocol_config(
        "demo", levels=args.levels, max_turns=args.moves, perception=args.perception
    )
    observer = None
    if not args.no_rrd:
        from jenga_play.game_recording import GameRecorder

        observer = GameRecorder(str(out / "demo.rrd"))
    attempts_path = out / "attempts.jsonl"

    def on_attempt(rec: dict) -> None:
        _append_line(attempts_path, rec)
        if not args.quiet:
            print(
                f"  attempt {rec['attempt']}: {rec['block']} {rec['outcome']} "
                f"(peak {rec.get('peak_force_N') or 0:.3f} N, tower moved "
                f"{rec.get('movement_mm') or 0:.2f} mm; {rec['wall_s']:.0f} s)",
                file=sys.stderr,
                flush=True,
            )

    started = time.perf_counter()
    result = play(args.strategy, config, seed=args.seed, on_attempt=on_attempt, observer=observer)
    summary = summarize("demo", args.strategy, config, [result.to_dict()], [args.seed])
    summary["run_wall_s"] = round(time.perf_counter() - started, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    report = write_report(out)
    print(
        f"demo: {result.extracted} block(s) out and {result.placed} placed on top in "
        f"{result.attempts} attempt(s), {result.aborts} abort(s); tower "
        f"{'collapsed' if result.collapsed else 'standing'} at {result.final_levels} levels "
        f"({result.end_reason}); perception cells wrong: {result.perception_cell_errors}; "
        f"{result.wall_s:.0f} s. Report {report}"
        + ("" if args.no_rrd else f", recording {out / 'demo.rrd'}")
    )
    return 0
