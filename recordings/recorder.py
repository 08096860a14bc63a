"""The recorder process: every sample of the run, verbatim, into one MCAP file.

One channel per key expression, message encoding ``msgpack``, one JSON-Schema schema per
message kind; ``log_time`` = receive time, ``publish_time`` = the sender's Zenoh timestamp,
``sequence`` = the sender's sequence number. Undecodable payloads are recorded too (on
their key, sequence 0) and counted. Metadata hold the run's configuration; the case file
is attached. The file is finished when every expected process has sent its end-of-stream
count and that many messages have arrived from it, or on SIGINT/SIGTERM.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, deque
from pathlib import Path

from recordings.mcapio import CASE_MEDIA_TYPES, McapSink, case_format
from topology import load_case
from topology.load import resolve_scenario
from wire.auth import check
from wire.bundle import BundleError, is_bundle_key
from wire.bundle import unpack as unpack_bundle
from wire.faults import FaultPlan
from wire.mailbox import NOT_THIS_RUN
from wire.process import begin_ending, stop_signal
from wire.protocol import KINDS, Keys, Message, MessageError, decode, decode_or_none, peek
from wire.runconf import RunConfig, impairment_setup, process_names
from wire.transport import Node, Received


def package_version() -> str:
    try:
        from importlib.metadata import version

        return version("eagc")
    except Exception:  # not installed as a distribution
        return "unknown"


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, cwd=Path(__file__).parent)
        return out.stdout.strip() if out.returncode == 0 else "unknown"
    except OSError:
        return "unknown"


def describe(sink: McapSink, case, scenario: str | None, impairments: dict | None = None,
             seed: int | None = None) -> None:
    """Make the file self-contained: topology, controller parameters, scenario, files attached."""
    sink.metadata("control", {k: json.dumps(v) for k, v in case.control.items()})
    sink.metadata("scenario", {"toml": json.dumps(case.raw.get("scenario", {}))})
    sink.metadata("topology", {"case": case.name, "buses": str(len(case.buses.ids)),
                               "generators": json.dumps([str(g) for g in case.gens.ids]),
                               "areas": json.dumps([str(a) for a in case.areas.ids]),
                               "s_base_mva": str(case.s_base_mva), "f_base_hz": str(case.f_base_hz),
                               "case_format": case_format(case.source),
                               "defaulted": case.defaulted})
    sink.metadata("impairments", {"config": json.dumps(impairments or {}),
                                  "seed": json.dumps(seed)})
    now = time.time_ns()
    src = Path(case.source)
    if src.is_file():
        sink.attach(src.name, src.read_bytes(), now, media_type=CASE_MEDIA_TYPES[case_format(src)])
    if scenario:
        path = Path(resolve_scenario(scenario))
        sink.attach(path.name, path.read_bytes(), now)


RECORDER_NICE = 10  # scheduling niceness of the recorder where SCHED_IDLE is not available


def yield_cpu_to_control() -> None:
    """The recorder only has to keep up, not be on time: on Linux it runs in the SCHED_IDLE
    class (a core goes to it only when no control process wants one; Zenoh queues what
    arrives meanwhile, and back-pressure, never loss, is what a recorder too slow causes);
    elsewhere at a lower niceness. Called before the session opens, so Zenoh's threads
    inherit it."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        try:
            os.nice(RECORDER_NICE)
        except OSError:
            pass


