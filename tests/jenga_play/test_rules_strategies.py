"""The game's rules and the strategies' bookkeeping, on hand-made towers (no physics)."""

import math

import numpy as np
import pytest

from jenga_play.rules import legal_moves, move_is_legal, place_slot, top_level
from jenga_play.strategies import (
    Choice,
    Combined,
    Kimura2010,
    RandomLegal,
    View,
    Wang2009,
    _ranked,
    full_level_pull_force_N,
    make_strategy,
)
from jenga_vision.errors import JengaError
from jenga_vision.tower import full_occupancy


def test_top_level_and_the_level_below_it_follow_the_rules():
    occ = full_occupancy(6)
    # A complete top: the level below it may be played, the top may not.
    assert not move_is_legal(occ, 5, 0)
    assert move_is_legal(occ, 4, 0)
    # An incomplete top: neither it nor the level below.
    occ.append([0, 1, 0])
    assert top_level(occ) == 6
    assert not move_is_legal(occ, 5, 0)
    assert not move_is_legal(occ, 6, 1)
    assert move_is_legal(occ, 4, 2)


def test_a_removal_must_leave_the_level_able_to_carry_the_tower():
    occ = full_occupancy(6)
    occ[2] = [1, 0, 1]  # centre gone: the sides carry it, neither may go
    assert not move_is_legal(occ, 2, 0)
    assert not move_is_legal(occ, 2, 2)
    occ[3] = [0, 1, 1]  # one side gone: the centre may not go, the other side may
    assert not move_is_legal(occ, 3, 1)
    assert move_is_legal(occ, 3, 2)
    assert "L2S0" not in legal_moves(occ) and "L3S2" in legal_moves(occ)
    assert move_is_legal(occ, 1, 1)  # a full level's centre is legal
    with pytest.raises(JengaError, match="slot"):
        move_is_legal(occ, 1, 3)


def test_blocks_go_on_top_centre_first_then_the_sides():
    occ = full_occupancy(4)
    assert place_slot(occ) == (4, 1)
    occ.append([0, 1, 0])
    assert place_slot(occ) == (4, 0)
    occ[4] = [1, 1, 0]
    assert place_slot(occ) == (4, 2)
    occ[4] = [1, 1, 1]
    assert place_slot(occ) == (5, 1)


def _view(levels=9, **kw):
    return View(tuple(tuple(r) for r in full_occupancy(levels)), **kw)


def test_wang_table_marks_aborted_blocks_until_a_neighbour_comes_out():
    s = Wang2009()
    rng = np.random.default_rng(0)
    view = _view(allowed=frozenset({"L3S0", "L4S2", "L6S0"}))
    first = s.choices(view, rng)
    # Untried: from level 1 up (each under the load it was built with), level 0 last.
    assert [c.name for c in first] == ["L3S0", "L4S2", "L6S0"]
    top_down = Wang2009(order="top_down").choices(_view(allowed=view.allowed | {"L0S2"}), rng)
    assert [c.name for c in top_down] == ["L6S0", "L4S2", "L3S0", "L0S2"]
    assert [c.name for c in s.choices(_view(allowed=frozenset({"L0S2", "L1S0"})), rng)] == [
        "L1S0",
        "L0S2",
    ]
    # The table's bookkeeping, on the top-down order.
    s = Wang2009(order="top_down")
    first = s.choices(view, rng)
    assert all(c.max_motion_mm == s.default_threshold_mm for c in first)
    s.record(first[0], "aborted_motion", movement_mm=1.4, peak_force_N=0.2)
    names = [c.name for c in s.choices(view, rng)]
    assert names == ["L4S2", "L3S0"]  # L6S0 waits
    assert s.table["L6S0"].threshold_mm == pytest.approx(1.4 * 1.5)
    # L4S2 is not L6S0's neighbour (levels 5-7 are): L6S0 still waits after it comes out.
    s.record(Choice("L4S2"), "extracted", movement_mm=0.2, peak_force_N=0.1)
    occ = [list(r) for r in view.occupancy]
    occ[4][2] = 0
    view = View(tuple(tuple(r) for r in occ), allowed=view.allowed)
    assert [c.name for c in s.choices(view, rng)] == ["L3S0"]
    # When nothing is left marked removable, the waiting blocks get another try.
    s.record(Choice("L3S0"), "aborted_motion", movement_mm=1.1, peak_force_N=0.1)
    assert s.choices(view, rng) == []
    assert s.next_round()
    again = s.choices(view, rng)
    assert {c.name for c in again} == {"L6S0", "L3S0"}
    # Ranked by the movement their last attempt saw.
    assert [c.name for c in again] == ["L3S0", "L6S0"]


