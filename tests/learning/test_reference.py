"""Algorithm 1, Algorithm 2 (APD), the reference file and input validation, on synthetic cohorts."""

import io
import json
import zipfile

import numpy as np
import pytest

from exoctrl.errors import InputError
from exoctrl.learning import (
    FORMAT_VERSION,
    APDResult,
    DirectPolicy,
    IdentifiabilityWarning,
    ReferencePolicy,
    angle_difference,
    approximate_policy_difference,
    constraint_angle,
    learn_reference,
    make_walking_phase_data,
    nupe,
)


@pytest.fixture(scope="module")
def cohort():
    return make_walking_phase_data(n_subjects=4, n_cycles=12, random_state=0)


@pytest.fixture(scope="module")
def reference(cohort):
    groups = [(f"S{s}", k) for s, k in cohort.groups]  # string subject ids
    return learn_reference(cohort.X, cohort.U, groups, metadata={"source": "synthetic", "seed": 0})


def _subject(data, s):
    m = data.subjects == s
    return data.X[m], data.U[m], data.phases[m]


def test_generator_obeys_eq1_and_eq2(cohort):
    a = cohort.A[cohort.subjects, cohort.phases, 0, :]
    np.testing.assert_allclose((a * cohort.u_ns).sum(axis=1), 0.0, atol=1e-12)  # A N pi = 0
    np.testing.assert_allclose((a * cohort.u_ts).sum(axis=1), cohort.b, atol=1e-12)  # A A^+ b = b
    noise = cohort.U - cohort.u_ts - cohort.u_ns
    assert 0.015 < noise.std() < 0.025  # the default noise 0.02 rad/s
    np.testing.assert_allclose(
        cohort.u_ns, np.einsum("nij,nj->ni", cohort.N[cohort.subjects, cohort.phases], cohort.pi(cohort.X)), atol=1e-12
    )


def test_alg1_recovers_the_shared_policy(cohort, reference):
    assert nupe(cohort.pi(cohort.X), reference.predict(cohort.X)) < 0.01
    # per-subject nullspace motion N_sk pi_ref matches the truth, not only the pooled fit
    N = cohort.N[cohort.subjects, cohort.phases]
    assert nupe(cohort.u_ns, np.einsum("nij,nj->ni", N, reference.predict(cohort.X))) < 0.01


def test_reference_summary_variance_and_spread(cohort, reference):
    s = reference.training_summary
    assert s["subjects"] == ["S0", "S1", "S2", "S3"]
    assert len(s["groups"]) == 12 and all(g["identifiable"] for g in s["groups"])
    assert sum(g["n_samples"] for g in s["groups"]) == len(cohort.X)
    assert s["excluded"] == []
    pi = reference.predict(cohort.X)
    assert reference.variance == pytest.approx(((pi - pi.mean(axis=0)) ** 2).sum(axis=1).mean())
    assert reference.nullspace_spread.shape == (3,)
    # healthy spread is of the order of the noise (0.02 rad/s per axis), far below the policy's size
    assert np.all(reference.nullspace_spread > 0.005) and np.all(reference.nullspace_spread < 0.1)
    assert reference.n_phases == 3 and reference.phase_boundaries == (0.0, 0.5, 0.73)
    assert reference.metadata["units"] == {"x": "rad", "u": "rad/s"} and reference.metadata["seed"] == 0
    assert set(reference.baselines) == {"linear", "rbf"}
    np.testing.assert_array_equal(reference.phase_of([0.0, 0.49, 0.5, 0.8, 1.2]), [0, 0, 1, 2, 0])


def test_predict_one_matches_predict(cohort, reference):
    out = np.empty(2)
    for i in (0, 100, 2000):
        assert reference.predict_one(cohort.X[i], out) is out
        np.testing.assert_allclose(out, reference.predict(cohort.X[i : i + 1])[0], atol=1e-12)


