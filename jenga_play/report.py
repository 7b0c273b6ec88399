"""Reports of a results folder: our figures beside the papers', the papers' plots, force profiles.

A game or an experiment protocol (``jenga-play trials``, ``jenga-play demo``) writes a results
folder ``DIR``:

``DIR/summary.json``
    ``{"protocol": ..., "strategy": ..., "opponent": ..., "perception": ..., "trials": [...],
    "config": {...}}``; each trial holds at least ``seed``, ``attempts``, ``extracted``,
    ``aborts``, ``collapsed`` and ``final_levels`` (the DESIGN.md contract), and may hold
    ``aborts_motion``, ``aborts_force``, ``placed``, ``end_reason``, ``wall_s``, ``loser``.
``DIR/attempts.jsonl``
    One JSON object per attempt, appended as the run goes (``trial``, ``attempt``, ``mover``,
    ``block``, ``outcome``, forces, ``collapsed``, an optional force ``profile``, ...).

This module turns such a folder into ``DIR/report.md`` and the papers' figures as PNGs:

- ``wang2009`` (Wang et al. 2009: 9-level tower, side blocks of levels 1-8 pre-pulled; their
  robot extracted at most 5 and on average 2.7 blocks of 8 possible): per-trial attempts,
  extractions and motion aborts (their Fig. 5), the success percentage per trial (Fig. 6).
- ``kimura2010`` (Kimura et al. 2010: the full 18-level tower, every block put on top until the
  tower fails; their robot removed more than 12 blocks, we take 13 as the paper's bar; Kröger et
  al.'s random-choice robot put 29 blocks on top; the human record is 40 2/3 levels): the
  histogram of blocks removed per trial (Fig. 17), with an optional baseline run beside it.
- ``versus`` (the robot against an opponent policy, turn by turn until the tower falls): who
  made it fall, per opponent (like Kimura et al.'s Fig. 18).
- ``demo``: the per-trial figures only.

Every protocol also gets the force profiles of the attempts that logged one. The functions
are pure (inputs in, a string, a dict or a written PNG out); plots are drawn with matplotlib's
Agg canvas through :class:`matplotlib.figure.Figure`, never through ``pyplot``, so nothing
needs a display and no global backend is switched.
"""

from __future__ import annotations

import json
import math
import statistics
import warnings
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from jenga_vision.errors import JengaError

__all__ = [
    "KIMURA_BAR_BLOCKS",
    "KIMURA_BLOCKS_REMOVED",
    "KROGER_RANDOM_PLACED",
    "PROTOCOLS",
    "WANG_AVERAGE_EXTRACTED",
    "WANG_MAX_EXTRACTED",
    "WANG_POSSIBLE",
    "attempt_stats",
    "moves_table",
    "paper_table",
    "plot_blocks_histogram",
    "plot_force_profiles",
    "plot_success",
    "plot_versus",
    "plot_wang_trials",
    "read_attempts",
    "read_summary",
    "stats_markdown",
    "trial_stats",
    "validate_summary",
    "write_report",
]

PROTOCOLS = ("wang2009", "kimura2010", "versus", "demo")

# Wang et al. 2009: blocks extracted per trial, of the 8 pre-pulled side blocks of levels 1-8.
WANG_MAX_EXTRACTED = 5
WANG_AVERAGE_EXTRACTED = 2.7
WANG_POSSIBLE = 8
# Kimura et al. 2010 (Fig. 17): their robot removed "more than 12" blocks; 13 is our bar.
KIMURA_BLOCKS_REMOVED = 12
KIMURA_BAR_BLOCKS = 13
# Kröger et al.'s random-choice robot put 29 blocks on top (quoted by Kimura et al.).
KROGER_RANDOM_PLACED = 29
# The human record quoted by Kimura et al.: 40 2/3 levels, i.e. 40 * 3 + 2 = 122 blocks, of
# which 122 - 18 * 3 = 68 were put on top of the full 18-level tower.
HUMAN_RECORD_LEVELS = "40 2/3"
HUMAN_RECORD_PLACED = 40 * 3 + 2 - 18 * 3

_CONTRACT_INT_KEYS = ("seed", "attempts", "extracted", "aborts", "final_levels")
_OUTCOME_COLOURS = {
    "extracted": "tab:green",
    "aborted_motion": "tab:orange",
    "aborted_force": "tab:purple",
    "failed": "tab:red",
    "rejected_feasibility": "tab:gray",
}
_FIG_NAMES = {
    "trials": "fig5_trials.png",
    "success": "fig6_success.png",
    "blocks": "fig17_blocks_removed.png",
    "versus": "fig18_versus.png",
    "force": "force_profiles.png",
}
_LOSERS = ("robot", "opponent", "none", "unknown")


# --------------------------------------------------------------------------- reading


