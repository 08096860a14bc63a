"""The demo end to end at reduced duration: distributed runs, figures, a table equal to the
recordings' reports."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

EAGC = [sys.executable, "-m", "eagc.cli"]


def test_demo_writes_figures_and_a_table_the_recordings_confirm(tmp_path):
    out = tmp_path / "demo"
    res = subprocess.run([*EAGC, "demo", "--duration", "8", "--out", str(out)], capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    for name in ("fig2a_primary.png", "fig2b_agc.png", "fig3_eagc.png", "comparison.png",
                 "modes.png"):
        assert (out / name).stat().st_size > 20_000, name
    assert "figures:" in res.stdout and "recordings:" in res.stdout
    assert "run five_bus eagc lockstep" in res.stderr  # progress of the distributed runs
    table = json.loads((out / "comparison.json").read_text())
    md = (out / "comparison.md").read_text()
    assert set(table) == {"primary", "agc", "eagc"}
    for ctl, row in table.items():
        rep = subprocess.run([*EAGC, "report", str(out / ctl / "run.mcap"), "--json"],
                             capture_output=True, text=True, timeout=120)
        assert rep.returncode == 0, rep.stderr
        s = json.loads(rep.stdout)
        assert s["control"] == ctl and s["messages"]["complete"]
        assert row["freq_dev_final_mhz"] == pytest.approx(
            {g: 1e3 * v for g, v in s["freq_dev_final_hz"].items()}, abs=0, rel=1e-15)
        assert row["osc_rms_mhz"] == s["osc_rms_mhz"]
        assert row["ace_final_mw"] == s["ace_final_mw"]
        assert row["tie_dev_final_mw"] == s["tie_dev_final_mw"]
        assert row["control_cost"] == s["control_cost"]
        assert row["messages"] == s["messages"]["recorded"]
        assert f"| {ctl} | " in md
    assert table["primary"]["control_messages"] == 0
    assert 0 < table["agc"]["control_bytes_per_s"] < table["eagc"]["control_bytes_per_s"]
    assert table["eagc"]["control_bytes_per_s"] < table["eagc"]["centralized_bytes_per_s"]