def test_apd_separates_abnormal_and_ignores_walking_speed(reference):
    normal = make_walking_phase_data(n_subjects=2, n_cycles=10, random_state=101)
    abnormal = make_walking_phase_data(n_subjects=2, n_cycles=10, abnormal=0.3, random_state=102)
    fast = make_walking_phase_data(n_subjects=2, n_cycles=10, speed_scale=1.6, random_state=103)
    slow = make_walking_phase_data(n_subjects=2, n_cycles=10, speed_scale=0.6, random_state=104)
    apd = {
        name: [approximate_policy_difference(*_subject(d, s), reference) for s in range(2)]
        for name, d in [("normal", normal), ("abnormal", abnormal), ("fast", fast), ("slow", slow)]
    }
    assert max(apd["normal"]) < min(apd["abnormal"]) / 10
    assert max(apd["fast"] + apd["slow"]) < min(apd["abnormal"]) / 10
    # a faster walk is a large change in joint space: the direct-learning baseline sees it, APD does not
    base = reference.baselines["rbf"]
    assert np.mean([base.difference(*_subject(fast, s)[:2]) for s in range(2)]) > 2 * np.mean(
        [base.difference(*_subject(normal, s)[:2]) for s in range(2)]
    )


def test_apd_details_match_the_total_and_the_true_constraints(reference):
    d = make_walking_phase_data(n_subjects=1, n_cycles=10, random_state=7)
    res = approximate_policy_difference(d.X, d.U, d.phases, reference, return_details=True)
    assert isinstance(res, APDResult)
    assert res.n_samples == [int((d.phases == k).sum()) for k in range(3)]
    assert res.apd == pytest.approx(sum(n * p for n, p in zip(res.n_samples, res.per_phase)) / len(d.X))
    for k in range(3):
        true_theta = constraint_angle(d.N[0, k])
        assert np.degrees(angle_difference(res.theta[k], true_theta)) < 2.0
    assert res.identifiable == [True, True, True]
    assert res.apd == approximate_policy_difference(d.X, d.U, d.phases, reference)


def test_apd_with_a_missing_phase_reports_none(reference):
    d = make_walking_phase_data(n_subjects=1, n_cycles=8, random_state=8)
    m = d.phases != 1
    res = approximate_policy_difference(d.X[m], d.U[m], d.phases[m], reference, return_details=True)
    assert res.per_phase[1] is None and res.n_samples[1] == 0 and res.projections[1] is None
    assert np.isfinite(res.apd)


def test_save_load_round_trip(tmp_path, cohort, reference):
    path = reference.save(tmp_path / "ref.exo")
    loaded = ReferencePolicy.load(path)
    np.testing.assert_array_equal(loaded.predict(cohort.X), reference.predict(cohort.X))
    assert loaded.variance == reference.variance
    np.testing.assert_array_equal(loaded.nullspace_spread, reference.nullspace_spread)
    assert loaded.phase_boundaries == reference.phase_boundaries
    assert loaded.metadata == reference.metadata
    assert loaded.training_summary == json.loads(json.dumps(reference.training_summary))
    for name in ("linear", "rbf"):
        np.testing.assert_array_equal(
            loaded.baselines[name].predict(cohort.X[:50]), reference.baselines[name].predict(cohort.X[:50])
        )
        assert loaded.baselines[name].variance_ == reference.baselines[name].variance_
    x = cohort.X[3]
    np.testing.assert_array_equal(loaded.predict_one(x), reference.predict_one(x))
    assert [p.name for p in tmp_path.iterdir()] == ["ref.exo"]  # no temporary left behind


