"""The ``jenga-play`` command: the force model's margins, skills, the papers' trials, a demo.

Subcommands are argparse subparsers, each a ``_cmd_<name>(args) -> int`` function: ``margins``
here, ``extract`` (:mod:`jenga_play.cli_extract`), ``trials`` and ``demo``
(:mod:`jenga_play.cli_trials`). Every user-facing
failure is a :class:`jenga_vision.errors.JengaError` (or an unreadable file) and comes out as
one line, ``jenga-play: error: ...``, with exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import NoReturn

from jenga_play.margins import MarginReport, rank_candidates
from jenga_play.tower_state import load_state
from jenga_vision.errors import JengaError

__all__ = ["main"]

PROG = "jenga-play"


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, like every other error."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog.split()[0]}: error: {message} (see --help)\n")


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG,
        description=(
            "Play Jenga the way Wang et al. (2009) and Kimura et al. (2010) did: the force "
            "model's margins, the arm's skills, the papers' experiments and a demo game."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    m = sub.add_parser(
        "margins",
        help="stability margins and the ranked blocks to remove, for a tower state",
        description=(
            "Solve Kimura et al.'s static force model for a jenga-tower/1 state and print, per "
            "block, whether the tower stays stable without it, the upper and lower margins "
            "(eqs. 5, 8), the integrated margin (eq. 9), the expected pull force (eq. 7) and "
            "the rank among the candidates. Forces in N."
        ),
    )
    m.add_argument("state", metavar="STATE.json", help="a jenga-tower/1 file, or - for stdin")
    m.add_argument(
        "--json",
        action="store_true",
        help="print the margins contract (stable, candidates, layers with contact forces)",
    )
    m.set_defaults(func=_cmd_margins)
    from jenga_play import cli_extract  # pybullet only once that command runs

    cli_extract.register(sub)
    from jenga_play import cli_trials

    cli_trials.register(sub)
    return parser


def _fmt(x: float, width: int = 9) -> str:
    return f"{'inf':>{width}}" if math.isinf(x) else f"{x:>{width}.4f}"


def _table(report: MarginReport) -> str:
    st = report.forces.state
    cands = report.candidates()
    lines = [
        f"tower: {st.levels} levels, {len(report.blocks)} blocks, mu {st.mu:g}; "
        f"statically stable: {'yes' if report.stable else 'no'}; "
        f"{len(cands)} candidate{'s' if len(cands) != 1 else ''}",
    ]
    if not report.stable:
        lines.append("unstable blocks: " + ", ".join(report.forces.unstable_blocks()))
    lines.append(
        f"{'rank':>4}  {'block':<6} {'legal':<5} {'stable_after':<12} {'f_umargin_N':>11} "
        f"{'f_lmargin_N':>11} {'margin_N':>9} {'pull_N':>9}  dir"
    )
    for b in report.ordered():
        rank = str(b.rank) if b.rank is not None else "-"
        lines.append(
            f"{rank:>4}  {b.name:<6} {'yes' if b.legal else 'no':<5} "
            f"{'yes' if b.stable_after_removal else 'no':<12} {_fmt(b.f_umargin_N, 11)} "
            f"{_fmt(b.f_lmargin_N, 11)} {_fmt(b.margin_N)} {_fmt(b.pull_force_N)}  "
            f"{b.direction} ({b.pull_axis})"
        )
    return "\n".join(lines)


def _cmd_margins(args: argparse.Namespace) -> int:
    state = load_state(args.state)
    report = rank_candidates(state)
    if args.json:
        print(json.dumps(report.to_dict(), allow_nan=False))
    else:
        print(_table(report))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``jenga-play``; returns the exit status (2 on bad input)."""
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, already printed)
        return int(exc.code or 0)
    try:
        return int(args.func(args))
    except JengaError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head and the like
        return 0


if __name__ == "__main__":
    sys.exit(main())
