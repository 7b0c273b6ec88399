"""``jenga-vision run`` and ``jenga-vision bench``: the block pipeline on image sets.

``run SET`` finds the blocks on the front face of every frame (Wang et al. 2009, III-B),
writes ``jenga-detections/1`` with ``--out``, a rerun recording with ``--rrd``, prints a
one-line summary and, where the set has truth, the metrics. A frame that cannot be processed
gets its error in the output and on stderr; the exit status is non-zero only if no frame
could be processed.

``bench [SET ...]`` prints frames per second per stage and for the whole pipeline, single
threaded, with the sum of the OpenCV primitives measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tqdm import tqdm

from jenga_vision.errors import JengaError
from jenga_vision.homography import RectifyConfig
from jenga_vision.pipeline import PipelineConfig
from jenga_vision.registration import RegisterConfig

__all__ = ["register", "run_bench", "run_run"]

DEFAULT_BENCH_SET = Path(__file__).resolve().parent.parent / "datasets" / "sample-front"


def _offset(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected DX,DY in pixels, got {text!r}") from None
    return x, y


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WxH, e.g. 640x480, got {text!r}") from None
    if w < 16 or h < 16 or w > 8192 or h > 8192:
        raise argparse.ArgumentTypeError(f"size out of range: {text!r}")
    return w, h


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``run`` and ``bench`` subcommands."""
    r = subparsers.add_parser(
        "run",
        help="find the blocks of every frame of an image set (jenga-detections/1)",
        description="Find every block on the front face of each frame: occupancy, poses "
        "(centre in face mm, image corners) and states. Prints a one-line summary and, where "
        "the set has truth, the metrics (recall and precision over blocks with visible "
        "fraction >= 0.9, centre error, occupancy accuracy, occlusion flagging).",
    )
    r.add_argument("set", metavar="SET", help="image set folder (jenga-imageset/1)")
    r.add_argument("--out", metavar="DETECTIONS.json", help="write jenga-detections/1 here")
    r.add_argument("--rrd", metavar="RUN.rrd", help="write a rerun recording of the run")
    r.add_argument(
        "--track",
        choices=["auto", "on", "off"],
        default="auto",
        help="track blocks from frame to frame (auto: when the frames carry t_s)",
    )
    r.add_argument(
        "--corner-offset-px",
        type=_offset,
        default=(0.0, 0.0),
        metavar="DX,DY",
        help="add this to every face corner (for corners annotated in another pixel "
        "convention); default 0,0",
    )
    r.add_argument(
        "--register-mm",
        type=float,
        default=RegisterConfig().search_mm,
        metavar="MM",
        help="find each face up to MM mm sideways of its corners, leaning up to "
        f"{RegisterConfig().max_lean_mm:g} mm (a tower that leans or slid, corners clicked "
        f"roughly); default {RegisterConfig().search_mm:g}; 0: the corners as given",
    )
    r.add_argument("--json", action="store_true", help="print the summary and metrics as JSON")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=run_run)

    b = subparsers.add_parser(
        "bench",
        help="frames per second of the pipeline, per stage, single threaded",
        description="Time the block pipeline per stage and as a whole, single threaded, and "
        "the sum of its OpenCV primitives (stages 1-2) and batched snakes on the same frames. "
        "Each SET is timed at its own size; without SET the committed sample set is timed at "
        "640x480 and resized to 1280x720.",
    )
    b.add_argument("sets", metavar="SET", nargs="*", help="image sets to time")
    b.add_argument("--frames", type=int, default=8, help="frames per set (default 8)")
    b.add_argument("--repeat", type=int, default=5, help="passes, best kept (default 5)")
    b.add_argument(
        "--size",
        type=_size,
        action="append",
        help="also time the frames resized to WxH (repeatable)",
    )
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.set_defaults(func=run_bench)