def test_wang_removal_frees_marked_neighbours():
    s = Wang2009()
    view = _view(allowed=frozenset({"L5S0", "L6S0"}))
    c5, c6 = s.choices(view, np.random.default_rng(0))
    s.record(c5, "aborted_motion", movement_mm=1.2, peak_force_N=0.2)
    assert not s.table["L5S0"].removable
    s.record(c6, "extracted", movement_mm=0.1, peak_force_N=0.1)
    assert s.table["L5S0"].removable


def test_wang_thresholds_stop_growing_and_then_no_candidate_is_left():
    s = Wang2009()
    view = _view(allowed=frozenset({"L2S0"}))
    for _ in range(10):
        choices = s.choices(view, np.random.default_rng(0))
        if not choices and not s.next_round():
            break
        c = s.choices(view, np.random.default_rng(0))[0]
        s.record(c, "aborted_motion", movement_mm=c.max_motion_mm + 0.01, peak_force_N=0.1)
    assert s.table["L2S0"].threshold_mm == pytest.approx(s.max_threshold_mm)
    assert s.choices(view, np.random.default_rng(0)) == []
    assert not s.next_round()


def test_kimura_ranks_by_margin_and_raises_the_threshold_when_all_fail():
    s = Kimura2010()
    view = _view(12)
    choices = s.choices(view, np.random.default_rng(0))
    assert choices and all(c.name in view.legal for c in choices)
    report = view.margins
    margins = [report[c.name].margin_N for c in choices]
    assert margins == sorted(margins, reverse=True)
    c = choices[0]
    floor = s.floor_factor * view.loose_force_N
    assert c.max_force_N == pytest.approx(max(floor, s.threshold_scale * c.model_force_N))
    assert s.next_round()
    assert s.choices(view, np.random.default_rng(0))[0].max_force_N >= c.max_force_N
    while s.next_round():
        pass
    assert s.scale == pytest.approx(s.max_scale)
    s.record(c, "extracted", movement_mm=None, peak_force_N=0.05)
    assert s.scale == pytest.approx(s.threshold_scale)


def test_kimura_raises_the_floor_of_the_blocks_it_calls_loose_too():
    # In games the world loads some blocks the model calls loose a little (0.07-0.09 N against
    # the 0.067 N floor): a raise must give them their chance, as it does the loaded ones.
    s = Kimura2010()
    view = _view(12)
    floor = s.floor_factor * view.loose_force_N
    loose = [c for c in s.choices(view, np.random.default_rng(0)) if c.max_force_N == floor]
    assert loose
    assert s.next_round()
    after = {c.name: c.max_force_N for c in s.choices(view, np.random.default_rng(0))}
    assert after[loose[0].name] == pytest.approx(floor * s.raise_factor)
    while s.next_round():
        pass
    after = {c.name: c.max_force_N for c in s.choices(view, np.random.default_rng(0))}
    assert after[loose[0].name] == pytest.approx(floor * s.max_scale / s.threshold_scale)


def _stop_the_first_choice(s, view, rng):
    """Stop a strategy's first choice by force; check it is skipped until a removal beside it."""
    first = s.choices(view, rng)[0]
    level = int(first.name[1 : first.name.index("S")])
    s.record(first, "aborted_force", movement_mm=None, peak_force_N=1.0)
    assert first.name not in [c.name for c in s.choices(view, rng)]
    assert s.state()["felt_tight"] == {first.name: pytest.approx(first.max_force_N, abs=1e-4)}
    # A block taken beside it (the level above) changes its hold: probed again (by
    # Combined only at the top of its scale, and the scale is left where it was).
    rows = [list(r) for r in full_occupancy(12)]
    rows[level + 1][1] = 0
    taken = View(tuple(map(tuple, rows)))
    if isinstance(s, Combined):
        assert first.name not in [c.name for c in s.choices(taken, rng)]
        scale = s.scale
        s.scale = s.max_scale
        assert first.name in [c.name for c in s.choices(taken, rng)]
        s.scale = scale
    else:
        assert first.name in [c.name for c in s.choices(taken, rng)]
    return first


