"""The force model against the pybullet world (render.world.JengaWorld).

Fast part (default runs): per-level loads, per-block loads of the determinate patterns and a
few negative controls, on small towers. Slow part (``-m slow``): "stable after removal" for
hundreds of random states against the world's collapse verdict.

Measured here (pybullet 3.2.7, 480 Hz, 50 iterations; ``python -m jenga_play.validate
--loads 60 --seed 0``, towers at rest after settling): the sum of the normal forces under each
level matches the weight above, and the model, to 0.11 % at worst (491 levels); a centre-only
level's block carries the whole load above it to 0.034 % (41 levels). A two-sides-only level's
split is *not* determinate in the world: the rigid solver puts each side's force anywhere on
its 25 mm face, so even a symmetric nominal tower splits off half (median 6 %, up to 13.5 %
nominal and 38 % dispersed, 148 blocks). Only the sum of the two is checked tightly; the
split gets a 20 % bound on the towers below. A tower that is still rocking after settling
(11 of those 60) is not in equilibrium and is kept out of the load checks.
"""

from __future__ import annotations

import numpy as np
import pytest

from jenga_play.margins import stable_after_removal
from jenga_play.statics import tower_forces
from jenga_play.tower_state import TowerState
from jenga_vision.tower import DispersionConfig, TowerSpec

render_world = pytest.importorskip("render.world")
JengaWorld = render_world.JengaWorld


def _occ(levels, rows):
    occ = [[1, 1, 1] for _ in range(levels)]
    for lv, row in rows.items():
        occ[lv] = list(row)
    return occ


def _built(levels, rows, *, dispersed, seed):
    spec = TowerSpec(levels=levels)
    occ = _occ(levels, rows)
    world = JengaWorld(
        spec,
        seed=seed,
        dispersion=DispersionConfig() if dispersed else None,
        occupancy=occ,
        visual=False,
    )
    state = TowerState.from_block_dims(
        world.dims,
        occ,
        spec=spec,
        mu=world.physics.mu,
        gravity_mps2=world.physics.gravity_mps2,
    )
    return world, state


_TOWERS = [
    (6, {}, False, 0),
    (8, {2: (0, 1, 0), 4: (1, 0, 1)}, False, 0),
    (8, {2: (0, 1, 0), 4: (1, 0, 1)}, True, 1),
    (10, {1: (1, 0, 1), 3: (0, 1, 0), 6: (1, 0, 1), 7: (0, 1, 0)}, True, 2),
    (8, {3: (1, 1, 0), 5: (0, 1, 1)}, True, 4),
]


@pytest.mark.parametrize(("levels", "rows", "dispersed", "seed"), _TOWERS)
def test_per_level_load_is_the_weight_above_in_world_and_model(levels, rows, dispersed, seed):
    world, state = _built(levels, rows, dispersed=dispersed, seed=seed)
    with world:
        assert world.settle().at_rest
        measured = world.load_under_level_N()
        weight = np.array([world.weight_above_N(k) for k in range(levels)])
    model = tower_forces(state).load_under_level_N()
    np.testing.assert_allclose(model, weight, rtol=1e-9)  # the model's own bookkeeping
    np.testing.assert_allclose(measured, weight, rtol=0.02)
    np.testing.assert_allclose(model, measured, rtol=0.02)


@pytest.mark.parametrize(
    ("levels", "rows", "dispersed", "seed"),
    [
        (8, {2: (0, 1, 0), 4: (1, 0, 1)}, False, 0),
        (8, {2: (0, 1, 0), 4: (1, 0, 1)}, True, 1),
        (6, {1: (0, 1, 0), 3: (1, 0, 1)}, False, 7),
        (10, {1: (1, 0, 1), 3: (0, 1, 0), 6: (1, 0, 1), 7: (0, 1, 0)}, True, 2),
        (6, {2: (1, 0, 1)}, False, 7),
    ],
)
def test_per_block_loads_of_determinate_patterns(levels, rows, dispersed, seed):
    world, state = _built(levels, rows, dispersed=dispersed, seed=seed)
    with world:
        assert world.settle().at_rest
        measured = world.block_loads_N()
    model = tower_forces(state).block_loads_N()
    for lv, row in rows.items():
        if tuple(row) == (0, 1, 0):
            name = f"L{lv}S1"
            assert measured[name] == pytest.approx(model[name], rel=0.10), name
            assert model[name] == pytest.approx(state.weight_above_N(lv), rel=1e-9)
        elif tuple(row) == (1, 0, 1):
            sides = [f"L{lv}S0", f"L{lv}S2"]
            total_w = sum(measured[n] for n in sides)
            total_m = sum(model[n] for n in sides)
            assert total_w == pytest.approx(total_m, rel=0.02)
            for n in sides:  # see the module docstring: the split is not determinate here
                assert measured[n] == pytest.approx(model[n], rel=0.20), n


