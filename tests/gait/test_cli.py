"""exoctrl learn / assess / report from the command line: one-line errors with exit 2, atomic outputs, and the
learn -> assess round trip on synthetic gait with a known perturbation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from exoctrl.cli import main
from exoctrl.gait.synthetic import SyntheticSpec, write_synthetic_csv

HEADER = "subject,trial,time,hip_flexion,knee_flexion,event\n"
FAST = ["--n-basis", "16", "--samples-per-cycle", "30"]  # keeps the default test run short


def good_rows(n: int = 300, subject: str = "S1") -> list[str]:
    import math

    rows = []
    for i in range(n):
        t = i / 100
        f = t % 1.0
        rows.append(
            f"{subject},1,{t:.2f},{20 * math.cos(2 * math.pi * f):.3f},"
            f"{5 + 55 * math.sin(math.pi * f**2.11) ** 2:.3f},{'HS' if i % 100 == 0 else ''}"
        )
    return rows


def write(tmp_path: Path, name: str, rows: list[str], header: str = HEADER) -> Path:
    path = tmp_path / name
    path.write_text(header + "\n".join(rows) + "\n")
    return path


def one_error_line(capsys, text: str | None = None) -> str:
    err = (capsys.readouterr().err if text is None else text).strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


def bad_cases(tmp_path: Path) -> dict[str, tuple[Path, list[str], str]]:
    rows = good_rows()
    cases = {
        "missing column": (
            write(tmp_path, "a.csv", [r.rsplit(",", 2)[0] for r in rows], "subject,trial,time,hip_flexion\n"),
            [],
            "missing column(s) 'knee_flexion'",
        ),
        "unknown units": (write(tmp_path, "b.csv", rows), ["--units", "grad"], "--units 'grad': unknown units"),
        "non-numeric": (
            write(tmp_path, "c.csv", rows[:5] + ["S1,1,0.05,xx,3,"] + rows[6:]),
            [],
            "row 7, column 'hip_flexion': non-numeric value 'xx'",
        ),
        "NaN gap": (
            write(tmp_path, "d.csv", rows[:5] + ["S1,1,0.05,,3,", "S1,1,0.06,nan,3,"] + rows[7:]),
            [],
            "rows 7-8, column 'hip_flexion': NaN gap",
        ),
        "time backwards": (
            write(tmp_path, "e.csv", rows[:5] + ["S1,1,0.01,1,3,"] + rows[6:]),
            [],
            "row 7, column 'time': subject 'S1' trial '1': time goes backwards",
        ),
        "one heel strike": (
            write(tmp_path, "f.csv", [r.replace(",HS", ",") for r in rows[:150]]),
            [],
            "fewer than two heel strikes",
        ),
        "unknown type": (write(tmp_path, "g.trc", rows), [], "unknown file type '.trc'"),
    }
    return cases


@pytest.mark.parametrize(
    "case",
    ["missing column", "unknown units", "non-numeric", "NaN gap", "time backwards", "one heel strike", "unknown type"],
)
def test_learn_bad_input_exit_2_one_line(tmp_path, capsys, case):
    path, extra, expected = bad_cases(tmp_path)[case]
    out = tmp_path / "ref.exo"
    code = main(["learn", str(path), "-o", str(out), *extra])
    line = one_error_line(capsys)
    assert code == 2
    assert expected in line and (case == "unknown units" or path.name in line), line
    assert not out.exists()


def test_bad_phases_and_n_basis(tmp_path, capsys):
    path = write(tmp_path, "ok.csv", good_rows())
    assert main(["learn", str(path), "-o", str(tmp_path / "r.exo"), "--phases", "0,0.8,0.5"]) == 2
    assert "increase strictly" in one_error_line(capsys)
    assert main(["learn", str(path), "-o", str(tmp_path / "r.exo"), "--n-basis", "many"]) == 2
    assert "--n-basis 'many'" in one_error_line(capsys)


@pytest.fixture(scope="module")
def cohort(tmp_path_factory) -> dict[str, Path]:
    """Synthetic cohort: 5 subjects walking normally for training; a new draw of 7 subjects (other embodiment
    offsets, other noise) walking normally and with a known perturbation (shank-mass-like, see synthetic.py)."""
    folder = tmp_path_factory.mktemp("cohort")
    train, test = folder / "train.csv", folder / "test.csv"
    write_synthetic_csv(train, SyntheticSpec(subjects=5, cadences=(93.0, 119.0, 140.0), cycles=6, seed=1))
    write_synthetic_csv(
        test,
        SyntheticSpec(subjects=7, cadences=(93.0, 119.0, 140.0), cycles=6, conditions=("normal", "abnormal"), seed=2),
    )
    lines = test.read_text().splitlines()
    two = folder / "two.csv"  # S6 and S7 only, for the figures
    two.write_text("\n".join([lines[0]] + [r for r in lines[1:] if r.startswith(("S6,", "S7,"))]) + "\n")
    ref = folder / "ref.exo"
    assert main(["learn", str(train), "-o", str(ref), "--json", *FAST]) == 0
    return {"train": train, "test": test, "two": two, "ref": ref, "folder": folder}


def test_learn_json_summary(cohort, capsys):
    out = cohort["folder"] / "ref2.exo"
    assert main(["learn", str(cohort["train"]), "-o", str(out), "--json", *FAST]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["subjects"] == ["S1", "S2", "S3", "S4", "S5"]
    assert summary["cycles"] == 5 * 3 * 6 and summary["samples"] == 5 * 3 * 6 * 30
    assert len(summary["samples_per_phase"]) == 3
    assert summary["apd_threshold"] > 0 and out.is_file()


def test_assess_round_trip_normal_below_abnormal(cohort, capsys):
    assert main(["assess", str(cohort["test"]), "--reference", str(cohort["ref"]), "--json", *FAST]) == 0
    rows = json.loads(capsys.readouterr().out)["subjects"]
    assert {(r["subject"], r["condition"]) for r in rows} == {
        (f"S{i}", c) for i in range(1, 8) for c in ("normal", "abnormal")
    }
    for r in rows:
        assert set(r) == {
            "subject",
            "condition",
            "apd",
            "apd_per_phase",
            "theta",
            "baselines",
            "abnormal",
            "score",
            "threshold",
            "gps",
            "gps_shape",
            "gvs",
            "out_of_support",
            "apd_in_support",
            "apd_per_side",
            "constraints",
            "evidence",
        }
        assert r["constraints"] == ["kinematic"] * 3 and set(r["gvs"]) == {"hip_l", "knee_l", "hip_r", "knee_r"}
        assert set(r["baselines"]) == {"linear", "rbf"} and len(r["apd_per_phase"]) == len(r["theta"]) == 3
    # New subjects (other embodiments and noise): every verdict right, every abnormal row above every normal one
    for key in ("apd", "score"):
        normal = [r[key] for r in rows if r["condition"] == "normal"]
        abnormal = [r[key] for r in rows if r["condition"] == "abnormal"]
        assert max(normal) < min(abnormal), (key, normal, abnormal)
    assert all(r["abnormal"] == (r["condition"] == "abnormal") for r in rows)


def test_per_phase_reference_through_learn_and_assess(cohort, tmp_path, capsys):
    """``learn --policy per-phase`` writes a reference with one pi_k per phase; ``assess`` scores with it and still
    ranks every perturbed subject above every normal one; a bad ``--policy`` is exit 2."""
    from exoctrl.learning import ReferencePolicy

    out = tmp_path / "pp.exo"
    assert main(["learn", str(cohort["train"]), "-o", str(out), "--policy", "per-phase", *FAST]) == 0
    ref = ReferencePolicy.load(out)
    assert ref.per_phase and len(ref.policy.policies_) == 3
    capsys.readouterr()
    assert main(["assess", str(cohort["test"]), "--reference", str(out), "--json", *FAST]) == 0
    rows = json.loads(capsys.readouterr().out)["subjects"]
    normal = [r["apd"] for r in rows if r["condition"] == "normal"]
    abnormal = [r["apd"] for r in rows if r["condition"] == "abnormal"]
    assert max(normal) < min(abnormal), (normal, abnormal)
    with pytest.raises(SystemExit) as exc:
        main(["learn", str(cohort["train"]), "-o", str(tmp_path / "x.exo"), "--policy", "both"])
    assert exc.value.code == 2 and not (tmp_path / "x.exo").exists()


def test_assess_keeps_going_past_a_bad_file(cohort, tmp_path, capsys):
    bad = write(tmp_path, "bad.csv", ["S9,1,0.0,1,2,", "S9,1,0.01,zz,2,"])
    code = main(["assess", str(bad), str(cohort["test"]), "--reference", str(cohort["ref"]), "--json", *FAST])
    captured = capsys.readouterr()
    assert code == 2
    errors = [line for line in captured.err.splitlines() if ": error: " in line]
    assert len(errors) == 1 and "bad.csv: row 3, column 'hip_flexion'" in errors[0]
    assert len(json.loads(captured.out)["subjects"]) == 14
    assert main(["assess", str(bad), str(cohort["test"]), "--reference", str(cohort["ref"]), "--strict"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "bad.csv" in one_error_line(capsys, captured.err)


def test_assess_corrupt_reference_is_one_line(cohort, tmp_path, capsys):
    broken = tmp_path / "broken.exo"
    broken.write_bytes(cohort["ref"].read_bytes()[:100])
    assert main(["assess", str(cohort["test"]), "--reference", str(broken)]) == 2
    assert "broken.exo" in one_error_line(capsys)


def test_report_writes_pngs(cohort, tmp_path, capsys):
    out = tmp_path / "figs"
    assert main(["report", str(cohort["two"]), "--reference", str(cohort["ref"]), "-o", str(out), *FAST]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "apd_bars.png",
        "apd_speed.png",
        "curves_S6.png",
        "curves_S7.png",
        "cyclogram_S6.png",
        "cyclogram_S7.png",
        "map_S6.png",
        "map_S7.png",
    ]
    for p in out.iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_segment_lengths_and_normative_file_are_one_line(cohort, tmp_path, capsys):
    header = "subject,trial,time,hip_flexion,knee_flexion,event,thigh_length,shank_length\n"
    rows = [r + ",0.40,0.10" for r in good_rows()]  # thigh/shank ratio 4: impossible
    bad = write(tmp_path, "legs.csv", rows, header)
    assert main(["learn", str(bad), "-o", str(tmp_path / "r.exo")]) == 2
    line = one_error_line(capsys)
    assert "legs.csv" in line and "thigh_length / shank_length" in line
    wrong = tmp_path / "norm.gcd"
    wrong.write_text("!HipFlexExt\n1 2\n3 4\n")  # no KneeFlexExt
    assert main(["assess", str(cohort["test"]), "--reference", str(cohort["ref"]), "--normative", str(wrong)]) == 2
    line = one_error_line(capsys)
    assert "norm.gcd" in line and "KneeFlexExt" in line


def test_older_reference_loads_and_says_what_it_lacks(cohort, tmp_path, capsys):
    import io
    import zipfile

    old = tmp_path / "v1.exo"
    with zipfile.ZipFile(io.BytesIO(cohort["ref"].read_bytes())) as zin, zipfile.ZipFile(old, "w") as zout:
        for item in zin.namelist():
            data = zin.read(item)
            if item == "meta.json.npy":
                meta_arr = np.load(io.BytesIO(data))
                meta = json.loads(meta_arr.tobytes().decode())
                meta["format_version"] = 1
                for key in ("score", "normative"):
                    meta["metadata"].pop(key, None)
                buf = io.BytesIO()
                np.save(buf, np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
                data = buf.getvalue()
            if not item.startswith("support/"):
                zout.writestr(item, data)
    assert main(["assess", str(cohort["test"]), "--reference", str(old), "--json", *FAST]) == 0
    captured = capsys.readouterr()
    assert "older reference file without support" in captured.err
    rows = json.loads(captured.out)["subjects"]
    assert all(r["out_of_support"] is None and r["gps"] is None for r in rows)


def test_every_schreiber_window_gets_a_row(shared_data, tmp_path, capsys):
    """One IK step window per trial (Schreiber 2019): learn on NONAN, assess all 36 windows, no refusal."""
    ref = tmp_path / "nonan.exo"
    assert main(["learn", str(shared_data / "nonan-gaitprint"), "-o", str(ref), "--json"]) == 0
    capsys.readouterr()
    folder = shared_data / "schreiber2019"
    files = sorted(str(p) for p in folder.glob("*_ik.mot"))
    assert (
        main(["assess", *files, "--events", str(folder / "events_from_c3d.csv"), "--reference", str(ref), "--json"])
        == 0
    )
    rows = json.loads(capsys.readouterr().out)["subjects"]
    assert len(rows) == 36 and all(r["score"] is not None and r["gps"] is not None for r in rows)
    assert all(r["evidence"]["cycle_coverage"] < 0.95 for r in rows)  # the warning's case: partial windows


def test_side_learns_one_leg_and_assesses_the_other(shared_data, tmp_path, capsys):
    """The sound-side assessment with the standard commands: learn a person's right leg, assess the left (NONAN).

    Only the chosen leg's samples reach each step: the reference holds the right leg's samples alone, and the
    assessment of the left has no right-side APD or GVS. (That a one-sided perturbation raises this score is
    ``tests/bench/test_real_data_sound_side.py``.)"""
    walk = shared_data / "nonan-gaitprint" / "gaitprint_young_200Hz_with_pelvis.csv"
    both, right = tmp_path / "both.exo", tmp_path / "right.exo"
    assert main(["learn", str(walk), "-o", str(both), "--json"]) == 0
    n_both = json.loads(capsys.readouterr().out)["samples"]
    assert main(["learn", str(walk), "--side", "right", "-o", str(right), "--json"]) == 0
    n_right = json.loads(capsys.readouterr().out)["samples"]
    assert 0.4 * n_both < n_right < 0.6 * n_both  # one of two legs
    assert main(["assess", str(walk), "--reference", str(right), "--side", "left", "--json"]) == 0
    out = capsys.readouterr()
    assert "learnt from one person" in out.err  # its verdict is not calibrated for a healthy leg's asymmetry
    (row,) = json.loads(out.out)["subjects"]
    assert row["apd_per_side"]["r"] is None and row["apd_per_side"]["l"] == row["apd"]
    assert row["gvs"]["hip_r"] is None and row["gvs"]["hip_l"] is not None
    assert main(["assess", str(walk), "--reference", str(right), "--side", "middle"]) == 2
    err = capsys.readouterr().err
    assert "--side 'middle'" in err and err.count("\n") == 1


def _shifted_csv(src: Path, dst: Path, subject: str, hip: float, knee: float, condition: str = "normal") -> Path:
    """``subject``'s ``condition`` rows of ``src``, with constant offsets (deg) added: a sensor that was not zeroed."""
    lines = src.read_text().splitlines()
    head = lines[0].split(",")
    h, k, c = head.index("hip_flexion"), head.index("knee_flexion"), head.index("condition")
    out = [lines[0]]
    for line in lines[1:]:
        f = line.split(",")
        if f[0] == subject and f[c] == condition:
            f[h], f[k] = f"{float(f[h]) + hip:.3f}", f"{float(f[k]) + knee:.3f}"
            out.append(",".join(f))
    dst.write_text("\n".join(out) + "\n")
    return dst


