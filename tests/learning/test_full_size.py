"""Full-size checks of the issue's targets over many seeds (slow; `pytest -m slow`). The benchmark
`exoctrl bench learning` measures the same sets and also times them."""

import numpy as np
import pytest

from exoctrl.learning import (
    NullspaceComponent,
    NullspacePolicy,
    approximate_policy_difference,
    constraint_angle,
    learn_reference,
    make_toy_set,
    make_walking_phase_data,
    nupe,
)

pytestmark = pytest.mark.slow
SEEDS = range(2000, 2020)  # not the development seeds 0-19


@pytest.mark.parametrize("policy", ["linear", "limit-cycle", "point-attractor"])
def test_step1_targets_over_20_seeds(policy):
    errors = []
    for seed in SEEDS:
        train = make_toy_set(500, policy=policy, random_state=seed)
        test = make_toy_set(500, policy=policy, random_state=seed + 1, theta=constraint_angle(train.N[0]))
        comp = NullspaceComponent(random_state=seed).fit(train.X, train.U)
        errors.append(nupe(test.u_ns, comp.predict(test.X)))
    assert np.median(errors) <= 0.01
    assert np.mean(np.array(errors) > 0.05) < 0.02


def test_step2_target_over_20_seeds():
    errors = []
    for seed in SEEDS:
        train = make_toy_set(500, constraint="per-point", random_state=seed)
        test = make_toy_set(500, constraint="per-point", random_state=seed + 1)
        pred = NullspacePolicy(n_basis=100, random_state=seed).fit(train.X, train.U).predict(test.X)
        errors.append(nupe(test.pi(test.X), pred))
    assert np.median(errors) <= 0.005


def test_apd_separates_held_out_cohort():
    train = make_walking_phase_data(n_subjects=7, n_cycles=30, random_state=2100)
    ref = learn_reference(train.X, train.U, train.groups)
    rng = np.random.default_rng(2101)
    scores = {}
    for label, perturbation in (("normal", 0.0), ("abnormal", 0.2)):
        scores[label] = []
        for i in range(10):
            d = make_walking_phase_data(
                n_subjects=1,
                n_cycles=10,
                abnormal=perturbation,
                speed_scale=rng.uniform(0.6, 1.6),
                random_state=2200 + 20 * i + len(scores),
            )
            scores[label].append(approximate_policy_difference(d.X, d.U, d.phases, ref))
    a, n = np.array(scores["abnormal"])[:, None], np.array(scores["normal"])[None, :]
    assert np.mean((a > n) + 0.5 * (a == n)) >= 0.95
