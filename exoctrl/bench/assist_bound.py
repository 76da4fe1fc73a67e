"""``exoctrl bench assist-bound``: the best gps_own a nullspace-only controller reaches, and why not more.

Issue 11's target is gps_own down >= 50 % for S6 with the ankle mass and with the stiff knee (30 s,
default severity, seed 9, nullspace controller against none). This measures what the nullspace controller
can reach at all, four ways:

1. **Gain grid with the shipped reference.** Every point of ``gain`` x ``deadband_scale`` (plus a few
   ``EXTRA_POINTS`` on other ``AssistConfig`` fields: larger gain, rate limit, boundary fade) runs each
   patient on the selection seeds (1, 2) and the report seed (9). The trial is ``exoctrl simulate``'s
   (``sim.rehab.run_rehab``, built from the same parts: one unassisted walk per patient and seed, the
   kinematic calibration from it, one assisted walk per point, ``sim.outcomes`` summaries against the same
   subject's healthy walk, ``sim.healthy``). The selection rule is ``sim.tune.select`` on the selection
   seeds (no limit hit, no QP failure, no more swing touch-downs than unassisted, worst cadence / step-length
   change <= 2 %, then the largest mean gps_own reduction over both patients, ties within 0.5 points to the
   lower torque RMS), after dropping points whose torque saturation exceeds 1 %; the chosen point is
   reported on seed 9, which it was not chosen on. The **bound** is the grid's best gps_own reduction on
   seed 9 per patient, ignoring every safety rule.
2. **Oracle reference.** The same controller with the patient's own healthy pi as its reference
   (``sim.oracle.HealthyPolicyOracle``: the simulated subject's true policy at its own phase, the deadband
   band the shipped reference's in rad/s), on the gains of ``ORACLE_GRID``: what a perfect reference would
   add, with the same selection and bound.
3. **Nullspace share of the pathological deviation.** The unassisted pathological walk and the subject's
   healthy walk, each as its mean cycle per leg from that leg's heel strikes (the curves gps_own compares),
   differ by dx (angles) and by dv = f d(dx)/dphi (velocities, f the stride frequency). At each cycle point
   the controller's own constraint model (the calibrated ``LegChainConstraints``) gives the unit task row a
   of that phase at the pathological state; ``(a . d) a`` is the task-space part, ``d - (a . d) a`` the
   nullspace part, and the squared parts add up to ``|d|^2``. A nullspace-only controller leaves the task
   part to the patient by design. Since gps_own^2 is the mean of dx^2 over the cycle points and the four
   joints, ``gps_own_task_part`` (the gps_own of the task part alone) is what would remain if the whole
   nullspace part of the angle deviation were removed.
4. **Stronger drives.** The shipped reference at ``UNLIMITED_POINTS`` with every joint's torque limit
   ``TORQUE_SCALE`` times the real one (``torque_limits_scaled``, a counterfactual device), seed 9 only: if
   gps_own still stops short when no tick saturates, the torque limit is not what stops it.

JSON keys: ``settings`` (patients, duration, seeds, grids, rules), ``unassisted`` (pathology -> seed ->
gps_own, swing_touchdowns, cadence, step_length), ``grid`` and ``oracle`` (lists, one row per point:
``point`` (the AssistConfig values), ``selection`` (the selection seeds' cohort summary, keys of
``sim.tune``'s), ``report`` (pathology -> the seed-9 run: ``gps_own``, ``gps_own_unassisted``,
``gps_own_reduction`` %, ``torque_saturation``, ``limit_hits``, ``qp_failures``, ``swing_touchdowns``,
``touchdown_increase``, ``cadence_change`` %, ``step_length_change`` %, ``interference``, ``torque_rms``,
``apd_reduction`` % (against the shipped reference), or ``error`` for a walk that broke down),
``admissible`` (bool)), ``selected`` ({grid, oracle} -> the chosen row or None), ``bound`` ({grid, oracle}
-> pathology -> {point, gps_own_reduction, ...the seed-9 run}), ``nullspace_share`` (pathology -> {velocity,
angle} -> {left, right, both, by_phase_left: per phase k {fraction, nullspace}} nullspace shares of the
squared deviation, ``gps_own_unassisted``, ``gps_own_task_part``, ``max_reduction_nullspace_only`` %),
``torque_unlimited`` (``torque_scale``, and pathology -> one seed-9 run per point: ``point`` and the run's
keys as in ``report``), ``seconds``.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import math
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

HELP = "Best gps_own a nullspace-only controller reaches (gain grid, oracle reference, nullspace share)"
SUBJECT = "S6"
PATHOLOGIES = ("ankle-mass", "stiff-knee")
SELECTION_SEEDS = (1, 2)
REPORT_SEED = 9
DURATION = 30.0  # s per walk
GRID = {"gain": (0.5, 1.0, 2.0, 3.0, 5.0), "deadband_scale": (0.0, 0.5, 1.0, 2.0)}
EXTRA_POINTS = (
    {"gain": 8.0, "deadband_scale": 0.0},  # does the bound still rise beyond gain 5?
    {"gain": 5.0, "deadband_scale": 0.0, "rate_limit": 1000.0},  # the rate limit as the bottleneck
    {"gain": 3.0, "deadband_scale": 0.5, "boundary_fade": 0.05},  # the fade that removes QP failures
    {"gain": 5.0, "deadband_scale": 0.5, "boundary_fade": 0.05},
)
ORACLE_GRID = {"gain": (0.5, 1.0, 2.0, 3.0, 5.0), "deadband_scale": (0.0, 1.0)}
ORACLE_EXTRA_POINTS = ({"gain": 8.0, "deadband_scale": 0.0},)
TORQUE_SCALE = 4.0  # the counterfactual device: every joint's torque limit this many times the real one
UNLIMITED_POINTS = tuple(
    {"gain": g, "deadband_scale": d} for g, d in ((1.0, 1.0), (3.0, 0.0), (5.0, 0.0), (10.0, 0.0), (20.0, 0.0))
)
QUICK = {
    "duration": 8.0,
    "selection_seeds": (1,),
    "grid": {"gain": (1.0, 3.0), "deadband_scale": (0.0, 1.0)},
    "oracle_grid": {"gain": (1.0, 3.0), "deadband_scale": (0.0,)},
    "unlimited": ({"gain": 3.0, "deadband_scale": 0.0},),
}
MAX_SATURATION = 0.01  # fraction of ticks at the torque limit
MAX_INTERFERENCE = 2.0  # %, worst |cadence| or |step length| change
TIE = 0.5  # percentage points of gps_own reduction


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark's options: ``--quick``, the reference, processes."""
    parser.add_argument(
        "--quick", action="store_true", help="8 s walks, one selection seed, a 2 x 2 grid (a test of the bench)"
    )
    parser.add_argument("--reference", default="default", help="the controller's reference policy file")
    parser.add_argument("--processes", type=int, default=2, help="worker processes (at most 2)")


