"""Rendering throughput (run on demand: pytest tests/bench -m bench -n 0).

Each size is measured twice in one run: the bare TinyRenderer call and the whole frame
(renderer, sensor model, depth, labels and ground truth), so their ratio is meaningful on a
shared, noisy machine.
"""

import numpy as np
import pytest

from jenga_vision.tower import TowerSpec
from render.appearance import draw_look
from render.camera import front_camera_config, make_camera
from render.frames import apply_look, render_frame
from render.physics_client import pybullet
from render.world import JengaWorld

pytestmark = pytest.mark.bench

SIZES = [(320, 240), (640, 480), (1280, 720)]


@pytest.fixture(scope="module")
def scene():
    world = JengaWorld(TowerSpec(), seed=0)
    look = draw_look(np.random.default_rng(0), len(world.block_ids))
    apply_look(world, look)
    yield world, look
    world.close()


@pytest.mark.parametrize("size", SIZES, ids=[f"{w}x{h}" for w, h in SIZES])
def test_bench_render_frame(benchmark, scene, size):
    world, look = scene
    camera = make_camera(front_camera_config(world.spec, width_px=size[0], height_px=size[1]))
    rng = np.random.default_rng(0)
    frame = benchmark(render_frame, world, camera, look, rng=rng)
    assert frame.image.shape == (size[1], size[0], 3)
    benchmark.extra_info["fps"] = 1.0 / benchmark.stats["mean"]


@pytest.mark.parametrize("shadow", [1, 0], ids=["shadows", "no-shadows"])
@pytest.mark.parametrize("size", SIZES, ids=[f"{w}x{h}" for w, h in SIZES])
def test_bench_tinyrenderer_only(benchmark, scene, size, shadow):
    world, _ = scene
    camera = make_camera(front_camera_config(world.spec, width_px=size[0], height_px=size[1]))
    view, proj = camera.view_matrix(), camera.projection_matrix()

    def bare():
        return world.client.getCameraImage(
            size[0],
            size[1],
            viewMatrix=view,
            projectionMatrix=proj,
            shadow=shadow,
            renderer=pybullet.ER_TINY_RENDERER,
        )

    out = benchmark(bare)
    assert out[0] == size[0]
    benchmark.extra_info["fps"] = 1.0 / benchmark.stats["mean"]
