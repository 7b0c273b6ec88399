"""CPU time of three vision steps, an older checkout against this one, interleaved in one process.

Usage: ``python tools/vision_cpu_ab.py BASE [N]`` where BASE is a checkout of the older build
(``git worktree add /tmp/base COMMIT``). On the first frame of datasets/sample-front it calls
the hole evidence, the registration's boundary scores and the pose's fit N times each (default
200), alternating old and new, and prints each one's fastest and median CPU time (process time,
not wall time: on a shared machine the wall clock swings with the others' load).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from jenga_vision.bench import single_thread
from jenga_vision.camera_geometry import (
    camera_center_face_mm,
    face_to_image_homography,
    intrinsics_of,
)
from jenga_vision.imageset import load_imageset
from jenga_vision.pipeline import BlockPipeline

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def main() -> None:
    """Time the steps, old against new."""
    base = Path(sys.argv[1])
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 200
    single_thread()
    mods = {
        m: (
            _load(f"base_{m}", base / "jenga_vision" / f"{m}.py"),
            importlib.import_module(f"jenga_vision.{m}"),
        )
        for m in ("holes", "registration", "pose")
    }
    set_dir = ROOT / "datasets" / "sample-front"
    frame = load_imageset(set_dir)["frames"][0]
    image = cv2.imread(str(set_dir / frame["image"]))
    pipeline = BlockPipeline()
    d = pipeline.process(image, frame, debug=True).debug
    G = face_to_image_homography(d.homography, d.face)
    K = intrinsics_of(frame, G, image.shape[1::-1])
    cam = camera_center_face_mm(G, K)
    corners = pipeline.rectifier.corners(frame["face_corners_px"])
    gray = cv2.cvtColor(d.rectified, cv2.COLOR_BGR2GRAY)
    on_face = np.flatnonzero(~d.cells.recessed)
    reg = pipeline.config.register
    calls = {
        "hole_evidence": lambda M: M["holes"].hole_evidence(d.rectified, d.face, d.cells, cam),
        "registration scores": lambda M: M["registration"]._level_scores(
            image, corners, d.face, search_mm=reg.search_mm, mm_per_px=reg.mm_per_px, band=reg.band
        ),
        "pose fit_positions": lambda M: M["pose"].fit_positions(gray, d.face, d.cells, on_face),
    }
    for name, fn in calls.items():
        times: dict[int, list[float]] = {0: [], 1: []}
        for _ in range(n):
            for k in (0, 1):
                M = {m: v[k] for m, v in mods.items()}
                t = time.process_time()
                fn(M)
                times[k].append(time.process_time() - t)
        old, new = (np.array(times[k]) * 1e3 for k in (0, 1))
        print(
            f"{name:22s} old min {old.min():.3f} median {np.median(old):.3f} ms | "
            f"new min {new.min():.3f} median {np.median(new):.3f} ms (CPU)"
        )


if __name__ == "__main__":
    main()
