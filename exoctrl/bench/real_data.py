"""``exoctrl bench real-data [--data DIR] [--json] [--quick]``: the gait pipeline and the method on real walking.

Measures (never asserts):
- ``files``: every file under DIR: read / failed and why, trials, cycles, legs, event source, knee convention;
- ``c3d_events``: events read from each C3D file against ``schreiber2019/events_from_c3d.csv``;
- ``heel_strike_detector``: kinematic detector (knee-extension minimum + 3% stride) against recorded events:
  Schreiber IK windows (force-plate/marker events; the set the 3% offset was calibrated on) and NONAN
  (contact-sensor events; held out);
- ``speed_check``: a reference learned from 12 Schreiber subjects (preferred C4 and fast C5 windows, both legs,
  partial cycles, J = 16), then APD and the baselines of the 6 held-out subjects at C4 vs C5 (the paper's claim:
  speed should not raise APD), of NONAN and the GCD normative curve (other labs), and of the held-out windows
  with a synthetic stiff knee (knee excursion x 0.55: a known perturbation, there is no abnormal recording
  here); repeated for 3 seeds (``seeds``) because the small groups make single fits noisy;
- ``sound_side``: per long recording with both legs (NONAN, three healthy adults), the sound-side assessment
  (``sim.reproduce``'s, on real walking): a reference learnt from the right leg's first half of the cycles, then APD
  and the same person's RBF template difference of the left leg's second half (``left``), of the right leg's
  second half (``right_held_out``: the reference's own leg, other cycles) and of the left leg's second half with
  each synthetic one-sided perturbation of ``exoctrl.gait.synthetic.PATHOLOGIES`` (``left_<kind>``); each with
  ``apd`` / ``rbf`` of the angles as recorded and ``apd_offsets_aligned`` / ``rbf_offsets_aligned`` with each leg's
  static offset from the reference's training mean curve removed (``assess(offsets="align")``: NONAN's IMU
  offsets are not zeroed); ``apd_per_phase`` / ``apd_per_phase_offsets_aligned``: the same APDs against the
  right leg's reference learnt with Step 2 per phase (``learn --policy per-phase``);
- ``paper_scale_seconds``: wall time of ``exoctrl learn`` + ``exoctrl assess`` (two processes) on a synthetic
  CSV of 7 subjects x 5 cadences x 20 cycles at 100 Hz.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

HELP = "Real gait recordings: readers, C3D events, heel-strike detector error, APD vs speed, paper-scale timing"


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark's options: data folder, ``--quick``, seed."""
    parser.add_argument(
        "--data",
        help="folder of the public recordings (default: $EXOCTRL_SHARED_DATA or ../shared/data beside the repository)",
    )
    parser.add_argument("--quick", action="store_true", help="smaller timing set, fewer held-out analyses")
    parser.add_argument("--seed", type=int, default=0)


