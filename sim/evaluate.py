"""Steady-walking checks of the simulated patient (used by ``exoctrl bench sim`` and the slow tests).

Cadence from physical heel strikes, foot penetration into the belt, body-weight-support saturation, hip and
knee range of motion against the normative +-2 SD band, and the effect of a pathology.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from exoctrl.sim.metrics import cadence_from_strikes, heel_strikes, normalise_cycles, rom_check
from exoctrl.sim.patient import PatientSim
from exoctrl.sim.reference import normative_curves

from exoctrl.gait.indices import best_lag, gait_profile_score, gait_variable_scores

SETTLE = 3.0  # s of walking ignored before measuring


@dataclass
class Walk:
    """Recorded walk at physics rate (after the settle time): arrays and the heel strikes of the left leg."""

    subject: str
    pathology: str
    cadence: float
    time: np.ndarray
    q: np.ndarray
    contact: np.ndarray
    phase: np.ndarray
    penetration: np.ndarray
    saturated: np.ndarray
    strikes: np.ndarray

    def mean_cycle(self, joint: int) -> np.ndarray:
        """Mean left-heel-strike-normalised curve (51 points, degrees) of joint column ``joint``."""
        return np.rad2deg(normalise_cycles(self.time, self.q[:, joint], self.strikes)).mean(axis=0)


def record_walk(
    subject: str,
    pathology: str | None,
    cadence: float,
    duration: float,
    seed: int = 0,
    policy: str = "template",
    style: float = 0.0,
) -> Walk:
    """Record ``duration`` s of the patient walking alone at ``cadence`` (steps/min), after ``SETTLE`` s.

    ``policy``: the patient's healthy policy (``sim.patient.POLICIES``); ``style``: its own walking style
    (``sim.style``). ``Walk.phase`` is the metronome's.
    """
    sim = PatientSim(subject, pathology, cadence=cadence, seed=seed, policy=policy, style=style)
    sim.run(SETTLE)
    n = int(round(duration / sim.dt))
    time, q, contact = np.empty(n), np.empty((n, 4)), np.empty((n, 2), bool)
    phase, pen, sat = np.empty(n), np.empty(n), np.empty(n, bool)
    for i in range(n):
        s = sim.step()
        time[i], q[i], contact[i], phase[i] = s.time, s.q, s.contact, sim.metronome_phase
        pen[i], sat[i] = s.penetration, s.support_saturated
    return Walk(
        subject, pathology or "none", cadence, time, q, contact, phase, pen, sat, heel_strikes(time, contact[:, 0])
    )


HOLD_CADENCE_TOLERANCE = 0.02  # relative: a walk that holds keeps the cue's cadence this well


def walk_holds(walk: Walk, tolerance: float = HOLD_CADENCE_TOLERANCE) -> bool:
    """Whether the walk holds: cadence within ``tolerance`` of the cue, and one right heel strike in every left stride.

    A walk that broke down (fewer than three left heel strikes, a stumble with an extra or a missing touch-down of
    either foot, a cadence pulled off the cue) does not.
    """
    left = walk.strikes
    if left.size < 3:
        return False
    if abs(cadence_from_strikes(walk.time, left) / walk.cadence - 1.0) > tolerance:
        return False
    t_left, t_right = walk.time[left], walk.time[heel_strikes(walk.time, walk.contact[:, 1])]
    per_stride = np.histogram(t_right, bins=t_left)[0]
    return bool((per_stride == 1).all())


@dataclass(frozen=True)
class WalkCheck:
    """The steady-walking checks of one walk (module docstring): cadence, penetration (mm), ROM (deg), lags."""

    subject: str
    pathology: str
    cadence: float
    duration: float
    strides: int
    cadence_measured: float
    cadence_error_pct: float
    max_penetration_mm: float
    support_saturated_fraction: float
    hs_phase_offset: float
    hip_rom: float
    hip_min: float
    hip_max: float
    hip_in_band: bool
    knee_rom: float
    knee_min: float
    knee_max: float
    knee_in_band: bool
    hip_lag_pct: float  # the circular shift (% of the cycle) that best aligns the mean curve with the
    knee_lag_pct: float  # normative mean (exoctrl.gait.indices.best_lag); positive: the simulation leads
    gps_normative_left: float  # deg: GPS of the left hip and knee mean curves against the normative means
    gps_normative_left_lag_removed: float  # deg: the same after the one shift of both curves that minimises it


def gps_and_lag_removed(curves: np.ndarray, means: np.ndarray) -> tuple[float, float]:
    """GPS (deg) of (51, 2) left hip / knee mean curves against the normative means (deg), as is and at its best lag.

    The lag is one circular shift of both curves together (the grid's last point repeats the first).
    """
    as_is = gait_profile_score(gait_variable_scores(np.radians(curves), np.radians(means)))
    body = curves[:-1]
    shifted = (np.vstack([np.roll(body, s, axis=0), np.roll(body, s, axis=0)[:1]]) for s in range(len(body)))
    best = min(gait_profile_score(gait_variable_scores(np.radians(c), np.radians(means))) for c in shifted)
    return as_is, best


def check_walk(walk: Walk, normative_path: str | Path | None) -> WalkCheck:
    """Measures of one walk; ROM fields are NaN / False when the normative file is not available."""
    measured = cadence_from_strikes(walk.time, walk.strikes)
    hs_phase = walk.phase[walk.strikes]
    # circular mean of the metronome phase at physical heel strikes, in (-0.5, 0.5]
    offset = float(np.angle(np.exp(2j * np.pi * hs_phase).mean()) / (2 * np.pi)) if hs_phase.size else float("nan")
    fields = {}
    norm = normative_curves(normative_path) if normative_path and Path(normative_path).is_file() else None
    curves = {}
    for col, name in ((0, "hip"), (1, "knee")):
        curve = curves[name] = walk.mean_cycle(col) if walk.strikes.size >= 2 else np.full(51, np.nan)
        if norm is not None and np.isfinite(curve).all():
            rc = rom_check(curve, *norm[name])
            fields.update(
                {
                    f"{name}_rom": rc.rom,
                    f"{name}_min": rc.min,
                    f"{name}_max": rc.max,
                    f"{name}_in_band": rc.inside,
                    f"{name}_lag_pct": 100.0 * best_lag(curve, norm[name][0]),
                }
            )
        else:
            fields.update(
                {
                    f"{name}_rom": float(np.ptp(curve)),
                    f"{name}_min": float(np.min(curve)),
                    f"{name}_max": float(np.max(curve)),
                    f"{name}_in_band": False,
                    f"{name}_lag_pct": float("nan"),
                }
            )
    left = np.column_stack([curves["hip"], curves["knee"]])
    if norm is not None and np.isfinite(left).all():
        gps, gps_lag_removed = gps_and_lag_removed(left, np.column_stack([norm["hip"][0], norm["knee"][0]]))
    else:
        gps = gps_lag_removed = float("nan")
    return WalkCheck(
        subject=walk.subject,
        pathology=walk.pathology,
        cadence=walk.cadence,
        duration=float(walk.time[-1] - walk.time[0]),
        strides=max(0, walk.strikes.size - 1),
        cadence_measured=measured,
        cadence_error_pct=100.0 * (measured - walk.cadence) / walk.cadence,
        max_penetration_mm=1e3 * float(walk.penetration.max()),
        support_saturated_fraction=float(walk.saturated.mean()),
        hs_phase_offset=offset,
        gps_normative_left=gps,
        gps_normative_left_lag_removed=gps_lag_removed,
        **fields,
    )


def pathology_effect(normal: Walk, abnormal: Walk) -> dict:
    """How a pathology changes the left leg: swing knee peak, hip curve change, cadence kept."""
    kn, ka = normal.mean_cycle(1), abnormal.mean_cycle(1)
    hn, ha = normal.mean_cycle(0), abnormal.mean_cycle(0)
    return {
        "pathology": abnormal.pathology,
        "swing_knee_peak_normal": float(kn.max()),
        "swing_knee_peak_abnormal": float(ka.max()),
        "swing_knee_peak_timing_normal_pct": float(2 * kn.argmax()),
        "swing_knee_peak_timing_abnormal_pct": float(2 * ka.argmax()),
        "knee_rms_change": float(np.sqrt(np.mean((ka - kn) ** 2))),
        "hip_rms_change": float(np.sqrt(np.mean((ha - hn) ** 2))),
        "hip_max_change": float(np.abs(ha - hn).max()),
        "cadence_normal": cadence_from_strikes(normal.time, normal.strikes),
        "cadence_abnormal": cadence_from_strikes(abnormal.time, abnormal.strikes),
    }


def as_dict(check: WalkCheck) -> dict:
    """Return the check as a plain dict (for ``--json``)."""
    return asdict(check)


def plot_against_normative(walks: list[Walk], normative_path: str | Path, path: str | Path) -> Path:
    """Figure: hip and knee mean cycles of ``walks`` over the normative mean +-2 SD band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from exoctrl.fileio import atomic_path

    norm = normative_curves(normative_path)
    x = np.linspace(0, 100, 51)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (col, name) in zip(axes, ((0, "hip"), (1, "knee"))):
        mean, sd = norm[name]
        ax.fill_between(x, mean - 2 * sd, mean + 2 * sd, color="0.8", label="normative +-2 SD")
        ax.plot(x, mean, "k", lw=1.5, label="normative mean")
        for w in walks:
            ax.plot(x, w.mean_cycle(col), lw=1.2, label=f"{w.subject} {w.cadence:g}/min {w.pathology}")
        ax.set_xlabel("gait cycle (% from left heel strike)")
        ax.set_ylabel(f"{name} flexion (deg)")
        ax.set_title(f"left {name}")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return Path(path)
