"""Filter, differentiator, cycles, phases and the heel-strike detector against known answers."""

from __future__ import annotations

import numpy as np
import pytest

from exoctrl.errors import InputError
from exoctrl.gait import (
    GaitTrial,
    PreprocessConfig,
    build_arrays,
    cycle_fraction,
    detect_heel_strikes,
    differentiate,
    lowpass,
    phase_index,
    prepare_trial,
)
from exoctrl.gait.preprocess import HS_KNEE_OFFSET


@pytest.mark.parametrize("freq", [1.0, 6.0, 9.0])
def test_lowpass_gain_and_zero_phase_on_a_sine(freq):
    fs, fc = 200.0, 6.0
    t = np.arange(0, 10, 1 / fs)
    y = lowpass(np.sin(2 * np.pi * freq * t + 0.3), fs, fc, order=2)
    mid = slice(len(t) // 4, 3 * len(t) // 4)  # away from the ends
    # digital (bilinear) Butterworth run forward and backward: |H|^2 = 1 / (1 + (tan(pi f/fs) / tan(pi fc/fs))^(2N))
    ratio = np.tan(np.pi * freq / fs) / np.tan(np.pi * fc / fs)
    expected = np.sin(2 * np.pi * freq * t + 0.3) / (1 + ratio**4)
    np.testing.assert_allclose(y[mid], expected[mid], atol=2e-3)


def test_lowpass_periodic_keeps_the_ends_and_rejects_cutoff_above_nyquist():
    n, period = 50, 1.0
    t = np.arange(n) * period / n
    x = np.cos(2 * np.pi * t) + 0.2 * np.cos(2 * np.pi * 15 * t)
    y = lowpass(x, n / period, 6.0, periodic=True)
    ratio = np.tan(np.pi * 15 / n) / np.tan(np.pi * 6 / n)
    np.testing.assert_allclose(
        y,
        np.cos(2 * np.pi * t) / (1 + (np.tan(np.pi / n) / np.tan(np.pi * 6 / n)) ** 4)
        + 0.2 * np.cos(2 * np.pi * 15 * t) / (1 + ratio**4),
        atol=1e-6,
    )
    with pytest.raises(InputError, match="Nyquist"):
        lowpass(x, 10.0, 6.0)


def test_differentiate_exact_on_quadratic_and_accurate_on_sine():
    t = np.linspace(0.0, 2.0, 41)
    np.testing.assert_allclose(differentiate(3 * t**2 - 2 * t + 1, t), 6 * t - 2, atol=1e-9)
    t = np.arange(0, 1, 0.01)
    d = differentiate(np.sin(2 * np.pi * t), t, periodic=True, period=1.0)
    # central differences: relative error 1 - sin(wh)/(wh) ~ (wh)^2/6 = 6.6e-4 at w = 2 pi, h = 0.01
    np.testing.assert_allclose(d, 2 * np.pi * np.cos(2 * np.pi * t), atol=2 * np.pi * 7e-4)


def test_cycle_fraction_and_phases_from_known_events():
    t = np.arange(0.0, 3.0, 0.1)
    cycle, frac = cycle_fraction(t, [0.5, 1.5, 2.5])
    assert np.all(cycle[t < 0.45] == -1) and np.all(cycle[t > 2.55] == -1)
    np.testing.assert_allclose(frac[(t > 0.45) & (t < 2.45)], np.tile(np.arange(10) / 10, 2), atol=1e-9)
    k = phase_index(np.array([0.0, 0.49, 0.5, 0.729, 0.73, 0.999, np.nan]))
    assert k.tolist() == [0, 0, 1, 1, 2, 2, -1]
    assert phase_index(np.array([0.2, 0.4]), (0.0, 0.3)).tolist() == [0, 1]
    with pytest.raises(InputError, match="must start at 0"):
        phase_index(np.array([0.1]), (0.1, 0.5))


def test_partial_cycles_extrapolate_one_stride():
    t = np.arange(0.0, 2.0, 0.1)
    cycle, frac = cycle_fraction(t, [0.5, 1.5], partial_cycles=True)
    np.testing.assert_allclose(frac[t < 0.45], (t[t < 0.45] + 0.5) / 1.0)
    assert set(cycle[t < 0.45]) == {-2} and set(cycle[t > 1.55]) == {1}


def knee_with_minimum_at(t, strikes, stride):
    """A knee curve whose terminal-swing minimum is exactly HS_KNEE_OFFSET of a stride before each strike."""
    f = ((t - strikes[0]) / stride + HS_KNEE_OFFSET) % 1.0
    return np.deg2rad(5 + 55 * np.sin(np.pi * f**2.11) ** 2)  # smooth, peak at f = 0.72, minimum only at f = 0


def test_detector_recovers_strikes_of_a_known_curve():
    stride, fs = 1.1, 100.0
    t = np.arange(0, 6.0, 1 / fs)
    strikes = 1.0 + stride * np.arange(5)  # the data start in stance, so every swing is complete
    knee = knee_with_minimum_at(t, strikes, stride)
    found = detect_heel_strikes(t, np.zeros_like(t), knee, cutoff_hz=0)
    inside = strikes[strikes - HS_KNEE_OFFSET * stride < t[-1]]  # each swing peak and knee minimum in the data
    assert len(found) == len(inside)
    np.testing.assert_allclose(found, inside, atol=0.01 * stride)


def make_trial(events: bool = True, cycles: int = 4, stride: float = 1.0) -> GaitTrial:
    t = np.arange(0, cycles * stride + 0.011, 0.01)
    strikes = stride * np.arange(cycles + 1)
    hip = np.deg2rad(10 + 20 * np.cos(2 * np.pi * t / stride))
    knee = knee_with_minimum_at(t, strikes, stride)
    return GaitTrial(
        "S1", "1", t, {"hip_l": hip, "knee_l": knee}, heel_strikes={"left": strikes} if events else {}, source="mem"
    )


def test_prepare_trial_labels_phases_and_velocity():
    prepared = prepare_trial(make_trial(), PreprocessConfig(cutoff_hz=0))
    leg = prepared.legs[0]
    assert leg.side == "left" and set(np.unique(leg.cycle)) == {0, 1, 2, 3}
    np.testing.assert_array_equal(leg.phase, phase_index(leg.fraction))
    np.testing.assert_allclose(
        leg.u[5:-5, 0], -np.deg2rad(20) * 2 * np.pi * np.sin(2 * np.pi * leg.time[5:-5]), atol=0.01
    )
    arrays = build_arrays([prepared, prepare_trial(make_trial(), PreprocessConfig(cutoff_hz=0))])
    assert arrays.n_cycles == 8 and arrays.groups.shape == (arrays.n_samples, 2)
    assert arrays.samples_per_phase(3) == [2 * int(np.sum(leg.phase == k)) for k in range(3)]


@pytest.mark.parametrize("stride", [1.0, 0.863])  # 0.863 s: the last sample of a cycle lies before 1 - 0.5/n
def test_prepare_trial_resamples_per_cycle(stride):
    prepared = prepare_trial(make_trial(stride=stride), PreprocessConfig(cutoff_hz=0, samples_per_cycle=50))
    leg = prepared.legs[0]
    assert len(leg.time) == 4 * 50
    np.testing.assert_allclose(leg.fraction[:50], (np.arange(50) + 0.5) / 50)
    np.testing.assert_allclose(leg.time[:50], stride * (np.arange(50) + 0.5) / 50, atol=1e-9)
    np.testing.assert_allclose(leg.x[:50, 0], np.deg2rad(10 + 20 * np.cos(2 * np.pi * leg.fraction[:50])), atol=2e-3)


def test_prepare_trial_without_events_uses_detector_and_fails_below_two_strikes():
    prepared = prepare_trial(make_trial(events=False, cycles=5), PreprocessConfig(cutoff_hz=0))
    assert "kinematic detector" in prepared.legs[0].event_source
    np.testing.assert_allclose(prepared.legs[0].heel_strikes, [1.0, 2.0, 3.0, 4.0, 5.0], atol=0.01)
    with pytest.raises(InputError, match="fewer than two heel strikes"):
        prepare_trial(make_trial(events=False, cycles=1), PreprocessConfig(cutoff_hz=0))


def test_heel_strike_errors_in_percent_of_the_local_stride():
    from exoctrl.gait.preprocess import heel_strike_errors

    reference = np.array([1.0, 2.0, 3.2])
    errors = heel_strike_errors(np.array([1.02, 1.95, 3.2 + 0.06, 9.0]), reference)
    np.testing.assert_allclose(errors, [2.0, -5.0 / 1.1, 5.0])  # strides 1.0, mean(1.0, 1.2), 1.2
    assert heel_strike_errors(np.array([5.0]), reference).size == 0  # nothing within half a stride
    np.testing.assert_allclose(heel_strike_errors(np.array([0.52]), np.array([0.5]), stride=1.0), [2.0])


def test_detector_error_on_nonan_contact_events(shared_data):
    """Held-out check of the detector (its 3% offset was calibrated on the Schreiber events, not on these)."""
    from exoctrl.gait import heel_strike_errors, read_trials

    errors = []
    for path in sorted((shared_data / "nonan-gaitprint").glob("*.csv")):
        trial = read_trials(path)[0]
        for side in trial.sides:
            x = trial.leg(side)
            errors.append(
                heel_strike_errors(detect_heel_strikes(trial.time, x[:, 0], x[:, 1]), trial.heel_strikes[side])
            )
    errors = np.concatenate(errors)
    assert errors.size > 250  # nearly every recorded strike has a detection within half a stride
    assert np.median(np.abs(errors)) <= 2.0