def default_data_dir() -> Path:
    """Return the public recordings' folder: ``$EXOCTRL_SHARED_DATA``, else ``../shared/data`` beside the repo."""
    env = os.environ.get("EXOCTRL_SHARED_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[3] / "shared" / "data"


def _stats(values: np.ndarray) -> dict:
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return {"n": 0}
    a = np.abs(values)
    return {
        "n": int(values.size),
        "median_abs_pct": float(np.median(a)),
        "p90_abs_pct": float(np.percentile(a, 90)),
        "median_signed_pct": float(np.median(values)),
        "max_abs_pct": float(a.max()),
    }


def inventory(root: Path, events: Path | None) -> tuple[list[dict], list]:
    """Every file under ``root`` through the reader registry (IK windows with partial cycles)."""
    from exoctrl.errors import InputError
    from exoctrl.gait import PreprocessConfig, ReadOptions, prepare_trial, read_trials

    options = ReadOptions(events=events)
    config = PreprocessConfig(partial_cycles=True)
    rows, prepared = [], []
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = str(path.relative_to(root))
        if path.suffix.lower() == ".md":
            continue
        try:
            trials = read_trials(path, options)
            preps = [prepare_trial(t, config) for t in trials]
        except InputError as exc:
            rows.append({"file": rel, "status": "failed", "reason": str(exc).replace(str(path), rel)})
            continue
        if path.suffix.lower() != ".c3d":  # a C3D stands for its .mot, which is read on its own
            prepared.extend(preps)
        t0 = trials[0]
        rows.append(
            {
                "file": rel,
                "status": "read",
                "trials": len(trials),
                "cycles": int(sum(p.n_cycles for p in preps)),
                "legs": sorted({leg.side for p in preps for leg in p.legs}),
                "event_source": sorted({leg.event_source for p in preps for leg in p.legs}),
                "units": t0.units,
                "knee": t0.knee_convention,
            }
        )
    return rows, prepared


def c3d_check(root: Path) -> dict:
    """Compare the events read from each Schreiber C3D file with ``events_from_c3d.csv``.

    Returns the number of files and events and the largest difference, s (inf when the counts differ).
    """
    from exoctrl.gait import read_c3d_events, read_events_table

    table_path = root / "schreiber2019" / "events_from_c3d.csv"
    files = sorted((root / "schreiber2019").glob("*.c3d"))
    if not table_path.is_file() or not files:
        return {"n_files": 0}
    table = read_events_table(table_path)
    worst, n = 0.0, 0
    for path in files:
        ev = read_c3d_events(path)
        heel, off = table[f"{path.stem.split('_')[0]}_{path.name}"]
        for mine, ref in ((ev.heel_strikes, heel), (ev.foot_offs, off)):
            for side in ("left", "right"):
                a, b = mine.get(side, np.empty(0)), ref.get(side, np.empty(0))
                if a.shape != b.shape:
                    worst = float("inf")
                    continue
                n += a.size
                worst = max(worst, float(np.max(np.abs(a - b))) if a.size else 0.0)
    return {"n_files": len(files), "n_events": n, "max_abs_diff_s": worst}


def detector_check(prepared: list) -> dict:
    """Compare the kinematic heel-strike detector with the recorded events (errors in % of the stride).

    NONAN is held out (contact sensors); the Schreiber IK windows are the set the detector's offset was
    calibrated on.
    """
    from exoctrl.gait import detect_heel_strikes, heel_strike_errors

    nonan, schreiber, per_subject = [], [], {}
    for p in prepared:
        t = p.trial
        for side in t.sides:
            hs = t.heel_strikes.get(side, np.empty(0))
            if hs.size < 2 or t.periodic:
                continue
            x = t.leg(side)
            if "nonan" in t.source:
                errors = heel_strike_errors(detect_heel_strikes(t.time, x[:, 0], x[:, 1]), hs)
                nonan.append(errors)
                per_subject[f"{t.subject}/{side}"] = _stats(errors)
            elif "schreiber" in t.source:
                stride = float(hs[1] - hs[0])
                inside = hs[(hs > t.time[0]) & (hs < t.time[-1])]
                found = detect_heel_strikes(t.time, x[:, 0], x[:, 1], stride_time=stride)
                schreiber.append(heel_strike_errors(found, inside, stride=stride))
    cat = lambda parts: np.concatenate(parts) if parts else np.empty(0)  # noqa: E731
    return {
        "nonan_held_out": _stats(cat(nonan)),
        "nonan_per_leg": per_subject,
        "schreiber_calibration_set": _stats(cat(schreiber)),
        "target_median_abs_pct": 2.0,
    }


# A Schreiber IK window gives ~15-30 samples per phase and leg-trial: too few for the held-out choice of the basis
# size (it needs twice the smallest candidate, 32), so this check fixes J = 16, the paper's smallest.
N_BASIS_WINDOWS = 16


def speed_check(prepared: list, seed: int, quick: bool) -> dict:
    """Run the speed check: the first seed's analysis in full, and summaries for ``SEEDS`` seeds (one if quick).

    With ~30 samples per phase group the Step-1 fits are noisy, so one seed alone says little.
    """
    from exoctrl.gait import PreprocessConfig, prepare_trial
    from exoctrl.gait.synthetic import with_pathology

    schreiber = [p for p in prepared if "schreiber" in p.trial.source]
    subjects = sorted({p.trial.subject for p in schreiber})
    if len(subjects) < 4:
        return {"skipped": "fewer than 4 Schreiber subjects"}
    n_train = (2 * len(subjects)) // 3
    train_s, test_s = subjects[:n_train], subjects[n_train:]
    train = [p for p in schreiber if p.trial.subject in train_s]
    test = [p for p in schreiber if p.trial.subject in test_s]
    others = [p for p in prepared if "schreiber" not in p.trial.source]
    perturbed = (
        []
        if quick
        else [prepare_trial(with_pathology(p.trial, "stiff-knee"), PreprocessConfig(partial_cycles=True)) for p in test]
    )
    runs = [
        _speed_once(train, test, others, perturbed, train_s, test_s, seed + i, quick and i > 0)
        for i in range(1 if quick else SEEDS)
    ]
    out = runs[0]
    out["seeds"] = [
        {"seed": seed + i, "speed_summary": r["speed_summary"], "stiff_summary": r.get("stiff_summary")}
        for i, r in enumerate(runs)
    ]
    return out


SEEDS = 3


def _speed_once(
    train: list, test: list, others: list, perturbed: list, train_s: list, test_s: list, seed: int, skip_others: bool
) -> dict:
    from exoctrl.gait import build_arrays
    from exoctrl.gait.assessment import assess
    from exoctrl.gait.training import calibrate_threshold
    from exoctrl.learning import learn_reference

    arrays = build_arrays(train)
    start = time.perf_counter()
    reference = learn_reference(
        arrays.X,
        arrays.U,
        arrays.named_groups,
        random_state=seed,
        n_basis=N_BASIS_WINDOWS,
        metadata={"source": "bench real-data"},
        constraints="learned",
    )
    learn_s = time.perf_counter() - start
    calib = calibrate_threshold(reference)
    threshold = calib["apd_threshold"]
    reference.metadata.update(calib)  # the verdict: APD above this threshold (no clinical-index score here)

    def table(preps: list) -> list[dict]:
        if not preps:
            return []
        res = assess(
            build_arrays(preps),
            reference,
            group_by="condition",
            constraints="learned",
            n_basis=N_BASIS_WINDOWS,
            random_state=seed,
            on_error=not_assessed.append,
        )
        return [
            {
                "subject": r.subject,
                "condition": r.condition,
                "apd": r.apd,
                "linear": r.baselines["linear"],
                "rbf": r.baselines["rbf"],
                "abnormal": r.abnormal,
                "n_samples": r.n_samples,
            }
            for r in res
        ]

    not_assessed: list[str] = []

    held = table(test)
    summary = {}
    for method in ("apd", "linear", "rbf"):
        pairs = []
        for s in test_s:
            c4 = [r[method] for r in held if r["subject"] == s and r["condition"] == "C4"]
            c5 = [r[method] for r in held if r["subject"] == s and r["condition"] == "C5"]
            if c4 and c5:
                pairs.append((c4[0], c5[0]))
        ratio = np.array([b / a for a, b in pairs])
        summary[method] = {
            "median_C4": float(np.median([a for a, _ in pairs])),
            "median_C5": float(np.median([b for _, b in pairs])),
            "median_ratio_C5_over_C4": float(np.median(ratio)),
            "subjects_C5_higher": int(np.sum(ratio > 1)),
            "subjects": len(pairs),
        }
    out = {
        "n_basis": N_BASIS_WINDOWS,
        "train_subjects": train_s,
        "test_subjects": test_s,
        "train_samples": arrays.n_samples,
        "learn_seconds": round(learn_s, 2),
        "threshold": threshold,
        "training_apd_median": float(np.median(list(calib["training_apd"].values()))),
        "held_out": held,
        "speed_summary": summary,
        "other_sources": [] if skip_others else table(others),
        "not_assessed": not_assessed,
    }
    if perturbed:
        stiff = table(perturbed)
        out["stiff_knee"] = stiff
        out["stiff_summary"] = {
            m: {
                "median_normal": float(np.median([r[m] for r in held])),
                "median_stiff": float(np.median([r[m] for r in stiff])),
                "flagged_normal": int(sum(r["abnormal"] for r in held)) if m == "apd" else None,
                "flagged_stiff": int(sum(r["abnormal"] for r in stiff)) if m == "apd" else None,
                "groups": len(held),
            }
            for m in ("apd", "linear", "rbf")
        }
    return out


PAPER_VARIANTS = (
    ("default", []),
    ("samples_per_cycle_25", ["--samples-per-cycle", "25"]),
    ("n_basis_16_samples_per_cycle_25", ["--n-basis", "16", "--samples-per-cycle", "25"]),
)


SOUND_SIDE_MIN_CYCLES = 16  # per leg: 8 to learn from, 8 to score


def sound_side_check(prepared: list, seed: int) -> dict:
    """Score the left leg against the same person's right leg on real walking (module docstring, ``sound_side``)."""
    from exoctrl.gait import PreprocessConfig, prepare_trial
    from exoctrl.gait.assessment import assess
    from exoctrl.gait.dataset import build_arrays
    from exoctrl.gait.phases import DEFAULT_PHASES
    from exoctrl.gait.synthetic import PATHOLOGIES, with_pathology
    from exoctrl.gait.training import learn_from_arrays
    from exoctrl.learning.baselines import DirectPolicy

    config = PreprocessConfig(phase_boundaries=DEFAULT_PHASES)
    out = {}
    for p in prepared:
        cycles = {leg.side: np.unique(leg.cycle).size for leg in p.legs}
        if min(cycles.get("left", 0), cycles.get("right", 0)) < SOUND_SIDE_MIN_CYCLES:
            continue
        walks = {"": build_arrays([prepare_trial(p.trial, config)])}
        for kind in PATHOLOGIES:
            walks[f"_{kind}"] = build_arrays([prepare_trial(with_pathology(p.trial, kind, sides=("left",)), config)])

        def halves(arrays, side):
            leg = arrays.select(arrays.side == side)
            middle = np.median(np.unique(leg.cycle))
            return leg.select(leg.cycle <= middle), leg.select(leg.cycle > middle)

        learn_on, right_later = halves(walks[""], 1)
        own, own_per_phase = (
            learn_from_arrays(
                learn_on, constraints="kinematic", actions="phase", phases=DEFAULT_PHASES, random_state=seed, policy=pol
            )
            for pol in ("pooled", "per-phase")
        )
        template = DirectPolicy(model="rbf").fit(learn_on.X, learn_on.U)
        scored = {"right_held_out": right_later, **{f"left{k}": halves(w, 0)[1] for k, w in walks.items()}}
        row = {}
        for name, arrays in scored.items():
            row[name] = {}
            for offsets, suffix in (("keep", ""), ("align", "_offsets_aligned")):
                (found,) = assess(arrays, own, constraints="kinematic", random_state=seed, offsets=offsets)
                (per_phase,) = assess(
                    arrays, own_per_phase, constraints="kinematic", random_state=seed, offsets=offsets
                )
                x = arrays.offsets_aligned(own.training_summary["state_curve"]).X if offsets == "align" else arrays.X
                row[name].update(
                    {
                        f"apd{suffix}": found.apd,
                        f"rbf{suffix}": float(template.difference(x, arrays.U)),
                        f"apd_per_phase{suffix}": per_phase.apd,
                    }
                )
        out[f"{p.trial.subject}/{p.trial.trial}"] = row
    return out


def paper_scale(quick: bool, seed: int) -> dict:
    """Time learn + assess (two processes each) on the paper-scale CSV, three ways.

    Default options; each cycle resampled to 25 samples (a quarter of the samples at 100 Hz); and that with a
    fixed J = 16 RBFs in Step 1 instead of the held-out choice.
    """
    from exoctrl.gait.synthetic import SyntheticSpec, write_synthetic_csv

    spec = SyntheticSpec(subjects=3, cadences=(93.0, 140.0), cycles=5, seed=seed) if quick else SyntheticSpec(seed=seed)
    exe = [sys.executable, "-m", "exoctrl.cli"]
    out: dict = {
        "subjects": spec.subjects,
        "cadences": len(spec.cadences),
        "cycles": spec.cycles,
        "target_seconds": 15.0,
    }
    with tempfile.TemporaryDirectory() as tmp:
        csv_path, ref = Path(tmp) / "paper.csv", Path(tmp) / "paper.exo"
        out["rows"] = write_synthetic_csv(csv_path, spec)
        for variant, extra in PAPER_VARIANTS:
            timings = {}
            for name, cmd in (
                ("learn", [*exe, "learn", str(csv_path), "-o", str(ref), "--json", *extra]),
                ("assess", [*exe, "assess", str(csv_path), "--reference", str(ref), "--json", *extra]),
            ):
                start = time.perf_counter()
                proc = subprocess.run(cmd, capture_output=True, text=True)
                timings[name] = time.perf_counter() - start
                if proc.returncode != 0:
                    timings["error"] = f"{name} exited {proc.returncode}: {proc.stderr.strip()[-300:]}"
                    break
            out[variant] = {
                "learn_seconds": round(timings["learn"], 2),
                "assess_seconds": round(timings.get("assess", float("nan")), 2),
                "total_seconds": round(timings["learn"] + timings.get("assess", float("nan")), 2),
                **({"error": timings["error"]} if "error" in timings else {}),
            }
    return out


def _with_warnings(fn, *args):
    """Run ``fn``; Python warnings (e.g. unidentifiable Step-1 groups) go into the result, not on stderr."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = fn(*args)
    result["warnings"] = sorted({" ".join(str(w.message).split()) for w in caught})
    return result


def run(args: argparse.Namespace) -> dict:
    """Run every measurement of the module docstring; ``InputError`` when the data folder does not exist."""
    root = Path(args.data) if args.data else default_data_dir()
    if not root.is_dir():
        from exoctrl.errors import InputError

        raise InputError(f"--data {root}: no such folder (set EXOCTRL_SHARED_DATA or pass --data)")
    events = root / "schreiber2019" / "events_from_c3d.csv"
    files, prepared = inventory(root, events if events.is_file() else None)
    result = {
        "data": str(root),
        "files": files,
        "files_read": sum(f["status"] == "read" for f in files),
        "files_failed": sum(f["status"] == "failed" for f in files),
        "c3d_events": c3d_check(root),
        "heel_strike_detector": detector_check(prepared),
        "speed_check": _with_warnings(speed_check, prepared, args.seed, args.quick),
        "sound_side": sound_side_check(prepared, args.seed),
    }
    timing = paper_scale(args.quick, args.seed)
    result["paper_scale"] = timing
    result["paper_scale_seconds"] = timing["default"]["total_seconds"]
    result["measured_under_load"] = True
    return result


def format_table(r: dict) -> str:
    """Format :func:`run`'s result as lines of text."""
    lines = [f"data: {r['data']}  files read {r['files_read']}, failed {r['files_failed']}"]
    for f in r["files"]:
        if f["status"] == "failed":
            lines.append(f"  FAILED {f['reason']}")
    c = r["c3d_events"]
    if c.get("n_files"):
        lines.append(
            f"C3D events: {c['n_files']} files, {c['n_events']} events, max |diff| vs table {c['max_abs_diff_s']:.2g} s"
        )
    d = r["heel_strike_detector"]
    for key in ("nonan_held_out", "schreiber_calibration_set"):
        s = d[key]
        if s["n"]:
            lines.append(
                f"HS detector {key}: n={s['n']} median |err| {s['median_abs_pct']:.2f}% "
                f"p90 {s['p90_abs_pct']:.2f}% median signed {s['median_signed_pct']:+.2f}% of stride"
            )
    sc = r["speed_check"]
    if "speed_summary" in sc:
        lines.append(
            f"reference: {len(sc['train_subjects'])} Schreiber subjects, {sc['train_samples']} samples, "
            f"threshold {sc['threshold']:.3g}; held out {len(sc['test_subjects'])} subjects"
        )
        lines.append(f"  {'method':<8} {'median C4':>10} {'median C5':>10} {'C5/C4':>7} {'C5 higher':>10}")
        for m, s in sc["speed_summary"].items():
            lines.append(
                f"  {m:<8} {s['median_C4']:>10.3g} {s['median_C5']:>10.3g} "
                f"{s['median_ratio_C5_over_C4']:>7.2f} {s['subjects_C5_higher']:>4}/{s['subjects']}"
            )
        for run in sc.get("seeds", []):
            ss, st = run["speed_summary"], run.get("stiff_summary")
            extra = (
                f"; stiff/normal APD {st['apd']['median_stiff'] / st['apd']['median_normal']:.2f}, flagged "
                f"{st['apd']['flagged_normal']} -> {st['apd']['flagged_stiff']} of {st['apd']['groups']}"
                if st
                else ""
            )
            lines.append(
                f"  seed {run['seed']}: APD C5/C4 {ss['apd']['median_ratio_C5_over_C4']:.2f} "
                f"({ss['apd']['subjects_C5_higher']}/{ss['apd']['subjects']} higher), rbf "
                f"{ss['rbf']['median_ratio_C5_over_C4']:.2f}, linear "
                f"{ss['linear']['median_ratio_C5_over_C4']:.2f}{extra}"
            )
        if "stiff_summary" in sc:
            lines.append("  stiff knee (x0.55) vs normal, held-out windows:")
            for m, s in sc["stiff_summary"].items():
                extra = (
                    f" flagged {s['flagged_normal']}/{s['groups']} -> {s['flagged_stiff']}/{s['groups']}"
                    if m == "apd"
                    else ""
                )
                lines.append(f"    {m:<8} {s['median_normal']:>10.3g} -> {s['median_stiff']:>10.3g}{extra}")
        for o in sc["other_sources"]:
            lines.append(
                f"  other: {o['subject']:<18} {str(o['condition']):<8} APD {o['apd']:.3g} "
                f"linear {o['linear']:.3g} rbf {o['rbf']:.3g} {'ABNORMAL' if o['abnormal'] else 'normal'}"
            )
        for message in sc["not_assessed"]:
            lines.append(f"  not assessed: {message}")
    elif "skipped" in sc:
        lines.append(f"speed check skipped: {sc['skipped']}")
    for walk, row in r["sound_side"].items():
        lines.append(
            f"sound side {walk}: APD (RBF) of "
            + ", ".join(f"{name} {v['apd']:.3g} ({v['rbf']:.3g})" for name, v in row.items())
        )
        lines.append(
            "  offsets aligned: "
            + ", ".join(
                f"{name} {v['apd_offsets_aligned']:.3g} ({v['rbf_offsets_aligned']:.3g})" for name, v in row.items()
            )
        )
        lines.append(
            "  Step 2 per phase, aligned: "
            + ", ".join(f"{name} {v['apd_per_phase_offsets_aligned']:.3g}" for name, v in row.items())
        )
    p = r["paper_scale"]
    for variant, _ in PAPER_VARIANTS:
        v = p[variant]
        lines.append(
            f"paper scale {variant} ({p['subjects']}x{p['cadences']}x{p['cycles']} cycles, {p['rows']} rows): "
            f"learn {v['learn_seconds']:.2f} s + assess {v['assess_seconds']:.2f} s = {v['total_seconds']:.2f} s"
            f" (target <= {p['target_seconds']:.0f} s; measured under load)"
            + (f" {v['error']}" if "error" in v else "")
        )
    return "\n".join(lines)