def grid_points(grid: dict[str, tuple[float, ...]], extra: tuple[dict[str, float], ...] = ()) -> list[dict]:
    """Return every point of ``grid`` (field -> values, their product), then the ``extra`` points."""
    names = list(grid)
    return [dict(zip(names, values)) for values in itertools.product(*grid.values())] + [dict(p) for p in extra]


def nullspace_shares(
    curves: np.ndarray, own: np.ndarray, constraints: Any, cadence: float, boundaries: tuple[float, ...]
) -> dict[str, Any]:
    """Split the deviation of mean curves from the healthy ones into task-space and nullspace parts.

    Parameters
    ----------
    curves, own : ndarray, shape (P, 4)
        Mean cycle curves (rad; hip_l, knee_l, hip_r, knee_r, each leg from its own heel strike) of the
        pathological walk and of the healthy walk, on the cycle grid of ``exoctrl.gait.indices``.
    constraints : ConstraintModel
        The controller's constraint model (``rows(k_left, k_right, q, out)``), evaluated at ``curves``.
    cadence : float
        Steps/min; the velocity deviation is ``cadence / 120 x d(curves - own)/dphi``.
    boundaries : tuple of float
        Phase boundaries: the phase k of each cycle point (each leg's own cycle fraction).

    Returns
    -------
    dict
        ``velocity`` and ``angle``: ``left``, ``right``, ``both`` (nullspace share of the squared deviation,
        0..1; the task share is 1 minus it; NaN for no deviation) and ``by_phase_left`` (per phase k:
        ``fraction`` of the left leg's squared deviation in that phase and its ``nullspace`` share);
        ``gps_own_unassisted`` (deg, the GPS of ``curves`` against ``own``), ``gps_own_task_part`` (deg, of
        the task-space part alone) and ``max_reduction_nullspace_only`` (%: gps_own's reduction were the
        whole nullspace part of the angle deviation removed).
    """
    from exoctrl.control.phase import phase_index
    from exoctrl.gait.indices import cycle_grid

    grid = cycle_grid(curves.shape[0])
    k = np.array([phase_index(float(p) % 1.0, boundaries) for p in grid])
    row = [0.0] * 4
    rows = np.empty((grid.size, 2, 2))
    for i in range(grid.size):
        constraints.rows(int(k[i]), int(k[i]), curves[i], row)
        rows[i] = np.reshape(row, (2, 2))
    deviation = {"angle": curves - own}
    deviation["velocity"] = cadence / 120.0 * np.gradient(deviation["angle"], grid, axis=0)
    out: dict[str, Any] = {}
    task_angle_sq = 0.0
    for name, d in deviation.items():
        d = d.reshape(-1, 2, 2)  # (point, leg, (hip, knee))
        task = np.einsum("nlj,nlj->nl", rows, d)[..., None] * rows
        total_sq = (d**2).sum(axis=2)
        null_sq = ((d - task) ** 2).sum(axis=2)
        share = lambda num, den: float(num.sum() / den.sum()) if den.sum() > 0 else math.nan  # noqa: E731
        out[name] = {
            "left": share(null_sq[:, 0], total_sq[:, 0]),
            "right": share(null_sq[:, 1], total_sq[:, 1]),
            "both": share(null_sq, total_sq),
            "by_phase_left": [
                {
                    "fraction": share(total_sq[k == phase, 0], total_sq[:, 0]),
                    "nullspace": share(null_sq[k == phase, 0], total_sq[k == phase, 0]),
                }
                for phase in range(len(boundaries))
            ],
        }
        if name == "angle":
            task_angle_sq = float((task**2).sum())
    points = curves.size  # gps^2 is the mean over the cycle points and the four joints
    gps_all = math.degrees(math.sqrt(float((deviation["angle"] ** 2).sum()) / points))
    gps_task = math.degrees(math.sqrt(task_angle_sq / points))
    return {
        **out,
        "gps_own_unassisted": gps_all,
        "gps_own_task_part": gps_task,
        "max_reduction_nullspace_only": 100.0 * (1.0 - gps_task / gps_all) if gps_all > 0 else math.nan,
    }