def reclaim_cpu() -> None:
    """Back to normal scheduling for every thread (Linux): once the run is over, it waits
    for the recorder's file."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass


def _stopped(signum: int, frame) -> None:
    """SIGTERM: normal scheduling back, then taken as wire.process takes it (once; any
    other while the file is finished is not raised)."""
    reclaim_cpu()
    stop_signal(signum, frame)


def _summarizer(case, conf: RunConfig):
    from recordings.report import RunSummarizer
    from topology.delay_budget import degraded_of

    duration = float(conf.duration or case.scenario.duration_s)
    rules, _ = impairment_setup(conf, case.scenario.impairments, case.scenario.impairment_seed)
    return RunSummarizer(case, conf.control, duration,
                         degraded_of(case, rules, duration))


# the summary is built when nothing has arrived for SUMMARY_IDLE_S, SUMMARY_BATCH messages
# at a time: writing comes first (a recorder too slow would hold the senders back)
SUMMARY_IDLE_S, SUMMARY_BATCH = 2e-4, 50


def feed(summarizer, pending: deque[tuple[str, bytes]], n: int | None = None) -> None:
    """Add the oldest ``n`` (all: None) recorded messages to the run's summary."""
    for _ in range(len(pending) if n is None else min(n, len(pending))):
        key, data = pending.popleft()
        summarizer.add(key, decode_or_none(data))


def write_summary(sink: McapSink, summarizer: list, pending: deque[tuple[str, bytes]],
                  wait_s: float = 10.0) -> None:
    """Metadata ``summary``: the run's summary.json from every message recorded (what
    ``eagc run`` reports without reading the file back). Left out, with a line on stderr,
    if it cannot be computed: the recording itself never depends on it."""
    deadline = time.monotonic() + wait_s
    while not summarizer and time.monotonic() < deadline:
        time.sleep(0.01)
    try:
        feed(summarizer[0], pending)
        sink.metadata("summary", {"json": json.dumps(summarizer[0].summary())})
    except Exception as exc:
        print(f"recorder: no summary in the file ({type(exc).__name__}: {exc})",
              file=sys.stderr, flush=True)


def _unbundled(item: Received) -> list[Received]:
    """The samples a bundle carries (wire.bundle), with its sender's and receive times;
    a payload on a bundle key that is no bundle is recorded as it is (and counted as
    undecodable there)."""
    try:
        inner = unpack_bundle(item.payload)
    except BundleError:  # counted as undecodable where it is recorded
        return [item]
    return [Received(k, d, item.sent_ns, item.recv_ns, a) for k, d, a in inner]


