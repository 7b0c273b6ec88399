"""Motion-monitor throughput (run on demand: pytest tests/bench -m bench -n 0).

One thread (``cv2.setNumThreads(1)``), 640x480 frames of a rendered push sequence (the
default 18-level tower, overhead camera). The whole monitor per frame (crop, grey, smoothing,
light normalization, forward LK from the reference, the backward check, the dominant-motion
estimate, the decision) is measured against the bare ``calcOpticalFlowPyrLK`` call on the
same frames with the same points and parameters, in the same run, so the ratio means something
on a shared machine. The bars: >= 250 frames/s, and within 1.2x of the bare call.

The bare call is given the full grey frames, as a plain use of OpenCV would; the monitor
crops to the tower region first. The bare call on the same crop is measured too and reported
(``extra_info``), so the cost of the forward-backward check itself can be read off.
"""

import time

import cv2
import numpy as np
import pytest

from jenga_vision.motion import MotionConfig, MotionMonitor, read_frame, region_from_frame
from render.sequence import SequenceConfig, write_sequence

pytestmark = pytest.mark.bench

FPS_BAR = 250.0
RATIO_BAR = 1.2


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    cv2.setNumThreads(1)
    folder = tmp_path_factory.mktemp("bench-motion")
    config = SequenceConfig(motion="push", frames=12, onset=3, amplitude_mm=3.0, seed=0)
    manifest = write_sequence(folder, config)
    images = [read_frame(folder / f["image"]) for f in manifest["frames"]]
    assert images[0].shape == (480, 640, 3)
    region = region_from_frame(manifest["frames"][0], manifest)
    return images, region


def _monitor(frames):
    images, region = frames
    monitor = MotionMonitor(region, MotionConfig())
    first = monitor.update(images[0])
    pts = first.points_xy.astype(np.float32).reshape(-1, 1, 2)
    return monitor, pts


def _cycle(images):
    state = {"i": 0}

    def next_index():
        state["i"] = state["i"] % (len(images) - 1) + 1
        return state["i"]

    return next_index


def _median_ms(fn, rounds=15, per_round=40):
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(per_round):
            fn()
        times.append((time.perf_counter() - t0) / per_round)
    return float(np.median(times)) * 1000


def test_bench_monitor_per_frame(benchmark, frames):
    images, _ = frames
    monitor, _ = _monitor(frames)
    nxt = _cycle(images)
    result = benchmark(lambda: monitor.update(images[nxt()]))
    assert result.state == "measured"
    benchmark.extra_info["fps"] = 1.0 / benchmark.stats["median"]
    benchmark.extra_info["features"] = result.features


def test_bench_bare_lk_full_frame(benchmark, frames):
    images, _ = frames
    _, pts = _monitor(frames)
    grays = [cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) for i in images]
    params = MotionConfig().lk_params
    nxt = _cycle(images)
    benchmark(lambda: cv2.calcOpticalFlowPyrLK(grays[0], grays[nxt()], pts, None, **params))
    benchmark.extra_info["fps"] = 1.0 / benchmark.stats["median"]
    benchmark.extra_info["features"] = len(pts)


def test_bench_monitor_against_bare_lk(frames, record_property):
    """The bars, measured interleaved in one run (median of 15 rounds of 40 frames each)."""
    cv2.setNumThreads(1)
    images, _ = frames
    monitor, pts = _monitor(frames)
    grays = [cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) for i in images]
    x0, y0, x1, y1 = monitor._box
    crops = [g[y0:y1, x0:x1].copy() for g in grays]
    crop_pts = pts - np.float32([x0, y0])
    params = MotionConfig().lk_params
    a, b, c = _cycle(images), _cycle(images), _cycle(images)
    monitor_ms, bare_ms, crop_ms = [], [], []
    for _ in range(3):  # interleaved, so a slow spell hits all three
        monitor_ms.append(_median_ms(lambda: monitor.update(images[a()])))
        bare_ms.append(
            _median_ms(lambda: cv2.calcOpticalFlowPyrLK(grays[0], grays[b()], pts, None, **params))
        )
        crop_ms.append(
            _median_ms(
                lambda: cv2.calcOpticalFlowPyrLK(crops[0], crops[c()], crop_pts, None, **params)
            )
        )
    m, full, crop = min(monitor_ms), min(bare_ms), min(crop_ms)
    fps, ratio = 1000.0 / m, m / full
    for key, value in {
        "monitor_ms": m,
        "bare_lk_full_frame_ms": full,
        "bare_lk_same_crop_ms": crop,
        "monitor_fps": fps,
        "ratio_to_bare_full_frame": ratio,
        "ratio_to_bare_same_crop": m / crop,
        "features": len(pts),
    }.items():
        record_property(key, round(value, 4))
    print(
        f"\nmonitor {m:.3f} ms/frame ({fps:.0f} fps), bare LK full frame {full:.3f} ms, "
        f"bare LK same crop {crop:.3f} ms; ratio {ratio:.2f} (crop {m / crop:.2f}), "
        f"{len(pts)} features"
    )
    assert fps >= FPS_BAR
    assert ratio <= RATIO_BAR