def test_kimura_does_not_probe_a_tight_block_again_at_a_threshold_it_was_stopped_at():
    s = Kimura2010()
    view = _view(12)
    rng = np.random.default_rng(0)
    first = _stop_the_first_choice(s, view, rng)
    # A block placed on top loads it a little (its model force grows under 5 %): skipped.
    occ = [list(r) for r in full_occupancy(12)] + [[0, 1, 0]]
    assert first.name not in [c.name for c in s.choices(View(tuple(map(tuple, occ))), rng)]
    # So is it under a raised threshold; a success elsewhere sets the scale back, and it is
    # skipped again; its own success clears the memory of it.
    assert s.next_round()
    assert first.name in [c.name for c in s.choices(view, rng)]
    s.record(Choice("L5S1"), "extracted", movement_mm=None, peak_force_N=0.1)
    assert first.name not in [c.name for c in s.choices(view, rng)]
    s.record(first, "extracted", movement_mm=None, peak_force_N=0.1)
    assert s.felt_tight == {}


def test_combined_carries_what_a_probe_felt_to_the_level_mates():
    s = Combined()
    view = _view(12)
    rng = np.random.default_rng(0)
    s.record(Choice("L4S1"), "aborted_force", movement_mm=None, peak_force_N=0.5)
    names = [c.name for c in s.choices(view, rng)]
    # The centre of level 4 is tight: its sides are probably loose and come first; the
    # centre itself comes last.
    assert set(names[:2]) == {"L4S0", "L4S2"}
    assert names[-1] == "L4S1"
    s.record(Choice("L7S0"), "extracted", movement_mm=0.1, peak_force_N=0.04)
    names = [c.name for c in s.choices(view, rng)]
    assert names.index("L7S2") < names.index("L5S0")
    assert all(math.isfinite(c.max_force_N) for c in s.choices(view, rng))


def test_combined_learns_which_side_of_this_towers_levels_comes_out_and_probes_it_first():
    view = _view(12)
    rng = np.random.default_rng(0)

    def before(names, a, b):
        return names.index(a) < names.index(b)

    s = Combined(learn_sides=True)
    names = [c.name for c in s.choices(view, rng)]
    # Nothing learned: the model's order, each level's S0 before its S2 (a tie).
    assert before(names, "L4S0", "L4S2") and before(names, "L5S0", "L5S2")
    # The first probes of two even levels: S0 tight both times, S2 out once.
    s.record(Choice("L2S0"), "aborted_force", movement_mm=None, peak_force_N=0.4)
    s.record(Choice("L6S2"), "extracted", movement_mm=0.1, peak_force_N=0.05)
    s.record(Choice("L8S0"), "aborted_force", movement_mm=None, peak_force_N=0.4)
    # A probe of a level something is known of teaches nothing of the sides.
    s.record(Choice("L2S2"), "aborted_force", movement_mm=None, peak_force_N=0.4)
    assert s.side_loose_rate(4, 0) == pytest.approx(1 / 4)
    assert s.side_loose_rate(4, 2) == pytest.approx(2 / 3)
    assert s.side_loose_rate(5, 0) == s.side_loose_rate(5, 2) == pytest.approx(1 / 2)
    names = [c.name for c in s.choices(view, rng)]
    # Even levels now probe S2 first; odd levels (blocks across them) as before.
    assert before(names, "L4S2", "L4S0") and before(names, "L10S2", "L10S0")
    assert before(names, "L5S0", "L5S2")
    plain = Combined()  # the default does not learn
    for name, outcome in (("L2S0", "aborted_force"), ("L6S2", "extracted")):
        plain.record(Choice(name), outcome, movement_mm=None, peak_force_N=0.1)
    assert before([c.name for c in plain.choices(view, rng)], "L4S0", "L4S2")
    assert s.state()["sides"] == {"even levels S0": "0 of 2 out", "even levels S2": "1 of 1 out"}


