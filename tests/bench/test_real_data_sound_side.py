"""``exoctrl bench real-data``'s sound-side check on the real NONAN walks: a known one-sided perturbation of the left
leg must raise its score against the same person's right leg, the more clearly once each leg's static IMU offset
is aligned (NONAN's angles are not zeroed: an offset between the legs is the sensors', not the gait's)."""

from __future__ import annotations


def test_a_one_sided_perturbation_raises_the_left_leg_score(shared_data):
    from exoctrl.bench.real_data import inventory, sound_side_check

    _, prepared = inventory(shared_data / "nonan-gaitprint", None)
    found = sound_side_check(prepared, seed=0)
    assert len(found) == 3  # the three long two-legged walks
    for walk, row in found.items():
        assert {"right_held_out", "left", "left_stiff-knee", "left_crouch", "left_reduced-hip"} <= set(row)
        for kind in ("stiff-knee", "crouch"):  # knee excursion x 0.55; hip +10 deg and knee +25 deg at extension
            assert row[f"left_{kind}"]["apd"] > row["left"]["apd"], (walk, kind, row)
        # aligned, every perturbation (also the reduced hip excursion, x 0.6) scores above the healthy left leg,
        # which the older walker's 7.6 / 6.2 deg leg-to-leg offset (hip / knee) hides as recorded
        for kind in ("stiff-knee", "crouch", "reduced-hip"):
            assert row[f"left_{kind}"]["apd_offsets_aligned"] > 1.5 * row["left"]["apd_offsets_aligned"], (walk, kind)
    # Step 2 per phase: every perturbed left leg of every walk above every healthy left leg (aligned), where the
    # pooled reference's older walker (0.32) scores above the middle-aged one's reduced hip (0.29)
    healthy = [row["left"]["apd_per_phase_offsets_aligned"] for row in found.values()]
    perturbed = [
        v["apd_per_phase_offsets_aligned"]
        for row in found.values()
        for k, v in row.items()
        if k != "left" and k != "right_held_out"
    ]
    assert min(perturbed) > max(healthy), (healthy, perturbed)
