"""Offscreen pictures of the walking patient: a PNG strip of frames or an animated GIF.

Needs an OpenGL backend for offscreen rendering: ``MUJOCO_GL=egl`` (Mesa's software EGL works without a
GPU) or ``osmesa``; it is read when MuJoCo is imported. ``RenderUnavailable`` says why it cannot render.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exoctrl.errors import ExoctrlError, InputError
from exoctrl.fileio import atomic_path

FORMATS = (".png", ".gif")


class RenderUnavailable(ExoctrlError):
    """This machine cannot render offscreen (no usable GL backend)."""


def render_walk(
    output: str | Path,
    subject: str = "S1",
    pathology: str | None = None,
    cadence: float = 106.0,
    duration: float = 2.0,
    frames: int = 8,
    fps: float = 20.0,
    width: int = 320,
    height: int = 240,
    settle: float = 2.0,
    seed: int = 0,
) -> Path:
    """Walk ``settle`` s, then render ``duration`` s: ``frames`` evenly spaced frames side by side (.png)
    or an animation at ``fps`` (.gif)."""
    output = Path(output)
    if output.suffix.lower() not in FORMATS:
        raise InputError(f"output {output}: use one of {', '.join(FORMATS)} (MP4 needs ffmpeg, not available)")
    if not 1 <= frames <= 64:
        raise InputError(f"frames {frames} outside 1-64")
    if not 0.1 <= duration <= 30 or not 1 <= fps <= 60:
        raise InputError(f"duration {duration} s (0.1-30) or fps {fps} (1-60) out of range")
    try:
        import mujoco  # reads MUJOCO_GL; an unknown value raises here
    except (RuntimeError, ImportError) as exc:
        raise RenderUnavailable(f"offscreen rendering unavailable: {exc}") from exc
    from exoctrl.sim.patient import PatientSim

    sim = PatientSim(subject, pathology, cadence=cadence, seed=seed)  # input checked before any GL work
    try:
        renderer = mujoco.Renderer(sim.model, height, width)
    except Exception as exc:  # the GL backends raise assorted errors
        raise RenderUnavailable(f"offscreen rendering unavailable (MUJOCO_GL=egl or osmesa needed): {exc}") from exc
    try:
        sim.run(settle)
        gif = output.suffix.lower() == ".gif"
        count = max(1, int(round(duration * fps))) if gif else frames
        every = max(1, int(round(duration / count / sim.dt)))
        images = []
        for _ in range(count):
            sim.run(every * sim.dt)
            renderer.update_scene(sim.data, camera="side")
            images.append(renderer.render().copy())
    finally:
        renderer.close()
    if float(np.mean(images[-1])) < 1.0:
        raise RenderUnavailable("offscreen renderer returned black frames")
    from PIL import Image

    with atomic_path(output) as tmp:
        if gif:
            pics = [Image.fromarray(im) for im in images]
            pics[0].save(tmp, format="GIF", save_all=True, append_images=pics[1:], duration=int(1000 / fps), loop=0)
        else:
            Image.fromarray(np.concatenate(images, axis=1)).save(tmp, format="PNG")
    return output