def test_truncated_foreign_and_newer_files_are_clear_errors(tmp_path, reference):
    good = reference.save(tmp_path / "ref.exo").read_bytes()
    cut = tmp_path / "cut.exo"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(InputError, match=r"cut\.exo: not a readable exoctrl reference file"):
        ReferencePolicy.load(cut)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.ones(3))
    with pytest.raises(InputError, match=r"foreign\.npz: not an exoctrl reference file \(no meta\.json"):
        ReferencePolicy.load(foreign)
    text = tmp_path / "notes.exo"
    text.write_text("hello")
    with pytest.raises(InputError, match=r"notes\.exo: not a readable"):
        ReferencePolicy.load(text)

    def rewrite(name, edit):
        src = zipfile.ZipFile(tmp_path / "ref.exo")
        dst_path = tmp_path / name
        with zipfile.ZipFile(dst_path, "w") as dst:
            for item in src.namelist():
                data = src.read(item)
                if item == "meta.json.npy":
                    arr = np.load(io.BytesIO(data))
                    meta = edit(json.loads(arr.tobytes().decode()))
                    buf = io.BytesIO()
                    np.save(buf, np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
                    data = buf.getvalue()
                dst.writestr(item, data)
        return dst_path

    newer = rewrite("newer.exo", lambda m: {**m, "format_version": FORMAT_VERSION + 1})
    newer_msg = rf"newer\.exo: written by a newer exoctrl \(format version {FORMAT_VERSION + 1}"
    with pytest.raises(InputError, match=newer_msg):
        ReferencePolicy.load(newer)
    other = rewrite("other.exo", lambda m: {**m, "format": "something-else"})
    with pytest.raises(InputError, match=r"other\.exo: not an exoctrl reference file \(format 'something-else'"):
        ReferencePolicy.load(other)
    kind = rewrite("kind.exo", lambda m: {**m, "policy": "per-subject"})
    with pytest.raises(InputError, match=r"kind\.exo: unknown policy kind 'per-subject'"):
        ReferencePolicy.load(kind)
    # a per-phase file whose arrays are the pooled policy's (no k0/...) is damaged, not a crash
    mislabelled = rewrite("mislabelled.exo", lambda m: {**m, "policy": "per-phase"})
    with pytest.raises(InputError, match=r"mislabelled\.exo: damaged reference file"):
        ReferencePolicy.load(mislabelled)
    broken = rewrite("broken.exo", lambda m: {k: v for k, v in m.items() if k != "variance"})
    with pytest.raises(InputError, match=r"broken\.exo: damaged reference file"):
        ReferencePolicy.load(broken)
    with pytest.raises(FileNotFoundError):
        ReferencePolicy.load(tmp_path / "missing.exo")


def test_learn_reference_input_errors(cohort):
    X, U, g = cohort.X, cohort.U, cohort.groups
    with pytest.raises(InputError, match=r"X and U: 4800 vs 4799 rows"):
        learn_reference(X, U[:-1], g)
    bad = X.copy()
    bad[17, 1] = np.nan
    with pytest.raises(InputError, match=r"X: non-finite value nan at row 17, column 1"):
        learn_reference(bad, U, g)
    badu = U.copy()
    badu[3, 0] = np.inf
    with pytest.raises(InputError, match=r"U: non-finite value inf at row 3"):
        learn_reference(X, badu, g)
    with pytest.raises(InputError, match=r"groups: expected shape \(4800, 2\)"):
        learn_reference(X, U, g[:, :1])
    g_bad = g.copy()
    g_bad[5, 1] = 7
    with pytest.raises(InputError, match=r"phase 7 of row 5 \(subject '0'\) is not an integer in 0..2"):
        learn_reference(X, U, g_bad)
    lonely = np.vstack([g, [[9, 0]]])
    with pytest.raises(InputError, match=r"group subject '9', phase 0: 1 sample, need at least 2"):
        learn_reference(np.vstack([X, X[:1]]), np.vstack([U, U[:1]]), lonely)
    with pytest.raises(InputError, match=r"phase_boundaries: must start at 0"):
        learn_reference(X, U, g, phase_boundaries=(0.1, 0.5))
    with pytest.raises(InputError, match=r"metadata: not JSON-serialisable"):
        learn_reference(X, U, g, metadata={"f": object()})


def test_group_errors_name_the_group():
    X = np.repeat(np.array([[0.1, 0.2]]), 50, axis=0)
    U = np.random.default_rng(0).normal(size=(50, 2))
    groups = [("P1", 2)] * 50
    with pytest.raises(InputError, match=r"X in subject 'P1', phase 2: zero variance"):
        learn_reference(X, U, groups)
    X2 = np.random.default_rng(1).normal(size=(20, 2))
    with pytest.warns(IdentifiabilityWarning):  # random u: a smaller basis, and rightly not identifiable
        ref = learn_reference(X2, U[:20], groups[:20], drop_unidentifiable=False, policy_n_basis=9)
    assert ref.training_summary["groups"][0]["n_basis"] in (4, 9)
    with pytest.raises(InputError, match=r"X in subject 'P1', phase 2: 6 samples, fewer than twice"):
        learn_reference(X2[:6], U[:6], groups[:6])
    with pytest.raises(InputError, match=r"X in subject 'P1', phase 2: 20 samples, fewer than the 36 basis"):
        learn_reference(X2, U[:20], groups[:20], n_basis=36)


def test_estimators_reject_bad_shapes():
    from exoctrl.learning import NullspaceComponent

    with pytest.raises(InputError, match=r"X: expected a 2-D array"):
        NullspaceComponent().fit(np.zeros((3, 2, 2)), np.zeros((3, 2)))
    with pytest.raises(InputError, match=r"U: a nullspace needs at least 2 action dimensions"):
        NullspaceComponent(n_basis=2).fit(np.random.default_rng(0).normal(size=(10, 2)), np.arange(10.0))
    with pytest.raises(InputError, match=r"U: not numeric"):
        DirectPolicy().fit(np.zeros((3, 2)), [["a", "b"]] * 3)
    with pytest.raises(InputError, match=r"DirectPolicy: model='tree' is invalid; expected 'linear' or 'rbf'"):
        DirectPolicy("tree").fit(np.zeros((3, 2)), np.zeros((3, 2)))


def test_apd_input_errors(reference):
    d = make_walking_phase_data(n_subjects=1, n_cycles=4, random_state=9)
    with pytest.raises(InputError, match=r"phases: value 3.0 is not an integer in 0..2"):
        approximate_policy_difference(d.X, d.U, np.full(len(d.X), 3), reference)
    with pytest.raises(InputError, match=r"phases: 5 values for 400 samples"):
        approximate_policy_difference(d.X, d.U, d.phases[:5], reference)
    with pytest.raises(InputError, match=r"3-D states and 2-D actions, the reference has 2 and 2"):
        approximate_policy_difference(np.hstack([d.X, d.X[:, :1]]), d.U, d.phases, reference)


def test_groups_without_task_variation_are_flagged_and_left_out():
    from exoctrl.learning import IdentifiabilityWarning

    healthy = make_walking_phase_data(n_subjects=3, n_cycles=8, random_state=31)
    # one walker whose speed and step length never change: b is a fixed function of x in every phase
    fixed = make_walking_phase_data(n_subjects=1, n_cycles=8, speed_spread=0.0, target_spread=0.0, random_state=32)
    X = np.vstack([healthy.X, fixed.X])
    U = np.vstack([healthy.U, fixed.U])
    groups = [(f"H{s}", k) for s, k in healthy.groups] + [("F", k) for k in fixed.phases]
    with pytest.warns(IdentifiabilityWarning, match="not identifiable in subject 'F', phase"):
        ref = learn_reference(X, U, groups)
    excluded = sorted((e["subject"], e["phase"]) for e in ref.training_summary["excluded"])
    assert excluded == [("F", 0), ("F", 1), ("F", 2)]
    assert all(g["identifiable"] for g in ref.training_summary["groups"] if g["subject"] != "F")
    assert nupe(healthy.pi(healthy.X), ref.predict(healthy.X)) < 0.01
    # kept in, the fixed walker's components (which are u itself) would bias the policy
    with pytest.warns(IdentifiabilityWarning):
        biased = learn_reference(X, U, groups, drop_unidentifiable=False)
    assert nupe(healthy.pi(healthy.X), biased.predict(healthy.X)) > nupe(healthy.pi(healthy.X), ref.predict(healthy.X))


def test_linear_baseline_recovers_a_linear_map_exactly():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(200, 2))
    M, c = np.array([[1.0, -2.0], [0.5, 3.0]]), np.array([0.1, -0.2])
    U = X @ M.T + c
    base = DirectPolicy("linear").fit(X, U)
    np.testing.assert_allclose(base.predict(X), U, atol=1e-10)
    assert base.difference(X, U) == pytest.approx(0.0, abs=1e-18)
    assert base.difference(X, U + 1.0) == pytest.approx(2.0 / base.variance_)


def test_alg1_does_not_depend_on_the_number_of_threads():
    d = make_walking_phase_data(n_subjects=2, n_cycles=6, random_state=41)
    one = learn_reference(d.X, d.U, d.groups, n_jobs=1, random_state=3)
    two = learn_reference(d.X, d.U, d.groups, n_jobs=2, random_state=3)
    np.testing.assert_array_equal(one.predict(d.X), two.predict(d.X))
    assert one.nullspace_spread.tolist() == two.nullspace_spread.tolist()