def read_attempts(path: str | Path) -> list[dict[str, Any]]:
    """Read a per-attempt JSON-lines log.

    Parameters
    ----------
    path : str or Path
        The ``attempts.jsonl`` file, or the results folder that holds it.

    Returns
    -------
    list of dict
        One dict per attempt, in file order. Blank lines are skipped. A last line that is not
        valid JSON is taken for the half-written line of an interrupted run: it is dropped with
        a :class:`UserWarning`.

    Raises
    ------
    JengaError
        If the file cannot be read, or a line before the last one is not a JSON object; the
        message names the file and the 1-based line number.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "attempts.jsonl"
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise JengaError(f"{p}: cannot read the attempts log ({exc.strerror or exc})") from exc
    lines = text.splitlines()
    last = max((i for i, line in enumerate(lines) if line.strip()), default=-1)
    out: list[dict[str, Any]] = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            if i == last:
                warnings.warn(
                    f"{p}:{i + 1}: dropped a truncated last line (an interrupted run?)",
                    stacklevel=2,
                )
                break
            raise JengaError(f"{p}:{i + 1}: malformed attempt line: {exc.msg}") from exc
        if not isinstance(record, dict):
            raise JengaError(
                f"{p}:{i + 1}: an attempt line must be a JSON object, not {type(record).__name__}"
            )
        out.append(record)
    return out


def read_summary(path: str | Path) -> dict[str, Any]:
    """Read and check a results folder's ``summary.json``.

    Parameters
    ----------
    path : str or Path
        The ``summary.json`` file, or the results folder that holds it.

    Returns
    -------
    dict
        The summary, checked by :func:`validate_summary`.

    Raises
    ------
    JengaError
        If the file is missing, is not JSON, or is not a valid summary.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "summary.json"
    try:
        summary = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise JengaError(f"{p}: cannot read the summary ({exc.strerror or exc})") from exc
    except json.JSONDecodeError as exc:
        raise JengaError(f"{p}:{exc.lineno}: summary is not valid JSON: {exc.msg}") from exc
    validate_summary(summary, source=str(p))
    return summary


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def validate_summary(summary: Any, *, source: str = "summary") -> None:
    """Check that a summary follows the results contract.

    Parameters
    ----------
    summary : Any
        The parsed ``summary.json``.
    source : str, optional
        What to name in error messages (a file path).

    Raises
    ------
    JengaError
        If it is not an object, its ``protocol`` is not one of :data:`PROTOCOLS`, ``trials`` is
        not a list, or a trial lacks a contract key (``seed``, ``attempts``, ``extracted``,
        ``aborts``: non-negative integers, ``final_levels``: an integer, ``collapsed``: a
        boolean) or holds a non-numeric ``wall_s``.
    """
    if not isinstance(summary, Mapping):
        raise JengaError(f"{source}: a summary must be a JSON object, not {type(summary).__name__}")
    protocol = summary.get("protocol")
    if protocol not in PROTOCOLS:
        raise JengaError(
            f"{source}: unknown protocol {protocol!r} (expected one of {', '.join(PROTOCOLS)})"
        )
    trials = summary.get("trials")
    if not isinstance(trials, list):
        raise JengaError(f"{source}: 'trials' must be a list")
    for k, t in enumerate(trials):
        where = f"{source}: trials[{k}]"
        if not isinstance(t, Mapping):
            raise JengaError(f"{where} must be an object")
        for key in _CONTRACT_INT_KEYS:
            if key not in t:
                raise JengaError(f"{where} lacks {key!r}")
            if not _is_int(t[key]):
                raise JengaError(f"{where}.{key} must be an integer, not {t[key]!r}")
            if key != "final_levels" and t[key] < 0 and key != "seed":
                raise JengaError(f"{where}.{key} must not be negative ({t[key]})")
        if not isinstance(t.get("collapsed"), bool):
            raise JengaError(f"{where}.collapsed must be true or false")
        for key in ("aborts_motion", "aborts_force", "placed"):
            if t.get(key) is not None and not _is_int(t[key]):
                raise JengaError(f"{where}.{key} must be an integer or null, not {t[key]!r}")
        if t.get("wall_s") is not None and not _is_num(t["wall_s"]):
            raise JengaError(f"{where}.wall_s must be a number or null, not {t['wall_s']!r}")


# --------------------------------------------------------------------------- statistics


def _describe(values: Iterable[Any]) -> dict[str, Any]:
    """Count, mean, median, min, max, sample std and sum of the numbers among ``values``."""
    v = [x for x in values if _is_num(x) and not (isinstance(x, float) and math.isnan(x))]
    if not v:
        return {
            "n": 0,
            "mean": None,
            "median": None,
            "min": None,
            "max": None,
            "std": None,
            "sum": None,
        }
    return {
        "n": len(v),
        "mean": float(statistics.fmean(v)),
        "median": float(statistics.median(v)),
        "min": min(v),
        "max": max(v),
        "std": float(statistics.stdev(v)) if len(v) > 1 else None,
        "sum": sum(v),
    }


def _success_pct(trial: Mapping[str, Any]) -> float | None:
    return 100.0 * trial["extracted"] / trial["attempts"] if trial["attempts"] > 0 else None


def _group_attempts(attempts: Iterable[Mapping[str, Any]] | None) -> dict[Any, list[Mapping]]:
    groups: dict[Any, list[Mapping]] = {}
    for a in attempts or ():
        groups.setdefault(a.get("trial"), []).append(a)
    return groups


def _loser(trial: Mapping[str, Any], trial_attempts: Sequence[Mapping[str, Any]] = ()) -> str:
    """Who made the tower fall: ``robot``, ``opponent``, ``none`` (it stood) or ``unknown``."""
    loser = trial.get("loser")
    if loser in ("robot", "opponent"):
        return loser
    if not trial.get("collapsed"):
        return "none"
    for a in trial_attempts:
        if a.get("collapsed") and a.get("mover") in ("robot", "opponent"):
            return a["mover"]
    return "unknown"


