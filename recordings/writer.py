"""A recording written by a process of its own: the MCAP file and the run's summary on the
second core while the caller computes.

``WriterProcess`` has ``McapSink``'s writing methods (``write``, ``metadata``, ``attach``,
``close``, ``write_message`` for a message of the caller's own and ``write_batch`` for a
batch of them, which the writer builds and encodes). The caller's side only appends each
message to a list (its payload, or the message's fields) and hands the list, pickled, to
the writer every ``BATCH_MESSAGES`` messages over a pipe (the stdin of a fresh
interpreter); the writer writes every message to the MCAP file
(``recordings.mcapio.McapSink``) and feeds its decoded payload, in recorded order, to the
``RunSummarizer`` it was given, which comes back whole from ``close``. The file and the
summary are those ``McapSink`` and the summarizer would make in the caller's process. A
writer that fails makes the caller's next call raise RecordingError naming why; what it
wrote before stays a readable (recoverable) file.
"""

from __future__ import annotations

import os
import pickle
import secrets
import signal
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

from recordings.errors import RecordingError
from wire.protocol import Message
from wire.supervision import die_with_supervisor, supervising

BATCH_MESSAGES = 2048  # messages held before a batch goes to the writer


class WriterProcess:
    """The caller's side of a recording written by another process (see the module)."""

    def __init__(self, path: Path, library: str, summarizer: Any | None = None):
        # a fresh interpreter (not multiprocessing's spawn, which re-runs a caller's script)
        with supervising():  # it dies with this process (wire.supervision)
            self._proc = subprocess.Popen([sys.executable, "-m", "recordings.writer"],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE)
        _widen_pipe(self._proc.stdin)
        self._path = Path(path)
        # the fed summarizer comes back in a file of its own, in memory where the system has
        # a place for it (29 MB for 20 s of a 2000-bus run: through the pipe, read in 32 kB
        # pieces, it took a tenth of a second longer; on disk 60 ms longer)
        # (made by the writer once the run is over, so that no file is left by a run whose
        # caller was killed)
        summary = str(Path(_memory_dir() or tempfile.gettempdir())
                      / f"eagc-summary-{os.getpid()}-{secrets.token_hex(8)}.pickle")
        self._summary = Path(summary)
        # what is written, in call order: (key, payload, log ns, publish ns, seq) as sent,
        # (key, a message's fields, log ns) of the caller's own, encoded by the writer,
        # (_BATCH_RECORD, its layout's number, an OutBatch without keys and senders, its
        # seqs, log ns): messages of the caller's own, or (_LAYOUT_RECORD, number, keys,
        # senders) before a layout's first batch
        self._pending: list[tuple] = []
        self._held = 0  # messages in _pending
        self._layouts: dict[tuple[tuple[str, ...], tuple[str, ...]], int] = {}  # batches' keys
        self._closed = False
        # the first frame (the summarizer, with its case: 1 MB for a 2000-bus case, more than
        # the pipe holds) goes out from a thread, so the caller need not wait for the
        # writer's interpreter to start reading; every later frame waits for it
        self._opening: threading.Thread | None = threading.Thread(
            target=self._first_frame, args=(pickle.dumps((str(path), library, summarizer,
                                                          summary)),), daemon=True)
        self._opening_failed: RecordingError | None = None
        self._failure_text: str | None = None
        self._failure_lock = threading.Lock()
        self._opening.start()

    def _first_frame(self, data: bytes) -> None:
        try:
            self._write_frame(_CALL, data)
        except RecordingError as exc:
            self._opening_failed = exc

    def write(self, key: str, data: bytes, recv_ns: int, sent_ns: int, seq: int) -> None:
        self._pending.append((key, data, recv_ns, sent_ns or recv_ns, seq))
        self._held += 1
        if self._held >= BATCH_MESSAGES:
            self._send()

    def write_message(self, key: str, msg: Message, log_ns: int) -> None:
        """A message of the caller's own, encoded by the writer (``wire.protocol.encode``,
        publish time = log time): the caller only appends it to a list."""
        self._pending.append((key, tuple(msg), log_ns))
        self._held += 1
        if self._held >= BATCH_MESSAGES:
            self._send()

    def write_batch(self, batch, seqs: list[int], log_ns: int) -> None:
        """Every message of a ``wire.outputs.OutBatch`` (numbered ``seqs``), as
        ``write_message`` of each, built and encoded by the writer. Its keys and senders go
        to the writer once per layout (a 2000-bus run repeats a few layouts of ~400 keys
        every tick), then by number."""
        layout = self._layouts.get((batch.keys, batch.senders))
        if layout is None:
            layout = self._layouts[(batch.keys, batch.senders)] = len(self._layouts)
            self._pending.append((_LAYOUT_RECORD, layout, batch.keys, batch.senders))
        self._pending.append((_BATCH_RECORD, layout, batch._replace(keys=(), senders=()),
                              seqs, log_ns))
        self._held += len(seqs)
        if self._held >= BATCH_MESSAGES:
            self._send()

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._send()
        self._frame(_CALL, pickle.dumps(("metadata", (name, dict(data)))))

    def attach(self, name: str, data: bytes, when_ns: int,
               media_type: str = "application/toml") -> None:
        self._send()
        self._frame(_CALL, pickle.dumps(("attach", (name, data, when_ns, media_type))))

    def _send(self) -> None:
        """What is pending as one pickled batch."""
        if self._pending:
            self._frame(_BATCH, pickle.dumps(self._pending, protocol=pickle.HIGHEST_PROTOCOL))
            self._pending, self._held = [], 0

    def _frame(self, kind: int, data: bytes) -> None:
        """One length-prefixed frame to the writer (kind _END: the end), after the first."""
        if self._opening is not None:
            self._opening.join()
            self._opening = None
            if self._opening_failed is not None:
                raise self._opening_failed
        self._write_frame(kind, data)

    def _write_frame(self, kind: int, data: bytes) -> None:
        try:
            self._proc.stdin.write(_FRAME_HEAD.pack(kind, len(data)))  # type: ignore[union-attr]
            self._proc.stdin.write(data)  # type: ignore[union-attr]
        except (BrokenPipeError, ValueError):
            raise RecordingError(f"the recording writer stopped: {self._failure()}") from None

    def _failure(self) -> str:
        """Why the writer stopped: the last line it wrote on stderr (read once)."""
        with self._failure_lock:  # the first frame's thread or the caller, whichever first
            if self._failure_text is None:
                self._proc.kill()
                _, err = self._proc.communicate()
                last = (err or b"").decode(errors="replace").strip().splitlines()
                self._failure_text = last[-1] if last else f"exit code {self._proc.returncode}"
        return self._failure_text

    def discard(self) -> None:
        """Stop the writer and remove its file (a run that did not start)."""
        if self._closed:
            return
        self._closed = True
        self._proc.kill()
        if self._opening is not None:  # its write fails now that the writer is gone
            self._opening.join()
        self._proc.communicate()
        self._path.unlink(missing_ok=True)
        self._summary.unlink(missing_ok=True)

    def close(self) -> Any | None:
        """Write what is pending, finish the file; returns the summarizer fed in the writer."""
        if self._closed:
            return None
        self._closed = True
        try:
            self._send()
            self._frame(_END, b"")
            try:
                out, err = self._proc.communicate(timeout=600)
            except subprocess.TimeoutExpired:  # never leave an orphan
                self._proc.kill()
                self._proc.communicate()
                raise RecordingError("the recording writer did not finish its file") from None
            if self._proc.returncode != 0 or out != _DONE:
                last = err.decode(errors="replace").strip().splitlines()
                raise RecordingError("the recording writer failed: "
                                     + (last[-1] if last else f"exit code {self._proc.returncode}"))
            return pickle.loads(self._summary.read_bytes())
        finally:
            self._summary.unlink(missing_ok=True)


