"""The seed paper's experiment in simulation: subjects x cadences x trials, normal and abnormal.

Each trial writes two files into the output folder:

* ``<subject>_<condition>_<cadence>_<trial>.csv``: the long-format gait CSV (``COLUMNS``), sampled at
  ``SAMPLE_RATE``: left hip and knee flexion in degrees, ``event`` = ``HS`` on the sample of a left heel
  strike (the left foot touching the belt after a swing), cadence in steps/min, belt speed in m/s, lengths
  in m;
* ``<same name>.npz``: the ground truth at the same samples: ``time``, ``phase`` (left-leg cycle
  fraction of the metronome that drives the patient), ``phase_hs`` (the same from the physical heel
  strikes, NaN before the first and after the last; physical heel strike comes 3-7 % of a cycle after the
  metronome's 0), ``hs_index``, ``phase_k`` (n, 2), ``A`` (n, 2, 2: row per leg, 1 x 2 in its hip, knee),
  ``b`` (n, 2), ``u_intended`` (n, 4), ``q`` / ``qd`` (n, 4, rad, JOINTS order), ``contact`` (n, 2),
  ``support_force`` (n,), ``penetration`` (n,), and scalars ``seed``, ``cadence``, ``step_length``,
  ``belt_speed``, ``pathology``.

Every subject walks with its own style (``TrialSpec.style``, ``sim.style``; 0: the normative mean curves).
Recording starts after ``WARMUP`` s of walking. Trials run in parallel over ``processes`` workers;
each trial's seed comes from (seed, subject, cadence, condition, trial), so results do not depend on
the worker that ran them.
"""

from __future__ import annotations

import csv
import io
import multiprocessing
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from exoctrl.sim.anthropometry import SUBJECTS, get_subject
from exoctrl.sim.metrics import heel_strikes
from exoctrl.sim.pathology import parse_pathology
from exoctrl.sim.patient import PatientSim, check_cadence
from exoctrl.sim.style import check_style

from exoctrl.errors import InputError
from exoctrl.fileio import atomic_path, atomic_write
from exoctrl.progress import progress

COLUMNS = (
    "subject",
    "trial",
    "time",
    "hip_flexion",
    "knee_flexion",
    "event",
    "condition",
    "speed",
    "cadence",
    "leg_length",
    "thigh_length",
    "shank_length",
)
PAPER_CADENCES = (93.0, 106.0, 119.0, 129.0, 140.0)
CONDITIONS = ("normal", "abnormal")
SAMPLE_RATE = 100.0  # Hz, like the paper's motion capture (120-200 Hz)
WARMUP = 2.0  # s


@dataclass(frozen=True)
class TrialSpec:
    """One simulated trial of the cohort: subject, cadence (steps/min), condition, trial number, seed, s."""

    subject: str
    cadence: float
    condition: str
    trial: int
    seed: int
    duration: float
    abnormal: str = "ankle-mass"
    policy: str = "template"  # the patient's healthy policy (sim.patient.POLICIES)
    style: float = 0.0  # the subject's own walking style (sim.style)

    @property
    def name(self) -> str:
        """File stem of the trial: ``SUBJECT_CONDITION_CADENCE_TRIAL``."""
        return f"{self.subject}_{self.condition}_{self.cadence:g}_{self.trial:02d}"


def trial_seed(seed: int, subject: str, cadence: float, condition: str, trial: int) -> int:
    """Seed of one trial, independent of the order trials run in."""
    key = [
        int(seed),
        list(SUBJECTS).index(subject) if subject in SUBJECTS else zlib.crc32(subject.encode()),
        int(round(cadence * 10)),
        CONDITIONS.index(condition),
        int(trial),
    ]
    return int(np.random.SeedSequence(key).generate_state(1)[0])


def plan_cohort(
    subjects: Sequence[str],
    cadences: Sequence[float],
    trials: int,
    conditions: Sequence[str],
    duration: float,
    seed: int,
    abnormal: str = "ankle-mass",
    policy: str = "template",
    style: float = 0.0,
) -> list[TrialSpec]:
    """Check every input (InputError naming it) and list the trials; nothing is simulated yet."""
    for s in subjects:
        get_subject(s)
    for c in cadences:
        check_cadence(c)
    for c in conditions:
        if c not in CONDITIONS:
            raise InputError(f"unknown condition {c!r}; use normal, abnormal")
    if not isinstance(trials, int) or trials < 1:
        raise InputError(f"trials must be a positive integer, got {trials!r}")
    if not isinstance(duration, (int, float)) or not 1.0 <= duration <= 3600.0:
        raise InputError(f"duration {duration!r} s outside 1-3600 s")
    if parse_pathology(abnormal) is None:
        raise InputError("abnormal pathology must not be 'none'")
    from exoctrl.sim.patient import POLICIES

    if policy not in POLICIES:
        raise InputError(f"policy {policy!r}: use one of {', '.join(POLICIES)}")
    style = check_style(style)
    return [
        TrialSpec(s, float(c), cond, t, trial_seed(seed, s, c, cond, t), float(duration), abnormal, policy, style)
        for s in subjects
        for c in cadences
        for cond in conditions
        for t in range(1, trials + 1)
    ]