def run_run(args: argparse.Namespace) -> int:
    """``jenga-vision run``."""
    from jenga_vision.runner import load_manifest_lenient, run_imageset

    config = PipelineConfig(
        rectify=RectifyConfig(corner_offset_px=tuple(args.corner_offset_px)),
        register=RegisterConfig(search_mm=args.register_mm),
    )
    track = {"auto": None, "on": True, "off": False}[args.track]
    manifest, _, _ = load_manifest_lenient(args.set)  # fails early, in one line
    recorder = None
    if args.rrd:
        from jenga_vision.recording import RunRecorder

        recorder = RunRecorder(args.rrd)
    out_path = Path(args.out) if args.out else None
    if out_path is not None and not out_path.parent.exists():
        raise JengaError(f"cannot write {out_path}: folder {out_path.parent} does not exist")
    n = len(manifest["frames"])
    bar = tqdm(total=n, unit="frame", desc="frames", disable=args.quiet or n < 3, file=sys.stderr)

    def on_error(i: int, name: str, message: str) -> None:
        tqdm.write(f"jenga-vision: frame {i} ({name}): {message}", file=sys.stderr)

    try:
        report = run_imageset(
            args.set,
            config=config,
            track=track,
            recorder=recorder,
            progress=bar.update,
            on_error=on_error,
        )
    finally:
        bar.close()
        if recorder is not None:
            recorder.close()
    if out_path is not None:
        try:
            out_path.write_text(json.dumps(report.document, indent=1) + "\n")
        except OSError as exc:
            raise JengaError(f"cannot write {out_path}: {exc.strerror or exc}") from None
    if args.json:
        print(
            json.dumps(
                {
                    "frames": report.processed + report.failed,
                    "processed": report.processed,
                    "failed": report.failed,
                    "blocks": report.states,
                    "empty_slots": report.holes,
                    "metrics": report.document.get("metrics"),
                }
            )
        )
    else:
        print(report.summary_line())
        for line in report.metrics_lines():
            print(line)
    return 0 if report.processed > 0 else 1


def run_bench(args: argparse.Namespace) -> int:
    """``jenga-vision bench``."""
    from jenga_vision.bench import benchmark, resize_frame, single_thread
    from jenga_vision.runner import load_manifest_lenient, read_image

    single_thread()
    if args.frames < 1 or args.repeat < 1:
        raise JengaError("--frames and --repeat must be at least 1")
    sets = args.sets or [str(DEFAULT_BENCH_SET)]
    sizes = list(args.size or [])
    if not args.sets and not sizes:
        sizes = [(1280, 720)]
    runs = []
    for s in sets:
        manifest, errors, base = load_manifest_lenient(s)
        frames = []
        for frame, err in zip(manifest["frames"], errors, strict=True):
            if err is None and len(frames) < args.frames:
                try:
                    frames.append((read_image(base / frame["image"]), frame))
                except JengaError:
                    continue
        if not frames:
            raise JengaError(f"no readable frames in {s}")
        runs.append((s, frames))
        for size in sizes:
            runs.append(
                (
                    f"{s} resized to {size[0]}x{size[1]}",
                    [resize_frame(i, f, size) for i, f in frames],
                )
            )
    results = []
    for label, frames in tqdm(
        runs, desc="bench", unit="set", file=sys.stderr, disable=len(runs) < 2
    ):
        res = benchmark(frames, repeat=args.repeat)
        results.append((label, res))
    if args.json:
        print(json.dumps([{"set": label, **r.to_dict()} for label, r in results], indent=1))
        return 0
    for label, r in results:
        w, h = r.size
        print(f"{label}: {w}x{h}, {r.frames} frames, single thread")
        for stage, ms in r.stage_ms.items():
            fps = 1000.0 / ms if ms > 0 else float("inf")
            print(f"  {stage:<11} {ms:7.3f} ms  {fps:8.1f} frames/s")
        print(f"  {'pipeline':<11} {r.total_ms:7.3f} ms  {r.fps:8.1f} frames/s")
        prims = ", ".join(f"{k} {v:.3f}" for k, v in r.primitive_ms.items())
        print(f"  OpenCV primitives of stages 1-2: {r.primitives_ms:.3f} ms ({prims})")
        print(f"  batched snakes (forces + iterations): {r.snake_kernel_ms:.3f} ms")
        print(
            f"  pipeline / (primitives + snakes) = {r.ratio:.2f}; "
            f"pipeline / OpenCV primitives = {r.ratio_opencv:.2f}"
        )
    return 0
