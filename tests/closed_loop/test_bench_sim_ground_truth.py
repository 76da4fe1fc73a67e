import json
import subprocess
import sys


def test_bench_sim_ground_truth_prints_its_keys():
    proc = subprocess.run([sys.executable, "-m", "exoctrl.cli", "bench", "sim-ground-truth", "--quick", "--json"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert {"calibration", "step1", "step1_median_nupe", "pi_error", "reference", "settings"} <= set(r)
    assert len(r["step1"]) == 3 and all(row["n"] > 100 for row in r["step1"])
    assert set(r["pi_error"]) == {"93", "119", "140"}
    assert {len(v) for v in r["calibration"].values()} == {6}