def test_offsets_align_removes_a_static_sensor_offset(cohort, tmp_path, capsys):
    """Ground truth: the same walk with a known constant offset on both joints (hip +8, knee -6 deg).

    Kept, the offset raises APD; aligned, the walk scores what it scores without the offset, and a real change of
    the motion's shape (the synthetic abnormal walk) still scores above it."""

    def apd(csv: Path, offsets: str) -> float:
        assert main(["assess", str(csv), "--reference", str(cohort["ref"]), "--offsets", offsets, "--json", *FAST]) == 0
        printed = capsys.readouterr()
        assert "learnt from one person" not in printed.err  # five training subjects
        out = json.loads(printed.out)
        assert out["offsets"] == offsets  # said in the output
        (row,) = out["subjects"]
        return row["apd"]

    plain = _shifted_csv(cohort["test"], tmp_path / "plain.csv", "S6", 0.0, 0.0)
    offset = _shifted_csv(cohort["test"], tmp_path / "offset.csv", "S6", 8.0, -6.0)
    abnormal = _shifted_csv(cohort["test"], tmp_path / "abnormal.csv", "S6", 8.0, -6.0, condition="abnormal")
    assert apd(offset, "keep") > 1.5 * apd(plain, "keep")
    aligned = apd(offset, "align")
    assert aligned == pytest.approx(apd(plain, "align"), rel=1e-6)
    assert apd(abnormal, "align") > 2 * aligned


def test_offsets_align_bad_input(cohort, tmp_path, capsys):
    """An unknown choice, and a reference without the training mean (an older file), are one line with exit 2."""
    from exoctrl.learning import ReferencePolicy

    with pytest.raises(SystemExit) as stop:
        main(["assess", str(cohort["test"]), "--reference", str(cohort["ref"]), "--offsets", "zero"])
    assert stop.value.code == 2 and "--offsets" in capsys.readouterr().err
    old = ReferencePolicy.load(cohort["ref"])
    del old.training_summary["state_curve"]
    old.save(tmp_path / "old.exo")
    assert main(["assess", str(cohort["test"]), "--reference", str(tmp_path / "old.exo"), "--offsets", "align"]) == 2
    line = one_error_line(capsys)
    assert "old.exo" in line and "--offsets align" in line
