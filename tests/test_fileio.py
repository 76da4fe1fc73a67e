import json
import math
from pathlib import Path

import numpy as np
import pytest

from exoctrl.fileio import atomic_path, atomic_write, dumps_json


def test_atomic_write_replaces_whole_file(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write(target, "old")
    atomic_write(target, "new contents")
    assert target.read_text() == "new contents"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_failed_write_leaves_old_file_and_no_temp(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("writer died")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_written_file_has_the_usual_mode(tmp_path):
    import os

    umask = os.umask(0o022)
    try:
        target = atomic_write(tmp_path / "a.txt", "x")
    finally:
        os.umask(umask)
    assert (target.stat().st_mode & 0o777) == 0o644


def _strict(text: str):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_dumps_json_is_strict_json_with_null_for_non_finite_values():
    report = {
        "nan": math.nan,
        "inf": -math.inf,
        "np": np.float32("nan"),
        "array": np.array([1.5, np.inf, np.nan]),
        "nested": [{"x": (2, np.int64(3), float("nan"))}],
        "path": Path("a/b.json"),
        "ok": 0.25,
        "flag": True,
        "none": None,
    }
    out = _strict(dumps_json(report))
    assert out == {
        "nan": None,
        "inf": None,
        "np": None,
        "array": [1.5, None, None],
        "nested": [{"x": [2, 3, None]}],
        "path": "a/b.json",
        "ok": 0.25,
        "flag": True,
        "none": None,
    }
    with pytest.raises(ValueError):  # what json.dumps alone writes
        _strict(json.dumps({"nan": math.nan}))


def test_dumps_json_default_converts_other_objects():
    class Thing:
        def __str__(self) -> str:
            return "thing"

    assert _strict(dumps_json({"t": Thing()}, default=str)) == {"t": "thing"}
    with pytest.raises(TypeError, match="Thing"):
        dumps_json({"t": Thing()})
