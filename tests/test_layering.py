"""The device library never needs the simulator: only exoctrl/commands and exoctrl/bench may import
exoctrl.sim (the sim/ folder, installed as exoctrl.sim)."""

import re
from pathlib import Path

import exoctrl

IMPORT_SIM = re.compile(r"^\s*(from\s+(exoctrl\.)?sim(\.|\s)|import\s+(exoctrl\.)?sim(\.|\s|$))", re.MULTILINE)


def test_no_sim_import_in_the_device_library():
    root = Path(exoctrl.__file__).parent
    offenders = [
        str(p.relative_to(root))
        for p in root.rglob("*.py")
        if p.relative_to(root).parts[0] not in ("commands", "bench") and IMPORT_SIM.search(p.read_text())
    ]
    assert offenders == []
