"""``exoctrl bench walks``: which simulated walks hold, per subject x condition x cadence, for either patient.

A walk holds when its cadence (median stride) is within 2 % of the cue and every left stride holds exactly one
right heel strike (``sim.evaluate.walk_holds``): the patient alone, ``--duration`` s after the settle time, one
seed. It is the robustness check of a patient model (README "Simulated patient": the limit cycle against the
template, with and without style).

JSON keys: ``walks`` (one object per walk: ``subject``, ``condition``, ``cadence``, ``holds``,
``cadence_measured`` (null without two left heel strikes), ``left_strikes``, ``right_strikes``), ``holds`` and
``total`` (counts), ``by_condition`` (condition -> [holds, total]), ``failing`` ([subject, condition, cadence] of
each walk that does not hold), ``settings``.
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

from exoctrl.commands import add_patient_policy
from exoctrl.errors import InputError

HELP = "Which simulated walks hold (cadence on the cue, one right heel strike per left stride), either patient"
CONDITIONS = ("none", "ankle-mass", "shank-mass", "weakness", "stiff-knee", "spasticity")
CADENCES = (93.0, 106.0, 140.0)
SUBJECTS = tuple(f"S{i}" for i in range(1, 8))


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark's options: subjects, conditions, cadences, style, duration, seed, the patient's policy."""
    parser.add_argument("--quick", action="store_true", help="S6 healthy and with the ankle mass at 106, 10 s")
    parser.add_argument("--subjects", default=None, help="comma-separated (default S1..S7)")
    parser.add_argument(
        "--conditions", default=None, help=f"comma-separated pathologies or none (default {','.join(CONDITIONS)})"
    )
    parser.add_argument("--cadences", default=None, help="comma-separated steps/min (default 93,106,140)")
    parser.add_argument("--style", type=float, default=0.0, help="the subjects' own walking style, 0..2 (sim.style)")
    parser.add_argument("--duration", type=float, default=None, help="seconds per walk after settling (default 20)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--processes", type=int, default=min(2, os.cpu_count() or 1))
    add_patient_policy(parser)


def _walk(job: tuple) -> dict:
    from exoctrl.sim.evaluate import record_walk, walk_holds
    from exoctrl.sim.metrics import cadence_from_strikes, heel_strikes

    subject, condition, cadence, duration, seed, policy, style = job
    walk = record_walk(
        subject, None if condition == "none" else condition, cadence, duration, seed=seed, policy=policy, style=style
    )
    return {
        "subject": subject,
        "condition": condition,
        "cadence": cadence,
        "holds": walk_holds(walk),
        "cadence_measured": cadence_from_strikes(walk.time, walk.strikes),  # NaN (JSON null) without two strikes
        "left_strikes": int(walk.strikes.size),
        "right_strikes": int(heel_strikes(walk.time, walk.contact[:, 1]).size),
    }


def _names(value: str | None, default: tuple, option: str) -> list[str]:
    names = [v.strip() for v in value.split(",")] if value else list(default)
    if not names or any(not v for v in names):
        raise InputError(f"{option}: empty name in {value!r}")
    return names


def run(args: argparse.Namespace) -> dict:
    """Walk every subject x condition x cadence alone and report which walks hold (module docstring: the keys)."""
    from exoctrl.sim.evaluate import SETTLE
    from exoctrl.sim.pathology import PATHOLOGIES
    from exoctrl.sim.patient import check_cadence
    from exoctrl.sim.style import check_style

    quick = args.quick
    subjects = _names(args.subjects, ("S6",) if quick else SUBJECTS, "--subjects")
    conditions = _names(args.conditions, ("none", "ankle-mass") if quick else CONDITIONS, "--conditions")
    unknown = [c for c in conditions if c != "none" and c not in PATHOLOGIES]
    if unknown:
        raise InputError(f"--conditions: unknown {', '.join(unknown)} (known: none, {', '.join(PATHOLOGIES)})")
    try:
        cadences = [float(c) for c in _names(args.cadences, (106.0,) if quick else CADENCES, "--cadences")]
    except ValueError as exc:
        raise InputError(f"--cadences: {exc}") from exc
    for c in cadences:
        try:
            check_cadence(c)
        except InputError as exc:
            raise InputError(f"--cadences: {exc}") from exc
    style = check_style(args.style, "--style")
    duration = args.duration or (10.0 if quick else 20.0)
    if not duration > 0:
        raise InputError(f"--duration: {duration!r} must be > 0 s")
    jobs = [
        (s, c, cad, duration, args.seed, args.policy, style) for s in subjects for c in conditions for cad in cadences
    ]
    with ProcessPoolExecutor(max_workers=max(1, args.processes)) as pool:
        walks = list(pool.map(_walk, jobs))
    by_condition = {
        c: [sum(w["holds"] for w in walks if w["condition"] == c), len(cadences) * len(subjects)] for c in conditions
    }
    return {
        "walks": walks,
        "holds": sum(w["holds"] for w in walks),
        "total": len(walks),
        "by_condition": by_condition,
        "failing": [[w["subject"], w["condition"], w["cadence"]] for w in walks if not w["holds"]],
        "settings": {
            "policy": args.policy,
            "style": style,
            "duration_s": duration,
            "settle_s": SETTLE,
            "seed": args.seed,
            "subjects": subjects,
            "conditions": conditions,
            "cadences": cadences,
        },
    }


def format_table(r: dict) -> str:
    """Format the counts per condition and the walks that do not hold."""
    s = r["settings"]
    head = f"walks that hold ({s['policy']} patient, style {s['style']:g}, {s['duration_s']:g} s)"
    lines = [f"{head}: {r['holds']} / {r['total']}"]
    lines += [f"  {c:<12} {h} / {n}" for c, (h, n) in r["by_condition"].items()]
    if r["failing"]:
        lines.append("  not holding: " + ", ".join(f"{sub} {c} {cad:g}" for sub, c, cad in r["failing"]))
    return "\n".join(lines)
