"""Block pipeline throughput (run on demand: pytest tests/bench -m bench -n 0).

Single thread. At each size the whole pipeline and the OpenCV primitives of stages 1-2 plus
the batched snakes are timed in the same run, on the same frames, so their ratio holds on a
shared, noisy machine. The bars of issue 3: >= 60 frames/s at 640x480, and the pipeline within
1.25x of the sum of its primitives.
"""

from pathlib import Path

import pytest

from jenga_vision.bench import benchmark, resize_frame
from jenga_vision.runner import load_manifest_lenient, read_image

pytestmark = pytest.mark.bench

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sample-front"
SIZES = [(640, 480), (1280, 720)]


@pytest.fixture(scope="module")
def frames():
    manifest, _, base = load_manifest_lenient(SAMPLE)
    return [(read_image(base / f["image"]), f) for f in manifest["frames"]]


@pytest.mark.parametrize("size", SIZES, ids=[f"{w}x{h}" for w, h in SIZES])
def test_bench_block_pipeline(frames, size, record_property):
    sized = [resize_frame(i, f, size) for i, f in frames]
    r = benchmark(sized, repeat=5)
    for k, v in r.to_dict().items():
        record_property(k, v)
    print(f"\n{size[0]}x{size[1]}: {r.fps:.1f} frames/s, {r.total_ms:.2f} ms; stages {r.stage_ms}")
    print(
        f"primitives {r.primitives_ms:.2f} ms + snakes {r.snake_kernel_ms:.2f} ms; "
        f"ratio {r.ratio:.2f} (to OpenCV alone {r.ratio_opencv:.2f})"
    )
    if size == (640, 480):
        assert r.fps >= 60.0


@pytest.mark.bar  # issue 3's ratio bar, not met yet (measured 4.5-5x): pytest -m bar
@pytest.mark.parametrize("size", SIZES, ids=[f"{w}x{h}" for w, h in SIZES])
def test_bench_block_pipeline_ratio_bar(frames, size):
    sized = [resize_frame(i, f, size) for i, f in frames]
    assert benchmark(sized, repeat=5).ratio <= 1.25
