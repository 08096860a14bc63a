"""The distributed runtime on loopback: real Zenoh sessions, real processes, real MCAP files."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from eagc.simulate import simulate
from recordings.mcapio import iter_messages
from recordings.trajectory import trajectories
from topology import load_case
from wire.transport import free_tcp_endpoint, open_router

EAGC = [sys.executable, "-m", "eagc.cli"]


def eagc_run(*args, timeout=240):
    return subprocess.run([*EAGC, "run", *args], capture_output=True, text=True, timeout=timeout)


def recorded(path: Path):
    return [(k, d) for k, d, *_ in iter_messages(path)]


def per_channel(messages, run_id: str):
    out = defaultdict(list)
    for k, d in messages:
        out[k.replace(f"/{run_id}/", "/RUN/")].append(d)
    return out


@pytest.mark.parametrize("control,duration,hosts", [("eagc", 60.0, None), ("agc", 30.0, None),
                                                    ("eagc", 20.0, "per-area"),
                                                    ("agc", 20.0, "3")])
def test_lockstep_equals_monolithic(tmp_path, control, duration, hosts):
    """Also with the agents on hosts (one per area; three generator agents per host)."""
    res = eagc_run("five_bus", "--control", control, "--duration", str(duration),
                   "--out", str(tmp_path), "--quiet", *(("--hosts", hosts) if hosts else ()))
    assert res.returncode == 0, res.stderr
    case = load_case("five_bus")
    dist = trajectories(case, recorded(tmp_path / "run.mcap"))
    mono = simulate(case, control, duration).traj
    assert dist["omega"].shape == mono["omega"].shape
    assert np.max(np.abs(dist["omega"] - mono["omega"])) <= 1e-9
    for key in ("p_e", "u", "v_cmd", "z_r", "z_s", "tie_export", "ace", "energy_residual"):
        assert np.max(np.abs(dist[key] - mono[key])) <= 1e-9, key
    area_ticks = np.arange(0, len(mono["t"]), 5)  # z_c travels at the area period
    assert np.max(np.abs(dist["z_c"][area_ticks] - mono["z_c"][area_ticks])) <= 1e-9
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary) >= {"freq_dev_final_hz", "osc_rms_mhz", "ace_final_mw", "z", "gen_share"}
    # the recorder built it from the messages as it wrote them; reading the file back gives
    # the same numbers (and the recording carries it)
    from recordings.report import load_run, recorded_summary, run_summary

    from_file = run_summary(load_run(tmp_path / "run.mcap"))
    summary.pop("wall_s")
    assert summary == json.loads(json.dumps(from_file))
    assert recorded_summary(tmp_path / "run.mcap") == summary
    assert summary["messages"]["complete"] and summary["messages"]["lost"] == 0


def test_lockstep_equals_monolithic_with_the_phasor_network(tmp_path):
    """The plant process runs the same phasor core as ``eagc simulate`` (network set by a
    scenario's [control] table)."""
    scen = tmp_path / "phasor.toml"
    scen.write_text('[control]\nnetwork = "phasor"\n')
    res = eagc_run("five_bus", "--control", "eagc", "--duration", "10", "--scenario", str(scen),
                   "--out", str(tmp_path / "run"), "--quiet")
    assert res.returncode == 0, res.stderr
    case = load_case("five_bus", str(scen))
    assert case.control["network"] == "phasor"
    dist = trajectories(case, recorded(tmp_path / "run" / "run.mcap"))
    mono = simulate(case, "eagc", 10.0).traj
    assert np.max(np.abs(mono["omega"] - 1.0)) > 1e-4  # the load step moved it
    for key in ("omega", "p_e", "u", "v_cmd", "z_r", "tie_export", "energy_residual"):
        assert np.array_equal(dist[key], mono[key]), key


def test_two_lockstep_runs_record_identical_bytes(tmp_path):
    runs = []
    for name in ("a", "b"):
        res = eagc_run("five_bus", "--control", "eagc", "--duration", "10", "--run-id",
                       f"det-{name}", "--out", str(tmp_path / name), "--quiet")
        assert res.returncode == 0, res.stderr
        runs.append(per_channel(recorded(tmp_path / name / "run.mcap"), f"det-{name}"))
    a, b = runs
    assert set(a) == set(b) and len(a) >= 20
    for channel in a:
        assert a[channel] == b[channel], channel  # same payloads, same order
    assert sum(len(v) for v in a.values()) > 5000


def test_realtime_run_completes_and_regulates(tmp_path):
    t0 = time.monotonic()
    res = eagc_run("five_bus", "--control", "eagc", "--clock", "realtime", "--speed", "1",
                   "--duration", "10", "--out", str(tmp_path), "--quiet",
                   "--latency-log", str(tmp_path / "latency.json"))
    wall = time.monotonic() - t0
    assert res.returncode == 0, res.stderr
    assert wall >= 10.0  # paced by the wall clock
    s = json.loads((tmp_path / "summary.json").read_text())
    df = np.array(list(s["freq_dev_final_hz"].values()))
    assert s["samples"] >= 450
    # primary control alone would sit near -194 mHz; E-AGC has pulled it close to 0 by 10 s
    assert np.all(np.abs(df) < 10e-3)
    # one latency per generator and tick, each from that generator's own meas(k): positive,
    # and within the tick (the plant waits at most until it must integrate)
    lat = np.array(json.loads((tmp_path / "latency.json").read_text())["samples"])
    n_gens, n_ticks = load_case("five_bus").gens.n, 500
    assert n_gens * (n_ticks - 5) <= len(lat) <= n_gens * n_ticks
    assert lat.min() > 0 and np.median(lat) < 20e3
    # the recording keeps each message's Zenoh timestamp from its sender (publish time),
    # which precedes the recorder's receive time (log time)
    in_flight = np.array([log - pub for _, _, log, pub, _ in iter_messages(tmp_path / "run.mcap")])
    assert len(in_flight) > 5000 and in_flight.min() > 0 and np.median(in_flight) < 1e9


class _Lines:
    """Collect a child's stderr lines with their arrival time, in a thread."""

    def __init__(self, proc):
        self.lines: list[tuple[float, str]] = []
        self._t = threading.Thread(target=self._read, args=(proc.stderr,), daemon=True)
        self._t.start()

    def _read(self, stream):
        for line in stream:
            self.lines.append((time.time(), line.rstrip()))

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.time() + timeout
        while time.time() < deadline:
            for _, line in list(self.lines):
                m = re.search(pattern, line)
                if m:
                    return m
            time.sleep(0.02)
        raise AssertionError(f"no line matching {pattern!r}; got:\n" +
                             "\n".join(line for _, line in self.lines))


def test_killed_generator_agent_is_seen_within_100_ms(tmp_path):
    proc = subprocess.Popen([*EAGC, "run", "five_bus", "--clock", "realtime", "--duration", "60",
                             "--out", str(tmp_path)], stderr=subprocess.PIPE, text=True)
    try:
        out = _Lines(proc)
        pid = int(out.wait_for(r"started gen/G1 \(pid (\d+)\)", 60).group(1))
        out.wait_for(r"run five_bus eagc realtime:\s+[1-9]", 60)  # running
        t_kill = time.time()
        os.kill(pid, signal.SIGKILL)
        area = float(out.wait_for(r"area/1: lost gen/G1 at ([\d.]+)", 10).group(1))
        launcher = float(out.wait_for(r"eagc run: lost gen/G1 at t = [\d.]+ s simulated "
                                      r"\(wall clock ([\d.]+)\)", 10).group(1))
        assert area - t_kill < 0.1
        assert launcher - t_kill < 0.1
        out.wait_for(r"process gen/G1 died at t = [\d.]+ s simulated \(exit code -9, SIGKILL\)",
                     10)
        assert proc.wait(30) == 1
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in "\n".join(line for _, line in out.lines)


def test_concurrent_runs_on_one_router_stay_apart(tmp_path):
    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    try:
        procs = {rid: subprocess.Popen(
            [*EAGC, "run", "five_bus", "--control", ctl, "--duration", "5", "--connect", endpoint,
             "--run-id", rid, "--out", str(tmp_path / rid), "--quiet"],
            stderr=subprocess.PIPE, text=True) for rid, ctl in (("left", "eagc"), ("right", "agc"))}
        for p in procs.values():
            _, err = p.communicate(timeout=240)
            assert p.returncode == 0, err
    finally:
        router.close()
    case = load_case("five_bus")
    for rid, ctl in (("left", "eagc"), ("right", "agc")):
        msgs = recorded(tmp_path / rid / "run.mcap")
        assert msgs and all(k.startswith(f"eagc/{rid}/") for k, _ in msgs)
        dist = trajectories(case, msgs)
        mono = simulate(case, ctl, 5.0).traj
        assert np.max(np.abs(dist["omega"] - mono["omega"])) <= 1e-9


def test_a_process_waits_for_the_tokens_of_the_live_processes_it_sends_to():
    """No settling delay: a process starts once it sees the token of every receiver that
    is up at its start tick (and of the recorder, in a recorded run); a missing one stops it
    with a one-line error naming it."""
    from wire.faults import FaultPlan
    from wire.process import PeerTimeoutError, wait_for_receivers
    from wire.runconf import RunConfig
    from wire.transport import Node

    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    # the run's --wait-timeout (30 s by default) would outlast the waits' own timeouts
    conf = RunConfig("five_bus", "eagc", "waits", endpoint, recorded=False, wait_timeout_s=0.5)
    plan = FaultPlan({"gen/G2": (0, None)})  # killed at tick 0: not waited for
    try:
        with Node(endpoint, "waits", "area/1") as waiter, Node(endpoint, "waits", "gen/G1") as g1:
            g1.announce()
            t0 = time.monotonic()
            wait_for_receivers(waiter, conf, ["gen/G1", "gen/G2"], plan, timeout_s=5.0)
            assert time.monotonic() - t0 < 2.0
            with pytest.raises(PeerTimeoutError, match="recorder"):
                wait_for_receivers(waiter, replace(conf, recorded=True), ["gen/G1"], plan,
                                   timeout_s=0.5)
            with pytest.raises(PeerTimeoutError, match="gen/G2"):
                wait_for_receivers(waiter, conf, ["gen/G1", "gen/G2"], FaultPlan({}),
                                   timeout_s=0.5)
    finally:
        router.close()


def test_processes_started_by_hand(tmp_path):
    endpoint = free_tcp_endpoint()
    router = open_router(endpoint)
    common = ["five_bus", "--control", "eagc", "--duration", "4", "--run-id", "byhand",
              "--connect", endpoint]
    case = load_case("five_bus")
    cmds = [["record", *common, "-o", str(tmp_path / "run.mcap")], ["coordinator", *common]]
    cmds += [["agent", "area", str(a), *common] for a in case.areas.ids]
    cmds += [["agent", "gen", str(g), *common] for g in case.gens.ids]
    cmds += [["plant", *common]]
    try:
        procs = [subprocess.Popen([*EAGC, *c], stderr=subprocess.PIPE, text=True) for c in cmds]
        for p in procs:
            _, err = p.communicate(timeout=240)
            assert p.returncode == 0, err
    finally:
        router.close()
    dist = trajectories(case, recorded(tmp_path / "run.mcap"))
    assert np.max(np.abs(dist["omega"] - simulate(case, "eagc", 4.0).traj["omega"])) <= 1e-9


def _default_sigint() -> None:
    """In the child before exec: SIGINT as in a terminal's foreground job (a test runner
    started in the background of a script inherits it ignored, and so would the launcher)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_sigint_stops_every_process_cleanly(tmp_path):
    proc = subprocess.Popen([*EAGC, "run", "five_bus", "--clock", "realtime", "--duration", "60",
                             "--out", str(tmp_path)], stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)
    out = _Lines(proc)
    pids = [int(m) for m in re.findall(r"pid (\d+)", "\n".join(
        out.wait_for(r"started plant \(pid (\d+)\)", 60) and [line for _, line in out.lines]))]
    out.wait_for(r"run five_bus eagc realtime:\s+[1-9]", 60)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(20) == 130
    time.sleep(0.2)
    text = "\n".join(line for _, line in out.lines)
    assert "Traceback" not in text and "interrupted" in text
    assert len(pids) == 9
    for pid in pids:  # no child left behind
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text()
    msgs = recorded(tmp_path / "run.mcap")  # the recorder finished a readable file
    assert len(msgs) > 100


@pytest.mark.parametrize("when", [r"started plant \(pid \d+\)",  # most still importing
                                  r"lockstep:\s+[1-9]"])  # running
def test_ctrl_c_to_the_process_group_prints_no_traceback(tmp_path, when):
    """Ctrl-C in a terminal reaches the whole process group, children still importing their
    code included: every process ends quietly, the launcher with 130."""
    proc = subprocess.Popen([*EAGC, "run", "five_bus", "--duration", "30", "--out", str(tmp_path)],
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_default_sigint)
    out = _Lines(proc)
    out.wait_for(when, 60)
    os.killpg(proc.pid, signal.SIGINT)
    code = proc.wait(30)
    time.sleep(0.3)
    text = "\n".join(line for _, line in out.lines)
    assert code == 130, text
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text
    # a summary that says the run is incomplete, and why
    assert json.loads((tmp_path / "summary.json").read_text())["complete"] is False, text


def test_after_the_recording_is_complete_a_late_nonzero_exit_still_fails_the_run(capsys):
    """The launcher summarises once the recorder's file is closed and then waits for every
    process: one that exits non-zero meanwhile fails the run; a scheduled fault's SIGKILL
    does not."""
    import multiprocessing as mp

    from eagc.launcher import Child, _await_exits

    ctx = mp.get_context("spawn")

    def started(code: int) -> mp.process.BaseProcess:
        p = ctx.Process(target=os._exit, args=(code,))
        p.start()
        return p

    ok = {"gen/G1": Child("gen/G1", started(0)), "plant": Child("plant", started(0))}
    assert _await_exits(ok, set()) == 0
    bad = {"gen/G1": Child("gen/G1", started(0)), "area/1": Child("area/1", started(3))}
    assert _await_exits(bad, set()) == 1
    assert "process area/1 died (exit code 3)" in capsys.readouterr().err
    killed = ctx.Process(target=time.sleep, args=(30,))
    killed.start()
    os.kill(killed.pid, signal.SIGKILL)
    assert _await_exits({"gen/G2": Child("gen/G2", killed)}, {"gen/G2"}) == 0
