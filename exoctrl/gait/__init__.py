"""Gait data: a trial model, readers by file type, preprocessing (filter, velocity, heel-strike cycles, phases)
and the learning arrays of the seed paper (x = hip/knee angles, u = their velocities)."""

from exoctrl.gait.dataset import GaitArrays, build_arrays
from exoctrl.gait.model import GaitTrial, leg_joints
from exoctrl.gait.pipeline import LoadResult, expand_paths, load_trials
from exoctrl.gait.preprocess import (
    DEFAULT_PHASES,
    PreparedTrial,
    PreprocessConfig,
    cycle_fraction,
    detect_heel_strikes,
    differentiate,
    lowpass,
    phase_index,
    prepare_trial,
)
from exoctrl.gait.readers import READERS, ReadOptions, read_c3d_events, read_events_table, read_trials

__all__ = [
    "DEFAULT_PHASES", "GaitArrays", "GaitTrial", "LoadResult", "PreparedTrial", "PreprocessConfig", "READERS",
    "ReadOptions", "build_arrays", "cycle_fraction", "detect_heel_strikes", "differentiate", "expand_paths",
    "leg_joints", "load_trials", "lowpass", "phase_index", "prepare_trial", "read_c3d_events",
    "read_events_table", "read_trials",
]
