"""The fast MCAP writer (recordings.mcapwrite) against the mcap library's readers and writer,
and eagc simulate's summary (built from the messages as they are written) against the file."""

from __future__ import annotations

import io
import json
import subprocess
import sys

import numpy as np
from mcap.reader import make_reader
from mcap.records import Chunk, Message, MessageIndex
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from recordings.mcapwrite import ChunkedWriter
from recordings.report import load_run


def _fill(w, n: int = 3000) -> list[tuple[int, int, bytes, int, int]]:
    """Schemas, channels (one registered mid-way), messages, metadata and an attachment
    between them; returns what was written (channel, log time, data, publish time, seq)."""
    w.start(profile="eagc", library="test")
    sid = w.register_schema("eagc.meas", "jsonschema", b"{}")
    chans = [w.register_channel(f"eagc/t/plant/G{i}/meas", "msgpack", sid, {"kind": "meas"})
             for i in range(3)]
    rng = np.random.default_rng(1)
    out = []
    for k in range(n):
        if k == n // 2:
            chans.append(w.register_channel("eagc/t/area/1/zr", "msgpack", 0, {"kind": "zr"}))
            w.add_metadata("middle", {"k": str(k)})
            w.add_attachment(5, 6, "case.toml", "application/toml", b"[case]\n")
        c = chans[k % len(chans)]
        data = rng.bytes(int(rng.integers(1, 200)))
        log = 1_000_000 + 20 * k + int(rng.integers(0, 3))  # not quite ordered
        out.append((c, log, data, log - 7, k))
        w.add_message(c, log, data, log - 7, k)
    w.add_metadata("end", {"x": "1"})
    w.finish()
    return out


def test_chunked_writer_files_read_like_the_library_writers():
    fast, ref = io.BytesIO(), io.BytesIO()
    written = _fill(ChunkedWriter(fast, chunk_size=8 * 1024))
    _fill(Writer(ref, chunk_size=8 * 1024, compression=CompressionType.ZSTD))
    summaries = []
    for buf in (fast, ref):
        buf.seek(0)
        r = make_reader(buf)
        s = r.get_summary()
        summaries.append(s)
        assert r.get_header().profile == "eagc"
        # file order, and log-time order through the chunk and message indexes
        got = [(ch.id, m.log_time, m.data, m.publish_time, m.sequence)
               for _, ch, m in r.iter_messages(log_time_order=False)]
        assert got == [(c, lt, d, pt, q) for c, lt, d, pt, q in written]
        by_time = [m.log_time for _, _, m in r.iter_messages(log_time_order=True)]
        assert by_time == sorted(lt for _, lt, *_ in written)
        one = [m.sequence for _, _, m in r.iter_messages(topics=["eagc/t/area/1/zr"])]
        assert one == [q for c, _, _, _, q in written if c == 4]
        assert {m.name: m.metadata for m in r.iter_metadata()} == {
            "middle": {"k": "1500"}, "end": {"x": "1"}}
        assert [a.data for a in r.iter_attachments()] == [b"[case]\n"]
    a, b = summaries
    for field in ("message_count", "schema_count", "channel_count", "attachment_count",
                  "metadata_count", "chunk_count", "message_start_time", "message_end_time"):
        assert getattr(a.statistics, field) == getattr(b.statistics, field), field
    assert dict(a.statistics.channel_message_counts) == dict(b.statistics.channel_message_counts)
    assert a.statistics.chunk_count > 10  # the run above spans many chunks
    assert {c.topic for c in a.channels.values()} == {c.topic for c in b.channels.values()}
    # the streaming reader (what 'eagc recover' reads) sees every record and checks each
    # chunk's CRC; every message index points at its messages
    fast.seek(0)
    records = list(StreamReader(fast, skip_magic=False, emit_chunks=True,
                                validate_crcs=True).records)
    chunks = [r for r in records if isinstance(r, Chunk)]
    indexes = [r for r in records if isinstance(r, MessageIndex)]
    assert len(chunks) == a.statistics.chunk_count
    assert sum(len(ix.records) for ix in indexes) == len(written)
    fast.seek(0)
    streamed = [r for r in StreamReader(fast, skip_magic=False).records if isinstance(r, Message)]
    assert [m.data for m in streamed] == [d for _, _, d, _, _ in written]


