"""Fitting the hole cues' weights (:class:`~jenga_vision.assignment.AssignmentConfig`).

A cell's hole log-odds are a logistic model of its cues' scores
(:func:`~jenga_vision.assignment.cue_scores`) and of whether a candidate was found in it. This
module gathers those inputs with the truth from rendered image sets and fits the model's
weights by L2-regularised maximum likelihood (scipy's L-BFGS). Fit on the development sets
(``bash datasets/eval/make_dev_sets.sh``), never on the evaluation sets::

    python -m jenga_vision.cue_fit datasets/generated/dev/*

prints the weights as :class:`AssignmentConfig` fields, and the per-cell errors of the fitted
model and of the current defaults on the sets given (``--check SET...`` for others).
Sequences with an occluder are skipped: a covered cell's cues do not describe its slot.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from tqdm import tqdm

from jenga_vision.assignment import CUES, AssignmentConfig, cue_scores
from jenga_vision.errors import JengaError
from jenga_vision.pipeline import BlockPipeline, PipelineConfig
from jenga_vision.runner import load_manifest_lenient, read_image

__all__ = ["CueTable", "cue_table", "fit_cue_weights", "log_odds_of", "main"]

WEIGHT_FIELDS = ("r2_weight", "background_weight", "wall_weight", "interior_weight")


@dataclass(frozen=True)
class CueTable:
    """Per decidable front cell of many frames: the model's inputs and the truth.

    Attributes
    ----------
    scores : numpy.ndarray, shape (n, 4)
        The cues' scores, 0 where a cue does not apply (it then adds nothing).
    has_candidate : numpy.ndarray of bool, shape (n,)
    hole : numpy.ndarray of bool, shape (n,)
        The truth.
    group : numpy.ndarray of int, shape (n,)
        Which image set each row came from.
    """

    scores: np.ndarray
    has_candidate: np.ndarray
    hole: np.ndarray
    group: np.ndarray

    def design(self) -> np.ndarray:
        """The design matrix: the four scores, then the candidate indicator."""
        return np.column_stack([self.scores, self.has_candidate.astype(np.float64)])


def cue_table(
    sets: list[str | Path], *, config: PipelineConfig | None = None, progress: bool = False
) -> CueTable:
    """Run the pipeline (frame by frame, no tracking) on image sets with truth; gather cues.

    Raises
    ------
    JengaError
        If no set holds a frame with truth.
    """
    cfg = config or PipelineConfig()
    rows_s, rows_h, rows_t, rows_g = [], [], [], []
    for g, folder in enumerate(sets):
        manifest, errors, base = load_manifest_lenient(folder)
        frames = manifest["frames"]
        if manifest.get("generator", {}).get("occluder"):
            continue
        pipeline = BlockPipeline(cfg)
        bar = tqdm(frames, desc=Path(folder).name, unit="frame", disable=not progress)
        for frame, err in zip(bar, errors, strict=True):
            truth = frame.get("truth") if isinstance(frame, dict) else None
            if err is not None or not isinstance(truth, dict) or "occupancy" not in truth:
                continue
            try:
                res = pipeline.process(read_image(base / frame["image"]), frame, debug=True)
            except JengaError:
                continue
            dbg = res.debug
            assert dbg is not None and dbg.evidence is not None
            cells = dbg.cells
            scores, applies = cue_scores(dbg.evidence, cfg.assignment)
            scores = np.where(applies, scores, 0.0).T
            occ = truth["occupancy"]
            for i in range(len(cells)):
                lv, sl = int(cells.level[i]), int(cells.slot[i])
                if cells.recessed[i] or not applies[0, i] or lv >= len(occ):
                    continue
                if occ[lv][sl] is None:
                    continue
                rows_s.append(scores[i])
                rows_h.append(bool(dbg.has_candidate[i]))
                rows_t.append(occ[lv][sl] == 0)
                rows_g.append(g)
    if not rows_s:
        raise JengaError("no frame with truth in the sets given (occluder sets are skipped)")
    return CueTable(
        np.array(rows_s), np.array(rows_h), np.array(rows_t), np.array(rows_g, dtype=np.int64)
    )


def fit_cue_weights(table: CueTable, *, l2: float = 0.01) -> dict[str, float]:
    """Maximum-likelihood weights of the logistic hole model (L2 on all but the constant).

    Returns
    -------
    dict
        :class:`AssignmentConfig` fields: the four cue weights, ``candidate_weight`` (the
        log-odds a candidate takes off) and ``hole_bias``.
    """
    X = np.column_stack([table.design(), np.ones(len(table.hole))])
    y = table.hole.astype(np.float64)
    if y.min() == y.max():
        raise JengaError("the table holds only holes or only blocks: nothing to fit")
    reg = np.r_[np.ones(X.shape[1] - 1), 0.0] * l2

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        t = X @ w
        nll = np.sum(np.logaddexp(0.0, t) - y * t)
        grad = X.T @ (1.0 / (1.0 + np.exp(-t)) - y)
        return nll + float(np.sum(reg * w * w)), grad + 2 * reg * w

    w = minimize(loss, np.zeros(X.shape[1]), jac=True, method="L-BFGS-B").x
    out = {name: float(w[k]) for k, name in enumerate(WEIGHT_FIELDS)}
    out["candidate_weight"] = float(-w[4])
    out["hole_bias"] = float(w[5])
    return out


def log_odds_of(table: CueTable, config: AssignmentConfig) -> np.ndarray:
    """The hole log-odds ``config`` gives the table's rows (as ``hole_log_odds`` would)."""
    s = table.scores
    if config.combine == "max":
        score = np.max(np.where(s == 0.0, -config.clip, s), axis=1)
    else:
        w = np.array([getattr(config, f) for f in WEIGHT_FIELDS])
        score = config.hole_bias + s @ w
    return score - config.candidate_weight * table.has_candidate


def main(argv: list[str] | None = None) -> int:
    """``python -m jenga_vision.cue_fit SET... [--check SET...]``."""
    ap = argparse.ArgumentParser(prog="python -m jenga_vision.cue_fit", description=__doc__)
    ap.add_argument("sets", nargs="+", help="image sets with truth to fit on")
    ap.add_argument("--check", nargs="*", default=[], help="image sets to report errors on")
    ap.add_argument("--l2", type=float, default=0.01)
    args = ap.parse_args(argv)
    try:
        train = cue_table(args.sets, progress=True)
        weights = fit_cue_weights(train, l2=args.l2)
        check = cue_table(args.check, progress=True) if args.check else None
    except JengaError as exc:
        print(f"cue_fit: {exc}", file=sys.stderr)
        return 2
    print(f"fitted on {len(train.hole)} cells ({int(train.hole.sum())} holes); cues {CUES}")
    for k, v in weights.items():
        print(f"    {k}: float = {v:.3f}")
    fitted = AssignmentConfig(**{k: round(v, 3) for k, v in weights.items()})
    for name, table in (("fit sets", train), ("check sets", check)):
        if table is None:
            continue
        for label, cfg in (("fitted", fitted), ("defaults", AssignmentConfig())):
            wrong = int(np.sum((log_odds_of(table, cfg) > 0) != table.hole))
            print(f"{name}: {label} model, cells on the wrong side: {wrong} of {len(table.hole)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
