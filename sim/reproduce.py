"""The seed paper's experiment (Section V) on the simulated cohort, then the closed-loop comparison.

1. Cohort (``sim.cohort``): subjects x the paper's five cadences (93, 106, 119, 129, 140 steps/min) x
   trials, normal and abnormal (the Edinburgh 3.5 kg ankle mass), written as gait CSVs into ``DIR/cohort``;
   each subject walks with its own style (``sim.style``, ``ReproduceConfig.style``), and so does the patient
   of step 5 unless its scenario names a style.
2. Reference (Algorithm 1, ``exoctrl.gait.training.learn_from_arrays`` as ``exoctrl learn`` runs it) from
   the normal walks of the training subjects (S1-S4), on one of two routes (``ROUTES``): ``defaults``
   (each sample's task row from its trial's leg chain, phase-normalised actions dx/d(cycle), as ``learn``
   and ``assess``) or ``paper`` (Step 1 learns A_k from joint velocities). With two or more trials per
   cadence it learns from trial 1 and every test uses the other trials; with one trial the training
   subjects are tested in-sample (the JSON says ``"in_sample": true``). The two baselines (linear and RBF
   direct policies, Eq. 3) regress the raw joint velocities of the same walks, as in Section V-B5.
3. Fig. 8: Algorithm 2 (``exoctrl.gait.assessment.assess``) per subject x condition over ALL its cadences
   pooled, as in the paper where each subject walked at five speeds. Training subjects and held-out
   subjects (S5-S7, one more than the paper's two) are two groups; each holds APD and the baselines for
   normal and abnormal, the ROC AUC of each score for abnormal vs normal across people, and the paired
   fraction (``paired_fraction``: the same person with and without the mass).
4. Fig. 9: the held-out subjects at each cadence, summarised by class slow (93-106), average (119), fast
   (129-140) and over all five cadences at once: the AUC over those subject x cadence units is the paper's
   speed claim (a score confused by speed ranks a fast normal walk above a slow abnormal one). On the
   ``defaults`` route Algorithm 2 runs on each cadence alone (N(x) is known). On the ``paper`` route Step 1
   (Eq. 5) cannot identify u_ns from one cadence (A^+ b hardly varies), so the projections N_hat_k come from
   the pooled fit of step 3 and Eq. 9 is evaluated on one cadence's samples with them: (1 / (I_c sigma^2))
   sum_i |N_hat_k (u_i - pi_ref(x_i))|^2, since N_k u = N_k pi for u = A_k^+ b_k + N_k pi.
5. Sound side (``defaults`` route): each held-out subject x condition x cadence's left leg against a reference
   learnt from its own right leg (``SOUND_SIDE_METHOD``): a score of one person's asymmetry, which a style shared
   by both legs does not move and a one-sided pathology does.
6. Closed loop (``sim.rehab.run_rehab`` through ``sim.tune.run_job``): the ankle-mass patient with each
   controller (none, template, path, nullspace) against the same reference, and the nullspace controller with the
   patient's own sound-side reference (``sim.rehab.sound_side_reference``): APD, cadence and step-length
   changes, effort, safety.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from exoctrl.sim.style import DEFAULT_STYLE

from exoctrl.errors import InputError
from exoctrl.fileio import atomic_write, dumps_json

CADENCE_CLASSES = (("slow", (93.0, 106.0)), ("average", (119.0,)), ("fast", (129.0, 140.0)))
# (constraints, actions) of Algorithm 1 and 2: the library's defaults (each sample's task row from the leg chain,
# dx/d(cycle)) or the paper's (Step 1 learns A_k from the data, joint velocities)
ROUTES = {"defaults": ("kinematic", "phase"), "paper": ("learned", "velocity")}
# the closed-loop table's rows: controller kind and the scenario's [reference] path (None: the reference this
# experiment learns; "sound-side": learnt per run from the patient's own right leg, sim.rehab.SOUND_SIDE)
CONTROLLERS = (("none", None), ("template", None), ("path", None), ("nullspace", None), ("nullspace", "sound-side"))
SCORES = ("apd", "linear", "rbf")
STATES = ("normal", "abnormal")


@dataclass(frozen=True)
class ReproduceConfig:
    """What ``exoctrl reproduce`` runs: training and held-out subjects, cadences (steps/min), trials, seconds."""

    train: tuple[str, ...] = ("S1", "S2", "S3", "S4")
    heldout: tuple[str, ...] = ("S5", "S6", "S7")  # three held out: one more than the paper's S6-S7
    route: str = "defaults"  # ROUTES
    cadences: tuple[float, ...] = (93.0, 106.0, 119.0, 129.0, 140.0)
    trials: int = 2
    duration: float = 20.0  # s recorded per cohort trial
    seed: int = 0
    n_basis: int | str = "auto"
    closed_loop: dict[str, Any] | None = None  # base scenario table; None: DEFAULT_CLOSED_LOOP
    processes: int = 2
    style: float = DEFAULT_STYLE  # every subject's own walking style (sim.style), cohort and closed loop alike
    policy: str = "pooled"  # Step 2's form on the defaults route (learn's --policy)
    patient_policy: str = "template"  # the simulated people's healthy policy (sim.patient.POLICIES), cohort and table


DEFAULT_CLOSED_LOOP = {
    "duration": 15.0,
    "seed": 0,
    "patient": {"subject": "S6", "pathology": "ankle-mass"},
    "treadmill": {"cadence": 106.0},
}
QUICK = ReproduceConfig(
    train=("S1", "S2", "S3"),
    heldout=("S6",),
    trials=1,
    duration=10.0,
    n_basis=20,
    closed_loop={**DEFAULT_CLOSED_LOOP, "duration": 8.0},
)


def roc_auc(negatives: Sequence[float], positives: Sequence[float]) -> float:
    """Compute the area under the ROC curve of a score that should be higher for ``positives``.

    It is the Mann-Whitney probability P(score_pos > score_neg) + 0.5 P(tie), over all pairs. NaN when a side
    is empty.
    """
    neg, pos = np.asarray(negatives, dtype=float), np.asarray(positives, dtype=float)
    if neg.size == 0 or pos.size == 0:
        return math.nan
    diff = pos[:, None] - neg[None, :]
    return float(((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size)


def projected_apd(
    X: np.ndarray, U: np.ndarray, phase: np.ndarray, projections: Sequence[np.ndarray], reference: Any
) -> float:
    """Eq. 9 with given projections N_k and the observed actions: mean |N_k (u - pi_ref(x))|^2 / sigma^2."""
    N = np.asarray(projections, dtype=float)[phase]
    err = np.einsum("nij,nj->ni", N, U - reference.predict(X, phase))
    return float((err**2).sum(axis=1).mean() / reference.variance)


def group_summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Summarise each score for normal and abnormal rows, with its ROC AUC for abnormal (positive) vs normal.

    The values are the geometric mean (as in Fig. 8's log bars) and every value.
    """
    out: dict[str, Any] = {"subjects": sorted({r["subject"] for r in rows})}
    for state in STATES:
        mine = [r for r in rows if r["state"] == state]
        out[state] = {"n": len(mine)}
        for score in SCORES:
            values = [r[score] for r in mine]
            out[state][score] = float(10 ** np.mean(np.log10(values))) if values else math.nan
            out[state][f"{score}_values"] = values
    for score in SCORES:
        out[f"{score}_auc"] = roc_auc(out["normal"][f"{score}_values"], out["abnormal"][f"{score}_values"])
        out[f"{score}_paired"] = paired_fraction(rows, score)
    out["apd_phase_auc"] = _phase_aucs(rows)
    return out


