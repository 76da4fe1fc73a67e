"""What ``exoctrl learn`` stores beside the learned policy: where the data came from and a default APD threshold.

Threshold rule (documented, not fitted to any test): the in-sample APD (Eq. 9) of every training subject over
all phases, from Algorithm 1's own Step-1 components and Eq. 8 projections (:func:`training_apds`); the threshold is ``10 ** (mean + 2 * max(std,
0.15))`` of their log10 values, i.e. two standard deviations above the geometric mean and at least a factor 2.
The training subjects were seen by the reference, so their APDs are optimistic (low): the threshold errs
towards calling a new person abnormal. ``exoctrl assess --threshold`` overrides it.
"""

from __future__ import annotations

import argparse

import numpy as np

from exoctrl.gait.dataset import GaitArrays
from exoctrl.gait.pipeline import LoadResult

MIN_LOG_STD = 0.15


def training_metadata(args: argparse.Namespace, loaded: LoadResult, arrays: GaitArrays,
                      phases: tuple[float, ...]) -> dict:
    return {
        "created_by": "exoctrl learn",
        "units": {"x": "rad", "u": "rad/s"},
        "files": loaded.files_read,
        "files_failed": loaded.failures,
        "subjects": arrays.subject_names,
        "n_cycles": arrays.n_cycles,
        "phase_boundaries": list(phases),
        "preprocessing": {"cutoff_hz": args.cutoff, "partial_cycles": args.partial_cycles,
                          "samples_per_cycle": args.samples_per_cycle, "velocity": "central differences",
                          "knee": args.knee, "units_csv": args.units},
    }


def threshold_from(apds: list[float]) -> float:
    logs = np.log10(np.maximum(np.asarray(apds, dtype=float), 1e-12))
    return float(10 ** (logs.mean() + 2 * max(float(logs.std()), MIN_LOG_STD)))


def training_apds(reference: object) -> dict[str, float]:
    """In-sample APD (Eq. 9) of each training subject over all its phases, from Algorithm 1's per-group
    nullspace errors (``training_summary["groups"]``: samples and RMS of |u_ns_hat - N_hat pi_ref|): the value
    Algorithm 2 gives for that subject up to its own Step-1 refit, groups left out of Step 2 included."""
    sums: dict[str, list[float]] = {}
    for g in reference.training_summary["groups"]:  # type: ignore[attr-defined]
        acc = sums.setdefault(str(g["subject"]), [0.0, 0.0])
        acc[0] += g["n_samples"] * g["nullspace_error_rms"] ** 2
        acc[1] += g["n_samples"]
    return {s: total / (n * reference.variance) for s, (total, n) in sums.items()}  # type: ignore[attr-defined]


def calibrate_threshold(reference: object) -> dict:
    """``apd_threshold`` from the training subjects' in-sample APDs (see module doc)."""
    apds = training_apds(reference)
    return {"apd_threshold": threshold_from(list(apds.values())), "training_apd": apds,
            "threshold_rule": "10**(mean + 2*max(std, 0.15)) of log10 in-sample APD of the training subjects"}
