"""Reliability as an operator meets it (issue 18): supervised children, one identity per
process and per run, runs and replays that cannot touch each other, outputs never destroyed,
a recorder that loses at most about a second, fast failures that say where, honest reports
of incomplete files. Real processes, real signals, real files; the kill tests look at the
process table for survivors."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest

from recordings.mcapio import iter_messages, open_recording
from wire.transport import free_tcp_endpoint, open_router

EAGC = [sys.executable, "-m", "eagc.cli"]


class Lines:
    """A child's stderr lines, collected in a thread."""

    def __init__(self, proc: subprocess.Popen):
        self.lines: list[str] = []
        threading.Thread(target=self._read, args=(proc.stderr,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip())

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.time() + timeout
        while time.time() < deadline:
            for line in list(self.lines):
                if m := re.search(pattern, line):
                    return m
            time.sleep(0.02)
        raise AssertionError(f"no line matching {pattern!r}; got:\n{self.text}")


def alive(pid: int) -> bool:
    """In the process table and not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def start_run(out: Path, *extra: str, duration: float = 60) -> tuple[subprocess.Popen, Lines,
                                                                        dict[str, int]]:
    """A real-time five_bus run, once it is running: (process, its stderr, children's pids)."""
    proc = subprocess.Popen([*EAGC, "run", "five_bus", "--clock", "realtime", "--duration",
                             str(duration), "--out", str(out), *extra],
                            stderr=subprocess.PIPE, text=True)
    lines = Lines(proc)
    lines.wait_for(r"started plant \(pid \d+\)", 90)
    pids = {m.group(1): int(m.group(2)) for line in list(lines.lines)
            if (m := re.search(r"started (\S+) \(pid (\d+)\)", line))}
    lines.wait_for(r"realtime:\s+[1-9]", 90)  # past 1 s simulated
    return proc, lines, pids


def no_survivors(pids, timeout: float = 10.0) -> list[int]:
    deadline = time.time() + timeout
    while time.time() < deadline and any(alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if alive(p)]


def survivors_named(pids: dict[str, int], timeout: float = 10.0) -> dict[str, str]:
    """``no_survivors`` of named processes: each one still alive with what its threads
    wait in (their kernel wait channels), to say why it did not end."""
    def waits(pid: int) -> str:
        try:
            return ", ".join(sorted({(t / "wchan").read_text() or "running"
                                     for t in Path(f"/proc/{pid}/task").iterdir()}))
        except OSError:
            return "?"

    left = set(no_survivors(pids.values(), timeout))
    return {name: waits(pid) for name, pid in pids.items() if pid in left}


def eagc(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*EAGC, *args], capture_output=True, text=True, timeout=timeout)


def one_line_error(res: subprocess.CompletedProcess, *words: str) -> None:
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    for w in words:
        assert w in res.stderr, res.stderr


@pytest.fixture(scope="module")
def short_recording(tmp_path_factory) -> Path:
    """A finished five_bus recording (lock-step, 3 s)."""
    out = tmp_path_factory.mktemp("short")
    res = eagc("simulate", "five_bus", "--duration", "3", "--out", str(out), "--no-plot",
               "--quiet")
    assert res.returncode == 0, res.stderr
    return out / "run.mcap"


# supervision ----------------------------------------------------------------------------

def test_sigkill_of_the_launcher_leaves_no_child(tmp_path):
    proc, _lines, pids = start_run(tmp_path)
    assert len(pids) == 9
    t0 = time.monotonic()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    assert survivors_named(pids) == {}
    print(f"every child gone {time.monotonic() - t0:.2f} s after the launcher's SIGKILL")
    open_recording(tmp_path / "run.mcap")  # the recorder, told to stop, finished its file


def test_stop_signals_in_a_burst_end_every_child_and_its_file(tmp_path):
    """A launcher's SIGKILL reaches each child as several SIGTERMs (the kernel's parent-death
    signal, sent again as the child is handed from the launcher's dying threads to init:
    measured, three a child). Each child takes the first; the others must not cut its end
    short (a session left open kept a generator agent alive for good)."""
    proc, lines, pids = start_run(tmp_path)
    for _ in range(3):
        for pid in pids.values():
            with contextlib.suppress(ProcessLookupError):  # ended already
                os.kill(pid, signal.SIGTERM)
        time.sleep(0.04)  # the next one lands while the children close their sessions
    assert proc.wait(30) != 0
    assert survivors_named(pids) == {}
    assert "Traceback" not in lines.text, lines.text
    assert open_recording(tmp_path / "run.mcap").message_count > 100


def test_stop_signals_while_the_recorder_finishes_leave_its_file_whole(tmp_path):
    """A hail of SIGTERMs at the recorder (every 2 ms for 1.5 s) while it writes its end:
    only the first is taken, and the file is finished. The recorder's own handler raised
    each one, and the second cut its file's close short (no summary; seen once in CI)."""
    proc, lines, pids = start_run(tmp_path)
    recorder = pids["recorder"]
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline and alive(recorder):
        with contextlib.suppress(ProcessLookupError):
            os.kill(recorder, signal.SIGTERM)
        time.sleep(0.002)
    proc.send_signal(signal.SIGTERM)
    proc.wait(60)
    assert survivors_named(pids) == {}
    assert "Traceback" not in lines.text, lines.text
    assert open_recording(tmp_path / "run.mcap").message_count > 100


def _in_group(pgid: int) -> list[str]:
    """Every process of process group ``pgid`` (zombies too): pid, state and command."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            head, _, rest = stat.read_text().rpartition(")")
        except OSError:
            continue
        fields = rest.split()
        if int(fields[2]) == pgid:
            found.append(f"{stat.parent.name} {fields[0]} {head.partition('(')[2]}")
    return found


def test_a_finished_run_leaves_no_process_behind(tmp_path):
    """When ``eagc run`` has exited, nothing of its run is left in its process group, not
    even for a moment (multiprocessing's resource tracker outlived the launcher by a few
    milliseconds, a process an operator's supervisor would have seen)."""
    proc = subprocess.Popen([*EAGC, "run", "five_bus", "--duration", "1", "--quiet",
                             "--out", str(tmp_path / "run")], start_new_session=True,
                            stderr=subprocess.PIPE, text=True)
    assert proc.wait(120) == 0, proc.stderr.read()
    assert _in_group(proc.pid) == []


def _child(code: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    """A Python child running ``code`` (with ``fn`` defined) through ``run_process``."""
    prog = ("import threading, time\nfrom wire.process import run_process\n" + code
            + "\nrun_process('test', fn)\n")
    return subprocess.Popen([sys.executable, "-c", prog], stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **(env or {})})


def test_a_process_ends_with_its_code_whatever_threads_are_left():
    """A thread still running (a Zenoh handler's, of a session left open) does not hold up
    the end of a run's process, nor change its exit code."""
    p = _child("def fn():\n    threading.Thread(target=time.sleep, args=(600,)).start()\n"
               "    return 3")
    try:
        assert p.wait(20) == 3, p.stderr.read()
    finally:
        p.kill()
        p.wait()


def test_a_supervised_child_whose_stop_hangs_is_ended_by_the_kernel():
    """Told to stop, a supervised child that does not end within its launcher's grace is
    ended all the same (the launcher may be gone); one started by hand is left alone."""
    from wire.supervision import STOP_GRACE_S

    hang = ("def fn():\n    try:\n        time.sleep(600)\n    except KeyboardInterrupt:\n"
            "        time.sleep(600)  # a stop that never ends\n")
    # supervised by this test's process (wire.supervision: its parent at its start)
    p = _child(hang, {"EAGC_SUPERVISOR_PID": str(os.getpid())})
    by_hand = _child(hang)
    try:
        time.sleep(3.0)  # past its imports: the stop signal is taken by run_process's handler
        t0 = time.monotonic()
        for q in (p, by_hand):
            q.send_signal(signal.SIGTERM)
        assert p.wait(STOP_GRACE_S + 10) == -signal.SIGALRM
        took = time.monotonic() - t0
        assert STOP_GRACE_S < took < STOP_GRACE_S + 3, took
        assert by_hand.poll() is None  # no supervisor: no deadline
    finally:
        for q in (p, by_hand):
            q.kill()
            q.wait()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_or_sighup_stops_the_run_with_an_incomplete_summary(tmp_path, sig):
    proc, lines, pids = start_run(tmp_path)
    os.kill(proc.pid, sig)
    assert proc.wait(30) == 128 + sig
    assert survivors_named(pids) == {}
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["complete"] is False
    assert signal.Signals(sig).name in summary["incomplete_reason"]
    assert 1.0 <= summary["recorded_s"] < 60
    assert summary["messages"]["sent"] is None and summary["messages"]["lost"] is None
    assert open_recording(tmp_path / "run.mcap").message_count > 100
    assert "Traceback" not in lines.text


def test_a_second_ctrl_c_while_the_run_stops_changes_nothing(tmp_path):
    """An impatient operator's second Ctrl-C, while every process is being stopped: the
    same exit, summary and complete file, no traceback, nothing left running."""
    proc, lines, pids = start_run(tmp_path)
    os.kill(proc.pid, signal.SIGINT)
    time.sleep(0.3)
    with contextlib.suppress(ProcessLookupError):  # stopped already
        os.kill(proc.pid, signal.SIGINT)
    assert proc.wait(30) == 128 + signal.SIGINT
    assert survivors_named(pids) == {}
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["complete"] is False and "SIGINT" in summary["incomplete_reason"]
    assert open_recording(tmp_path / "run.mcap").message_count > 100
    assert "Traceback" not in lines.text


# identity, run nonce, replay -----------------------------------------------------------

@pytest.fixture()
def router():
    endpoint = free_tcp_endpoint()
    r = open_router(endpoint)
    yield endpoint
    r.close()


def test_a_second_process_of_one_name_is_refused(router):
    cmd = [*EAGC, "agent", "gen", "G1", "five_bus", "--run-id", "dup", "--connect", router,
           "--no-recorder"]
    first = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(0.5)
        deadline = time.time() + 60
        while True:  # until the first one's token is up: the second is refused
            second = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
            if second.returncode != 0 or time.time() > deadline or first.poll() is not None:
                break
        assert first.poll() is None, first.stderr.read()
        assert second.returncode == 2, second.stderr
        assert "another gen/G1 is already live on run dup" in second.stderr
        assert "Traceback" not in second.stderr
    finally:
        first.send_signal(signal.SIGTERM)
        first.wait(20)


def test_a_run_id_live_on_the_router_is_refused(router, tmp_path):
    proc, _lines, pids = start_run(tmp_path / "a", "--connect", router, "--run-id", "same")
    try:
        res = eagc("run", "five_bus", "--connect", router, "--run-id", "same", "--duration",
                   "2", "--out", str(tmp_path / "b"))
        one_line_error(res, "run id same is already live", router)
        assert not (tmp_path / "b" / "run.mcap").exists()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    assert survivors_named(pids) == {}


def test_replay_into_a_live_run_is_refused_then_rejected_and_not_recorded(router, tmp_path,
                                                                         short_recording):
    proc, lines, pids = start_run(tmp_path / "live", "--connect", router, "--run-id", "live",
                                  duration=12)
    refused = eagc("replay", str(short_recording), "--connect", router, "--run-id", "live")
    one_line_error(refused, "run id live is live", "--into-live-run")
    forced = eagc("replay", str(short_recording), "--connect", router, "--run-id", "live",
                  "--into-live-run", "--rate", "4")
    assert forced.returncode == 0, forced.stderr
    n_replayed = int(re.search(r"replayed (\d+) messages", forced.stderr).group(1))
    assert n_replayed > 1000
    assert proc.wait(60) == 0, lines.text  # replayed eos messages did not end it early
    summary = json.loads((tmp_path / "live" / "summary.json").read_text())
    assert summary["complete"] and summary["messages"]["lost"] == 0
    # every recorded message is this run's: exactly what its senders announced
    assert summary["messages"]["recorded"] == summary["messages"]["sent"]
    counts = open_recording(tmp_path / "live" / "run.mcap").metadata["counts"]
    assert json.loads(counts["rejected"])["not this run (nonce)"] > 0
    rejected_by = summary["messages"]["rejected_by_receivers"]
    assert sum(r.get("not this run (nonce)", 0) for r in rejected_by.values()) > 0
    assert survivors_named(pids) == {}


# outputs -------------------------------------------------------------------------------

def test_no_verb_writes_over_a_file_or_its_input(short_recording, tmp_path):
    copy = tmp_path / "a.mcap"
    copy.write_bytes(short_recording.read_bytes())
    before = copy.read_bytes()
    one_line_error(eagc("export", str(copy), "--json-mcap", str(copy)), "is the input file")
    one_line_error(eagc("export", str(copy), "--json-mcap", str(copy), "--overwrite"),
                   "is the input file")
    other = tmp_path / "b.mcap"
    other.write_bytes(b"keep me")
    one_line_error(eagc("export", str(copy), "--json-mcap", str(other)), "exists", "--overwrite")
    one_line_error(eagc("recover", str(copy), "-o", str(copy)), "is the input file")
    one_line_error(eagc("plot", str(copy), "-o", str(other)), "exists")
    one_line_error(eagc("record", "five_bus", "--run-id", "x", "--connect", "tcp/127.0.0.1:1",
                        "-o", str(other)), "exists", "--overwrite")
    assert copy.read_bytes() == before and other.read_bytes() == b"keep me"
    res = eagc("export", str(copy), "--json-mcap", str(other), "--overwrite")
    assert res.returncode == 0, res.stderr
    assert open_recording(other).message_count == open_recording(copy).message_count
    (tmp_path / "csv").mkdir()
    (tmp_path / "csv" / "x.csv").write_text("old")
    one_line_error(eagc("export", str(copy), "--csv", str(tmp_path / "csv")), "already holds")


def test_overwrite_clears_the_old_run_first_and_a_claimed_directory_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text('{"old": true}')
    (out / "run.mcap").write_bytes(b"old")
    one_line_error(eagc("run", "five_bus", "--duration", "1", "--out", str(out)),
                   "already holds a run")
    proc, _lines, _pids = start_run(out, "--overwrite")
    try:
        assert not (out / "summary.json").exists()  # the old one is gone before the new run
        other = eagc("run", "five_bus", "--duration", "1", "--out", str(out), "--overwrite")
        one_line_error(other, f"another run (pid {proc.pid}) is writing into it")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    assert json.loads((out / "summary.json").read_text())["complete"] is False


def test_files_are_written_whole_or_not_at_all(tmp_path):
    from eagc.safefiles import atomic_path, write_atomically

    target = tmp_path / "summary.json"
    write_atomically(target, "first\n")
    with pytest.raises(OSError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise OSError(28, "No space left on device")
    assert target.read_text() == "first\n"
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary left


# recorder durability -------------------------------------------------------------------

def test_kill_9_of_the_recorder_loses_at_most_about_a_second(tmp_path):
    proc, lines, pids = start_run(tmp_path)
    lines.wait_for(r"realtime:\s+3\.\d", 60)
    os.kill(pids["recorder"], signal.SIGKILL)
    sim_at_kill = float(re.findall(r"realtime:\s+([\d.]+)/", lines.text)[-1])
    assert proc.wait(30) == 1
    assert survivors_named(pids) == {}
    assert (tmp_path / "run.mcap").stat().st_size > 0
    res = eagc("recover", str(tmp_path / "run.mcap"))
    assert res.returncode == 0, res.stderr
    recovered = tmp_path / "run.recovered.mcap"
    ticks = [msgpack.unpackb(data)["t"] for key, data, *_ in iter_messages(recovered)
             if key.endswith("/grid/grid")]
    # at most about 1 s lost: the last progress line (at most 0.5 s old) bounds the time
    # of the kill from below
    assert max(ticks) >= sim_at_kill - 1.0, (max(ticks), sim_at_kill)
    print(f"killed at >= {sim_at_kill} s simulated, recovered up to {max(ticks)} s")
    # recover is idempotent: a recovered file recovers to the same channels and messages
    again = eagc("recover", str(recovered), "-o", str(tmp_path / "again.mcap"))
    assert again.returncode == 0, again.stderr
    a, b = open_recording(recovered), open_recording(tmp_path / "again.mcap")
    assert len(a.channels) == len(b.channels) and a.message_count == b.message_count
    # honest analysis of the incomplete file
    rep = eagc("report", str(recovered))
    assert rep.returncode == 0, rep.stderr
    assert re.search(r"incomplete: [\d.]+ of 60 s, \d+ messages recorded, counts unknown",
                     rep.stdout), rep.stdout
    assert "0 lost" not in rep.stdout


def test_verify_calls_the_end_of_a_stopped_lockstep_recording_truncated(tmp_path):
    proc = subprocess.Popen([*EAGC, "run", "five_bus", "--duration", "60", "--out",
                             str(tmp_path)], stderr=subprocess.PIPE, text=True)
    lines = Lines(proc)
    lines.wait_for(r"lockstep:\s+[1-9]", 120)
    os.kill(proc.pid, signal.SIGTERM)
    assert proc.wait(30) == 128 + signal.SIGTERM
    ver = eagc("verify", str(tmp_path / "run.mcap"), "--process", "gen/G1", "--process",
               "area/1")
    assert ver.returncode == 0, ver.stdout + ver.stderr
    assert "DIFFERS" not in ver.stdout
    assert re.search(r"gen/G1: truncated: identical up to t = [\d.]+ s, where the recording "
                     r"ends", ver.stdout), ver.stdout


def test_the_recording_is_never_empty_after_the_first_second(tmp_path):
    proc, _lines, pids = start_run(tmp_path)
    try:
        size = (tmp_path / "run.mcap").stat().st_size
        assert size > 1000  # header, description and the first flushes are on disk
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    assert survivors_named(pids) == {}


# fail fast, say where ------------------------------------------------------------------

@pytest.mark.parametrize("verb", [
    ["run", "five_bus", "--duration", "2"],
    ["record", "five_bus", "--run-id", "x", "-o", "OUT"],
    ["replay", "REC", "--run-id", "x"],
    ["plant", "five_bus", "--run-id", "x"],
])
def test_an_unreachable_endpoint_fails_fast_naming_it(verb, tmp_path, short_recording):
    args = [str(tmp_path / "o.mcap") if a == "OUT" else str(short_recording) if a == "REC"
            else a for a in verb]
    if verb[0] == "run":
        args += ["--out", str(tmp_path / "run")]
    t0 = time.monotonic()
    res = eagc(*args, "--connect", "tcp/127.0.0.1:1", timeout=60)
    took = time.monotonic() - t0
    assert res.returncode == 2, res.stderr
    assert "tcp/127.0.0.1:1" in res.stderr and "Traceback" not in res.stderr
    assert took < 5.0 + 3.0  # the 4 s connect timeout, plus the interpreter's start
    print(f"{verb[0]}: failed in {took:.2f} s")
    assert not (tmp_path / "run" / "run.mcap").exists()


# incomplete and mismatched recordings --------------------------------------------------

def test_a_recording_whose_attached_case_does_not_match_is_an_error(short_recording, tmp_path):
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from topology.load import resolve_case_path

    bad = tmp_path / "mismatch.mcap"
    with open(short_recording, "rb") as src, open(bad, "wb") as dst:
        reader = make_reader(src)
        w = Writer(dst)
        w.start(profile="eagc", library="test")
        ids, sids = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in sids:
                sids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in ids:
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                     sids.get(channel.schema_id, 0),
                                                     dict(channel.metadata))
            w.add_message(ids[channel.id], msg.log_time, msg.data, msg.publish_time,
                          msg.sequence)
        for m in reader.iter_metadata():
            meta = dict(m.metadata)
            if m.name == "run":
                meta["case_file"] = "kundur_two_area.toml"
            w.add_metadata(m.name, meta)
        w.add_attachment(0, 0, "kundur_two_area.toml", "application/toml",
                         Path(resolve_case_path("kundur_two_area")).read_bytes())
        w.finish()
    one_line_error(eagc("report", str(bad)), "does not match")


# one line and exit 2 (items 8-10) --------------------------------------------------------

def _control(tmp_path: Path, name: str, line: str) -> Path:
    """A scenario file that sets one [control] value."""
    path = tmp_path / f"{name}.toml"
    path.write_text(f"[control]\n{line}\n")
    return path


def test_bad_input_is_one_line_and_exit_2(tmp_path, short_recording):
    bad_utf8 = tmp_path / "bad.toml"
    bad_utf8.write_bytes(b'name = "x\xff"\n')
    scenario = tmp_path / "sc.toml"
    scenario.write_text('[scenario]\nduration_s = 10\n[[scenario.event]]\nkind = "load_step"\n'
                        't = 1.0\nloads = ["nope"]\nscale = 1.1\n')
    hand = ["five_bus", "--run-id", "x", "--connect", "tcp/127.0.0.1:1"]
    from topology.load import resolve_case_path

    odd_ids = {}
    for i, bad in enumerate(["G/1", "G*1", "G 1", ""]):
        odd_ids[bad] = tmp_path / f"ids{i}.toml"
        odd_ids[bad].write_text(Path(resolve_case_path("five_bus")).read_text()
                                .replace('"G1"', f'"{bad}"'))
    cases = [
        (["simulate", str(bad_utf8)], "not UTF-8"),
        *((["simulate", str(path)], f"[[generator]] id {bad!r}: use letters")
          for bad, path in odd_ids.items()),
        (["simulate", "five_bus", "--scenario",
          str(_control(tmp_path, "subst", "plant_substeps = 100000000"))],
         "subst.toml: [control]: 'plant_substeps' must be within 1..1000"),
        (["simulate", "five_bus", "--scenario",
          str(_control(tmp_path, "period", "component_period_s = 1e-7"))],
         "'component_period_s' must be within 0.001..1"),
        (["simulate", "five_bus", "--duration", "0.3"], "at least 1 s"),
        (["simulate", "five_bus", "--scenario", str(scenario)], "sc.toml: scenario event"),
        (["simulate", "five_bus", "--delay", "50ms", "--impair-keys", "*/zz"],
         "matches no key"),
        (["run", "five_bus", "--clock", "realtime", "--speed", "5000"], "--speed"),
        (["run", "five_bus", "--out", "/proc/eagc-no/out"], "cannot create directory"),
        (["run", "five_bus", "--latency-log", "/proc/eagc-no/lat.json"], "does not exist"),
        (["agent", "gen", "G9", *hand], "case five_bus has no such generator"),
        (["agent", "gen", "a/b", *hand], "no such generator"),
        (["agent", "gen", "G1", "five_bus", "--run-id", "a b", "--connect", "tcp/h:1"],
         "--run-id"),
        (["agent", "gen", "G1", "five_bus", "--run-id", "", "--connect", "tcp/h:1"],
         "--run-id"),
        (["replay", str(short_recording), "--connect", "nonsense"], "--connect must look like"),
        (["plot", str(short_recording), "-o", "/proc/eagc-no/x.png"], "does not exist"),
        (["recover", str(short_recording), "-o", "/proc/eagc-no/x.mcap"], "does not exist"),
        (["export", str(short_recording), "--json-mcap", "/proc/eagc-no/x.mcap"],
         "does not exist"),
    ]
    for args, words in cases:
        if args[0] in ("simulate", "run") and "--out" not in args:
            args = [*args, "--out", str(tmp_path / f"o{len(args)}")]
        one_line_error(eagc(*args), words)


def test_recordings_with_an_unreadable_description_are_one_line(short_recording, tmp_path):
    from mcap.reader import make_reader
    from mcap.writer import Writer

    def copy(dst: Path, profile="eagc", meta=lambda name, m: m, attachment=None) -> Path:
        with open(short_recording, "rb") as src, open(dst, "wb") as out:
            reader = make_reader(src)
            w = Writer(out)
            w.start(profile=profile, library="test")
            ids, sids = {}, {}
            for schema, ch, msg in reader.iter_messages(log_time_order=False):
                if schema is not None and schema.id not in sids:
                    sids[schema.id] = w.register_schema(schema.name, schema.encoding,
                                                        schema.data)
                if ch.id not in ids:
                    ids[ch.id] = w.register_channel(ch.topic, ch.message_encoding,
                                                    sids.get(ch.schema_id, 0), dict(ch.metadata))
                w.add_message(ids[ch.id], msg.log_time, msg.data, msg.publish_time,
                              msg.sequence)
            for m in reader.iter_metadata():
                if (kept := meta(m.name, dict(m.metadata))) is not None:
                    w.add_metadata(m.name, kept)
            for a in reader.iter_attachments():
                if attachment is not False:
                    w.add_attachment(a.create_time, a.log_time, a.name, a.media_type,
                                     a.data if attachment is None else attachment)
            w.finish()
        return dst

    broken = {
        "nonjson": copy(tmp_path / "nonjson.mcap", meta=lambda n, m: {k: "{x" for k in m}
                        if n == "control" else m),
        "nonutf8": copy(tmp_path / "nonutf8.mcap", attachment=b"\xff\xfe"),
        "nometa": copy(tmp_path / "nometa.mcap", meta=lambda n, m: None, attachment=False),
    }
    for path in broken.values():
        for verb in (["report"], ["verify"], ["plot", "-o", str(tmp_path / "p.png")]):
            one_line_error(eagc(verb[0], str(path), *verb[1:]), str(path))
    foreign = copy(tmp_path / "foreign.mcap", profile="ros2")
    one_line_error(eagc("replay", str(foreign), "--connect", "tcp/127.0.0.1:1"),
                   "not an eagc recording")


def test_an_external_kill_of_a_faulted_process_is_not_its_scheduled_fault(tmp_path):
    proc = subprocess.Popen([*EAGC, "run", "five_bus", "--scenario", "five_bus_agent_restart",
                             "--clock", "realtime", "--out", str(tmp_path)],
                            stderr=subprocess.PIPE, text=True)
    lines = Lines(proc)
    pid = int(lines.wait_for(r"started gen/G1 \(pid (\d+)\)", 90).group(1))
    lines.wait_for(r"realtime:\s+[1-9]", 90)
    os.kill(pid, signal.SIGKILL)
    assert proc.wait(60) == 1, lines.text
    assert re.search(r"process gen/G1 died at t = [\d.]+ s simulated \(exit code -9", lines.text)
    assert "scenario fault" not in lines.text


def test_a_stopped_process_is_reported_as_stopped(tmp_path):
    proc, lines, pids = start_run(tmp_path)
    os.kill(pids["gen/G1"], signal.SIGSTOP)
    assert proc.wait(60) == 1, lines.text
    assert "process gen/G1 is stopped (SIGSTOP)" in lines.text
    assert "exit code None" not in lines.text
    assert survivors_named(pids) == {}


def test_a_real_time_run_behind_its_speed_says_so(tmp_path):
    res = eagc("run", "five_bus", "--clock", "realtime", "--speed", "1000", "--duration", "5",
               "--out", str(tmp_path), timeout=180)
    assert res.returncode == 0, res.stderr
    assert re.search(r"warning: ran at [\d.]+x the wall clock, not the --speed 1000",
                     res.stderr), res.stderr


def test_a_wait_for_peers_names_exactly_the_missing_ones(router):
    from wire.process import Peers, PeerTimeoutError
    from wire.transport import Node

    with Node(router, "w", "plant") as plant, Node(router, "w", "gen/G1") as g1:
        peers = Peers(plant)
        g1.announce()
        with Node(router, "w", "area/1") as area:  # comes, then gives up and goes
            area.announce()
            peers.wait_alive(["area/1"], timeout_s=5)
        with pytest.raises(PeerTimeoutError) as err:
            peers.wait_alive(["gen/G1", "gen/G2", "area/1"], timeout_s=1)
    assert str(err.value) == "not alive after 1 s: gen/G2; area/1 came and went"


def test_a_recorder_whose_run_never_comes_gives_up(router, tmp_path):
    t0 = time.monotonic()
    res = eagc("record", "five_bus", "--run-id", "never", "--connect", router, "-o",
               str(tmp_path / "r.mcap"), "--wait-timeout", "2", timeout=60)
    assert res.returncode == 1, res.stderr
    assert "recorder: no message of run never within 4 s" in res.stderr
    assert time.monotonic() - t0 < 30
    assert open_recording(tmp_path / "r.mcap").message_count == 0  # a finished, empty file


def test_stopping_a_child_that_ended_since_its_check_is_no_error():
    """The launcher's stop sends SIGTERM to each child it found alive; one that ends and is
    reaped in between (seen: a recorder ending under a burst of stop signals) is nothing to
    stop, not a traceback."""
    import multiprocessing as mp

    from eagc.launcher import Child, _stop_all

    proc = mp.get_context("spawn").Process(target=int)
    proc.start()
    proc.join()  # ended and reaped: its pid names no process now
    with pytest.raises(ProcessLookupError):
        os.kill(proc.pid, 0)
    answers = iter([True])  # alive at the check, gone by the signal
    proc.is_alive = lambda: next(answers, False)
    _stop_all({"recorder": Child("recorder", proc)}, grace_s=0.5)