def _phase_aucs(rows: Sequence[dict[str, Any]]) -> list[float]:
    """Return the AUC of each phase's APD (Eq. 9 over that phase's samples), abnormal vs normal; [] without them."""
    n_phases = {len(r.get("apd_per_phase") or ()) for r in rows}
    if len(n_phases) != 1 or 0 in n_phases:
        return []
    (n,) = n_phases
    per = {state: [[r["apd_per_phase"][k] for r in rows if r["state"] == state] for k in range(n)] for state in STATES}
    return [
        roc_auc([v for v in per["normal"][k] if v is not None], [v for v in per["abnormal"][k] if v is not None])
        for k in range(n)
    ]


def paired_fraction(rows: Sequence[dict[str, Any]], score: str) -> float:
    """Fraction of one person's walks (subject x cadence) whose abnormal score is above the normal one (ties 1/2).

    The score as a monitor of the same person (the paper's use of APD over a rehabilitation programme) rather than
    a ranking across people; the mean of a unit's values when it has several. NaN without a pair.
    """
    units: dict[tuple[Any, Any], dict[str, list[float]]] = {}
    for r in rows:
        units.setdefault((r["subject"], r.get("cadence")), {}).setdefault(r["state"], []).append(r[score])
    pairs = [(np.mean(u["abnormal"]), np.mean(u["normal"])) for u in units.values() if len(u) == 2]
    if not pairs:
        return math.nan
    return float(np.mean([1.0 if a > n else 0.5 if a == n else 0.0 for a, n in pairs]))