def _run_metrics(assisted: dict[str, Any], unassisted: dict[str, Any]) -> dict[str, Any]:
    """One assisted run's measures against its unassisted walk (``sim.tune.run_metrics``, as a tune run's)."""
    from exoctrl.sim.outcomes import changes
    from exoctrl.sim.tune import run_metrics

    return run_metrics(assisted, unassisted, changes(assisted, unassisted))


@contextlib.contextmanager
def torque_limits_scaled(factor: float):
    """Scale every joint's torque limit in ``exoctrl.joints.DEFAULT_LIMITS`` by ``factor`` inside the block.

    A counterfactual device for this measurement only: the MJCF drives, the CAN configuration, the controller
    and the outcomes all read the limits when they are built, so a closed loop built and summarised inside
    the block has the stronger drives. The limits are restored on exit, whatever happens.
    """
    from dataclasses import replace

    from exoctrl.joints import DEFAULT_LIMITS

    saved = dict(DEFAULT_LIMITS)
    try:
        for joint, lim in saved.items():
            DEFAULT_LIMITS[joint] = replace(lim, torque_max=lim.torque_max * factor)
        yield
    finally:
        DEFAULT_LIMITS.update(saved)


def _patient_walks(job: dict[str, Any]) -> dict[str, Any]:
    """Run one patient and seed: the unassisted walk, its calibration, then every point of both references.

    The steps of ``sim.rehab.run_rehab`` with one unassisted walk shared by all points. A walk that breaks
    down (``FaultError``: the simulation went unstable) is recorded as ``{"error": ...}``.
    """
    from dataclasses import replace

    from exoctrl.errors import FaultError
    from exoctrl.sim.closed_loop import ClosedLoop, calibrate_constraints
    from exoctrl.sim.healthy import healthy_mean_curves
    from exoctrl.sim.oracle import HealthyPolicyOracle
    from exoctrl.sim.outcomes import left_leg_rows, mean_curves, stride_table, summarise
    from exoctrl.sim.rehab import SETTLE, load_reference
    from exoctrl.sim.scenario import scenario_from_dict

    reference = load_reference(job["reference"])
    boundaries = tuple(reference.phase_boundaries)
    scenario = scenario_from_dict(
        {
            "duration": job["duration"],
            "seed": job["seed"],
            "patient": {"subject": job["subject"], "pathology": job["pathology"]},
            "controller": {"kind": "nullspace"},
            # the bound of the reference as learnt, its band included (README: the figures; the oracle's band is
            # the same): the default band from the sound leg is reported by `exoctrl simulate`
            "reference": {"band": "learnt"},
        }
    )
    baseline = ClosedLoop(scenario, reference=reference, controller="none").run()
    rows = calibrate_constraints(
        baseline.trace,
        boundaries,
        subject=scenario.subject,
        settle=SETTLE,
        segment_length_error=scenario.segment_length_error,
    )
    own = healthy_mean_curves(scenario)

    def summary(result) -> dict[str, Any]:
        return summarise(result, stride_table(result, reference, left_leg_rows(rows), own), settle=SETTLE, own=own)

    unassisted = summary(baseline)
    runs: dict[str, list[dict[str, Any]]] = {}
    for kind in ("grid", "oracle"):
        runs[kind] = []
        for point in job[kind]:
            assisted = replace(scenario, gains=dict(point))
            oracle = HealthyPolicyOracle(scenario.cadence, band_from=reference) if kind == "oracle" else None
            try:
                loop = ClosedLoop(assisted, reference=oracle or reference, constraints=rows)
                if oracle is not None:
                    oracle.attach(loop.patient)
                runs[kind].append(_run_metrics(summary(loop.run()), unassisted))
            except FaultError as exc:
                runs[kind].append({"error": str(exc)[:200]})
    runs["unlimited"] = []  # the report seed only: a bound, not a selection
    for point in job["unlimited"] if job["seed"] == REPORT_SEED else ():
        with torque_limits_scaled(TORQUE_SCALE):
            try:
                loop = ClosedLoop(replace(scenario, gains=dict(point)), reference=reference, constraints=rows)
                runs["unlimited"].append({"point": point, **_run_metrics(summary(loop.run()), unassisted)})
            except FaultError as exc:
                runs["unlimited"].append({"point": point, "error": str(exc)[:200]})
    shares = nullspace_shares(mean_curves(baseline.trace, SETTLE), own, rows, scenario.cadence, boundaries)
    return {
        "pathology": job["pathology"],
        "seed": job["seed"],
        "unassisted": {k: unassisted[k] for k in ("gps_own", "swing_touchdowns", "cadence", "step_length")},
        "runs": runs,
        "nullspace_share": shares,
    }


