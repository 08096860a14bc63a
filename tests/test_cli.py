"""The eagc command end to end, as a user runs it (real subprocesses)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

REQUIRED_KEYS = {"case", "control", "duration_s", "freq_dev_final_hz", "freq_dev_peak_hz",
                 "osc_rms_mhz", "ace_final_mw", "tie_dev_final_mw", "gen_share", "control_cost", "z"}


def eagc(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "eagc.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_simulate_writes_summary_trajectories_and_figure(tmp_path):
    out = tmp_path / "run"
    res = eagc("simulate", "five_bus", "--control", "agc", "--duration", "6", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "simulate five_bus agc" in res.stderr  # progress was shown
    s = json.loads((out / "summary.json").read_text())
    assert REQUIRED_KEYS <= set(s)
    assert set(s["freq_dev_final_hz"]) == {"G1", "G2", "G4", "G5"}
    assert set(s["z"]) == {"component", "area", "system"}
    tr = np.load(out / "trajectories.npz")
    assert tr["omega"].shape == (301, 4) and tr["t"][-1] == 6.0
    assert (out / "frequency.png").stat().st_size > 10_000
    # the summary is what the trajectories say
    f_final = (tr["omega"][-100:].mean(axis=0) - 1) * 60.0
    assert np.allclose(list(s["freq_dev_final_hz"].values()), f_final)
    # a second run into the same directory is refused and leaves the first intact
    before = (out / "summary.json").read_bytes()
    again = eagc("simulate", "five_bus", "--duration", "2", "--out", str(out))
    assert again.returncode == 2 and "already holds a run" in again.stderr
    assert (out / "summary.json").read_bytes() == before


def test_modes_json_reports_one_zero_eigenvalue():
    res = eagc("modes", "five_bus", "--control", "eagc", "--json")
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    assert data["zero_eigenvalues"] == 1 and data["max_real_nonzero"] < 0
    em = [m for m in data["modes"] if 2.0 < m["freq_hz"] < 5.0]
    assert em and all(m["states"] for m in em)
    text = eagc("modes", "five_bus", "--control", "primary")
    assert text.returncode == 0 and "1 zero eigenvalue" in text.stdout


def test_bad_duration_is_one_line_exit_2(tmp_path):
    res = eagc("simulate", "five_bus", "--duration", "-3", "--out", str(tmp_path / "x"))
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "eagc simulate: error: --duration must be at least 1 s (got -3.0): the metrics "
        "need that much of a run"]


def test_unusable_profile_folder_is_one_line_exit_2_before_any_process(tmp_path):
    """EAGC_PROFILE_DIR under a file: the run refuses at once, naming the variable, instead
    of every process failing at its end with the run's work done."""
    import os

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    res = subprocess.run([sys.executable, "-m", "eagc.cli", "run", "five_bus", "--duration", "1",
                          "--out", str(tmp_path / "run")], capture_output=True, text=True,
                         env={**os.environ, "EAGC_PROFILE_DIR": str(blocker / "profiles")},
                         timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        f"eagc run: error: EAGC_PROFILE_DIR={blocker / 'profiles'}: Not a directory"]
    assert not (tmp_path / "run").exists()
