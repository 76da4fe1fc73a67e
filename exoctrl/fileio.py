"""Atomic file writes (a reader never sees a half-written file) and the JSON the commands print and write."""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename.

    For writers that want a file name (``np.savez``, ``savefig``). On error the temporary file is removed and
    ``path`` is left as it was.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write; its folder is created if missing.
    suffix : str, optional
        Suffix of the temporary file; defaults to ``path``'s own, as some writers look at it.

    Yields
    ------
    pathlib.Path
        The temporary file to write to. On leaving the ``with`` block without an exception it gets the mode a
        plain ``open()`` would give and replaces ``path``.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = sibling_file(target, suffix if suffix is not None else target.suffix)
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def sibling_file(target: Path, suffix: str) -> Path:
    """Create an empty, uniquely named hidden file beside ``target`` to write before it replaces ``target``.

    The name is ``.NAME.XXXX<suffix>``; the mode is the one a plain ``open()`` would give (``mkstemp`` alone
    makes it private, 0600).

    Parameters
    ----------
    target : pathlib.Path
        The file it will replace; its folder must exist.
    suffix : str
        End of the new file's name (some writers look at it).

    Returns
    -------
    pathlib.Path
    """
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=target.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    return Path(tmp)


def atomic_write(path: str | os.PathLike[str], data: bytes | str, encoding: str = "utf-8") -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename).

    Parameters
    ----------
    path : str or os.PathLike
        The file to write; its folder is created if missing.
    data : bytes or str
        The content; a str is encoded with ``encoding``.
    encoding : str, default "utf-8"
        Encoding of a str ``data``.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    raw = data.encode(encoding) if isinstance(data, str) else data
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(path)


def json_default(obj: object) -> object:
    """``json.dumps(default=...)`` for numpy scalars and arrays and paths.

    Parameters
    ----------
    obj : object
        An object ``json`` cannot serialise itself.

    Returns
    -------
    object
        A Python scalar for a numpy scalar, a nested list for an array, a str for a path.

    Raises
    ------
    TypeError
        For anything else, naming its type.
    """
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _finite(obj: object) -> object:
    """``obj`` with every non-finite float (NaN, +-inf; also numpy's) replaced by None, numpy values by Python's."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (str, int)):
        return obj
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    import numpy as np

    if isinstance(obj, (np.ndarray, np.generic)):
        return _finite(obj.tolist())
    return obj


def dumps_json(obj: object, default: Callable[[object], object] = json_default, **kwargs: object) -> str:
    """``json.dumps`` as strict JSON: NaN and infinities become null, numpy values and paths plain ones.

    Standard JSON has no NaN: Python's ``json.dumps`` writes one anyway, and jq or a browser then refuse the whole
    text. ``default`` converts what remains (``json_default``; ``str`` for a report with other objects in it);
    ``kwargs`` go to ``json.dumps`` (``indent``, ``sort_keys``).
    """
    return json.dumps(_finite(obj), default=lambda o: _finite(default(o)), allow_nan=False, **kwargs)