def trial_stats(summary: Mapping[str, Any]) -> dict[str, Any]:
    """Per-trial statistics of a run.

    Parameters
    ----------
    summary : dict
        A results summary (see the module docstring); it is checked first.

    Returns
    -------
    dict
        ``protocol``, ``strategy``, ``n_trials``; for each of ``extracted``, ``attempts``,
        ``aborts``, ``aborts_motion``, ``aborts_force``, ``placed``, ``final_levels``,
        ``success_pct`` (100 * extracted / attempts, trials with attempts only) and ``wall_s``
        a dict of ``n``, ``mean``, ``median``, ``min``, ``max``, ``std`` (sample standard
        deviation, None under two values) and ``sum`` over the trials that report it (None
        values where none does); ``success_pct_pooled`` (100 * all extracted / all attempts),
        ``collapsed`` (count), ``collapse_rate`` (fraction of trials), ``wall_s_per_attempt``
        (total wall time / total attempts of the trials with a wall time), ``losers`` (counts
        of ``robot``, ``opponent``, ``none``, ``unknown`` from each trial's ``loser``) and
        ``end_reasons`` (counts).

    Raises
    ------
    JengaError
        If the summary is malformed.
    """
    validate_summary(summary)
    trials = summary["trials"]
    n = len(trials)
    out: dict[str, Any] = {
        "protocol": summary["protocol"],
        "strategy": summary.get("strategy"),
        "n_trials": n,
    }
    for key in (
        "extracted",
        "attempts",
        "aborts",
        "aborts_motion",
        "aborts_force",
        "placed",
        "final_levels",
        "wall_s",
    ):
        out[key] = _describe(t.get(key) for t in trials)
    out["success_pct"] = _describe(_success_pct(t) for t in trials)
    total_attempts = sum(t["attempts"] for t in trials)
    out["success_pct_pooled"] = (
        100.0 * sum(t["extracted"] for t in trials) / total_attempts if total_attempts else None
    )
    collapsed = sum(bool(t["collapsed"]) for t in trials)
    out["collapsed"] = collapsed
    out["collapse_rate"] = collapsed / n if n else None
    timed = [t for t in trials if _is_num(t.get("wall_s"))]
    timed_attempts = sum(t["attempts"] for t in timed)
    out["wall_s_per_attempt"] = (
        sum(t["wall_s"] for t in timed) / timed_attempts if timed_attempts else None
    )
    losers = Counter(_loser(t) for t in trials)
    out["losers"] = {k: losers.get(k, 0) for k in _LOSERS}
    out["end_reasons"] = dict(Counter(str(t.get("end_reason") or "—") for t in trials))
    return out