def simulate_trial(spec: TrialSpec) -> dict[str, np.ndarray]:
    """Run one trial; arrays sampled at SAMPLE_RATE after the warm-up."""
    pathology = spec.abnormal if spec.condition == "abnormal" else None
    sim = PatientSim(
        spec.subject, pathology, cadence=spec.cadence, seed=spec.seed, policy=spec.policy, style=spec.style
    )
    sim.run(WARMUP)
    every = max(1, int(round(1.0 / (SAMPLE_RATE * sim.dt))))
    n = int(round(spec.duration * SAMPLE_RATE))
    rec = {
        k: []
        for k in (
            "time",
            "phase",
            "phase_k",
            "A",
            "b",
            "u_intended",
            "q",
            "qd",
            "contact",
            "support_force",
            "penetration",
            "stride_frequency",
        )
    }
    contact_fine = []
    time_fine = []
    for i in range(n * every):
        state = sim.step()
        contact_fine.append(state.contact[0])
        time_fine.append(state.time)
        if (i + 1) % every == 0:
            for key in rec:
                rec[key].append(getattr(state, key))
    out = {k: np.asarray(v) for k, v in rec.items()}
    out["time"] = out["time"] - WARMUP
    # Heel strikes found at physics rate, marked on the first sample at or after them.
    tf = np.asarray(time_fine) - WARMUP
    hs_fine = heel_strikes(tf, np.asarray(contact_fine))
    hs = np.unique(np.searchsorted(out["time"], tf[hs_fine] - 1e-9))
    out["hs_index"] = hs[hs < out["time"].size]
    out["phase_hs"] = phase_from_strikes(out["time"], out["hs_index"])
    out.update(
        seed=np.int64(spec.seed),
        cadence=np.float64(spec.cadence),
        step_length=np.float64(sim.step_length),
        belt_speed=np.float64(sim.belt_speed),
        pathology=np.str_(pathology or "none"),
    )
    return out


def phase_from_strikes(time: np.ndarray, strikes: np.ndarray) -> np.ndarray:
    """Compute the cycle fraction from the physical left heel strikes (linear between them; NaN outside).

    This is what a gait lab would compute, next to the metronome's ``phase`` that drives the patient.
    """
    out = np.full(time.size, np.nan)
    for a, b in zip(strikes[:-1], strikes[1:]):
        out[a:b] = (time[a:b] - time[a]) / (time[b] - time[a])
    return out


def trial_csv(spec: TrialSpec, data: dict[str, np.ndarray]) -> str:
    """Format one recorded trial as long-format CSV text (``COLUMNS``; ``HS`` marks the heel strikes)."""
    subject = get_subject(spec.subject)
    events = np.full(data["time"].size, "", dtype=object)
    events[data["hs_index"]] = "HS"
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    hip = np.rad2deg(data["q"][:, 0])
    knee = np.rad2deg(data["q"][:, 1])
    for i, t in enumerate(data["time"]):
        writer.writerow(
            [
                spec.subject,
                spec.trial,
                f"{t:.3f}",
                f"{hip[i]:.4f}",
                f"{knee[i]:.4f}",
                events[i],
                spec.condition,
                f"{float(data['belt_speed']):.4f}",
                f"{spec.cadence:g}",
                f"{subject.leg_length:.4f}",
                f"{subject.thigh_length:.4f}",
                f"{subject.shank_length:.4f}",
            ]
        )
    return buf.getvalue()


def write_trial(spec: TrialSpec, out_dir: str | Path) -> dict:
    """Simulate and write ``<name>.csv`` and ``<name>.npz``; returns what was written."""
    out_dir = Path(out_dir)
    data = simulate_trial(spec)
    csv_path = out_dir / f"{spec.name}.csv"
    npz_path = out_dir / f"{spec.name}.npz"
    atomic_write(csv_path, trial_csv(spec, data))
    with atomic_path(npz_path) as tmp:
        np.savez_compressed(tmp, **data)
    return {
        "csv": str(csv_path),
        "ground_truth": str(npz_path),
        **asdict(spec),
        "heel_strikes": int(data["hs_index"].size),
        "samples": int(data["time"].size),
    }


def _write_star(args: tuple[TrialSpec, str]) -> dict:
    return write_trial(*args)


def run_cohort(out_dir: str | Path, specs: Sequence[TrialSpec], processes: int = 2, quiet: bool = False) -> list[dict]:
    """Write every trial of ``specs`` (in parallel when ``processes`` > 1); results in ``specs`` order."""
    jobs = [(spec, str(out_dir)) for spec in specs]
    processes = max(1, min(processes, len(jobs)))
    if processes == 1:
        results = [_write_star(j) for j in progress(jobs, total=len(jobs), desc="cohort", quiet=quiet)]
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(processes) as pool:
            results = list(progress(pool.imap(_write_star, jobs), total=len(jobs), desc="cohort", quiet=quiet))
    return results