def _rows(points: list[dict], walks: list[dict], kind: str, selection_seeds: tuple[int, ...]) -> list[dict]:
    """One row per point: its selection-seed cohort summary, its seed-9 runs, and whether it is admissible."""
    from exoctrl.sim.tune import _cohort

    out = []
    for i, point in enumerate(points):
        selection = [w["runs"][kind][i] for w in walks if w["seed"] in selection_seeds]
        report = {w["pathology"]: w["runs"][kind][i] for w in walks if w["seed"] == REPORT_SEED}
        broke = any("error" in m for m in selection)
        summary = None if broke else _cohort(selection)
        admissible = summary is not None and summary["torque_saturation"] <= MAX_SATURATION
        out.append({"point": point, "selection": summary, "report": report, "admissible": admissible})
    return out


def _select(rows: list[dict]) -> dict | None:
    """Return the row ``sim.tune.select`` picks among the admissible rows (saturation <= 1 %), or None."""
    from exoctrl.sim.tune import select

    candidates = [r for r in rows if r["admissible"]]
    chosen = select(candidates, MAX_INTERFERENCE, TIE)
    return None if chosen is None else candidates[chosen]


def _bound(rows: list[dict]) -> dict[str, Any]:
    """Per pathology, the point with the largest seed-9 gps_own reduction, ignoring every safety rule."""
    out = {}
    for pathology in PATHOLOGIES:
        ran = [(r["point"], r["report"][pathology]) for r in rows if "error" not in r["report"].get(pathology, {})]
        if ran:
            point, metrics = max(ran, key=lambda pm: pm[1]["gps_own_reduction"])
            out[pathology] = {"point": point, **metrics}
    return out