def test_a_loose_centre_carries_nothing_in_world_and_model():
    # Seed 1's 8-level tower has levels whose centre block is thinner than its sides.
    world, state = _built(8, {}, dispersed=True, seed=1)
    with world:
        world.settle()
        measured = world.block_loads_N()
    forces = tower_forces(state)
    gaps_um = (state.heights_m[:, [0, 2]].mean(axis=1) - state.heights_m[:, 1]) * 1e6
    loose = [lv for lv in range(7) if gaps_um[lv] > 50]
    assert loose, "the seed should give a loose centre block"
    for lv in loose:
        name = f"L{lv}S1"
        assert forces.load_above_N[lv, 1] == 0.0
        assert measured[name] < 0.02 * state.weight_above_N(lv), name


@pytest.mark.parametrize("dispersed", [False, True])
def test_a_side_beside_its_centre_carries_a_share_the_rigid_model_gives_the_centre(dispersed):
    # Once a level's other side is gone, the model puts the whole level above on the centre
    # (the load's line runs through it) and nothing on the side; the world's stack above is
    # not a free body, and the side carries about two thirds of a full level's share
    # (measured at 100 iterations: 0.48-2.66 N against thirds of 1.0-1.76 N, 18 cases).
    # Combined's force threshold is scaled from that share (strategies.Combined.reference).
    world, state = _built(18, {5: (1, 1, 0)}, dispersed=dispersed, seed=0)
    with world:
        assert world.settle().at_rest
        measured = world.block_loads_N()
        third = world.weight_above_N(6) / 3.0
    model = tower_forces(state).block_loads_N()
    assert model["L5S0"] < 0.01 * third
    assert model["L5S1"] == pytest.approx(3.0 * third, rel=0.01)
    assert 0.4 * third < measured["L5S0"] < 1.0 * third
    assert measured["L5S0"] + measured["L5S1"] == pytest.approx(3.0 * third, rel=0.02)


@pytest.mark.parametrize(
    ("levels", "rows", "dispersed", "removed", "stands"),
    [
        (8, {}, False, "L3S0", True),  # a legal side removal
        (8, {}, False, "L3S1", True),  # a legal centre removal
        (8, {3: (1, 0, 1)}, False, "L3S0", False),  # leaves a lone side block: topples
        (8, {3: (1, 1, 0)}, False, "L3S1", False),  # centre and side gone: topples
        (8, {3: (1, 1, 0)}, True, "L3S0", True),  # centre alone carries the tower
        (8, {}, True, "L7S1", True),  # the top level
    ],
)
def test_stable_after_removal_matches_the_world_on_negative_controls(
    levels, rows, dispersed, removed, stands
):
    world, state = _built(levels, rows, dispersed=dispersed, seed=3)
    assert stable_after_removal(state, [removed])[removed] is stands
    with world:
        world.settle()
        world.remove_block(removed)
        verdict = world.watch(0.5, stop_at_rest=False)
    assert verdict.collapsed is (not stands)


def test_validation_writes_json_lines_and_resumes(tmp_path, capsys):
    import json

    from jenga_play.validate import draw_case, main, run_validation
    from jenga_vision.errors import JengaError

    # Same seed and index, same state; different index, (almost surely) another state.
    assert draw_case(0, 3) == draw_case(0, 3) and draw_case(0, 3) != draw_case(0, 4)
    summary = run_validation(3, 0, tmp_path, progress=False)
    lines = (tmp_path / "results.jsonl").read_text().splitlines()
    assert [json.loads(x)["index"] for x in lines] == [0, 1, 2]
    assert summary["states"] == 3
    # An interrupted run: the last line cut in half. Resuming redoes only what is missing.
    first = json.loads(lines[0])
    (tmp_path / "results.jsonl").write_text(lines[0] + "\n" + lines[1][:25])
    assert main(["--states", "4", "--seed", "0", "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "agreement" in out and "predicted stable" in out
    records = [json.loads(x) for x in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert [r["index"] for r in records] == [0, 1, 2, 3]
    assert records[0] == first  # kept, not redone
    assert json.loads((tmp_path / "summary.json").read_text())["states"] == 4
    with pytest.raises(JengaError, match="other settings"):
        run_validation(4, 1, tmp_path, progress=False)


# ----------------------------------------------------------------------------- slow part
@pytest.mark.slow
def test_stable_after_removal_agrees_with_the_world_on_random_states(tmp_path):
    from jenga_play.validate import format_confusion, run_validation

    summary = run_validation(240, 0, tmp_path, progress=False)
    print()
    print(format_confusion(summary))
    assert summary["states"] >= 200
    m = summary["confusion"]
    # Both outcomes must be well represented, or agreement means little.
    assert m["stable_stood"] >= 50 and m["unstable_fell"] >= 50
    assert summary["agreement"] >= 0.98