def attempt_stats(attempts: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Statistics of a per-attempt log.

    Parameters
    ----------
    attempts : sequence of dict
        Records as :func:`read_attempts` returns them; missing or null fields are skipped.

    Returns
    -------
    dict
        ``n_attempts``, ``by_outcome`` and ``by_mover`` (counts), and for each of
        ``peak_force_N``, ``movement_mm``, ``drag_mm``, ``others_max_displacement_mm``, ``wall_s``,
        ``sim_s`` and ``perception_cell_errors`` the :func:`trial_stats`-style description
        over the attempts that report it; ``with_profile`` counts the attempts with a force
        profile.
    """
    out: dict[str, Any] = {
        "n_attempts": len(attempts),
        "by_outcome": dict(Counter(str(a.get("outcome") or "—") for a in attempts)),
        "by_mover": dict(Counter(str(a.get("mover") or "—") for a in attempts)),
    }
    for key in (
        "peak_force_N",
        "movement_mm",
        "drag_mm",
        "others_max_displacement_mm",
        "wall_s",
        "sim_s",
        "perception_cell_errors",
    ):
        out[key] = _describe(a.get(key) for a in attempts)
    out["with_profile"] = sum(_profile_arrays(a) is not None for a in attempts)
    return out


# --------------------------------------------------------------------------- markdown


def _fmt(x: Any, nd: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if _is_int(x):
        return str(x)
    if isinstance(x, float):
        return f"{x:.{nd}f}"
    return _cell(str(x))


def _cell(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ").strip() or "—"


def _mean_sd(d: Mapping[str, Any], nd: int = 2) -> str:
    if d["mean"] is None:
        return "—"
    s = _fmt(d["mean"], nd)
    if d["std"] is not None:
        s += f" ± {_fmt(d['std'], nd)}"
    return s + f" (median {_fmt(d['median'], nd)})"


def _pct(k: int, n: int) -> str:
    return f"{k}/{n} ({100.0 * k / n:.0f} %)" if n else "—"


def _md_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |"]
    lines.append("|" + "|".join("---" for _ in header) + "|")
    for row in rows:
        lines.append(
            "| " + " | ".join(_fmt(c) if not isinstance(c, str) else _cell(c) for c in row) + " |"
        )
    return "\n".join(lines)


def _label(summary: Mapping[str, Any], default: str) -> str:
    strategy = summary.get("strategy")
    return f"{default} ({strategy})" if strategy else default


def _possible(summary: Mapping[str, Any]) -> Any:
    config = summary.get("config")
    if not isinstance(config, Mapping):
        return None
    if _is_int(config.get("possible_extractions")):
        return config["possible_extractions"]
    if isinstance(config.get("prepulled"), list):
        return len(config["prepulled"])
    return None


def _wang_rows(s: Mapping[str, Any], summary: Mapping[str, Any]) -> list[list[Any]]:
    n = s["n_trials"]
    return [
        ["Trials", s["n_trials"]],
        ["Blocks extracted per trial, max", s["extracted"]["max"]],
        ["Blocks extracted per trial, mean ± sd", _mean_sd(s["extracted"])],
        ["Possible extractions per trial", _possible(summary)],
        ["Attempts per trial, mean", s["attempts"]["mean"]],
        ["Aborts for motion per trial, mean", s["aborts_motion"]["mean"]],
        ["Aborts for force per trial, mean", s["aborts_force"]["mean"]],
        ["Success percentage per trial, mean ± sd", _mean_sd(s["success_pct"], 1)],
        ["Success percentage, pooled", s["success_pct_pooled"]],
        ["Towers collapsed", _pct(s["collapsed"], n)],
    ]


_WANG_PAPER = [
    "—",
    str(WANG_MAX_EXTRACTED),
    str(WANG_AVERAGE_EXTRACTED),
    str(WANG_POSSIBLE),
    "Fig. 5",
    "Fig. 5",
    "—",
    "Fig. 6",
    "—",
    "—",
]


def _kimura_rows(s: Mapping[str, Any], summary: Mapping[str, Any]) -> list[list[Any]]:
    n = s["n_trials"]
    reached = sum(t["extracted"] >= KIMURA_BAR_BLOCKS for t in summary["trials"])
    return [
        ["Trials", n],
        ["Blocks removed per trial, max", s["extracted"]["max"]],
        ["Blocks removed per trial, mean ± sd", _mean_sd(s["extracted"])],
        [f"Trials removing at least {KIMURA_BAR_BLOCKS} blocks", _pct(reached, n)],
        ["Blocks put on top per trial, max", s["placed"]["max"]],
        ["Blocks put on top per trial, mean", s["placed"]["mean"]],
        ["Tower height reached, max (levels)", s["final_levels"]["max"]],
        ["Attempts per trial, mean", s["attempts"]["mean"]],
        ["Aborts for force per trial, mean", s["aborts_force"]["mean"]],
        ["Aborts for motion per trial, mean", s["aborts_motion"]["mean"]],
        ["Success percentage, pooled", s["success_pct_pooled"]],
        ["Towers collapsed", _pct(s["collapsed"], n)],
    ]


_KIMURA_PAPER = [
    "—",
    f"more than {KIMURA_BLOCKS_REMOVED} (bar: {KIMURA_BAR_BLOCKS})",
    "Fig. 17",
    "—",
    f"Kröger et al., random choice: {KROGER_RANDOM_PLACED}; human record: {HUMAN_RECORD_PLACED} "
    f"({HUMAN_RECORD_LEVELS} levels)",
    "—",
    f"human record: {HUMAN_RECORD_LEVELS}",
    "—",
    "—",
    "—",
    "—",
    "—",
]


def _demo_rows(s: Mapping[str, Any], summary: Mapping[str, Any]) -> list[list[Any]]:
    n = s["n_trials"]
    return [
        ["Trials", n],
        ["Blocks extracted per trial, max", s["extracted"]["max"]],
        ["Blocks extracted per trial, mean ± sd", _mean_sd(s["extracted"])],
        ["Attempts per trial, mean", s["attempts"]["mean"]],
        ["Success percentage, pooled", s["success_pct_pooled"]],
        ["Towers collapsed", _pct(s["collapsed"], n)],
    ]


def _versus_counts(
    summary: Mapping[str, Any], attempts: Sequence[Mapping[str, Any]] | None = None
) -> dict[str, Counter]:
    """Per opponent, how many trials each side made the tower fall (or none, or unknown)."""
    groups = _group_attempts(attempts)
    out: dict[str, Counter] = {}
    for t in summary["trials"]:
        opponent = str(t.get("opponent") or summary.get("opponent") or "opponent")
        out.setdefault(opponent, Counter())[_loser(t, groups.get(t["seed"], ()))] += 1
    return out


def _versus_table(labelled: Sequence[tuple[str, Mapping, Sequence | None]]) -> str:
    rows = []
    for label, summary, attempts in labelled:
        for opponent, c in _versus_counts(summary, attempts).items():
            n = sum(c.values())
            robot_win = (
                c["opponent"] / (c["robot"] + c["opponent"]) if c["robot"] + c["opponent"] else None
            )
            rows.append(
                [
                    label,
                    opponent,
                    n,
                    _pct(c["robot"], n),
                    _pct(c["opponent"], n),
                    _pct(c["none"], n),
                    c["unknown"],
                    "—" if robot_win is None else f"{100 * robot_win:.0f} %",
                ]
            )
    return _md_table(
        [
            "Run",
            "Opponent",
            "Trials",
            "Robot made it fall",
            "Opponent made it fall",
            "Did not fall",
            "Unknown",
            "Robot won (of falls)",
        ],
        rows,
    )


def _per_trial_table(
    summary: Mapping[str, Any],
    attempts: Sequence[Mapping[str, Any]] | None,
    baseline_summary: Mapping[str, Any] | None,
) -> str:
    groups = _group_attempts(attempts)
    base = {t["seed"]: t for t in baseline_summary["trials"]} if baseline_summary else {}
    header = [
        "Seed",
        "Attempts",
        "Extracted",
        "Aborts (motion/force)",
        "Success %",
        "Placed",
        "Collapsed",
        "Final levels",
    ]
    versus = summary["protocol"] == "versus"
    if versus:
        header.append("Made it fall")
    header += ["End reason", "Wall s"]
    if baseline_summary is not None:
        header.append(f"{_label(baseline_summary, 'Baseline')} extracted")
    rows = []
    for t in summary["trials"]:
        aborts = f"{t['aborts']} ({_fmt(t.get('aborts_motion'))}/{_fmt(t.get('aborts_force'))})"
        row: list[Any] = [
            t["seed"],
            t["attempts"],
            t["extracted"],
            aborts,
            _fmt(_success_pct(t), 1),
            t.get("placed"),
            t["collapsed"],
            t["final_levels"],
        ]
        if versus:
            row.append(_loser(t, groups.get(t["seed"], ())))
        row += [str(t.get("end_reason") or "—"), _fmt(t.get("wall_s"), 1)]
        if baseline_summary is not None:
            b = base.get(t["seed"])
            row.append(b["extracted"] if b else "—")
        rows.append(row)
    return _md_table(header, rows)


def _check_baseline(summary: Mapping[str, Any], baseline: Mapping[str, Any] | None) -> list[str]:
    if baseline is None:
        return []
    validate_summary(baseline, source="baseline summary")
    if baseline["protocol"] != summary["protocol"]:
        raise JengaError(
            f"baseline protocol {baseline['protocol']!r} differs from the run's "
            f"{summary['protocol']!r}: the columns would not compare"
        )
    ours = {t["seed"] for t in summary["trials"]}
    theirs = {t["seed"] for t in baseline["trials"]}
    if ours != theirs:
        return [
            f"The baseline ran on other seeds: {len(ours & theirs)} in common, "
            f"{len(ours - theirs)} only in this run, {len(theirs - ours)} only in the baseline."
        ]
    return []


def paper_table(
    summary: Mapping[str, Any],
    attempts: Sequence[Mapping[str, Any]] | None = None,
    *,
    baseline_summary: Mapping[str, Any] | None = None,
) -> str:
    """Our figures beside the paper's, as markdown, followed by the per-trial table.

    Parameters
    ----------
    summary : dict
        The run's summary.
    attempts : sequence of dict, optional
        The run's attempts log; for ``versus`` it tells who made the tower fall where a trial
        has no ``loser``.
    baseline_summary : dict, optional
        Another run of the same protocol (e.g. the ``random`` strategy on the same seeds),
        shown as a further column, and per seed in the per-trial table.

    Returns
    -------
    str
        Markdown: a comparison table (``wang2009``: Wang et al.'s max 5 and average 2.7 blocks
        of 8 possible; ``kimura2010``: Kimura et al.'s more than 12 blocks, Kröger et al.'s 29
        and the human record of 40 2/3 levels; ``versus``: who made the tower fall, per
        opponent; ``demo``: our figures only), notes, and the per-trial table.

    Raises
    ------
    JengaError
        If a summary is malformed, or the baseline ran another protocol.
    """
    validate_summary(summary)
    notes = _check_baseline(summary, baseline_summary)
    protocol = summary["protocol"]
    s = trial_stats(summary)
    bs = trial_stats(baseline_summary) if baseline_summary is not None else None
    parts: list[str] = []
    if protocol == "versus":
        labelled = [(_label(summary, "Ours"), summary, attempts)]
        if baseline_summary is not None:
            labelled.append((_label(baseline_summary, "Baseline"), baseline_summary, None))
        parts.append("### Who made the tower fall (Kimura et al. 2010, Fig. 18)\n")
        parts.append(_versus_table(labelled))
        notes.append(
            "Kimura et al. report who made the tower fall as counts per game (Fig. 18); there "
            "is no single number to beat. 'Robot won' is the share of the falls the opponent "
            "caused."
        )
        rows_fn, paper, title = _demo_rows, None, "Game figures"
    elif protocol == "wang2009":
        rows_fn, paper, title = _wang_rows, _WANG_PAPER, "Against Wang et al. 2009"
        notes.append(
            f"Wang et al. 2009: 9-level tower, side blocks of levels 1-8 pre-pulled 5 mm; their "
            f"robot extracted at most {WANG_MAX_EXTRACTED} and on average "
            f"{WANG_AVERAGE_EXTRACTED} blocks of {WANG_POSSIBLE} possible per trial. "
            "Success percentage = extracted / attempts."
        )
    elif protocol == "kimura2010":
        rows_fn, paper, title = _kimura_rows, _KIMURA_PAPER, "Against Kimura et al. 2010"
        notes.append(
            f"Kimura et al. 2010: full 18-level tower, every removed block put on top until the "
            f"tower fails; their robot removed more than {KIMURA_BLOCKS_REMOVED} blocks "
            f"({KIMURA_BAR_BLOCKS} is the bar used here). Kröger et al.'s random-choice robot "
            f"put {KROGER_RANDOM_PLACED} blocks on top. The human record, "
            f"{HUMAN_RECORD_LEVELS} levels, is {HUMAN_RECORD_PLACED} blocks put on top of 18 "
            "levels."
        )
    else:
        rows_fn, paper, title = _demo_rows, None, "Demo figures"
    ours = rows_fn(s, summary)
    header = ["Measure"]
    if paper is not None:
        header.append("Paper")
    header.append(_label(summary, "Ours"))
    if bs is not None:
        header.append(_label(baseline_summary, "Baseline"))
        theirs = rows_fn(bs, baseline_summary)
    rows = []
    for i, (measure, value) in enumerate(ours):
        row = [measure] + ([paper[i]] if paper is not None else []) + [value]
        if bs is not None:
            row.append(theirs[i][1])
        rows.append(row)
    parts.append(("\n" if parts else "") + f"### {title}\n")
    parts.append(_md_table(header, rows))
    if notes:
        parts.append("\n" + "\n".join(f"- {n}" for n in notes))
    parts.append("\n### Per trial\n")
    parts.append(_per_trial_table(summary, attempts, baseline_summary))
    return "\n".join(parts) + "\n"


def stats_markdown(stats: Mapping[str, Any], *, title: str | None = None) -> str:
    """A markdown table of :func:`trial_stats` (and optional :func:`attempt_stats`) figures.

    Parameters
    ----------
    stats : dict
        What :func:`trial_stats` or :func:`attempt_stats` returns.
    title : str, optional
        A heading line put above the table.

    Returns
    -------
    str
        One row per described quantity (n, mean, median, min, max, sd), then the counts.
    """
    units = {
        "wall_s": "wall time (s)",
        "sim_s": "simulated time (s)",
        "success_pct": "success (%)",
        "peak_force_N": "peak force (N)",
        "movement_mm": "tower motion (mm)",
        "drag_mm": "drag beside the block (mm)",
        "others_max_displacement_mm": "others' max displacement (mm)",
    }
    rows = []
    extra = []
    for key, value in stats.items():
        if key == "losers" and stats.get("protocol") != "versus":
            continue  # who made it fall is a versus figure
        if key == "end_reasons" and set(value) <= {"—"}:
            continue  # not reported
        if isinstance(value, Mapping) and "mean" in value:
            if value["n"]:
                rows.append(
                    [
                        units.get(key, key.replace("_", " ")),
                        value["n"],
                        value["mean"],
                        value["median"],
                        value["min"],
                        value["max"],
                        value["std"],
                    ]
                )
        elif isinstance(value, Mapping):
            counts = ", ".join(f"{_cell(str(k))}: {v}" for k, v in value.items() if v)
            extra.append(f"- {key.replace('_', ' ')}: {counts or '—'}")
        elif key not in ("protocol", "strategy"):
            extra.append(f"- {key.replace('_', ' ')}: {_fmt(value, 3)}")
    out = [f"### {title}\n"] if title else []
    out.append(_md_table(["Quantity", "n", "Mean", "Median", "Min", "Max", "SD"], rows))
    if extra:
        out.append("\n" + "\n".join(extra))
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- plots


def _new_figure(width: float = 9.0, height: float = 4.5) -> tuple[Figure, Any]:
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    return fig, fig.add_subplot()


def _save(fig: Figure, out_path: str | Path) -> Path:
    p = Path(out_path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, format="png")
    return p


def _legend(ax: Any, **kw: Any) -> None:
    """The legend right of the axes, where it never hides a bar or a curve."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", **kw)