def run(args: argparse.Namespace) -> dict:
    """Run the grid, the oracle grid and the nullspace shares (module docstring: the JSON keys)."""
    quick = QUICK if args.quick else {}
    duration = quick.get("duration", DURATION)
    selection_seeds = quick.get("selection_seeds", SELECTION_SEEDS)
    grid = grid_points(quick["grid"]) if quick else grid_points(GRID, EXTRA_POINTS)
    oracle = grid_points(quick["oracle_grid"]) if quick else grid_points(ORACLE_GRID, ORACLE_EXTRA_POINTS)
    jobs = [
        {
            "subject": SUBJECT,
            "pathology": pathology,
            "seed": seed,
            "duration": duration,
            "reference": args.reference,
            "grid": grid,
            "oracle": oracle,
            "unlimited": list(quick.get("unlimited", UNLIMITED_POINTS)),
        }
        for seed in (*selection_seeds, REPORT_SEED)
        for pathology in PATHOLOGIES
    ]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=min(2, max(1, args.processes))) as pool:
        walks = list(pool.map(_patient_walks, jobs))
    rows = {kind: _rows(points, walks, kind, selection_seeds) for kind, points in (("grid", grid), ("oracle", oracle))}
    return {
        "settings": {
            "subject": SUBJECT,
            "pathologies": list(PATHOLOGIES),
            "duration": duration,
            "selection_seeds": list(selection_seeds),
            "report_seed": REPORT_SEED,
            "reference": str(args.reference),
            "rules": f"on seeds {list(selection_seeds)}, both pathologies: torque_saturation <= {MAX_SATURATION:g}, "
            f"no limit hit, no QP failure, no more swing touch-downs than unassisted, worst |cadence| and "
            f"|step length| change <= {MAX_INTERFERENCE:g} %; then the largest mean gps_own reduction (ties within "
            f"{TIE:g} points: lower torque RMS); reported on seed {REPORT_SEED}",
        },
        "unassisted": {p: {str(w["seed"]): w["unassisted"] for w in walks if w["pathology"] == p} for p in PATHOLOGIES},
        **rows,
        "selected": {kind: _select(r) for kind, r in rows.items()},
        "bound": {kind: _bound(r) for kind, r in rows.items()},
        "nullspace_share": {w["pathology"]: w["nullspace_share"] for w in walks if w["seed"] == REPORT_SEED},
        "torque_unlimited": {
            "torque_scale": TORQUE_SCALE,
            **{w["pathology"]: w["runs"]["unlimited"] for w in walks if w["seed"] == REPORT_SEED},
        },
        "seconds": round(time.perf_counter() - t0, 1),
    }


def _point_label(point: dict[str, float]) -> str:
    return " ".join(f"{k}={v:g}" for k, v in point.items())


def _run_cells(m: dict[str, Any]) -> str:
    if "error" in m:
        return f"{'broke down':>38}"
    return (
        f"{m['gps_own_reduction']:>6.1f} {100 * m['torque_saturation']:>5.1f} {m['limit_hits']:>6d} "
        f"{m['qp_failures']:>4d} {m['touchdown_increase']:>+4d} {m['cadence_change']:>+5.1f} "
        f"{m['step_length_change']:>+5.1f}"
    )