def test_simulate_summary_and_trajectories_equal_the_recordings(tmp_path):
    out = tmp_path / "sim"
    res = subprocess.run([sys.executable, "-m", "eagc.cli", "simulate", "five_bus",
                          "--scenario", "five_bus_hour", "--duration", "12", "--out", str(out),
                          "--quiet", "--no-plot"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    rep = subprocess.run([sys.executable, "-m", "eagc.cli", "report", str(out / "run.mcap"),
                          "--json"], capture_output=True, text=True)
    assert rep.returncode == 0, rep.stderr
    summary = json.loads((out / "summary.json").read_text())
    summary.pop("wall_s")
    assert json.loads(rep.stdout) == summary
    assert summary["complete"] and summary["messages"]["sent"] > 6000
    run = load_run(out / "run.mcap")
    saved = np.load(out / "trajectories.npz")
    assert set(saved.files) == set(run.traj)
    for name, arr in run.traj.items():
        assert np.array_equal(saved[name], arr, equal_nan=True), name


def _messages(n: int = 5000):
    from wire.protocol import Message, encode

    rng = np.random.default_rng(2)
    for k in range(n):
        g = f"G{k % 3}"
        msg = Message("meas", "plant", k // 3, k // 3, 0.02 * (k // 3), 0.2,
                      {"omega": 1.0 + 1e-4 * rng.standard_normal(), "p_e": 0.5, "p_m": 0.0,
                       "valve": 0.5})
        yield f"eagc/w/plant/{g}/meas", msg, encode(msg)


def test_writer_process_writes_what_the_sink_writes_and_feeds_the_summarizer(tmp_path):
    """A recording written by the writer process holds the same records as one written
    here, and the summarizer fed there comes back holding every message."""
    from recordings.mcapio import McapSink, iter_messages
    from recordings.report import RunSummarizer
    from recordings.writer import WriterProcess
    from topology import load_case

    case = load_case("five_bus")
    here, there = McapSink(tmp_path / "here.mcap"), WriterProcess(
        tmp_path / "there.mcap", "test", RunSummarizer(case, "eagc", 10.0))
    local = RunSummarizer(case, "eagc", 10.0)
    for sink in (here, there):
        sink.metadata("run", {"run_id": "w"})
        sink.attach("case.toml", b"[case]\n", 5)
    for i, (key, msg, data) in enumerate(_messages()):
        for sink in (here, there):  # bytes, and messages the sink encodes, interleaved
            if i % 7 < 3:
                sink.write(key, data, 1000 + msg.seq, 0, msg.seq)
            else:
                sink.write_message(key, msg, 1000 + msg.seq)
        local.add(key, msg)
    here.close()
    fed = there.close()
    a = [(k, d) for k, d, *_ in iter_messages(tmp_path / "here.mcap")]
    b = [(k, d) for k, d, *_ in iter_messages(tmp_path / "there.mcap")]
    assert a == b and len(a) == 5000
    assert fed.accounting.seqs == local.accounting.seqs
    for name, arr in local.traj.arrays().items():
        assert np.array_equal(fed.traj.arrays()[name], arr, equal_nan=True), name


def test_writer_process_failure_is_one_line_and_leaves_no_process(tmp_path):
    """A writer that cannot open its file, or is killed, makes the caller's call raise
    RecordingError naming it; no writer process is left behind."""
    import pytest

    from recordings.errors import RecordingError
    from recordings.writer import WriterProcess

    bad = WriterProcess(tmp_path / "no" / "such" / "dir.mcap", "test")
    with pytest.raises(RecordingError, match="writer") as err:
        for key, msg, data in _messages(20000):
            bad.write(key, data, 1, 0, msg.seq)
        bad.close()
    assert "\n" not in str(err.value) and "No such file" in str(err.value)
    assert bad._proc.poll() is not None
    killed = WriterProcess(tmp_path / "k.mcap", "test")
    killed._proc.kill()
    killed._proc.wait()
    with pytest.raises(RecordingError, match="writer"):
        for key, msg, data in _messages(20000):
            killed.write(key, data, 1, 0, msg.seq)
        killed.close()


def test_simulate_through_the_writer_process_records_the_bytes_of_one_process(tmp_path):
    """``eagc simulate`` (recording in its writer process) and record_in_process writing in
    the caller's process make the same messages, in the same order, byte for byte."""
    from eagc.inprocess import record_in_process
    from recordings.mcapio import iter_messages
    from topology import load_case

    out = tmp_path / "sim"
    res = subprocess.run([sys.executable, "-m", "eagc.cli", "simulate", "kundur_two_area",
                          "--duration", "3", "--out", str(out), "--quiet", "--no-plot"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    record_in_process(load_case("kundur_two_area"), "eagc", tmp_path / "here.mcap", 3.0)
    a = [(k, d, s) for k, d, _, _, s in iter_messages(out / "run.mcap")]
    b = [(k, d, s) for k, d, _, _, s in iter_messages(tmp_path / "here.mcap")]
    assert a == b and len(a) > 1000


def test_ctrl_c_during_simulate_finishes_the_file_and_leaves_no_writer(tmp_path):
    """Ctrl-C in a terminal (SIGINT to the process group, the writer process included):
    exit 130 with one line, a readable recording of the part that ran, no process left."""
    import os
    import signal
    import time

    from recordings.mcapio import iter_messages

    out = tmp_path / "sim"
    proc = subprocess.Popen([sys.executable, "-m", "eagc.cli", "simulate", "five_bus",
                             "--duration", "600", "--out", str(out), "--no-plot"],
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen = ""
    while "simulate five_bus eagc:" not in seen:  # its progress: the run is under way
        seen += proc.stderr.readline()
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "eagc simulate: interrupted"
    assert len(list(iter_messages(out / "run.mcap"))) > 1000
    time.sleep(0.3)
    left = subprocess.run(["pgrep", "-s", str(proc.pid)], capture_output=True, text=True)
    assert left.stdout.strip() == "", left.stdout


def test_add_messages_writes_what_add_message_of_each_writes():
    """A group of messages at one log time (a batch of many units) against one call each:
    the same file, byte for byte, chunk boundaries included (inside groups too), for small
    groups (written one at a time) and large ones (packed in bulk)."""
    for n_units in (7, 40):
        _grouped_against_single(n_units)


def _grouped_against_single(n_units: int) -> None:
    files = []
    for grouped in (False, True):
        buf = io.BytesIO()
        w = ChunkedWriter(buf, chunk_size=4 * 1024)
        w.start(profile="eagc", library="test")
        sid = w.register_schema("eagc.u", "jsonschema", b"{}")
        chans = [w.register_channel(f"eagc/t/gen/G{i}/u", "msgpack", sid, {"kind": "u"})
                 for i in range(n_units)]
        rng = np.random.default_rng(4)
        for k in range(300):
            datas = [rng.bytes(int(rng.integers(1, 90))) for _ in chans]
            seqs = [k + i for i in range(len(chans))]
            log = 1_000 + 20 * k - int(rng.integers(0, 30))  # not always later
            if grouped:
                w.add_messages(chans, log, datas, seqs)
            else:
                for c, d, q in zip(chans, datas, seqs, strict=True):
                    w.add_message(c, log, d, log, q)
        w.finish()
        files.append(buf.getvalue())
    assert files[0] == files[1] and len(files[0]) > 20 * 4 * 1024  # many chunks


def test_batch_records_packed_from_columns_are_the_messages_one_at_a_time(tmp_path):
    """McapSink.write_batch packs a batch's records from its columns (wire.protocol.
    BatchForm, recordings.mcapwrite.MessageRows): the file is byte for byte the one
    ``write_message`` of each message writes, across chunk boundaries, sequence numbers
    and ticks of every msgpack width, batches of mixed widths and layouts that repeat."""
    import recordings.mcapio as mcapio
    from recordings.mcapio import McapSink
    from wire.outputs import OutBatch
    from wire.protocol import KINDS, batch_form

    rng = np.random.default_rng(5)
    layouts = []
    for kind, n in (("u", 40), ("meas", 17), ("zc", 3), ("cmd", 25)):
        senders = tuple("plant" if kind == "meas" else f"gen/G{i}{'x' * (i % 4)}"
                        for i in range(n))
        layouts.append((kind, senders, tuple(f"eagc/t/gen/G{i}/{kind}" for i in range(n))))
    starts = [0, 120, 250, 65530, 2**32 - 40]
    files = []
    old_chunk = mcapio.CHUNK_SIZE
    mcapio.CHUNK_SIZE = 8 * 1024  # many chunks, each filled inside a batch
    try:
        for batched in (False, True):
            sink = McapSink(tmp_path / f"{batched}.mcap")
            for _, _, keys in layouts:  # (a batch registers its channels before its records)
                for key in keys:
                    sink.channel(key)
            rng = np.random.default_rng(5)
            for k in range(60):
                for kind, senders, keys in layouts:
                    fields = tuple(KINDS[kind].fields)
                    first = starts[(k // 12) % len(starts)] + k % 12
                    seqs = [first] * len(keys)
                    if k % 9 == 4:  # two widths in one batch: no form, encoded one by one
                        seqs[0] = 100 if first >= 128 else 200
                    tick = [k, 200 + k, 70000 + k][k % 3]
                    columns = tuple(rng.normal(size=len(keys)).tolist() for _ in fields)
                    batch = OutBatch(kind, senders, keys, tick, tick * 0.02, 0.2, fields,
                                     columns)
                    if batched:
                        sink.write_batch(batch, seqs, 10_000 + k)
                    else:
                        for key, msg in zip(keys, batch.messages(seqs), strict=True):
                            sink.write_message(key, msg, 10_000 + k)
            sink.close()
            files.append((tmp_path / f"{batched}.mcap").read_bytes())
    finally:
        mcapio.CHUNK_SIZE = old_chunk
    assert files[0] == files[1]
    assert files[0].count(b"\x28\xb5\x2f\xfd") > 20  # zstd frames: many chunks
    assert batch_form("u", ("a", "b"), ("u",), [127, 128], 0) is None  # two widths
    assert batch_form("u", ("a", "b"), ("u",), [128, 255], 0) is not None


def test_the_summary_of_batches_interleaved_with_single_messages(tmp_path):
    """RunSummarizer books batches in bulk: a single message on a key of held batches, more
    batches than are held at once, a layout sharing keys with another, and a pickled
    summarizer all give the arrays and counts of adding each message."""
    import pickle

    from recordings.report import RunSummarizer
    from recordings.trajectory import BOOK_EVERY
    from topology import load_case
    from wire.outputs import OutBatch
    from wire.protocol import KINDS, Keys, grid_area_names

    case = load_case("five_bus")
    one, batched = RunSummarizer(case, "eagc", 1.0), RunSummarizer(case, "eagc", 1.0)
    gens = [str(g) for g in case.gens.ids]
    keys = Keys("r")
    rng = np.random.default_rng(8)
    fields = tuple(KINDS["u"].fields)
    whole = tuple(keys.u(g) for g in gens)
    grid_fields = ("load_p", "res_p", "energy_residual",
                   *grid_area_names([str(a) for a in case.areas.ids]))
    for k in range(BOOK_EVERY + 40):
        grid = Message_of("grid", "plant", k, k, grid_fields, [0.5] * len(grid_fields))
        one.add(keys.grid(), grid)  # the arrays' ticks
        batched.add(keys.grid(), grid)
        # a second layout over the same keys; at some ticks both, and a unit's u on its own
        # after them (at one tick, the message recorded last is the one the arrays hold)
        parts = ([whole[2:]] if k % 10 == 5 else []) + [whole if k % 3 else whole[1:]]
        for part in parts:
            senders = tuple(f"gen/{key.split('/')[3]}" for key in part)
            columns = tuple(rng.normal(size=len(part)).tolist() for _ in fields)
            batch = OutBatch("u", senders, part, k, 0.02 * k, 0.2, fields, columns)
            for key, msg in zip(part, batch.messages([k] * len(part)), strict=True):
                one.add(key, msg)
            batched.add_columns("u", part, senders, [k] * len(part), k, fields, columns)
        if k % 50 == 7:
            msg = Message_of("u", f"gen/{gens[2]}", k, k, fields, [0.5])
            one.add(whole[2], msg)
            batched.add(whole[2], msg)
    back = pickle.loads(pickle.dumps(batched))
    for other in (batched, back):
        a, b = one.traj.arrays(), other.traj.arrays()
        for name in a:
            assert np.array_equal(a[name], b[name], equal_nan=True), name
        assert one.accounting.seqs == other.accounting.seqs
        assert one.accounting.sender_of == other.accounting.sender_of
    assert np.isfinite(one.traj.arrays()["u"]).sum() > len(gens) * BOOK_EVERY


def Message_of(kind, sender, seq, tick, fields, values):
    from wire.protocol import Message

    return Message(kind, sender, seq, tick, 0.02 * tick, 0.2, dict(zip(fields, values,
                                                                        strict=True)))


def test_a_run_that_cannot_start_leaves_no_file_and_no_writer(tmp_path):
    """record_in_process starts its writer first; a case that fails to build (here a
    scenario naming no such file) stops it and removes the file; a finished run leaves no
    hand-over file of its summary."""
    import glob
    import tempfile

    import pytest

    from eagc.inprocess import record_in_process
    from recordings.report import RunSummarizer
    from recordings.writer import _memory_dir
    from topology import load_case

    where = _memory_dir() or tempfile.gettempdir()
    before = set(glob.glob(f"{where}/eagc-summary-*"))
    case = load_case("five_bus")
    with pytest.raises(Exception, match="nosuch"):
        record_in_process(case, "eagc", tmp_path / "x.mcap", 1.0,
                          scenario=str(tmp_path / "nosuch.toml"),
                          summarizer=RunSummarizer(case, "eagc", 1.0))
    assert not (tmp_path / "x.mcap").exists()
    s = RunSummarizer(case, "eagc", 1.0)
    record_in_process(case, "eagc", tmp_path / "y.mcap", 1.0, summarizer=s)
    assert (tmp_path / "y.mcap").stat().st_size > 1000 and s.summary()["messages"]
    assert set(glob.glob(f"{where}/eagc-summary-*")) == before


def test_a_caller_killed_mid_run_leaves_no_summary_file(tmp_path):
    """The writer makes its summary's hand-over file only once the run is over: a caller
    killed in the middle leaves no writer and nothing in the temporary place."""
    import glob
    import tempfile
    import time
    from pathlib import Path

    from recordings.writer import _memory_dir

    where = _memory_dir() or tempfile.gettempdir()
    before = set(glob.glob(f"{where}/eagc-summary-*"))
    script = (
        "import os, sys\n"
        "from recordings.writer import WriterProcess\n"
        "from recordings.report import RunSummarizer\n"
        "from topology import load_case\n"
        "from tests.test_recording_writer import _messages\n"
        "case = load_case('five_bus')\n"
        f"w = WriterProcess({str(tmp_path / 'k.mcap')!r}, 'test', RunSummarizer(case, 'eagc', 1.0))\n"
        "for key, msg, data in _messages(5000):\n"
        "    w.write(key, data, 1, 0, msg.seq)\n"
        "w._send(); w._proc.stdin.flush()\n"
        "import time\n"
        f"while not os.path.exists({str(tmp_path / 'k.mcap')!r}):\n"
        "    time.sleep(0.01)\n"
        "print(w._proc.pid, flush=True)\n"
        "os._exit(1)\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         cwd=str(Path(__file__).resolve().parent.parent))
    writer = int(out.stdout.split()[0])
    for _ in range(100):  # the writer finishes its file once its caller is gone
        if not Path(f"/proc/{writer}").exists():
            break
        time.sleep(0.05)
    assert not Path(f"/proc/{writer}").exists()
    assert set(glob.glob(f"{where}/eagc-summary-*")) == before
