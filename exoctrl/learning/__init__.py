"""The seed paper's learning core: nullspace policy learning (Algorithm 1), APD (Algorithm 2), baselines.

Step 1 (Eq. 5) :class:`NullspaceComponent`, Step 2 (Eq. 7) :class:`NullspacePolicy`, Algorithm 1
:func:`learn_reference` -> :class:`ReferencePolicy` (save/load), Eq. 8 :func:`estimate_projection`,
Algorithm 2 / Eq. 9 :func:`approximate_policy_difference`, Eq. 3 baselines :class:`DirectPolicy`, metrics
:func:`nupe`, :func:`ncpe`, :func:`nppe`, :func:`npe`, synthetic data with ground truth
:func:`make_walking_phase_data`, :func:`make_toy_set`.
"""

from exoctrl.learning.apd import APDResult, approximate_policy_difference
from exoctrl.learning.baselines import DirectPolicy
from exoctrl.learning.metrics import ncpe, npe, nppe, nupe
from exoctrl.learning.projection import angle_difference, constraint_angle, estimate_projection
from exoctrl.learning.rbf import RBFBasis
from exoctrl.learning.reference import FORMAT_VERSION, ReferencePolicy, learn_reference
from exoctrl.learning.step1 import IdentifiabilityWarning, NullspaceComponent, eq5_jacobian, eq5_residuals
from exoctrl.learning.step2 import NullspacePolicy, PerPhasePolicy
from exoctrl.learning.synthetic import (
    TOY_POLICIES,
    ToySet,
    WalkingPhaseData,
    WalkingPolicy,
    make_toy_set,
    make_walking_phase_data,
    nullspace_projection,
    unit_constraint,
)

__all__ = [
    "APDResult",
    "DirectPolicy",
    "FORMAT_VERSION",
    "IdentifiabilityWarning",
    "NullspaceComponent",
    "NullspacePolicy",
    "PerPhasePolicy",
    "RBFBasis",
    "ReferencePolicy",
    "TOY_POLICIES",
    "ToySet",
    "WalkingPhaseData",
    "WalkingPolicy",
    "angle_difference",
    "approximate_policy_difference",
    "constraint_angle",
    "eq5_jacobian",
    "eq5_residuals",
    "estimate_projection",
    "learn_reference",
    "make_toy_set",
    "make_walking_phase_data",
    "ncpe",
    "npe",
    "nppe",
    "nullspace_projection",
    "nupe",
    "unit_constraint",
]