def test_combined_does_not_probe_a_tight_block_again_until_its_hold_or_threshold_changes():
    s = Combined()
    view = _view(12)
    rng = np.random.default_rng(0)
    first = _stop_the_first_choice(s, view, rng)
    # A raise lifts its threshold (and the floor) past the one it stopped at: in one step
    # to the top of the scale, and no further.
    assert s.next_round()
    assert s.scale == pytest.approx(s.max_scale)
    again = {c.name: c for c in s.choices(view, rng)}
    assert again[first.name].max_force_N == pytest.approx(
        first.max_force_N * s.max_scale / s.threshold_scale
    )
    # With nothing left there, one last round at the final scale (a third of the load above
    # a block), and no further.
    assert s.next_round()
    assert s.scale == pytest.approx(s.final_scale) and s.final_scale > s.max_scale
    again = {c.name: c for c in s.choices(view, rng)}
    assert again[first.name].max_force_N == pytest.approx(
        first.max_force_N * s.final_scale / s.threshold_scale
    )
    assert not s.next_round()
    s.record(first, "extracted", movement_mm=0.1, peak_force_N=0.1)
    assert s.felt_tight == {} and s.scale == pytest.approx(s.threshold_scale)


def test_combineds_last_round_is_a_setting_and_never_below_the_top_of_its_ladder():
    s = Combined(final_scale=0.75)
    assert s.next_round() and s.scale == pytest.approx(0.75)
    assert not s.next_round()
    with pytest.raises(JengaError, match="final_scale"):
        Combined(final_scale=0.5)


def test_combined_scales_a_side_beside_its_centre_from_the_full_level_force():
    # With L5S2 gone the rigid model hangs level 6 on the centre and leaves L5S0 0.03 N;
    # the world's L5S0 then pulls at about two thirds of its full-level force (0.46 N of
    # 0.67 N on seed 0's tower), so its threshold is scaled from the full-level force.
    occ = [list(r) for r in full_occupancy(18)]
    occ[5][2] = 0
    view = View(tuple(map(tuple, occ)))
    rng = np.random.default_rng(0)
    model = {m: f for m, _, f in _ranked(view)}
    full = full_level_pull_force_N(view, "L5S0")
    # A third of 12 levels' weight on it, two of its faces rubbing, plus its own weight.
    w = 0.0128 * 9.81
    assert full == pytest.approx(0.213 * (2 * 36 * w / 3 + w))
    assert model["L5S0"] < 0.1 * full
    # A block of a full level: the model's f_pull is the full-level force.
    assert model["L7S0"] == pytest.approx(full_level_pull_force_N(view, "L7S0"))
    ours = {c.name: c for c in Combined().choices(view, rng)}
    assert ours["L5S0"].max_force_N == pytest.approx(0.35 * full)
    assert ours["L5S0"].model_force_N == pytest.approx(full)
    plain = {c.name: c for c in Combined(reference="model").choices(view, rng)}
    floor = 3.0 * view.loose_force_N
    assert plain["L5S0"].max_force_N == pytest.approx(floor)
    with pytest.raises(JengaError, match="reference"):
        Combined(reference="nominal")


def test_random_strategy_is_seeded_and_legal():
    view = _view(9)
    a = [c.name for c in RandomLegal().choices(view, np.random.default_rng(3))]
    b = [c.name for c in RandomLegal().choices(view, np.random.default_rng(3))]
    assert a == b and sorted(a) == sorted(view.legal)


def test_unknown_strategy_is_a_clear_error():
    with pytest.raises(JengaError, match="unknown strategy 'greedy'"):
        make_strategy("greedy")


def test_combined_does_not_pull_a_block_that_moved_the_tower_again_at_any_threshold():
    # The tower moved under a force below the threshold: a raise changes nothing (a game
    # retried such a block 3 % higher and the tower fell), a removal beside it may.
    s = Combined()
    view = _view(12)
    rng = np.random.default_rng(0)
    first = s.choices(view, rng)[0]
    level = int(first.name[1 : first.name.index("S")])
    s.record(first, "aborted_motion", movement_mm=1.6, peak_force_N=0.05)
    while s.next_round():
        assert first.name not in [c.name for c in s.choices(view, rng)]
    assert s.state()["felt_tight"] == {first.name: "moved the tower"}
    taken = [list(r) for r in full_occupancy(12)]
    taken[level + 1][1] = 0
    assert first.name in [c.name for c in s.choices(View(tuple(map(tuple, taken))), rng)]
