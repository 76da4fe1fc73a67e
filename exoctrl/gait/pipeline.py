"""Read and prepare many files at once, collecting one-line failures instead of stopping (unless strict)."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from exoctrl.errors import InputError
from exoctrl.gait.preprocess import PreparedTrial, PreprocessConfig, prepare_trial
from exoctrl.gait.readers import READERS, ReadOptions, read_trials
from exoctrl.progress import progress


@dataclass
class LoadResult:
    """What :func:`load_trials` read.

    Attributes
    ----------
    prepared : list of PreparedTrial
    failures : list of str
        One line each: file, row/column or trial, problem.
    files_read : list of str
    """

    prepared: list[PreparedTrial] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)  # one line each: file, row/column or trial, problem
    files_read: list[str] = field(default_factory=list)


def expand_paths(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Files as given; a directory stands for its files of a registered type (recursively, sorted).

    Parameters
    ----------
    paths : iterable of str or os.PathLike

    Returns
    -------
    list of pathlib.Path
    """
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in READERS))
        else:
            out.append(p)
    return out


def load_trials(
    paths: Iterable[str | os.PathLike[str]],
    options: ReadOptions = ReadOptions(),
    config: PreprocessConfig = PreprocessConfig(),
    *,
    strict: bool = False,
    quiet: bool = True,
    on_failure: Callable[[str], None] | None = None,
) -> LoadResult:
    """Read and prepare every trial of ``paths``.

    A bad file or trial adds one line to ``failures`` (and calls ``on_failure``) and the rest goes on. A
    ``.c3d`` whose ``.mot`` was read already (or the reverse) is read once.

    Parameters
    ----------
    paths : iterable of str or os.PathLike
        Files or folders (:func:`expand_paths`).
    options : ReadOptions, optional
        How to read.
    config : PreprocessConfig, optional
        How to prepare.
    strict : bool, default False
        Re-raise the first :class:`InputError`.
    quiet : bool, default True
        No progress bar.
    on_failure : callable, optional
        ``on_failure(line)`` at each failure.

    Returns
    -------
    LoadResult

    Raises
    ------
    InputError
        With ``strict``, the first bad file's.
    """
    result = LoadResult()
    seen: set[str] = set()
    files = expand_paths(paths)
    for path in progress(files, total=len(files), desc="reading", quiet=quiet):
        try:
            trials = read_trials(path, options)
        except InputError as exc:
            _fail(result, str(exc), strict, on_failure)
            continue
        except OSError as exc:
            _fail(result, f"{path}: cannot read ({exc.strerror or exc})", strict, on_failure)
            continue
        fresh = [t for t in trials if (t.source, t.subject, t.trial) not in seen]
        if not fresh:
            continue
        result.files_read.append(str(path))
        for trial in fresh:
            seen.add((trial.source, trial.subject, trial.trial))
            try:
                result.prepared.append(prepare_trial(trial, config))
            except InputError as exc:
                _fail(result, str(exc), strict, on_failure)
    return result


def _fail(result: LoadResult, message: str, strict: bool, on_failure: Callable[[str], None] | None) -> None:
    if strict:
        raise InputError(message)
    result.failures.append(message)
    if on_failure is not None:
        on_failure(message)
