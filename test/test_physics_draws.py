"""bench.physics_draws: the error-draw study behind the physics root-error figure."""
import math

from bench import physics_draws


def test_draws_on_one_record():
    """Two error draws of one cached MuJoCo record: per-draw means, the physics - one_euro
    gap and the count of draws that meet the root target agree with each other, and the
    draws are different realisations."""
    out = physics_draws.run(draws=(0, 1), records=[("lift_and_hold_2kg", "small")])
    assert out["records"] == ["lift_and_hold_2kg__small"]
    d0, d1 = out["draws"]["0"], out["draws"]["1"]
    for d in (d0, d1):
        for method in ("one_euro", "physics"):
            assert all(math.isfinite(d[method][k]) and d[method][k] > 0 for k in physics_draws.KEYS)
        assert all(math.isfinite(d["physics"][k]) for k in physics_draws.FORCE_KEYS)
        # the GRF groups: no walk / stand / squat record here
        assert math.isnan(d["physics"]["walk_grf_rmse_bw_pct"])
        assert math.isnan(d["physics"]["stand_squat_walk_grf_vertical_rmse_bw_pct"])
        assert math.isclose(d["root_gap_mm"], d["physics"]["root_err_mm"] - d["one_euro"]["root_err_mm"])
        assert math.isclose(d["root_gap_mm_per_record"]["lift_and_hold_2kg__small"], d["root_gap_mm"])
    assert d0["one_euro"]["root_err_mm"] != d1["one_euro"]["root_err_mm"]   # independent realisations
    assert out["root_gap_mm_per_draw"] == [d0["root_gap_mm"], d1["root_gap_mm"]]
    assert out["draws_physics_better"] == sum(g < 0 for g in out["root_gap_mm_per_draw"])


def test_grf_target_groups():
    from bench.physics import grf_target_groups
    names = ["walk__small", "squat__large", "stand_sway__small", "jump__small", "lift_and_hold_2kg__small",
             "sit_on_box__large", "walk__large"]
    walk, ssw = grf_target_groups(names)
    assert walk == ["walk__small", "walk__large"]
    assert ssw == ["walk__small", "squat__large", "stand_sway__small", "walk__large"]
    assert grf_target_groups([]) == ([], [])
