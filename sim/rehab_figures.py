"""Figures of a rehab trial (matplotlib Agg, atomic PNG writes).

Joint angles per stride against the healthy band, hip-knee cyclograms with the reference field, APD per
stride, exo torques.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from exoctrl.sim.closed_loop import RunResult, healthy_template
from exoctrl.sim.metrics import heel_strikes, normalise_cycles
from exoctrl.sim.reference import default_normative_path, normative_curves

from exoctrl.fileio import atomic_path
from exoctrl.joints import JOINTS

COLOURS = {"unassisted": "#7f7f7f", "assisted": "#c0392b"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return path


def _cycles(run: RunResult, joint: int) -> np.ndarray:
    tr = run.trace
    hs = heel_strikes(tr.time, tr.contact[:, 0])
    return np.degrees(normalise_cycles(tr.time, tr.q[:, joint], hs))


def write_figures(
    runs: dict[str, RunResult], strides: dict[str, list[dict[str, Any]]], reference: Any, out_dir: Path
) -> list[Path]:
    """Write the four figures of the module docstring for the runs (by label) into ``out_dir``; return the paths."""
    plt = _plt()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    # 1. left hip and knee over the cycle, every stride, against the normative mean +- 2 SD (when present)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    pct = np.linspace(0, 100, 51)
    normative_file = default_normative_path()
    band = normative_curves(normative_file) if normative_file.is_file() else None
    for ax, joint, name in ((axes[0], 0, "hip"), (axes[1], 1, "knee")):
        if band is not None:
            mean, sd = band[name]
            ax.fill_between(pct, mean - 2 * sd, mean + 2 * sd, color="#9ecae1", alpha=0.5, label="normative +-2 SD")
        for label, run in runs.items():
            cyc = _cycles(run, joint)
            for i, c in enumerate(cyc):
                ax.plot(pct, c, color=COLOURS[label], lw=0.6, alpha=0.5, label=label if i == 0 else None)
        ax.set_xlabel("gait cycle (%)")
        ax.set_ylabel(f"left {name} flexion (deg)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(_save(plt, fig, out_dir / "joint_angles.png"))
    # 2. hip-knee cyclogram with the reference field pi_ref as arrows along the healthy path
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for label, run in runs.items():
        tr = run.trace
        ax.plot(np.degrees(tr.q[:, 0]), np.degrees(tr.q[:, 1]), color=COLOURS[label], lw=0.5, alpha=0.6, label=label)
    path = healthy_template(24)
    field = reference.predict(path, reference.phase_of(np.arange(len(path)) / len(path)))
    ax.quiver(
        np.degrees(path[:, 0]),
        np.degrees(path[:, 1]),
        field[:, 0],
        field[:, 1],
        color="#1f77b4",
        angles="xy",
        width=0.004,
        label="pi_ref",
    )
    ax.set_xlabel("left hip (deg)")
    ax.set_ylabel("left knee (deg)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(_save(plt, fig, out_dir / "cyclogram.png"))
    # 3. APD per stride (Eq. 9 with the calibrated N_k), log scale
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for label, rows in strides.items():
        ax.semilogy(
            [r["start"] for r in rows],
            [max(r["apd"], 1e-6) for r in rows],
            "o-",
            ms=3,
            color=COLOURS[label],
            label=label,
        )
    ax.set_xlabel("stride start (s)")
    ax.set_ylabel("APD (Eq. 9)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(_save(plt, fig, out_dir / "apd_per_stride.png"))
    # 4. exo torques of the assisted (or only) walk
    run = runs.get("assisted", runs["unassisted"])
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for j, name in enumerate(JOINTS):
        ax.plot(run.trace.time, run.trace.torque[:, j], lw=0.6, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("drive torque (N m)")
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    paths.append(_save(plt, fig, out_dir / "torques.png"))
    return paths
