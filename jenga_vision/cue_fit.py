"""Fitting the hole model (:class:`~jenga_vision.assignment.AssignmentConfig`).

A cell's hole log-odds are an additive logistic model of its cues
(:func:`~jenga_vision.assignment.cue_inputs`) and of whether a candidate was found in it: each
cue's term is a response curve, piecewise linear between knots at quantiles of the cue. This
module gathers those inputs with the truth from rendered image sets and fits the curves (the
log-odds at the knots) and the constants by L2-regularised maximum likelihood (scipy's
L-BFGS). Fit on the development sets (``bash datasets/eval/make_dev_sets.sh``), never on the
evaluation sets::

    python -m jenga_vision.cue_fit datasets/generated/dev/*

prints the model as :class:`AssignmentConfig` fields, the leave-one-set-out errors on the fit
sets, and the per-cell errors of the fitted model and of the current defaults (``--check
SET...`` for other sets); ``--plot FILE.png`` draws the fitted curves.
Sequences with an occluder are skipped: a covered cell's cues do not describe its slot.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize
from tqdm import tqdm

from jenga_vision.assignment import CUES, AssignmentConfig, cue_inputs, curve_log_odds
from jenga_vision.errors import JengaError
from jenga_vision.pipeline import BlockPipeline, PipelineConfig
from jenga_vision.runner import load_manifest_lenient, read_image

__all__ = ["CueTable", "cue_table", "fit_cue_curves", "log_odds_of", "main"]


@dataclass(frozen=True)
class CueTable:
    """Per decidable front cell of many frames: the model's inputs and the truth.

    Attributes
    ----------
    values : numpy.ndarray, shape (n, len(CUES))
        The cues' measurements, NaN where a cue does not apply.
    has_candidate : numpy.ndarray of bool, shape (n,)
    hole : numpy.ndarray of bool, shape (n,)
        The truth.
    group : numpy.ndarray of int, shape (n,)
        Which image set each row came from.
    """

    values: np.ndarray
    has_candidate: np.ndarray
    hole: np.ndarray
    group: np.ndarray

    def subset(self, rows: np.ndarray) -> CueTable:
        """The rows selected by ``rows`` (a boolean mask or indices)."""
        return CueTable(
            self.values[rows], self.has_candidate[rows], self.hole[rows], self.group[rows]
        )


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
    rows_v, rows_h, rows_t, rows_g = [], [], [], []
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
            values, _ = cue_inputs(dbg.evidence, cfg.assignment)
            seen = np.isfinite(dbg.evidence.partition_r2)
            occ = truth["occupancy"]
            for i in range(len(cells)):
                lv, sl = int(cells.level[i]), int(cells.slot[i])
                if cells.recessed[i] or not seen[i] or lv >= len(occ):
                    continue
                if occ[lv][sl] is None:
                    continue
                rows_v.append(values[:, i])
                rows_h.append(bool(dbg.has_candidate[i]))
                rows_t.append(occ[lv][sl] == 0)
                rows_g.append(g)
    if not rows_v:
        raise JengaError("no frame with truth in the sets given (occluder sets are skipped)")
    return CueTable(
        np.array(rows_v, dtype=np.float64).reshape(-1, len(CUES)),
        np.array(rows_h, dtype=bool),
        np.array(rows_t, dtype=bool),
        np.array(rows_g, dtype=np.int64),
    )


def _design(table: CueTable, knots: list[np.ndarray]) -> np.ndarray:
    """Hat functions of each cue at its knots (0 where it does not apply), candidate, 1."""
    cols = []
    for k, kn in enumerate(knots):
        x = table.values[:, k]
        ok = np.isfinite(x)
        for j in range(len(kn)):
            unit = np.zeros(len(kn))
            unit[j] = 1.0
            cols.append(np.where(ok, np.interp(np.nan_to_num(x), kn, unit), 0.0))
    cols.append(table.has_candidate.astype(np.float64))
    cols.append(np.ones(len(table.hole)))
    return np.column_stack(cols)


def fit_cue_curves(table: CueTable, *, n_knots: int = 6, l2: float = 0.3) -> dict:
    """Maximum-likelihood response curves of the additive hole model (L2 on all but the bias).

    Knots lie at the 2-98 % quantiles of each cue over the rows where it applies.

    Returns
    -------
    dict
        :class:`AssignmentConfig` fields: ``curves``, ``candidate_weight`` (the log-odds a
        candidate takes off) and ``hole_bias``.

    Raises
    ------
    JengaError
        If the table holds one class only, or a cue never applies.
    """
    y = table.hole.astype(np.float64)
    if len(y) == 0 or y.min() == y.max():
        raise JengaError("the table holds only holes or only blocks: nothing to fit")
    knots = []
    for k, name in enumerate(CUES):
        x = table.values[:, k]
        x = x[np.isfinite(x)]
        if len(x) < n_knots:
            raise JengaError(f"the cue {name} applies to too few cells to fit its curve")
        kn = np.unique(np.round(np.quantile(x, np.linspace(0.02, 0.98, n_knots)), 4))
        if len(kn) < 2:
            kn = np.array([kn[0], kn[0] + 1.0])
        knots.append(kn)
    X = _design(table, knots)
    reg = np.r_[np.ones(X.shape[1] - 1), 0.0] * l2

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        t = X @ w
        nll = np.sum(np.logaddexp(0.0, t) - y * t)
        grad = X.T @ (1.0 / (1.0 + np.exp(-t)) - y)
        return nll + float(np.sum(reg * w * w)), grad + 2 * reg * w

    w = minimize(loss, np.zeros(X.shape[1]), jac=True, method="L-BFGS-B").x
    curves, at = [], 0
    for kn in knots:
        curves.append((tuple(float(v) for v in kn), tuple(float(v) for v in w[at : at + len(kn)])))
        at += len(kn)
    return {
        "curves": tuple(curves),
        "candidate_weight": float(-w[at]),
        "hole_bias": float(w[at + 1]),
    }


def log_odds_of(table: CueTable, config: AssignmentConfig) -> np.ndarray:
    """The hole log-odds ``config`` gives the table's rows (as ``hole_log_odds`` would)."""
    v = table.values.T
    return curve_log_odds(v, np.isfinite(v), table.has_candidate, config)