def main(conf: RunConfig, out_path: str, expected: list[str] | None = None,
         drain_timeout_s: float = 10.0) -> int:
    case = load_case(conf.case, conf.scenario, control=conf.control)
    names = expected or process_names([str(g) for g in case.gens.ids],
                                      [str(a) for a in case.areas.ids])
    gone = FaultPlan.for_case(case).never_back()
    names = [n for n in names if n not in gone]  # killed for good: no end of stream
    sink = McapSink(Path(out_path), library=f"eagc {package_version()}")
    sink.metadata("run", {
        "run_id": conf.run_id, "case": case.name, "control": conf.control, "clock": conf.clock,
        "speed": str(conf.speed), "duration_s": str(conf.duration or case.scenario.duration_s),
        "eagc_version": package_version(), "git_commit": git_commit(),
        "case_file": Path(case.source).name,
        "scenario_file": Path(conf.scenario).name if conf.scenario else ""})

    rules, seed = impairment_setup(conf, case.scenario.impairments, case.scenario.impairment_seed)
    describe(sink, case, conf.scenario, {"rules": list(rules)}, seed)
    sink.flush()  # the header and the description are on disk before the first message
    pending: deque[tuple[str, bytes]] = deque()  # recorded, not yet in the summary
    received_from: Counter[str] = Counter()
    announced: dict[str, int] = {}
    rejected: Counter[str] = Counter()
    finished: list[bool] = []

    def finish() -> None:
        """Write the counts and close the file (once). A stop signal that comes while it
        does is not raised (the file was left without its summary: measured, once in CI)."""
        begin_ending()
        if not finished:
            finished.append(True)
            sink.metadata("counts", {
                "received": json.dumps(dict(received_from)),
                "announced": json.dumps(announced), "rejected": json.dumps(dict(rejected))})
            sink.close()

    def record(item: Received) -> None:
        """Write one sample to its channel (checked first if the run is signed)."""
        if conf.auth_key is not None and (bad := check(
                conf.auth_key, item.key, item.payload,
                (item.attachment or b"")[len(conf.run_nonce) // 2:])) is not None:
            rejected[bad] += 1
            return
        head = peek(item.payload)
        seq = 0
        if head is None or head[0] not in KINDS:
            try:
                decode(item.payload)
            except MessageError as exc:
                rejected[str(exc).split(":")[0]] += 1
        else:
            kind, sender, seq = head
            if kind == "eos":
                try:
                    announced[sender] = int(decode(item.payload).val["messages"])
                except MessageError as exc:
                    rejected[str(exc).split(":")[0]] += 1
            else:
                received_from[sender] += 1
        sink.write(item.key, item.payload, item.recv_ns, item.sent_ns, seq)
        pending.append((item.key, item.payload))

    summarizer: list = []  # built off the critical path (its imports), fed when idle
    threading.Thread(target=lambda: summarizer.append(_summarizer(case, conf)),
                     daemon=True).start()
    yield_cpu_to_control()  # after the set-up (the run waits for it), before the session
    # stopped (SIGTERM: the launcher's stop, or its death): normal scheduling first, so the
    # file is finished at once even when control processes keep every core busy (at
    # SCHED_IDLE that took 12-15 s under load, past the launcher's wait for no orphans)
    signal.signal(signal.SIGTERM, _stopped)
    try:
        with Node(conf.endpoint, conf.run_id, "recorder", auth_key=conf.auth_key,
                  nonce=conf.run_nonce) as node:
            q = node.subscribe(f"eagc/{conf.run_id}/**", sent_times=True)
            node.announce()
            drain_deadline = None
            flush_s = conf.record_flush_s
            flushed_at = time.monotonic()
            heard_at: float | None = None  # when the last message of this run came
            started = time.monotonic()
            while True:
                now = time.monotonic()
                if now - flushed_at >= flush_s:  # bounded loss if this process is killed
                    sink.flush()
                    flushed_at = now
                if now - (heard_at or started) > conf.wait_timeout_s * 2:  # bounded wait
                    print(f"recorder: no message of run {conf.run_id} within "
                          f"{conf.wait_timeout_s * 2:g} s; closing {out_path}",
                          file=sys.stderr, flush=True)
                    finish()
                    return 1
                try:
                    item = q.get(timeout=min(flush_s, SUMMARY_IDLE_S if pending and summarizer
                                             else 0.2))
                except queue.Empty:
                    item = None
                    if pending and summarizer:  # nothing to write for a while: summarise
                        feed(summarizer[0], pending, SUMMARY_BATCH)
                        continue
                if item is not None and not node.ours(item):  # another run's, a replay
                    rejected[NOT_THIS_RUN] += 1
                    continue
                if item is not None and is_bundle_key(item.key):
                    heard_at = now  # each of its messages as if it had come alone
                    for inner in _unbundled(item):
                        if node.ours(inner):
                            record(inner)
                        else:
                            rejected[NOT_THIS_RUN] += 1
                elif item is not None:
                    heard_at = now
                    record(item)
                done = all(n in announced and received_from[n] >= announced[n] for n in names)
                if done:  # the file is complete and closed before the recorder says so
                    reclaim_cpu()
                    write_summary(sink, summarizer, pending)
                    finish()
                    node.put(Keys(conf.run_id).eos("recorder"), Message(
                        "eos", "recorder", 0, 0, 0.0, 1.0, {"messages": 0.0}))
                    break
                if all(n in announced for n in names):
                    drain_deadline = drain_deadline or time.monotonic() + drain_timeout_s
                    if time.monotonic() > drain_deadline:
                        break
    except KeyboardInterrupt:
        pass
    finally:
        finish()
    return 0
