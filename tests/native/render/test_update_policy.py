"""The update policy's cost model (render/update_policy.py) on numbers worked by hand."""

from __future__ import annotations

import pytest

from native.render.update_policy import (AMORTIZE_FRAMES, FORECAST_MARGIN, ROTATION_GAIN, ROTATION_RECOVERY, SMOOTHING,
                                         LocalForecast, UpdateCosts, choose)


def costs(trace=1e-8) -> UpdateCosts:
    return UpdateCosts({"refit": 1e-8, "restructure": 5e-8, "clusters": 1e-7, "rebuild": 3e-7, "clustering": 4e-6},
                       trace, fixed={"subtree": 1e-3})


def test_each_mode_costs_its_update_plus_its_trace():
    c = costs()
    d = choose("m", 100_000, refit_sah=40.0, rebuild_sah=30.0, cluster_ratio=1.2, has_clusters=True, share=0.5,
               pixel_samples=1_000_000, costs=c)
    trace = 1e-8 * 1_000_000 * 0.5
    fresh = 30.0 * (1.0 + FORECAST_MARGIN)
    assert d.seconds["refit"] == pytest.approx(trace * 40.0)  # the refit is already paid
    assert d.seconds["rebuild"] == pytest.approx(3e-7 * 100_000 + trace * fresh)
    assert d.seconds["clusters"] == pytest.approx(1e-7 * 100_000 + trace * fresh * 1.2)
    rotated = 40.0 * (1.0 - ROTATION_GAIN)  # a tree never rotated: the first sweep's typical gain
    assert d.seconds["restructure"] == pytest.approx(5e-8 * 100_000 + trace * rotated)
    assert "local" not in d.seconds  # no exploded subtree was found
    assert d.mode == "rebuild" and "m: rebuild" in d.line()


def test_rotations_are_forecast_from_the_last_sweep_or_what_the_refits_added():
    c = costs()
    spent = choose("m", 100_000, 30.0, 30.0, 1.2, True, 1.0, 1_000, c, rotation_gain=0.001, built_sah=30.0)
    assert spent.sah["restructure"] == pytest.approx(30.0 * 0.999) and spent.mode == "refit", spent.line()
    degraded = choose("m", 100_000, 36.0, 30.0, 1.2, True, 1.0, 1_000, c, rotation_gain=0.001, built_sah=30.0)
    assert degraded.sah["restructure"] == pytest.approx(36.0 - ROTATION_RECOVERY * 6.0)


def test_a_local_rebuild_wins_when_a_few_subtrees_hold_the_excess():
    """A 1M-triangle mesh whose refit tree is 10 SAH worse, 9 of it in subtrees holding 5% of the triangles:
    rebuilding those (update 18 ms: the builder's rate, plus each subtree's launches) beats the full rebuild
    (300 ms) and the refit's trace time."""
    local = LocalForecast(sah_saving=9.0, primitives=50_000, subtrees=3)
    d = choose("m", 1_000_000, refit_sah=40.0, rebuild_sah=30.0, cluster_ratio=1.2, has_clusters=True, share=1.0,
               pixel_samples=1_000_000, costs=costs(), local=local)
    assert d.sah["local"] == pytest.approx(40.0 - (1.0 - FORECAST_MARGIN) * 9.0)
    assert d.seconds["local"] == pytest.approx(3e-7 * 50_000 + 3 * 1e-3 + 1e-8 * 1_000_000 * d.sah["local"])
    assert d.mode == "local", d.line()


def test_few_samples_keep_the_refit_and_clustering_is_spread_over_frames():
    c = costs()
    d = choose("m", 100_000, 40.0, 30.0, 1.1, False, 1.0, 1_000, c)
    assert d.mode == "refit"
    assert d.seconds["clusters"] - c.trace_per_sah * 1_000 * 30.0 * (1 + FORECAST_MARGIN) * 1.1 == pytest.approx(
        1e-7 * 100_000 + 4e-6 * 100_000 / AMORTIZE_FRAMES)


def test_clusters_win_when_the_update_dominates_and_their_tree_is_close():
    c = costs(trace=2e-9)
    d = choose("m", 1_000_000, refit_sah=120.0, rebuild_sah=40.0, cluster_ratio=1.02, has_clusters=True, share=1.0,
               pixel_samples=76_800 * 16, costs=c)
    assert d.mode == "clusters", d.line()


def test_measurements_move_the_constants_by_a_moving_average():
    c = costs()
    c.observe_update("rebuild", 1000, 1e-3)  # 1e-6 s a triangle
    assert c.per_triangle["rebuild"] == pytest.approx((1 - SMOOTHING) * 3e-7 + SMOOTHING * 1e-6)
    c.observe_render(2.0, 1_000_000, 20.0)
    assert c.trace_per_sah == pytest.approx((1 - SMOOTHING) * 1e-8 + SMOOTHING * 2.0 / 20e6)
    before = dict(c.per_triangle), c.trace_per_sah
    c.observe_update("rebuild", 0, 1.0)  # nothing to learn from
    c.observe_render(0.0, 100, 1.0)
    assert (dict(c.per_triangle), c.trace_per_sah) == before


def test_defaults_exist_for_every_device_and_builder():
    for is_cuda in (False, True):
        for builder in ("lbvh", "hlbvh2", "grid_sah"):
            c = UpdateCosts.for_device(is_cuda, builder)
            assert all(v > 0 for v in c.per_triangle.values()) and c.trace_per_sah > 0


def test_fixed_costs_are_paid_at_any_size_and_kept_out_of_the_per_triangle_rate():
    """A 224-triangle update is mostly launches: its measured time, net of the fixed part, moves the rate."""
    c = UpdateCosts.for_device(False, "hlbvh2")
    fixed, rate = c.fixed["restructure"], c.per_triangle["restructure"]
    assert c.seconds("restructure", 224) == pytest.approx(fixed + rate * 224)
    c.observe_update("restructure", 224, fixed + 224 * 1e-6)
    assert c.per_triangle["restructure"] == pytest.approx((1 - SMOOTHING) * rate + SMOOTHING * 1e-6)
    c.observe_update("restructure", 224, 0.5 * fixed)  # faster than its fixed part: a rate of zero, not negative
    assert c.per_triangle["restructure"] >= 0.0