def _no_data(ax: Any, what: str) -> None:
    ax.text(
        0.5,
        0.5,
        f"no {what}",
        ha="center",
        va="center",
        transform=ax.transAxes,
        fontsize=12,
        color="0.4",
    )


def _seed_ticks(ax: Any, seeds: Sequence[Any]) -> None:
    x = np.arange(len(seeds))
    if len(seeds) <= 40:
        ax.set_xticks(x, [str(s) for s in seeds])
    ax.set_xlim(-0.6, max(len(seeds) - 0.4, 0.6))


def _title(summary: Mapping[str, Any], what: str) -> str:
    bits = [str(summary.get("protocol"))]
    if summary.get("strategy"):
        bits.append(f"strategy {summary['strategy']}")
    if summary.get("perception"):
        bits.append(f"perception {summary['perception']}")
    return f"{what}\n({', '.join(bits)})"


def plot_wang_trials(summary: Mapping[str, Any], out_path: str | Path) -> Path:
    """Per-trial grouped bars of attempts, extractions and aborts (Wang et al.'s Fig. 5).

    Parameters
    ----------
    summary : dict
        A run summary.
    out_path : str or Path
        The PNG to write (parent folders are created).

    Returns
    -------
    Path
        ``out_path``.
    """
    validate_summary(summary)
    trials = summary["trials"]
    seeds = [t["seed"] for t in trials]
    series = [
        ("attempts", [t["attempts"] for t in trials], "tab:blue"),
        ("extracted", [t["extracted"] for t in trials], "tab:green"),
    ]
    has_motion = any(t.get("aborts_motion") is not None for t in trials)
    has_force = any(t.get("aborts_force") for t in trials)
    if has_motion:
        series.append(
            ("aborted for motion", [t.get("aborts_motion") or 0 for t in trials], "tab:orange")
        )
    if has_force:
        series.append(
            ("aborted for force", [t.get("aborts_force") or 0 for t in trials], "tab:purple")
        )
    if not has_motion and not has_force:
        series.append(("aborted", [t["aborts"] for t in trials], "tab:orange"))
    fig, ax = _new_figure(max(8.0, min(18.0, 3.5 + 0.45 * len(trials) * len(series) / 2)))
    x = np.arange(len(trials))
    width = 0.8 / len(series)
    for k, (name, values, colour) in enumerate(series):
        ax.bar(x + (k - (len(series) - 1) / 2) * width, values, width, label=name, color=colour)
    if not trials:
        _no_data(ax, "trials")
    if summary["protocol"] == "wang2009":
        ax.axhline(
            WANG_POSSIBLE,
            color="0.3",
            ls=":",
            lw=1,
            label=f"possible extractions ({WANG_POSSIBLE})",
        )
    _seed_ticks(ax, seeds)
    ax.set_xlabel("trial (seed)")
    ax.set_ylabel("count per trial (blocks)")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_title(
        _title(summary, "Attempts, extractions and aborts per trial (cf. Wang et al. Fig. 5)")
    )
    _legend(ax)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, out_path)