_BATCH, _CALL, _END = 1, 2, 0  # frame kinds
_DONE = b"done\n"  # the writer's stdout once the file and the summarizer are written
_BATCH_RECORD = "batch"  # first field of a pending OutBatch (its keys and senders by number)
_LAYOUT_RECORD = "layout"  # first field of a batch layout's number, keys and senders
_FRAME_HEAD = struct.Struct("<BQ")  # kind, bytes


def _memory_dir() -> str | None:
    """A directory in memory (Linux's /dev/shm) if this process may write there, else None
    (the system's temporary directory)."""
    shm = "/dev/shm"
    return shm if os.path.isdir(shm) and os.access(shm, os.W_OK) else None


PIPE_BYTES = 1 << 20  # the pipe to the writer holds a batch or more (Linux's default limit)


def _widen_pipe(stream) -> None:
    """Let the pipe hold whole batches (a frame of 2 048 messages is about 100 kB; the
    default 64 kB made every hand-over wait for the writer to read): Linux's F_SETPIPE_SZ,
    where the system allows it."""
    try:
        import fcntl

        fcntl.fcntl(stream.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_BYTES)
    except (ImportError, OSError):
        pass  # another system, or a lower limit: the default pipe still works


def _read_frame(stream) -> tuple[int, bytes]:
    head = stream.read(_FRAME_HEAD.size)
    if len(head) < _FRAME_HEAD.size:
        raise EOFError("the caller went away")
    kind, size = _FRAME_HEAD.unpack(head)
    data = stream.read(size)
    if len(data) < size:
        raise EOFError("the caller went away")
    return kind, data


