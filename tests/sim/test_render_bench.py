"""Offscreen rendering (skips cleanly without GL), the sim benchmark's JSON, the dynamics wrapper's input."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from exoctrl.sim.world import build_xml

from exoctrl.dynamics import Dynamics
from exoctrl.errors import InputError


def _cli(*args: str, env_gl: str = "egl") -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL=env_gl)
    return subprocess.run(
        [sys.executable, "-m", "exoctrl.cli", *args], capture_output=True, text=True, env=env, timeout=300
    )


def test_render_png_strip(tmp_path):
    out = tmp_path / "walk.png"
    res = _cli("render", "-o", str(out), "--frames", "3", "--duration", "0.3")
    assert res.returncode == 0, res.stderr
    if "skipped" in res.stderr:
        assert res.stderr.count("\n") == 1
        pytest.skip(res.stderr.strip())
    from PIL import Image

    img = np.asarray(Image.open(out))
    assert img.shape == (240, 3 * 320, 3)
    assert img.std() > 5  # not a blank frame


def test_render_without_gl_skips_with_one_line(tmp_path):
    res = _cli("render", "-o", str(tmp_path / "walk.png"), env_gl="no-such-backend")
    assert res.returncode == 0
    assert res.stderr.startswith("exoctrl render: skipped:") and res.stderr.count("\n") == 1
    assert not (tmp_path / "walk.png").exists()


def test_render_bad_format(tmp_path):
    res = _cli("render", "-o", str(tmp_path / "walk.mp4"))
    assert res.returncode == 2 and "mp4" in res.stderr and res.stderr.count("\n") == 1


def test_render_scene(tmp_path):
    from exoctrl.robots import ROOT

    out = tmp_path / "scene.png"
    res = _cli("render", "--scene", str(ROOT / "hipknee_exo" / "scene.xml"), "-o", str(out))
    assert res.returncode == 0, res.stderr
    if "skipped" in res.stderr:
        pytest.skip(res.stderr.strip())
    from PIL import Image

    img = np.asarray(Image.open(out))
    assert img.shape == (480, 640, 3)
    assert img.std() > 5


def test_render_scene_without_the_robot(tmp_path):
    empty = tmp_path / "empty.xml"
    empty.write_text('<mujoco><worldbody><geom type="plane" size="1 1 0.1"/></worldbody></mujoco>')
    res = _cli("render", "--scene", str(empty), "-o", str(tmp_path / "scene.png"))
    assert res.returncode == 2, res.stderr
    assert "empty.xml has no hipknee_exo robot" in res.stderr and res.stderr.count("\n") == 1
    assert not (tmp_path / "scene.png").exists()
    res = _cli("render", "--scene", str(tmp_path / "missing.xml"), "-o", str(tmp_path / "scene.png"))
    assert res.returncode == 2 and "missing.xml" in res.stderr and res.stderr.count("\n") == 1


def test_bench_sim_quick_json():
    res = _cli("bench", "sim", "--quick", "--json", "--duration", "4", "--processes", "1")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["realtime_factor"] > 0
    assert {"walking", "ankle_mass", "targets"} <= set(out)
    assert out["walking"][0]["subject"] == "S4"
    assert out["settings"]["policy"] == "template"


def test_bench_sim_walks_the_limit_cycle_patient_at_the_cue():
    res = _cli("bench", "sim", "--quick", "--json", "--duration", "8", "--processes", "1", "--policy", "limit-cycle")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["settings"]["policy"] == "limit-cycle"
    (walk,) = out["walking"]
    assert abs(walk["cadence_error_pct"]) <= 2.0  # the cue, over a short walk of a patient it only cues
    res = _cli("bench", "sim", "--quick", "--policy", "metronome")
    assert res.returncode == 2 and "--policy" in res.stderr


def test_dynamics_input_errors(tmp_path):
    dyn = Dynamics(build_xml("S1", part="exo"))
    with pytest.raises(InputError, match="4"):
        dyn.gravity(np.zeros(3))
    with pytest.raises(InputError, match="leg"):
        dyn.foot_position(np.zeros(4), "middle")
    with pytest.raises(FileNotFoundError):
        Dynamics(tmp_path / "missing.xml")
    with pytest.raises(InputError, match="part"):
        build_xml("S1", part="arm")