def _row(result: Any) -> dict[str, Any]:
    return {
        "subject": result.subject,
        "state": result.state,
        "apd": result.apd,
        "apd_per_phase": list(result.apd_per_phase),
        **result.baselines,
        "cadence": result.cadence,
        "n_samples": result.n_samples,
        "theta_deg": [None if t is None else math.degrees(t) for t in result.theta],
    }


def make_cohort(config: ReproduceConfig, out_dir: Path, quiet: bool) -> tuple[list[str], float, bool]:
    """Write the cohort CSVs, reusing a folder written with the same plan.

    Returns the CSV paths, the seconds spent and whether it was reused.
    """
    from exoctrl.sim.cohort import plan_cohort, run_cohort

    specs = plan_cohort(
        [*config.train, *config.heldout],
        config.cadences,
        config.trials,
        ("normal", "abnormal"),
        config.duration,
        config.seed,
        style=config.style,
        policy=config.patient_policy,
    )
    manifest = out_dir / "manifest.json"
    plan_text = json.dumps([asdict(s) for s in specs], sort_keys=True)
    csvs = [str(out_dir / f"{s.name}.csv") for s in specs]
    if manifest.exists() and manifest.read_text() == plan_text and all(Path(p).exists() for p in csvs):
        return csvs, 0.0, True
    t0 = time.perf_counter()
    run_cohort(out_dir, specs, processes=config.processes, quiet=quiet)
    atomic_write(manifest, plan_text)
    return csvs, time.perf_counter() - t0, False