def serve() -> None:
    """The writer: unframe each batch into the MCAP file and the summarizer until the end,
    finish the file, write the fed summarizer (pickled) to the file named in the first
    frame, then say so on stdout."""
    from recordings.mcapio import McapSink
    from wire.protocol import batch_passes, decode_or_none, encode, encode_batch

    die_with_supervisor()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the caller's: it closes us
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    path, library, summarizer, summary = pickle.loads(_read_frame(stdin)[1])
    sink = McapSink(Path(path), library=library)
    add = summarizer.add if summarizer is not None else None
    add_columns = getattr(summarizer, "add_columns", None)  # a batch at once, if it can
    layouts: dict[int, dict[str, tuple[str, ...]]] = {}  # the caller's batch layouts
    try:
        while (frame := _read_frame(stdin))[0] != _END:
            kind, data = frame
            if kind == _BATCH:
                for record in pickle.loads(data):
                    if record[0] == _LAYOUT_RECORD:  # a batch layout's keys and senders
                        _, number, keys, senders = record
                        layouts[number] = {"keys": keys, "senders": senders}
                        continue
                    if record[0] == _BATCH_RECORD:  # the caller's own messages, a batch
                        _, number, b, seqs, log_ns = record
                        b = b._replace(**layouts[number])
                        sink.write_batch(b, seqs, log_ns)
                        if add is None:
                            continue
                        # messages that pass decode's checks are what decode would return
                        if add_columns is not None and batch_passes(
                                b.kind, seqs, b.tick, b.t, b.ttl, b.fields, b.columns):
                            add_columns(b.kind, b.keys, b.senders, seqs, b.tick, b.fields,
                                        b.columns)
                        else:
                            payloads = encode_batch(b.kind, b.senders, seqs, b.tick, b.t,
                                                    b.ttl, b.fields, b.columns)
                            for key, payload in zip(b.keys, payloads, strict=True):
                                add(key, decode_or_none(payload))
                        continue
                    if len(record) == 3:  # the caller's own message: encoded here
                        key, fields, log_ns = record
                        payload = encode(Message(*fields))
                        sink.write(key, payload, log_ns, log_ns, fields[2])
                    else:  # a payload as sent
                        key, payload, log_ns, pub_ns, seq = record
                        sink.write(key, payload, log_ns, pub_ns, seq)
                    if add is not None:
                        add(key, decode_or_none(payload))
            else:
                method, args = pickle.loads(data)
                getattr(sink, method)(*args)
    except BaseException:  # the caller went away (or this failed): nobody reads a summary
        Path(summary).unlink(missing_ok=True)
        raise
    finally:
        sink.close()  # whatever stopped us, the file is finished (a readable recording)
    with open(summary, "xb") as fh:  # a new file: nothing of anyone's written over
        fh.write(pickle.dumps(summarizer, protocol=pickle.HIGHEST_PROTOCOL))
    stdout.write(_DONE)
    stdout.flush()


if __name__ == "__main__":
    try:
        serve()
    except EOFError as exc:
        raise SystemExit(f"recording writer: {exc}") from None
    # done: the file is closed and the summary handed over; tearing down the interpreter
    # (freeing every array the summarizer held) would only delay the caller
    sys.stderr.flush()
    os._exit(0)