def plot_success(summary: Mapping[str, Any], out_path: str | Path) -> Path:
    """Success percentage (extracted / attempts) per trial with its mean (Wang et al.'s Fig. 6).

    Parameters
    ----------
    summary : dict
        A run summary; trials without attempts are left blank.
    out_path : str or Path
        The PNG to write.

    Returns
    -------
    Path
        ``out_path``.
    """
    validate_summary(summary)
    trials = summary["trials"]
    pct = [_success_pct(t) for t in trials]
    fig, ax = _new_figure(max(8.0, min(18.0, 3.5 + 0.35 * len(trials))))
    x = np.arange(len(trials))
    ax.bar(
        x,
        [np.nan if p is None else p for p in pct],
        0.6,
        color="tab:blue",
        label="success per trial",
    )
    valid = [p for p in pct if p is not None]
    if valid:
        mean = statistics.fmean(valid)
        ax.axhline(mean, color="tab:red", ls="--", lw=1.5, label=f"mean {mean:.1f} %")
    else:
        _no_data(ax, "trials with attempts")
    _seed_ticks(ax, [t["seed"] for t in trials])
    ax.set_ylim(0, 105)
    ax.set_xlabel("trial (seed)")
    ax.set_ylabel("success (extracted / attempts, %)")
    ax.set_title(_title(summary, "Success percentage per trial (cf. Wang et al. Fig. 6)"))
    _legend(ax)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, out_path)


def plot_blocks_histogram(
    summary: Mapping[str, Any],
    out_path: str | Path,
    *,
    baseline_summary: Mapping[str, Any] | None = None,
) -> Path:
    """Histogram of the blocks removed per trial (Kimura et al.'s Fig. 17).

    Parameters
    ----------
    summary : dict
        A run summary; each trial's ``extracted`` is its number of blocks removed.
    out_path : str or Path
        The PNG to write.
    baseline_summary : dict, optional
        Another run drawn beside it (e.g. the ``random`` strategy).

    Returns
    -------
    Path
        ``out_path``. Vertical lines mark Kimura et al.'s "more than 12" (and the bar of 13)
        and Kröger et al.'s 29.
    """
    validate_summary(summary)
    runs = [(_label(summary, "ours"), summary, "tab:blue")]
    if baseline_summary is not None:
        validate_summary(baseline_summary, source="baseline summary")
        runs.append((_label(baseline_summary, "baseline"), baseline_summary, "tab:gray"))
    values = [[t["extracted"] for t in s["trials"]] for _, s, _ in runs]
    top = max([KROGER_RANDOM_PLACED + 1, *(max(v, default=0) for v in values)])
    fig, ax = _new_figure(9.0, 4.5)
    width = 0.8 / len(runs)
    bins = np.arange(top + 1)
    for k, ((name, _, colour), v) in enumerate(zip(runs, values, strict=True)):
        counts = np.bincount(np.asarray(v, dtype=int), minlength=top + 1)[: top + 1]
        ax.bar(
            bins + (k - (len(runs) - 1) / 2) * width,
            counts,
            width,
            color=colour,
            label=f"{name}, {len(v)} trials",
        )
    ax.axvline(
        KIMURA_BLOCKS_REMOVED,
        color="tab:red",
        ls=":",
        lw=1.5,
        label=f"Kimura et al.: more than {KIMURA_BLOCKS_REMOVED}",
    )
    ax.axvline(
        KIMURA_BAR_BLOCKS,
        color="tab:red",
        ls="--",
        lw=1.5,
        label=f"bar used here: {KIMURA_BAR_BLOCKS}",
    )
    ax.axvline(
        KROGER_RANDOM_PLACED,
        color="tab:green",
        ls="--",
        lw=1.5,
        label=f"Kröger et al., random choice: {KROGER_RANDOM_PLACED}",
    )
    if not any(values):
        _no_data(ax, "trials")
    ax.set_xlim(-0.7, top + 0.7)
    ax.set_xlabel("blocks removed per trial (blocks)")
    ax.set_ylabel("trials")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_title(_title(summary, "Blocks removed per trial (cf. Kimura et al. Fig. 17)"))
    _legend(ax)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, out_path)


