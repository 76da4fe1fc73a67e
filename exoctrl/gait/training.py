"""What ``exoctrl learn`` stores beside the learned policy: where the data came from and a default APD threshold.

Threshold rule (documented, not fitted to any test): APD (Algorithm 2) of every training group (subject x
condition) against the new reference; the threshold is ``10 ** (mean + 2 * max(std, 0.15))`` of their log10
values, i.e. two standard deviations above the geometric mean and at least a factor 2. The training groups
were seen by the reference, so their APDs are optimistic (low): the threshold errs towards calling a new
person abnormal. ``exoctrl assess --threshold`` overrides it.
"""

from __future__ import annotations

import argparse

import numpy as np

from exoctrl.gait.assessment import assess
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


def calibrate_threshold(arrays: GaitArrays, reference: object) -> dict:
    """``apd_threshold`` and the training groups' APDs it came from (see module doc)."""
    results = assess(arrays, reference, threshold=None, group_by="condition")
    apds = [r.apd for r in results]
    return {"apd_threshold": threshold_from(apds),
            "training_apd": [{"subject": r.subject, "condition": r.condition, "apd": r.apd} for r in results],
            "threshold_rule": "10**(mean + 2*max(std, 0.15)) of log10 APD of the training groups (in-sample)"}
