"""Figures of ``exoctrl report`` (matplotlib, Agg backend, atomic PNG writes).

- ``cyclogram_<subject>.png``: hip-knee cyclogram (deg) of each group of a subject, coloured by phase, with the
  reference field projected into the subject's estimated nullspace, N_k pi_ref(x), as arrows along the path;
- ``apd_bars.png``: the paper's Fig. 8: per condition label (normal / abnormal / ...), the two baselines and
  APD, mean +- std over groups computed on log10 values (so the bars stay positive on the log axis);
- ``apd_speed.png``: the paper's Fig. 9: the same bars split into slow / average / fast thirds of the
  groups' speed (or cadence when no speed is recorded);
- ``map_<subject>.png``: the Movement Analysis Profile (Baker et al. 2009): per group, the GVS of hip and
  knee per side and the GPS as bars (deg), against the reference's healthy GPS threshold;
- ``curves_<subject>.png``: each group's mean hip and knee curves per side on the normative mean +- 1 SD
  band (the speed-matched normative curves the GVS were computed against).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from exoctrl.fileio import atomic_path
from exoctrl.gait.assessment import GroupResult
from exoctrl.gait.dataset import GaitArrays

METHODS = (("linear", "linear regression"), ("rbf", "RBF network"), ("apd", "APD (nullspace)"))
COLOURS = {"linear": "#e6b800", "rbf": "#3a9a3a", "apd": "#c0392b"}
PHASE_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b")


def _figure(*args, **kwargs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.subplots(*args, **kwargs)


def _save(plt, fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "subject"


def value(result: GroupResult, method: str) -> float:
    """Return a group's difference by one method.

    Parameters
    ----------
    result : GroupResult
    method : {"linear", "rbf", "apd"}
        A baseline or the APD.

    Returns
    -------
    float
    """
    return result.apd if method == "apd" else result.baselines[method]


def log_mean_std(values: Sequence[float]) -> tuple[float, float, float]:
    """Geometric mean and its one-std band.

    Parameters
    ----------
    values : sequence of float
        Positive values.

    Returns
    -------
    mean, low, high : float
        ``10 ** m``, ``10 ** (m - s)``, ``10 ** (m + s)`` with m and s the mean and std of the log10 values.
    """
    logs = np.log10(np.maximum(np.asarray(values, dtype=float), 1e-12))
    m, s = float(logs.mean()), float(logs.std())
    return 10**m, 10 ** (m - s), 10 ** (m + s)


def cyclograms(
    results: Sequence[GroupResult],
    arrays: GaitArrays,
    reference: object,
    out_dir: Path,
    arrows_per_phase: int = 12,
    columns: int = 3,
) -> list[Path]:
    """``cyclogram_<subject>.png`` per subject: each group's hip-knee cyclogram with N_k pi_ref(x) as arrows.

    Parameters
    ----------
    results : sequence of GroupResult
        From ``assess``.
    arrays : GaitArrays
        The assessed arrays (the results' masks index them).
    reference : ReferencePolicy
    out_dir : pathlib.Path
    arrows_per_phase : int, default 12
    columns : int, default 3
        Panels per row.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    written = []
    for subject in dict.fromkeys(r.subject for r in results):
        mine = [r for r in results if r.subject == subject]
        rows = (len(mine) + columns - 1) // columns
        cols = min(columns, len(mine))
        plt, (fig, axes) = _figure(rows, cols, figsize=(4.2 * cols, 3.8 * rows), squeeze=False)
        for ax in axes.flat[len(mine) :]:
            ax.set_visible(False)
        for ax, res in zip(axes.flat, mine, strict=False):
            X, phase, cycle = arrays.X[res.mask], arrays.phase[res.mask], arrays.cycle[res.mask]
            deg = np.rad2deg(X)
            for c in np.unique(cycle):
                sel = cycle == c
                ax.plot(deg[sel, 0], deg[sel, 1], "-", color="0.75", lw=0.6, zorder=1)
            for k in np.unique(phase):
                colour = PHASE_COLOURS[k % len(PHASE_COLOURS)]
                idx = np.flatnonzero(phase == k)
                ax.plot(deg[idx, 0], deg[idx, 1], ".", ms=1.5, color=colour, label=f"phase {k}", zorder=2)
                if res.details.projections[k] is None:  # type: ignore[attr-defined]
                    continue
                pick = idx[np.linspace(0, len(idx) - 1, min(arrows_per_phase, len(idx))).astype(int)]
                pi_ref = reference.predict(X[pick], np.full(len(pick), k))
                field = pi_ref @ np.asarray(res.details.projections[k]).T  # type: ignore
                ax.quiver(
                    deg[pick, 0],
                    deg[pick, 1],
                    field[:, 0],
                    field[:, 1],
                    color=colour,
                    angles="xy",
                    width=0.005,
                    zorder=3,
                )
            title = subject + (f" / {res.condition}" if res.condition else "")
            ax.set_title(f"{title}\nAPD {res.apd:.3g}", fontsize=9)
            ax.set_xlabel("hip flexion (deg)")
            ax.set_ylabel("knee flexion (deg)")
        axes[0][0].legend(fontsize=7, markerscale=5, loc="upper left")
        fig.suptitle(
            f"{subject}: hip-knee cyclogram, arrows N_k pi_ref(x) (N_k estimated for this subject, Eq. 8)", fontsize=10
        )
        fig.tight_layout()
        written.append(_save(plt, fig, out_dir / f"cyclogram_{_safe(subject)}.png"))
    return written


def _bars(ax, results: Sequence[GroupResult], title: str) -> None:
    labels = list(dict.fromkeys(r.state or "all" for r in results))
    width = 0.8 / len(METHODS)
    for m_index, (method, name) in enumerate(METHODS):
        for l_index, label in enumerate(labels):
            vals = [value(r, method) for r in results if (r.state or "all") == label]
            mean, lo, hi = log_mean_std(vals)
            x = l_index + (m_index - 1) * width
            ax.bar(x, mean, width, color=COLOURS[method], label=name if l_index == 0 else None)
            ax.errorbar(x, mean, yerr=[[mean - lo], [hi - mean]], color="black", capsize=3, lw=1)
    ax.set_yscale("log")
    ax.set_xticks(range(len(labels)), labels)
    ax.set_title(title, fontsize=9)
    ax.set_ylabel("average difference (log)")


def apd_bars(results: Sequence[GroupResult], out_dir: Path) -> Path:
    """``apd_bars.png`` in ``out_dir``: per condition label, the two baselines and the APD (the paper's Fig. 8)."""
    plt, (fig, ax) = _figure(figsize=(5.5, 4.0))
    _bars(ax, results, f"difference to the reference ({len(results)} groups)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(plt, fig, out_dir / "apd_bars.png")


def apd_speed(results: Sequence[GroupResult], out_dir: Path) -> Path | None:
    """``apd_speed.png`` in ``out_dir``: the bars of :func:`apd_bars` split into slow / average / fast thirds.

    The paper's Fig. 9; the thirds are of the groups' speed, or cadence when no speed is recorded. None when no
    group has either.
    """
    key = "speed" if all(r.speed is not None for r in results) else "cadence"
    if any(getattr(r, key) is None for r in results) or len(results) < 3:
        return None
    values = np.array([getattr(r, key) for r in results])
    edges = np.quantile(values, [1 / 3, 2 / 3])
    bins = np.searchsorted(edges, values, side="right")
    names = ("slow", "average", "fast")
    plt, (fig, axes) = _figure(1, 3, figsize=(12, 4.0), sharey=True)
    for b, ax in enumerate(axes):
        chosen = [r for r, i in zip(results, bins, strict=True) if i == b]
        if chosen:
            lo, hi = values[bins == b].min(), values[bins == b].max()
            _bars(ax, chosen, f"{names[b]}: {key} {lo:.3g}-{hi:.3g}")
        else:
            ax.set_title(f"{names[b]}: no group", fontsize=9)
    handles, labels = next((a.get_legend_handles_labels() for a in axes if a.get_legend_handles_labels()[0]), ([], []))
    axes[-1].legend(handles, labels, fontsize=8)
    fig.tight_layout()
    return _save(plt, fig, out_dir / "apd_speed.png")


def movement_analysis_profiles(
    results: Sequence[GroupResult], out_dir: Path, gps_threshold: float | None
) -> list[Path]:
    """``map_<subject>.png`` per subject in ``out_dir``: GVS per joint and side and GPS as bars (see the module doc).

    ``gps_threshold`` (deg), the reference's healthy GPS threshold, is drawn as a line when given. Returns the
    files written.
    """
    written = []
    names = ("hip_l", "hip_r", "knee_l", "knee_r")
    for subject in dict.fromkeys(r.subject for r in results):
        mine = [r for r in results if r.subject == subject and r.gps is not None]
        if not mine:
            continue
        plt, (fig, ax) = _figure(figsize=(1.2 + 1.4 * (len(names) + 1), 3.8))
        width = 0.8 / len(mine)
        for i, r in enumerate(mine):
            values = [r.gvs.get(n) or 0.0 for n in names] + [r.gps]
            x = np.arange(len(values)) + (i - (len(mine) - 1) / 2) * width
            ax.bar(
                x,
                values,
                width,
                label=str(r.condition or subject),
                color=PHASE_COLOURS[i % len(PHASE_COLOURS)],
                edgecolor="black",
                lw=0.4,
            )
        if gps_threshold is not None:
            ax.axhline(gps_threshold, color="0.3", ls="--", lw=1, label=f"healthy GPS limit {gps_threshold:.1f}")
        ax.set_xticks(range(len(names) + 1), [n.replace("_", " ") for n in names] + ["GPS"])
        ax.set_ylabel("GVS / GPS (deg)")
        ax.set_title(f"{subject}: Movement Analysis Profile", fontsize=10)
        ax.legend(fontsize=7)
        fig.tight_layout()
        written.append(_save(plt, fig, out_dir / f"map_{_safe(subject)}.png"))
    return written


def normative_curves(results: Sequence[GroupResult], out_dir: Path) -> list[Path]:
    """``curves_<subject>.png`` per subject in ``out_dir``: hip and knee per side on the normative band.

    Returns the files written.
    """
    written = []
    for subject in dict.fromkeys(r.subject for r in results):
        mine = [r for r in results if r.subject == subject and r.normative is not None and r.curves]
        if not mine:
            continue
        plt, (fig, axes) = _figure(len(mine), 2, figsize=(9.0, 2.8 * len(mine)), squeeze=False)
        for row, r in zip(axes, mine, strict=True):
            pct = np.linspace(0, 100, r.normative.mean.shape[0])
            for j, (ax, joint) in enumerate(zip(row, ("hip", "knee"), strict=True)):
                mean, sd = np.rad2deg(r.normative.mean[:, j]), np.rad2deg(r.normative.sd[:, j])
                ax.fill_between(pct, mean - sd, mean + sd, color="0.85", label="normative +- 1 SD")
                ax.plot(pct, mean, color="0.5", lw=1)
                for side, colour in (("l", "#c0392b"), ("r", "#1f77b4")):
                    if side in r.curves:
                        ax.plot(
                            pct,
                            np.rad2deg(r.curves[side][:, j]),
                            color=colour,
                            lw=1.4,
                            label=f"{'left' if side == 'l' else 'right'} (GVS "
                            f"{r.gvs.get(f'{joint}_{side}') or float('nan'):.1f})",
                        )
                label = subject + (f" / {r.condition}" if r.condition else "")
                ax.set_title(f"{label}: {joint} flexion", fontsize=9)
                ax.set_xlabel("% of the gait cycle")
                ax.set_ylabel("deg")
                ax.legend(fontsize=6)
        fig.tight_layout()
        written.append(_save(plt, fig, out_dir / f"curves_{_safe(subject)}.png"))
    return written