def _rounded(fit: dict) -> dict:
    curves = tuple(
        (tuple(round(x, 4) for x in kn), tuple(round(x, 3) for x in lo)) for kn, lo in fit["curves"]
    )
    return {
        "curves": curves,
        "candidate_weight": round(fit["candidate_weight"], 3),
        "hole_bias": round(fit["hole_bias"], 3),
    }


def _plot(config: AssignmentConfig, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = (len(CUES) + 1) // 2
    fig, axes = plt.subplots(2, cols, figsize=(3.7 * cols, 6), constrained_layout=True)
    for ax in axes.ravel()[len(CUES) :]:
        ax.set_visible(False)
    for ax, name, (kn, lo) in zip(axes.ravel(), CUES, config.curves, strict=False):
        ax.plot(kn, lo, "o-")
        ax.axhline(0.0, color="grey", lw=0.5)
        ax.set_title(name)
        ax.set_ylabel("log-odds of a hole")
    fig.suptitle(
        f"hole model: bias {config.hole_bias:+.2f}, a candidate {-config.candidate_weight:+.2f}"
    )
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """``python -m jenga_vision.cue_fit SET... [--check SET...] [--plot FILE]``."""
    ap = argparse.ArgumentParser(prog="python -m jenga_vision.cue_fit", description=__doc__)
    ap.add_argument("sets", nargs="+", help="image sets with truth to fit on")
    ap.add_argument("--check", nargs="*", default=[], help="image sets to report errors on")
    ap.add_argument("--l2", type=float, default=0.3)
    ap.add_argument("--knots", type=int, default=6)
    ap.add_argument("--plot", help="draw the fitted curves into this PNG")
    args = ap.parse_args(argv)
    try:
        train = cue_table(args.sets, progress=True)
        fit = _rounded(fit_cue_curves(train, n_knots=args.knots, l2=args.l2))
        check = cue_table(args.check, progress=True) if args.check else None
    except JengaError as exc:
        print(f"cue_fit: {exc}", file=sys.stderr)
        return 2
    print(f"fitted on {len(train.hole)} cells ({int(train.hole.sum())} holes); cues {CUES}")
    print(f"    curves: tuple = {fit['curves']!r}")
    print(f"    hole_bias: float = {fit['hole_bias']}")
    print(f"    candidate_weight: float = {fit['candidate_weight']}")
    groups = np.unique(train.group)
    if len(groups) >= 2:
        held_out, skipped = 0, []
        for g in groups:
            one = train.subset(train.group == g)
            try:
                part = fit_cue_curves(
                    train.subset(train.group != g), n_knots=args.knots, l2=args.l2
                )
            except JengaError as exc:
                skipped.append(f"{args.sets[g]} ({exc})")
                continue
            cfg = replace(AssignmentConfig(), **part)
            held_out += int(np.sum((log_odds_of(one, cfg) > 0) != one.hole))
        print(f"fit sets, each left out of the fit in turn: cells on the wrong side: {held_out}")
        for why in skipped:
            print(f"    not left out (the rest could not be fitted): {why}")
    fitted = replace(AssignmentConfig(), **fit)
    for name, table in (("fit sets", train), ("check sets", check)):
        if table is None:
            continue
        for label, cfg in (("fitted", fitted), ("defaults", AssignmentConfig())):
            wrong = int(np.sum((log_odds_of(table, cfg) > 0) != table.hole))
            print(f"{name}: {label} model, cells on the wrong side: {wrong} of {len(table.hole)}")
    if args.plot:
        _plot(fitted, args.plot)
        print(f"curves drawn in {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