def format_table(r: dict) -> str:
    """Format :func:`run`'s result as tables of text."""
    seed = r["settings"]["report_seed"]
    head = f"{'gps -%':>6} {'sat%':>5} {'hits':>6} {'qpf':>4} {'+td':>4} {'cad%':>5} {'step%':>5}"
    lines = [
        f"S6, {r['settings']['duration']:g} s walks; seed {seed} figures; gps -% = gps_own reduction against "
        "controller none; sat% = ticks at the torque limit; +td = swing touch-downs beyond unassisted",
        "unassisted gps_own (deg) by seed: "
        + "; ".join(
            f"{p} " + ", ".join(f"{s}: {u['gps_own']:.2f}" for s, u in by_seed.items())
            for p, by_seed in r["unassisted"].items()
        ),
    ]
    for kind, title in (("grid", "shipped reference"), ("oracle", "oracle reference (the patient's healthy pi)")):
        lines += ["", f"{title}:", f"{'point':<48} " + " | ".join(f"{p:^38}" for p in PATHOLOGIES)]
        lines.append(f"{'':<48} " + " | ".join(head for _ in PATHOLOGIES))
        for row in r[kind]:
            mark = "" if row["admissible"] else " x"
            lines.append(
                f"{_point_label(row['point']) + mark:<48} "
                + " | ".join(_run_cells(row["report"][p]) for p in PATHOLOGIES)
            )
        chosen = r["selected"][kind]
        if chosen is None:
            lines.append("selected: none admissible on the selection seeds")
        else:
            lines.append(
                f"selected on seeds {r['settings']['selection_seeds']} ({_point_label(chosen['point'])}): seed {seed} "
                + ", ".join(f"{p} {chosen['report'][p].get('gps_own_reduction', math.nan):.1f} %" for p in PATHOLOGIES)
            )
        lines.append(
            "bound (best of the grid, no safety rule): "
            + ", ".join(
                f"{p} {b['gps_own_reduction']:.1f} % at {_point_label(b['point'])} "
                f"(sat {100 * b['torque_saturation']:.1f} %, {b['limit_hits']} hits, "
                f"{b['qp_failures']} QP failures, {b['touchdown_increase']:+d} touch-downs)"
                for p, b in r["bound"][kind].items()
            )
        )
    lines += ["", "nullspace share of the unassisted deviation from the healthy walk (controller's own N_k):"]
    for p, s in r["nullspace_share"].items():
        lines.append(
            f"  {p}: velocity {s['velocity']['both']:.2f} (left {s['velocity']['left']:.2f}), angle "
            f"{s['angle']['both']:.2f} (left {s['angle']['left']:.2f}); gps_own {s['gps_own_unassisted']:.2f} deg, "
            f"task part alone {s['gps_own_task_part']:.2f} deg: at most -{s['max_reduction_nullspace_only']:.0f} % "
            "by removing the nullspace part of the angle deviation"
        )
        lines.append(
            "    left leg by phase k (share of the deviation / its nullspace share), velocity: "
            + ", ".join(f"{q['fraction']:.2f}/{q['nullspace']:.2f}" for q in s["velocity"]["by_phase_left"])
            + "; angle: "
            + ", ".join(f"{q['fraction']:.2f}/{q['nullspace']:.2f}" for q in s["angle"]["by_phase_left"])
        )
    unlimited = r["torque_unlimited"]
    lines += [
        "",
        f"torque limits x {unlimited['torque_scale']:g} (a counterfactual device), shipped reference, seed {seed}: "
        "gps_own -% / APD -% / sat% / hits / QP failures",
    ]
    for p in PATHOLOGIES:
        lines.append(
            f"  {p}: "
            + "; ".join(
                f"{_point_label(m['point'])}: "
                + (
                    "broke down"
                    if "error" in m
                    else f"{m['gps_own_reduction']:.1f} / {m['apd_reduction']:.1f} / "
                    f"{100 * m['torque_saturation']:.1f} / {m['limit_hits']} / {m['qp_failures']}"
                )
                for m in unlimited.get(p, [])
            )
        )
    lines.append(f"({r['seconds']:.0f} s)")
    return "\n".join(lines)
