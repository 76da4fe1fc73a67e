"""One module per ``exoctrl`` subcommand (``HELP``, ``configure(parser)``, ``run(args) -> int``)."""

from __future__ import annotations

import argparse

# the simulated patients' healthy policies (sim.patient.POLICIES, default first), named here so that building the
# parser does not import the simulator
PATIENT_POLICIES = ("template", "limit-cycle")


def add_patient_policy(parser: argparse.ArgumentParser, flag: str = "--policy") -> None:
    """Add the option choosing the simulated patients' healthy policy (``sim.patient``), default ``template``."""
    parser.add_argument(
        flag,
        choices=PATIENT_POLICIES,
        default=PATIENT_POLICIES[0],
        help="the simulated patients' healthy policy (sim.patient): template (default) or limit-cycle (experimental)",
    )
