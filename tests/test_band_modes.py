"""Modes of a large closed loop: shift-invert Arnoldi on the sparse descriptor system finds
every mode within its reach of the band, with the dense analysis's eigenvalues, multiplicities
and participation factors (checked on cases small enough for both)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

import eagc.modes as modes_module
from eagc.modes import modes
from plant_sim.phasor import with_network
from topology import load_case

BAND_HZ = 3.0


def _count(values: np.ndarray, x: complex) -> int:
    return int(np.sum(np.abs(values - x) <= 1e-7 * max(1.0, abs(x))))


@pytest.mark.parametrize("name", ["ieee39", "kundur_two_area"])
@pytest.mark.parametrize("network", ["dynamic", "phasor"])
def test_band_modes_are_the_dense_modes_within_reach(name, network):
    case = with_network(load_case(name), network)
    dense = modes(case, "eagc")
    band = modes(case, "eagc", max_hz=BAND_HZ, dense_states=10)  # forced: the sparse path
    assert dense.complete and not band.complete
    # a mode within 1e-6 of a reach's edge may fall either side of it
    near = dense.eigenvalues[[band.within_reach(x) for x in dense.eigenvalues]]
    edge = [x for x in near if min(abs(abs(band.shifts - x) - band.reaches).min(),
                                   abs(abs(band.shifts - np.conj(x)) - band.reaches).min())
            < 1e-6 * max(1.0, abs(x))]
    assert len(near) - len(edge) >= 20
    for x in near:  # every mode within reach, as often as it is repeated (identical units)
        if all(abs(x - y) > 1e-6 * max(1.0, abs(x)) for y in edge):
            assert _count(band.eigenvalues, x) == _count(near, x), x
    for x in band.eigenvalues:  # and nothing that is not a mode
        assert np.min(np.abs(dense.eigenvalues - x)) <= 1e-7 * max(1.0, abs(x)), x
    # participation of the least damped electromechanical mode, state by state
    em = np.flatnonzero((dense.freq_hz > 0.5) & (dense.freq_hz < BAND_HZ))
    k = em[np.argmin(dense.damping[em])]
    j = int(np.argmin(np.abs(band.eigenvalues - dense.eigenvalues[k])))
    assert band.state_names == dense.state_names
    assert np.allclose(band.participation[:, j], dense.participation[:, k], atol=1e-6)
    assert band.top_states(j, 2)[0][0] == dense.top_states(k, 2)[0][0]


def test_modes_of_a_large_closed_loop_say_they_are_the_band(monkeypatch, capsys):
    from eagc.verbs import modes as verb

    monkeypatch.setattr(modes_module, "DENSE_STATES", 10)  # five_bus counts as large
    parser_args = ["five_bus", "--control", "eagc", "--max-hz", "3"]
    p = argparse.ArgumentParser()
    verb.add_arguments(p)
    assert verb.main(p.parse_args(parser_args)) == 0
    out = capsys.readouterr().out
    assert "a large closed loop" in out and "0-3 Hz" in out
    assert verb.main(p.parse_args([*parser_args, "--json"])) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["every_mode"] is False and data["modes_found"] < data["n_states"]
    assert data["zero_eigenvalues"] == 1  # the angle reference, found next to the shift at 0


def test_a_band_not_searchable_is_one_line_and_exit_2(monkeypatch):
    import subprocess
    import sys

    from eagc.errors import UsageError
    from eagc.verbs import modes as verb

    for bad in ("nan", "-1", "0"):
        res = subprocess.run([sys.executable, "-m", "eagc.cli", "modes", "five_bus",
                              "--max-hz", bad], capture_output=True, text=True, timeout=120)
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(lines) == 1 and "--max-hz" in lines[0], res.stderr
    monkeypatch.setattr(modes_module, "DENSE_STATES", 10)  # five_bus counts as large
    p = argparse.ArgumentParser()
    verb.add_arguments(p)
    with pytest.raises(UsageError, match="at most 100 Hz"):
        verb.main(p.parse_args(["five_bus", "--max-hz", "500"]))
