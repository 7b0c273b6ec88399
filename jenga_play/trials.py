"""The papers' experiments as protocols: many seeded games, written as they go.

A protocol is a :class:`jenga_play.game.GameConfig` (the tower and the rules of the paper's
trials) run on seeds ``seed .. seed + trials - 1``; trials are independent and run in
parallel with ``workers`` processes (each builds its own pybullet world).

The run folder holds

- ``run.json`` — what was asked for (protocol, strategy, seeds, configuration): a resumed run
  must ask for the same;
- ``attempts.jsonl`` — one line per attempt, appended by the trial's process the moment the
  attempt ends (one ``write`` per line, so parallel trials never interleave);
- ``trials.jsonl`` — one line per finished trial;
- ``summary.json`` — the DESIGN.md summary, rewritten after every finished trial;
- ``report.md`` and the PNG figures (:func:`jenga_play.report.write_report`) at the end.

``resume=True`` keeps every finished trial and runs the others; the attempts of a trial that
was interrupted are dropped and that trial is played again from its seed (games are
deterministic for a seed, so nothing is lost but the time it had run).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from jenga_play.game import GameConfig, play
from jenga_play.strategies import STRATEGIES
from jenga_vision.errors import JengaError

__all__ = ["PROTOCOLS", "protocol_config", "run_trials", "summarize"]

#: The protocols: (description, GameConfig fields, what the paper's trial allows).
PROTOCOLS: dict[str, tuple[str, dict]] = {
    "wang2009": (
        "Wang et al. 2009: a 9-level tower of nominal blocks, one side block of each of the 8 "
        "levels below the top pulled out 5 mm beforehand; only those are taken, and dropped "
        "aside",
        {
            "levels": 9,
            "dispersion": False,
            "prepull": 8,
            "only_prepulled": True,
            "place_on_top": False,
            # The pipeline reads a block sticking 5 mm out of the face as a hole (measured:
            # 5 of the 8 on seed 0, in both looks): the robot's memory of the set-up and of
            # its own moves is the state; its looks are scored.
            "belief": "memory",
            # Their levels 1-8 are the eight below the top, the bottom one included.
            "lowest_level": 0,
        },
    ),
    "kimura2010": (
        "Kimura et al. 2010: a full 18-level tower with dispersion; every extracted block is "
        "placed on top, until the tower falls or no candidate is left",
        {"levels": 18, "dispersion": True, "place_on_top": True},
    ),
    "versus": (
        "the robot against an opponent, taking turns on a full 18-level tower with dispersion "
        "(every block goes on top) until the tower falls",
        {"levels": 18, "dispersion": True, "place_on_top": True, "opponent": "random"},
    ),
    "demo": (
        "a short game: a 9-level tower with dispersion, a few moves, blocks placed on top",
        {"levels": 9, "dispersion": True, "place_on_top": True, "max_turns": 3},
    ),
}


def protocol_config(protocol: str, **overrides) -> GameConfig:
    """The GameConfig of ``protocol``, with ``overrides`` (None values are ignored)."""
    if protocol not in PROTOCOLS:
        raise JengaError(
            f"unknown protocol {protocol!r}: choose one of {', '.join(sorted(PROTOCOLS))}"
        )
    fields = dict(PROTOCOLS[protocol][1])
    fields.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return GameConfig(**fields)
    except TypeError as exc:
        raise JengaError(f"bad protocol setting: {exc}") from None


def _append_line(path: Path, record: dict) -> None:
    line = (json.dumps(record, separators=(",", ":")) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line)
    finally:
        os.close(fd)


def _trial(args: tuple) -> dict:
    """One trial in a worker process: play it, appending its attempts as they end."""
    strategy, config, seed, attempts_path = args
    path = Path(attempts_path)
    try:
        result = play(strategy, config, seed=seed, on_attempt=lambda rec: _append_line(path, rec))
    except (JengaError, RuntimeError, ValueError) as exc:
        # One trial's failure (physics that diverged, a world that cannot be built) must not
        # end the run: it is a finished trial that says what went wrong (a game is its
        # seed's, so running it again would end the same way).
        done = [a for a in _read_jsonl(path) if a.get("trial") == seed]
        return {
            "seed": seed,
            "attempts": sum(a.get("mover", "robot") == "robot" for a in done),
            "extracted": sum(
                a.get("outcome") == "extracted" and a.get("mover", "robot") == "robot" for a in done
            ),
            "aborts": sum(str(a.get("outcome", "")).startswith("aborted") for a in done),
            "collapsed": any(a.get("collapsed") for a in done),
            "final_levels": max((a.get("levels_after", 0) for a in done), default=config.levels),
            "end_reason": f"error: {exc}",
            "error": True,
        }
    return result.to_dict()


def _read_jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    out = []
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines):
                break  # a line cut short by an interruption
            raise JengaError(f"{path}:{i}: malformed line") from None
    return out


def summarize(
    protocol: str, strategy: str, config: GameConfig, trials: Sequence[dict], seeds: Sequence[int]
) -> dict:
    """The summary.json object (DESIGN.md) of the trials finished so far."""
    cfg = config.to_dict()
    if config.only_prepulled:
        cfg["possible_extractions"] = config.prepull
    return {
        "protocol": protocol,
        "strategy": strategy,
        "opponent": config.opponent,
        "perception": config.perception,
        "trials": sorted(trials, key=lambda t: t["seed"]),
        "seeds": list(seeds),
        "complete": len(trials) == len(seeds),
        "config": cfg,
    }


def run_trials(
    protocol: str,
    strategy: str,
    *,
    trials: int,
    seed: int = 0,
    out: str | os.PathLike,
    workers: int = 1,
    resume: bool = False,
    force: bool = False,
    overrides: dict | None = None,
    on_trial: Callable[[dict, int, int], None] | None = None,
) -> dict:
    """Run a protocol's trials into ``out``; returns the summary.

    Parameters
    ----------
    protocol : str
        ``wang2009``, ``kimura2010``, ``versus`` or ``demo``.
    strategy : str
        The robot's strategy.
    trials : int
        How many (seeds ``seed`` ... ``seed + trials - 1``).
    seed : int
        The first seed.
    out : path
        The run folder.
    workers : int
        Parallel trial processes.
    resume : bool
        Keep the finished trials of an earlier run into ``out`` and run the rest.
    force : bool
        Start afresh even if ``out`` holds a run.
    overrides : dict, optional
        GameConfig fields to change (``perception``, ``opponent``, ``max_attempts``, ...).
    on_trial : callable, optional
        ``on_trial(trial, done, total)`` after each finished trial (progress).
    """
    if strategy not in STRATEGIES:
        raise JengaError(
            f"unknown strategy {strategy!r}: choose one of {', '.join(sorted(STRATEGIES))}"
        )
    if not (isinstance(trials, int) and trials >= 1):
        raise JengaError(f"--trials must be at least 1, got {trials!r}")
    if not (isinstance(workers, int) and workers >= 1):
        raise JengaError(f"--workers must be at least 1, got {workers!r}")
    config = protocol_config(protocol, **(overrides or {}))
    out = Path(out)
    seeds = list(range(seed, seed + trials))
    run = {
        "protocol": protocol,
        "strategy": strategy,
        "seeds": seeds,
        "config": config.to_dict(),
    }
    run_path, trials_path = out / "run.json", out / "trials.jsonl"
    attempts_path = out / "attempts.jsonl"
    if out.exists() and not out.is_dir():
        raise JengaError(f"{out} is a file, not a folder")
    if run_path.exists() and not force:
        if not resume:
            raise JengaError(f"{out} holds a run already: --resume to finish it, --force to redo")
        try:
            earlier = json.loads(run_path.read_text())
        except json.JSONDecodeError as exc:
            raise JengaError(f"{run_path} is not valid JSON: {exc}") from None
        if earlier != json.loads(json.dumps(run)):
            raise JengaError(
                f"{out} holds a different run (protocol, strategy, seeds or settings differ); "
                "use another folder or --force"
            )
    else:
        out.mkdir(parents=True, exist_ok=True)
        for p in (trials_path, attempts_path, out / "summary.json"):
            p.unlink(missing_ok=True)
        run_path.write_text(json.dumps(run, indent=1) + "\n")
    done = {t["seed"]: t for t in _read_jsonl(trials_path) if t.get("seed") in seeds}
    # Attempts of interrupted trials go: those trials are played again from their seeds.
    kept = [a for a in _read_jsonl(attempts_path) if a.get("trial") in done]
    tmp = attempts_path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(a, separators=(",", ":")) + "\n" for a in kept))
    tmp.replace(attempts_path)
    todo = [s for s in seeds if s not in done]

    def finished(result: dict) -> None:
        done[result["seed"]] = result
        _append_line(trials_path, result)
        summary = summarize(protocol, strategy, config, list(done.values()), seeds)
        tmp = out / "summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
        tmp.replace(out / "summary.json")
        if on_trial is not None:
            on_trial(result, len(done), len(seeds))

    jobs = [(strategy, config, s, str(attempts_path)) for s in todo]
    started = time.perf_counter()
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            finished(_trial(job))
    else:
        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(min(workers, len(jobs)), maxtasksperchild=1) as pool:
            for result in pool.imap_unordered(_trial, jobs):
                finished(result)
    summary = summarize(protocol, strategy, config, list(done.values()), seeds)
    summary["run_wall_s"] = round(time.perf_counter() - started, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def as_dict(config: GameConfig) -> dict:
    """The fields of a GameConfig (dataclasses.asdict, for tests and logs)."""
    return dataclasses.asdict(config)