def plot_versus(
    summary: Mapping[str, Any] | Sequence[Mapping[str, Any]],
    out_path: str | Path,
    *,
    attempts: Sequence[Mapping[str, Any]] | None = None,
) -> Path:
    """Bars of who made the tower fall, per opponent (like Kimura et al.'s Fig. 18).

    Parameters
    ----------
    summary : dict or sequence of dict
        One ``versus`` summary, or several (e.g. one per opponent policy); a trial's own
        ``opponent`` overrides its summary's.
    out_path : str or Path
        The PNG to write.
    attempts : sequence of dict, optional
        The attempts log (of a single summary), used where a trial has no ``loser``.

    Returns
    -------
    Path
        ``out_path``.
    """
    summaries = [summary] if isinstance(summary, Mapping) else list(summary)
    counts: dict[str, Counter] = {}
    for s in summaries:
        validate_summary(s)
        for opponent, c in _versus_counts(s, attempts if len(summaries) == 1 else None).items():
            counts.setdefault(opponent, Counter()).update(c)
    opponents = list(counts)
    cats = [
        ("robot", "robot made it fall", "tab:red"),
        ("opponent", "opponent made it fall", "tab:blue"),
        ("none", "did not fall", "tab:gray"),
    ]
    if any(c["unknown"] for c in counts.values()):
        cats.append(("unknown", "fell, unknown who", "tab:brown"))
    fig, ax = _new_figure(max(8.0, 4.5 + 1.6 * len(opponents)), 4.5)
    x = np.arange(len(opponents))
    width = 0.8 / len(cats)
    for k, (key, name, colour) in enumerate(cats):
        ax.bar(
            x + (k - (len(cats) - 1) / 2) * width,
            [counts[o][key] for o in opponents],
            width,
            color=colour,
            label=name,
        )
    if opponents:
        ax.set_xticks(x, [f"vs {o}\n({sum(counts[o].values())} games)" for o in opponents])
    else:
        _no_data(ax, "games")
    ax.set_xlabel("opponent policy")
    ax.set_ylabel("games")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_title(
        _title(
            summaries[0] if summaries else {}, "Who made the tower fall (cf. Kimura et al. Fig. 18)"
        )
    )
    _legend(ax)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, out_path)


def _floats(values: Any) -> np.ndarray | None:
    if not isinstance(values, list | tuple) or not values:
        return None
    try:
        return np.array([np.nan if v is None else float(v) for v in values], dtype=float)
    except (TypeError, ValueError):
        return None


def _profile_arrays(a: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, Any] | None:
    """``(t_s, force_N, model_force_N or None)`` of an attempt's profile, or None."""
    prof = a.get("profile")
    if not isinstance(prof, Mapping):
        return None
    t, f = _floats(prof.get("t_s")), _floats(prof.get("force_N"))
    if t is None or f is None or len(t) != len(f):
        return None
    m = _floats(prof.get("model_force_N"))
    if m is not None and len(m) != len(t):
        m = None
    return t, f, m


def plot_force_profiles(
    attempts: Sequence[Mapping[str, Any]],
    out_path: str | Path,
    *,
    max_per_outcome: int = 25,
) -> Path:
    """Force over time of each attempt that logged a profile, coloured by outcome.

    Parameters
    ----------
    attempts : sequence of dict
        Attempt records; those with a ``profile`` (``t_s`` and ``force_N`` of equal length,
        optionally ``model_force_N``) are drawn, time measured from the profile's first
        sample. The model force is drawn dashed, ``threshold_N`` dotted over the attempt's span.
    out_path : str or Path
        The PNG to write (a note says so when no attempt has a profile).
    max_per_outcome : int, optional
        At most this many profiles per outcome, evenly spread over the run, keep the plot
        readable.

    Returns
    -------
    Path
        ``out_path``.
    """
    by_outcome: dict[str, list[tuple[Mapping, tuple]]] = {}
    for a in attempts:
        arrays = _profile_arrays(a)
        if arrays is not None:
            by_outcome.setdefault(str(a.get("outcome") or "unknown"), []).append((a, arrays))
    fig, ax = _new_figure(9.0, 5.0)
    handles = []
    shown = 0
    for outcome, items in by_outcome.items():
        colour = _OUTCOME_COLOURS.get(outcome, "tab:brown")
        if len(items) > max_per_outcome:
            pick = np.linspace(0, len(items) - 1, max_per_outcome).round().astype(int)
            items = [items[i] for i in pick]
        for a, (t, f, m) in items:
            t = t - t[0]
            ax.plot(t, f, color=colour, lw=1.0, alpha=0.8)
            if m is not None:
                ax.plot(t, m, color=colour, lw=1.0, ls="--", alpha=0.8)
            th = a.get("threshold_N")
            if _is_num(th) and math.isfinite(th):
                ax.hlines(th, t[0], t[-1], colors=colour, linestyles=":", lw=1.0, alpha=0.8)
        shown += len(items)
        total = len(by_outcome[outcome])
        note = f"{len(items)} of {total}" if len(items) < total else str(total)
        handles.append(Line2D([], [], color=colour, lw=1.5, label=f"{outcome} ({note})"))
    if by_outcome:
        handles.append(Line2D([], [], color="0.3", ls="--", label="model force"))
        handles.append(Line2D([], [], color="0.3", ls=":", label="force threshold"))
        _legend(ax, handles=handles)
    else:
        _no_data(ax, "attempt with a force profile")
    ax.set_xlabel("time since the attempt began (s)")
    ax.set_ylabel("pull force (N)")
    ax.set_title(f"Force profiles of {shown} attempts, by outcome")
    ax.grid(alpha=0.3)
    return _save(fig, out_path)