def reproduce(
    config: ReproduceConfig, out_dir: str | Path, *, quiet: bool = True, log: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Run the whole experiment; write figures, the reference, ``reproduce.json`` into ``out_dir``."""
    from exoctrl.gait import figures
    from exoctrl.gait.assessment import assess
    from exoctrl.gait.dataset import build_arrays
    from exoctrl.gait.phases import DEFAULT_PHASES
    from exoctrl.gait.pipeline import load_trials
    from exoctrl.gait.preprocess import PreprocessConfig
    from exoctrl.gait.training import learn_from_arrays
    from exoctrl.learning.baselines import DirectPolicy

    say = log or (lambda _msg: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timing: dict[str, float] = {}
    csvs, timing["cohort"], reused = make_cohort(config, out / "cohort", quiet)
    spent = "reused" if reused else f"{timing['cohort']:.0f} s"
    say(f"cohort: {len(csvs)} trials in {out / 'cohort'} ({spent})")

    t0 = time.perf_counter()
    loaded = load_trials(csvs, config=PreprocessConfig(phase_boundaries=DEFAULT_PHASES), strict=True)
    arrays = build_arrays(loaded.prepared)
    info = arrays.trials
    in_sample = config.trials < 2
    is_train = np.array(
        [
            i["subject"] in config.train and i["condition"] == "normal" and (in_sample or str(i["trial"]) == "1")
            for i in info
        ]
    )
    is_test = np.array([in_sample or str(i["trial"]) != "1" for i in info])
    train = arrays.select(is_train[arrays.trial])
    constraints, actions = ROUTES[config.route]
    with warnings.catch_warnings(record=True) as learn_warnings:
        warnings.simplefilter("always")
        reference = learn_from_arrays(
            train,
            constraints=constraints,
            actions=actions,
            phases=DEFAULT_PHASES,
            n_basis=config.n_basis,
            random_state=config.seed,
            metadata={"created_by": "exoctrl reproduce", "subjects": list(config.train)},
            policy=config.policy,
        )
        # Section V-B5: the baselines regress the raw observations (joint velocities), whatever the route
        baselines = {name: DirectPolicy(model=name).fit(train.X, train.U) for name in ("linear", "rbf")}
    reference_path = out / "reference.exo"
    reference.save(reference_path)
    timing["learn"] = time.perf_counter() - t0
    say(f"reference learned from {', '.join(config.train)} normal in {timing['learn']:.0f} s: {reference_path}")

    t0 = time.perf_counter()
    test = arrays.select(is_test[arrays.trial])
    with warnings.catch_warnings(record=True) as assess_warnings:
        warnings.simplefilter("always")
        # Algorithm 2 (Step 1 + Eq. 8 on the paper's route), all cadences of a subject x condition pooled
        results = assess(test, reference, constraints=constraints, n_basis=config.n_basis, random_state=config.seed)
        _with_baselines(results, test, baselines)
        rows = [_row(r) for r in results]
        fig8 = {
            "train": group_summary([r for r in rows if r["subject"] in config.train]),
            "heldout": group_summary([r for r in rows if r["subject"] in config.heldout]),
        }
        fig8["train"]["in_sample"] = in_sample
        outputs = {"reference": str(reference_path), "cohort": str(out / "cohort")}
        for name, subjects in (("train", config.train), ("heldout", config.heldout)):
            chosen = [r for r in results if r.subject in subjects]
            if chosen:
                outputs[f"fig8_{name}"] = str(figures.apd_bars(chosen, _mkdir(out / f"fig8_{name}")))
        timing["assess"] = time.perf_counter() - t0
        say(f"Fig. 8: Algorithm 2 on {len(results)} subject x condition groups in {timing['assess']:.0f} s")

        # Fig. 9 and the speed test: the held-out subjects at each cadence
        t0 = time.perf_counter()
        held = [r for r in results if r.subject in config.heldout]
        per_cadence = _per_cadence(test, held, reference, baselines, config)
    fig9: dict[str, Any] = {
        "method": FIG9_METHOD[constraints],
        "classes": {name: list(members) for name, members in CADENCE_CLASSES},
    }
    cadence_rows = [_row(r) for r in per_cadence]
    for name, members in CADENCE_CLASSES:
        fig9[name] = group_summary([r for r in cadence_rows if r["cadence"] in members])
    # the paper's claim (Fig. 9): a score that is not confused by speed ranks every abnormal walk above every
    # normal one whatever the cadences, so the AUC over subject x cadence units of all five cadences
    fig9["all_cadences"] = group_summary(cadence_rows)
    each = {str(c): group_summary([r for r in cadence_rows if r["cadence"] == c]) for c in config.cadences}
    fig9["by_cadence"] = {state: {c: g[state] for c, g in each.items()} for state in ("normal", "abnormal")}
    if per_cadence:
        speed_png = figures.apd_speed(per_cadence, _mkdir(out / "fig9"))
        if speed_png is not None:
            outputs["fig9"] = str(speed_png)
    timing["fig9"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if constraints == "kinematic":  # the sound side needs the leg chain's N(x): the defaults route
        with warnings.catch_warnings(record=True) as side_warnings:
            warnings.simplefilter("always")
            side_rows = {k: [_row(r) for r in v] for k, v in _sound_side(test, config).items()}
        assess_warnings += side_warnings
        sound_side = {
            "method": SOUND_SIDE_METHOD,
            "calibration_cadence": SOUND_SIDE_CADENCE,
            **{k: group_summary(v) for k, v in side_rows.items()},
            "units": side_rows,
        }
    else:
        sound_side = None
    timing["sound_side"] = time.perf_counter() - t0
    if sound_side is not None:
        say(
            f"sound side: {len(side_rows['same_cadence'])} held-out units, left leg against its own right, "
            f"in {timing['sound_side']:.0f} s"
        )

    t0 = time.perf_counter()
    base = _styled(config)
    closed_loop = closed_loop_table(base, reference_path, config.processes, quiet)
    timing["closed_loop"] = time.perf_counter() - t0
    say(f"closed loop: {len(closed_loop)} controllers in {timing['closed_loop']:.0f} s")

    report = {
        "fig8": fig8,
        "fig9": fig9,
        "sound_side": sound_side,
        "closed_loop": closed_loop,
        "groups": rows,
        "config": {**asdict(config), "closed_loop": base},
        "reference": {
            "route": config.route,
            "policy": config.policy,
            "constraints": constraints,
            "actions": actions,
            "apd_threshold": reference.metadata["apd_threshold"],
            "training_apd_leave_one_subject_out": reference.training_summary.get("loo_apd"),
            "score": reference.metadata["score"],
            "excluded": reference.training_summary.get("excluded"),
        },
        "warnings": sorted({" ".join(str(w.message).split()) for w in [*learn_warnings, *assess_warnings]}),
        "timing_s": {k: round(v, 1) for k, v in timing.items()},
        "outputs": outputs,
    }
    outputs["json"] = str(out / "reproduce.json")
    atomic_write(out / "reproduce.json", dumps_json(report, indent=2))
    return report


FIG9_METHOD = {
    "kinematic": "Algorithm 2 on each held-out subject x condition x cadence alone (N(x) from the leg chain needs "
    "no identification); a class holds the units of its cadences",
    "learned": "N_hat_k from Algorithm 2 on all cadences pooled per subject x condition (Step 1 cannot identify "
    "u_ns from one cadence); Eq. 9 per cadence with those N_hat_k: mean |N_hat_k (u - pi_ref(x))|^2 / sigma^2",
}


def _with_baselines(results: Sequence[Any], arrays: Any, baselines: dict[str, Any]) -> None:
    """Set each result's baseline differences (Eq. 3 policies on joint velocities) over its own samples."""
    for r in results:
        r.baselines = {k: float(m.difference(arrays.X[r.mask], arrays.U[r.mask])) for k, m in baselines.items()}


def _per_cadence(
    test: Any, held: Sequence[Any], reference: Any, baselines: dict[str, Any], config: ReproduceConfig
) -> list[Any]:
    """Assess the held-out groups split by nominal cadence: one ``GroupResult`` per subject x condition x cadence."""
    from dataclasses import replace

    from exoctrl.gait.assessment import GroupResult, assess

    cadence = np.array([float(i["cadence"]) for i in test.trials])[test.trial]
    constraints, _ = ROUTES[config.route]
    out: list[Any] = []
    if constraints == "kinematic":
        mine = np.isin(test.subject, [test.subject_names.index(r.subject) for r in held])
        for c in config.cadences:
            sub = test.select(mine & (cadence == c))
            found = assess(sub, reference, constraints=constraints, n_basis=config.n_basis, random_state=config.seed)
            _with_baselines(found, sub, baselines)
            out += [replace(r, cadence=c) for r in found]
        return out
    for r in held:
        X, U, phase, cad = test.X[r.mask], test.U[r.mask], test.phase[r.mask], cadence[r.mask]
        for c in config.cadences:
            sel = cad == c
            if sel.any():
                out.append(
                    GroupResult(
                        subject=r.subject,
                        condition=f"{r.state}/{c:g}",
                        apd=projected_apd(X[sel], U[sel], phase[sel], r.details.projections, reference),
                        apd_per_phase=[],
                        theta=[],
                        baselines={k: float(m.difference(X[sel], U[sel])) for k, m in baselines.items()},
                        abnormal=None,
                        n_samples=int(sel.sum()),
                        cadence=c,
                        state=r.state,
                    )
                )
    return out


SOUND_SIDE_METHOD = (
    "per held-out subject x condition x cadence: Algorithm 2 on the left leg against Algorithm 1 on the same "
    "person's right leg (one person, kinematic constraints, phase-normalised actions, as exoctrl.gait.training."
    "learn_sound_side), learnt either from the same walk (same_cadence) or once from the walk at "
    "SOUND_SIDE_CADENCE (one_calibration, as a device calibrates); both legs from the recording (the cohort's .npz: "
    "hip and knee angles at 100 Hz, each foot's heel strikes from its contact); the baselines are the same "
    "person's right-leg direct policies of the same walk, on the left leg"
)
#: the cadence of the sound-side calibration walk (steps/min): the simulations' default treadmill cadence
SOUND_SIDE_CADENCE = 106.0


def _both_legs(csv_path: str, info: dict[str, Any]) -> Any:
    """One cohort trial with both legs (``GaitTrial``) from the ground-truth file beside its CSV."""
    from exoctrl.sim.metrics import heel_strikes

    from exoctrl.gait.model import GaitTrial

    truth = np.load(Path(csv_path).with_suffix(".npz"))
    time, q, contact = truth["time"], truth["q"], truth["contact"]
    return GaitTrial(
        subject=info["subject"],
        trial=str(info["trial"]),
        time=time,
        angles={"hip_l": q[:, 0], "knee_l": q[:, 1], "hip_r": q[:, 2], "knee_r": q[:, 3]},
        heel_strikes={side: time[heel_strikes(time, contact[:, leg])] for leg, side in enumerate(("left", "right"))},
        condition=info["condition"],
        cadence=float(info["cadence"]),
        leg_length=info["leg_chain"]["thigh"] + info["leg_chain"]["shank"],
        thigh_length=info["leg_chain"]["thigh"],
        shank_length=info["leg_chain"]["shank"],
        source=f"{csv_path} (both legs from its .npz)",
        event_source="foot contact",
    )


def _sound_side(test: Any, config: ReproduceConfig) -> dict[str, list[Any]]:
    """Score each held-out unit's left leg against the same person's right leg (``SOUND_SIDE_METHOD``).

    A person's walking style is in both legs and a one-sided pathology (the ankle mass is on the left) in one, so
    the score asks how far the left leg's nullspace motion is from the person's own other leg. ``same_cadence``:
    the reference from the same walk; ``one_calibration``: from the walk at ``SOUND_SIDE_CADENCE``, as a device
    would learn it in one calibration walk, so that its templates face the other cadences as the paper's do. It
    cannot see a pathology of both legs.
    """
    from dataclasses import replace

    from exoctrl.gait.assessment import assess
    from exoctrl.gait.dataset import build_arrays
    from exoctrl.gait.phases import DEFAULT_PHASES
    from exoctrl.gait.preprocess import PreprocessConfig, prepare_trial

    prep = PreprocessConfig(phase_boundaries=DEFAULT_PHASES)
    units: dict[tuple[str, str, float], Any] = {}
    sources: dict[tuple[str, str, float], list[str]] = {}
    for info in test.trials:
        if info["subject"] in config.heldout:
            key = (info["subject"], info["condition"], float(info["cadence"]))
            units.setdefault(key, []).append(prepare_trial(_both_legs(info["source"], info), prep))
            sources.setdefault(key, []).append(str(info["source"]))
    walks = {key: build_arrays(trials) for key, trials in sorted(units.items())}
    learnt = {}
    for key, walk in walks.items():
        right = walk.select(walk.side == 1)
        try:
            learnt[key] = _sound_side_references(right, key, config)
        except InputError as exc:  # a walk that broke down leaves too few samples of the right leg
            raise InputError(f"sound side of {', '.join(sources[key])} (right leg): {exc}") from exc
    out: dict[str, list[Any]] = {"same_cadence": [], "one_calibration": []}
    for (subject, condition, cadence), walk in walks.items():
        left = walk.select(walk.side == 0)
        calibration = (subject, condition, SOUND_SIDE_CADENCE)
        for name, source in (("same_cadence", (subject, condition, cadence)), ("one_calibration", calibration)):
            if source not in learnt:
                continue
            own, templates = learnt[source]
            (found,) = assess(left, own, constraints="kinematic", n_basis=config.n_basis, random_state=config.seed)
            _with_baselines([found], left, templates)
            out[name].append(replace(found, condition=condition, state=condition, cadence=cadence))
    return out


def _sound_side_references(right: Any, key: tuple[str, str, float], config: ReproduceConfig) -> tuple[Any, dict]:
    """Learn one unit's right-leg reference (Algorithm 1, the defaults route) and its linear and RBF templates."""
    from exoctrl.gait.phases import DEFAULT_PHASES
    from exoctrl.gait.training import learn_from_arrays
    from exoctrl.learning.baselines import DirectPolicy

    own = learn_from_arrays(
        right,
        constraints="kinematic",
        actions="phase",
        phases=DEFAULT_PHASES,
        n_basis=config.n_basis,
        random_state=config.seed,
        metadata={"created_by": "exoctrl reproduce (sound side)", "subjects": [key[0]]},
        policy=config.policy,
    )
    return own, {m: DirectPolicy(model=m).fit(right.X, right.U) for m in ("linear", "rbf")}


def _styled(config: ReproduceConfig) -> dict[str, Any]:
    """Return the closed-loop table's base scenario: its patient walks the cohort's style and healthy policy.

    A scenario that names either keeps its own.
    """
    base = json.loads(json.dumps(config.closed_loop or DEFAULT_CLOSED_LOOP))
    patient = base.setdefault("patient", {})
    patient.setdefault("style", config.style)
    patient.setdefault("policy", config.patient_policy)
    return base


def _mkdir(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


def closed_loop_table(base: dict[str, Any], reference_path: Path, processes: int, quiet: bool) -> list[dict]:
    """One rehab trial per controller on the base scenario's patient (in parallel); a row per controller."""
    from exoctrl.sim.tune import Job, run_job

    from exoctrl.progress import progress

    jobs = []
    for kind, source in CONTROLLERS:
        scenario = json.loads(json.dumps(base))
        scenario.setdefault("controller", {})["kind"] = kind
        if kind != "nullspace":  # the gains of the base scenario are the nullspace controller's
            scenario["controller"] = {"kind": kind}
        scenario["reference"] = {"path": source or str(reference_path)}
        p = scenario.get("patient", {})
        key = kind if source is None else f"{kind} ({source})"
        jobs.append(Job(key, {}, p.get("subject", "S1"), p.get("pathology", "none"), scenario, "kinematic"))
    if processes > 1:
        with multiprocessing.get_context("spawn").Pool(min(processes, len(jobs))) as pool:
            records = list(progress(pool.imap(run_job, jobs), total=len(jobs), desc="closed loop", quiet=quiet))
    else:
        records = [run_job(j) for j in progress(jobs, total=len(jobs), desc="closed loop", quiet=quiet)]
    return [
        {
            "controller": r["key"],
            "subject": r["subject"],
            "pathology": r["pathology"],
            "gains": next(j.scenario["controller"] for j in jobs if j.key == r["key"]),
            **r["metrics"],
            "apd_change": -r["metrics"]["apd_reduction"],
            "gps_own_change": -r["metrics"]["gps_own_reduction"],
            "wall_seconds": r["wall_seconds"],
        }
        for r in records
    ]


def format_report(report: dict[str, Any]) -> str:
    """Format the Fig. 8 / Fig. 9 tables, the AUCs and the closed-loop table as text."""
    ref = report["reference"]
    lines = [f"route {ref['route']}: constraints {ref['constraints']}, actions {ref['actions']}"]
    for title, group in (
        ("Fig. 8a training subjects", report["fig8"]["train"]),
        ("Fig. 8b held-out subjects", report["fig8"]["heldout"]),
        *((f"Fig. 9 held-out, {name}", report["fig9"][name]) for name, _ in CADENCE_CLASSES),
        ("Fig. 9 held-out, all five cadences", report["fig9"]["all_cadences"]),
        *(
            (
                ("Sound side, same walk (left leg against its own right)", report["sound_side"]["same_cadence"]),
                (
                    f"Sound side, one calibration at {report['sound_side']['calibration_cadence']:g} steps/min",
                    report["sound_side"]["one_calibration"],
                ),
            )
            if report.get("sound_side")
            else ()
        ),
    ):
        lines.append(_group_line(title, group))
    lines.append("")
    lines.append(
        f"{'controller':<22} {'GPS un':>7} {'GPS':>7} {'GPS %':>7} {'TD un':>6} {'TD':>4} {'cad. %':>7} "
        f"{'step %':>7} {'APD %':>7} {'tau RMS':>8} {'tau pk':>7} {'sat %':>6} {'hits':>5} {'QPf':>4}"
    )
    for r in report["closed_loop"]:
        lines.append(
            f"{r['controller']:<22} {r['gps_own_unassisted']:>7.2f} {r['gps_own']:>7.2f} "
            f"{r['gps_own_change']:>+7.1f} {r['swing_touchdowns_unassisted']:>6} {r['swing_touchdowns']:>4} "
            f"{r['cadence_change']:>+7.2f} {r['step_length_change']:>+7.2f} {r['apd_change']:>+7.1f} "
            f"{r['torque_rms']:>8.2f} {r['torque_peak']:>7.1f} {100 * r['torque_saturation']:>6.2f} "
            f"{r['limit_hits']:>5} {r['qp_failures']:>4}"
        )
    lines.append(
        "GPS = gps_own (deg, against the subject's healthy walk), TD = swing touch-downs, APD % = change of "
        "the nullspace error against the reference (what the nullspace controller minimises)"
    )
    lines.append("timing (s): " + ", ".join(f"{k} {v}" for k, v in report["timing_s"].items()))
    lines.extend(f"{k}: {v}" for k, v in sorted(report["outputs"].items()))
    return "\n".join(lines)


def _group_line(title: str, group: dict[str, Any]) -> str:
    n, a = group["normal"], group["abnormal"]
    parts = [
        f"{s} N {n[s]:.3g} A {a[s]:.3g} AUC {group[f'{s}_auc']:.2f} paired {group[f'{s}_paired']:.2f}" for s in SCORES
    ]
    if group.get("apd_phase_auc"):
        parts.append("apd AUC by phase " + " / ".join(f"{v:.2f}" for v in group["apd_phase_auc"]))
    return f"{title} ({', '.join(group['subjects'])}; {n['n']} N, {a['n']} A): " + " | ".join(parts)
