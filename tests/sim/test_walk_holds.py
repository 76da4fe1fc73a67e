"""``sim.evaluate.walk_holds`` on hand-built contact sequences, and ``exoctrl bench walks`` end to end."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from exoctrl.sim.evaluate import Walk, walk_holds
from exoctrl.sim.metrics import heel_strikes


def _walk(
    cadence: float, left_on: list[tuple[float, float]], right_on: list[tuple[float, float]], t_end: float
) -> Walk:
    """A walk whose feet are on the belt during the given (start, end) intervals (s), sampled at 1 kHz."""
    time = np.arange(0.0, t_end, 1e-3)
    contact = np.zeros((time.size, 2), bool)
    for col, spans in ((0, left_on), (1, right_on)):
        for a, b in spans:
            contact[(time >= a) & (time < b), col] = True
    n = time.size
    zeros = np.zeros(n)
    return Walk(
        "S6",
        "none",
        cadence,
        time,
        np.zeros((n, 4)),
        contact,
        zeros,
        zeros,
        zeros.astype(bool),
        heel_strikes(time, contact[:, 0]),
    )


def _gait(stride: float, n: int, right_extra: float | None = None, skip_right: int | None = None) -> Walk:
    # stance 60 % of the stride, the right leg half a stride later: one right heel strike per left stride
    left = [(k * stride, k * stride + 0.6 * stride) for k in range(n)]
    right = [((k + 0.5) * stride, (k + 0.5) * stride + 0.6 * stride) for k in range(n) if k != skip_right]
    if right_extra is not None:  # a touch-down in the right leg's swing, long after it left the belt
        right.append((right_extra, right_extra + 0.02))
        right.sort()
    return _walk(120.0 / stride, left, right, n * stride + 0.5)


def test_a_regular_gait_holds_at_its_cadence():
    w = _gait(1.2, 12)  # 100 steps/min
    assert walk_holds(w)
    w.cadence = 100.0 * 1.03  # cued 3 % faster than it walks
    assert not walk_holds(w)
    w.cadence = 100.0 * 1.015
    assert walk_holds(w)


def test_an_extra_or_a_missing_right_heel_strike_breaks_the_walk():
    stride = 2.0  # a 0.8 s swing: room for a touch-down in it that counts as a heel strike (>= 0.25 s off before)
    assert walk_holds(_gait(stride, 12))
    # the right foot leaves the belt at 1.1 strides after a left heel strike, down again 0.3 s later for 20 ms
    assert not walk_holds(_gait(stride, 12, right_extra=(5 + 1.1) * stride + 0.3))
    assert not walk_holds(_gait(stride, 12, skip_right=6))


def test_a_walk_with_too_few_strides_does_not_hold():
    assert not walk_holds(_gait(1.2, 2))
    assert not walk_holds(_walk(100.0, [], [], 10.0))


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "exoctrl.cli", *args], capture_output=True, text=True, timeout=300)


def test_bench_walks_quick_json():
    res = _cli("bench", "walks", "--quick", "--json", "--duration", "6", "--processes", "1")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))
    assert out["total"] == 2 and out["settings"]["policy"] == "template"
    assert {w["condition"] for w in out["walks"]} == {"none", "ankle-mass"}
    assert out["holds"] == sum(w["holds"] for w in out["walks"]) == 2  # the template patient walks both
    assert out["failing"] == []


@pytest.mark.parametrize(
    "args, key",
    [(["--conditions", "limp"], "--conditions"), (["--cadences", "200"], "--cadences"), (["--style", "3"], "--style")],
)
def test_bench_walks_bad_input_is_one_line(args, key):
    res = _cli("bench", "walks", "--quick", *args)
    assert res.returncode == 2
    assert key in res.stderr and len(res.stderr.strip().splitlines()) == 1