# --------------------------------------------------------------------------- the report


def moves_table(attempts: Sequence[Mapping[str, Any]]) -> str:
    """Every attempt as a row: who, which block, why it was chosen, what happened."""
    rows = []
    for a in attempts:
        rows.append(
            [
                a.get("trial", "—"),
                a.get("attempt", "—"),
                a.get("mover", "robot"),
                a.get("block", "—"),
                _cell(str(a.get("why") or "—")),
                a.get("outcome", "—"),
                _fmt(a.get("peak_force_N"), 3),
                _fmt(a.get("threshold_N"), 3),
                _fmt(a.get("movement_mm"), 2),
                "yes" if a.get("placed") else "no",
                "yes" if a.get("collapsed") else "no",
                _cell(str(a.get("reason") or "")),
            ]
        )
    header = [
        "Trial",
        "Attempt",
        "Mover",
        "Block",
        "Chosen because",
        "Outcome",
        "Peak N",
        "Abort N",
        "Motion mm",
        "Placed",
        "Collapsed",
        "Reason",
    ]
    return "### Attempts\n\n" + _md_table(header, rows) + "\n"


def write_report(run_dir: str | Path, *, baseline_dir: str | Path | None = None) -> Path:
    """Write ``run_dir/report.md`` and the protocol's figures.

    Parameters
    ----------
    run_dir : str or Path
        A results folder with ``summary.json`` and, optionally, ``attempts.jsonl``.
    baseline_dir : str or Path, optional
        Another results folder of the same protocol, shown beside the run.

    Returns
    -------
    Path
        The report's path. Figures: ``wang2009`` and ``demo``: ``fig5_trials.png``,
        ``fig6_success.png``; ``kimura2010``: ``fig17_blocks_removed.png``,
        ``fig5_trials.png``; ``versus``: ``fig18_versus.png``, ``fig17_blocks_removed.png``;
        every protocol: ``force_profiles.png`` when an attempt logged a profile.

    Raises
    ------
    JengaError
        If a summary is missing or malformed, its protocol unknown, the attempts log malformed
        before its last line, or the baseline ran another protocol.
    """
    run = Path(run_dir)
    if not run.is_dir():
        raise JengaError(f"{run}: not a results folder")
    summary = read_summary(run / "summary.json")
    attempts = read_attempts(run) if (run / "attempts.jsonl").is_file() else None
    baseline = read_summary(Path(baseline_dir) / "summary.json") if baseline_dir else None
    table = paper_table(summary, attempts, baseline_summary=baseline)

    protocol = summary["protocol"]
    figures: list[tuple[str, Path]] = []
    if protocol == "kimura2010":
        figures.append(
            (
                "Blocks removed per trial (Fig. 17)",
                plot_blocks_histogram(
                    summary, run / _FIG_NAMES["blocks"], baseline_summary=baseline
                ),
            )
        )
        figures.append(
            (
                "Attempts, extractions and aborts per trial",
                plot_wang_trials(summary, run / _FIG_NAMES["trials"]),
            )
        )
    elif protocol == "versus":
        figures.append(
            (
                "Who made the tower fall (Fig. 18)",
                plot_versus(summary, run / _FIG_NAMES["versus"], attempts=attempts),
            )
        )
        figures.append(
            (
                "Blocks removed per game",
                plot_blocks_histogram(
                    summary, run / _FIG_NAMES["blocks"], baseline_summary=baseline
                ),
            )
        )
    else:
        figures.append(
            (
                "Attempts, extractions and aborts per trial (Fig. 5)",
                plot_wang_trials(summary, run / _FIG_NAMES["trials"]),
            )
        )
        figures.append(
            (
                "Success percentage per trial (Fig. 6)",
                plot_success(summary, run / _FIG_NAMES["success"]),
            )
        )
    if attempts and any(_profile_arrays(a) is not None for a in attempts):
        figures.append(("Force profiles", plot_force_profiles(attempts, run / _FIG_NAMES["force"])))

    head = [f"# Report: {protocol}, strategy {summary.get('strategy') or '—'}", ""]
    facts = [f"trials: {len(summary['trials'])}"]
    for key in ("perception", "opponent"):
        if summary.get(key):
            facts.append(f"{key}: {summary[key]}")
    if baseline is not None:
        facts.append(f"baseline: `{baseline_dir}` (strategy {baseline.get('strategy') or '—'})")
    if attempts is not None:
        facts.append(f"attempts logged: {len(attempts)}")
    head.append("; ".join(facts) + ".")
    body = ["", "## Results", "", table, "## Statistics", ""]
    body.append(stats_markdown(trial_stats(summary), title=_label(summary, "Ours") + ", per trial"))
    if baseline is not None:
        body.append(
            stats_markdown(
                trial_stats(baseline), title=_label(baseline, "Baseline") + ", per trial"
            )
        )
    if attempts:
        body.append(stats_markdown(attempt_stats(attempts), title="Per attempt"))
    if attempts and (protocol == "demo" or len(attempts) <= 60):
        body.append(moves_table(attempts))
    body.append("## Figures\n")
    for caption, path in figures:
        body.append(f"![{caption}]({path.name})\n")
    out = run / "report.md"
    out.write_text("\n".join(head + body), encoding="utf-8")
    return out
