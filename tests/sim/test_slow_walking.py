"""Full-size steady-walking targets of issue 4 (``pytest -m slow``): 60 s at every paper cadence for every
subject, ROM in the normative band at the comfortable cadence, the ankle mass's effect."""

from __future__ import annotations

import pytest
from exoctrl.sim.evaluate import check_walk, pathology_effect, record_walk

CADENCES = (93.0, 106.0, 119.0, 129.0, 140.0)
SUBJECTS = tuple(f"S{i}" for i in range(1, 8))

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("subject", SUBJECTS)
@pytest.mark.parametrize("cadence", CADENCES)
def test_sixty_seconds_steady(subject, cadence, shared_data):
    check = check_walk(record_walk(subject, None, cadence, 60.0), shared_data / "normative" / "gaitutils_normal.gcd")
    assert abs(check.cadence_error_pct) <= 3.0, check
    assert check.max_penetration_mm <= 5.0, check
    assert check.support_saturated_fraction == 0.0, check
    if cadence == 106.0:
        assert check.hip_in_band and check.knee_in_band, check


@pytest.mark.parametrize("subject", ("S4", "S6"))
def test_ankle_mass_changes_gait_keeps_cadence(subject):
    normal = record_walk(subject, None, 106.0, 60.0)
    heavy = record_walk(subject, "ankle-mass", 106.0, 60.0)
    effect = pathology_effect(normal, heavy)
    assert abs(effect["cadence_abnormal"] - effect["cadence_normal"]) <= 0.03 * effect["cadence_normal"]
    assert effect["knee_rms_change"] > 2.0 and effect["hip_rms_change"] > 1.0, effect
